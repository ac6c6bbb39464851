"""Which of the papers' findings are robust: every claim over the box of plausible robots.

The box (:func:`load_box`, ``qlab/data/robustness-box.toml`` by default) gives every quantity the
papers do not give a range and a source, and every structural choice its alternatives. The study:

1. **Points.** A scrambled Sobol sequence (``scipy.stats.qmc``, seeded) over the box's dimensions
   for the robot, one coordinate per structural option (its values in equal parts of [0, 1)).
   The first N points of a sequence do not depend on N, so a study grows by asking for more.
2. **Tables.** Each point is a robot: its servo, carpet and rest-detection numbers set, its
   structural options chosen, then one repeat of every transition (a random Euler tour, cut into
   work units of a fixed length, so the table does not depend on the number of workers) on every
   terrain the robot's claims read: the caterpillar on flat, uphill and downhill; the starfish on
   flat, with the caterpillar (box tips) on flat at the same numbers for the claims that compare
   the two.
3. **Claims** are the analysis's: ``qlab-analyze robustness`` judges every rule of the report that
   a robot's tables decide on each point's tables, by the report's own rule and evidence
   functions (:mod:`qlab.analysis.robustness`); this module measures.
4. **Noise.** One repeat is noisy; the shipped robot itself is measured with ``noise`` seeds, and
   a claim's flip rate among them (how often it disagrees with its own majority) says how much of
   the map is repeat noise.
5. **Map**: the analysis's too (the fraction of points where each claim holds, the parameters
   that decide it).

The result file (JSON) is written after every point, atomically, under a lock; a killed study
resumes from it when rerun with the same box, robot and seed.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import time
import tomllib
import warnings
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from qlab.errors import QlabError

__all__ = [
    "Dimension",
    "Option",
    "Box",
    "load_box",
    "points",
    "ROBOTS",
    "run_study",
    "tables_of",
    "DEFAULT_BOX",
]

BOX_FORMAT = "qlab-robustness-box"
RESULT_FORMAT = "qlab-robustness"
RESULT_VERSION = 1
STUDY_VERSION = 1  # part of a result file's identity: a change of what a point computes bumps it
DEFAULT_BOX = Path(__file__).resolve().parents[1] / "data" / "robustness-box.toml"
ROBOTS = {  # the robot a study is over -> the (robot, terrain) tables each point measures
    "caterpillar": (("caterpillar", "flat"), ("caterpillar", "uphill"), ("caterpillar", "downhill")),
    "starfish": (("starfish", "flat"), ("caterpillar", "flat")),
    "lamp": (),  # the lamp's points are the readings of its paper, every combination (seconds each)
    "biped": (),  # the biped's too (minutes each)
}
READING_ROBOTS = ("lamp", "biped")
LAMP_SEEDS = 10  # seeds per learning rate of a lamp point's sweep
BIPED_SEEDS = 8  # paired seeds per biped point (the sign-flip test needs at least 5 to reach p <= 0.05)
FEW_COMBINATIONS = 8  # readings with at most this many combinations are run in order; more in a seeded order
# The settings of each biped reading (the box names them; [Park 2004]'s sentences are in the box file).
BIPED_READINGS = {
    "step_length": {"c": {"step_length": "c"}, "m/c": {"step_length": "m/c"}},
    "failure_limits": {
        "on the outermost edges": {"angle_limit_deg": 10.0, "zmp_limit_mm": 70.0},
        "one bin beyond": {"angle_limit_deg": 14.0, "zmp_limit_mm": 95.0},  # the outer bins as wide as the next
    },
    "push_decay": {"15 ticks": {"push_decay_ticks": 15}, "30 ticks": {"push_decay_ticks": 30}},
    "tau": {"3": {"tau": 3.0}, "10": {"tau": 10.0}, "30": {"tau": 30.0}},
}


# ----- the box --------------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class Dimension:
    """One quantity of the box: its range, how it is sampled, where the range comes from."""

    name: str
    low: float
    high: float
    scale: str
    unit: str
    robots: tuple[str, ...]
    source: str

    def value(self, u: float) -> float:
        """The value at ``u`` in [0, 1): evenly in the range, or in its logarithm."""
        if self.scale == "log":
            return float(math.exp(math.log(self.low) + u * (math.log(self.high) - math.log(self.low))))
        return float(self.low + u * (self.high - self.low))


@dataclasses.dataclass(frozen=True)
class Option:
    """A structural choice: a robot description per value."""

    name: str
    robot: str
    values: dict
    source: str

    def value(self, u: float) -> str:
        """The value at ``u`` in [0, 1): the values in equal parts, in the file's order."""
        keys = list(self.values)
        return keys[min(len(keys) - 1, int(u * len(keys)))]


