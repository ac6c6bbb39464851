"""Builder quality bars (issue 3), measured side by side in one run.

1. Overhead: wall time of a 1-repeat caterpillar build on one worker, divided by the time of
   raw ``stepSimulation`` calls for the same number of steps on the same world (the baseline
   replays the same tour: it commands the same targets and steps exactly as many times as the
   builder did per transition, with no rest checks, measurements or bookkeeping).
2. Scaling: the same build with ``--repeats R`` on 2 workers vs 1 worker.
3. Settle detection: mean simulated time per transition vs the fixed worst case (the cap).
4. History dependence (with ``--db``): median and 95th percentile of the per-transition standard
   deviation across repeats, relative to the reward scale.

    python benchmarks/bench_builder.py [--scaling-repeats 8] [--db databases/caterpillar-flat.h5]
"""

from __future__ import annotations

import argparse
import platform
import tempfile
import time
from pathlib import Path

import numpy as np
from qlab.formats import reward_db
from qlab.measure.builder import BuildConfig, build, make_plan, repeat_perturbation, repeat_tour, run_unit
from qlab.sim.world import World


def raw_baseline(config: BuildConfig, steps_per_transition: np.ndarray, settle_steps: int) -> float:
    plan = make_plan(config)
    tour = repeat_tour(plan, 0)
    with World(plan.robot, config.terrain, config.world_config(), repeat_perturbation(plan, 0)) as w:
        c = w.client
        w._place(int(tour[0]))  # same start
        step = c.stepSimulation
        t0 = time.perf_counter()
        for _ in range(settle_steps):
            step()
        for target, n in zip(tour[1:], steps_per_transition, strict=True):
            w._command(w._targets(int(target)))
            for _ in range(int(n)):
                step()
        return time.perf_counter() - t0


def history(db_path: Path) -> dict:
    db = reward_db.read(db_path)
    out = {}
    for name, measure in (("rx", "dx"), ("ry", "dy"), ("ryaw", "dyaw")):
        rel = db.std[measure] / db.scale[name]
        rel = rel[np.isfinite(rel)]
        out[name] = (float(np.median(rel)), float(np.percentile(rel, 95)))
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scaling-repeats", type=int, default=8)
    ap.add_argument("--rounds", type=int, default=5, help="interleaved rounds of the overhead measurement")
    ap.add_argument("--no-scaling", action="store_true", help="skip the scaling measurement")
    ap.add_argument("--db", type=Path, action="append", default=[], help="database(s) for the history figure")
    args = ap.parse_args()
    print(f"machine: {platform.processor() or platform.machine()}, python {platform.python_version()}")
    cfg = BuildConfig("caterpillar", "flat", repeats=1)
    # 1. overhead (in-process single worker vs raw stepping of the same steps), interleaved
    unit = run_unit(cfg.to_dict(), 0)
    settle = int(unit["sim_steps"] - unit["steps"].sum())
    t_builds, t_raws = [], []
    for _ in range(args.rounds):
        with tempfile.TemporaryDirectory() as tmp:
            t0 = time.perf_counter()
            (s,) = build([cfg], Path(tmp), workers=1, progress=False)
            t_builds.append(time.perf_counter() - t0)
        t_raws.append(raw_baseline(cfg, unit["steps"], settle))
    ratios = [b / r for b, r in zip(t_builds, t_raws, strict=True)]
    print(
        f"1. overhead: build (1 repeat, 1 worker) {min(t_builds):.2f} s, raw stepSimulation of the same "
        f"{int(unit['sim_steps'])} steps {min(t_raws):.2f} s (best of {args.rounds}); "
        f"ratio of bests {min(t_builds) / min(t_raws):.3f}, per-round ratios "
        f"{', '.join(f'{r:.3f}' for r in ratios)} (bar <= 1.15)"
    )
    # 2. scaling
    if args.no_scaling:
        args.scaling_repeats = 0
    times = {1: float("nan"), 2: float("nan")}
    for w in (1, 2) if args.scaling_repeats else ():
        cfg_r = BuildConfig("caterpillar", "flat", repeats=args.scaling_repeats)
        with tempfile.TemporaryDirectory() as tmp:
            t0 = time.perf_counter()
            build([cfg_r], Path(tmp), workers=w, progress=False)
            times[w] = time.perf_counter() - t0
    print(
        f"2. scaling: {args.scaling_repeats} repeats, 1 worker {times[1]:.2f} s, 2 workers {times[2]:.2f} s, "
        f"speed-up {times[1] / times[2]:.2f}x (bar >= 1.8x)"
    )
    # 3. settle detection
    dt = cfg.world_config().time_step
    cap = cfg.world_config().transition_cap
    mean_s = s.measured_steps / s.transitions * dt
    print(
        f"3. settle detection: mean simulated time per transition {mean_s:.3f} s "
        f"({s.measured_steps / s.transitions:.1f} steps) vs fixed worst case {cap:.3f} s: "
        f"{cap / mean_s:.1f}x less; {s.timeouts} of {s.transitions} transitions hit the cap"
    )
    # 4. history dependence
    for p in args.db:
        h = history(p)
        txt = ", ".join(f"{k}: median {m:.4f}, p95 {q:.4f}" for k, (m, q) in h.items())
        print(f"4. history dependence {p.name}: std across repeats / reward scale: {txt}")


if __name__ == "__main__":
    main()
