"""Reward-database builder ([Hara], section 3.3): execute every transition several times.

A build of one (robot, terrain) is ``repeats`` random Euler tours (:mod:`qlab.measure.tours`), each cut
into fixed-length **segments**; a (repeat, segment) pair is a **work unit**. A unit starts
with a settle-in at its first posture (robot at the origin, heading +x) and then executes its
transitions in tour order, rebasing the robot by a fixed policy. A unit's result depends only on
the build config and the unit's index, so the database depends on the seed and nothing else,
not on the number of workers or where they run.

Units run on any :class:`concurrent.futures.Executor` (a local process pool, or a Dask cluster
through ``Client.get_executor()``); workers return small arrays and the calling process is the
one writer. Finished units are checkpointed (one ``.npz`` per unit, written atomically) in a
folder next to the target, so a killed build resumes where it stopped; the database is published
with an atomic rename only when every unit is in, and then the checkpoint is removed.

Never lose or fake data (decisions, each tested in ``tests/test_faults.py``):

- **One build per target.** A build holds an exclusive ``fcntl.flock`` on ``.<target>.lock``
  next to each target for its whole run; a second build of the same target stops at once and
  names the holder (pid, host, start time). The lock file is removed when the build ends.
- **Checked checkpoint units.** Each unit file carries its unit index, the build's fingerprint
  and a SHA-256 of its arrays; on resume a unit whose file is truncated, flipped, empty, copied
  from another unit or from another build is removed and executed again.
- **No silent replacement.** An existing database made by a different config (or robot files),
  or one that does not verify, is replaced only with ``force``; an identical one is "up to
  date". A checkpoint left by a build killed just after publishing is removed.
- **Workers die with the build.** Local workers ignore SIGINT (the build stops them: no
  traceback from every worker on Ctrl-C), get ``PR_SET_PDEATHSIG`` on Linux and watch their
  parent from a thread, so a killed build leaves no orphan holding its stdout. SIGTERM stops a
  build like Ctrl-C (checkpointed units are kept).
- **Self-contained databases.** The robot's description files (robot.toml and URDF, byte for
  byte) and the terrain's parameters are stored in the database.
"""

from __future__ import annotations

import concurrent.futures as cf
import contextlib
import dataclasses
import errno
import functools
import hashlib
import io
import json
import os
import shutil
import signal
import socket
import sys
import threading
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from qlab import __version__
from qlab.errors import QlabError
from qlab.formats import h5io
from qlab.formats import reward_db as dbfile
from qlab.interrupts import Terminated, sigterm_as_interrupt
from qlab.measure.tours import random_euler_tour
from qlab.robots import DESCRIPTION_FILE, RobotSpec, load_robot
from qlab.terrains import load_terrain

CHECKPOINT_VERSION = 1  # part of every stored config ("qlab_builder"): bumping it changes every config
UNIT_FORMAT = 2  # checkpoint unit files: 2 = index, fingerprint and checksum inside
MAX_REPEATS = 10_000
MAX_SEGMENT_LENGTH = 1_000_000  # transitions per unit
MAX_SEED = dbfile.MAX_SEED  # seeds are stored as int64


@dataclass(frozen=True)
class NoiseConfig:
    """Rig imperfections drawn once per repeat (what a real rig has between sessions)."""

    enabled: bool = True
    servo_error_deg: float = 0.3  # deg, std of each joint's angle offset (servo calibration error)
    friction_variation: float = 0.03  # relative std of the carpet's friction coefficient

    def __post_init__(self):
        for k in ("servo_error_deg", "friction_variation"):
            v = getattr(self, k)
            if not (isinstance(v, int | float) and np.isfinite(v) and 0 <= v < 5):
                raise QlabError(f"noise {k} must be a finite number in [0, 5), got {v!r}")


@dataclass(frozen=True)
class RebasePolicy:
    """When a unit puts the robot back at the origin, heading +x (same posture)."""

    every: int = 0  # transitions; 0 = only by distance / yaw
    distance_m: float = 0.25  # m, centre of mass farther than this from the origin
    yaw_deg: float = 10.0  # deg, heading turned more than this from +x (keeps slopes aligned)

    def __post_init__(self):
        if self.every < 0 or not (self.distance_m > 0 and self.yaw_deg > 0):
            raise QlabError("rebase policy: every >= 0, distance_m > 0 and yaw_deg > 0 required")


