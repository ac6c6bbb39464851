"""Adaptive, certified build vs the exhaustive build, side by side.

Two measurements:

1. **Replay** (default): the adaptive build's decisions run against each exhaustive database,
   drawing its stored repeats (without replacement) instead of executing; per database,
   tolerance and seed: certified or not, the certified (or final incumbent) cycle, whether it
   equals the exhaustive optimum (Karp on the database's means) or is within the tolerance of
   it, the executions used and their fraction of the exhaustive build (S^2 x its repeats, and
   S^2 x 16).
2. **Real** (``--real ROBOT``): the exhaustive build (``--repeats``) and the adaptive build of
   the same robot and terrain in PyBullet, one after the other, with their wall times.

Run: ``python benchmarks/bench_adaptive.py`` and
``python benchmarks/bench_adaptive.py --real caterpillar --repeats 16 --workers 2``, or against a
shipped database and its measured build time:
``python benchmarks/bench_adaptive.py --real caterpillar --against caterpillar-flat --against-seconds 600``.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np
from qlab.formats import reward_db
from qlab.formats.catalog import find_database
from qlab.measure.adaptive import AdaptiveConfig, adaptive_build, bound_violations, physical_bound, replay_build
from qlab.measure.builder import BuildConfig, build
from qlab.offline.exact import karp
from qlab.robots import load_robot

SHIPPED = ("caterpillar-flat", "caterpillar-uphill", "caterpillar-downhill", "starfish-flat")


def cycle_mean(mean: np.ndarray, states) -> float:
    """Mean of ``mean`` over the closed cycle ``states``."""
    s = list(states)
    return float(np.mean([mean[a, b] for a, b in zip(s, s[1:] + s[:1], strict=True)]))


def replay(names, tolerances, seeds, confidence) -> list[dict]:
    """The replay table's rows."""
    rows = []
    for name in names:
        db = reward_db.read(find_database(name))
        n = db.n_states
        bound, info = physical_bound(load_robot(db.robot), db.postures)
        viol = bound_violations(db, bound)
        opt = karp(np.broadcast_to(np.arange(n), (n, n)), db.mean["dx"], np.ones((n, n), bool))
        for tol in tolerances:
            for seed in seeds:
                t0 = time.perf_counter()
                res, _ = replay_build(db, AdaptiveConfig(tolerance=tol, confidence=confidence), bound=bound, seed=seed)
                dt = time.perf_counter() - t0
                c = res.certificate
                inc = c.incumbent.states if c.incumbent is not None else ()
                true_inc = cycle_mean(db.mean["dx"], inc) if inc else float("nan")
                rows.append(
                    {
                        "database": name,
                        "repeats": db.n_repeats,
                        "tolerance": tol,
                        "seed": seed,
                        "certified": c.certified,
                        "stop": res.stop,
                        "cycle": list(inc),
                        "optimum": list(opt.states),
                        "same_as_optimum": tuple(inc) == tuple(opt.states),
                        "shortfall": 1.0 - true_inc / opt.mean,
                        "within_tolerance": true_inc >= (1.0 - tol) * opt.mean,
                        "lower": c.lower,
                        "upper": c.upper,
                        "optimum_mean": opt.mean,
                        "executions": res.executions,
                        "measured": res.measured_transitions,
                        "fraction_of_own": res.executions / (n * n * db.n_repeats),
                        "fraction_of_16": res.executions / (n * n * 16),
                        "decision_seconds": dt,
                        "bound_violations": viol["violations"],
                        "bound_worst_ratio": viol["worst_ratio"],
                        "reach_mm": info["reach_mm"],
                    }
                )
                r = rows[-1]
                print(
                    f"{name:22s} tol {tol:<5g} seed {seed}: {'certified' if r['certified'] else 'not certified':13s} "
                    f"{'-'.join(map(str, inc)):>16s} (opt {'-'.join(map(str, opt.states))}) "
                    f"shortfall {100 * r['shortfall']:5.2f}%  L {c.lower:6.3f} U {c.upper:6.3f}  "
                    f"{res.executions:6d} exec = {100 * r['fraction_of_own']:5.1f}% of own, "
                    f"{100 * r['fraction_of_16']:5.1f}% of 16 repeats; {dt:.1f} s",
                    flush=True,
                )
    return rows


