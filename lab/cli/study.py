"""``qlab study robustness``: every claim of the report over the box of plausible robots."""

from __future__ import annotations

import argparse
import contextlib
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
  qlab study robustness --robot lamp --noise 3 --out study            # every reading of Table 2
  qlab study robustness --robot biped --points 8 --workers 2 --out study  # 8 of the 24 readings
  qlab study robustness --box my-box.toml --points 32 --scheduler tcp://host:8786 --out study
  qlab study robustness --at region.json --workers 2 --out study     # the robot a calibration record fitted
  qlab-analyze robustness study                                        # judge the claims: the map

Each point of the box (a scrambled Sobol sequence over its dimensions, seeded by --seed) is one
robot: its servo, carpet and rest-detection numbers and its structural options set, then one
repeat of every transition on each terrain its claims read (the caterpillar: flat, uphill,
downhill, about 3 CPU-minutes; the starfish: flat, with the caterpillar on flat at the same
numbers, about 6; the lamp: every reading of its paper's Table 2, about 1.5; the biped: its
paper's open readings, 8 paired seeds of both learners, about 17-50). --noise K also
measures the shipped robot K times with other seeds: how often a claim flips on repeat noise
alone. The result (robustness-ROBOT.json and the points' tables, written after every point)
resumes when rerun with the same box, robot and seed; asking for more points extends it. Then
qlab-analyze robustness judges every claim of the report on every point by the report's own
rules and prints the map (docs/robustness.md).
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
        "--robot",
        default="caterpillar",
        choices=("caterpillar", "starfish", "lamp", "biped"),
        help="default: caterpillar",
    )
    p.add_argument(
        "--points",
        type=count("--points", maximum=4096),
        default=None,
        help="points of the box (default 16; with --at, the points the study already has)",
    )
    p.add_argument(
        "--noise", type=count("--noise", minimum=0, maximum=64), default=0, help="runs of the shipped robot (default 0)"
    )
    A.add_seed(p, "the sequence's scramble and point i's tour seed S + i")
    p.add_argument(
        "--workers", type=count("--workers", maximum=64), default=None, help="processes (default: all cores)"
    )
    p.add_argument(
        "--scheduler",
        metavar="ADDR",
        help="Dask scheduler address, e.g. tcp://host:8786 (extra [cluster]): the caterpillar's and starfish's "
        "transitions and the biped's learning runs run there (the lamp's runs stay local); the results are the same",
    )
    p.add_argument(
        "--at",
        action="append",
        default=[],
        metavar="RECORD",
        help="also measure the robot a calibration record (qlab calibrate --out) describes: its fitted values and "
        "robot, once; qlab-analyze robustness judges every claim on it (repeatable)",
    )
    p.add_argument("--out", type=Path, default=Path("study"), help="output folder (default: study/)")
    A.add_json(p)
    p.set_defaults(func=run)


def run(args) -> int:
    """Run, resume or extend the study; print what each point measured and how to judge it."""
    from qlab.cli.build import scheduler_executor
    from qlab.measure.pools import worker_pool
    from qlab.studies.robustness import load_box, run_study
    from tqdm import tqdm

    box = load_box(args.box)
    if args.out.exists() and not args.out.is_dir():
        raise QlabError(f"--out {args.out} exists and is not a folder")
    if args.at and args.robot not in ("caterpillar", "starfish"):
        raise QlabError("--at measures a calibrated caterpillar or starfish; the lamp and the biped are not calibrated")
    if args.points is None:
        args.points = 0 if args.at else 16
    total = args.points + args.noise + len(args.at)
    bar = tqdm(total=total, unit="point", desc=f"robustness ({args.robot})", file=sys.stderr, disable=None)
    n = args.workers or os.cpu_count() or 1
    local = args.scheduler is None and n > 1 and args.robot in ("caterpillar", "starfish")  # the others: their own
    with scheduler_executor(args.scheduler) as dask, worker_pool(n) if local else contextlib.nullcontext() as pool:
        try:  # the pool's with block stops its workers at once on an interrupt
            res = run_study(
                box,
                args.robot,
                args.points,
                args.out,
                noise=args.noise,
                seed=args.seed,
                executor=dask or pool,
                workers=n,
                progress=lambda done, tot, label: (setattr(bar, "total", tot), bar.update(1)),
                at=args.at,
                within=lambda label, done, tot: bar.set_postfix_str(f"{label}: {100 * done // tot} %"),
            )
        finally:
            bar.close()
    judge = f"qlab-analyze robustness {args.out} --robot {args.robot}"
    if args.json:
        print(
            json.dumps({"path": res["path"], "points": len(res["points"]), "noise": len(res["noise"]), "judge": judge})
        )
        return 0
    print(
        f"robustness of {args.robot}: {len(res['points'])} points of {box.path} (fingerprint "
        f"{res['box_fingerprint'][:12]}), {len(res['noise'])} noise runs: {res['path']}"
    )
    for p in res["points"][-8:]:
        nums = _numbers_line(p["numbers"])
        opts = ", ".join(f"{k} {v}" for k, v in p["options"].items())
        print(f"  point {p['index']:>3} ({opts}; {p['seconds']:.0f} s): {nums or _evidence_line(p.get('evidence'))}")
    for c in res.get("calibrated", []):
        nums = _numbers_line(c["numbers"])
        print(f"  calibrated robot of {c['record']} ({c['seconds']:.0f} s): {nums}")
    print(f"judge the claims and draw the map: {judge}")
    return 0


def _evidence_line(ev: dict | None) -> str:
    """A biped reading's means, one line (the lamp's evidence is judged, not summarised here)."""
    if not ev or "q" not in ev or "two-mode" not in ev:
        return "evidence stored"

    def mean(xs) -> float:
        return sum(xs) / len(xs) if xs else float("nan")

    n, trials = len(ev["q"]["successes"]), ev.get("test_trials", 80)
    parts = "; ".join(
        f"{label} {mean(ev['two-mode'][k]):.1f} vs {mean(ev['q'][k]):.1f}"
        for k, label in (("successes", "successes"), ("longer_than_100", "longer than 100 ticks"))
    )
    return f"two-mode vs Q-learning of {trials} test trials (mean over {n} seeds): {parts}"


def _numbers_line(numbers: dict) -> str:
    """A point's key numbers, one line: each table's best cycle and its travel, and Type D's."""
    return "; ".join(
        f"{k} best {'-'.join(map(str, v['best_cycle']))} {v['best_mm_per_step']:.2f}"
        + (f", Type D {v['type_d_mm_per_step']:.2f}" if "type_d_mm_per_step" in v else "")
        for k, v in numbers.items()
    )
