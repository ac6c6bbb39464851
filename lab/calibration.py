"""Calibration: fit a robot's free physical parameters to measured targets, and keep the record.

The servo and carpet models (``robot.toml [servo]``, ``terrains.toml [surfaces.carpet]``) have
parameters no data sheet gives: the servo's dead band, stiffness (proportional band) and damping,
the carpet pile's tangential stiffness and damping, its friction. :func:`calibrate` fits the ones
a targets file declares free (each with a range) to measured targets, and writes a calibration
record (targets, fitted values, residuals, the search history) that the robot's ``robot.toml``
cites, so every database built from the robot cites it too (the record is part of the robot's
fingerprint).

Targets (TOML) are quantities measured on the real robot, e.g. from [Hara] 4.1-4.2::

    robot = "caterpillar"
    terrain = "flat"
    [[free]]
    name = "carpet.pile_stiffness"   # N/m
    low = 50.0
    high = 800.0
    [[target]]
    kind = "cycle_speed"              # the cycle's mean travel per step (mm/step)
    cycle = [2, 14, 20]
    value = 4.3
    [[target]]
    kind = "cycle_is_best"            # no cycle of the table beats it (relative gap, 0 = best)
    cycle = [2, 14, 20]

or a CSV of transitions measured on a rig (columns ``from,to,dx,dy,dyaw``; mm, mm, deg), which
are re-executed, each from a settled start, and compared one by one.

The search is a Latin-hypercube design over the free ranges followed by a bounded Nelder-Mead
from the best design point (scipy), each evaluation one tour of the transitions that matter (the
whole table when a target asks which cycle is best) with one repeat.

Example:
    >>> rec = load_record("caterpillar")  # doctest: +SKIP
    >>> rec["fitted"], rec["residuals"]  # doctest: +SKIP
"""

from __future__ import annotations

import csv
import dataclasses
import json
import math
import time
import tomllib
from pathlib import Path

import numpy as np
from qlab.errors import QlabError
from qlab.measure.pools import worker_pool
from qlab.robots import RobotSpec, load_robot
from qlab.terrains import Terrain, load_terrain
from qlab.units import direction_deg, wrap_deg

RECORD_FORMAT = "qlab-calibration-record"
RECORD_VERSION = 1
RECORD_FILE = "calibration.json"

# Every parameter a calibration may free: name -> (where it lives, field, unit).
PARAMETERS = {
    "servo.dead_band_deg": ("servo", "dead_band_deg", "deg"),
    "servo.stall_torque_nm": ("servo", "stall_torque_nm", "N*m"),
    "servo.no_load_speed_dps": ("servo", "no_load_speed_dps", "deg/s"),
    "servo.proportional_band_deg": ("servo", "proportional_band_deg", "deg"),
    "servo.damping_nms": ("servo", "damping_nms", "N*m*s/rad"),
    "servo.rotor_inertia_kgm2": ("servo", "rotor_inertia_kgm2", "kg*m^2"),
    "carpet.pile_stiffness": ("surface", "pile_stiffness", "N/m"),
    "carpet.pile_damping": ("surface", "pile_damping", "N*s/m"),
    "carpet.lateral_friction": ("surface", "lateral_friction", "1"),
}
TARGET_KINDS = ("cycle_speed", "cycle_is_best")


@dataclasses.dataclass(frozen=True)
class FreeParameter:
    """A parameter the search may move, within [low, high] (its unit is in :data:`PARAMETERS`)."""

    name: str
    low: float
    high: float

    def __post_init__(self):
        if self.name not in PARAMETERS:
            raise QlabError(f"free parameter {self.name!r} unknown; valid: {', '.join(PARAMETERS)}")
        if not (_num(self.low) and _num(self.high) and self.low < self.high):
            raise QlabError(f"free parameter {self.name}: need finite low < high, got {self.low!r}, {self.high!r}")


@dataclasses.dataclass(frozen=True)
class Target:
    """One measured quantity the model must reproduce."""

    kind: str  # "cycle_speed" (mm/step) or "cycle_is_best"
    cycle: tuple[int, ...]
    value: float = 0.0  # mm/step for cycle_speed; unused for cycle_is_best
    weight: float = 1.0
    source: str = ""

    def describe(self) -> str:
        """A short human label, e.g. 'cycle 2-14-20 travels 4.3 mm/step'."""
        form = "-".join(str(s) for s in self.cycle)
        if self.kind == "cycle_speed":
            return f"cycle {form} travels {self.value:g} mm/step"
        return f"cycle {form} is the best cycle"


@dataclasses.dataclass(frozen=True)
class Targets:
    """A targets file: robot, terrain, free parameters, targets (or measured transitions)."""

    robot: str
    terrain: str
    free: tuple[FreeParameter, ...]
    targets: tuple[Target, ...] = ()
    transitions: tuple[tuple[int, int, float, float, float], ...] = ()  # measured (from, to, dx, dy, dyaw)
    path: str = ""
    hold: tuple[tuple[str, float], ...] = ()  # parameters held at these values during the fit ([hold])

    @property
    def needs_table(self) -> bool:
        """True if a target asks which cycle is best (then every transition is executed)."""
        return any(t.kind == "cycle_is_best" for t in self.targets)


def _num(v) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)


