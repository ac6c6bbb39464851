"""``qlab export``: a database as CSV, NPZ or Parquet, one row per transition."""

from __future__ import annotations

import argparse
from pathlib import Path

EXAMPLE = """\
examples:
  qlab export caterpillar-flat --to csv                 # writes caterpillar-flat.csv here
  qlab export starfish-flat --to npz --out star.npz
  qlab export my.h5 --to parquet --out my.parquet       # needs pyarrow

Columns: from, to, {dx,dy,dyaw}_{mean,std}_{mm,deg}, count, reward_<name> (normalised, in [-1, 1]).
In pandas: pd.read_csv("caterpillar-flat.csv", comment="#").
"""


def register(sub) -> None:
    """Add the ``export`` verb."""
    from lab.formats.export import FORMATS

    p = sub.add_parser(
        "export",
        help="write a database as CSV, NPZ or Parquet (one row per transition)",
        description="Export a reward database (by name or path) as a flat table for pandas, R or MATLAB.",
        epilog=EXAMPLE,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("db", help="database name (see qlab list) or path")
    p.add_argument("--to", choices=FORMATS, required=True, help="output format")
    p.add_argument("--out", type=Path, default=None, help="output file (default: <name>.<format> here)")
    p.add_argument("--force", action="store_true", help="replace an existing output file")
    p.set_defaults(func=run)


def run(args) -> int:
    """Run the verb."""
    from lab.errors import QlabError
    from lab.formats import reward_db
    from lab.formats.catalog import find_database
    from lab.formats.export import export

    src = find_database(args.db)
    out = args.out or Path(f"{src.stem}.{args.to}")
    if out.exists() and out.resolve() == src.resolve():
        raise QlabError(f"--out {out} is the input database; choose another file")
    if out.exists() and not args.force:
        raise QlabError(f"{out} exists; pass --force to replace it")
    if out.parent and not out.parent.is_dir():
        raise QlabError(f"folder {out.parent} does not exist")
    db = reward_db.read(src)
    export(db, out, args.to)
    print(f"wrote {out} ({db.n_states * db.n_states} transitions)")
    return 0
