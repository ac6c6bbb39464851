"""``qlab-analyze slopes``: learn on flat, uphill, downhill; replay every form on every terrain."""

from __future__ import annotations

import argparse
import json

from qlab.cli import args as A

EXAMPLE = """\
examples:
  qlab-analyze slopes
  qlab-analyze slopes --runs 3 --figure slopes.png --json
  qlab-analyze slopes --db-dir databases/  # your own caterpillar-{flat,uphill,downhill}.h5 (qlab build)

[Hara] 4.3 (Fig. 10-11): the caterpillar's forms learned on each terrain (alpha 0.9,
gamma 0.8, random action policy, --runs runs, consensus form; the same as 'qlab learn') are
replayed in PyBullet on every terrain for at least --transitions transitions, rounded up to
whole cycles. The table gives mm per step and
the cumulative travel along the slope (+x: up on uphill, down on downhill); the verdict says
whether each terrain's own form is the best there. --figure: cumulative travel vs step, one
panel per terrain, one line per form.
"""


def register(sub) -> None:
    """Add the ``slopes`` verb."""
    p = sub.add_parser(
        "slopes",
        help="forms learned on flat / uphill / downhill, replayed on every terrain ([Hara] Fig. 11)",
        description="Learn the caterpillar's motion form on each terrain's database, replay each form on "
        "each terrain in PyBullet and report the 3 x 3 table and whether each terrain's own form is best.",
        epilog=EXAMPLE,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--db-dir", default=None, help="folder with <robot>-<terrain>.h5 (default: the shipped databases)")
    p.add_argument("--robot", default="caterpillar", help="robot name in the file names (default caterpillar)")
    p.add_argument(
        "--runs", type=A.count("--runs", maximum=10_000), default=3, help="learning runs per terrain (default 3)"
    )
    p.add_argument(
        "--steps", type=A.count("--steps", maximum=100_000_000), help="learning steps per run (default: the paper's)"
    )
    A.add_seed(p)
    p.add_argument(
        "--transitions",
        type=A.count("--transitions", maximum=10_000),
        default=20,
        help="transitions per replay, rounded up to whole cycles (default 20)",
    )
    p.add_argument("--figure", type=A.output_file, metavar="PNG", help="write the cumulative-travel figure here")
    A.add_json(p, "the study")
    p.set_defaults(func=run)


def run(args) -> int:
    """Run the verb."""
    from qlab.analysis.slopes import format_form, plot_slopes, slopes_study
    from qlab.analysis.style import new_figure, save_figure
    from qlab.formats.catalog import shipped_dir

    study = slopes_study(
        args.db_dir if args.db_dir is not None else shipped_dir(),
        runs=args.runs,
        seed=args.seed,
        steps=args.steps,
        replay_steps=args.transitions,
        robot=args.robot,
    )
    if args.figure:
        n = len(study["terrains"])
        fig, axes = new_figure(4.2 * n, 4.2, ncols=n, sharey=True)
        plot_slopes(study, axes)
        save_figure(fig, args.figure)
    if args.json:
        if args.figure:
            study = {**study, "figure": str(args.figure)}
        print(json.dumps(study, allow_nan=False))
        return 0
    lr = study["learning"]
    print(
        f"learned    alpha {lr['alpha']:g}, gamma {lr['gamma']:g}, {lr['policy']} policy, {lr['steps']} steps x "
        f"{lr['runs']} runs, seed {lr['seed']}; replayed {study['replay_steps']} steps"
    )
    terrains = study["terrains"]
    head = "".join(f"{'on ' + t:>26}" for t in terrains)
    print(f"{'form (learned on)':<34}{head}")
    for ft in terrains:
        f = study["forms"][ft]
        name = f"{f['type']} ({ft}) {format_form(f['motion_form'])}"
        cells = "".join(
            f"{study['table'][ft][rt]['mm_per_step']:>9.2f} mm/st {study['table'][ft][rt]['travel_mm']:>7.1f} mm"
            for rt in terrains
        )
        print(f"{name:<34}{cells}")
    for rt in terrains:
        v = study["verdicts"][rt]
        word = "yes" if v["own_form_best"] else f"no, the {v['best_form_terrain']} form is"
        print(
            f"verdict    on {rt:<9} own form best: {word} "
            f"({v['own_mm_per_step']:.2f} vs best other {v['own_mm_per_step'] - v['margin_mm_per_step']:.2f} mm/step)"
        )
    if args.figure:
        print(f"wrote      {args.figure}")
    return 0
