"""``qlab replay DB --cycle 2,14,20``: execute a learned motion form in PyBullet again."""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import sys
from pathlib import Path

from qlab.cli import args as A
from qlab.errors import QlabError
from qlab.formats import h5io

DEFAULT_STEPS = 20  # [Hara] Fig. 11: travel over 20 steps (rounded up to whole cycles)

EXAMPLE = """\
examples:
  qlab replay caterpillar-flat --cycle 2,14,20
  qlab replay caterpillar-flat --cycle 2,14,20 --terrain uphill --json
  qlab replay starfish-flat --cycle 73,52,64,35 --transitions 20 --gif starfish.gif

The robot is settled in the form's first posture on the database's terrain (or --terrain) and
the form's postures are commanded cyclically for --transitions transitions (by default whole
cycles, at least 20, so the travel per step is the cycle's and not a part of one), with the database's world
settings and no rig noise. Travel per step is the net displacement of the centre of mass
projected on --along (degrees counter-clockwise from +x, the start heading; default 0), divided
by the steps; x and y are always reported. The prediction dead-reckons the database's mean
dx, dy, dyaw of the same transitions (on the database's own terrain).
--json keys: mm_per_step, predicted_mm_per_step, relative_error, travel_mm {x, y},
predicted_travel_mm {x, y}, mm_per_step_xy {x, y}, direction_deg, trajectory [{x, y, yaw}]
(mm, mm, deg; row 0 is the settled start), predicted_trajectory, transitions, postures, ...
--gif renders the motion in real time (or one frame per step with --per-step) with PyBullet's
TinyRenderer (no display needed); a GIF that could need more than 2 GiB of frames is refused up
front. The robot and terrain are the ones stored in the database at build time; a warning on
stderr says when a built-in robot or terrain of the same name differs.
"""


def register(sub) -> None:
    """Add the ``replay`` verb."""
    p = sub.add_parser(
        "replay",
        help="execute a motion form cyclically in PyBullet and compare with the database",
        description="Replay a motion form (a cycle of posture ids) in PyBullet for N steps from a settled "
        "start and report the trajectory of the centre, the travel per step measured and the travel "
        "per step the database predicted for the same transitions.",
        epilog=EXAMPLE,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument(
        "db", metavar="DB", type=A.database, help="reward database by name or path: robot, terrain, world, prediction"
    )
    p.add_argument(
        "--cycle", dest="motion_form", required=True, help="the motion form: posture ids of the cycle, e.g. 2,14,20"
    )
    p.add_argument("--terrain", help="terrain to replay on (default: the database's)")
    p.add_argument(
        "--transitions",
        dest="steps",
        type=int,
        default=None,
        help="transitions to execute (default: whole cycles, the fewest that make at least 20, [Hara] Fig. 11)",
    )
    p.add_argument(
        "--along", type=float, default=0.0, metavar="DEG", help="direction of travel per step, -360..360 (default 0)"
    )
    A.add_json(p)
    p.add_argument("--gif", type=A.output_file, metavar="FILE", help="write an animated GIF of the replay")
    p.add_argument("--gif-size", default="320x240", metavar="WxH", help="GIF frame size in px (default 320x240)")
    p.add_argument(
        "--fps", type=float, default=None, help="GIF frames per second (default: 20 in real time, 4 with --per-step)"
    )
    p.add_argument(
        "--per-step", action="store_true", help="one GIF frame per step at rest instead of the motion in real time"
    )
    p.set_defaults(func=run)


def _size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise QlabError(f"--gif-size must look like 320x240, got {text!r}") from None
    return w, h


def _check_writable(path: Path) -> None:
    """Refuse a --gif that cannot be written before the replay runs (folder, read-only, full)."""
    if path.is_dir():
        raise QlabError(f"--gif {path} is a folder")
    folder = path.parent
    if not folder.is_dir():
        raise QlabError(f"--gif {path}: folder {folder} does not exist")
    probe = folder / f".{path.name}.probe-{os.getpid()}"
    try:
        with open(probe, "wb") as fh:
            fh.write(b"GIF89a")
            fh.flush()
            os.fsync(fh.fileno())
    except OSError as exc:
        raise QlabError(f"cannot write --gif {path}: {h5io.os_error_text(exc)}") from None
    finally:
        with contextlib.suppress(OSError):
            probe.unlink()


def run(args) -> int:
    """Run the verb."""
    from qlab.cli.execute import parse_ids
    from qlab.formats import reward_db
    from qlab.sim.replay import RenderConfig, replay, write_gif

    form = parse_ids(args.motion_form, "cycle")
    if not (math.isfinite(args.along) and abs(args.along) <= 360.0):
        raise QlabError(f"--along must be a number of degrees in -360..360, got {args.along:g}")
    render = None
    if args.gif:
        w, h = _size(args.gif_size)
        fps = args.fps if args.fps is not None else (4.0 if args.per_step else 20.0)
        render = RenderConfig(width=w, height=h, fps=fps, realtime=not args.per_step)
        _check_writable(Path(args.gif))
    db = reward_db.read(args.db)
    steps = args.steps if args.steps is not None else -(-DEFAULT_STEPS // len(form)) * len(form)
    res = replay(db, form, terrain=args.terrain, steps=steps, along_deg=args.along, render=render)
    for note in res.warnings:
        print(f"qlab: warning: {note}", file=sys.stderr)
    if args.gif:
        write_gif(res.frames, args.gif, fps=render.fps)
    if args.json:
        out = {"database": Path(args.db).name, **res.to_dict()}
        if args.gif:
            out["gif"] = str(args.gif)
        print(json.dumps(out, allow_nan=False))
        return 0
    print(
        f"replay     {'-'.join(map(str, res.motion_form))} of {Path(args.db).name} ({res.robot}) on {res.terrain}, "
        f"{res.steps} steps from a settled start in posture {res.motion_form[0]}"
    )
    print(f"{'step':>5} {'posture':>8} {'x mm':>9} {'y mm':>9} {'yaw deg':>8} {'pred x':>9} {'pred y':>9}")
    for k, (x, y, yaw) in enumerate(res.trajectory):
        px, py, _ = res.predicted[k]
        print(f"{k:>5} {int(res.postures[k]):>8} {x:>9.2f} {y:>9.2f} {yaw:>8.2f} {px:>9.2f} {py:>9.2f}")
    if res.failure:
        print(f"stopped    transition {res.completed_steps + 1} failed ({res.failure})")
    tx, ty = res.travel_mm
    print(
        f"travel     x {tx:.2f} mm, y {ty:.2f} mm over {res.completed_steps} steps, "
        f"direction {res.direction_deg:.1f} deg"
    )
    rel = res.relative_error
    rel_text = "" if rel is None else f" ({100 * rel:+.1f}% vs predicted)"
    if res.history_steps:
        rel_text += f"; {res.history_steps} of {res.steps} predicted steps from history-aware rewards"
    print(
        f"per step   {res.mm_per_step:.3f} mm/step along {res.along_deg:g} deg measured, "
        f"{res.predicted_mm_per_step:.3f} predicted from the {res.database_terrain} database{rel_text}"
    )
    if args.gif:
        print(f"wrote      {args.gif} ({len(res.frames)} frames)")
    return 0
