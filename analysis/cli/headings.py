"""``qlab-analyze headings DB``: planar motion of the starfish, learned and replayed ([Hara] 5)."""

from __future__ import annotations

import argparse
import json
import sys

from qlab.cli import args as A

EXAMPLE = """\
examples:
  qlab-analyze headings starfish-flat
  qlab-analyze headings starfish-flat --trajectories planar.png --polar headings.png --json

Two studies on the starfish database (alpha 0.9, gamma 0.9, random action policy, --runs runs,
consensus form, each replayed in PyBullet for --replay-steps steps):
  planar   the +x and +y forms (rewards rx, ry) and the weighting rule of [Hara] eq. (4) for
           w = +0.5 and -0.5 (s = +1, aimed at 45 and 225 deg): the direction reached,
           atan2 of the net displacement, against the aim (Fig. 15-16);
  sweep    the heading form cos(theta)*rx + sin(theta)*ry for theta every --step degrees.
--trajectories: the planar trajectories (mm); --polar: aimed vs reached direction of the sweep.
--no-sweep skips the sweep.
"""


def register(sub) -> None:
    """Add the ``headings`` verb."""
    p = sub.add_parser(
        "headings",
        help="starfish +x/+y forms, weighting rule w = +/-0.5 and a heading sweep, replayed ([Hara] 5.1-5.2)",
        description="Learn the starfish's forms for +x, +y, the weighting rule's w = +0.5 / -0.5 and aimed "
        "headings every --step degrees, replay each in PyBullet and report the direction reached.",
        epilog=EXAMPLE,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("db", metavar="DB", type=A.database, help="starfish reward database: name or path")
    p.add_argument("--runs", type=int, default=3, help="learning runs per reward (default 3)")
    p.add_argument("--steps", type=int, help="learning steps per run (default: the paper preset)")
    A.add_seed(p)
    p.add_argument("--replay-steps", type=int, default=20, help="transitions per replay (default 20)")
    p.add_argument("--step", type=float, default=15.0, metavar="DEG", help="heading sweep spacing, 1..360 (default 15)")
    p.add_argument("--no-sweep", action="store_true", help="only the planar study")
    p.add_argument("--trajectories", type=A.output_file, metavar="PNG", help="write the trajectories figure here")
    p.add_argument("--polar", type=A.output_file, metavar="PNG", help="write the polar aimed-vs-reached figure here")
    A.add_json(p, "{planar, sweep}")
    p.set_defaults(func=run)


def run(args) -> int:
    """Run the verb."""
    from qlab.analysis.planar import heading_sweep, planar_study, plot_headings, plot_trajectories
    from qlab.analysis.slopes import format_form
    from qlab.analysis.style import new_figure, save_figure
    from qlab.errors import QlabError
    from qlab.formats import reward_db

    if args.polar and args.no_sweep:
        raise QlabError("--polar needs the sweep: drop --no-sweep")
    if not (1.0 <= args.step <= 360.0):  # one learned and replayed form per heading: at most 360 of them
        raise QlabError(f"--step must be in 1..360 degrees (at most 360 headings), got {args.step:g}")
    db = reward_db.read(args.db)
    for reward in ("rx", "ry"):
        warning = reward_db.noise_warning(db, reward)
        if warning:
            print(
                f"qlab-analyze headings: {warning} (a heading study needs a robot that moves in x and y)",
                file=sys.stderr,
            )
    kw = {"runs": args.runs, "seed": args.seed, "steps": args.steps, "replay_steps": args.replay_steps}
    planar = planar_study(db, **kw)
    sweep = None if args.no_sweep else heading_sweep(db, step_deg=args.step, **kw)
    if args.trajectories:
        fig, ax = new_figure(6.4, 6.0)
        plot_trajectories(planar, ax)
        save_figure(fig, args.trajectories)
    if args.polar:
        fig, ax = new_figure(6.0, 6.2, subplot_kw={"projection": "polar"})
        plot_headings(sweep, ax)
        save_figure(fig, args.polar)
    if args.json:
        print(json.dumps({"planar": planar, "sweep": sweep}, allow_nan=False))
        return 0
    lr = planar["learning"]
    print(
        f"learned    {planar['database']}: alpha {lr['alpha']:g}, gamma {lr['gamma']:g}, {lr['policy']} policy, "
        f"{lr['steps']} steps x {lr['runs']} runs, seed {lr['seed']}; replayed {planar['replay_steps']} steps"
    )
    sc = planar["scales"]
    print(f"scales     rx 1.0 = {sc['rx']:.3f} mm, ry 1.0 = {sc['ry']:.3f} mm")
    print(f"{'case':<8} {'form':<16} {'aimed':>7} {'reached':>8} {'error':>7} {'pred dir':>9} {'mm/step':>8}")
    for c in planar["cases"]:
        print(
            f"{c['name']:<8} {format_form(c['motion_form']):<16} {c['aimed_deg']:>7.1f} {c['direction_deg']:>8.1f} "
            f"{c['error_deg']:>+7.1f} {c['predicted_direction_deg']:>9.1f} {c['mm_per_step']:>8.2f}"
        )
    same = "yes" if planar["y_form_is_rotated_x_form"] else "no"
    print(f"symmetry   the +y form is the +x form turned by 90 deg: {same}")
    if sweep is not None:
        s = sweep["summary"]
        print(
            f"sweep      {s['headings']} headings every {sweep['step_deg']:g} deg: mean |error| "
            f"{s['mean_abs_error_deg']:.1f} deg, max {s['max_abs_error_deg']:.1f} deg, {s['within_15_deg']} within "
            f"15 deg, {s['distinct_forms']} distinct forms, {s['mean_speed_mm_per_step']:.1f} mm/step mean speed"
        )
        reached = sorted({round(r["direction_deg"]) for r in sweep["headings"]})
        print(f"reached    directions (deg, rounded): {', '.join(str(int(d)) for d in reached)}")
    for path in (args.trajectories, args.polar):
        if path:
            print(f"wrote      {path}")
    return 0
