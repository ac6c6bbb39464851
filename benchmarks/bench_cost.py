"""Cost model of a database build: seconds per transition on one core, and predicted build times.

For each robot, the builder's own walk executor (``qlab.measure.builder.run_walk``, the same
world, settle-in, failure handling and rebase policy as a build's work unit) runs the first
``--sample`` transitions of repeat 0's Euler tour at the default physics, serially in this one
process (one core). The mean wall time per transition ``t`` then predicts a build of S postures,
R repeats and T terrains on C cores as

    S * S * R * T * t / C        ("ideal": perfect scaling, no scheduling overhead)

and, because a build is cut into work units of ``--segment-length`` transitions (625 by
default) and a unit runs on one core, as the makespan of those units spread over C cores
("units": the ideal time, or the longest unit chain when there are fewer units than cores).
``t`` includes the world's creation and the settle-in of one walk, spread over ``--sample``
transitions instead of a unit's 625: a slight over-estimate. It does not include the numerics
check ``qlab build`` runs after a build (``--no-check-numerics`` skips it).

    python benchmarks/bench_cost.py                       # caterpillar, starfish, caterpillar6
    python benchmarks/bench_cost.py caterpillar --sample 30 --json
"""

from __future__ import annotations

import argparse
import heapq
import json
import platform
import sys
import time

import pybullet
from qlab.measure.builder import BuildConfig, make_plan, repeat_tour, run_walk

CORES = (1, 2, 8, 32, 128)
SEGMENT_LENGTH = 625  # qlab build's default --segment-length
# (name, [(robot, terrain, repeats), ...]): the builds to predict, kept when every robot was measured
BUILDS = [
    (
        "paper preset (caterpillar flat/uphill/downhill x16 + starfish flat x16)",
        [("caterpillar", t, 16) for t in ("flat", "uphill", "downhill")] + [("starfish", "flat", 16)],
    ),
    ("caterpillar6 flat x16", [("caterpillar6", "flat", 16)]),
]


def seconds_per_transition(robot: str, terrain: str, sample: int) -> dict:
    """Run the first ``sample`` transitions of repeat 0's tour in this process; time them."""
    config = BuildConfig(robot, terrain, repeats=1)
    plan = make_plan(config)
    walk = repeat_tour(plan, 0)[: sample + 1]
    t0 = time.perf_counter()
    res = run_walk(config.to_dict(), walk, 0)
    wall = time.perf_counter() - t0
    n = len(walk) - 1
    return {
        "robot": robot,
        "terrain": terrain,
        "postures": plan.n_states,
        "transitions": n,
        "wall_seconds": wall,
        "seconds_per_transition": wall / n,
        "transitions_per_second": n / wall,
        "mean_steps_per_transition": float(res["steps"].mean()),
    }


def unit_makespan(unit_seconds: list[float], cores: int) -> float:
    """Wall time of independent units on ``cores`` cores, longest first onto the least-loaded core."""
    load = [0.0] * min(cores, len(unit_seconds))
    for s in sorted(unit_seconds, reverse=True):
        heapq.heapreplace(load, load[0] + s)
    return max(load)


def predict(parts, measured: dict, cores=CORES, segment_length: int = SEGMENT_LENGTH) -> dict:
    """Predicted wall seconds of a build made of ``parts`` [(robot, terrain, repeats)], per core count."""
    transitions, seconds, units = 0, 0.0, []
    for robot, _terrain, repeats in parts:
        m = measured[robot]
        n = m["postures"] ** 2 * repeats
        transitions += n
        seconds += n * m["seconds_per_transition"]
        per_repeat = [min(segment_length, m["postures"] ** 2 - a) for a in range(0, m["postures"] ** 2, segment_length)]
        units += [k * m["seconds_per_transition"] for k in per_repeat] * repeats
    return {
        "transitions": transitions,
        "units": len(units),
        "ideal_seconds": {c: seconds / c for c in cores},
        "units_seconds": {c: unit_makespan(units, c) for c in cores},
    }


def hms(s: float) -> str:
    """Seconds as a short human duration."""
    if s < 120:
        return f"{s:.0f} s"
    if s < 7200:
        return f"{s / 60:.1f} min"
    return f"{s / 3600:.1f} h"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("robots", nargs="*", default=["caterpillar", "starfish", "caterpillar6"])
    ap.add_argument("--terrain", default="flat", help="terrain of the measurement (default: flat)")
    ap.add_argument("--sample", type=int, default=60, help="transitions measured per robot (default: 60)")
    ap.add_argument("--json", action="store_true", help="print one JSON object instead of the tables")
    args = ap.parse_args()
    if args.sample < 1:
        ap.error("--sample must be at least 1")

    machine = {
        "platform": platform.platform(),
        "processor": platform.processor() or platform.machine(),
        "python": sys.version.split()[0],
        "pybullet": pybullet.getAPIVersion(),
    }
    try:
        from importlib.metadata import version

        machine["pybullet"] = version("pybullet")
    except Exception:  # noqa: BLE001 - the API version stays
        pass

    measured = {r: seconds_per_transition(r, args.terrain, args.sample) for r in args.robots}
    builds, covered = {}, set()
    for name, parts in BUILDS:
        if all(r in measured for r, _, _ in parts):
            builds[name] = predict(parts, measured)
            covered |= {r for r, _, _ in parts}
    for robot in measured:  # any other robot: its own x16 build
        if robot not in covered:
            builds[f"{robot} {args.terrain} x16"] = predict([(robot, args.terrain, 16)], measured)

    if args.json:
        print(json.dumps({"machine": machine, "sample": args.sample, "measured": measured, "builds": builds}))
        return 0
    print(
        f"machine: {machine['platform']}, {machine['processor']}, Python {machine['python']}, "
        f"pybullet {machine['pybullet']}"
    )
    print(f"one core, first {args.sample} transitions of repeat 0's tour, terrain {args.terrain}, default physics\n")
    print(f"{'robot':<14}{'S':>5}{'s/transition':>14}{'transitions/s/core':>20}{'steps/transition':>18}")
    for m in measured.values():
        print(
            f"{m['robot']:<14}{m['postures']:>5}{m['seconds_per_transition']:>14.4f}"
            f"{m['transitions_per_second']:>20.1f}{m['mean_steps_per_transition']:>18.0f}"
        )
    for name, b in builds.items():
        print(f"\n{name}: {b['transitions']} transitions, {b['units']} units of <= {SEGMENT_LENGTH}")
        print(f"  {'cores':>6}{'ideal':>12}{'units':>12}")
        for c in CORES:
            print(f"  {c:>6}{hms(b['ideal_seconds'][c]):>12}{hms(b['units_seconds'][c]):>12}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
