"""``qlab learn DB``: off-line Q-learning on a reward database (seed 001, 3.3 and 4.1)."""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path

from lab.errors import QlabError

EXAMPLE = """\
example:
  qlab learn databases/caterpillar-flat.h5
  qlab learn databases/starfish-flat.h5 --reward ry --runs 5 --json
  qlab learn databases/caterpillar-uphill.h5 --learner two-mode --tau 0.2 --out runs.h5

Defaults follow the paper for the database's robot (SPEC.md section 7): caterpillar
alpha 0.9, gamma 0.8, 10000 steps; starfish alpha 0.9, gamma 0.9, 100000 steps; 3 runs,
random action policy. Run i uses child i of --seed (lab.seeding.spawn).

Output: each run's final motion form (greedy cycle from the start posture, rotated to start
at its smallest id; greedy ties go to the lowest posture id), its travel per step in the
reward's physical unit, the convergence step (seed 002, 3.1: the accumulated-Q perturbation
per entry under --threshold for 20 evaluation points in a row) and the step after which the
form never changed; then the form most runs agree on (ties: the faster), and the exact
optimum: the maximum mean cycle of the posture graph (Karp) and the greedy cycle of Q*.
--json keys: motion_form, mm_per_step, agreeing_runs, optimum {motion_form, mm_per_step},
q_star {motion_form, mm_per_step}, converged_step (the last run's, null unless all
converged), updates_per_second, runs [{motion_form, mm_per_step, converged_step,
stable_step, curve {step, mm_per_step, travel_20}}]. mm_per_step (and travel_20, the
cumulative travel of the first 20 greedy steps) are in the unit printed (mm or deg).
"""


def register(subparsers) -> None:
    """Add the ``learn`` verb."""
    p = subparsers.add_parser(
        "learn",
        help="learn motion forms off-line from a reward database",
        description=(
            "Run Q-learning (or two-mode Q-learning) off-line on a reward database: rewards are "
            "looked up by (current posture, next posture), no robot or simulator is needed. "
            "Reports the learned motion form and its travel per step against the exact optimum."
        ),
        epilog=EXAMPLE,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("db", metavar="DB", help="reward database file (.h5)")
    p.add_argument("--reward", default="rx", help="reward name: rx, ry, ryaw or an extra one")
    p.add_argument("--alpha", type=float, help="learning rate in (0, 1] (default: paper's)")
    p.add_argument("--gamma", type=float, help="discount rate in [0, 1) (default: paper's)")
    p.add_argument("--steps", type=int, help="learning steps per run (default: paper's)")
    p.add_argument("--runs", type=int, help="independent runs (default 3)")
    p.add_argument(
        "--policy",
        choices=("random", "egreedy", "boltzmann"),
        help="action policy (default: random; boltzmann for two-mode)",
    )
    p.add_argument("--learner", choices=("q", "two-mode"), default="q", help="default q")
    p.add_argument("--epsilon", type=float, default=0.1, help="e-greedy epsilon (default 0.1)")
    p.add_argument("--tau", type=float, default=0.1, help="Boltzmann temperature, reward units (default 0.1)")
    p.add_argument("--eval-every", type=int, default=100, help="evaluation interval (steps)")
    p.add_argument(
        "--threshold",
        type=float,
        default=None,
        help="convergence threshold: accumulated-Q change per entry between evaluation points (default 1e-2)",
    )
    p.add_argument("--start", type=int, help="start posture id (default: all joints at 0)")
    p.add_argument(
        "--failure-threshold",
        type=float,
        help="treat transitions failed in at least this fraction of repeats as failures",
    )
    p.add_argument("--seed", type=int, default=0, help="root seed (default 0)")
    p.add_argument("--out", help="write the runs (curves, Q tables, forms) to this results file")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=run)


def _check_numbers(args) -> None:
    for name in ("alpha", "gamma", "epsilon", "tau", "threshold", "failure_threshold"):
        v = getattr(args, name)
        if v is not None and not math.isfinite(v):
            raise QlabError(f"--{name.replace('_', '-')} must be a finite number, got {v}")
    if args.alpha is not None and not 0.0 < args.alpha <= 1.0:
        raise QlabError(f"--alpha must lie in (0, 1], got {args.alpha}")
    if args.gamma is not None and not 0.0 <= args.gamma < 1.0:
        raise QlabError(f"--gamma must lie in [0, 1), got {args.gamma}")
    for name in ("steps", "runs", "eval_every"):
        v = getattr(args, name)
        if v is not None and v <= 0:
            raise QlabError(f"--{name.replace('_', '-')} must be > 0, got {v}")
    if args.seed < 0:
        raise QlabError(f"--seed must be >= 0, got {args.seed}")
    if args.threshold is not None and args.threshold <= 0:
        raise QlabError(f"--threshold must be > 0, got {args.threshold}")
    if args.learner == "two-mode" and args.policy not in (None, "boltzmann"):
        raise QlabError("two-mode Q-learning selects by Boltzmann: use --policy boltzmann")


def _load(path: str):
    from lab.formats import reward_db

    report = reward_db.verify(path)
    if not report.ok:
        more = f" (+{len(report.problems) - 1} more)" if len(report.problems) > 1 else ""
        raise QlabError(f"{path} failed verification: {report.problems[0]}{more}")
    return reward_db.read(path)


