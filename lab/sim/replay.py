"""Replay a motion form in PyBullet and compare the travel with the database's prediction.

A motion form ([Hara], 4.2) is a cycle of postures, e.g. ``(2, 14, 20)``. Replaying it
settles the robot in the form's first posture and then commands the form's postures cyclically,
one transition per step, for ``steps`` transitions: for the form ``(a, b, c)`` the executed
sequence is ``a -> b -> c -> a -> b -> ...``. This is the check [Hara] makes with its real
robots (Fig. 11, 15, 16: 20-step cumulative travel and trajectories of the learned forms).

What is measured (decisions documented once, here):

- **Trajectory of the centre.** The robot's centre of mass (the paper tracked
  an LED at the centre) in the plane frame after each step: ``x``, ``y`` (mm, relative to the
  settled start) and the heading ``yaw`` (deg, counter-clockwise from +x, unwrapped). Row 0 is
  the settled start. The plane frame's +x is the heading the robot is settled in; on the slopes
  +x points up the plane for "uphill" and down it for "downhill" (slopes tilt gravity, the plane
  stays level, so x and y are along the plane).
- **Travel per step.** The *net* displacement of the centre over the replay, projected on a
  direction fixed in the plane (``along_deg``, default 0 = +x, the start heading), divided by
  the number of steps: ``(x_N cos(phi) + y_N sin(phi)) / N`` in mm/step. Net, not path length,
  so that sideways wobble is not progress and slipping back down a slope counts negative
  (Fig. 11). For the caterpillar and the starfish's +x forms this is the displacement along +x
  per step; both components are always reported too (``mm_per_step_xy``), and the direction
  reached, ``atan2(y_N, x_N)`` in degrees (Fig. 16).
- **Prediction.** The database's mean measures of the same transitions, dead-reckoned: each
  ``mean dx, dy`` (mm, heading frame at the start of the transition) is rotated by the predicted
  heading and added, and the heading turns by ``mean dyaw``. The prediction starts from the
  measured settled heading. With negligible turning this is the learner's ``mm_per_step`` of the
  form (mean of ``mean dx`` over the cycle) when N is a whole number of cycles.
- Physics is the database's: its ``config["world"]`` settings, no rig noise (the database
  averaged noisy repeats; the replay is one clean rollout). No rebasing: the plane is large.
  Settings read from a file are validated like ones given in code (:func:`checked_world_config`),
  including that a transition and a settle each take at most ``MAX_CAP_STEPS`` simulation steps,
  so every loop of a replay is bounded.
- The robot and terrain are the database's own: the robot.toml and URDF stored in it at build
  time and its terrain parameters (format version 2). A built-in robot or terrain of the same
  name that differs is not used; the result carries a warning saying so. A version-1 database
  (no stored robot) falls back to the built-in robot of its name, with a warning if that robot's
  files are not the ones the database was built with.
- A transition the world flags as failed (robot flipped, simulation diverged) ends the replay;
  ``completed_steps`` says how many transitions were measured and travel per step is over those.

Public API:

- ``replay(db_or_robot, motion_form, *, terrain=None, steps=20, world_config=None,
  along_deg=0.0, render=None) -> ReplayResult``
- ``RenderConfig(width=320, height=240, fps=4, trail=True, realtime=False)``: frames for a GIF,
  rendered with PyBullet's TinyRenderer (no display needed) with a fixed camera framing the whole
  trajectory: one frame per step at rest, or with ``realtime`` frames 1/fps s of simulated time
  apart during the motion too (recorded through ``World.execute(observer=...)``, read-only, so a
  rendered replay measures exactly what an unrendered one does).
- ``write_gif(frames, path, *, fps=4) -> Path``: an animated GIF (Pillow), written atomically.
- ``predict(db, sequence, *, yaw0_deg=0.0) -> np.ndarray``: dead-reckoned (N+1, 3) trajectory.

Example:
    >>> from qlab.formats import reward_db
    >>> res = replay(reward_db.read("databases/caterpillar-flat.h5"), (2, 14, 20))
    >>> round(res.mm_per_step, 1), round(res.predicted_mm_per_step, 1)
"""

