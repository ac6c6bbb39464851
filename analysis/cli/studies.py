"""``qlab-analyze studies``: the learning-rate study and learning curves on a reward database."""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

from qlab.cli import args as A
from qlab.errors import QlabError

STUDIES = ("alpha", "curves")

EXAMPLE = """\
example:
  qlab-analyze studies --out figs/
  qlab-analyze studies alpha --runs 20 --json
  qlab-analyze studies curves --db starfish-flat --quick

STUDY is alpha, curves or all (default all). The two-mode comparison of [Park 2004] is
'qlab gridworld'; the learning-rate sweep the lamp paper measured is 'qlab lamp sweep'.
  alpha     ours, after [Lamp robot] Fig. 10 (which measured it on the lamp, not on a
            crawling robot): steps until the accumulated-Q perturbation stays under
            --threshold (default 1e-3 per entry, 20 points in a row) for alpha 0.25, 0.5,
            0.75, 1.0, --runs runs each (default 20, the same seeds for every alpha), gamma
            0.8, random action policy ([Hara]'s; --policy egreedy for [Lamp robot]'s e-greedy
            0.1), 60000 steps per run; also the step from which the motion form stayed fixed.
  curves    [Hara] Fig. 6: travel per step of the greedy form vs learning step, 3 runs with
            the paper's parameters, beside the exact optimum.
--quick: 5 runs / 2 curves. --out DIR writes studies-alpha.png, studies-curves.png and
studies.json; --json prints the same object (keys alpha, curves).
"""


def register(subparsers) -> None:
    """Add the ``studies`` verb."""
    p = subparsers.add_parser(
        "studies",
        help="learning-rate study and learning curves on a reward database",
        description=(
            "Run learning studies on the off-line simulator: steps to converge per learning rate and "
            "learning curves beside the exact optimum."
        ),
        epilog=EXAMPLE,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("study", nargs="?", default="all", choices=(*STUDIES, "all"), help="which study (default all)")
    p.add_argument(
        "--db", type=A.database, default="caterpillar-flat", help="database name or path (default caterpillar-flat)"
    )
    p.add_argument(
        "--runs",
        type=A.count("--runs", maximum=10_000),
        help="alpha: runs per learning rate (default 20); curves: runs (default 3)",
    )
    p.add_argument(
        "--steps",
        type=A.count("--steps", maximum=100_000_000),
        help="learning steps per run (alpha default 60000; curves: paper's)",
    )
    p.add_argument("--policy", choices=("random", "egreedy"), default="random", help="alpha: action policy")
    p.add_argument("--epsilon", type=float, default=0.1, help="alpha: e-greedy epsilon (default 0.1)")
    p.add_argument("--gamma", type=float, default=0.8, help="alpha: discount rate (default 0.8)")
    p.add_argument("--threshold", type=float, help="alpha: perturbation threshold (default 1e-3)")
    A.add_seed(p)
    p.add_argument("--quick", action="store_true", help="small sizes, for tests and the quick report")
    p.add_argument("--out", help="folder for the figures and studies.json")
    A.add_json(p)
    p.set_defaults(func=run)


def _check(args) -> None:
    for name in ("epsilon", "gamma", "threshold"):
        v = getattr(args, name)
        if v is not None and not math.isfinite(v):
            raise QlabError(f"--{name} must be a finite number, got {v}")
    if args.threshold is not None and args.threshold <= 0:
        raise QlabError(f"--threshold must be > 0, got {args.threshold}")
    if not 0.0 <= args.gamma < 1.0:
        raise QlabError(f"--gamma must lie in [0, 1), got {args.gamma}")
    if not 0.0 <= args.epsilon <= 1.0:
        raise QlabError(f"--epsilon must lie in [0, 1], got {args.epsilon}")
    if args.out and Path(args.out).exists() and not Path(args.out).is_dir():
        raise QlabError(f"--out {args.out} is a file, not a folder")


def _check_finite(obj, where: str = "") -> None:
    if isinstance(obj, float) and not math.isfinite(obj):
        raise QlabError(f"study result {where} is not finite")
    if isinstance(obj, dict):
        for k, v in obj.items():
            _check_finite(v, f"{where}.{k}")
    elif isinstance(obj, list | tuple):
        for v in obj:
            _check_finite(v, where)


def run(args) -> int:
    """Run the chosen studies, print, save."""
    from qlab.analysis import studies as S

    _check(args)
    which = STUDIES if args.study == "all" else (args.study,)
    out: dict = {}
    if "alpha" in which:
        out["alpha"] = S.alpha_study(
            args.db,
            runs=20 if args.runs is None else args.runs,
            seed=args.seed,
            gamma=args.gamma,
            policy=args.policy,
            epsilon=args.epsilon,
            steps=args.steps,
            threshold=S.STUDY_THRESHOLD if args.threshold is None else args.threshold,
            quick=args.quick,
        )
    if "curves" in which:
        out["curves"] = S.learning_curves(
            args.db,
            runs=3 if args.runs is None else args.runs,
            seed=args.seed,
            steps=args.steps,
            quick=args.quick,
        )
    _check_finite(out)
    written = _save(Path(args.out), out) if args.out else []
    if args.json:
        print(json.dumps(out))
        return 0
    _print(out, written)
    return 0


def _save(folder: Path, out: dict) -> list[Path]:
    from qlab.analysis import studies as S
    from qlab.analysis.style import new_figure, save_figure

    folder.mkdir(parents=True, exist_ok=True)
    paths = []
    if "alpha" in out:
        fig, ax = new_figure(7.0, 4.5)
        S.plot_alpha_box(out["alpha"], ax)
        paths.append(save_figure(fig, folder / "studies-alpha.png"))
    if "curves" in out:
        fig, ax = new_figure(7.0, 4.0)
        S.plot_learning_curves(out["curves"], ax)
        paths.append(save_figure(fig, folder / "studies-curves.png"))
    path = folder / "studies.json"
    from qlab.formats.h5io import write_bytes_atomic  # one-line error on a read-only or full disk

    write_bytes_atomic(path, json.dumps(out, indent=1).encode(), suffix=".json")
    paths.append(path)
    return paths


def _print(out: dict, written: list[Path]) -> None:
    if "alpha" in out:
        a = out["alpha"]
        print(
            f"alpha      {a['database']}: {a['runs']} runs per alpha, {a['policy']} policy, gamma {a['gamma']:g}, "
            f"{a['steps']} steps, converged = perturbation < {a['threshold']:g} for {a['window']} points"
        )
        for r in a["per_alpha"]:
            cens = f", {r['censored']} censored" if r["censored"] else ""
            print(
                f"  alpha {r['alpha']:<5g} converged median {r['median']:7.0f} (IQR {r['q1']:.0f}-{r['q3']:.0f}{cens})"
                f"  form fixed median {r['stable_median']:7.0f}  at threshold {a['default_threshold']:g}: "
                f"{r['median_at_default_threshold']:.0f}  final {r['final_mean_median']:.3f} {a['unit']}/step, "
                f"{r['q_star_runs']}/{a['runs']} in Q*'s form"
            )
    if "curves" in out:
        c = out["curves"]
        finals = ", ".join(f"{r['final_mean']:.3f}" for r in c["runs"])
        print(
            f"curves     {c['database']}: {len(c['runs'])} runs, alpha {c['alpha']:g}, gamma {c['gamma']:g}; final "
            f"{finals} {c['unit']}/step; optimum {c['optimum']['mean']:.3f}, Q* greedy {c['q_star']['mean']:.3f}"
        )
    for p in written:
        print(f"wrote      {p}")
