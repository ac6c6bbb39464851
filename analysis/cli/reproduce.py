"""``qlab-analyze reproduce``: the one-command report (the project's main job)."""

from __future__ import annotations

import argparse
from pathlib import Path

EXAMPLE = """\
examples:
  qlab-analyze reproduce --out report/          # about 20 s; open report/index.html
  qlab-analyze reproduce --quick --out quick/    # fewer runs and headings
  qlab-analyze reproduce --db-dir my_databases/ # databases built with qlab build --preset paper
"""


def register(sub) -> None:
    """Add the ``reproduce`` verb."""
    p = sub.add_parser(
        "reproduce",
        help="run every experiment of the papers and write an HTML report with a verdict per claim",
        description="Learn off-line on the shipped databases, replay the learned motion forms in PyBullet and "
        "write OUT/index.html (self-contained), OUT/summary.json (every number) and the figures (PNG).",
        epilog=EXAMPLE,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--out", type=Path, default=Path("report"), help="output folder (default: report/)")
    p.add_argument("--quick", action="store_true", help="fewer runs and headings (for tests)")
    p.add_argument("--db-dir", type=Path, default=None, help="folder with the four paper databases "
                   "(default: the shipped databases/)")
    p.add_argument("--seed", type=int, default=0, help="root seed (default: 0)")
    p.add_argument("--quiet", action="store_true", help="no progress lines on stderr")
    p.set_defaults(func=run)


def run(args) -> int:
    """Run the verb."""
    from analysis.report import reproduce
    from lab.errors import QlabError

    if args.seed < 0:
        raise QlabError("--seed must be >= 0")
    summary = reproduce(args.out, db_dir=args.db_dir, quick=args.quick, seed=args.seed, progress=not args.quiet)
    claims = summary["claims"]
    counts = {}
    for c in claims:
        counts[c["verdict"]] = counts.get(c["verdict"], 0) + 1
    print(f"{args.out / 'index.html'}: {len(claims)} claims: " + ", ".join(f"{n} {v}" for v, n in counts.items()))
    return 0
