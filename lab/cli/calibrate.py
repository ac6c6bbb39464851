"""``qlab calibrate``: fit a robot's free servo and carpet parameters to measured targets."""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

from qlab.cli import args as A
from qlab.errors import QlabError

EXAMPLE = """\
examples:
  qlab calibrate caterpillar --budget 6 --no-sensitivity --out cal.json   # the robot's own targets.toml
  qlab calibrate caterpillar --targets targets-servo.toml --budget 4 --no-sensitivity --out servo.json
  qlab calibrate caterpillar --budget 30 --workers 2 --json
  qlab calibrate caterpillar --sensitivity-of cal.json --step 0.3 --out s.json

--targets is a path, or the name of a file in the robot's own folder (default: its targets.toml).

A targets TOML declares the free parameters ([[free]] name, low, high) and the targets
([[target]] kind = "cycle_speed" with value in mm/step, or kind = "cycle_is_best"); a CSV holds
transitions measured on your rig (columns from,to,dx,dy,dyaw) and takes the free parameters on the
command line: --targets rig.csv --free servo.dead_band_deg=0:6.
The record (targets, fitted values, residuals, sensitivity, the search history) is written as JSON.
"""


def _free(text: str):
    from qlab.calibration import FreeParameter

    try:
        name, rng = text.split("=")
        lo, hi = (float(v) for v in rng.split(":"))
    except ValueError:
        raise QlabError(f"--free {text!r}: expected NAME=LOW:HIGH, e.g. servo.dead_band_deg=0:6") from None
    return FreeParameter(name, lo, hi)


def _targets_file(given: Path | None, robot) -> Path:
    """The targets file: a path as given, else a file of that name in the robot's folder."""
    folder = robot.urdf_path.parent
    if given is None:
        found = folder / "targets.toml"
        if not found.is_file():
            raise QlabError(f"robot {robot.name!r} has no targets.toml in its folder; give --targets FILE")
        return found
    if given.is_file():
        return given
    if given.name == str(given) and (folder / given).is_file():  # a bare name: the robot's own file
        return folder / given
    here = sorted(p.name for p in folder.glob("targets*.toml"))
    hint = f"; the robot's folder has {', '.join(here)}" if here else ""
    raise QlabError(f"--targets: no file {given}{hint}")


