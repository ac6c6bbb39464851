"""Reward-database builder (seed 001, section 3.3): execute every transition several times.

A build of one (robot, terrain) is ``repeats`` random Euler tours (:mod:`lab.build.tours`), each cut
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
"""

from __future__ import annotations

import concurrent.futures as cf
import dataclasses
import hashlib
import json
import os
import shutil
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from lab import __version__
from lab.formats import reward_db as dbfile
from lab.errors import QlabError
from lab.robots import RobotSpec, load_robot
from lab.terrains import load_terrain
from lab.build.tours import random_euler_tour

CHECKPOINT_VERSION = 1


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
        if isinstance(self.repeats, bool) or not isinstance(self.repeats, int) or not 1 <= self.repeats <= 10_000:
            raise QlabError(f"repeats must be an integer in 1..10000, got {self.repeats!r}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise QlabError(f"seed must be a non-negative integer, got {self.seed!r}")
        if not isinstance(self.segment_length, int) or self.segment_length < 1:
            raise QlabError(f"segment_length must be a positive integer, got {self.segment_length!r}")

    def world_config(self):
        """The :class:`lab.sim.world.WorldConfig` of this build."""
        from lab.sim.world import WorldConfig

        try:
            return WorldConfig(**self.world)
        except TypeError as exc:
            raise QlabError(f"unknown world setting in build config: {exc}") from None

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
        try:
            return cls(
                robot=d.pop("robot"),
                terrain=d.pop("terrain"),
                noise=NoiseConfig(**d.pop("noise", {})),
                rebase=RebasePolicy(**d.pop("rebase", {})),
                **d,
            )
        except (KeyError, TypeError) as exc:
            raise QlabError(f"build config is malformed: {exc}") from None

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


def repeat_streams(seed: int, repeat: int) -> tuple[np.random.SeedSequence, np.random.SeedSequence]:
    """(tour, noise) seed sequences of a repeat: children (repeat, 0) and (repeat, 1) of the root."""
    return (np.random.SeedSequence(seed, spawn_key=(repeat, 0)), np.random.SeedSequence(seed, spawn_key=(repeat, 1)))


def repeat_tour(plan: Plan, repeat: int) -> np.ndarray:
    """The Euler tour of a repeat (starts and ends at the robot's home posture)."""
    return random_euler_tour(plan.n_states, repeat_streams(plan.config.seed, repeat)[0], start=plan.robot.home)


def repeat_perturbation(plan: Plan, repeat: int):
    """The rig perturbation of a repeat (none with noise disabled)."""
    from lab.sim.world import Perturbation

    noise = plan.config.noise
    if not noise.enabled:
        return Perturbation()
    rng = np.random.default_rng(repeat_streams(plan.config.seed, repeat)[1])
    offsets = rng.normal(0.0, noise.servo_error_deg, size=len(plan.robot.joints))
    scale = float(np.clip(1.0 + rng.normal(0.0, noise.friction_variation), 0.5, 1.5))
    return Perturbation({j.name: float(o) for j, o in zip(plan.robot.joints, offsets, strict=True)}, scale)


FIELDS = ("start", "target", "dx", "dy", "dyaw", "tilt", "steps", "flags")


def run_unit(config_dict: dict, unit: int, limit: int | None = None) -> dict:
    """Execute one work unit and return its records as small arrays (runs in a worker).

    Args:
        config_dict: :meth:`BuildConfig.to_dict` of the build.
        unit: unit index.
        limit: execute only the first ``limit`` transitions (to re-check samples).
    """
    from lab.sim.world import World

    t0 = time.perf_counter()
    config = BuildConfig.from_dict(config_dict)
    plan = make_plan(config)
    r, a, b = plan.unit_range(unit)
    if limit is not None:
        b = min(b, a + limit)
    tour = repeat_tour(plan, r)
    n = b - a
    out = {k: np.empty(n, dtype=np.float64) for k in ("dx", "dy", "dyaw", "tilt")}
    out["start"] = tour[a:b].astype(np.int32)
    out["target"] = tour[a + 1 : b + 1].astype(np.int32)
    out["steps"] = np.empty(n, dtype=np.int32)
    out["flags"] = np.empty(n, dtype=np.int32)
    pol = config.rebase
    rebases = 0
    with World(plan.robot, config.terrain, config.world_config(), repeat_perturbation(plan, r)) as world:
        world.settle(int(tour[a]))
        for i in range(n):
            rec = world.execute(int(tour[a + i + 1]))
            out["dx"][i], out["dy"][i], out["dyaw"][i], out["tilt"][i] = rec.dx, rec.dy, rec.dyaw, rec.tilt
            out["steps"][i], out["flags"][i] = rec.steps, rec.flags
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
    return out


# ----- checkpoint --------------------------------------------------------------------------
class Checkpoint:
    """A folder ``.<target name>.ckpt`` next to the target: a manifest and one npz per unit."""

    def __init__(self, target: Path, fingerprint: str, config: dict):
        self.target = target
        self.dir = target.with_name(f".{target.name}.ckpt")
        self.fingerprint = fingerprint
        self.config = config

    def open(self, restart: bool) -> set[int]:
        """Create or reuse the folder; return the units already done."""
        manifest = self.dir / "manifest.json"
        if self.dir.exists():
            try:
                old = json.loads(manifest.read_text())
            except (OSError, ValueError):
                old = None
            if old is None or old.get("fingerprint") != self.fingerprint:
                if not restart:
                    why = "unreadable" if old is None else "made by a different config, robot or format version"
                    raise QlabError(
                        f"checkpoint {self.dir.name} next to {self.target.name} is {why}; "
                        "rerun with --restart to discard it"
                    )
                shutil.rmtree(self.dir)
            elif restart:
                shutil.rmtree(self.dir)
        if not self.dir.exists():
            self.dir.mkdir(parents=True)
            tmp = manifest.with_suffix(".tmp")
            tmp.write_text(
                json.dumps(
                    {"fingerprint": self.fingerprint, "config": self.config, "checkpoint_version": CHECKPOINT_VERSION},
                    sort_keys=True,
                )
            )
            os.replace(tmp, manifest)
        for stale in self.dir.glob("*.tmp*"):
            stale.unlink()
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
        """Write a unit's arrays atomically (temp file, fsync, rename)."""
        final = self.path(unit)
        tmp = final.with_name(final.name + ".tmp")
        with open(tmp, "wb") as fh:
            np.savez(fh, **result)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, final)

    def load(self, unit: int) -> dict:
        """Read a unit's arrays (a damaged file is removed and the unit redone)."""
        with np.load(self.path(unit)) as z:
            return {k: z[k] for k in z.files}

    def remove(self) -> None:
        """Delete the folder."""
        shutil.rmtree(self.dir, ignore_errors=True)


