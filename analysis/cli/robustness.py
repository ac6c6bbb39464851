"""``qlab-analyze robustness DIR``: judge every claim on every point of a robustness study; the map."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from qlab.cli import args as A

EXAMPLE = """\
examples:
  qlab study robustness --points 4 --out my_study
  qlab-analyze robustness my_study
  qlab-analyze robustness study --robot starfish
  qlab-analyze robustness study --robot lamp --json
  qlab-analyze robustness study --region-targets region.toml
  qlab calibrate caterpillar --targets region.toml   # or the robot the line above names

Judges every claim of the report that a study's points decide, on each point, by the report's own
rules (the caterpillar's: its six flat claims and the four slope claims; the starfish's and the
weighting rule's; the lamp's eight; the biped's two), writes DIR/robustness-ROBOT-claims.json (a point judged
before is not judged again) and prints the map: per claim the points where it holds, a 95 %
Wilson interval, the shipped robot's flip rate on repeat noise, and the parameters that decide
it (holding fraction in the upper half of a range minus the lower half's, Holm-adjusted
permutation p <= 0.05). For the caterpillar, also where the flat targets can be met (Type D the
best cycle and within 25 % of 4.3 mm/step); --region-targets writes a targets file for qlab
calibrate whose free ranges span that region (or the five points closest to it), fitted on the
flat caterpillar's own targets only.
"""


def register(sub) -> None:
    """Add the ``robustness`` verb."""
    p = sub.add_parser(
        "robustness",
        help="judge every claim on every point of a robustness study (qlab study robustness): the map",
        description="Judge the report's claims on each point of a robustness study and print the claim-robustness "
        "map: the fraction of plausible robots on which each claim holds, and the parameters that decide it.",
        epilog=EXAMPLE,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("dir", type=Path, help="the study's folder (qlab study robustness --out)")
    p.add_argument(
        "--robot",
        default="caterpillar",
        choices=("caterpillar", "starfish", "lamp", "biped"),
        help="default: caterpillar",
    )
    A.add_seed(p, "the permutations' seed")
    p.add_argument(
        "--region-targets",
        type=A.output_file,
        metavar="TOML",
        help="caterpillar: write a qlab calibrate targets file that searches the region where the flat targets "
        "can be met (or the points closest to meeting them)",
    )
    A.add_json(p, "the map")
    p.set_defaults(func=run)


def run(args) -> int:
    """Run the verb."""
    from qlab.analysis.robustness import (
        deciding_text,
        effect_lines,
        judge_study,
        structure_text,
        summarize,
        targets_line,
        trends_lines,
    )
    from tqdm import tqdm

    bar = tqdm(unit="point", desc="judging", file=sys.stderr, disable=None)

    def progress(done, total):
        bar.total = total
        bar.update(1)

    try:
        res = judge_study(args.dir, args.robot, progress=progress)
    finally:
        bar.close()
    summary = summarize(res, seed=args.seed)
    if args.json:
        print(json.dumps({"path": res["path"], "summary": summary}))
        return 0
    print(f"robustness of {args.robot}: {summary['points']} points, {summary['noise_runs']} noise runs; {res['path']}")
    print(f"{'claim':<44} {'holds on':>11} {'95 % interval':>14} {'noise flips':>11}  deciding parameters")
    for row in summary["claims"]:
        lo, hi = row["ci95"]
        flip = "-" if row["noise_flip_rate"] is None else f"{row['noise_flip_rate']:.0%}"
        dec = deciding_text(row)
        share = f"{row['holding']:>4} of {row['points']:<4}"
        print(f"{row['key']:<44} {share} {100 * lo:>6.0f}-{100 * hi:.0f} % {flip:>11}  {dec}")
    effects = effect_lines(res)
    if effects:
        print("each reading's effects (estimate [95 % interval]; * where the claim holds):")
        for line in effects:
            print(f"  {line}")
    if summary.get("targets"):
        print(targets_line(summary["targets"]))
        for line in trends_lines(summary["targets"]):
            print(f"  {line}")
    for c in summary["calibrated"]:
        held = sum(c["claims"].values())
        opts = structure_text(c, summary.get("options", []))
        print(f"at the robot of {c['record']} ({opts}): {held} of {len(c['claims'])} claims hold")
        shipped = {r["key"]: r["shipped_robot_holds"] for r in summary["claims"]}
        for key, holds in c["claims"].items():
            was = shipped.get(key)
            was = "" if was is None else f" (shipped robot: {'holds' if was else 'does not hold'})"
            print(f"  {key:<44} {'holds' if holds else 'does not hold':<14} {c['ours'][key]}{was}")
    if args.region_targets:
        from qlab.analysis.robustness import region_targets
        from qlab.formats.h5io import write_bytes_atomic

        text, info = region_targets(res)
        write_bytes_atomic(args.region_targets, text.encode(), suffix=".toml")
        print(
            f"wrote {args.region_targets}: robot {info['robot']}, the points that {info['basis']} "
            f"({', '.join(map(str, info['points']))}); qlab calibrate {info['robot']} --targets {args.region_targets}"
        )
    return 0