@dataclass(frozen=True)
class BuildConfig:
    """Everything a database's numbers depend on (stored as JSON in the file)."""

    robot: str  # built-in name or path of a robot.toml
    terrain: str
    repeats: int = 4
    seed: int = 0
    segment_length: int = 625  # transitions per work unit
    noise: NoiseConfig = field(default_factory=NoiseConfig)
    rebase: RebasePolicy = field(default_factory=RebasePolicy)
    world: dict = field(default_factory=dict)  # WorldConfig fields; {} = defaults

    def __post_init__(self):
        if not isinstance(self.robot, str) or not self.robot.strip():
            raise QlabError("robot must be a robot name or the path of a robot.toml, got an empty name")
        if not isinstance(self.terrain, str) or not self.terrain.strip():
            raise QlabError("terrain must be a terrain name, got an empty name")
        if isinstance(self.repeats, bool) or not isinstance(self.repeats, int) or not 1 <= self.repeats <= MAX_REPEATS:
            raise QlabError(f"repeats must be an integer in 1..{MAX_REPEATS}, got {self.repeats!r}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or not 0 <= self.seed <= MAX_SEED:
            raise QlabError(f"seed must be an integer in 0..2**63-1, got {self.seed!r}")
        if (
            isinstance(self.segment_length, bool)
            or not isinstance(self.segment_length, int)
            or not 1 <= self.segment_length <= MAX_SEGMENT_LENGTH
        ):
            raise QlabError(
                f"segment_length must be an integer in 1..{MAX_SEGMENT_LENGTH}, got {self.segment_length!r}"
            )
        if not isinstance(self.world, dict):
            raise QlabError(f"world settings must be a table of WorldConfig fields, got {self.world!r}")

    def world_config(self):
        """The :class:`qlab.sim.world.WorldConfig` of this build."""
        from qlab.sim.replay import checked_world_config  # the same checks as a database's stored settings

        return checked_world_config(self.world)

    def to_dict(self) -> dict:
        """JSON-able dict, with the world config expanded to every field (defaults included)."""
        d = dataclasses.asdict(self)
        d["world"] = self.world_config().to_dict()
        d["qlab_builder"] = CHECKPOINT_VERSION
        return d

    @classmethod
    def from_dict(cls, d: dict) -> BuildConfig:
        """Inverse of :meth:`to_dict`."""
        d = dict(d)
        d.pop("qlab_builder", None)
        if d.get("world"):  # a stored table of every field: read as stored (older defaults kept)
            from qlab.sim.replay import checked_world_config

            d["world"] = checked_world_config(d["world"], stored=True).to_dict()
        try:
            return cls(
                robot=d.pop("robot"),
                terrain=d.pop("terrain"),
                noise=NoiseConfig(**d.pop("noise", {})),
                rebase=RebasePolicy(**d.pop("rebase", {})),
                **d,
            )
        except (KeyError, TypeError, ValueError) as exc:
            raise QlabError(f"build config is malformed: {h5io.one_line(exc)}") from None

    def fingerprint(self, urdf_sha256: str) -> str:
        """sha256 of the config, the robot files and the file-format version."""
        blob = json.dumps(
            {"config": self.to_dict(), "urdf": urdf_sha256, "format": dbfile.FORMAT_VERSION}, sort_keys=True
        )
        return hashlib.sha256(blob.encode()).hexdigest()


# ----- units -------------------------------------------------------------------------------
@dataclass(frozen=True)
class Plan:
    """How a build is cut into units."""

    config: BuildConfig
    robot: RobotSpec
    n_states: int
    segments_per_repeat: int

    @property
    def n_units(self) -> int:
        """Units of the whole build."""
        return self.config.repeats * self.segments_per_repeat

    @property
    def n_transitions(self) -> int:
        """Measured transitions of the whole build."""
        return self.config.repeats * self.n_states**2

    def unit_range(self, unit: int) -> tuple[int, int, int]:
        """(repeat, first tour index, end tour index) of a unit."""
        r, k = divmod(unit, self.segments_per_repeat)
        a = k * self.config.segment_length
        return r, a, min(a + self.config.segment_length, self.n_states**2)


def make_plan(config: BuildConfig) -> Plan:
    """Validate names and cut the build into units."""
    robot = load_robot(config.robot)
    load_terrain(config.terrain)
    config.world_config()
    s2 = robot.n_postures**2
    return Plan(config, robot, robot.n_postures, -(-s2 // config.segment_length))


def robot_files(robot: RobotSpec, source: str | None = None) -> dict[str, bytes]:
    """The robot's description files as a database stores them: robot.toml and the files it names.

    Stored are robot.toml, the URDF and (if the robot has one) its calibration record, under
    their file names, byte for byte.

    Args:
        robot: the robot as loaded when the build started.
        source: what it was loaded from (name or path); given, the robot is loaded again and
            must still have the same ``urdf_sha256`` (the files did not change during the build).

    Raises:
        QlabError: the files cannot be read or changed during the build.
    """
    urdf = robot.urdf_path
    paths = [urdf.parent / DESCRIPTION_FILE, urdf]
    calibration = getattr(robot, "calibration", None)
    if calibration is not None:
        paths.append(Path(calibration))
    try:
        files = {p.name: p.read_bytes() for p in paths}
    except OSError as exc:
        raise QlabError(f"cannot read the robot files of {robot.name}: {h5io.os_error_text(exc)}") from None
    if source is not None and load_robot(source).urdf_sha256 != robot.urdf_sha256:
        raise QlabError(f"the robot files of {robot.name} changed during the build; rerun it")
    return files


def terrain_spec(name: str) -> dict:
    """The terrain's parameters as stored in a database (JSON-able)."""
    return dataclasses.asdict(load_terrain(name))


def repeat_streams(seed: int, repeat: int) -> tuple[np.random.SeedSequence, np.random.SeedSequence]:
    """(tour, noise) seed sequences of a repeat: children (repeat, 0) and (repeat, 1) of the root."""
    return (np.random.SeedSequence(seed, spawn_key=(repeat, 0)), np.random.SeedSequence(seed, spawn_key=(repeat, 1)))


def repeat_tour(plan: Plan, repeat: int) -> np.ndarray:
    """The Euler tour of a repeat (starts and ends at the robot's home posture)."""
    return random_euler_tour(plan.n_states, repeat_streams(plan.config.seed, repeat)[0], start=plan.robot.home)


def repeat_perturbation(plan: Plan, repeat: int):
    """The rig perturbation of a repeat (none with noise disabled)."""
    from qlab.sim.world import Perturbation

    noise = plan.config.noise
    if not noise.enabled:
        return Perturbation()
    rng = np.random.default_rng(repeat_streams(plan.config.seed, repeat)[1])
    offsets = rng.normal(0.0, noise.servo_error_deg, size=len(plan.robot.joints))
    scale = float(np.clip(1.0 + rng.normal(0.0, noise.friction_variation), 0.5, 1.5))
    return Perturbation({j.name: float(o) for j, o in zip(plan.robot.joints, offsets, strict=True)}, scale)


FIELDS = ("start", "target", "dx", "dy", "dyaw", "tilt", "steps", "flags")


# Called after every executed transition, for a live progress bar: in a local worker it adds one
# to the build's shared counter (set by _worker_init), in an inline build it moves the bar.
_on_transition = None


def _count_into(counter):
    def tick() -> None:
        with counter.get_lock():
            counter.value += 1

    return tick


def run_unit(config_dict: dict, unit: int, limit: int | None = None) -> dict:
    """Execute one work unit and return its records as small arrays (runs in a worker).

    Args:
        config_dict: :meth:`BuildConfig.to_dict` of the build.
        unit: unit index.
        limit: execute only the first ``limit`` transitions (to re-check samples).
    """
    t0 = time.perf_counter()
    config = BuildConfig.from_dict(config_dict)
    plan = make_plan(config)
    r, a, b = plan.unit_range(unit)
    if limit is not None:
        b = min(b, a + limit)
    tour = repeat_tour(plan, r)
    return _execute_walk(config, plan, tour[a : b + 1], r, unit, t0)


def _execute_walk(config: BuildConfig, plan: Plan, walk: np.ndarray, repeat: int, unit: int, t0: float) -> dict:
    """Settle at ``walk[0]``, execute ``walk[1:]`` in one world and return the records as arrays.

    The one loop of a work unit (exhaustive tours and adaptive walks alike): the rig perturbation
    of ``repeat``, a fresh settle after a failed transition, and the rebase policy.
    """
    from qlab.sim.world import World

    n = walk.size - 1
    out = {k: np.empty(n, dtype=np.float64) for k in ("dx", "dy", "dyaw", "tilt")}
    out["start"] = walk[:-1].astype(np.int32)
    out["target"] = walk[1:].astype(np.int32)
    out["steps"] = np.empty(n, dtype=np.int32)
    out["flags"] = np.empty(n, dtype=np.int32)
    pol = config.rebase
    rebases = 0
    with World(plan.robot, config.terrain, config.world_config(), repeat_perturbation(plan, repeat)) as world:
        world.settle(int(walk[0]))
        for i in range(n):
            rec = world.execute(int(walk[i + 1]))
            out["dx"][i], out["dy"][i], out["dyaw"][i], out["tilt"][i] = rec.dx, rec.dy, rec.dyaw, rec.tilt
            out["steps"][i], out["flags"][i] = rec.steps, rec.flags
            if _on_transition is not None:
                _on_transition()
            if rec.failed:
                world.settle(rec.target)  # start clean after a blow-up or flip
                rebases += 1
                continue
            com = world.center_of_mass()
            if (
                (pol.every and (i + 1) % pol.every == 0)
                or float(np.hypot(com[0], com[1])) > pol.distance_m
                or abs(world.heading_deg()) > pol.yaw_deg
            ):
                world.rebase()
                rebases += 1
        out["sim_steps"] = np.int64(world.total_steps)
    out["rebases"] = np.int64(rebases)
    out["unit"] = np.int64(unit)
    out["wall_seconds"] = np.float64(time.perf_counter() - t0)
    out[WORKER_KEY] = worker_identity(plan.robot.urdf_sha256)
    return out


WORKER_KEY = "_worker"  # what a unit ran with (robot files, versions); checked, never checkpointed


def worker_identity(robot_sha256: str) -> str:
    """The robot files' digest and the versions a unit ran with, as one string to compare.

    A cluster worker loads the robot from its own file system and imports its own qlab and
    PyBullet: a unit computed from other files or other code would be other numbers under the
    same build, so the builder refuses it (:func:`check_worker`).
    """
    from importlib.metadata import version

    from qlab import __version__

    return f"robot {robot_sha256}, qlab {__version__}, pybullet {version('pybullet')}, numpy {np.__version__}"


def check_worker(res: dict, expected: str, what: str) -> dict:
    """``res`` without its worker identity, or a QlabError naming what differs."""
    got = res.pop(WORKER_KEY, None)
    if got is not None and str(got) != expected:
        raise QlabError(
            f"{what} was computed by a worker with other robot files or software ({got}) than this "
            f"machine's ({expected}); give the robot by an absolute path on a file system every worker "
            "shares, and install the same qlab on every worker"
        )
    return res


# ----- lock --------------------------------------------------------------------------------
class UnwritableFolder(QlabError):
    """The target's folder refuses writes (read-only, no permission, full): no lock can be taken."""


class BuildLock:
    """An exclusive ``fcntl.flock`` on ``.<target name>.lock`` next to a target, for a whole build.

    The lock file holds who took it (pid, host, start time), so a refused build can say who
    holds it. It is removed on release; a build that finds the file replaced under it (a
    release racing an acquire) retries on the new file.
    """

    def __init__(self, target: Path):
        self.target = target
        self.path = target.with_name(f".{target.name}.lock")
        self._fd: int | None = None

    def acquire(self) -> BuildLock:
        """Take the lock or raise a one-line error naming its holder."""
        import fcntl

        for _ in range(20):
            try:
                fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
            except OSError as exc:
                raise UnwritableFolder(f"cannot build into {self.target.parent}: {h5io.os_error_text(exc)}") from None
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError as exc:
                holder = _read_holder(fd)
                os.close(fd)
                if exc.errno in (errno.EAGAIN, errno.EACCES, errno.EWOULDBLOCK):
                    raise QlabError(
                        f"another build of {self.target.name} is running ({holder}); wait for it or stop it"
                    ) from None
                raise QlabError(f"cannot lock {self.path}: {h5io.os_error_text(exc)}") from None
            try:
                same = os.fstat(fd).st_ino == os.stat(self.path).st_ino
            except FileNotFoundError:
                same = False
            if not same:  # released and removed between our open and flock: take the new file
                os.close(fd)
                continue
            info = f"pid {os.getpid()} on {socket.gethostname()}, started {time.strftime('%Y-%m-%d %H:%M:%S')}"
            try:
                os.ftruncate(fd, 0)
                os.write(fd, info.encode())
            except OSError:
                pass  # the lock holds without the note
            self._fd = fd
            return self
        raise QlabError(f"cannot lock {self.path}: it keeps being replaced")

    def release(self) -> None:
        """Remove the lock file and release the lock."""
        if self._fd is None:
            return
        with contextlib.suppress(OSError):
            os.unlink(self.path)
        os.close(self._fd)  # closing releases the flock
        self._fd = None


def _read_holder(fd: int) -> str:
    try:
        text = os.pread(fd, 200, 0).decode("utf-8", "replace").strip()
    except OSError:
        text = ""
    return text or "holder unknown"


# ----- checkpoint --------------------------------------------------------------------------
def _unit_digest(arrays: dict) -> str:
    """SHA-256 of a unit's arrays (names, dtypes, shapes and bytes), independent of key order."""
    h = hashlib.sha256()
    for k in sorted(arrays):
        a = np.ascontiguousarray(arrays[k])
        h.update(f"{k}|{a.dtype.str}|{a.shape}|".encode())
        h.update(a.tobytes())
    return h.hexdigest()


_UNIT_KEYS = (*FIELDS, "sim_steps", "rebases", "unit", "wall_seconds")


class Checkpoint:
    """A folder ``.<target name>.ckpt`` next to the target: a manifest and one npz per unit.

    Every unit file carries ``_unit`` (its index), ``_fingerprint`` (the build's) and
    ``_sha256`` (of its arrays); :meth:`check` refuses a unit that lacks them, whose numbers
    changed, that belongs to another index or build, or whose tour positions do not match.
    """

    def __init__(self, target: Path, fingerprint: str, config: dict):
        self.target = target
        self.dir = target.with_name(f".{target.name}.ckpt")
        self.fingerprint = fingerprint
        self.config = config

    def open(self, restart: bool) -> set[int]:
        """Create or reuse the folder; return the units whose files exist (checked on load)."""
        manifest = self.dir / "manifest.json"
        if self.dir.is_dir() and not manifest.exists() and not any(self.dir.glob("unit-*.npz")):
            shutil.rmtree(self.dir, ignore_errors=True)  # a creation that failed half-way: nothing to keep
        if self.dir.exists():
            try:
                old = json.loads(manifest.read_text())
            except (OSError, ValueError):
                old = None
            if not isinstance(old, dict) or old.get("fingerprint") != self.fingerprint:
                if not restart:
                    why = "unreadable" if not isinstance(old, dict) else "made by a different config, robot or format"
                    raise QlabError(
                        f"checkpoint {self.dir.name} next to {self.target.name} is {why}; "
                        "rerun with --restart to discard it"
                    )
                shutil.rmtree(self.dir)
            elif restart:
                shutil.rmtree(self.dir)
        if not self.dir.exists():
            try:
                self.dir.mkdir(parents=True)
            except OSError as exc:
                raise QlabError(f"cannot create checkpoint {self.dir}: {h5io.os_error_text(exc)}") from None
            blob = json.dumps(
                {"fingerprint": self.fingerprint, "config": self.config, "checkpoint_version": CHECKPOINT_VERSION},
                sort_keys=True,
            )
            try:
                h5io.write_bytes_atomic(manifest, blob.encode(), suffix=".tmp")
            except QlabError:
                shutil.rmtree(self.dir, ignore_errors=True)
                raise
        for stale in self.dir.glob("*.tmp*"):  # under the build lock every temp file here is stale
            stale.unlink(missing_ok=True)
        done = set()
        for p in self.dir.glob("unit-*.npz"):
            try:
                done.add(int(p.stem.split("-")[1]))
            except (IndexError, ValueError):
                p.unlink()
        return done

    def path(self, unit: int) -> Path:
        """File of a unit."""
        return self.dir / f"unit-{unit:06d}.npz"

    def save(self, unit: int, result: dict) -> None:
        """Write a unit's arrays with its index, fingerprint and checksum, atomically (fsync, rename)."""
        arrays = {k: np.asarray(v) for k, v in result.items()}
        meta = {
            "_unit": np.int64(unit),
            "_fingerprint": np.str_(self.fingerprint),
            "_format": np.int64(UNIT_FORMAT),
            "_sha256": np.str_(_unit_digest(arrays)),
        }
        buf = io.BytesIO()
        np.savez(buf, **arrays, **meta)
        try:
            h5io.write_bytes_atomic(self.path(unit), buf.getvalue(), suffix=".npz")
        except QlabError as exc:
            raise QlabError(f"cannot save checkpoint unit {unit}: {str(exc).split(': ', 1)[-1]}") from None

    def load(self, unit: int, plan: Plan | None = None) -> dict:
        """Read and check a unit's arrays.

        Raises:
            ValueError: the file is damaged or is not this build's unit ``unit`` (the caller
                removes it and the unit is redone).
        """
        try:
            with np.load(self.path(unit), allow_pickle=False) as z:
                data = {k: z[k] for k in z.files}
        except (OSError, ValueError, KeyError, EOFError) as exc:
            raise ValueError(f"unreadable ({h5io.one_line(exc)})") from None
        except Exception as exc:  # zipfile raises assorted errors on damaged archives
            raise ValueError(f"unreadable ({type(exc).__name__})") from None
        self.check(unit, data, plan)
        return {k: v for k, v in data.items() if not k.startswith("_")}

    def check(self, unit: int, data: dict, plan: Plan | None) -> None:
        """Raise ValueError unless ``data`` is this build's intact unit ``unit``."""
        for key in ("_unit", "_fingerprint", "_sha256", *_UNIT_KEYS):
            if key not in data:
                raise ValueError(f"lacks {key!r} (made by an older qlab or damaged)")
        if int(data["_unit"]) != unit or int(data["unit"]) != unit:
            raise ValueError(f"holds unit {int(data['_unit'])}, not {unit}")
        if str(data["_fingerprint"]) != self.fingerprint:
            raise ValueError("belongs to another build (fingerprint differs)")
        arrays = {k: v for k, v in data.items() if not k.startswith("_")}
        if _unit_digest(arrays) != str(data["_sha256"]):
            raise ValueError("its numbers do not match its checksum")
        if plan is not None:
            r, a, b = plan.unit_range(unit)
            for k in FIELDS:
                if data[k].shape != (b - a,):
                    raise ValueError(f"{k} has {data[k].shape[0] if data[k].ndim else 0} entries, expected {b - a}")
            tour = repeat_tour(plan, r)
            if not (np.array_equal(data["start"], tour[a:b]) and np.array_equal(data["target"], tour[a + 1 : b + 1])):
                raise ValueError("its transitions are not this unit's part of the tour")

    def remove(self) -> None:
        """Delete the folder."""
        shutil.rmtree(self.dir, ignore_errors=True)


def _clean_stale_temps(target: Path) -> None:
    h5io.clean_stale_temps(target)


# ----- the build ---------------------------------------------------------------------------
@dataclass
class Job:
    """One database of a build."""

    config: BuildConfig
    target: Path
    plan: Plan = None
    checkpoint: Checkpoint = None
    results: dict = field(default_factory=dict)
    pending: list = field(default_factory=list)
    skipped: bool = False
    t_start: float = 0.0
    redone: int = 0  # damaged checkpoint units removed and executed again
    lock: BuildLock = None

    @property
    def identity(self) -> str:
        """What this machine would compute the units with (:func:`worker_identity`)."""
        return worker_identity(self.plan.robot.urdf_sha256)


@dataclass(frozen=True)
class BuildSummary:
    """What a finished database build did."""

    path: Path
    robot: str
    terrain: str
    repeats: int
    transitions: int
    failed: int
    timeouts: int
    rebases: int
    measured_steps: int  # simulation steps inside measured transitions
    sim_steps: int  # every simulation step, settles and rebases included
    worst_case_steps: int  # what a fixed worst-case duration (the time cap) would have cost
    wall_seconds: float
    skipped: bool = False
    redone_units: int = 0  # damaged checkpoint units that were removed and executed again

    def line(self) -> str:
        """One-line summary for the CLI."""
        if self.skipped:
            return f"{self.path.name}: up to date (same config and robot), not rebuilt"
        per = max(1, self.transitions)
        redone = f", {self.redone_units} damaged checkpoint unit(s) redone" if self.redone_units else ""
        return (
            f"{self.path.name}: {self.transitions // self.repeats} transitions x {self.repeats} repeats, "
            f"{self.failed} failed, {self.timeouts} hit the time cap, {self.rebases} rebases, "
            f"mean {self.measured_steps / per:.0f} steps/transition (cap {self.worst_case_steps // per}){redone}; "
            f"published {self.wall_seconds:.1f} s after the build started"
        )


def assemble(plan: Plan, results: dict[int, dict]) -> dict[str, np.ndarray]:
    """(R, S, S) sample arrays from unit results."""
    R, S = plan.config.repeats, plan.n_states
    samples = {k: np.full((R, S, S), np.nan) for k in ("dx", "dy", "dyaw", "tilt")}
    samples["steps"] = np.zeros((R, S, S), dtype=np.int32)
    samples["failed"] = np.zeros((R, S, S), dtype=bool)
    flags = np.zeros((R, S, S), dtype=np.int32)
    seen = np.zeros((R, S, S), dtype=np.int32)
    from qlab.sim.world import FAILED_FLAGS

    for unit in sorted(results):
        res = results[unit]
        r, _, _ = plan.unit_range(unit)
        s, t = res["start"], res["target"]
        seen[r, s, t] += 1
        failed = (res["flags"] & FAILED_FLAGS) != 0
        for k in ("dx", "dy", "dyaw", "tilt"):
            vals = res[k].copy()
            vals[failed] = np.nan
            samples[k][r, s, t] = vals
        samples["steps"][r, s, t] = res["steps"]
        samples["failed"][r, s, t] = failed
        flags[r, s, t] = res["flags"]
    if not np.all(seen == 1):
        raise QlabError("internal error: units do not cover every transition exactly once per repeat")
    samples["_flags"] = flags
    return samples


_Terminated = Terminated  # SIGTERM, handled like Ctrl-C (qlab.interrupts)
_sigterm_as_interrupt = sigterm_as_interrupt


def build(
    configs: Iterable[BuildConfig],
    out_dir: Path,
    *,
    executor: cf.Executor | None = None,
    workers: int | None = None,
    restart: bool = False,
    force: bool = False,
    progress: bool = True,
    unit_fn: Callable = run_unit,
    created_utc: str | None = None,
) -> list[BuildSummary]:
    """Build one database per config into ``out_dir/<robot>-<terrain>.h5``.

    Args:
        configs: one :class:`BuildConfig` per database.
        out_dir: output folder (created if missing).
        executor: where units run; default a local process pool of ``workers`` processes.
        workers: size of the default pool (default: CPU count).
        restart: discard existing checkpoints (and rebuild up-to-date databases).
        force: replace an existing database made by a different config, or one that does not
            verify (without it such a database is never touched).
        progress: show a tqdm progress bar (transitions/s, ETA) on stderr.
        unit_fn: the unit function (tests inject failures here).
        created_utc: fixed creation time for reproducible bytes.

    Raises:
        QlabError: bad config, a target locked by another build, an existing database of a
            different config (without ``force``), a foreign checkpoint, a unit that failed
            (named in the message) or a file system that refused; nothing is published at a
            target whose build did not complete.
        KeyboardInterrupt: Ctrl-C or SIGTERM; finished units stay checkpointed.
    """
    out_dir = Path(out_dir)
    if out_dir.exists() and not out_dir.is_dir():
        raise QlabError(f"--out {out_dir} exists and is not a folder")
    if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int) or not 1 <= workers <= 512):
        raise QlabError(f"workers must be an integer in 1..512, got {workers!r}")
    jobs: list[Job] = []
    for config in configs:  # validate everything before touching any file
        plan = make_plan(config)
        name = f"{plan.robot.name}-{config.terrain}.h5"
        target = out_dir / name
        if any(j.target == target for j in jobs):
            raise QlabError(f"two builds write {name}")
        jobs.append(Job(config, target, plan))
    if not jobs:
        raise QlabError("nothing to build: give at least one robot and terrain")
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise QlabError(f"cannot create --out {out_dir}: {h5io.os_error_text(exc)}") from None
    try:
        with _sigterm_as_interrupt():
            for job in jobs:
                try:
                    job.lock = BuildLock(job.target).acquire()
                except UnwritableFolder:
                    if restart or not _is_up_to_date(job):
                        raise
                    job.skipped = True  # a read-only folder of finished databases: nothing to write
            for job in jobs:
                if job.lock is not None:
                    _prepare(job, restart=restart, force=force)
            return _run(jobs, executor, workers, progress, unit_fn, created_utc)
    finally:
        for job in jobs:
            if job.lock is not None:
                job.lock.release()


def _prepare(job: Job, *, restart: bool, force: bool) -> None:
    """Decide what to do with an existing target and load the checkpoint (under the lock)."""
    config, plan, target = job.config, job.plan, job.target
    fp = config.fingerprint(plan.robot.urdf_sha256)
    _clean_stale_temps(target)
    job.checkpoint = Checkpoint(target, fp, config.to_dict())
    if target.exists():
        state = _existing(target, fp, config, plan.robot.urdf_sha256)
        if state == "same":
            if not restart:
                job.skipped = True
                if job.checkpoint.dir.exists():  # left by a build killed just after publishing
                    job.checkpoint.remove()
                return
        elif state != "rebuild" and not force:
            raise QlabError(f"{target} {state}; pass --force to replace it (or build into another --out)")
    done = job.checkpoint.open(restart)
    for u in sorted(done):
        try:
            job.results[u] = job.checkpoint.load(u, plan)
        except ValueError:
            job.checkpoint.path(u).unlink(missing_ok=True)
            job.redone += 1
    job.pending = [u for u in range(plan.n_units) if u not in job.results]


def _is_up_to_date(job: Job) -> bool:
    fp = job.config.fingerprint(job.plan.robot.urdf_sha256)
    return job.target.exists() and _existing(job.target, fp, job.config, job.plan.robot.urdf_sha256) == "same"


def _comparable(config: dict, urdf_sha256: str) -> dict:
    d = {k: v for k, v in config.items() if k != "robot"}  # a robot given by another path is the same robot
    d["robot_files_sha256"] = urdf_sha256
    return d


def _differences(old: dict, new: dict, prefix: str = "") -> list[str]:
    out = []
    for key in sorted(set(old) | set(new)):
        a, b = old.get(key), new.get(key)
        if isinstance(a, dict) and isinstance(b, dict):
            out += _differences(a, b, f"{prefix}{key}.")
        elif a != b:
            short = "robot_files_sha256" in key
            out.append(f"{prefix}{key} {'changed' if short else f'{a!r} -> {b!r}'}")
    return out


def _existing(target: Path, fingerprint: str, config: BuildConfig, urdf_sha256: str) -> str:
    """``"same"``, ``"rebuild"`` (same config, older file format) or why the file must not be replaced."""
    try:
        db = dbfile.read(target)
    except QlabError as exc:
        return f"exists but is not a sound reward database ({str(exc).removeprefix(f'{target}: ')})"
    if db.attrs.get("build_fingerprint") == fingerprint:
        return "same"  # a finished build (``complete`` is False only where every repeat failed)
    old = _comparable(db.attrs.get("config", {}), str(db.attrs.get("urdf_sha256", "")))
    new = _comparable(config.to_dict(), urdf_sha256)
    diff = _differences(old, new)
    if not diff:
        return "rebuild"  # the same config in an older file format: the same measurements, rewritten
    more = f" and {len(diff) - 3} more" if len(diff) > 3 else ""
    return f"holds a different build ({', '.join(diff[:3])}{more})"


def _run(jobs, executor, workers, progress, unit_fn, created_utc) -> list[BuildSummary]:
    total = sum(j.plan.n_transitions for j in jobs if not j.skipped)
    already = sum(sum(len(r["dx"]) for r in j.results.values()) for j in jobs if not j.skipped)
    summaries: dict[int, BuildSummary] = {}
    own_pool = executor is None
    counter = None  # transitions executed by this build's local workers, for the bar
    if own_pool and any(j.pending for j in jobs):
        n = workers or os.cpu_count() or 1
        # one worker runs in this process: no pool start-up, same results
        if n == 1:
            executor = InlineExecutor()
        else:
            ctx = _mp_context()
            counter = ctx.Value("q", 0)
            executor = cf.ProcessPoolExecutor(
                max_workers=n, mp_context=ctx, initializer=_worker_init, initargs=(os.getpid(), counter)
            )
    bar = None
    if progress and total:
        from tqdm import tqdm

        bar = tqdm(total=total, initial=already, unit="tr", desc="build", dynamic_ncols=True, smoothing=0.05)
    # a local build moves the bar per transition; a cluster's workers report per unit
    live = bar is not None and own_pool
    global _on_transition
    if live and isinstance(executor, InlineExecutor):
        _on_transition = functools.partial(bar.update, 1)

    def tick() -> None:
        if live and counter is not None:
            bar.update(already + counter.value - bar.n)

    interrupted = False
    try:
        futures = {}
        t_start = time.perf_counter()
        for ji, job in enumerate(jobs):
            job.t_start = t_start
            for u in job.pending:
                futures[executor.submit(unit_fn, job.config.to_dict(), u)] = (ji, u)
        for ji, job in enumerate(jobs):
            if not job.skipped and not job.pending:
                summaries[ji] = _publish(job, created_utc, t_start)
        finished = executor.run_pending() if isinstance(executor, InlineExecutor) else _completed(futures, tick)
        for fut in finished:
            ji, u = futures[fut]
            job = jobs[ji]
            try:
                res = fut.result()
            except cf.BrokenExecutor:
                raise QlabError(
                    f"a worker process of the {job.target.name} build died (killed, or out of memory); "
                    "completed units are checkpointed, rerun to resume"
                ) from None
            except Exception as exc:  # a worker raised: stop, name the unit, publish nothing
                for f in futures:
                    f.cancel()
                r, a, b = job.plan.unit_range(u)
                msg = h5io.one_line(str(exc)) if str(exc) else ""
                raise QlabError(
                    f"unit {u} of {job.target.name} (repeat {r}, tour transitions {a}-{b - 1}) failed: "
                    f"{type(exc).__name__}: {msg}; completed units are checkpointed, rerun to resume"
                ) from None
            res = check_worker(res, job.identity, f"unit {u} of {job.target.name}")
            job.checkpoint.save(u, res)
            job.results[u] = res
            if bar is not None and not live:
                bar.update(len(res["dx"]))
            tick()
            if len(job.results) == job.plan.n_units:
                summaries[ji] = _publish(job, created_utc, t_start)
    except BaseException:
        interrupted = True
        raise
    finally:
        _on_transition = None
        if bar is not None:
            bar.close()
        if own_pool and executor is not None:
            if interrupted:
                _stop_workers(executor)
            executor.shutdown(wait=True, cancel_futures=True)
    out = []
    for ji, job in enumerate(jobs):
        if job.skipped:
            out.append(
                BuildSummary(
                    path=job.target,
                    robot=job.plan.robot.name,
                    terrain=job.config.terrain,
                    repeats=job.config.repeats,
                    transitions=job.plan.n_transitions,
                    failed=0,
                    timeouts=0,
                    rebases=0,
                    measured_steps=0,
                    sim_steps=0,
                    worst_case_steps=0,
                    wall_seconds=0.0,
                    skipped=True,
                )
            )
        else:
            out.append(summaries[ji])
    return out


def _stop_workers(executor) -> None:
    """End a local pool's workers now (a unit in flight is lost; its checkpointed peers are kept)."""
    for proc in list((getattr(executor, "_processes", None) or {}).values()):
        with contextlib.suppress(Exception):
            proc.terminate()


def _completed(futures, tick, interval: float = 0.25):
    """Futures as they finish (like ``cf.as_completed``), calling ``tick`` every ``interval`` s meanwhile."""
    pending = set(futures)
    while pending:
        done, pending = cf.wait(pending, timeout=interval, return_when=cf.FIRST_COMPLETED)
        tick()
        yield from done


def _worker_init(parent_pid: int, counter=None) -> None:
    """Runs in every local worker: die with the build, leave Ctrl-C to the build, count transitions."""
    global _on_transition
    if counter is not None:
        _on_transition = _count_into(counter)
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the build stops its workers; no traceback from each
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    _die_with_parent(parent_pid)


def _die_with_parent(parent_pid: int) -> None:
    """Kill this process when its parent goes (prctl PR_SET_PDEATHSIG on Linux, plus a watch thread).

    A forkserver worker's parent is the fork server, which exits when the build does; the
    watch thread also catches the build itself going (its pid no longer alive, or reparenting).
    """
    if sys.platform.startswith("linux"):
        try:
            import ctypes

            libc = ctypes.CDLL(None, use_errno=True)
            libc.prctl(1, signal.SIGKILL, 0, 0, 0)  # PR_SET_PDEATHSIG = 1
        except (OSError, AttributeError):
            pass
    ppid = os.getppid()

    def watch() -> None:
        while True:
            time.sleep(0.5)
            if os.getppid() != ppid or not h5io.pid_alive(parent_pid):
                os._exit(1)

    threading.Thread(target=watch, name="qlab-parent-watch", daemon=True).start()


def _mp_context():
    import multiprocessing as mp

    # forkserver/spawn: workers never inherit a parent's PyBullet or thread state
    if "forkserver" in mp.get_all_start_methods():
        ctx = mp.get_context("forkserver")
        ctx.set_forkserver_preload(
            ["qlab.measure._forkserver_quiet", "numpy", "qlab.measure.builder", "qlab.sim.world"]
        )
        return ctx
    return mp.get_context("spawn")


class InlineExecutor(cf.Executor):
    """Runs each unit when its result is asked for, in the calling process (``--workers 1``)."""

    def __init__(self):
        self._calls: list = []

    def submit(self, fn, /, *args, **kwargs) -> cf.Future:  # noqa: D102
        fut: cf.Future = cf.Future()
        self._calls.append((fut, fn, args, kwargs))
        return fut

    def run_pending(self):
        """Yield futures as each finishes, in submission order."""
        while self._calls:
            fut, fn, args, kwargs = self._calls.pop(0)
            if not fut.set_running_or_notify_cancel():
                continue
            try:
                fut.set_result(fn(*args, **kwargs))
            except Exception as exc:  # handed to the caller like a pool would
                fut.set_exception(exc)
            yield fut

    def shutdown(self, wait=True, *, cancel_futures=False):  # noqa: D102
        if cancel_futures:
            for fut, *_ in self._calls:
                fut.cancel()
            self._calls.clear()


def _publish(job: Job, created_utc: str | None, t_start: float) -> BuildSummary:
    from qlab.sim.world import FLAG_TIMEOUT

    plan, config = job.plan, job.config
    samples = assemble(plan, job.results)
    flags = samples.pop("_flags")
    fp = config.fingerprint(plan.robot.urdf_sha256)
    measured = int(sum(int(r["steps"].sum()) for r in job.results.values()))
    sim = int(sum(int(r["sim_steps"]) for r in job.results.values()))
    rebases = int(sum(int(r["rebases"]) for r in job.results.values()))
    from qlab.measure.history import check_history, moving_measures, predecessors

    prev = predecessors(
        plan.n_states, plan.robot.home, config.seed, config.repeats, config.segment_length, samples["failed"]
    )
    history = check_history(
        samples, plan.robot.posture_table, prev, measures=moving_measures(samples), seed=config.seed
    )
    wcfg = config.world_config()
    cap_steps = int(round(wcfg.transition_cap / wcfg.time_step))
    try:
        dbfile.write(
            job.target,
            robot=plan.robot.name,
            terrain=config.terrain,
            postures=plan.robot.posture_table,
            samples=samples,
            config=config.to_dict(),
            seed=config.seed,
            urdf_sha256=plan.robot.urdf_sha256,
            complete=bool(np.all(np.isfinite(samples["dx"]).any(axis=0))),
            extra_attrs={
                "build_fingerprint": fp,
                "builder": f"qlab {__version__}",
                "timeouts": int(((flags & FLAG_TIMEOUT) != 0).sum()),
                "history_check": history.to_dict(),
            },
            created_utc=created_utc,
            robot_files=robot_files(plan.robot, config.robot),
            terrain_spec=terrain_spec(config.terrain),
        )
    except ValueError as exc:
        raise QlabError(f"cannot write {job.target.name}: {h5io.one_line(exc)}") from None
    except QlabError as exc:
        raise QlabError(f"{exc}; the finished units stay checkpointed, rerun to publish") from None
    job.checkpoint.remove()
    return BuildSummary(
        path=job.target,
        robot=plan.robot.name,
        terrain=config.terrain,
        repeats=config.repeats,
        transitions=plan.n_transitions,
        failed=int(samples["failed"].sum()),
        timeouts=int(((flags & FLAG_TIMEOUT) != 0).sum()),
        rebases=rebases,
        measured_steps=measured,
        sim_steps=sim,
        worst_case_steps=plan.n_transitions * cap_steps,
        wall_seconds=time.perf_counter() - t_start,
        redone_units=job.redone,
    )


# ----- hook for the adaptive build ---------------------------------------------------------
def run_walk(config_dict: dict, walk, session: int) -> dict:
    """Execute an arbitrary walk of postures as one work unit (the adaptive build's unit).

    The same world, rig perturbation, settle-in, failure handling and rebase policy as
    :func:`run_unit`: the robot settles at ``walk[0]`` and executes ``walk[1:]`` in order;
    ``session`` plays the part of the repeat index (it seeds the rig perturbation), so a walk's
    result depends only on the config, the walk and the session.

    Args:
        config_dict: :meth:`BuildConfig.to_dict` of the build.
        walk: posture ids, at least two.
        session: rig session index (>= 0).

    Returns:
        The arrays of :func:`run_unit` (``unit`` holds ``session``).
    """
    t0 = time.perf_counter()
    config = BuildConfig.from_dict(config_dict)
    plan = make_plan(config)
    tour = np.asarray(walk, dtype=np.int64)
    if tour.ndim != 1 or tour.size < 2 or tour.min() < 0 or tour.max() >= plan.n_states:
        raise QlabError(f"a walk needs at least two posture ids in 0..{plan.n_states - 1}")
    return _execute_walk(config, plan, tour, int(session), int(session), t0)
