"""The builder's worker protocol, timed on its own, against the work unit it carries.

A build sends each work unit (up to 625 transitions of one repeat's tour) to a worker and gets its
records back; the parent checks the worker's identity, saves the unit as a checkpoint file
(npz, sha256, fsync, rename) and loads every unit again when it assembles the database. This
script times each of those steps for a real unit of the caterpillar and sets them beside the
time the worker spends executing the unit, in one run:

- ``execute``: ``run_unit`` of one unit in this process (one core): the work;
- ``pool round trip``: submitting a no-op to the builder's own process pool (forkserver, the
  workers already started) and getting its result, the pool's fixed cost per unit;
- ``result transfer``: pickling and unpickling the unit's result (what crosses the pipe);
- ``identity check``: :func:`qlab.measure.builder.check_worker`;
- ``checkpoint save`` and ``checkpoint load``: the parent's file round trip of the unit.

    python benchmarks/bench_protocol.py                 # one caterpillar unit (625 transitions)
    python benchmarks/bench_protocol.py --limit 100     # a shorter unit (scaled to 625 in the ratio)
"""

from __future__ import annotations

import argparse
import pickle
import platform
import sys
import tempfile
import time
from pathlib import Path


def _noop(x):
    return x


def _best(fn, rounds: int) -> float:
    out = []
    for _ in range(rounds):
        t = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t)
    return min(out)


def main(argv=None) -> int:
    from qlab.measure.builder import BuildConfig, Checkpoint, check_worker, make_plan, run_unit, worker_identity
    from qlab.measure.pools import worker_pool

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--robot", default="caterpillar")
    ap.add_argument("--limit", type=int, default=None, help="execute only this many transitions of the unit")
    ap.add_argument("--rounds", type=int, default=50, help="repetitions of each protocol step (best kept)")
    args = ap.parse_args(argv)

    config = BuildConfig(robot=args.robot, terrain="flat", repeats=1)
    plan = make_plan(config)
    cd = config.to_dict()
    t = time.perf_counter()
    result = run_unit(cd, 0, args.limit)
    execute = time.perf_counter() - t
    n = int(result["dx"].size)
    identity = worker_identity(plan.robot.urdf_sha256)

    with worker_pool(1) as ex:
        ex.submit(_noop, 0).result()  # the worker started
        pool_rt = _best(lambda: ex.submit(_noop, 0).result(), args.rounds)
        pool_result = _best(lambda: ex.submit(_noop, result).result(), args.rounds)
    transfer = _best(lambda: pickle.loads(pickle.dumps(result, protocol=pickle.HIGHEST_PROTOCOL)), args.rounds)
    identity_s = _best(lambda: check_worker(dict(result), identity, "a unit"), args.rounds)
    clean = {k: v for k, v in result.items() if not k.startswith("_")}
    with tempfile.TemporaryDirectory() as tmp:
        ck = Checkpoint(Path(tmp) / "x.h5", config.fingerprint(plan.robot.urdf_sha256), cd)
        ck.open(restart=False)
        save = _best(lambda: ck.save(0, clean), max(5, args.rounds // 5))
        load = _best(lambda: ck.load(0, plan), args.rounds)
    size = len(pickle.dumps(result, protocol=pickle.HIGHEST_PROTOCOL))
    per_unit = execute * (625 / n) if n else float("nan")  # a full unit's execution time
    rows = [
        ("pool round trip (no-op)", pool_rt),
        ("pool round trip with the unit's result", pool_result),
        ("result transfer (pickle + unpickle)", transfer),
        ("identity check", identity_s),
        ("checkpoint save (npz, sha256, fsync, rename)", save),
        ("checkpoint load (read, check)", load),
    ]
    print(f"machine: {platform.processor() or platform.machine()}, python {platform.python_version()}")
    print(f"unit: {n} transitions of {args.robot} flat, executed in {execute:.2f} s ({per_unit:.1f} s per 625)")
    print(f"result: {size / 1024:.1f} KiB pickled")
    print(f"{'step':48} {'ms':>9} {'of a 625-transition unit':>26}")
    total = 0.0
    for name, s in rows:
        if name != "pool round trip (no-op)":
            total += s
        print(f"{name:48} {1e3 * s:9.3f} {s / per_unit:26.2e}")
    print(f"{'protocol per unit (all but the no-op)':48} {1e3 * total:9.3f} {total / per_unit:26.2e}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
