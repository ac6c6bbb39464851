"""Every registered Gymnasium id: made with no argument, checked by Gymnasium's own check_env."""

from __future__ import annotations

import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from lab.registration import ENV_IDS, register_envs

register_envs()
ONLINE = [i for i in ENV_IDS if "Online" in i]
OFFLINE = [i for i in ENV_IDS if "Online" not in i]  # databases, and the biped's and lamp's tasks (fast)
GENERIC_KW = {"qlab/Database-v0": {"db": "caterpillar-flat"}, "qlab/Online-v0": {"db": "caterpillar-flat"}}


@pytest.mark.parametrize("env_id", OFFLINE)
def test_offline_ids_pass_check_env_ten_times(env_id):
    env = gym.make(env_id, **GENERIC_KW.get(env_id, {}))
    for _ in range(10):
        check_env(env.unwrapped, skip_render_check=True)
    if env_id != "qlab/Balance-v0":  # a balance trial ends itself after 200 ticks
        assert env.spec.max_episode_steps is not None  # truncation through TimeLimit
    env.close()


@pytest.mark.slow
@pytest.mark.parametrize("env_id", ONLINE)
def test_online_ids_pass_check_env(env_id):
    env = gym.make(env_id, **GENERIC_KW.get(env_id, {}))
    try:
        for _ in range(3):
            check_env(env.unwrapped, skip_render_check=True)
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


def test_make_works_without_importing_qlab(tmp_path):
    """The installed start-up hook registers the ids as soon as Gymnasium is imported."""
    code = "import gymnasium as gym; e = gym.make('qlab/CaterpillarFlat-v0'); print(e.reset(seed=0)[0])"
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=tmp_path, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == "12"
