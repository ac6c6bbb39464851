"""Gymnasium environments: the database env, the grid env, the on-line PyBullet env."""

from __future__ import annotations

import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from qlab.errors import QlabError
from qlab.formats import reward_db
from qlab.offline.envs import DatabaseEnv, TabularEnv, q_learning_env, register_envs
from qlab.offline.gridworld import gridworld
from qlab.offline.learners import LearnerConfig, learn

from tests.conftest import write_synthetic


@pytest.fixture(scope="module")
def db(tmp_path_factory):
    return reward_db.read(write_synthetic(tmp_path_factory.mktemp("env") / "cat.h5"))


def test_database_env_passes_gymnasium_checker(db):
    env = DatabaseEnv(db, max_episode_steps=50)
    check_env(env, skip_render_check=True)


def test_database_env_steps_look_up_the_database(db):
    env = DatabaseEnv(db, "rx")
    s, info = env.reset()
    assert s == 12 and info["action_mask"].all()
    for a in (2, 14, 20, 2):
        s2, r, term, trunc, info = env.step(a)
        assert s2 == a and not term and not trunc
        assert r == db.reward["rx"][s, a] and info["physical"] == db.mean["dx"][s, a]
        s = s2


def test_database_env_from_path(tmp_path):
    path = write_synthetic(tmp_path / "p.h5")
    assert DatabaseEnv(path, "ry").observation_space.n == 25


def test_env_baseline_equals_offline_loop(db):
    env = DatabaseEnv(db)
    cfg = LearnerConfig(alpha=0.9, gamma=0.8)
    q_env, _ = q_learning_env(env, cfg, steps=3000, seed=5)
    q_off = learn(env.mdp, cfg, [5], steps=3000, eval_every=0)[0].q
    np.testing.assert_array_equal(q_env, q_off)


def test_grid_env_terminates_and_rotates_start():
    env = TabularEnv(gridworld())
    starts = [env.reset()[0] for _ in range(5)]
    assert starts == [0, 16, 288, 272, 0]
    s, _ = env.reset(options={"state": 5 * 17 + 5})  # west of the wall (5, 6)
    s2, r, term, _, info = env.step(2)
    assert term and r == -100.0 and info["failed"]
    s, _ = env.reset(options={"state": 0})
    s2, r, term, _, _ = env.step(0)  # north from the corner does not exist
    assert s2 == 0 and r == 0.0 and not term


def test_bad_actions(db):
    env = DatabaseEnv(db)
    env.reset()
    with pytest.raises(QlabError):
        env.step(25)


def test_register():
    import gymnasium as gym

    register_envs()
    register_envs()
    assert "qlab/Database-v0" in gym.registry


@pytest.mark.slow
def test_online_env_measures_transitions(db):
    pytest.importorskip("pybullet")
    from qlab.sim.envs import OnlineEnv

    env = OnlineEnv("caterpillar", "flat", db=db, rebase_every=2)
    try:
        s, _ = env.reset()
        assert s == 12
        for a in (2, 14, 20):
            s2, r, term, _, info = env.step(a)
            assert s2 == a and np.isfinite(r)
            if not info["failed"]:
                assert r == pytest.approx(info["physical"] / db.scale["rx"])
    finally:
        env.close()
    raw = OnlineEnv("caterpillar", "flat", raw=True)
    try:
        raw.reset()
        _, r, _, _, info = raw.step(2)
        assert r == info["physical"] or info["failed"]
    finally:
        raw.close()
    with pytest.raises(QlabError, match="db or scale"):
        OnlineEnv("caterpillar", "flat")