def real(
    robot, terrain, repeats, workers, tolerance, confidence, max_repeats, against=None, against_seconds=None
) -> dict:
    """Both builds in PyBullet, wall times side by side.

    With ``against`` (a database name or path) the exhaustive build is not run again: that
    database is the exhaustive one, and ``against_seconds`` its measured build time.
    """
    out = {}
    with tempfile.TemporaryDirectory() as tmp:
        if against is None:
            t0 = time.perf_counter()
            config = BuildConfig(robot, terrain, repeats=repeats)
            (summary,) = build([config], Path(tmp) / "exhaustive", workers=workers, progress=False)
            out["exhaustive_seconds"] = time.perf_counter() - t0
            db = reward_db.read(summary.path)
        else:
            db = reward_db.read(find_database(against))
            out["exhaustive_seconds"] = against_seconds
            repeats = db.n_repeats
        n = db.n_states
        opt = karp(np.broadcast_to(np.arange(n), (n, n)), db.mean["dx"], np.ones((n, n), bool))
        t0 = time.perf_counter()
        res = adaptive_build(
            BuildConfig(robot, terrain, repeats=1),
            Path(tmp) / "adaptive",
            AdaptiveConfig(tolerance=tolerance, confidence=confidence, max_repeats=max_repeats),
            workers=workers,
            progress=False,
        )
        out["adaptive_seconds"] = time.perf_counter() - t0
        c = res.certificate
        inc = c.incumbent.states if c.incumbent is not None else ()
        out.update(
            robot=robot,
            terrain=terrain,
            exhaustive_executions=n * n * repeats,
            exhaustive_optimum=list(opt.states),
            exhaustive_optimum_mean=opt.mean,
            adaptive=res.record(),
            adaptive_cycle_on_exhaustive_means=cycle_mean(db.mean["dx"], inc) if inc else None,
            ratio_executions=res.executions / (n * n * repeats),
            ratio_seconds=out["adaptive_seconds"] / out["exhaustive_seconds"] if out["exhaustive_seconds"] else None,
        )
    print(json.dumps(out, indent=2))
    return out


def main() -> None:
    """Run the benchmark."""
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--db", action="append", help="shipped database names (default: all four)")
    p.add_argument("--tolerance", type=float, action="append", help="tolerances (default 0.02, 0.05, 0.1)")
    p.add_argument("--seeds", type=int, default=3, help="replay seeds per case (default 3)")
    p.add_argument("--confidence", type=float, default=0.95)
    p.add_argument("--real", metavar="ROBOT", help="run the exhaustive and the adaptive build of ROBOT in PyBullet")
    p.add_argument("--terrain", default="flat")
    p.add_argument("--repeats", type=int, default=16)
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--max-repeats", type=int, default=1024)
    p.add_argument("--against", help="with --real: an existing exhaustive database instead of building one")
    p.add_argument("--against-seconds", type=float, help="with --against: its measured build time (s)")
    p.add_argument("--json", type=Path, help="write the rows as JSON here")
    a = p.parse_args()
    if a.real:
        tol = (a.tolerance or [0.02])[0]
        rows = real(
            a.real, a.terrain, a.repeats, a.workers, tol, a.confidence, a.max_repeats, a.against, a.against_seconds
        )
    else:
        rows = replay(a.db or SHIPPED, a.tolerance or [0.02, 0.05, 0.1], range(a.seeds), a.confidence)
    if a.json:
        a.json.write_text(json.dumps(rows, indent=2))


if __name__ == "__main__":
    main()
