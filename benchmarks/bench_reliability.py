"""What the reliability checks cost, measured side by side in one run.

1. Verified read: ``reward_db.read(path)`` (checksums, fingerprint, statistics recomputed from
   the samples: what every reader now pays) vs ``read(path, verify=False)`` (structure and
   checksums only), median of N reads of each shipped database.
2. Durable publish: ``reward_db.write`` of each shipped database's samples (compose in memory,
   temp file, fsync, rename, fsync of the folder), median of N writes.
3. Checked checkpoint units: ``Checkpoint.save`` + ``Checkpoint.load`` with the index,
   fingerprint, checksum and tour-position checks, per unit of a 625-transition caterpillar unit.

    python benchmarks/bench_reliability.py [--n 20]
"""

from __future__ import annotations

import argparse
import platform
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np
from qlab.formats import reward_db
from qlab.measure.builder import BuildConfig, Checkpoint, make_plan, repeat_tour

REPO = Path(__file__).resolve().parents[1]


def median_ms(fn, n: int) -> float:
    """Median wall time of ``fn()`` over ``n`` calls, in ms."""
    times = []
    for _ in range(n):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return 1000.0 * statistics.median(times)


def main() -> None:
    """Print one table row per measurement."""
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--n", type=int, default=20, help="repetitions per measurement (default 20)")
    args = ap.parse_args()
    print(f"# {platform.processor() or platform.machine()}, Python {platform.python_version()}")
    print("| database | read, verified (ms) | read, structure only (ms) | durable write (ms) |")
    print("|---|---|---|---|")
    with tempfile.TemporaryDirectory() as tmp:
        for path in sorted((REPO / "databases").glob("*.h5")):
            db = reward_db.read(path)
            verified = median_ms(lambda p=path: reward_db.read(p), args.n)
            plain = median_ms(lambda p=path: reward_db.read(p, verify=False), args.n)
            out = Path(tmp) / path.name

            def write(db=db, out=out):
                reward_db.write(
                    out,
                    robot=db.robot,
                    terrain=db.terrain,
                    postures=db.postures,
                    samples=db.samples,
                    config=db.attrs["config"],
                    seed=int(db.attrs["seed"]),
                    urdf_sha256=db.attrs["urdf_sha256"],
                    complete=db.complete,
                )

            written = median_ms(write, args.n)
            print(f"| {path.name} | {verified:.1f} | {plain:.1f} | {written:.1f} |")

        config = BuildConfig("caterpillar", "flat", repeats=1)
        plan = make_plan(config)
        ck = Checkpoint(Path(tmp) / "c.h5", config.fingerprint(plan.robot.urdf_sha256), config.to_dict())
        ck.open(restart=False)
        _, a, b = plan.unit_range(0)
        tour = repeat_tour(plan, 0)
        rng = np.random.default_rng(0)
        n = b - a
        unit = {k: rng.normal(size=n) for k in ("dx", "dy", "dyaw", "tilt")}
        unit |= {"start": tour[a:b].astype(np.int32), "target": tour[a + 1 : b + 1].astype(np.int32)}
        unit |= {"steps": np.full(n, 100, np.int32), "flags": np.zeros(n, np.int32), "sim_steps": np.int64(1)}
        unit |= {"rebases": np.int64(0), "unit": np.int64(0), "wall_seconds": np.float64(0.0)}
        save = median_ms(lambda: ck.save(0, unit), args.n)
        load = median_ms(lambda: ck.load(0, plan), args.n)
        print(f"\ncheckpoint unit of {n} transitions: save {save:.2f} ms (fsynced), checked load {load:.2f} ms")


if __name__ == "__main__":
    main()
