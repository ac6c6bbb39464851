"""``qlab-analyze combine DB --w 0.5 --sign + --out NEW.h5``: the weighting rule as a new database."""

from __future__ import annotations

import argparse
import json
import math

import numpy as np
from qlab.cli import args as A
from qlab.errors import QlabError
from qlab.units import bearing_deg

EXAMPLE = """\
examples:
  qlab-analyze combine starfish-flat --w 0.5 --sign + --out starfish-45.h5
  qlab learn starfish-45.h5 --reward combined
  qlab-analyze combine starfish-flat --heading 90 --out starfish-90.h5 --name heading90

[Hara] eq. (4): r_new = w*rx + s*sgn(w)*(1-|w|)*ry with -1 <= w <= 1 and s = +1 or -1
(w = +0.5, s = + aims at 45 deg; w = -0.5 at 225 deg). w = 0 is refused (sgn(0) = 0 makes the
reward all zero): use the heading form --heading THETA, cos(theta)*rx + sin(theta)*ry, which
covers every direction (90 = pure y). The new file holds the same samples as DB plus the new
reward (default name "combined"; its attrs give the formula and a scale such that
reward * scale is the mean travel in mm along the aimed direction, corrected for rx and ry
having different scales) and the provenance in the root attr "derived". DB is never
modified; an existing --out is refused unless --force.
"""


def register(sub) -> None:
    """Add the ``combine`` verb."""
    p = sub.add_parser(
        "combine",
        help="mix rx and ry by the weighting rule ([Hara] eq. (4)) into a new database",
        description="Write a new reward database with the same samples as DB plus a reward mixed from rx and "
        "ry: the weighting rule (--w, --sign) or the heading form (--heading).",
        epilog=EXAMPLE,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("db", metavar="DB", type=A.database, help="input reward database (name or path), never modified")
    how = p.add_mutually_exclusive_group(required=True)
    how.add_argument("--w", type=float, help="weight w in [-1, 1], not 0 ([Hara] eq. (4))")
    how.add_argument("--heading", type=float, metavar="DEG", help="heading form cos(theta)*rx + sin(theta)*ry")
    p.add_argument("--sign", default="+", help="s of eq. (4): + or - (default +)")
    p.add_argument("--out", type=A.output_file, required=True, metavar="NEW.h5", help="the new database file")
    p.add_argument("--name", default="combined", help="name of the new reward (default combined)")
    p.add_argument("--force", action="store_true", help="replace an existing --out (never DB itself)")
    A.add_json(p)
    p.set_defaults(func=run)


def run(args) -> int:
    """Run the verb."""
    from qlab.analysis.planar import aimed_direction, check_sign, check_weight, combine, heading_reward, write_database
    from qlab.formats import reward_db

    if args.w is not None:
        w, s = check_weight(args.w), check_sign(args.sign)  # validate before touching any file
        rule = {"rule": "weighting", "w": w, "sign": s, "aimed_deg": aimed_direction(w, s)}
    else:
        if not (math.isfinite(args.heading) and -360.0 <= args.heading <= 360.0):
            raise QlabError(f"--heading must be an angle in -360..360 degrees, got {args.heading}")
        rule = {"rule": "heading", "theta_deg": args.heading, "aimed_deg": bearing_deg(args.heading)}
    if not args.name.replace("_", "").isalnum() or args.name in reward_db.REWARDS:
        raise QlabError(f"--name must be a new reward name of letters, digits and _, got {args.name!r}")
    db = reward_db.read(args.db)
    extra = combine(db, rule["w"], rule["sign"]) if args.w is not None else heading_reward(db, args.heading)
    path = write_database(db, args.out, {args.name: extra}, force=args.force, provenance={"rule": rule})
    report = reward_db.verify(path)
    if not report.ok:
        raise QlabError(f"{path} was written but does not verify: {report.problems[0]}")
    if args.json:
        print(
            json.dumps(
                {
                    "out": str(path),
                    "reward": args.name,
                    **rule,
                    "source": extra.source,
                    "scale_mm": extra.scale,
                    "description": extra.description,
                    "verified": report.ok,
                },
                allow_nan=False,
            )
        )
        return 0
    print(f"wrote      {path}: reward {args.name!r} = {extra.source}")
    print(f"aimed at   {rule['aimed_deg']:g} deg; {extra.description}")
    if db.complete and np.isfinite(extra.values).all():
        print(f"verified   ok ({len(report.checks)} checks); learn it with: qlab learn {path} --reward {args.name}")
    else:  # learn refuses a table with unmeasured transitions; say so instead of suggesting it
        print(
            f"verified   ok ({len(report.checks)} checks); not every transition is measured (an adaptive or "
            "unfinished build), so it cannot be learned on: build it in full with qlab build"
        )
    return 0