from __future__ import annotations

import io
import math
import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from qlab.errors import QlabError
from qlab.formats import h5io
from qlab.offline.evaluation import history_steps, predict  # noqa: F401  (the dead reckoning lives off-line)
from qlab.robots import RobotSpec, builtin_robots, load_robot, load_robot_from_text
from qlab.sim.world import Pose, World, WorldConfig
from qlab.terrains import Surface, Terrain, load_terrain, terrain_names
from qlab.units import direction_deg, wrap_deg

__all__ = [
    "MAX_CAP_STEPS",
    "MAX_FRAME_BYTES",
    "MAX_STEPS",
    "RenderConfig",
    "ReplayResult",
    "checked_world_config",
    "database_robot",
    "database_terrain",
    "predict",
    "replay",
    "snapshot",
    "write_gif",
]

MAX_STEPS = 10_000  # transitions; a guard against typos, far beyond any study's needs
MAX_CAP_STEPS = 100_000  # simulation steps of one transition or settle (default 480 and 720)
MAX_FRAME_BYTES = 2 * 1024**3  # bytes of GIF frames a replay may hold in memory (worst case, checked up front)
MAX_ALONG_DEG = 360.0  # |along_deg| beyond one turn is a typo, not a direction


def checked_world_config(settings: dict | WorldConfig, *, stored: bool = False) -> WorldConfig:
    """World settings (a dict of fields, or a WorldConfig) validated for use.

    A dict is read as overrides of today's defaults, or with ``stored=True`` as the full table a
    database or checkpoint stored (:meth:`WorldConfig.from_dict`: settings stored before the
    converged numerics keep their own defaults).

    Besides :class:`WorldConfig`'s own checks, the time caps must fit ``MAX_CAP_STEPS``
    simulation steps (``transition_cap / time_step`` and ``settle_cap / time_step``): a
    stored time step of 1e-12 s would otherwise make one transition run for days.

    Raises:
        QlabError: an unknown or malformed setting, or caps beyond ``MAX_CAP_STEPS`` steps.
    """
    if isinstance(settings, WorldConfig):
        cfg = settings
    else:
        if not isinstance(settings, dict):
            raise QlabError(f"world settings must be a table of WorldConfig fields, got {type(settings).__name__}")
        try:
            cfg = WorldConfig.from_dict(settings) if stored else WorldConfig(**settings)
        except (TypeError, ValueError) as exc:
            raise QlabError(f"world settings do not fit this qlab: {h5io.one_line(exc)}") from None
    for cap in ("transition_cap", "settle_cap"):
        steps = getattr(cfg, cap) / cfg.time_step
        if not steps <= MAX_CAP_STEPS:
            raise QlabError(
                f"world settings: {cap} {getattr(cfg, cap):g} s at time_step {cfg.time_step:g} s is {steps:.3g} "
                f"simulation steps, more than {MAX_CAP_STEPS}"
            )
    return cfg


