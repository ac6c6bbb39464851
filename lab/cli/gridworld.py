"""``qlab gridworld``: Q-learning vs two-mode Q-learning on [Park 2004]'s grid world (Fig. 3).

A thin verb over :func:`qlab.offline.gridworld.study`: parse, run, print.
"""

from __future__ import annotations

import argparse
import json
import math
import sys

from qlab.cli import args as A
from qlab.errors import QlabError


def _example() -> str:
    from qlab.offline.gridworld import GRID_DEFAULTS, LAYOUTS, MAX_ITERATIONS, MAX_TRIALS

    d = GRID_DEFAULTS
    return f"""\
example:
  qlab gridworld --trials 300,1000,3000 --iterations 20
  qlab gridworld --trials 300 --iterations 5 --layouts pinwheel --json

The paper's 17 x 17 grid (4 start corners, 16 fail cells, the success state in the centre;
its figure of the layout is lost) on {len(LAYOUTS)} layouts of that kind: {", ".join(LAYOUTS)}.
Both learners select by Boltzmann; two-mode uses [Park 2004]'s c 2, pNmin 0.1, eta 0.9,
1 - epsilon 0.99. What the paper leaves open, with its default here: --alpha {d["alpha"]:g},
--gamma {d["gamma"]:g} (its robot experiment's), --tau {d["tau"]:g}, --q-init {d["q_init"]:g},
--failure-memory {d["failure_memory"]}. There is no trial cap in the paper:
--max-episode-steps {d["max_episode_steps"]:,} is only a safeguard, and the trials it cut are
reported. Limits: each trial count at most {MAX_TRIALS:,}, --iterations at most {MAX_ITERATIONS:,}.

Per layout and trial count: the convergence ratio (mean over state-actions of Q / Q*, 1 =
converged) of each learner, mean +- standard deviation over the iterations; the mean trial
length (updates per trial); the verdict "better" (a learner is better when the difference
of means exceeds 2 standard errors, else "neither"); and the same comparison at equal update
counts (Q-learning given exactly the updates two-mode made in the same iteration).
--json keys: trials, iterations, seed, params, runs, summary {{per_trial, per_update}} (per
trial count, how many layouts each verdict got), layouts {{name: {{q, two_mode,
q_equal_updates: {{mean, std, ratios, updates, trial_length, cut}} per trial count,
per_trial, per_update: [{{better, difference, relative, se, z, two_mode_ahead}}]}}}}.
"""


def _trials(text: str) -> list[int]:
    from qlab.checks import parse_count
    from qlab.offline.gridworld import MAX_TRIALS

    return [parse_count(item, "--trials", maximum=MAX_TRIALS) for item in text.split(",")]