# ----- reading targets -----------------------------------------------------------------------
def read_targets(path: str | Path, robot: str | None = None, free: list[FreeParameter] | None = None) -> Targets:
    """Read a targets TOML, or a CSV of measured transitions (then ``robot`` and ``free`` are needed).

    Raises:
        QlabError: unreadable file, unknown keys, wrong types, unknown parameter or target kind.
    """
    path = Path(path)
    if path.suffix.lower() == ".csv":
        return _read_csv(path, robot, free)
    try:
        d = tomllib.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise QlabError(f"cannot read targets file {path.name}: {exc}") from None
    allowed = {"robot", "terrain", "free", "target", "transitions_csv", "hold"}
    for k in d:
        if k not in allowed:
            raise QlabError(f"{path.name}: unknown key {k!r}; valid keys: {', '.join(sorted(allowed))}")
    if not isinstance(d.get("robot", robot or ""), str) or not isinstance(d.get("terrain", "flat"), str):
        raise QlabError(f"{path.name}: robot and terrain must be strings")
    free_list = [_free(f, path.name, i) for i, f in enumerate(_tables(d.get("free", []), path.name, "free"))]
    targets = [_target(t, path.name, i) for i, t in enumerate(_tables(d.get("target", []), path.name, "target"))]
    transitions: tuple = ()
    if "transitions_csv" in d:
        if not isinstance(d["transitions_csv"], str):
            raise QlabError(f"{path.name}: transitions_csv must be a path string")
        transitions = _read_csv(
            path.parent / d["transitions_csv"], "x", [FreeParameter("servo.dead_band_deg", 0, 1)]
        ).transitions
    if not free_list:
        raise QlabError(f"{path.name}: declare at least one [[free]] parameter with low and high")
    if not targets and not transitions:
        raise QlabError(f"{path.name}: give at least one [[target]] or a transitions_csv")
    names = [f.name for f in free_list]
    if len(set(names)) != len(names):
        raise QlabError(f"{path.name}: a free parameter is listed twice: {names}")
    hold = d.get("hold", {})
    if not isinstance(hold, dict):
        raise QlabError(f"{path.name}: [hold] must be a table of parameter = value")
    for name, v in hold.items():
        if name not in PARAMETERS:
            raise QlabError(f"{path.name}: [hold] parameter {name!r} unknown; valid: {', '.join(PARAMETERS)}")
        if name in names:
            raise QlabError(f"{path.name}: {name} is both free and held")
        if not _num(v) or v < 0:
            raise QlabError(f"{path.name}: [hold] {name} must be a finite number >= 0, got {v!r}")
    return Targets(
        hold=tuple((k, float(v)) for k, v in hold.items()),
        robot=d.get("robot", robot or ""),
        terrain=d.get("terrain", "flat"),
        free=tuple(free_list),
        targets=tuple(targets),
        transitions=transitions,
        path=path.name,
    )


def _tables(v, where: str, key: str) -> list:
    if not isinstance(v, list) or not all(isinstance(x, dict) for x in v):
        raise QlabError(f"{where}: {key} must be an array of tables ([[{key}]])")
    return v


def _free(f: dict, where: str, i: int) -> FreeParameter:
    for k in f:
        if k not in ("name", "low", "high"):
            raise QlabError(f"{where}: unknown key free[{i}].{k}; valid keys: name, low, high")
    if not isinstance(f.get("name"), str) or not _num(f.get("low")) or not _num(f.get("high")):
        raise QlabError(f"{where}: free[{i}] needs name (string), low and high (numbers)")
    return FreeParameter(f["name"], float(f["low"]), float(f["high"]))


def _target(t: dict, where: str, i: int) -> Target:
    allowed = ("kind", "cycle", "value", "weight", "source")
    for k in t:
        if k not in allowed:
            raise QlabError(f"{where}: unknown key target[{i}].{k}; valid keys: {', '.join(allowed)}")
    kind = t.get("kind")
    if kind not in TARGET_KINDS:
        raise QlabError(f"{where}: target[{i}].kind must be one of {', '.join(TARGET_KINDS)}, got {kind!r}")
    cycle = t.get("cycle")
    if not (isinstance(cycle, list) and cycle and all(isinstance(s, int) and not isinstance(s, bool) for s in cycle)):
        raise QlabError(f"{where}: target[{i}].cycle must be a non-empty array of posture ids")
    value = t.get("value", 0.0)
    weight = t.get("weight", 1.0)
    if kind == "cycle_speed" and not (_num(value) and value != 0):
        raise QlabError(f"{where}: target[{i}].value must be a non-zero number of mm/step")
    if not (_num(weight) and weight > 0):
        raise QlabError(f"{where}: target[{i}].weight must be a positive number")
    if not isinstance(t.get("source", ""), str):
        raise QlabError(f"{where}: target[{i}].source must be a string")
    return Target(kind, tuple(cycle), float(value), float(weight), t.get("source", ""))


def _read_csv(path: Path, robot: str | None, free) -> Targets:
    if not robot or not free:
        raise QlabError("a CSV of measured transitions needs a robot and --free NAME=LOW:HIGH parameters")
    try:
        with open(path, newline="", encoding="utf-8") as fh:
            rows = list(csv.DictReader(fh))
    except (OSError, UnicodeDecodeError, csv.Error) as exc:
        raise QlabError(f"cannot read {path.name}: {exc}") from None
    cols = ("from", "to", "dx", "dy", "dyaw")
    out = []
    for n, row in enumerate(rows, start=2):
        try:
            s, t = int(row["from"]), int(row["to"])
            vals = tuple(float(row[c]) for c in cols[2:])
        except (KeyError, TypeError, ValueError):
            raise QlabError(f"{path.name} line {n}: need integer from, to and numbers dx, dy, dyaw") from None
        if not all(math.isfinite(v) for v in vals):
            raise QlabError(f"{path.name} line {n}: dx, dy, dyaw must be finite")
        out.append((s, t, *vals))
    if not out:
        raise QlabError(f"{path.name}: no transitions (columns {', '.join(cols)})")
    return Targets(robot=robot, terrain="flat", free=tuple(free), transitions=tuple(out), path=path.name)


