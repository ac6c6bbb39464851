"""``qlab list``: the robots, terrains and databases qlab knows, one line each."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from qlab.cli import args as A

EXAMPLE = """\
examples:
  qlab list                       # robots, terrains, shipped and user databases
  qlab list --db-dir .            # also the databases in a folder of yours (here: this one)
  QLAB_DB_DIR=~/qlab-dbs qlab list --json

A database listed here can be given to every verb by its name, e.g. qlab learn caterpillar-flat.
Lookup order for a name: --db-dir, then $QLAB_DB_DIR, then the shipped databases.
"""


def register(sub) -> None:
    """Add the ``list`` verb."""
    p = sub.add_parser(
        "list",
        help="list robots, terrains and databases (shipped, $QLAB_DB_DIR, --db-dir)",
        description="List the robots and terrains that ship with qlab and every database found by name.",
        epilog=EXAMPLE,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--db-dir", type=Path, default=None, help="a folder of your own databases")
    A.add_json(p)
    p.set_defaults(func=run)


def _size(entry) -> str:
    """The robot loaded by its task's loader, summed up in a few words (its size)."""
    if entry.task == "crawl":
        from qlab.robots import load_robot

        return f"{load_robot(entry.folder).n_postures} postures"
    if entry.task == "balance":
        from qlab.sim.biped import load_biped

        return f"{len(load_biped(entry.folder).joints)} servos"
    from qlab.sim.lamp import load_lamp_description

    load_lamp_description(entry.folder)
    return "2 servos"


def run(args) -> int:
    """Run the verb."""
    from qlab.errors import QlabError
    from qlab.formats.catalog import describe, list_databases, shipped_dir, user_dir
    from qlab.robots import catalogue
    from qlab.terrains import load_terrain, terrain_names

    if args.db_dir is not None and not args.db_dir.is_dir():
        raise QlabError(f"--db-dir {args.db_dir} is not a folder")
    robots = []
    for entry in catalogue():
        row = {"name": entry.name, "task": entry.task, "summary": entry.summary}
        try:
            if entry.error:
                raise QlabError(entry.error)
            row["size"] = _size(entry)
        except QlabError as exc:
            row = {"name": entry.name, "task": entry.task, "error": str(exc)}
        robots.append(row)
    terrains = []
    for name in terrain_names():
        t = load_terrain(name)
        terrains.append({"name": name, "slope_deg": getattr(t, "slope_deg", None)})
    folders = {"dir": args.db_dir, "user": user_dir(), "shipped": shipped_dir()}
    dbs = []
    for where, name in list_databases(db_dir=args.db_dir):
        d = describe(Path(folders[where]) / f"{name}.h5")
        dbs.append({"name": name, "where": where, **d})
    if args.json:
        print(json.dumps({"robots": robots, "terrains": terrains, "databases": dbs}, indent=1))
        return 0
    w = max([14, *(len(r["name"]) for r in robots), *(len(t["name"]) for t in terrains)])
    print("robots:")
    for r in robots:
        what = f"{r['size']:<12} {r['summary']}" if "error" not in r else r["error"]
        print(f"  {r['name']:<{w}} {r['task']:<8} {what}")
    print("terrains:")
    for t in terrains:
        slope = t["slope_deg"]
        print(f"  {t['name']:<{w}} " + (f"{slope:+g} deg slope" if slope is not None else ""))
    print("databases:")
    if not dbs:
        print("  (none found)")
    for d in dbs:
        if "error" in d:
            print(f"  {d['name']:<22} {d['where']:<8} {d['error']}")
            continue
        state = "complete" if d["complete"] else "INCOMPLETE"
        print(
            f"  {d['name']:<22} {d['where']:<8} {d['robot']} on {d['terrain']}, {d['n_states']} postures, "
            f"{d['n_repeats']} repeats, {state}, built {d['created_utc']} with qlab {d['qlab_version']}"
        )
    return 0
