"""Gymnasium environments over the robot lab: off-line (reward database) and on-line (PyBullet).

Both environments share one interface, so any tabular or SB3-style agent can use either:
the observation is the current posture id, the action is the target posture id, the reward is
the normalised travel of the transition. :class:`DatabaseEnv` looks the reward up in a reward
database (seed 001, 3.3: no robot needed); :class:`OnlineEnv` measures it by executing the
transition in the PyBullet world (the "conventional method with a robotic simulator" the paper
argues against), which is what the on-line baseline (:func:`q_learning_env`) and
``benchmarks/bench_online_vs_offline.py`` compare against.

This module never imports PyBullet itself: :class:`OnlineEnv` imports :mod:`lab.world` when
it is constructed.
"""

from __future__ import annotations

import time

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from lab.errors import QlabError
from lab.learners import LearnerConfig, _PyXoshiro, seed_state
from lab.mdp import DEFAULT_REWARD, TabularMDP

__all__ = ["TabularEnv", "DatabaseEnv", "OnlineEnv", "q_learning_env", "register_envs"]

_MEASURE = {"rx": "dx", "ry": "dy", "ryaw": "dyaw"}


class TabularEnv(gym.Env):
    """A Gymnasium view of a :class:`lab.mdp.TabularMDP` (robot database or grid world).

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

    metadata = {"render_modes": []}

    def __init__(self, mdp: TabularMDP, *, max_episode_steps: int | None = None):
        if not isinstance(mdp, TabularMDP):
            raise QlabError("TabularEnv needs a TabularMDP")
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


class DatabaseEnv(TabularEnv):
    """The off-line environment of a reward database (seed 001, 3.3).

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

    Args:
        db: a :class:`lab.database.RewardDatabase`, or a path to one.
        reward: reward name ("rx", "ry", "ryaw" or an extra one).
        start: start posture id.
        max_episode_steps: truncation length (None: never).
    """

    def __init__(
        self,
        db,
        reward: str = DEFAULT_REWARD,
        *,
        start: int | None = None,
        max_episode_steps: int | None = None,
    ):
        if not hasattr(db, "reward"):
            from lab import database

            db = database.read(db)
        self.db = db
        super().__init__(TabularMDP.from_database(db, reward, start=start), max_episode_steps=max_episode_steps)


# ============================================================================ on-line (PyBullet)


class OnlineEnv(gym.Env):
    """The on-line environment: every step executes the transition in the PyBullet world.

    ## Action Space
    ``Discrete(S)``: the target posture id, as in :class:`DatabaseEnv`.

    ## Observation Space
    ``Discrete(S)``: the current posture id.

    ## Rewards
    The measured travel of the transition (``rec.dx`` for "rx", ``rec.dy`` for "ry",
    ``rec.dyaw`` for "ryaw") divided by ``scale`` (by default the scale of ``db``'s reward, so
    rewards are comparable with :class:`DatabaseEnv`), or in raw mm / degrees with
    ``raw=True``. ``info["physical"]`` always holds the raw value; a failed transition (blow-up
    or flip) gives reward 0 and ends the episode.

    ## Starting State
    The straight / level posture, settled at the origin.

    ## Episode End
    Terminated on a failed transition; truncated after ``max_episode_steps``. The robot is put
    back at the origin (``world.rebase()``) every ``rebase_every`` steps so it never leaves
    the plane; the posture is kept.

    Args:
        robot: robot name or :class:`lab.robots.RobotSpec`.
        terrain: terrain name.
        reward: "rx", "ry" or "ryaw".
        db: a database whose reward scale normalises the measurements (or pass ``scale``).
        scale: physical units per reward 1.0 (overrides ``db``).
        raw: reward in raw physical units.
        start: start posture id (default: the one closest to all joints at 0).
        world_config: a :class:`lab.world.WorldConfig`.
        rebase_every: steps between rebases (0: never).
        max_episode_steps: truncation length (None: never).
    """

    metadata = {"render_modes": []}

    def __init__(
        self,
        robot="caterpillar",
        terrain: str = "flat",
        *,
        reward: str = DEFAULT_REWARD,
        db=None,
        scale: float | None = None,
        raw: bool = False,
        start: int | None = None,
        world_config=None,
        rebase_every: int = 20,
        max_episode_steps: int | None = None,
    ):
        from lab.robots import load_robot
        from lab.world import World, WorldConfig

        if reward not in _MEASURE:
            raise QlabError(f"unknown reward {reward!r}; on-line rewards: {', '.join(_MEASURE)}")
        if scale is None and not raw:
            if db is None:
                raise QlabError("OnlineEnv needs db or scale to normalise rewards (or raw=True)")
            scale = float(db.scale[reward])
        if not raw and not (np.isfinite(scale) and scale > 0):
            raise QlabError(f"scale must be a positive number, got {scale!r}")
        self.robot = load_robot(robot) if isinstance(robot, str) else robot
        self.reward_name = reward
        self.measure = _MEASURE[reward]
        self.scale = 1.0 if raw else float(scale)
        self.raw = raw
        table = self.robot.posture_table
        postures = np.asarray(table() if callable(table) else table, dtype=np.float64)
        n = postures.shape[0]
        self.start = int(np.argmin(np.abs(postures).sum(axis=1))) if start is None else int(start)
        if not 0 <= self.start < n:
            raise QlabError(f"start posture {self.start} not in [0, {n})")
        self.rebase_every = int(rebase_every)
        self.max_episode_steps = max_episode_steps
        self.world = World(self.robot, terrain=terrain, config=world_config or WorldConfig())
        self.observation_space = spaces.Discrete(n)
        self.action_space = spaces.Discrete(n)
        self._state = self.start
        self._t = 0

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """Settle the robot in the start posture at the origin."""
        super().reset(seed=seed)
        s = int(options["state"]) if options and "state" in options else self.start
        self.world.settle(s)
        self._state = s
        self._t = 0
        return s, {}

    def step(self, action):
        """Execute the transition to posture ``action`` and measure it."""
        a = int(action)
        if not self.action_space.contains(a):
            raise QlabError(f"action {action!r} is outside Discrete({self.action_space.n})")
        rec = self.world.execute(a)
        self._t += 1
        physical = float(getattr(rec, self.measure))
        failed = bool(rec.failed)
        reward = 0.0 if failed else physical / self.scale
        self._state = a
        if self.rebase_every and self._t % self.rebase_every == 0 and not failed:
            self.world.rebase()
        truncated = self.max_episode_steps is not None and self._t >= self.max_episode_steps
        return a, reward, failed, bool(truncated), {"physical": physical, "failed": failed}

    def close(self):
        """Release the PyBullet client."""
        world = getattr(self, "world", None)
        if world is not None:
            world.close()
            self.world = None


# ============================================================================ agents


def q_learning_env(
    env: gym.Env,
    config: LearnerConfig = LearnerConfig(),  # noqa: B008
    *,
    steps: int,
    seed=0,
) -> tuple[np.ndarray, float]:
    """Random-policy Q-learning (seed 001 eq. (1)) against any Discrete/Discrete environment.

    The on-line baseline: the same algorithm and random stream as the compiled off-line loop
    (:func:`lab.learners.learn`), but every reward comes from ``env.step``, so with a
    :class:`DatabaseEnv` it reproduces the off-line result exactly and with an
    :class:`OnlineEnv` it pays for a simulated transition per step.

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
    """Register ``qlab/Database-v0`` and ``qlab/Online-v0`` with Gymnasium (idempotent)."""
    for env_id, entry in (
        ("qlab/Database-v0", "lab.envs:DatabaseEnv"),
        ("qlab/Online-v0", "lab.envs:OnlineEnv"),
    ):
        if env_id not in gym.registry:
            gym.register(id=env_id, entry_point=entry)
