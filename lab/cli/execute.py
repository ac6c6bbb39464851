"""``qlab execute``: settle a robot in a posture and execute a sequence of transitions."""

from __future__ import annotations

import argparse
import json

from qlab.cli import args as A
from qlab.errors import QlabError

EXAMPLE = """\
examples:
  qlab execute caterpillar --terrain uphill --postures 12,2,14,20
  qlab execute starfish --postures 40,67,40,13 --json
  qlab execute caterpillar6 --postures 0,3,1

A robot is a shipped robot's name (qlab list) or the path of your own robot.toml (or its folder).
"""


def parse_ids(text: str, what: str = "postures") -> list[int]:
    """Parse ``"12,2,14"`` into ints, with a one-line error naming the bad item."""
    out = []
    for item in text.split(","):
        item = item.strip()
        try:
            out.append(int(item))
        except ValueError:
            raise QlabError(f"--{what}: {item!r} is not an integer id (expected e.g. 12,2,14,20)") from None
    return out


def register(sub) -> None:
    """Add the ``execute`` verb."""
    p = sub.add_parser(
        "execute",
        help="execute a posture sequence in PyBullet and print each transition's record",
        description="Settle ROBOT in the first posture on TERRAIN, execute the others in order and "
        "print what each transition did (dx, dy in mm; dyaw, tilt in degrees; steps; flags).",
        epilog=EXAMPLE,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("robot", help="built-in robot name (caterpillar, starfish) or path to a robot.toml")
    p.add_argument("--terrain", default="flat", help="terrain name (default: flat)")
    p.add_argument("--postures", required=True, help="comma-separated posture ids, the first is the start")
    p.add_argument(
        "--rebase-every",
        type=int,
        default=0,
        metavar="N",
        help="put the robot back at the origin every N transitions (default: never)",
    )
    A.add_json(p, "instead of a table")
    p.set_defaults(func=run)


def run(args) -> int:
    """Run the verb."""
    from qlab.robots import load_robot
    from qlab.sim.world import World
    from qlab.terrains import load_terrain

    robot = load_robot(args.robot)
    terrain = load_terrain(args.terrain)
    ids = parse_ids(args.postures)
    for pid in ids:
        robot.check_posture(pid)
    if args.rebase_every < 0:
        raise QlabError("--rebase-every must be >= 0")
    with World(robot, terrain) as world:
        records = world.execute_sequence(ids, rebase_every=args.rebase_every)
    if args.json:
        print(
            json.dumps(
                A.finite_or_null(
                    {
                        "robot": robot.name,
                        "terrain": terrain.name,
                        "postures": ids,
                        "transitions": [r.to_dict() for r in records],
                    }
                ),
                allow_nan=False,
            )
        )
        return 0
    print(f"{robot.name} on {terrain.name}: settled in posture {ids[0]}")
    print(f"{'from':>5} {'to':>4} {'dx mm':>8} {'dy mm':>8} {'dyaw deg':>9} {'tilt deg':>9} {'steps':>6}  flags")
    for r in records:
        print(
            f"{r.start:>5} {r.target:>4} {r.dx:>8.2f} {r.dy:>8.2f} {r.dyaw:>9.2f} {r.tilt:>9.2f} {r.steps:>6}  "
            f"{','.join(r.flag_names) or '-'}"
        )
    done = [r for r in records if not r.failed]
    if done:
        print(f"total dx {sum(r.dx for r in done):.2f} mm over {len(done)} transitions")
    return 0
