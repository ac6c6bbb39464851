"""Every registered Gymnasium id: made with no argument, checked by Gymnasium's own check_env,
with and without a render mode, and drawing the robot when asked to."""

from __future__ import annotations

import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest
import qlab  # noqa: F401 - importing qlab registers the ids
from gymnasium.utils.env_checker import check_env
from qlab.registration import ENV_IDS

ONLINE = [i for i in ENV_IDS if "Online" in i]
OFFLINE = [i for i in ENV_IDS if "Online" not in i]  # databases, and the biped's and lamp's tasks (fast)
GENERIC_KW = {"qlab/Database-v0": {"db": "caterpillar-flat"}, "qlab/Online-v0": {"db": "caterpillar-flat"}}


def test_import_registers_every_id():
    assert set(ENV_IDS) <= set(gym.registry)
    for env_id in ENV_IDS:
        assert gym.spec(env_id).entry_point.startswith("qlab."), env_id


@pytest.mark.parametrize("env_id", OFFLINE)
def test_offline_ids_pass_check_env_ten_times(env_id):
    env = gym.make(env_id, **GENERIC_KW.get(env_id, {}))
    for _ in range(10):
        check_env(env.unwrapped, skip_render_check=True)
    if env_id != "qlab/Balance-v0":  # a balance trial ends itself after 200 ticks
        assert env.spec.max_episode_steps is not None  # truncation through TimeLimit
    env.close()


def _frame_check(env) -> np.ndarray:
    env.reset(seed=0)
    first = env.render()
    env.step(env.action_space.sample())
    frame = env.render()
    for f in (first, frame):
        assert isinstance(f, np.ndarray) and f.ndim == 3 and f.shape[2] == 3 and f.dtype == np.uint8
        assert f.std() > 5  # a picture, not a blank
    return frame


@pytest.mark.parametrize("env_id", OFFLINE)
def test_offline_ids_render(env_id):
    env = gym.make(env_id, render_mode="rgb_array", **GENERIC_KW.get(env_id, {}))
    try:
        assert env.metadata["render_fps"] > 0 and "rgb_array" in env.metadata["render_modes"]
        _frame_check(env)
        check_env(env.unwrapped)  # with its render check
    finally:
        env.close()


def test_database_env_draws_the_current_posture():
    env = gym.make("qlab/CaterpillarFlat-v0", render_mode="rgb_array")
    env.reset(seed=0)
    straight = env.render()
    env.step(24)  # both tips pressed down: the bridge
    bridge = env.render()
    env.step(12)
    again = env.render()
    env.close()
    assert np.abs(straight.astype(int) - bridge.astype(int)).mean() > 0.5  # another posture, another picture
    np.testing.assert_array_equal(straight, again)  # the same posture, the same picture


def test_no_render_mode_renders_nothing_and_bad_mode_is_refused():
    env = gym.make("qlab/CaterpillarFlat-v0")
    env.reset(seed=0)
    assert env.render() is None
    env.close()
    # Gymnasium warns that the mode is not offered, then the environment refuses it
    with pytest.warns(UserWarning, match="render_mode"), pytest.raises(Exception, match="render_mode"):
        gym.make("qlab/CaterpillarFlat-v0", render_mode="ansi")


def test_human_mode_is_gymnasiums_window_over_the_frames():
    """``render_mode="human"``: Gymnasium wraps the rgb_array frames in its HumanRendering (pygame, a screen)."""
    from gymnasium.wrappers import HumanRendering

    with pytest.warns(UserWarning, match="HumanRendering wrapper is being applied"):
        env = gym.make("qlab/CaterpillarFlat-v0", render_mode="human")
    chain = []
    e = env
    while hasattr(e, "env"):
        chain.append(type(e))
        e = e.env
    env.close()
    assert HumanRendering in chain and e.render_mode == "rgb_array"


@pytest.mark.slow
@pytest.mark.parametrize("env_id", ONLINE)
def test_online_ids_pass_check_env(env_id):
    env = gym.make(env_id, **GENERIC_KW.get(env_id, {}))
    try:
        for _ in range(3):
            check_env(env.unwrapped, skip_render_check=True)
    finally:
        env.close()
    env = gym.make(env_id, render_mode="rgb_array", **GENERIC_KW.get(env_id, {}))
    try:
        _frame_check(env)
        check_env(env.unwrapped)
    finally:
        env.close()


@pytest.mark.slow
def test_online_reset_does_not_depend_on_history():
    env = gym.make("qlab/CaterpillarFlatOnline-v0", render_mode="rgb_array")
    try:
        env.reset(seed=1)
        first = [env.step(a)[1] for a in (2, 14, 20)]
        env.reset(seed=1)
        again = [env.step(a)[1] for a in (2, 14, 20)]
        assert first == again
        frame = env.render()
        assert frame.shape[2] == 3 and frame.dtype == np.uint8 and frame.std() > 0
    finally:
        env.close()


def test_module_colon_id_works_in_a_fresh_interpreter(tmp_path):
    """Gymnasium's ``module:id`` form imports qlab itself: no import, no start-up hook."""
    code = (
        "import sys, gymnasium as gym; assert 'qlab' not in sys.modules; "
        "e = gym.make('qlab:qlab/CaterpillarFlat-v0', render_mode='rgb_array'); "
        "print(e.reset(seed=0)[0], e.render().shape)"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=tmp_path, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == "12 (240, 320, 3)"


def test_plain_id_without_import_is_gymnasiums_usual_error(tmp_path):
    """Nothing registers qlab behind the user's back: without ``import qlab`` the plain id is unknown."""
    code = "import gymnasium as gym\ntry:\n    gym.make('qlab/CaterpillarFlat-v0')\nexcept gym.error.Error as e:\n    print(type(e).__name__)"
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=tmp_path, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() in ("NamespaceNotFound", "NameNotFound", "UnregisteredEnv")