# ----- the model with parameters set --------------------------------------------------------
def with_parameters(robot: RobotSpec, terrain: Terrain, values: dict[str, float]) -> tuple[RobotSpec, Terrain]:
    """The robot and terrain with ``values`` (parameter name -> value) replacing their numbers."""
    servo, surface = {}, {}
    for name, v in values.items():
        if name not in PARAMETERS:
            raise QlabError(f"unknown parameter {name!r}; valid: {', '.join(PARAMETERS)}")
        where, field, _ = PARAMETERS[name]
        (servo if where == "servo" else surface)[field] = float(v)
    new_robot = dataclasses.replace(robot, servo=dataclasses.replace(robot.servo, **servo)) if servo else robot
    new_terrain = terrain
    if surface:
        new_terrain = dataclasses.replace(terrain, surface=dataclasses.replace(terrain.surface, **surface))
    return new_robot, new_terrain


def current_values(robot: RobotSpec, terrain: Terrain, names) -> dict[str, float]:
    """The values the robot and terrain files give the parameters ``names``."""
    out = {}
    for name in names:
        where, field, _ = PARAMETERS[name]
        out[name] = float(getattr(robot.servo if where == "servo" else terrain.surface, field))
    return out


def _run_walk(args) -> list[tuple[int, int, float, float, float, int]]:
    """Worker: settle in walk[0] and execute the rest; (from, to, dx, dy, dyaw, flags) each."""
    robot, terrain, world_config, walk = args
    from qlab.sim.world import World

    out = []
    with World(robot, terrain, world_config) as w:
        w.settle(int(walk[0]))
        for k in range(1, len(walk)):
            rec = w.execute(int(walk[k]))
            out.append((rec.start, rec.target, rec.dx, rec.dy, rec.dyaw, rec.flags))
            if rec.failed:
                w.settle(rec.target)
            elif abs(w.heading_deg()) > 10 or float(np.hypot(*w.center_of_mass()[:2])) > 0.25:
                w.rebase()
    return out


def measure_table(
    robot: RobotSpec,
    terrain: Terrain,
    *,
    world_config=None,
    repeats: int = 1,
    seed: int = 0,
    workers: int = 1,
    pool=None,
) -> dict[str, np.ndarray]:
    """Execute every transition ``repeats`` times (random Euler tours) and return mean dx, dy, dyaw.

    Returns:
        dict of (S, S) arrays "dx", "dy" (mm), "dyaw" (deg) (NaN where every repeat failed),
        "failed" (count of failed repeats) and "steps" of simulation.
    """
    from qlab.measure.tours import random_euler_tour
    from qlab.seeding import spawn

    S = robot.n_postures
    walks = []
    for ss in spawn(seed, repeats):
        tour = random_euler_tour(S, ss, start=robot.home)
        cuts = np.linspace(0, len(tour) - 1, workers + 1).astype(int)
        walks += [tour[a : b + 1] for a, b in zip(cuts[:-1], cuts[1:], strict=True) if b > a]
    jobs = [(robot, terrain, world_config, w) for w in walks]
    results = _map(jobs, workers, pool)
    acc = {k: np.zeros((S, S)) for k in ("dx", "dy", "dyaw")}
    count = np.zeros((S, S))
    failed = np.zeros((S, S), dtype=int)
    for res in results:
        for s, t, dx, dy, dyaw, _flags in res:
            if math.isfinite(dx):
                acc["dx"][s, t] += dx
                acc["dy"][s, t] += dy
                acc["dyaw"][s, t] += dyaw
                count[s, t] += 1
            else:
                failed[s, t] += 1
    with np.errstate(invalid="ignore", divide="ignore"):
        out = {k: np.where(count > 0, v / np.maximum(count, 1), np.nan) for k, v in acc.items()}
    out["failed"] = failed
    return out


def _map(jobs, workers: int, pool=None):
    if pool is not None:
        return list(pool.map(_run_walk, jobs))
    if workers <= 1 or len(jobs) <= 1:
        return [_run_walk(j) for j in jobs]
    with worker_pool(workers) as ex:
        return list(ex.map(_run_walk, jobs))


def cycle_speed(dx: np.ndarray, cycle) -> float:
    """Mean travel per step (mm/step) of a cycle of postures in a (S, S) dx table."""
    c = list(cycle)
    return float(np.mean([dx[a, b] for a, b in zip(c, c[1:] + c[:1], strict=True)]))


def best_cycle(dx: np.ndarray) -> tuple[tuple[int, ...], float]:
    """The maximum mean cycle of a dx table (Karp): its postures and mm/step."""
    from qlab.offline.exact import karp

    S = dx.shape[0]
    ok = np.isfinite(dx)
    cyc = karp(np.tile(np.arange(S), (S, 1)), np.where(ok, dx, 0.0), ok)
    return cyc.states, cyc.mean


def cycle_walk(cycle, n_cycles: int) -> list[int]:
    """A walk that settles in cycle[0] and goes round the cycle ``n_cycles`` times."""
    c = list(cycle)
    return [c[0]] + (c[1:] + c[:1]) * n_cycles


