"""The search: evaluate a parameter set against the targets, fit, and the sensitivity table."""

from __future__ import annotations

import dataclasses
import math
import time
from pathlib import Path

import numpy as np
from qlab.calibration.model import (
    PARAMETERS,
    _map,
    best_cycle,
    current_values,
    cycle_speed,
    cycle_walk,
    measure_table,
    with_parameters,
)
from qlab.calibration.records import RECORD_FORMAT, RECORD_VERSION, write_record
from qlab.calibration.targets import Targets, check_contact, check_ranges, check_targets
from qlab.errors import QlabError
from qlab.measure.pools import worker_pool
from qlab.robots import RobotSpec, load_robot
from qlab.terrains import Terrain, load_terrain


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