def _clean_stale_temps(target: Path) -> None:
    for p in target.parent.glob(f".{target.stem}.tmp-*"):
        p.unlink(missing_ok=True)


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

    def line(self) -> str:
        """One-line summary for the CLI."""
        if self.skipped:
            return f"{self.path.name}: up to date (same config and robot), not rebuilt"
        per = max(1, self.transitions)
        return (
            f"{self.path.name}: {self.transitions // self.repeats} transitions x {self.repeats} repeats, "
            f"{self.failed} failed, {self.timeouts} hit the time cap, {self.rebases} rebases, "
            f"mean {self.measured_steps / per:.0f} steps/transition (cap {self.worst_case_steps // per}); "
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
    from lab.sim.world import FAILED_FLAGS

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


def build(
    configs: Iterable[BuildConfig],
    out_dir: Path,
    *,
    executor: cf.Executor | None = None,
    workers: int | None = None,
    restart: bool = False,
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
        progress: show a tqdm progress bar (transitions/s, ETA) on stderr.
        unit_fn: the unit function (tests inject failures here).
        created_utc: fixed creation time for reproducible bytes.

    Raises:
        QlabError: bad config, foreign checkpoint, or a unit that failed (named in the message);
            nothing is published at a target whose build did not complete.
    """
    out_dir = Path(out_dir)
    if out_dir.exists() and not out_dir.is_dir():
        raise QlabError(f"--out {out_dir} exists and is not a folder")
    out_dir.mkdir(parents=True, exist_ok=True)
    jobs: list[Job] = []
    for config in configs:
        plan = make_plan(config)
        name = f"{plan.robot.name}-{config.terrain}.h5"
        target = out_dir / name
        if any(j.target == target for j in jobs):
            raise QlabError(f"two builds write {name}")
        job = Job(config, target, plan)
        fp = config.fingerprint(plan.robot.urdf_sha256)
        if target.exists() and not restart and _up_to_date(target, fp):
            job.skipped = True
            jobs.append(job)
            continue
        _clean_stale_temps(target)
        job.checkpoint = Checkpoint(target, fp, config.to_dict())
        done = job.checkpoint.open(restart)
        for u in sorted(done):
            try:
                job.results[u] = job.checkpoint.load(u)
            except (OSError, ValueError, KeyError):
                job.checkpoint.path(u).unlink(missing_ok=True)
        job.pending = [u for u in range(plan.n_units) if u not in job.results]
        jobs.append(job)

    total = sum(j.plan.n_transitions for j in jobs if not j.skipped)
    already = sum(sum(len(r["dx"]) for r in j.results.values()) for j in jobs if not j.skipped)
    summaries: dict[int, BuildSummary] = {}
    own_pool = executor is None
    if own_pool and any(j.pending for j in jobs):
        n = workers or os.cpu_count() or 1
        # one worker runs in this process: no pool start-up, same results
        executor = InlineExecutor() if n == 1 else cf.ProcessPoolExecutor(max_workers=n, mp_context=_mp_context())
    bar = None
    if progress and total:
        from tqdm import tqdm

        bar = tqdm(total=total, initial=already, unit="tr", desc="build", dynamic_ncols=True, smoothing=0.05)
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
        finished = executor.run_pending() if isinstance(executor, InlineExecutor) else cf.as_completed(futures)
        for fut in finished:
            ji, u = futures[fut]
            job = jobs[ji]
            try:
                res = fut.result()
            except Exception as exc:  # a worker raised: stop, name the unit, publish nothing
                for f in futures:
                    f.cancel()
                r, a, b = job.plan.unit_range(u)
                msg = str(exc).splitlines()[0] if str(exc) else ""
                raise QlabError(
                    f"unit {u} of {job.target.name} (repeat {r}, tour transitions {a}-{b - 1}) failed: "
                    f"{type(exc).__name__}: {msg}; completed units are checkpointed, rerun to resume"
                ) from None
            job.checkpoint.save(u, res)
            job.results[u] = res
            if bar is not None:
                bar.update(len(res["dx"]))
            if len(job.results) == job.plan.n_units:
                summaries[ji] = _publish(job, created_utc, t_start)
    finally:
        if bar is not None:
            bar.close()
        if own_pool and executor is not None:
            executor.shutdown(wait=True, cancel_futures=True)
    out = []
    for ji, job in enumerate(jobs):
        if job.skipped:
            out.append(
                BuildSummary(
                    job.target,
                    job.plan.robot.name,
                    job.config.terrain,
                    job.config.repeats,
                    job.plan.n_transitions,
                    0,
                    0,
                    0,
                    0,
                    0,
                    0,
                    0.0,
                    skipped=True,
                )
            )
        else:
            out.append(summaries[ji])
    return out


def _mp_context():
    import multiprocessing as mp

    # forkserver/spawn: workers never inherit a parent's PyBullet or thread state
    if "forkserver" in mp.get_all_start_methods():
        ctx = mp.get_context("forkserver")
        ctx.set_forkserver_preload(["numpy", "lab.build.builder", "lab.sim.world"])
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


def _up_to_date(target: Path, fingerprint: str) -> bool:
    try:
        db = dbfile.read(target)
    except QlabError:
        return False
    return db.attrs.get("build_fingerprint") == fingerprint and bool(db.attrs.get("complete"))


def _publish(job: Job, created_utc: str | None, t_start: float) -> BuildSummary:
    from lab.sim.world import FLAG_TIMEOUT

    plan, config = job.plan, job.config
    samples = assemble(plan, job.results)
    flags = samples.pop("_flags")
    fp = config.fingerprint(plan.robot.urdf_sha256)
    measured = int(sum(int(r["steps"].sum()) for r in job.results.values()))
    sim = int(sum(int(r["sim_steps"]) for r in job.results.values()))
    rebases = int(sum(int(r["rebases"]) for r in job.results.values()))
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
            },
            created_utc=created_utc,
        )
    except (ValueError, OSError) as exc:
        raise QlabError(f"cannot write {job.target.name}: {exc}") from None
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
    )
