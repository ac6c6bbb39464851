"""``qlab export``: a database as CSV, NPZ or Parquet, one row per transition."""

from __future__ import annotations

import argparse
from pathlib import Path

from qlab.cli import args as A

EXAMPLE = """\
examples:
  qlab export caterpillar-flat --to csv                 # writes caterpillar-flat.csv here
  qlab export starfish-flat --to npz --out star.npz
  qlab export caterpillar-uphill --to parquet --out uphill.parquet   # needs the [export] extra

Columns: from_posture, to_posture, {dx,dy,dyaw}_{mean,std}_{mm,deg}, count, reward_<name>
(normalised, in [-1, 1]); an empty cell is a transition with no successful execution.
A CSV gets its units and provenance beside it, in <file>-metadata.json (CSV on the Web);
Parquet carries them in its schema. In pandas: pd.read_csv("caterpillar-flat.csv").
"""


def register(sub) -> None:
    """Add the ``export`` verb."""
    from qlab.formats.export import FORMATS

    p = sub.add_parser(
        "export",
        help="write a database as CSV, NPZ or Parquet (one row per transition)",
        description="Export a reward database (by name or path) as a flat table for pandas, R or MATLAB.",
        epilog=EXAMPLE,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("db", metavar="DB", type=A.database, help="database name (see qlab list) or path")
    p.add_argument("--to", choices=FORMATS, required=True, help="output format")
    p.add_argument("--out", type=A.output_file, default=None, help="output file (default: <name>.<format> here)")
    p.add_argument("--force", action="store_true", help="replace an existing output file")
    p.set_defaults(func=run)


def run(args) -> int:
    """Run the verb."""
    from qlab.formats import reward_db
    from qlab.formats.export import export, outputs

    src = Path(args.db)
    out = args.out or Path(f"{src.stem}.{args.to}")
    for target in outputs(out, args.to):  # the table and, for CSV, its metadata beside it: one rule for both
        A.check_output(target, force=args.force, inputs=[src], option="--out")
    db = reward_db.read(src)
    export(db, out, args.to)
    print(f"wrote {', '.join(map(str, outputs(out, args.to)))} ({db.n_states * db.n_states} transitions)")
    return 0
