"""Physics fidelity study (issue 2, item 5).

For N random transitions of each robot (each from a freshly settled start posture), compare the
measured dx at the default WorldConfig with (a) a 4x finer time step and (b) 4x more solver
iterations. Prints the Pearson correlation and the mean relative difference
(mean |dx_ref - dx_default| / mean |dx_ref|) for each comparison.

    python benchmarks/fidelity.py [--n 100] [--seed 0] [--terrain flat] [--json]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time

import numpy as np
from qlab.robots import load_robot
from qlab.seeding import make_rng
from qlab.sim.world import World, WorldConfig


def measure(robot, terrain, config, pairs):
    out = []
    with World(robot, terrain, config) as w:
        for s, t in pairs:
            w.settle(int(s))
            r = w.execute(int(t))
            out.append(r.dx if not r.failed else np.nan)
    return np.array(out)


def compare(ref, base):
    ok = np.isfinite(ref) & np.isfinite(base)
    corr = float(np.corrcoef(ref[ok], base[ok])[0, 1])
    rel = float(np.mean(np.abs(ref[ok] - base[ok])) / np.mean(np.abs(ref[ok])))
    return {"correlation": corr, "mean_relative_difference": rel, "n": int(ok.sum())}


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--n", type=int, default=100)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--terrain", default="flat")
    ap.add_argument("--robots", default="caterpillar,starfish")
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--solver-iterations", type=int, default=None, help="override the default's iterations")
    ap.add_argument("--time-step", type=float, default=None, help="override the default's time step (s)")
    args = ap.parse_args()
    base_cfg = WorldConfig()
    if args.solver_iterations:
        base_cfg = dataclasses.replace(base_cfg, solver_iterations=args.solver_iterations)
    if args.time_step:
        base_cfg = dataclasses.replace(base_cfg, time_step=args.time_step)
    variants = {
        "time_step/4": dataclasses.replace(base_cfg, time_step=base_cfg.time_step / 4),
        "solver_iterations*4": dataclasses.replace(base_cfg, solver_iterations=base_cfg.solver_iterations * 4),
    }
    report = {"default": base_cfg.to_dict(), "terrain": args.terrain, "n": args.n, "robots": {}}
    for name in args.robots.split(","):
        robot = load_robot(name)
        rng = make_rng(args.seed)
        pairs = rng.integers(0, robot.n_postures, size=(args.n, 2))
        t0 = time.perf_counter()
        base = measure(robot, args.terrain, base_cfg, pairs)
        res = {"default_seconds": time.perf_counter() - t0, "mean_abs_dx_mm": float(np.nanmean(np.abs(base)))}
        for label, cfg in variants.items():
            t0 = time.perf_counter()
            ref = measure(robot, args.terrain, cfg, pairs)
            res[label] = compare(ref, base) | {"seconds": time.perf_counter() - t0}
        report["robots"][name] = res
    if args.json:
        print(json.dumps(report, indent=2))
        return
    print(
        f"fidelity of dx, {args.n} random transitions on {args.terrain}; default dt={base_cfg.time_step:.5f} s, "
        f"solver iterations {base_cfg.solver_iterations}"
    )
    for name, res in report["robots"].items():
        for label in variants:
            r = res[label]
            print(
                f"  {name:12s} vs {label:20s} correlation {r['correlation']:.4f}  "
                f"mean relative difference {r['mean_relative_difference']:.3f}  (n={r['n']})"
            )


if __name__ == "__main__":
    main()