@dataclass(frozen=True)
class RenderConfig:
    """How to render a replay into frames (PyBullet TinyRenderer, software, no display)."""

    width: int = 320  # px
    height: int = 240  # px
    fps: float = 4.0  # frames per second of the GIF
    trail: bool = True  # draw a small marker at the centre after every step
    realtime: bool = False  # frames during the motion, 1/fps s of simulated time apart (else one per step)
    overlay: bool = True  # write the step, the simulated time and the terrain on every frame

    def __post_init__(self):
        for name in ("width", "height"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or not 16 <= v <= 2048:
                raise QlabError(f"render {name} must be an integer in 16..2048 px, got {v!r}")
        if not (isinstance(self.fps, int | float) and math.isfinite(self.fps) and 0 < self.fps <= 60):
            raise QlabError(f"render fps must be in (0, 60], got {self.fps!r}")


@dataclass(frozen=True, eq=False)
class ReplayResult:
    """What replaying a motion form did, and what the database predicted.

    Attributes:
        robot: robot name.
        terrain: terrain name the replay ran on.
        database_terrain: terrain of the database the prediction comes from ("" without one).
        motion_form: the form's posture ids, in cycle order.
        postures: (N+1,) posture ids: the settled start, then the target of each step.
        trajectory: (K+1, 3) float64: x (mm), y (mm), yaw (deg) of the centre after each of the
            K completed steps, plane frame, x and y relative to the settled start; row 0 is the
            settled start.
        predicted: (N+1, 3) float64, the same from the database's means (dead-reckoned), or
            None when replaying a bare robot.
        transitions: the world's record of every completed step (heading-frame dx, dy in mm,
            dyaw and tilt in deg, steps, flags).
        along_deg: direction (deg, counter-clockwise from +x) travel per step is measured along.
        steps: transitions requested (N).
        completed_steps: transitions measured (K); less than N only after a failed transition.
        failure: flag names of the failed transition that ended the replay ("" if none).
        world_config: the physics settings used.
        frames: rendered RGB frames ((H, W, 3) uint8) if a RenderConfig was given.
    """

    robot: str
    terrain: str
    database_terrain: str
    motion_form: tuple[int, ...]
    postures: np.ndarray
    trajectory: np.ndarray
    predicted: np.ndarray | None
    transitions: tuple
    along_deg: float
    steps: int
    completed_steps: int
    failure: str
    world_config: dict
    frames: list[np.ndarray] = field(default_factory=list, repr=False)
    warnings: tuple[str, ...] = ()  # e.g. a built-in robot of the same name differs from the stored one
    history_steps: int = 0  # predicted steps that took a measured (previous, current, next) triple

    @property
    def travel_mm(self) -> tuple[float, float]:
        """Net displacement (x, y) of the centre over the completed steps (mm, plane frame)."""
        return float(self.trajectory[-1, 0]), float(self.trajectory[-1, 1])

    @property
    def mm_per_step_xy(self) -> tuple[float, float]:
        """Net displacement per completed step along +x and +y (mm/step)."""
        k = max(self.completed_steps, 1)
        x, y = self.travel_mm
        return x / k, y / k

    @property
    def mm_per_step(self) -> float:
        """Net displacement per completed step along ``along_deg`` (mm/step)."""
        return _along(self.mm_per_step_xy, self.along_deg)

    @property
    def direction_deg(self) -> float:
        """Direction of the net displacement, atan2(y, x) in degrees in [0, 360)."""
        return _direction(*self.travel_mm)

    @property
    def predicted_travel_mm(self) -> tuple[float, float] | None:
        """Predicted net displacement (x, y) over the same completed steps (mm)."""
        if self.predicted is None:
            return None
        row = self.predicted[self.completed_steps]
        return float(row[0]), float(row[1])

    @property
    def predicted_mm_per_step_xy(self) -> tuple[float, float] | None:
        """Predicted net displacement per step along +x and +y (mm/step)."""
        t = self.predicted_travel_mm
        if t is None:
            return None
        k = max(self.completed_steps, 1)
        return t[0] / k, t[1] / k

    @property
    def predicted_mm_per_step(self) -> float | None:
        """Predicted travel per step along ``along_deg`` (mm/step)."""
        xy = self.predicted_mm_per_step_xy
        return None if xy is None else _along(xy, self.along_deg)

    @property
    def predicted_direction_deg(self) -> float | None:
        """Direction of the predicted net displacement (deg in [0, 360))."""
        t = self.predicted_travel_mm
        return None if t is None else _direction(*t)

    @property
    def relative_error(self) -> float | None:
        """(measured - predicted) / |predicted| travel per step; None if no prediction or it is 0."""
        p = self.predicted_mm_per_step
        if p is None or p == 0.0:
            return None
        return (self.mm_per_step - p) / abs(p)

    def cumulative_travel(self) -> np.ndarray:
        """(K+1,) travel along ``along_deg`` after each step (mm), 0 at the start (Fig. 11)."""
        a = math.radians(self.along_deg)
        return self.trajectory[:, 0] * math.cos(a) + self.trajectory[:, 1] * math.sin(a)

    def predicted_cumulative_travel(self) -> np.ndarray | None:
        """(N+1,) predicted travel along ``along_deg`` after each step (mm)."""
        if self.predicted is None:
            return None
        a = math.radians(self.along_deg)
        return self.predicted[:, 0] * math.cos(a) + self.predicted[:, 1] * math.sin(a)

    def to_dict(self) -> dict:
        """Plain JSON-able dict (finite numbers; None where there is no prediction)."""
        pred = self.predicted_travel_mm
        pxy = self.predicted_mm_per_step_xy
        xy = self.mm_per_step_xy
        return {
            "robot": self.robot,
            "terrain": self.terrain,
            "database_terrain": self.database_terrain,
            "motion_form": list(self.motion_form),
            "steps": self.steps,
            "completed_steps": self.completed_steps,
            "failure": self.failure,
            "along_deg": self.along_deg,
            "mm_per_step": self.mm_per_step,
            "mm_per_step_xy": {"x": xy[0], "y": xy[1]},
            "travel_mm": {"x": self.travel_mm[0], "y": self.travel_mm[1]},
            "direction_deg": self.direction_deg,
            "predicted_mm_per_step": self.predicted_mm_per_step,
            "predicted_history_steps": self.history_steps,
            "predicted_mm_per_step_xy": None if pxy is None else {"x": pxy[0], "y": pxy[1]},
            "predicted_travel_mm": None if pred is None else {"x": pred[0], "y": pred[1]},
            "predicted_direction_deg": self.predicted_direction_deg,
            "relative_error": self.relative_error,
            "postures": [int(p) for p in self.postures],
            "trajectory": [{"x": float(x), "y": float(y), "yaw": float(w)} for x, y, w in self.trajectory],
            "predicted_trajectory": None
            if self.predicted is None
            else [{"x": float(x), "y": float(y), "yaw": float(w)} for x, y, w in self.predicted],
            "transitions": [t.to_dict() for t in self.transitions],
            "warnings": list(self.warnings),
        }


def _along(xy: tuple[float, float], along_deg: float) -> float:
    a = math.radians(along_deg)
    return xy[0] * math.cos(a) + xy[1] * math.sin(a)


_direction = direction_deg


def _check_form(motion_form: Sequence[int], n_states: int) -> tuple[int, ...]:
    if isinstance(motion_form, str | bytes) or not isinstance(motion_form, Sequence | np.ndarray):
        raise QlabError(f"a motion form is a sequence of posture ids, got {motion_form!r}")
    form = []
    for p in motion_form:
        if isinstance(p, bool) or not isinstance(p, int | np.integer) or not 0 <= int(p) < n_states:
            raise QlabError(f"motion form posture {p!r} is not a posture id in 0..{n_states - 1}")
        form.append(int(p))
    if not form:
        raise QlabError("a motion form needs at least one posture")
    return tuple(form)


def _sequence(form: tuple[int, ...], steps: int) -> np.ndarray:
    """(steps+1,) posture ids: the first posture, then the form cyclically."""
    return np.array([form[k % len(form)] for k in range(steps + 1)], dtype=np.int64)


def database_robot(db) -> tuple[RobotSpec, list[str]]:
    """The robot a database was built with, and warnings about it.

    Rebuilt from the robot files stored in the database; a version-1 database (none stored)
    falls back to the built-in robot of its name.

    Raises:
        QlabError: the stored files do not load or do not match the database's ``urdf_sha256``,
            or (version 1) there is no built-in robot of that name.
    """
    notes: list[str] = []
    stored_sha = str(db.attrs.get("urdf_sha256", ""))
    if db.robot_files:
        from qlab.formats.reward_db import ROBOT_DESCRIPTION

        files = dict(db.robot_files)
        toml = files.pop(ROBOT_DESCRIPTION)
        robot = load_robot_from_text(toml, files)
        if robot.urdf_sha256 != stored_sha:
            raise QlabError(f"the robot files stored in the database do not match its urdf_sha256 ({db.robot!r})")
        if robot.name in builtin_robots() and load_robot(robot.name).urdf_sha256 != stored_sha:
            notes.append(
                f"the built-in robot {robot.name!r} differs from the one this database was built with; "
                "replaying the stored one"
            )
        return robot, notes
    if db.robot not in builtin_robots():
        raise QlabError(
            f"the database stores no robot files (format version {db.attrs.get('format_version')}) and there is "
            f"no built-in robot {db.robot!r}; rebuild it with this qlab"
        )
    robot = load_robot(db.robot)
    if robot.urdf_sha256 != stored_sha:
        notes.append(
            f"the database stores no robot files and the built-in robot {db.robot!r} is not the one it was built "
            "with (its files changed); the replay may not match the prediction"
        )
    return robot, notes


def database_terrain(db) -> tuple[Terrain, list[str]]:
    """The terrain a database was built on (its stored parameters, else the built-in of its name)."""
    notes: list[str] = []
    spec = db.attrs.get("terrain_spec")
    if isinstance(spec, dict):
        try:
            terrain = Terrain(**{**spec, "surface": Surface(**spec["surface"])})
        except (KeyError, TypeError, ValueError) as exc:
            raise QlabError(f"the database's terrain parameters do not fit this qlab: {h5io.one_line(exc)}") from None
        if terrain.name in terrain_names() and load_terrain(terrain.name) != terrain:
            notes.append(
                f"the built-in terrain {terrain.name!r} differs from the one this database was built on; "
                "replaying on the stored one"
            )
        return terrain, notes
    return load_terrain(db.terrain), notes


def _resolve(db_or_robot, terrain, world_config):
    """(robot spec, terrain, world config, database or None, warnings)."""
    from qlab.formats import reward_db

    db = None
    if isinstance(db_or_robot, reward_db.RewardDatabase):
        db = db_or_robot
    elif isinstance(db_or_robot, str | os.PathLike) and Path(db_or_robot).suffix in (".h5", ".hdf5"):
        db = reward_db.read(db_or_robot)
    if db is None:
        if not isinstance(db_or_robot, RobotSpec | str | os.PathLike):
            raise QlabError(f"replay needs a reward database or a robot, got {type(db_or_robot).__name__}")
        robot = db_or_robot if isinstance(db_or_robot, RobotSpec) else load_robot(db_or_robot)
        cfg = checked_world_config(world_config or WorldConfig())
        return robot, load_terrain(terrain or "flat"), cfg, None, []
    robot, notes = database_robot(db)
    if robot.n_postures != db.n_states:
        raise QlabError(f"database has {db.n_states} postures, robot {robot.name!r} has {robot.n_postures}")
    if world_config is None:
        cfg = checked_world_config(db.attrs.get("config", {}).get("world", {}), stored=True)
    else:
        cfg = checked_world_config(world_config)
    if terrain is None:
        terr, more = database_terrain(db)
        notes += more
    else:
        terr = load_terrain(terrain)
    return robot, terr, cfg, db, notes


def replay(
    db_or_robot,
    motion_form: Sequence[int],
    *,
    terrain: str | Terrain | None = None,
    steps: int = 20,
    world_config: WorldConfig | None = None,
    along_deg: float = 0.0,
    render: RenderConfig | None = None,
) -> ReplayResult:
    """Execute a motion form cyclically in PyBullet from a settled start in its first posture.

    Args:
        db_or_robot: a :class:`qlab.formats.reward_db.RewardDatabase` or the path of one (its robot, its
            terrain and its world settings are used, and its means give the prediction), or a
            robot (name, robot.toml path or :class:`RobotSpec`; no prediction).
        motion_form: posture ids of the cycle, in order; the first is the start posture.
        terrain: terrain to replay on (default: the database's; "flat" for a bare robot).
        steps: transitions to execute ([Hara] Fig. 11 uses 20).
        world_config: physics settings (default: the database's ``config["world"]``).
        along_deg: direction travel per step is measured along (deg counter-clockwise from +x,
            the start heading).
        render: if given, frames for a GIF are rendered after the replay (see RenderConfig).

    Returns:
        A :class:`ReplayResult`.

    Raises:
        QlabError: a bad form, step count, direction or database; a settle that fails.
    """
    if isinstance(steps, bool) or not isinstance(steps, int | np.integer) or not 1 <= steps <= MAX_STEPS:
        raise QlabError(f"transitions must be an integer in 1..{MAX_STEPS}, got {steps!r}")
    steps = int(steps)
    if not (isinstance(along_deg, int | float) and math.isfinite(along_deg) and abs(along_deg) <= MAX_ALONG_DEG):
        raise QlabError(f"along_deg must be a number of degrees in -360..360, got {along_deg!r}")
    robot, terr, cfg, db, notes = _resolve(db_or_robot, terrain, world_config)
    form = _check_form(motion_form, robot.n_postures)
    seq = _sequence(form, steps)
    if render is not None:
        _check_frame_budget(render, cfg, steps)

    traj = np.zeros((steps + 1, 3))
    records = []
    failure = ""
    with World(robot, terr, cfg) as world:
        start = world.settle(int(seq[0]))
        if start.failed:
            raise QlabError(f"settling {robot.name} in posture {seq[0]} failed ({', '.join(start.flag_names)})")
        com0 = world.center_of_mass().copy()
        heading = world.heading_deg()
        yaw = heading
        traj[0] = (0.0, 0.0, yaw)
        poses = [world.pose()]
        labels = [(0, 0.0)]  # (transition, simulated seconds) of every recorded pose
        sim = {"steps": 0}
        observer = None
        if render is not None and render.realtime:
            frame_steps = max(1, int(round(1.0 / (render.fps * cfg.time_step))))
            clock = {"base": 0, "next": frame_steps, "k": 1}

            def observer(steps_in_transition: int) -> None:
                # read-only: records where the robot is; never touches the simulation
                if clock["base"] + steps_in_transition >= clock["next"]:
                    poses.append(world.pose(at_rest=False))
                    labels.append((clock["k"], (clock["base"] + steps_in_transition) * cfg.time_step))
                    clock["next"] += frame_steps

        for k in range(1, steps + 1):
            if observer is not None:
                clock["k"] = k
            rec = world.execute(int(seq[k]), observer=observer)
            sim["steps"] += rec.steps
            if observer is not None:
                clock["base"] += rec.steps
            if rec.failed:
                failure = ",".join(rec.flag_names)
                break
            records.append(rec)
            com = world.center_of_mass()
            new_heading = world.heading_deg()
            yaw += wrap_deg(new_heading - heading)
            heading = new_heading
            d = (com - com0) * 1000.0  # m -> mm
            traj[k] = (d[0], d[1], yaw)
            poses.append(world.pose())
            labels.append((k, sim["steps"] * cfg.time_step))
        completed = len(records)
        traj = traj[: completed + 1]
        if not np.isfinite(traj).all():
            raise QlabError("the simulation diverged during the replay (non-finite centre)")
        frames = render_poses(world, poses, render) if render is not None else []
        if render is not None and render.overlay:
            where = f"{terr.name} ({terr.slope_deg:+g} deg)" if terr.slope_deg else terr.name
            frames = [
                _overlay(f, f"step {k}/{steps}  t = {t:5.2f} s  {where}")
                for f, (k, t) in zip(frames, labels, strict=True)
            ]

    predicted = predict(db, seq, yaw0_deg=traj[0, 2]) if db is not None else None
    return ReplayResult(
        robot=robot.name,
        terrain=terr.name,
        database_terrain=db.terrain if db is not None else "",
        motion_form=form,
        postures=seq,
        trajectory=traj,
        predicted=predicted,
        transitions=tuple(records),
        along_deg=float(along_deg),
        steps=steps,
        completed_steps=completed,
        failure=failure,
        world_config=cfg.to_dict(),
        frames=frames,
        warnings=tuple(notes),
        history_steps=history_steps(db, seq) if db is not None else 0,
    )


def _check_frame_budget(render: RenderConfig, cfg: WorldConfig, steps: int) -> None:
    """Refuse up front a rendering whose frames could exceed ``MAX_FRAME_BYTES`` in the worst case."""
    frames = steps + 1
    if render.realtime:
        frame_steps = max(1, int(round(1.0 / (render.fps * cfg.time_step))))
        frames += steps * (int(math.ceil(cfg.transition_cap / cfg.time_step)) // frame_steps + 1)
    need = frames * render.width * render.height * 3
    if need > MAX_FRAME_BYTES:
        raise QlabError(
            f"a GIF of {steps} steps at {render.width}x{render.height} px could need {need / 1024**3:.1f} GiB of "
            f"frames (limit {MAX_FRAME_BYTES / 1024**3:g} GiB); use fewer steps, one frame per step or a smaller size"
        )


# ----- rendering ---------------------------------------------------------------------------
def _camera(world: World, coms: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """(eye, target, up, distance) of a fixed camera framing the points ``coms`` (m)."""
    lo, hi = coms.min(axis=0), coms.max(axis=0)
    target = (lo + hi) / 2.0
    extent = float(max(hi[0] - lo[0], hi[1] - lo[1]))  # m
    distance = 0.55 + 1.3 * extent  # m: the robot (~0.25 m) and its whole path stay in view
    g = np.asarray(world.terrain.gravity(1.0))
    up = -g / np.linalg.norm(g)
    a = math.radians(world.terrain.slope_deg)
    if a:  # a slope: from the side and nearly level, so the ground runs across the frame at the slope's angle
        yaw, pitch = math.radians(-90.0), math.radians(9.0)
    else:
        yaw, pitch = math.radians(-90.0 + 20.0), math.radians(35.0)  # camera at -y (right side), looking down
    eye_dir = np.array([math.cos(pitch) * math.cos(yaw), math.cos(pitch) * math.sin(yaw), math.sin(pitch)])
    # express the camera offset in the terrain's frame (tilted like gravity) so a slope looks tilted
    rot = np.array([[math.cos(a), 0.0, math.sin(a)], [0.0, 1.0, 0.0], [-math.sin(a), 0.0, math.cos(a)]])
    return target + distance * (rot @ eye_dir), target, up, distance


def _ground_ticks(world: World, target: np.ndarray, distance: float) -> None:
    """Ground marks every 50 mm around ``target``, so that travel is visible against the plain plane."""
    half = 0.5 * distance
    gx = np.arange(math.floor((target[0] - half) / 0.05), math.ceil((target[0] + half) / 0.05) + 1) * 0.05
    gy = np.arange(math.floor((target[1] - half) / 0.05), math.ceil((target[1] + half) / 0.05) + 1) * 0.05
    for x in gx:
        for y in gy:
            world.add_marker("tick", (x, y, 0.0002))


def render_poses(world: World, poses: list[Pose], cfg: RenderConfig) -> list[np.ndarray]:
    """Render one frame per recorded pose with a fixed camera framing the whole trajectory.

    Poses are recorded after every step, and during the motion when ``cfg.realtime``.

    Runs after the replay is measured: the robot is put back into each recorded pose (no
    physics step), so rendering never changes what was measured. The camera's up vector is the
    terrain's "up" (against gravity), so a slope looks like a slope.
    """
    eye, target, up, distance = _camera(world, np.array([p.com for p in poses]))
    _ground_ticks(world, target, distance)
    frames = []
    from tqdm import tqdm

    bar = tqdm(poses, desc="rendering", unit="frame", disable=None, leave=False)  # on a terminal only
    for i, pose in enumerate(bar):
        world.set_pose(pose)
        if cfg.trail and pose.at_rest:
            world.add_marker("start" if i == 0 else "trail", (pose.com[0], pose.com[1], 0.004))
        frames.append(world.render(cfg.width, cfg.height, eye=eye, target=target, up=up))
    return frames


def snapshot(world: World, width: int = 320, height: int = 240) -> np.ndarray:
    """One frame (height, width, 3, uint8) of the robot as it is now, framed on its centre of mass.

    Reads the world and draws it; it steps nothing, so it never changes a measurement. The ground
    marks are laid once per world (a camera that follows the robot over many calls adds no bodies).
    """
    pose = world.pose()
    eye, target, up, distance = _camera(world, np.array([pose.com]))
    laid = getattr(world, "_snapshot_ticks", None)
    if laid is None or np.linalg.norm(np.asarray(laid) - target[:2]) > 0.25 * distance:
        _ground_ticks(world, target, distance)
        world._snapshot_ticks = tuple(target[:2])
    return world.render(width, height, eye=eye, target=target, up=up)


def _overlay(frame: np.ndarray, text: str) -> np.ndarray:
    """The frame with ``text`` in its top-left corner on a light band, in a font sized to the frame.

    Pillow's scalable default font at about 1/22 of the frame's height (at least 14 px), so the
    overlay reads at the GIF's own size; the bitmap default where Pillow has no FreeType.
    """
    from PIL import Image, ImageDraw, ImageFont

    img = Image.fromarray(np.asarray(frame, dtype=np.uint8))
    draw = ImageDraw.Draw(img)
    size = max(14, img.height // 22)
    try:
        font = ImageFont.load_default(size=size)
    except (TypeError, OSError, ImportError):  # an old Pillow or one without FreeType
        font = ImageFont.load_default()
    box = draw.textbbox((6, 4), text, font=font)
    draw.rectangle((box[0] - 4, box[1] - 3, box[2] + 4, box[3] + 3), fill=(255, 255, 255))
    draw.text((6, 4), text, fill=(20, 20, 20), font=font)
    return np.asarray(img)


def write_gif(frames: Sequence[np.ndarray], path: str | os.PathLike, *, fps: float = 4.0) -> Path:
    """Write RGB frames as a looping animated GIF (Pillow), atomically and durably.

    Args:
        frames: (H, W, 3) uint8 arrays, all the same size.
        path: output file.
        fps: frames per second.

    Returns:
        The path written.
    """
    from PIL import Image

    if not frames:
        raise QlabError("no frames to write")
    if not (isinstance(fps, int | float) and math.isfinite(fps) and fps > 0):
        raise QlabError(f"fps must be a positive number, got {fps!r}")
    path = Path(path)
    images = [Image.fromarray(np.asarray(f, dtype=np.uint8)) for f in frames]
    duration = max(20, int(round(1000.0 / fps)))  # ms per frame
    last_hold = max(duration, 1000)  # ms: pause on the final pose before looping
    buf = io.BytesIO()
    images[0].save(
        buf,
        format="GIF",
        save_all=True,
        append_images=images[1:],
        duration=[duration] * (len(images) - 1) + [last_hold],
        loop=0,
        optimize=False,
    )
    if not path.parent.is_dir():
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise QlabError(f"cannot write {path}: {h5io.os_error_text(exc)}") from None
    return h5io.write_bytes_atomic(path, buf.getvalue(), suffix=".gif")  # temp, fsync, rename: never half a GIF
