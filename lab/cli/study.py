"""``qlab study robustness``: every claim of the report over the box of plausible robots."""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

from qlab.cli import args as A
from qlab.cli.args import count
from qlab.errors import QlabError

EXAMPLE = """\
examples:
  qlab study robustness --points 4 --out my_study                      # a first look: 4 caterpillars
  qlab study robustness --points 64 --noise 4 --workers 2 --out study  # the map in docs/robustness.md
  qlab study robustness --robot starfish --points 16 --workers 2 --out study
  qlab study robustness --box my-box.toml --points 32 --scheduler tcp://host:8786 --out study

Each point of the box (a scrambled Sobol sequence over its dimensions, seeded by --seed) is one
robot: its servo, carpet and rest-detection numbers and its structural options set, then one
repeat of every transition on each terrain its claims read (the caterpillar: flat, uphill,
downhill, about 2 CPU-minutes; the starfish: flat, with the caterpillar on flat at the same
numbers, about 6). Every claim of the report those tables decide is judged by the report's own
rule. --noise K also measures the shipped robot K times (seeds 1..K): how often a claim flips
on repeat noise alone. The result (robustness-ROBOT.json, written after every point) resumes
when rerun with the same box, robot and seed; asking for more points extends it. The map (per
claim: the fraction of points where it holds, its interval, the parameters that decide it) is
printed at the end and kept in the file (docs/robustness.md).
"""


def register(subparsers) -> None:
    """Add the ``study`` verb with its ``robustness`` study."""
    p = subparsers.add_parser(
        "study",
        help="studies over many robots: which of the papers' findings are robust",
        description="Studies over many robots. robustness: every claim of the report over the box of plausible "
        "robots (quasi-random points, one build each), with the parameters that decide each claim.",
        epilog=EXAMPLE,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("study", choices=("robustness",), help="the study (robustness)")
    p.add_argument("--box", help="the box file (default: the shipped box of plausible robots)")
    p.add_argument(
        "--robot", default="caterpillar", choices=("caterpillar", "starfish", "lamp"), help="default: caterpillar"
    )
    p.add_argument("--points", type=count("--points", maximum=4096), default=16, help="points of the box (default 16)")
    p.add_argument(
        "--noise", type=count("--noise", minimum=0, maximum=64), default=0, help="runs of the shipped robot (default 0)"
    )
    A.add_seed(p, "the sequence's scramble and point i's tour seed S + i")
    p.add_argument(
        "--workers", type=count("--workers", maximum=64), default=None, help="processes (default: all cores)"
    )
    p.add_argument("--scheduler", metavar="ADDR", help="Dask scheduler address, e.g. tcp://host:8786 (extra [cluster])")
    p.add_argument("--out", type=Path, default=Path("study"), help="output folder (default: study/)")
    A.add_json(p)
    p.set_defaults(func=run)


def run(args) -> int:
    """Run, resume or extend the study; print the claim-robustness map."""
    from qlab.cli.build import scheduler_executor
    from qlab.measure.pools import worker_pool
    from qlab.studies.robustness import load_box, run_study, summarize, targets_line
    from tqdm import tqdm

    box = load_box(args.box)
    if args.out.exists() and not args.out.is_dir():
        raise QlabError(f"--out {args.out} exists and is not a folder")
    total = args.points + args.noise
    bar = tqdm(total=total, unit="point", desc=f"robustness ({args.robot})", file=sys.stderr, disable=None)
    with scheduler_executor(args.scheduler) as dask:
        pool = None
        executor = dask
        n = args.workers or os.cpu_count() or 1
        if executor is None and n > 1:
            pool = worker_pool(n)
            executor = pool
        try:
            res = run_study(
                box,
                args.robot,
                args.points,
                args.out,
                noise=args.noise,
                seed=args.seed,
                executor=executor,
                progress=lambda done, tot, label: (setattr(bar, "total", tot), bar.update(1)),
            )
        finally:
            bar.close()
            if pool is not None:
                pool.shutdown(wait=True, cancel_futures=True)
    summary = summarize(res, seed=args.seed)
    if args.json:
        print(json.dumps({"path": res["path"], "summary": summary}))
        return 0
    print(
        f"robustness of {args.robot}: {summary['points']} points of {box.path} (sha256 {box.sha256[:12]}), "
        f"{summary['noise_runs']} noise runs; {res['path']}"
    )
    print(f"{'claim':<44} {'holds':>11} {'95 % interval':>15} {'noise flips':>11}  deciding parameters")
    for row in summary["claims"]:
        lo, hi = row["ci95"]
        flip = "-" if row["noise_flip_rate"] is None else f"{row['noise_flip_rate']:.0%}"
        dec = ", ".join(f"{d['parameter']} ({d['effect']:+.2f})" for d in row["deciding"][:3]) or "none"
        share = f"{row['holding']:>4} of {row['points']:<4}"
        print(f"{row['key']:<44} {share} {100 * lo:>6.0f}-{100 * hi:.0f} % {flip:>11}  {dec}")
    t = summary.get("targets")
    if t:
        print(targets_line(t))
    return 0