def register(sub) -> None:
    """Add the ``calibrate`` verb."""
    p = sub.add_parser(
        "calibrate",
        help="fit a robot's free servo and carpet parameters to measured targets",
        description="Fit the parameters a targets file declares free (each within its range) to the "
        "measured targets: a Latin-hypercube design, then a bounded Nelder-Mead from its best point; "
        "each evaluation executes the transitions that matter once. Writes a calibration record.",
        epilog=EXAMPLE,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("robot", help="built-in robot name or path to a robot.toml")
    p.add_argument(
        "--targets",
        type=Path,
        default=None,
        help="targets TOML or measured-transitions CSV: a path, or a file name in the robot's folder "
        "(default: the robot's targets.toml)",
    )
    p.add_argument("--free", action="append", default=[], metavar="NAME=LOW:HIGH", help="free parameter (CSV targets)")
    p.add_argument("--budget", type=int, default=30, help="model evaluations in all (default: 30)")
    p.add_argument("--design", type=int, default=None, help="Latin-hypercube points (default: half the budget)")
    p.add_argument("--workers", type=int, default=2, help="processes executing transitions (default: 2)")
    A.add_seed(p, "the design and the tours")
    p.add_argument("--no-sensitivity", action="store_true", help="skip the sensitivity table")
    p.add_argument(
        "--out", type=A.output_file, default="calibration.json", help="record file (default: calibration.json)"
    )
    p.add_argument(
        "--sensitivity-of",
        type=Path,
        metavar="RECORD",
        help="no search: write the sensitivity table around RECORD's fitted values to --out",
    )
    p.add_argument(
        "--step",
        type=float,
        default=0.2,
        metavar="FRACTION",
        help="the sensitivity table moves each parameter this fraction of its range either side (default: 0.2)",
    )
    A.add_json(p, "the fitted values and residuals")
    p.set_defaults(func=run)


def run(args) -> int:
    """Run the verb."""
    from qlab.calibration import calibrate, read_targets, write_record
    from qlab.robots import load_robot
    from tqdm import tqdm

    robot = load_robot(args.robot)
    if args.workers < 1:
        raise QlabError("--workers must be >= 1")
    if args.seed < 0:
        raise QlabError("--seed must be >= 0")
    if args.budget < 2:
        raise QlabError(f"--budget must be >= 2 evaluations, got {args.budget}")
    if args.design is not None and not 1 <= args.design <= args.budget:
        raise QlabError(f"--design must be 1..{args.budget} (the budget), got {args.design}")
    if not (math.isfinite(args.step) and 0 < args.step <= 1):
        raise QlabError(f"--step must be a fraction of the range in (0, 1], got {args.step}")
    args.targets = _targets_file(args.targets, robot)
    free = [_free(f) for f in args.free]
    targets = read_targets(args.targets, robot=args.robot, free=free or None)
    if free and args.targets.suffix.lower() != ".csv":
        raise QlabError("--free is for CSV targets; a targets TOML declares its own [[free]] parameters")
    if targets.robot not in (robot.name, str(args.robot)):
        raise QlabError(f"{args.targets.name} is for robot {targets.robot!r}, not {robot.name!r}")
    from qlab.calibration import check_ranges, check_targets
    from qlab.terrains import load_terrain

    check_targets(targets, robot)  # posture ids the robot does not have: refused before any work
    check_ranges(targets, robot, load_terrain(targets.terrain))  # and ranges its model does not accept
    if not args.out.parent.is_dir():
        raise QlabError(f"--out: folder {args.out.parent} does not exist")
    if args.sensitivity_of is not None:
        return _sensitivity_only(args, targets, robot)
    bar = tqdm(total=args.budget, desc="calibrate", unit="eval", file=sys.stderr)

    def progress(n: int, best: float) -> None:
        bar.update(n - bar.n)
        bar.set_postfix(best_loss=f"{best:.4f}")

    try:
        record = calibrate(
            targets,
            robot=robot,
            budget=args.budget,
            design=args.design,
            seed=args.seed,
            workers=args.workers,
            sensitivity_step=0.0 if args.no_sensitivity else args.step,
            progress=progress,
            partial=args.out.with_name(args.out.name + ".partial"),
        )
    finally:
        bar.close()
    write_record(record, args.out)
    args.out.with_name(args.out.name + ".partial").unlink(missing_ok=True)
    if args.json:
        keys = ("robot", "terrain", "fitted", "residuals", "loss", "best_cycle", "best_mm_per_step", "at_range_edge")
        print(json.dumps({k: record[k] for k in keys} | {"record": str(args.out)}))
        return 0
    n, secs = record["evaluations"], record["search_seconds"]
    print(f"{record['robot']} on {record['terrain']}: {n} evaluations in {secs:.0f} s")
    for f in record["free"]:
        edge = "  (at the edge of its range)" if f["name"] in record["at_range_edge"] else ""
        print(f"  {f['name']:26s} = {record['fitted'][f['name']]:.4g} {f['unit']}  [{f['low']:g}, {f['high']:g}]{edge}")
    for r in record["residuals"]:
        model = r["model"] if isinstance(r["model"], list) else round(r["model"], 3)
        print(f"  {r['target']:40s} model {model}  residual {r['residual']:+.3f}")
    if record.get("best_cycle"):
        print(f"  best cycle {'-'.join(map(str, record['best_cycle']))} at {record['best_mm_per_step']:.2f} mm/step")
    print(f"record written to {args.out}")
    return 0


def _sensitivity_only(args, targets, robot) -> int:
    from qlab.calibration import sensitivity_study, write_record

    try:
        record = json.loads(args.sensitivity_of.read_text())
        record["fitted"]
    except (OSError, ValueError, KeyError):
        raise QlabError(f"--sensitivity-of: {args.sensitivity_of} is not a calibration record") from None
    print(f"sensitivity of {len(targets.free)} parameters around {args.sensitivity_of.name}", file=sys.stderr)
    doc = sensitivity_study(targets, record, robot=robot, step=args.step, workers=args.workers, seed=args.seed)
    write_record(doc, args.out)
    if args.json:
        print(json.dumps(doc["rows"]))
    else:
        for row in doc["rows"]:
            pts = ", ".join(f"{p['value']:.4g}: best {p['best_mm_per_step']}" for p in row["points"])
            print(f"  {row['parameter']:26s} fitted {row['fitted']:.4g}  {pts}")
        print(f"sensitivity written to {args.out}")
    return 0