def run(args) -> int:
    """Learn, evaluate, compare with the exact optimum and print."""
    from lab.formats.results import write_results
    from lab.offline.evaluation import (
        DEFAULT_THRESHOLD,
        consensus,
        evaluate,
        form_mean,
        format_form,
        greedy_actions,
        motion_form,
    )
    from lab.offline.exact import max_mean_cycle, value_iteration
    from lab.offline.learners import LearnerConfig, learn, paper_defaults
    from lab.offline.mdp import TabularMDP
    from lab.seeding import spawn

    _check_numbers(args)
    db = _load(args.db)
    mdp = TabularMDP.from_database(db, args.reward, start=args.start, failure_threshold=args.failure_threshold)
    defaults = paper_defaults(db.robot)
    alpha = defaults["alpha"] if args.alpha is None else args.alpha
    gamma = defaults["gamma"] if args.gamma is None else args.gamma
    steps = defaults["steps"] if args.steps is None else args.steps
    n_runs = defaults["runs"] if args.runs is None else args.runs
    policy = args.policy or ("boltzmann" if args.learner == "two-mode" else "random")
    threshold = DEFAULT_THRESHOLD if args.threshold is None else args.threshold
    cfg = LearnerConfig(
        learner=args.learner,
        alpha=alpha,
        gamma=gamma,
        policy=policy,
        epsilon=args.epsilon,
        tau=args.tau,
    )
    seeds = spawn(args.seed, n_runs)
    learn(mdp, cfg, [0], steps=1, eval_every=1)  # load the compiled loop before timing
    t0 = time.perf_counter()
    runs = learn(mdp, cfg, seeds, steps=steps, eval_every=args.eval_every)
    wall = time.perf_counter() - t0
    evals = [evaluate(mdp, r, threshold=threshold) for r in runs]
    optimum = max_mean_cycle(mdp, "physical")
    q_star = value_iteration(mdp, gamma)
    g_star = greedy_actions(mdp, q_star)
    star_form, star_mean = motion_form(mdp, g_star), form_mean(mdp, g_star)
    form, mean, agree = consensus(evals)
    loop_seconds = sum(r.seconds for r in runs)
    ups = sum(r.steps for r in runs) / loop_seconds if loop_seconds > 0 else float("inf")
    conv = [e.converged_step for e in evals]
    converged = None if any(c is None for c in conv) else max(conv)

    if args.out:
        write_results(
            args.out,
            mdp=mdp,
            runs=runs,
            evaluations=evals,
            optimum=optimum,
            config={
                "database": Path(args.db).name,
                "robot": db.robot,
                "terrain": db.terrain,
                "reward": args.reward,
                "steps": steps,
                "runs": n_runs,
                "seed": args.seed,
                "eval_every": args.eval_every,
                "threshold": threshold,
                "learner": cfg.to_dict(),
                "start": mdp.start,
            },
        )

    unit = mdp.unit
    if args.json:
        out = {
            "database": Path(args.db).name,
            "robot": db.robot,
            "terrain": db.terrain,
            "reward": args.reward,
            "unit": unit,
            "learner": args.learner,
            "policy": policy,
            "alpha": alpha,
            "gamma": gamma,
            "steps": steps,
            "seed": args.seed,
            "start": mdp.start,
            "threshold": threshold,
            "motion_form": list(form),
            "mm_per_step": mean,
            "agreeing_runs": agree,
            "optimum": {"motion_form": list(optimum.states), "mm_per_step": optimum.mean},
            "q_star": {"motion_form": list(star_form), "mm_per_step": star_mean},
            "converged_step": converged,
            "updates_per_second": ups,
            "wall_seconds": wall,
            "runs": [
                {
                    "motion_form": list(e.final_form),
                    "mm_per_step": e.final_mean,
                    "converged_step": e.converged_step,
                    "stable_step": e.stable_step,
                    "curve": {
                        "step": e.steps.tolist(),
                        "mm_per_step": e.mean.tolist(),
                        "travel_20": e.travel.tolist(),
                    },
                }
                for e in evals
            ],
        }
        if args.out:
            out["out"] = str(args.out)
        print(json.dumps(out))
        return 0

    print(
        f"database   {Path(args.db).name} ({db.robot}, {db.terrain}), reward {args.reward} "
        f"(1.0 = {mdp.scale:.4g} {unit}), start posture {mdp.start}"
    )
    print(
        f"learning   {args.learner}, policy {policy}, alpha {alpha:g}, gamma {gamma:g}, "
        f"{steps} steps x {n_runs} runs, seed {args.seed}, evaluated every {args.eval_every}"
    )
    for i, e in enumerate(evals, start=1):
        c = "not converged" if e.converged_step is None else f"converged at {e.converged_step}"
        print(
            f"run {i:<6} motion form {format_form(e.final_form):<16} {e.final_mean:8.3f} "
            f"{unit}/step  {c}, form fixed from step {e.stable_step}"
        )
    print(f"learned    motion form {format_form(form)} ({agree}/{n_runs} runs)  {mean:.3f} {unit}/step")
    print(
        f"optimum    motion form {format_form(optimum.states)}  {optimum.mean:.3f} {unit}/step "
        "(maximum mean cycle, Karp)"
    )
    print(
        f"Q* greedy  motion form {format_form(star_form)}  {star_mean:.3f} {unit}/step "
        f"(value iteration, gamma {gamma:g})"
    )
    cs = "not all runs converged" if converged is None else f"all runs by step {converged}"
    print(f"converged  {cs} (threshold {threshold:g} per entry, 20 points in a row)")
    print(f"speed      {ups / 1e6:.1f} M updates/s")
    if args.out:
        print(f"wrote      {args.out}")
    return 0
