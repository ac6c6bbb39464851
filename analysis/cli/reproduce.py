"""``qlab-analyze reproduce``: the one-command report (the project's main job)."""

from __future__ import annotations

import argparse
import shlex
import sys
from pathlib import Path

from qlab.cli import args as A

EXAMPLE = """\
examples:
  qlab-analyze reproduce --out report/                 # open report/index.html
  qlab-analyze reproduce --quick --out quick/           # fewer learning runs and headings
  qlab-analyze reproduce --only caterpillar,slopes --out part/
  qlab-analyze reproduce --format svg,pdf --out report/ # vector figures beside the PNGs
  qlab-analyze reproduce --db-dir databases/ --out mine/   # databases built with qlab build --preset paper

Every claim is judged by a stated rule on our data, on null draws that carry no signal (its null pass
rate) and on bootstrap resamples of the databases' repeats (its confidence). Judged claims are cached
by database checksum in $QLAB_CACHE (default ~/.cache/qlab); --no-cache recomputes them.
"""

FORMATS = ("png", "svg", "pdf")


def _formats(text: str) -> tuple[str, ...]:
    items = [f.strip().lower() for f in text.split(",") if f.strip()]
    bad = [f for f in items if f not in FORMATS]
    if bad or not items:
        raise argparse.ArgumentTypeError(f"formats are a comma list of {', '.join(FORMATS)}, got {text!r}")
    return ("png", *[f for f in dict.fromkeys(items) if f != "png"])


def _draws(text: str) -> int:
    try:
        n = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--draws must be an integer, got {text!r}") from None
    if not 20 <= n <= 10_000:
        raise argparse.ArgumentTypeError(f"--draws must lie in [20, 10000], got {n}")
    return n


def register(sub) -> None:
    """Add the ``reproduce`` verb."""
    p = sub.add_parser(
        "reproduce",
        help="run every experiment of the papers and write an HTML report with a verdict per claim",
        description="Learn off-line on the shipped databases, judge every claim of the papers by a rule with a "
        "null control and a bootstrap confidence, replay the learned motion forms in PyBullet, and write "
        "OUT/index.html (self-contained), OUT/summary.json (every number) and the figures.",
        epilog=EXAMPLE,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--out", type=Path, default=Path("report"), help="output folder (default: report/)")
    p.add_argument("--quick", action="store_true", help="fewer learning runs and headings (null controls stay)")
    p.add_argument(
        "--db-dir", type=Path, default=None, help="folder with the four paper databases (default: the shipped ones)"
    )
    A.add_seed(p)
    p.add_argument("--format", type=_formats, default=("png",), help="figure formats, e.g. svg,pdf (PNG always)")
    p.add_argument("--only", default=None, help="comma list of sections to run (default: all)")
    p.add_argument("--draws", type=_draws, default=200, help="null and bootstrap draws per claim (default: 200)")
    p.add_argument("--no-cache", action="store_true", help="recompute the judged claims")
    p.add_argument("--quiet", action="store_true", help="no progress lines on stderr")
    p.set_defaults(func=run)


def run(args) -> int:
    """Run the verb."""
    from qlab.analysis.report import reproduce

    only = [s.strip() for s in args.only.split(",") if s.strip()] if args.only else None
    command = "qlab-analyze " + " ".join(shlex.quote(a) for a in sys.argv[1:]) if sys.argv[1:] else ""
    summary = reproduce(
        args.out,
        db_dir=args.db_dir,
        quick=args.quick,
        seed=args.seed,
        progress=not args.quiet,
        formats=args.format,
        only=only,
        cache=not args.no_cache,
        command=command,
        draws=args.draws,
    )
    claims = summary["claims"]
    counts: dict[str, int] = {}
    for c in claims:
        counts[c["verdict"]] = counts.get(c["verdict"], 0) + 1
    print(f"{args.out / 'index.html'}: {len(claims)} claims: " + ", ".join(f"{n} {v}" for v, n in counts.items()))
    return 0