# ----- objective ------------------------------------------------------------------------------
def evaluate(
    targets: Targets,
    robot: RobotSpec,
    terrain: Terrain,
    values: dict,
    *,
    world_config=None,
    workers=1,
    pool=None,
    seed=0,
) -> dict:
    """Run the model with ``values`` and return every target's model value and residual.

    A cycle_speed residual is (model - target) / target; a cycle_is_best residual is the relative
    gap (best cycle - the cycle) / best cycle (0 when the cycle is the best). The loss is the
    weighted sum of squared residuals.
    """
    r, t = with_parameters(robot, terrain, values)
    out = {"values": dict(values), "targets": []}
    if targets.targets:
        if targets.needs_table:
            table = measure_table(r, t, world_config=world_config, workers=workers, pool=pool, seed=seed)
            dx = table["dx"]
            best, best_mm = best_cycle(dx)
            out["best_cycle"], out["best_mm_per_step"] = list(best), best_mm
            out["failed_transitions"] = int((table["failed"] > 0).sum())
        else:
            dx = np.full((r.n_postures, r.n_postures), np.nan)
            walks = [cycle_walk(tg.cycle, 4) for tg in targets.targets]
            for res, w in zip(_map([(r, t, world_config, w) for w in walks], workers, pool), walks, strict=True):
                ncyc = len(w) - 1
                for s, q, x, *_ in res[ncyc // 4 :]:  # drop the first round (start-up)
                    dx[s, q] = x if math.isnan(dx[s, q]) else 0.5 * (dx[s, q] + x)
        for tg in targets.targets:
            speed = cycle_speed(dx, tg.cycle)
            if tg.kind == "cycle_speed":
                res = (speed - tg.value) / tg.value
                out["targets"].append({"target": tg.describe(), "model": speed, "want": tg.value, "residual": res})
            else:
                gap = (out["best_mm_per_step"] - speed) / abs(out["best_mm_per_step"])
                out["targets"].append(
                    {"target": tg.describe(), "model": speed, "best": out["best_mm_per_step"], "residual": gap}
                )
    if targets.transitions:
        jobs = [(r, t, world_config, [s, q]) for s, q, *_ in targets.transitions]
        for res, meas in zip(_map(jobs, workers, pool), targets.transitions, strict=True):
            _, _, dx, dy, dyaw, _ = res[0]
            scale = max(1.0, math.hypot(meas[2], meas[3]))
            out["targets"].append(
                {
                    "target": f"transition {meas[0]} -> {meas[1]}",
                    "model": [dx, dy, dyaw],
                    "want": list(meas[2:]),
                    "residual": math.hypot(dx - meas[2], dy - meas[3]) / scale if math.isfinite(dx) else 10.0,
                }
            )
    weights = [tg.weight for tg in targets.targets] + [1.0] * len(targets.transitions)
    resid = [x["residual"] if math.isfinite(x["residual"]) else 10.0 for x in out["targets"]]
    out["loss"] = float(sum(w * r * r for w, r in zip(weights, resid, strict=True)))
    return out


# ----- the search -----------------------------------------------------------------------------
def check_targets(targets: Targets, robot: RobotSpec) -> None:
    """Refuse, before any work, targets that name posture ids ``robot`` does not have.

    Raises:
        QlabError: naming the first target (or measured transition) and the valid range.
    """
    n = robot.n_postures
    for i, t in enumerate(targets.targets):
        bad = [s for s in t.cycle if not 0 <= s < n]
        if bad:
            raise QlabError(
                f"target {i} ({t.describe()}) names posture {bad[0]}, but robot {robot.name!r} has postures 0..{n - 1}"
            )
    for s, e, *_ in targets.transitions:
        if not (0 <= s < n and 0 <= e < n):
            raise QlabError(f"measured transition {s} -> {e}: robot {robot.name!r} has postures 0..{n - 1}")


def check_ranges(targets: Targets, robot: RobotSpec, terrain: Terrain) -> None:
    """Refuse, before any work, a free range whose ends the robot's or terrain's model does not accept."""
    for f in targets.free:
        for end in (f.low, f.high):
            try:
                with_parameters(robot, terrain, {f.name: end})
            except (QlabError, ValueError, TypeError) as exc:
                raise QlabError(
                    f"free parameter {f.name} range {f.low:g}..{f.high:g}: {end:g} is refused ({exc})"
                ) from None


PILE_PARAMETERS = ("carpet.pile_stiffness", "carpet.pile_damping")


def check_contact(targets: Targets, world_config) -> None:
    """Refuse freeing the carpet pile's parameters when the world's contact has no pile."""
    if world_config.pile_model == "off":
        for f in targets.free:
            if f.name in PILE_PARAMETERS:
                raise QlabError(
                    f"free parameter {f.name} has no effect: the carpet contact is rigid Coulomb friction "
                    "(the converged default, pile_model 'off'); free carpet.lateral_friction or the servo's "
                    "parameters instead"
                )


def _model(targets: Targets, robot) -> tuple[RobotSpec, Terrain]:
    """The robot and terrain a fit starts from: the files' values with the targets' [hold] applied."""
    spec, terrain = _target_robot(targets, robot), load_terrain(targets.terrain)
    return with_parameters(spec, terrain, dict(targets.hold)) if targets.hold else (spec, terrain)


def _target_robot(targets: Targets, robot) -> RobotSpec:
    """The robot to calibrate: the one given (a spec, a name or a path), else the targets file's by name."""
    if isinstance(robot, RobotSpec):
        spec = robot
    else:
        spec = load_robot(robot if robot is not None else targets.robot)
    check_targets(targets, spec)
    return spec


def calibrate(
    targets: Targets,
    *,
    robot: RobotSpec | str | None = None,
    budget: int = 30,
    design: int | None = None,
    seed: int = 0,
    workers: int = 2,
    world_config=None,
    sensitivity_step: float = 0.2,
    progress=None,
    partial: str | Path | None = None,
) -> dict:
    """Fit the free parameters of ``targets`` and return the calibration record (a JSON-able dict).

    Args:
        targets: what to fit and to what (:func:`read_targets`).
        robot: the robot to fit (a spec, a name or a robot.toml path); default the targets file's
            robot by name. A user's robot named like a built-in one is fitted as itself.
        budget: model evaluations for the search (the design plus the local method).
        design: Latin-hypercube points (default: half the budget, at least the number of free
            parameters + 1).
        seed: seeds the design and every tour.
        workers: processes that execute transitions in parallel.
        world_config: physics settings (default: :class:`qlab.sim.world.WorldConfig`).
        sensitivity_step: each parameter is moved by this fraction of its range either side of the
            fitted value for the sensitivity table (0 = no table).
        progress: optional callable ``progress(n_done, best_loss)`` after each evaluation.
        partial: if given, the search history so far is written there after every evaluation
            (a killed search keeps what it measured).

    Raises:
        QlabError: a budget too small for the design, unknown robot or terrain.
    """
    from qlab.sim.world import WorldConfig
    from scipy.optimize import minimize
    from scipy.stats import qmc

    if isinstance(budget, bool) or not isinstance(budget, int) or budget < 2:
        raise QlabError(f"budget must be an integer >= 2 evaluations, got {budget!r}")
    robot, terrain = _model(targets, robot)
    check_ranges(targets, robot, terrain)
    world_config = world_config or WorldConfig()
    check_contact(targets, world_config)
    free = targets.free
    d = len(free)
    n_design = design if design is not None else max(d + 1, budget // 2)
    if design is None and n_design > budget:
        raise QlabError(
            f"a budget of {budget} evaluations is too small for {d} free parameters: the design alone needs "
            f"{d + 1}; give --budget {d + 1} or more (or a smaller --design)"
        )
    if not 1 <= n_design <= budget:
        raise QlabError(f"design must be 1..budget ({budget}) points, got {n_design}")
    lo = np.array([f.low for f in free])
    hi = np.array([f.high for f in free])
    history: list[dict] = []
    t0 = time.perf_counter()

    def to_values(u) -> dict:
        u = np.clip(np.asarray(u, dtype=float), 0.0, 1.0)
        return {f.name: float(v) for f, v in zip(free, lo + u * (hi - lo), strict=True)}

    with worker_pool(workers) as pool:

        def loss(u, phase: str) -> float:
            if len(history) >= budget:
                return history_best()["loss"] + 1.0  # out of budget: never better than the best
            t = time.perf_counter()
            ev = evaluate(targets, robot, terrain, to_values(u), world_config=world_config, pool=pool, seed=seed)
            ev["phase"], ev["seconds"] = phase, time.perf_counter() - t
            history.append(ev)
            if progress is not None:
                progress(len(history), history_best()["loss"])
            if partial is not None:
                write_record({"format": RECORD_FORMAT, "partial": True, "history": history}, partial)
            return ev["loss"]

        def history_best() -> dict:
            return min(history, key=lambda e: e["loss"])

        sampler = qmc.LatinHypercube(d=d, seed=np.random.default_rng(seed))
        for u in sampler.random(n_design):
            loss(u, "design")
        remaining = budget - len(history)
        if remaining > 0:
            best = history_best()
            u0 = np.array([(best["values"][f.name] - f.low) / (f.high - f.low) for f in free])
            simplex = [u0] + [np.clip(u0 + 0.15 * np.eye(d)[i] * (1 if u0[i] < 0.5 else -1), 0, 1) for i in range(d)]
            minimize(
                lambda u: loss(u, "nelder-mead"),
                u0,
                method="Nelder-Mead",
                bounds=[(0.0, 1.0)] * d,
                options={"maxfev": remaining, "initial_simplex": np.array(simplex), "xatol": 0.01, "fatol": 1e-4},
            )
        best = history_best()
        search_seconds = time.perf_counter() - t0
        sens = []
        if sensitivity_step > 0:
            sens = sensitivity(
                targets, robot, terrain, best, world_config=world_config, pool=pool, seed=seed, step=sensitivity_step
            )
    edges = [
        f.name
        for f in free
        if min(best["values"][f.name] - f.low, f.high - best["values"][f.name]) < 0.02 * (f.high - f.low)
    ]
    return {
        "format": RECORD_FORMAT,
        "format_version": RECORD_VERSION,
        "robot": robot.name,
        "robot_sha256": robot.urdf_sha256,  # which robot was fitted (its URDF and robot.toml), not just its name
        "terrain": terrain.name,
        "targets_file": targets.path,
        "targets": [dataclasses.asdict(t) | {"label": t.describe()} for t in targets.targets],
        "measured_transitions": len(targets.transitions),
        "free": [{"name": f.name, "low": f.low, "high": f.high, "unit": PARAMETERS[f.name][2]} for f in free],
        "fitted": best["values"],
        # every other model parameter at the value the search held it at (e.g. an earlier stage's fit)
        "fixed": current_values(robot, terrain, [p for p in PARAMETERS if p not in best["values"]]),
        "held": dict(targets.hold),  # of "fixed", the ones the targets file set ([hold]) rather than the files
        "residuals": best["targets"],
        "loss": best["loss"],
        "best_cycle": best.get("best_cycle"),
        "best_mm_per_step": best.get("best_mm_per_step"),
        "at_range_edge": edges,
        "method": f"Latin hypercube ({n_design} points) then bounded Nelder-Mead, {budget} evaluations in all, "
        "1 repeat per evaluation",
        "evaluations": len(history),
        "search_seconds": search_seconds,
        "sensitivity": sens,
        "history": [{k: v for k, v in e.items() if k != "phase"} | {"phase": e["phase"]} for e in history],
        "world": world_config.to_dict(),
        "seed": seed,
        "workers": workers,
        "created_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }


def sensitivity(targets, robot, terrain, best: dict, *, world_config, pool, seed: int, step: float) -> list[dict]:
    """How much each free parameter moves the optimum: each moved by ``step`` of its range either side.

    Returns one row per parameter: the values tried and, at each, the best cycle, its mm/step
    and the first target's model value (e.g. the Type D speed).
    """
    rows = []
    for f in targets.free:
        row = {"parameter": f.name, "unit": PARAMETERS[f.name][2], "fitted": best["values"][f.name], "points": []}
        for sgn in (-1, 1):
            v = float(np.clip(best["values"][f.name] + sgn * step * (f.high - f.low), f.low, f.high))
            values = dict(best["values"]) | {f.name: v}
            ev = evaluate(targets, robot, terrain, values, world_config=world_config, pool=pool, seed=seed)
            row["points"].append(
                {
                    "value": v,
                    "best_cycle": ev.get("best_cycle"),
                    "best_mm_per_step": ev.get("best_mm_per_step"),
                    "targets": [t["model"] for t in ev["targets"]],
                    "loss": ev["loss"],
                }
            )
        opt = [p["best_mm_per_step"] for p in row["points"] if p["best_mm_per_step"] is not None]
        if opt and best.get("best_mm_per_step"):
            row["optimum_change_pct"] = [100.0 * (o - best["best_mm_per_step"]) / best["best_mm_per_step"] for o in opt]
        rows.append(row)
    return rows


def sensitivity_study(
    targets: Targets, record: dict, *, robot=None, step: float = 0.2, workers: int = 2, seed: int = 0
) -> dict:
    """The sensitivity table around a record's fitted values, as its own JSON-able document.

    The same rows as ``calibrate(..., sensitivity_step=step)`` writes into a record, for a record
    fitted without them (the table is an analysis of the fitted model, not part of the fit).
    """
    from qlab.sim.world import WorldConfig

    robot, terrain = _model(targets, robot)
    world_config = WorldConfig.from_dict(record["world"]) if record.get("world") else WorldConfig()
    # a parameter the record did not fit is studied around its value in the robot's and terrain's files
    unfitted = [f.name for f in targets.free if f.name not in record["fitted"]]
    values = dict(record["fitted"]) | current_values(robot, terrain, unfitted)
    best = {"values": values, "best_mm_per_step": record.get("best_mm_per_step")}
    t0 = time.perf_counter()
    with worker_pool(workers) as pool:
        rows = sensitivity(targets, robot, terrain, best, world_config=world_config, pool=pool, seed=seed, step=step)
    return {
        "format": "qlab-calibration-sensitivity",
        "robot": robot.name,
        "terrain": terrain.name,
        "fitted": record["fitted"],
        "studied_at_file_values": {k: values[k] for k in unfitted},
        "step": step,
        "rows": rows,
        "seconds": time.perf_counter() - t0,
        "created_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }


SENSITIVITY_FILE = "sensitivity.json"


# ----- records --------------------------------------------------------------------------------
def record_path(robot: str | RobotSpec) -> Path:
    """Where ``robot``'s calibration record lives (its ``robot.toml`` ``calibration`` key, or beside it)."""
    spec = robot if isinstance(robot, RobotSpec) else load_robot(robot)
    return spec.calibration if spec.calibration is not None else spec.urdf_path.parent / RECORD_FILE


def _jsonable(v):
    """``v`` with every non-finite float (a failed evaluation's model value) as None."""
    if isinstance(v, dict):
        return {k: _jsonable(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [_jsonable(x) for x in v]
    if isinstance(v, float | np.floating):
        return float(v) if math.isfinite(v) else None
    if isinstance(v, np.integer):
        return int(v)
    return v


def write_record(record: dict, path: str | Path) -> Path:
    """Write a record as JSON, published atomically by the formats layer; NaN is written as null.

    A full or read-only disk is a one-line error and leaves no temporary file.
    """
    from qlab.formats.h5io import write_bytes_atomic

    data = (json.dumps(_jsonable(record), indent=1, allow_nan=False) + "\n").encode()
    return write_bytes_atomic(Path(path), data, suffix=".json")


HELD_OUT_FILE = "held_out.json"
# the held-out claims as measured on the databases of the bristle pile, before the converged numerics
HELD_OUT_BEFORE_FILE = "held_out-pile.json"


def load_record(robot: str | RobotSpec) -> dict:
    """The calibration record of ``robot`` as a dict, with the held-out predictions if measured.

    Keys: ``robot``, ``terrain``, ``targets``, ``free`` (name, low, high, unit), ``fitted``
    (name -> value), ``residuals`` (per target: label, model, want, residual), ``sensitivity``
    (per parameter: the values tried and the optimum at each), ``history`` (every evaluation),
    ``search_seconds``, ``at_range_edge``; and ``held_out`` (list of claims: claim, paper, ours,
    unit, holds) when ``held_out.json`` exists beside the record, and ``held_out_before`` (claim
    -> the same, measured on the bristle pile before the converged numerics) when
    ``held_out-pile.json`` does. A sensitivity table computed
    after the fit (``sensitivity.json`` beside the record) fills ``sensitivity``. A fit made in
    stages keeps its earlier records beside the last as ``<record>-stage1.json``, ...: they are
    in ``earlier_stages`` (each with its ``file``), the last record's ``fixed`` holding their values.

    Raises:
        QlabError: the robot has no record, or the file is not a calibration record.
    """
    path = record_path(robot)
    try:
        rec = json.loads(path.read_text())
    except OSError:
        raise QlabError(f"no calibration record at {path.name} for this robot; run `qlab calibrate`") from None
    except ValueError as exc:
        raise QlabError(f"{path.name} is not valid JSON: {exc}") from None
    if rec.get("format") != RECORD_FORMAT or rec.get("format_version") != RECORD_VERSION:
        raise QlabError(f"{path.name} is not a version-{RECORD_VERSION} calibration record")
    rec["earlier_stages"] = []
    for stage in sorted(path.parent.glob(f"{path.stem}-stage*.json")):  # a fit in stages: the earlier records
        try:
            st = json.loads(stage.read_text())
        except (OSError, ValueError) as exc:
            raise QlabError(f"{stage.name} is not valid JSON: {exc}") from None
        if st.get("format") != RECORD_FORMAT:
            raise QlabError(f"{stage.name} is not a calibration record")
        rec["earlier_stages"].append(st | {"file": stage.name})
    sens = path.with_name(SENSITIVITY_FILE)
    if not rec.get("sensitivity") and sens.is_file():
        try:
            rec["sensitivity"] = json.loads(sens.read_text())["rows"]
        except (ValueError, KeyError) as exc:
            raise QlabError(f"{sens.name} is malformed: {exc}") from None
    held = path.with_name(HELD_OUT_FILE)
    if held.is_file():
        try:
            rec["held_out"] = json.loads(held.read_text())["claims"]
        except (ValueError, KeyError) as exc:
            raise QlabError(f"{held.name} is malformed: {exc}") from None
    before = path.with_name(HELD_OUT_BEFORE_FILE)
    if before.is_file():
        try:
            rec["held_out_before"] = {c["claim"]: c for c in json.loads(before.read_text())["claims"]}
        except (ValueError, KeyError, TypeError) as exc:
            raise QlabError(f"{before.name} is malformed: {exc}") from None
    return rec


# ----- how sure is an optimum ------------------------------------------------------------------
def optimum_stability(samples: np.ndarray, *, n_boot: int = 200, seed: int = 0) -> dict:
    """The best cycle of a table of repeated measurements, and how often it stays the best.

    The repeats (first axis) are resampled with replacement ``n_boot`` times; for each resample the
    mean table's best cycle (Karp) is compared with the full table's.

    Args:
        samples: (R, S, S) measured travel (e.g. a database's ``samples/dx``), NaN where missing.
        n_boot: bootstrap resamples.
        seed: seeds the resampling.

    Returns:
        dict: ``cycle`` (postures), ``mm_per_step``, ``fraction`` (share of resamples in which
        the same cycle is the best), ``runner_up`` (the cycle most often best otherwise, or None)
        and ``n_boot``.
    """
    from qlab.seeding import make_rng

    x = np.asarray(samples, dtype=float)
    if x.ndim != 3 or x.shape[1] != x.shape[2] or x.shape[0] < 1:
        raise QlabError(f"samples must be (repeats, S, S), got shape {x.shape}")
    if isinstance(n_boot, bool) or not isinstance(n_boot, int) or n_boot < 1:
        raise QlabError(f"n_boot must be a positive integer, got {n_boot!r}")
    full = _nanmean(x)
    best, mm = best_cycle(full)
    rng = make_rng(seed)
    wins = 0
    others: dict[tuple[int, ...], int] = {}
    for _ in range(n_boot):
        idx = rng.integers(0, x.shape[0], x.shape[0])
        cyc, _ = best_cycle(_nanmean(x[idx]))
        if cyc == best:
            wins += 1
        else:
            others[cyc] = others.get(cyc, 0) + 1
    runner = max(others, key=others.get) if others else None
    return {
        "cycle": list(best),
        "mm_per_step": mm,
        "fraction": wins / n_boot,
        "runner_up": list(runner) if runner else None,
        "n_boot": n_boot,
    }


def _nanmean(x: np.ndarray) -> np.ndarray:
    """Mean over the first axis ignoring NaN (all-NaN cells stay NaN, silently)."""
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        return np.nanmean(x, axis=0)


# ----- held-out predictions ---------------------------------------------------------------------
def _rotation_correlations(db, symmetry: str) -> dict[str, float]:
    """Correlation of each transition's mean (dx, dy, dyaw) with its image's under a symmetry."""
    from qlab.robots import load_robot

    spec = load_robot(db.robot)
    sym = spec.symmetry(symmetry)
    m = np.asarray(sym.displacement)
    sm = np.asarray(sym.state_map)
    dx, dy, dyaw = (np.asarray(db.mean[k]) for k in ("dx", "dy", "dyaw"))
    # the image of s -> s' is sm[s] -> sm[s']: its displacement is m @ (dx, dy), its turn yaw_sign * dyaw
    img = lambda a: a[np.ix_(sm, sm)]  # noqa: E731  (image table: [s, s'] -> value at [sm[s], sm[s']])
    want_x = m[0, 0] * dx + m[0, 1] * dy
    want_y = m[1, 0] * dx + m[1, 1] * dy
    ok = np.isfinite(dx) & np.isfinite(img(dx))
    corr = lambda a, b: float(np.corrcoef(a[ok], b[ok])[0, 1])  # noqa: E731
    return {
        "dx": corr(want_x, img(dx)),
        "dy": corr(want_y, img(dy)),
        "dyaw": corr(sym.yaw_sign * dyaw, img(dyaw)),
    }


def held_out_claims(databases: str | Path, *, n_boot: int = 200, seed: int = 0) -> dict:
    """Every claim of [Hara] the calibration did not fit, measured on the databases in a folder.

    Compares the paper's number with ours; nothing here feeds back into the fit. Needs
    ``caterpillar-{flat,uphill,downhill}.h5`` and ``starfish-flat.h5``.

    Returns:
        dict with ``claims`` (claim, paper, ours, unit, holds), ``optima`` (per database: best
        cycle, mm/step, bootstrap fraction it stays best, runner-up) and ``forms_by_terrain``
        (the 3 x 3 table: the optimum of each terrain, mm/step on every terrain).
    """
    from qlab.formats import reward_db
    from qlab.paper import HARA_RESULTS

    folder = Path(databases)
    dbs = {}
    for name in ("caterpillar-flat", "caterpillar-uphill", "caterpillar-downhill", "starfish-flat"):
        dbs[name] = reward_db.read(folder / f"{name}.h5")
    optima = {name: optimum_stability(db.samples["dx"], n_boot=n_boot, seed=seed) for name, db in dbs.items()}
    claims = []
    # the fitted targets, reported beside the held-out ones for reference (marked fitted)
    flat = dbs["caterpillar-flat"].mean["dx"]
    type_d = tuple(HARA_RESULTS["type_d_form"])
    claims.append(
        {
            "claim": "Type D (2-14-20) travel on flat carpet (fitted)",
            "paper": HARA_RESULTS["caterpillar_mm_per_step"],
            "ours": cycle_speed(flat, type_d),
            "unit": "mm/step",
            "fitted": True,
        }
    )
    claims.append(
        {
            "claim": "Type D is the best cycle on flat carpet (fitted)",
            "paper": "-".join(map(str, type_d)),
            "ours": "-".join(map(str, optima["caterpillar-flat"]["cycle"])),
            "unit": "cycle",
            "fitted": True,
            "holds": _same_cycle(optima["caterpillar-flat"]["cycle"], type_d),
        }
    )
    # slopes, Fig. 11: the form of each terrain, 20 steps on every terrain (per step here)
    terrains = ("flat", "uphill", "downhill")
    forms = {t: optima[f"caterpillar-{t}"]["cycle"] for t in terrains}
    table = {f: {t: cycle_speed(dbs[f"caterpillar-{t}"].mean["dx"], forms[f]) for t in terrains} for f in terrains}
    for terrain, form_name in (("uphill", "ascending"), ("downhill", "descending")):
        best_on = max(terrains, key=lambda f, t=terrain: table[f][t])
        claims.append(
            {
                "claim": f"the {form_name} form is the best of the three forms {terrain} (Fig. 11)",
                "paper": form_name,
                "ours": {"flat": "normal", "uphill": "ascending", "downhill": "descending"}[best_on],
                "unit": "form",
                "holds": best_on == terrain,
                "detail": {f: table[f][terrain] for f in terrains},
            }
        )
    star = optima["starfish-flat"]
    cat_best = optima["caterpillar-flat"]["mm_per_step"]
    claims.append(
        {
            "claim": "starfish travel per step, best +x cycle (5.1)",
            "paper": HARA_RESULTS["starfish_mm_per_step"],
            "ours": star["mm_per_step"],
            "unit": "mm/step",
        }
    )
    claims.append(
        {
            "claim": "starfish / caterpillar travel per step (5.1: 'twice')",
            "paper": HARA_RESULTS["starfish_over_caterpillar"],
            "ours": star["mm_per_step"] / cat_best,
            "unit": "ratio",
        }
    )
    heading = _cycle_heading(dbs["starfish-flat"], star["cycle"])
    claims.append(
        {
            "claim": "the starfish's best +x cycle moves along +x (5.1, Fig. 15)",
            "paper": 0.0,
            "ours": heading,
            "unit": "deg",
            "holds": abs(wrap_deg(heading)) <= 22.5,
        }
    )
    corr = _rotation_correlations(dbs["starfish-flat"], "rotate_90")
    claims.append(
        {
            "claim": "starfish +x / +y symmetry: transitions and their 90-degree images agree (5.1)",
            "paper": "symmetric robot",
            "ours": corr,
            "unit": "correlation",
            "holds": corr["dx"] >= 0.99 and corr["dy"] >= 0.99 and corr["dyaw"] >= 0.95,
        }
    )
    for w, s, aim in ((0.5, 1, 45.0), (-0.5, 1, 225.0)):
        heading = _weighting_rule_heading(dbs["starfish-flat"], w, s)
        err = wrap_deg(heading - aim)
        claims.append(
            {
                "claim": f"weighting rule w = {w:+g}, s = {s:+d} heads towards {aim:g} deg (5.2)",
                "paper": aim,
                "ours": heading,
                "unit": "deg",
                "holds": abs(err) <= 22.5,
            }
        )
    return {
        "claims": claims,
        "optima": optima,
        "forms_by_terrain": {"forms": forms, "mm_per_step": table},
        "n_boot": n_boot,
        "databases": {name: db.attrs.get("created_utc", "") for name, db in dbs.items()},
    }


def _same_cycle(a, b) -> bool:
    a, b = list(a), list(b)
    return len(a) == len(b) and any(a[i:] + a[:i] == b for i in range(len(a)))


def _weighting_rule_heading(db, w: float, s: int) -> float:
    """Direction (deg) of the best cycle under [Hara] 5.2's rule r = w rx + s sgn(w) (1 - |w|) ry."""
    rx, ry = np.asarray(db.reward["rx"]), np.asarray(db.reward["ry"])
    r = w * rx + s * math.copysign(1.0, w) * (1.0 - abs(w)) * ry
    cyc, _ = best_cycle(r)
    return _cycle_heading(db, cyc)


def _cycle_heading(db, cycle) -> float:
    """Direction (deg, counter-clockwise from +x) of the summed mean travel of a cycle's steps."""
    c = list(cycle)
    steps = list(zip(c, c[1:] + c[:1], strict=True))
    dx = sum(db.mean["dx"][a, b] for a, b in steps)
    dy = sum(db.mean["dy"][a, b] for a, b in steps)
    return direction_deg(dx, dy)