@dataclasses.dataclass(frozen=True)
class Box:
    """The box of plausible robots (see the module's description)."""

    dimensions: tuple[Dimension, ...]
    options: tuple[Option, ...]
    readings: tuple
    refine: dict
    segment_length: int
    path: str
    sha256: str

    def fingerprint(self, robot: str) -> str:
        """SHA-256 of what a study over ``robot`` reads from the box (another robot's entries may change)."""
        dims, opts = self.for_robot(robot)
        blob = {  # what is computed, not how it is described (a source's wording may change)
            "dimensions": [[d.name, d.low, d.high, d.scale, list(d.robots)] for d in dims],
            "options": [[o.name, o.robot, o.values] for o in opts],
            "readings": [[r[0], r[1], list(r[2])] for r in self.readings if r[1] == robot],
            "refine": self.refine,
            "segment_length": self.segment_length,
        }
        return hashlib.sha256(json.dumps(blob, sort_keys=True).encode()).hexdigest()

    def for_robot(self, robot: str) -> tuple[list[Dimension], list[Option]]:
        """The dimensions and options of a study over ``robot``."""
        return [d for d in self.dimensions if robot in d.robots], [o for o in self.options if o.robot == robot]


def load_box(path: str | Path | None = None) -> Box:
    """Read and check a box file (a QlabError names the first problem)."""
    from qlab.calibration.model import PARAMETERS

    path = Path(path) if path is not None else DEFAULT_BOX
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        raise QlabError(f"--box {path}: no such file") from None
    except OSError as exc:
        raise QlabError(f"--box {path}: cannot read it ({exc.strerror})") from None
    try:
        data = tomllib.loads(raw.decode())
    except (UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise QlabError(f"--box {path}: not a TOML file ({str(exc).splitlines()[0]})") from None
    if data.get("format") != BOX_FORMAT:
        raise QlabError(f"--box {path}: not a robustness box (format must be {BOX_FORMAT!r})")
    known = set(PARAMETERS) | {f"world.{f.name}" for f in dataclasses.fields(_world_type())}
    dims = []
    for i, d in enumerate(data.get("dimension", [])):
        where = f"--box {path}: dimension {i + 1}"
        try:
            name, low, high = str(d["name"]), float(d["low"]), float(d["high"])
            scale, robots, source = d.get("scale", "linear"), tuple(d["robots"]), str(d["source"])
        except (KeyError, TypeError, ValueError) as exc:
            raise QlabError(f"{where}: needs name, low, high, robots and source ({exc})") from None
        if name not in known:
            raise QlabError(f"{where}: unknown quantity {name!r}; valid: {', '.join(sorted(known))}")
        if not (math.isfinite(low) and math.isfinite(high) and low < high):
            raise QlabError(f"{where} ({name}): low must be below high, both finite, got {low!r} and {high!r}")
        if scale not in ("linear", "log") or (scale == "log" and low <= 0):
            raise QlabError(f"{where} ({name}): scale must be 'linear' or 'log' (log needs low > 0)")
        bad = [r for r in robots if r not in ROBOTS]
        if bad:
            raise QlabError(f"{where} ({name}): unknown robot(s) {', '.join(bad)}; valid: {', '.join(ROBOTS)}")
        if not source.strip():
            raise QlabError(f"{where} ({name}): a range needs its source")
        dims.append(Dimension(name, low, high, scale, str(d.get("unit", "")), robots, source))
    if len({d.name for d in dims}) != len(dims):
        raise QlabError(f"--box {path}: a dimension is named twice")
    opts = []
    for i, o in enumerate(data.get("option", [])):
        where = f"--box {path}: option {i + 1}"
        try:
            opt = Option(str(o["name"]), str(o["robot"]), dict(o["values"]), str(o["source"]))
        except (KeyError, TypeError, ValueError) as exc:
            raise QlabError(f"{where}: needs name, robot, values and source ({exc})") from None
        if opt.robot not in ROBOTS or len(opt.values) < 2:
            raise QlabError(f"{where} ({opt.name}): needs a known robot and at least two values")
        opts.append(opt)
    readings = []
    for i, r in enumerate(data.get("reading", [])):
        where = f"--box {path}: reading {i + 1}"
        try:
            rd = (str(r["name"]), str(r["robot"]), tuple(str(v) for v in r["values"]), str(r["source"]))
        except (KeyError, TypeError, ValueError) as exc:
            raise QlabError(f"{where}: needs name, robot, values and source ({exc})") from None
        if rd[1] not in READING_ROBOTS or len(rd[2]) < 2:
            raise QlabError(f"{where} ({rd[0]}): needs a robot of {', '.join(READING_ROBOTS)} and at least two values")
        readings.append(rd)
    settings = data.get("settings", {})
    refine = {str(k): int(v) for k, v in dict(settings.get("refine", {})).items()}
    seg = int(settings.get("segment_length", 160))
    if seg < 2 or any(v < 0 or v > 4 for v in refine.values()):
        raise QlabError(f"--box {path}: settings.segment_length must be >= 2 and refine levels 0..4")
    box = Box(tuple(dims), tuple(opts), tuple(readings), refine, seg, str(path), hashlib.sha256(raw).hexdigest())
    for p in points(box, "lamp", 1) if any(r[1] == "lamp" for r in readings) else []:
        _lamp_reading(p)  # every reading value is one qlab knows
    return box


def _world_type():
    from qlab.sim.world import WorldConfig

    return WorldConfig


def points(box: Box, robot: str, n: int, seed: int = 0) -> list[dict]:
    """The first ``n`` quasi-random points of the box for ``robot``: {"values": {...}, "options": {...}}.

    A robot of readings (the lamp) has every combination of its readings as its points, in order,
    whatever ``n`` asks for (``n`` caps them).
    """
    from scipy.stats import qmc

    if robot in READING_ROBOTS:
        import itertools

        rd = [r for r in box.readings if r[1] == robot]
        combos = list(itertools.product(*(r[2] for r in rd)))
        if len(combos) > FEW_COMBINATIONS:  # a study of n points samples the combinations evenly
            order = np.random.default_rng(np.random.SeedSequence([seed, 31])).permutation(len(combos))
            combos = [combos[i] for i in order]
        return [{"values": {}, "options": dict(zip([r[0] for r in rd], c, strict=True))} for c in combos][:n]

    dims, opts = box.for_robot(robot)
    d = len(dims) + len(opts)
    if n < 1:
        return []
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # scipy: balance properties need a power of 2
        u = qmc.Sobol(d, scramble=True, seed=np.random.default_rng(np.random.SeedSequence([seed, 28]))).random(n)
    out = []
    for row in u:
        values = {dim.name: dim.value(float(x)) for dim, x in zip(dims, row[: len(dims)], strict=True)}
        options = {o.name: o.value(float(x)) for o, x in zip(opts, row[len(dims) :], strict=True)}
        out.append({"values": values, "options": options})
    return out


# ----- one point --------------------------------------------------------------------------------
def _model(box: Box, robot_name: str, terrain_name: str, point: dict | None):
    """(robot, terrain, world config) of a point; None: the shipped robot as it is."""
    from qlab.calibration.model import PARAMETERS, with_parameters
    from qlab.measure.numerics import refined
    from qlab.robots import load_robot
    from qlab.sim.replay import checked_world_config
    from qlab.terrains import load_terrain

    name = robot_name
    if point is not None:
        for o in box.options:
            if o.robot == robot_name and o.name in point["options"]:
                name = o.values[point["options"][o.name]]
    robot, terrain = load_robot(name), load_terrain(terrain_name)
    world = checked_world_config({})
    for _ in range(box.refine.get(terrain_name, 0)):
        world = checked_world_config(refined(world))
    if point is not None:
        values = point["values"]
        robot, terrain = with_parameters(robot, terrain, {k: v for k, v in values.items() if k in PARAMETERS})
        w = {k.split(".", 1)[1]: v for k, v in values.items() if k.startswith("world.")}
        if w:
            world = dataclasses.replace(world, **w)
    return robot, terrain, world


def measure(robot, terrain, world, *, seed, segment_length: int, executor=None, progress=None) -> dict[str, np.ndarray]:
    """One repeat of every transition: (S, S) mean dx, dy (mm), dyaw (deg); failed ones 0, counted in "failed".

    ``progress`` is called with (walks done, walks) as each segment of the tour finishes.
    """
    from qlab.calibration.model import _run_walk
    from qlab.measure.tours import random_euler_tour

    S = robot.n_postures
    tour = random_euler_tour(S, np.random.SeedSequence([seed, 29]), start=robot.home)
    cuts = list(range(0, len(tour) - 1, segment_length)) + [len(tour) - 1]
    jobs = [(robot, terrain, world, tour[a : b + 1]) for a, b in zip(cuts[:-1], cuts[1:], strict=True) if b > a]
    results = []
    for res in executor.map(_run_walk, jobs) if executor is not None else map(_run_walk, jobs):
        results.append(res)
        if progress is not None:
            progress(len(results), len(jobs))
    out = {k: np.zeros((S, S)) for k in ("dx", "dy", "dyaw")}
    failed = np.zeros((S, S), dtype=np.int64)
    for res in results:
        for s, t, dx, dy, dyaw, _flags in res:
            if math.isfinite(dx):
                out["dx"][s, t], out["dy"][s, t], out["dyaw"][s, t] = dx, dy, dyaw
            else:
                failed[s, t] += 1
    out["failed"] = failed
    return out


def _numbers(tables: dict) -> dict:
    """The quantities the calibration targets: Type D's travel and the best cycle, per table."""
    from qlab.calibration.model import best_cycle, cycle_speed
    from qlab.paper import HARA_RESULTS

    out = {}
    for key, tab in tables.items():
        form, mm = best_cycle(tab["dx"])
        out[key] = {"best_cycle": [int(x) for x in form], "best_mm_per_step": float(mm)}
        if key.startswith("caterpillar-"):
            out[key]["type_d_mm_per_step"] = cycle_speed(tab["dx"], tuple(HARA_RESULTS["type_d_form"]))
    return out


def _lamp_reading(point: dict | None):
    from qlab.tasks.lamp.rewards import Reading

    return Reading() if point is None else Reading(**point["options"])


def _lamp_point(point: dict | None, *, seed: int) -> dict:
    """The evidence of the lamp's claims under one reading of its paper (the analysis judges it).

    Per behaviour: the learning-rate sweep (scenarios to converge and to the goal criterion per
    rate and seed), the goal rate of 2000 scenarios' greedy policy from the 25 starts (on the
    lamp's database), and the reward per 10-scenario block of the figures' 300 scenarios.
    """
    from qlab.paper import LAMP_PARAMS
    from qlab.seeding import make_rng
    from qlab.tasks.lamp.backends import DatabaseBackend, build_database
    from qlab.tasks.lamp.learning import GOAL_STARTS, goal_rate, learn, sweep
    from qlab.tasks.lamp.rewards import LEARNED
    from qlab.tasks.lamp.scenarios import database_configurations

    t0 = time.perf_counter()
    reading = _lamp_reading(point)
    db = build_database(database_configurations(), seed=seed)
    evidence = {}
    for b in LEARNED:
        sw = sweep(db, b, seeds=LAMP_SEEDS, seed=seed, reading=reading)
        learned = learn(
            DatabaseBackend(db, noise_rng=make_rng(seed + 1)), b, scenarios=2000, seed=seed, reading=reading
        )
        judge = DatabaseBackend(db, noise_rng=make_rng(seed + 7))
        rate = goal_rate(judge, b, learned.q, GOAL_STARTS, seed=seed, reading=reading)
        stage = learn(
            DatabaseBackend(db, noise_rng=make_rng(seed + 1)),
            b,
            scenarios=int(LAMP_PARAMS["figure_scenarios"]),
            seed=seed,
            reading=reading,
        )
        evidence[b] = {
            "sweep": {
                "max_scenarios": sw["max_scenarios"],
                "per_alpha": [
                    {"alpha": p["alpha"], "scenarios": p["scenarios"], "goal_reached": p["goal_reached"]}
                    for p in sw["per_alpha"]
                ],
            },
            "goal_rate": rate,
            "reward_per_10": stage.reward_per().tolist(),
        }
    return {"evidence": evidence, "numbers": {}, "failed_transitions": 0, "seconds": time.perf_counter() - t0,
            "_tables": {}}  # fmt: skip


def biped_run_config(options: dict, **task: float):
    """The learning run (learner aside) of one biped reading: its options' settings, ``task`` overriding the task's."""
    from qlab.tasks.balance.learning import RunConfig
    from qlab.tasks.balance.task import BalanceConfig

    run_kw, task_kw = {}, dict(task)
    for name, value in options.items():
        for k, v in BIPED_READINGS[name][value].items():
            (task_kw if k in {f.name for f in dataclasses.fields(BalanceConfig)} else run_kw)[k] = v
    return RunConfig(task=BalanceConfig(**task_kw), **run_kw)


def _biped_point(
    point: dict | None, *, seed: int, workers: int = 1, trials: int | None = None, executor=None, progress=None
) -> dict:
    """The evidence of the biped's two claims under one reading: successes per learner and paired seed."""
    from dataclasses import replace

    from qlab.tasks.balance.learning import run_many

    t0 = time.perf_counter()
    base = biped_run_config((point or {"options": {}})["options"])
    if trials is not None:
        base = replace(base, trials=trials, test_trials=max(1, trials // 10))
    configs = [replace(base, learner=lr) for lr in ("q", "two-mode") for _ in range(BIPED_SEEDS)]
    seeds = [seed + i for _ in range(2) for i in range(BIPED_SEEDS)]
    total, done = sum(c.trials + c.test_trials for c in configs), [0]

    def count(trials: int) -> None:
        done[0] += trials
        progress(done[0], total)

    runs = run_many(
        configs, seeds, workers=workers, record_test=0, executor=executor, progress=count if progress else None
    )
    ev = {lr: {k: [int(r[k]) for r in runs if r["learner"] == lr] for k in ("successes", "longer_than_100")}
          for lr in ("q", "two-mode")}  # fmt: skip
    ev["seeds"] = seeds[:BIPED_SEEDS]
    ev["test_trials"] = base.test_trials
    return {"evidence": ev, "numbers": {}, "failed_transitions": 0, "seconds": time.perf_counter() - t0,
            "_tables": {}}  # fmt: skip


def run_point(
    box: Box, kind: str, point: dict | None, *, seed: int, executor=None, workers: int = 1, progress=None
) -> dict:
    """Measure one point (``point`` None: the shipped robot, the noise runs).

    ``progress`` (optional) is called with (done, total) as the point's work goes: the biped's
    trials, the caterpillar's and starfish's walks over all their terrains (the lamp's: none).
    """
    if kind == "lamp":
        return _lamp_point(point, seed=seed)
    if kind == "biped":
        return _biped_point(point, seed=seed, workers=workers, executor=executor, progress=progress)
    t0 = time.perf_counter()
    raw, failed, robots = {}, 0, {}
    n = len(ROBOTS[kind])
    for j, (robot_name, terrain) in enumerate(ROBOTS[kind]):
        robot, terr, world = _model(box, robot_name, terrain, point)

        def walks(done: int, total: int, j: int = j) -> None:  # each terrain an equal share of the point
            progress(j * total + done, n * total)

        tab = measure(
            robot,
            terr,
            world,
            seed=seed,
            segment_length=box.segment_length,
            executor=executor,
            progress=walks if progress else None,
        )
        failed += int(tab["failed"].sum())
        raw[f"{robot_name}-{terrain}"] = tab
        robots[f"{robot_name}-{terrain}"] = robot.name
    return {
        "robots": robots,
        "numbers": _numbers(raw),
        "failed_transitions": failed,
        "seconds": time.perf_counter() - t0,
        "_tables": raw,
    }


# ----- the study --------------------------------------------------------------------------------
def _identity(box: Box, kind: str, seed: int) -> dict:
    return {"box_fingerprint": box.fingerprint(kind), "robot": kind, "seed": int(seed), "study_version": STUDY_VERSION}


def _read_result(path: Path, ident: dict) -> dict | None:
    if not path.exists():
        return None
    try:
        res = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise QlabError(f"{path}: not a readable study result ({exc}); move it away to start afresh") from None
    if res.get("format") != RESULT_FORMAT:
        raise QlabError(f"{path}: not a robustness study result; choose another --out")
    if {k: res.get(k) for k in ident} != ident:
        raise QlabError(
            f"{path}: a study of another box, robot or seed; choose another --out (or remove it to start afresh)"
        )
    return res


def _write(path: Path, res: dict) -> None:
    from qlab.formats.h5io import write_json_atomic

    write_json_atomic(path, res)


def record_point(box: Box, kind: str, path: str | Path) -> dict:
    """The robot a calibration record describes, as a study point: its fitted (and held) values.

    The record's robot names the structural options (``caterpillar-rounded`` is the rounded tip);
    every number the record does not set stays the robot's own. Returns {"values", "options",
    "record", "record_sha256"}.

    Raises:
        QlabError: a missing or unreadable record, one of another robot, or a value outside the
            calibration's parameters.
    """
    from qlab.calibration.model import PARAMETERS

    path = Path(path)
    try:
        raw = path.read_bytes()
        rec = json.loads(raw)
    except FileNotFoundError:
        raise QlabError(f"--at {path}: no such calibration record") from None
    except (OSError, ValueError) as exc:
        raise QlabError(f"--at {path}: not a readable calibration record ({exc})") from None
    if not isinstance(rec, dict) or not isinstance(rec.get("fitted"), dict) or "robot" not in rec:
        raise QlabError(f"--at {path}: not a calibration record (qlab calibrate writes them)")
    values = {**rec["fitted"], **(rec.get("held") or {})}
    unknown = sorted(set(values) - set(PARAMETERS))
    if unknown:
        raise QlabError(f"--at {path}: {', '.join(unknown)} is not a calibration parameter")
    if not all(isinstance(v, int | float) and math.isfinite(v) for v in values.values()):
        raise QlabError(f"--at {path}: its fitted values must be finite numbers")
    robot = Path(str(rec["robot"])).name
    names = {r for r, _ in ROBOTS.get(kind, ())}
    options = {}
    for o in box.options:
        for label, name in o.values.items():
            if name == robot:
                options[o.name] = label
    if robot not in names and not options:
        raise QlabError(
            f"--at {path}: a record of {robot}; a {kind} study measures {', '.join(sorted(names)) or 'no tables'}"
            " (or their structural options)"
        )
    return {
        "values": {k: float(v) for k, v in values.items()},
        "options": options,
        "record": path.name,
        "record_sha256": hashlib.sha256(raw).hexdigest(),
    }


def run_study(
    box: Box,
    kind: str,
    n_points: int,
    out_dir: str | Path,
    *,
    noise: int = 0,
    seed: int = 0,
    executor=None,
    workers: int = 1,
    progress=None,
    at: Sequence[str | Path] = (),
    within=None,
) -> dict:
    """Run (or resume, or extend) the study; returns the result dict written to ``out_dir``.

    Args:
        box: the box.
        kind: "caterpillar" or "starfish".
        n_points: points of the box (the first ``n_points`` of the sequence).
        out_dir: folder of ``robustness-<kind>.json`` and the points' tables (``.npz``).
        noise: runs of the shipped robot with seeds 1..noise (the repeat-noise floor).
        seed: the sequence's seed and each table's tour seed (point i: seed + i).
        executor: where the work units run (a ``concurrent.futures`` executor; None: in-process).
        workers: processes of a biped point's learning runs (they make their own pool).
        progress: called with (done, total, label) after each point.
        within: called with (label, done, total) as a point's work goes (:func:`run_point`).
        at: calibration records (``qlab calibrate``'s JSON) whose robots are measured too, once
            each, as the result's ``calibrated`` entries (:func:`record_point`): the claims a
            fit was not made on, judged on the robot it made.
    """
    from qlab.formats.h5io import write_npz_atomic
    from qlab.measure.builder import BuildLock

    if kind not in ROBOTS:
        raise QlabError(f"unknown study robot {kind!r}; valid: {', '.join(ROBOTS)}")
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / f"robustness-{kind}.json"
    ident = _identity(box, kind, seed)
    dims, opts = box.for_robot(kind)
    named = "qlab/data/robustness-box.toml" if Path(box.path) == DEFAULT_BOX else Path(box.path).name
    lock = BuildLock(path).acquire()
    try:
        res = _read_result(path, ident) or {
            "format": RESULT_FORMAT,
            "format_version": RESULT_VERSION,
            **ident,
            "box": named,
            "box_sha256": box.sha256,
            "dimensions": [dataclasses.asdict(d) for d in dims],
            "options": [dataclasses.asdict(o) for o in opts]
            + [
                {"name": r[0], "robot": r[1], "values": {v: v for v in r[2]}, "source": r[3]}
                for r in box.readings
                if r[1] == kind
            ],
            "points": [],
            "noise": [],
        }
        res["box"] = named  # a description (the identity is the fingerprint): as this run names it
        todo = [("point", i, p) for i, p in enumerate(points(box, kind, n_points, seed)) if i >= len(res["points"])]
        todo += [("noise", k, None) for k in range(len(res["noise"]), noise)]
        res.setdefault("calibrated", [])
        have = {c["record_sha256"] for c in res["calibrated"]}
        for rec in at:  # the robots calibration records describe, each measured once
            p = record_point(box, kind, rec)
            if p["record_sha256"] not in have:
                have.add(p["record_sha256"])
                todo.append(("calibrated", len(res["calibrated"]) + sum(w == "calibrated" for w, *_ in todo), p))
        total, done = len(todo), 0
        tables_dir = out_dir / f"robustness-{kind}-tables"
        if ROBOTS[kind]:
            tables_dir.mkdir(exist_ok=True)
        for what, i, p in todo:
            s = seed + {"point": 0, "noise": 1_000_000, "calibrated": 2_000_000}[what] + i
            step = None if within is None else (lambda d, t, label=f"{what} {i}": within(label, d, t))
            r = run_point(box, kind, p, seed=s, executor=executor, workers=workers, progress=step)
            raw = r.pop("_tables")
            if raw:
                write_npz_atomic(
                    tables_dir / f"{what}-{i:04d}.npz",
                    {f"{name}/{k}": v for name, tab in raw.items() for k, v in tab.items()},
                )
            entry = {"index": i, "seed": s, **(p or {"values": {}, "options": {}}), **r}
            res[{"point": "points", "noise": "noise", "calibrated": "calibrated"}[what]].append(entry)
            _write(path, res)
            done += 1
            if progress is not None:
                progress(done, total, f"{what} {i}")
        res["path"] = str(path)
        return res
    finally:
        lock.release()


def tables_of(out_dir: str | Path, kind: str, what: str, index: int) -> dict[str, dict[str, np.ndarray]]:
    """A point's stored tables: "<robot>-<terrain>" -> {"dx", "dy", "dyaw", "failed"} (S, S) arrays."""
    path = Path(out_dir) / f"robustness-{kind}-tables" / f"{what}-{index:04d}.npz"
    try:
        with np.load(path) as z:
            out: dict[str, dict[str, np.ndarray]] = {}
            for k in z.files:
                name, measure_ = k.split("/", 1)
                out.setdefault(name, {})[measure_] = z[k]
    except FileNotFoundError:
        raise QlabError(f"{path}: the point's tables are missing; rerun qlab study robustness to measure it") from None
    except (OSError, ValueError) as exc:
        raise QlabError(f"{path}: damaged tables ({exc}); remove it and rerun qlab study robustness") from None
    return out
