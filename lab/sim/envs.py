"""The Gymnasium environments that need PyBullet: the on-line one, and database envs that render.

:class:`OnlineEnv` executes every step's transition in the PyBullet world: the twin of
:class:`qlab.offline.envs.DatabaseEnv` with the same spaces and reward scale, so an agent can run
on either; this is the "conventional method with a robotic simulator" that the reward-database
method replaces, used by the on-line baseline and its benchmark.

:class:`DatabaseEnv` is the off-line environment of a reward database, unchanged, that can also
draw the robot in its current posture (``render_mode="rgb_array"``), from the robot description,
terrain and world settings stored in the database. It is what the registered database ids make.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from qlab.errors import QlabError
from qlab.offline.envs import DatabaseEnv as _TableEnv
from qlab.offline.mdp import DEFAULT_REWARD
from qlab.robots import load_robot
from qlab.sim.world import World, WorldConfig
from qlab.units import REWARD_MEASURE as _MEASURE  # noqa: E402
from qlab.units import home_posture  # noqa: E402

__all__ = ["OnlineEnv", "DatabaseEnv", "PostureRenderer", "RENDER_SIZE"]

RENDER_SIZE = (320, 240)  # (width, height) of an environment's frame, pixels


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
        robot: robot name or :class:`qlab.robots.RobotSpec`.
        terrain: terrain name.
        reward: "rx", "ry" or "ryaw".
        db: a database (object, path or name) whose reward scale normalises the measurements
            (or pass ``scale``).
        scale: physical units per reward 1.0 (overrides ``db``).
        raw: reward in raw physical units.
        start: start posture id (default: the one closest to all joints at 0).
        world_config: a :class:`qlab.sim.world.WorldConfig`.
        rebase_every: steps between rebases (0: never).
        max_episode_steps: truncation length (None: never; the registered ids truncate through
            Gymnasium's ``TimeLimit``).
        render_mode: None or "rgb_array" (a frame of the robot from qlab's own renderer).
        db_dir: a folder searched first for a database given by name.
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
        db_dir=None,
    ):
        if render_mode not in (None, "rgb_array"):
            raise QlabError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        self.render_mode = render_mode
        if db is not None and not hasattr(db, "scale"):
            from qlab.formats import reward_db
            from qlab.formats.catalog import find_database

            db = reward_db.read(find_database(db, db_dir=db_dir))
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
        from qlab.sim.replay import snapshot

        return snapshot(self.world, *RENDER_SIZE)

    def close(self):
        """Release the PyBullet client."""
        world = getattr(self, "world", None)
        if world is not None:
            world.close()
            self.world = None


class PostureRenderer:
    """Frames of a database's robot resting in a posture, drawn from what the database stores.

    The robot is rebuilt from the robot files stored in the database (the built-in robot of its
    name for a version-1 file), on the terrain and with the world settings it was built with, and
    settled in the posture at the origin; each posture is drawn once and then cached.
    """

    def __init__(self, db, width: int = RENDER_SIZE[0], height: int = RENDER_SIZE[1]):
        from qlab.sim.replay import _resolve

        self.robot, self.terrain, self.config, _, self.notes = _resolve(db, None, None)
        self.width, self.height = int(width), int(height)
        self._frames: dict[int, np.ndarray] = {}

    def __call__(self, posture: int) -> np.ndarray:
        """The frame (height, width, 3, uint8) of the robot at rest in ``posture``."""
        from qlab.sim.replay import snapshot

        p = int(posture)
        if p not in self._frames:
            world = World(self.robot, terrain=self.terrain, config=self.config)
            try:
                world.settle(p)
                self._frames[p] = snapshot(world, self.width, self.height)
            finally:
                world.close()
        return self._frames[p].copy()


class DatabaseEnv(_TableEnv):
    """The off-line environment of a reward database, which can draw its robot.

    Everything but rendering is :class:`qlab.offline.envs.DatabaseEnv` (rewards looked up, no
    simulation). With ``render_mode="rgb_array"``, :meth:`render` returns a frame of the robot at
    rest in the current posture, rebuilt from the robot description stored in the database.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 4}

    def __init__(self, db, reward: str = DEFAULT_REWARD, *, render_mode: str | None = None, **kwargs):
        super().__init__(db, reward, render_mode=render_mode, **kwargs)
        self._renderer = PostureRenderer(self.db) if render_mode == "rgb_array" else None

    def render(self):
        """An RGB frame (H, W, 3) of the robot resting in the current posture, or None without a render mode."""
        if self._renderer is None:
            return None
        return self._renderer(self._state)
