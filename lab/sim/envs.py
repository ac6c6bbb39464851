"""The on-line Gymnasium environment: every step executes the transition in the PyBullet world.

The twin of :class:`lab.offline.envs.DatabaseEnv` with the same spaces and reward scale, so an
agent can run on either; this is the "conventional method with a robotic simulator" that the
reward-database method replaces, used by the on-line baseline and its benchmark.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from lab.errors import QlabError
from lab.offline.mdp import DEFAULT_REWARD
from lab.robots import load_robot
from lab.sim.world import World, WorldConfig
from lab.units import REWARD_MEASURE as _MEASURE  # noqa: E402
from lab.units import home_posture  # noqa: E402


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
    The straight / level posture, settled at the origin of a freshly built world: ``reset``
    rebuilds the whole simulation, so an episode never depends on the one before.

    ## Episode End
    Terminated on a failed transition; truncated after ``max_episode_steps``. The robot is put
    back at the origin (``world.rebase()``) every ``rebase_every`` steps so it never leaves
    the plane; the posture is kept.

    Args:
        robot: robot name or :class:`lab.robots.RobotSpec`.
        terrain: terrain name.
        reward: "rx", "ry" or "ryaw".
        db: a database (object, path or name) whose reward scale normalises the measurements
            (or pass ``scale``).
        scale: physical units per reward 1.0 (overrides ``db``).
        raw: reward in raw physical units.
        start: start posture id (default: the one closest to all joints at 0).
        world_config: a :class:`lab.sim.world.WorldConfig`.
        rebase_every: steps between rebases (0: never).
        max_episode_steps: truncation length (None: never; the registered ids truncate through
            Gymnasium's ``TimeLimit``).
        render_mode: None or "rgb_array" (a frame of the robot from qlab's own renderer).
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 4}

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
        render_mode: str | None = None,
    ):
        if render_mode not in (None, "rgb_array"):
            raise QlabError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        self.render_mode = render_mode
        if db is not None and not hasattr(db, "scale"):
            from lab.formats import reward_db
            from lab.formats.catalog import find_database

            db = reward_db.read(find_database(db))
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
        self.start = home_posture(postures) if start is None else int(start)
        if not 0 <= self.start < n:
            raise QlabError(f"start posture {self.start} not in [0, {n})")
        self.rebase_every = int(rebase_every)
        self.max_episode_steps = max_episode_steps
        self._terrain, self._world_config = terrain, world_config or WorldConfig()
        self.world = World(self.robot, terrain=terrain, config=self._world_config)
        self.observation_space = spaces.Discrete(n)
        self.action_space = spaces.Discrete(n)
        self._state = self.start
        self._t = 0

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """Rebuild the world and settle the robot in the start posture at the origin."""
        super().reset(seed=seed)
        s = int(options["state"]) if options and "state" in options else self.start
        if not 0 <= s < self.observation_space.n:
            raise QlabError(f"reset state {s} is not a posture id in [0, {self.observation_space.n})")
        self.world.close()
        self.world = World(self.robot, terrain=self._terrain, config=self._world_config)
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

    def render(self):
        """An RGB frame (H, W, 3) of the robot in its current pose, or None without a render mode."""
        if self.render_mode != "rgb_array":
            return None
        from lab.sim.replay import RenderConfig, render_poses

        return render_poses(self.world, [self.world.pose()], RenderConfig(width=320, height=240))[0]

    def close(self):
        """Release the PyBullet client."""
        world = getattr(self, "world", None)
        if world is not None:
            world.close()
            self.world = None