def register(subparsers) -> None:
    """Add the ``gridworld`` verb."""
    from qlab.offline.gridworld import GRID_DEFAULTS, LAYOUTS

    d = GRID_DEFAULTS
    p = subparsers.add_parser(
        "gridworld",
        help="compare Q-learning and two-mode Q-learning on the two-mode paper's grid world",
        description=(
            "Learn the 17 x 17 grid world of [Park 2004] with Q-learning and two-mode Q-learning "
            "(both Boltzmann) for each trial count, several independent iterations each, on several "
            "layouts, and print the convergence ratio Q / Q* per trial and per update with its spread."
        ),
        epilog=_example(),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--trials", default="300,1000,3000", help="comma-separated trial counts (1e3 accepted)")
    p.add_argument("--iterations", default="20", help="runs per learner, trial count and layout (default 20)")
    p.add_argument(
        "--layouts", default=",".join(LAYOUTS), help=f"comma-separated layouts (default {','.join(LAYOUTS)})"
    )
    A.add_seed(p)
    p.add_argument("--alpha", type=float, default=d["alpha"], help=f"learning rate (default {d['alpha']:g})")
    p.add_argument("--gamma", type=float, default=d["gamma"], help=f"discount rate (default {d['gamma']:g})")
    p.add_argument("--tau", type=float, default=d["tau"], help=f"Boltzmann temperature, points (default {d['tau']:g})")
    p.add_argument("--q-init", type=float, default=d["q_init"], help=f"initial Q value (default {d['q_init']:g})")
    p.add_argument(
        "--failure-memory",
        choices=("next-trial", "failure-trial"),
        default=d["failure_memory"],
        help="two-mode: count pmax's decay from the trial after the failure (default) or from the failure trial",
    )
    p.add_argument(
        "--max-episode-steps",
        default=str(d["max_episode_steps"]),
        help=f"safeguard cap on a trial's length; cut trials are reported (default {d['max_episode_steps']:,})",
    )
    p.add_argument("--no-equal-updates", action="store_true", help="skip the comparison at equal update counts")
    A.add_json(p)
    p.set_defaults(func=run)


def run(args) -> int:
    """Run the study and print it."""
    from qlab.checks import parse_count
    from qlab.offline.gridworld import MAX_EPISODE_STEPS, MAX_ITERATIONS, check_params, runs_needed, study

    trials = _trials(args.trials)
    iterations = parse_count(args.iterations, "--iterations", maximum=MAX_ITERATIONS)
    cap = parse_count(args.max_episode_steps, "--max-episode-steps", maximum=MAX_EPISODE_STEPS)
    if args.seed < 0:
        raise QlabError(f"--seed must be >= 0, got {args.seed}")
    for name in ("alpha", "gamma", "tau", "q_init"):
        if not math.isfinite(getattr(args, name)):
            raise QlabError(f"--{name.replace('_', '-')} must be a finite number")
    layouts = [x.strip() for x in args.layouts.split(",") if x.strip()]
    equal = not args.no_equal_updates
    params = {
        "alpha": args.alpha,
        "gamma": args.gamma,
        "tau": args.tau,
        "q_init": args.q_init,
        "failure_memory": args.failure_memory,
        "max_episode_steps": cap,
        "equal_updates": equal,
    }
    check_params(layouts, **params)  # every user error before the progress bar starts
    from tqdm import tqdm

    total = runs_needed(len(trials), iterations, len(layouts), equal_updates=equal)
    with tqdm(total=total, unit="run", desc="grid world", file=sys.stderr, leave=False, disable=None) as bar:

        def progress(n: int) -> None:
            bar.update(n - bar.n)

        res = study(
            trials,
            iterations,
            layouts=layouts,
            seed=args.seed,
            progress=progress,
            **params,
        )
    if args.json:
        print(json.dumps(res))
        return 0
    p = res["params"]
    print(
        f"grid world 17x17, {iterations} iterations per learner, trial count and layout, seed {args.seed}; "
        f"alpha {p['alpha']:g}, gamma {p['gamma']:g}, tau {p['tau']:g}, Q init {p['q_init']:g}; two-mode c {p['c']}, "
        f"pmin {p['p_min']}, eta {p['eta']}, cap {p['p_cap']}, failure memory {p['failure_memory']}; "
        f"trial cap {p['max_episode_steps']:,}"
    )
    head = f"{'trials':>7}  {'Q-learning':>17}  {'two-mode':>17}  {'better':>8}  {'length':>7}"
    if equal:
        head += f"  {'Q, equal updates':>17}  {'better':>8}"
    head += f"  {'cut':>4}"
    for name, r in res["layouts"].items():
        print(f"layout {name}")
        print(head)
        q, tm = r["q"], r["two_mode"]
        for i, t in enumerate(r["trials"]):
            length = tm["trial_length"][i] / q["trial_length"][i] if q["trial_length"][i] else float("nan")
            line = (
                f"{t:>7}  {q['mean'][i]:>8.4f} +- {q['std'][i]:.4f}  {tm['mean'][i]:>8.4f} +- {tm['std'][i]:.4f}  "
                f"{r['per_trial'][i]['better']:>8}  {length:>6.2f}x"
            )
            cut = q["cut"][i] + tm["cut"][i]
            if equal:
                qe = r["q_equal_updates"]
                line += f"  {qe['mean'][i]:>8.4f} +- {qe['std'][i]:.4f}  {r['per_update'][i]['better']:>8}"
                cut += qe["cut"][i]
            print(line + f"  {cut:>4}")
    print(
        "ratio = mean over state-actions of Q / Q* (1 = converged), mean +- std over iterations; better: "
        "difference of means beyond 2 standard errors; length: two-mode's mean trial length / Q-learning's; "
        "cut: trials cut by the cap"
    )
    return 0
