"""History dependence of the caterpillar database under different settling / rebase policies.

Each repeat of a build is a different random Euler tour, so the spread of a transition's result
across repeats measures how much it depends on what the robot did before (plus the rig noise,
when enabled). For each variant this builds caterpillar-flat with R repeats and prints the
median and 95th percentile of std(dx) across repeats divided by the rx scale.

    python benchmarks/bench_history.py [--repeats 4] [--workers 2]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np
from qlab.formats import reward_db
from qlab.measure.builder import BuildConfig, NoiseConfig, RebasePolicy, build

VARIANTS = {
    "default (noise on)": {},
    "no noise (history alone)": {"noise": NoiseConfig(enabled=False)},
    "no noise, rebase after every transition": {"noise": NoiseConfig(enabled=False), "rebase": RebasePolicy(every=1)},
    "no noise, loose rest detection (1 check, 10 mm/s)": {
        "noise": NoiseConfig(enabled=False),
        "world": {"rest_checks": 1, "rest_linear_speed": 0.01, "rest_angular_speed": 10.0},
    },
    "no noise, strict rest detection (6 checks, 1 mm/s)": {
        "noise": NoiseConfig(enabled=False),
        "world": {"rest_checks": 6, "rest_linear_speed": 0.001, "rest_angular_speed": 1.0},
    },
}


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeats", type=int, default=4)
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args()
    print(f"caterpillar on flat, {args.repeats} repeats per variant; std(dx) across repeats / rx scale")
    for label, kw in VARIANTS.items():
        cfg = BuildConfig("caterpillar", "flat", repeats=args.repeats, **kw)
        with tempfile.TemporaryDirectory() as tmp:
            t0 = time.perf_counter()
            (s,) = build([cfg], Path(tmp), workers=args.workers, progress=False)
            dt = time.perf_counter() - t0
            db = reward_db.read(s.path)
        rel = db.std["dx"] / db.scale["rx"]
        rel = rel[np.isfinite(rel)]
        print(
            f"  {label:52s} median {np.median(rel):.4f}  p95 {np.percentile(rel, 95):.4f}  "
            f"max {rel.max():.3f}  ({s.measured_steps / s.transitions:.0f} steps/transition, "
            f"{s.rebases} rebases, {dt:.0f} s)"
        )


if __name__ == "__main__":
    main()
