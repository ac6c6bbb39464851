"""``qlab gridworld``: Q-learning vs two-mode Q-learning on seed 000's grid world (Fig. 3)."""

from __future__ import annotations

import argparse
import json
import math

from lab.errors import QlabError

EXAMPLE = """\
example:
  qlab gridworld --trials 300,1000,3000 --iterations 20
  qlab gridworld --trials 300 --iterations 5 --json

The 17 x 17 layout (4 start corners, 16 fail cells in a pinwheel around the success
state at the centre) is documented in lab/gridworld.py. Both learners select actions by
Boltzmann; the convergence ratio is Q / Q* per state-action, averaged (seed 000, 2.2).
"""


def _trials(text: str) -> list[int]:
    out = []
    for item in text.split(","):
        try:
            value = int(item)
        except ValueError:
            raise QlabError(f"--trials: {item!r} is not an integer (expected e.g. 300,1000,3000)") from None
        if value < 1:
            raise QlabError(f"--trials: {value} must be >= 1")
        out.append(value)
    return out


def register(subparsers) -> None:
    """Add the ``gridworld`` verb."""
    from lab.offline.gridworld import COMPARE_DEFAULTS

    p = subparsers.add_parser(
        "gridworld",
        help="compare Q-learning and two-mode Q-learning on seed 000's grid world",
        description=(
            "Learn the 17 x 17 grid world of seed 000 with Q-learning and two-mode Q-learning "
            "(both Boltzmann) for each trial count, several independent iterations each, and "
            "print the average convergence ratio Q / Q* (seed 000 Fig. 3)."
        ),
        epilog=EXAMPLE,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--trials", default="300,1000,3000", help="comma-separated trial counts")
    p.add_argument("--iterations", type=int, default=20, help="runs per trial count (default 20)")
    p.add_argument("--seed", type=int, default=0, help="root seed (default 0)")
    p.add_argument("--alpha", type=float, default=COMPARE_DEFAULTS["alpha"], help="learning rate")
    p.add_argument("--gamma", type=float, default=COMPARE_DEFAULTS["gamma"], help="discount rate")
    p.add_argument("--tau", type=float, default=COMPARE_DEFAULTS["tau"], help="temperature")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=run)


def run(args) -> int:
    """Run the comparison and print it."""
    from lab.offline.gridworld import compare_learners

    trials = _trials(args.trials)
    if args.iterations < 1:
        raise QlabError(f"--iterations must be >= 1, got {args.iterations}")
    if args.seed < 0:
        raise QlabError(f"--seed must be >= 0, got {args.seed}")
    for name in ("alpha", "gamma", "tau"):
        if not math.isfinite(getattr(args, name)):
            raise QlabError(f"--{name} must be a finite number")
    res = compare_learners(trials, args.iterations, seed=args.seed, alpha=args.alpha, gamma=args.gamma, tau=args.tau)
    if args.json:
        print(json.dumps(res))
        return 0
    p = res["params"]
    print(
        f"grid world 17x17, {args.iterations} iterations per trial count, seed {args.seed}; "
        f"alpha {p['alpha']}, gamma {p['gamma']}, tau {p['tau']}; two-mode c {p['c']}, "
        f"pmin {p['p_min']}, eta {p['eta']}, cap {p['p_cap']}"
    )
    print(f"{'trials':>7}  {'Q-learning':>17}  {'two-mode':>17}  {'better':>8}")
    for i, t in enumerate(res["trials"]):
        q, tm = res["q"], res["two_mode"]
        better = "two-mode" if tm["mean"][i] > q["mean"][i] else "Q"
        print(
            f"{t:>7}  {q['mean'][i]:>8.4f} +- {q['std'][i]:.4f}  "
            f"{tm['mean'][i]:>8.4f} +- {tm['std'][i]:.4f}  {better:>8}"
        )
    print("convergence ratio = mean over state-actions of Q / Q* (1 = converged)")
    return 0
