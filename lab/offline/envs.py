"""Gymnasium environments over reward databases (off-line; the on-line twin is :mod:`qlab.sim.envs`).

Both environments share one interface, so any tabular or SB3-style agent can use either:
the observation is the current posture id, the action is the target posture id, the reward is
the normalised travel of the transition. :class:`DatabaseEnv` looks the reward up in a reward
database ([Hara] 3.3: no robot needed); :class:`qlab.sim.envs.OnlineEnv` measures it by executing the
transition in the PyBullet world (the "conventional method with a robotic simulator" the paper
argues against), which is what the on-line baseline (:func:`q_learning_env`) and
``benchmarks/bench_online_vs_offline.py`` compare against.

This module never imports PyBullet: :class:`qlab.sim.envs.OnlineEnv` lives in :mod:`qlab.sim.envs`.
"""

from __future__ import annotations

import time

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from qlab.errors import QlabError
from qlab.offline.learners import LearnerConfig, _PyXoshiro, seed_state
from qlab.offline.mdp import DEFAULT_REWARD, TabularMDP

__all__ = ["TabularEnv", "DatabaseEnv", "q_learning_env", "register_envs"]


class TabularEnv(gym.Env):
    """A Gymnasium view of a :class:`qlab.offline.mdp.TabularMDP` (robot database or grid world).

    ## Action Space
    ``Discrete(A)``: for a robot database the action is the target posture id (A = S). An
    action that does not exist in the current state (grid edges) leaves the state unchanged
    with reward 0; ``info["action_mask"]`` marks the valid ones.

    ## Observation Space
    ``Discrete(S)``: the current state (posture id, or ``17 * row + col`` in the grid world).

    ## Rewards
    ``mdp.reward[s, a]``: for a database the normalised reward (mean travel / scale, in
    [-1, 1]); ``info["physical"]`` is the same in physical units (mm or degrees).

    ## Starting State
    ``mdp.start_states``, rotating with each reset (``options={"state": s}`` overrides).

    ## Episode End
    Terminated on a done step (failure, or entering a terminal state); a robot database never
    terminates (pass ``max_episode_steps`` to truncate).
    """

    metadata = {"render_modes": [], "render_fps": 4}

    def __init__(self, mdp: TabularMDP, *, max_episode_steps: int | None = None, render_mode: str | None = None):
        if not isinstance(mdp, TabularMDP):
            raise QlabError("TabularEnv needs a TabularMDP")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            modes = ", ".join(self.metadata["render_modes"]) or "none"
            raise QlabError(f"render_mode {render_mode!r} is not one of this environment's ({modes}) or None")
        self.render_mode = render_mode
        if max_episode_steps is not None and max_episode_steps < 1:
            raise QlabError(f"max_episode_steps must be >= 1, got {max_episode_steps}")
        self.mdp = mdp
        self.max_episode_steps = max_episode_steps
        self.observation_space = spaces.Discrete(mdp.n_states)
        self.action_space = spaces.Discrete(mdp.n_actions)
        self._done = mdp.done
        self._state = int(mdp.start)
        self._episodes = 0
        self._t = 0

    def _info(self, **extra) -> dict:
        return {"action_mask": self.mdp.valid[self._state].astype(np.int8), **extra}

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """Start an episode at the next start state (or ``options["state"]``)."""
        super().reset(seed=seed)
        if options and "state" in options:
            s = int(options["state"])
            if not 0 <= s < self.mdp.n_states or self.mdp.terminal[s]:
                raise QlabError(f"reset state {s} is not a non-terminal state")
        else:
            starts = self.mdp.start_states
            s = int(starts[self._episodes % starts.size])
        self._episodes += 1
        self._state = s
        self._t = 0
        return s, self._info()

    def step(self, action):
        """Take ``action``; returns (obs, reward, terminated, truncated, info)."""
        a = int(action)
        if not self.action_space.contains(a):
            raise QlabError(f"action {action!r} is outside Discrete({self.mdp.n_actions})")
        s = self._state
        self._t += 1
        if not self.mdp.valid[s, a]:
            reward, physical, terminated, s2 = 0.0, 0.0, False, s
        else:
            s2 = int(self.mdp.next_state[s, a])
            reward = float(self.mdp.reward[s, a])
            physical = float(self.mdp.physical[s, a])
            terminated = bool(self._done[s, a])
        self._state = s2
        truncated = self.max_episode_steps is not None and self._t >= self.max_episode_steps
        failed = bool(self.mdp.failure[s, a])
        return s2, reward, terminated, bool(truncated), self._info(physical=physical, failed=failed)

    def render(self):
        """None: a table has no picture (:class:`qlab.sim.envs.DatabaseEnv` draws the robot)."""
        return None


class DatabaseEnv(TabularEnv):
    """The off-line environment of a reward database ([Hara] 3.3).

    ## Action Space
    ``Discrete(S)``: the target posture id; every posture can follow every posture.

    ## Observation Space
    ``Discrete(S)``: the current posture id.

    ## Rewards
    ``db.reward[reward][s, a]`` (normalised, in [-1, 1]); ``info["physical"]`` is the mean
    measured travel in mm (or degrees for "ryaw").

    ## Starting State
    The straight / level posture (all joints at 0 degrees) unless ``start`` is given.

    ## Episode End
    Never terminates (the robot keeps crawling); truncated after ``max_episode_steps``.

    This class draws nothing and needs no simulator; the registered ids make
    :class:`qlab.sim.envs.DatabaseEnv`, the same environment with ``render_mode="rgb_array"``.

    Args:
        db: a :class:`qlab.formats.reward_db.RewardDatabase`, a path, or a database name such as
            "caterpillar-flat" (see ``qlab list``).
        reward: reward name ("rx", "ry", "ryaw" or an extra one).
        start: start posture id.
        max_episode_steps: truncation length (None: never).
        db_dir: a folder searched first for a database given by name (then ``$QLAB_DB_DIR``, then
            the shipped ones).
        render_mode: None here (see :class:`qlab.sim.envs.DatabaseEnv`).
    """

    def __init__(
        self,
        db,
        reward: str = DEFAULT_REWARD,
        *,
        start: int | None = None,
        max_episode_steps: int | None = None,
        db_dir=None,
        render_mode: str | None = None,
    ):
        if not hasattr(db, "reward"):
            from qlab.formats import reward_db
            from qlab.formats.catalog import find_database

            db = reward_db.read(find_database(db, db_dir=db_dir))
        self.db = db
        super().__init__(
            TabularMDP.from_database(db, reward, start=start),
            max_episode_steps=max_episode_steps,
            render_mode=render_mode,
        )


# ============================================================================ agents


def q_learning_env(
    env: gym.Env,
    config: LearnerConfig = LearnerConfig(),  # noqa: B008
    *,
    steps: int,
    seed=0,
) -> tuple[np.ndarray, float]:
    """Random-policy Q-learning ([Hara] eq. (1)) against any Discrete/Discrete environment.

    The on-line baseline: the same algorithm and random stream as the compiled off-line loop
    (:func:`qlab.offline.learners.learn`), but every reward comes from ``env.step``, so with a
    :class:`DatabaseEnv` it reproduces the off-line result exactly and with an
    :class:`qlab.sim.envs.OnlineEnv` it pays for a simulated transition per step.

    Returns:
        (final Q table, wall seconds).
    """
    if config.policy != "random" or config.learner != "q":
        raise QlabError("the environment baseline runs random-policy Q-learning")
    n_s, n_a = env.observation_space.n, env.action_space.n
    q = np.full((n_s, n_a), config.q_init)
    rng = _PyXoshiro(seed_state(seed))
    t0 = time.perf_counter()
    s, _ = env.reset()
    for _ in range(int(steps)):
        a = rng.below(n_a)
        s2, r, terminated, truncated, _ = env.step(a)
        old = q[s, a]
        target = r if terminated else r + config.gamma * q[s2].max()
        q[s, a] = old + config.alpha * (target - old)
        s = s2
        if terminated or truncated:
            s, _ = env.reset()
    return q, time.perf_counter() - t0


def register_envs() -> None:
    """Register qlab's Gymnasium ids (see :mod:`qlab.registration`)."""
    from qlab.registration import register_envs as _register

    _register()
