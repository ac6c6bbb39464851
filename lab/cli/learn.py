"""``qlab learn DB``: off-line Q-learning on a reward database ([Hara] 3.3 and 4.1).

A thin verb over :class:`qlab.offline.session.LearningSession`: parse, run one session, print.
Only what the verb needs is imported, and only when it runs, so that ``qlab learn`` on a
shipped database finishes in well under a second.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

from qlab.cli import args as A
from qlab.cli.args import count, database
from qlab.errors import QlabError

MAX_STEPS = 100_000_000  # = qlab.offline.session.MAX_STEPS (kept literal: the parser must not import numba)
MAX_RUNS = 10_000  # = qlab.offline.session.MAX_RUNS

EXAMPLE = f"""\
example:
  qlab learn caterpillar-flat
  qlab learn starfish-flat --reward ry --runs 5 --json
  qlab learn caterpillar-uphill --steps 1e5 --out runs.h5

Defaults for the database's robot: [Hara]'s alpha and gamma (caterpillar 0.9 / 0.8,
starfish 0.9 / 0.9), random action policy, 3 runs; qlab's step counts (caterpillar 60000,
starfish 800000), with which >= 95 % of runs end on the exact solution. Run i uses child i
of --seed. Limits: --steps at most {MAX_STEPS:,} per run, --runs at most {MAX_RUNS:,}, and the
evaluation record (runs x steps / eval-every x postures x 4 bytes) at most 2 GiB,
and runs x steps at most 10,000,000,000.

Output: each run's final motion form (greedy cycle from the start posture, rotated to start
at its smallest id; greedy ties go to the lowest posture id), its travel per step in the
reward's physical unit, whether it is Q*'s greedy cycle, its convergence step ([Lamp robot]:
the net change of the accumulated Q table per update under --threshold at 20 evaluation
points in a row) and the step after which its form never changed; then the form most runs
agree on (ties: the faster), the fraction of runs on Q*'s greedy cycle, and the two exact
references: Q*'s greedy cycle at the session's gamma (what learning converges to) and the
maximum mean cycle of the posture graph (Karp), which can be faster.
--json keys: database, robot, terrain, reward, unit, learner, policy, alpha, gamma, steps,
n_runs, seed, start, threshold, motion_form, mm_per_step, agreeing_runs, optimum and q_star
{{motion_form, mm_per_step}}, fraction_on_q_star, fraction_on_optimum (Karp's cycle),
q_star_is_optimum, fraction_converged, converged_step (the last
run's, null unless all converged), changed_after_convergence (runs whose form changed after
their convergence step), updates_per_second, wall_seconds, kernels (aot or jit), runs
[{{motion_form, mm_per_step, on_q_star, converged_step, stable_step, steps, curve {{step,
mm_per_step, travel_20}}}}].
mm_per_step and travel_20 are in the unit printed (mm or deg).
--out FILE writes the runs to a results file; it refuses an existing file unless --force,
and never writes over the database.
"""


def register(subparsers) -> None:
    """Add the ``learn`` verb."""
    p = subparsers.add_parser(
        "learn",
        help="learn motion forms off-line from a reward database",
        description=(
            "Run Q-learning (or two-mode Q-learning) off-line on a reward database: rewards are "
            "looked up by (current posture, next posture), no robot or simulator is needed. "
            "Reports the learned motion form, its travel per step and the share of runs that end "
            "on the exact solution (Q*'s greedy cycle), against the best periodic motion (Karp)."
        ),
        epilog=EXAMPLE,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("db", metavar="DB", type=database, help="reward database by name (see qlab list) or path")
    p.add_argument("--reward", default="rx", help="reward name: rx, ry, ryaw or an extra one")
    p.add_argument("--alpha", type=float, help="learning rate in (0, 1] (default: the paper's)")
    p.add_argument("--gamma", type=float, help="discount rate in [0, 1) (default: the paper's)")
    p.add_argument(
        "--steps", type=count("--steps", maximum=MAX_STEPS), help="learning steps per run, e.g. 100000 or 1e5"
    )
    p.add_argument("--runs", type=count("--runs", maximum=MAX_RUNS), help="independent runs (default 3)")
    p.add_argument(
        "--policy",
        choices=("random", "egreedy", "boltzmann"),
        help="action policy (default: random; boltzmann for two-mode)",
    )
    p.add_argument("--learner", choices=("q", "two-mode"), default="q", help="default q")
    p.add_argument("--epsilon", type=float, default=0.1, help="e-greedy epsilon (default 0.1)")
    p.add_argument("--tau", type=float, default=0.1, help="Boltzmann temperature, reward units (default 0.1)")
    p.add_argument(
        "--eval-every", type=count("--eval-every", maximum=MAX_STEPS), default=100, help="evaluation interval (steps)"
    )
    p.add_argument(
        "--threshold",
        type=float,
        default=None,
        help="convergence threshold: net change of the accumulated Q table per update (default 1e-4)",
    )
    p.add_argument("--start", type=int, help="start posture id (default: all joints at 0)")
    p.add_argument(
        "--failure-threshold",
        type=float,
        help="treat transitions failed in at least this fraction of repeats as failures",
    )
    p.add_argument(
        "--history",
        action="store_true",
        help="learn on the history-aware MDP: a state is (previous, current posture), rewarded by the database's "
        "measured (previous, current, next) triples where it has them (qlab build --history), else its table",
    )
    A.add_seed(p, "run i learns from child i")
    p.add_argument("--out", type=A.output_file, help="write the runs (curves, Q tables, forms) to this results file")
    p.add_argument("--force", action="store_true", help="let --out replace an existing file")
    A.add_json(p)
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
    if args.threshold is not None and args.threshold <= 0:
        raise QlabError(f"--threshold must be > 0, got {args.threshold}")
    if args.learner == "two-mode" and args.policy not in (None, "boltzmann"):
        raise QlabError("two-mode Q-learning selects by Boltzmann: use --policy boltzmann")


def _check_out(out: str, db: str, force: bool) -> None:
    """Refuse to write over the input, or over an existing file without --force."""
    target, source = Path(out), Path(db)
    if target.exists() and source.exists():
        try:
            same = target.samefile(source)
        except OSError:
            same = False
        if same:
            raise QlabError(f"--out {out} is the input database; choose another file")
    if target.resolve() == source.resolve():
        raise QlabError(f"--out {out} is the input database; choose another file")
    if target.is_dir():
        raise QlabError(f"--out {out} is a directory; give a file name")
    if not target.parent.is_dir():
        raise QlabError(f"--out {out}: folder {target.parent} does not exist")
    if target.exists() and not force:
        raise QlabError(f"--out {out} exists; add --force to replace it")


def _load(path: Path):
    from qlab.formats import reward_db

    try:
        return reward_db.read(path)
    except QlabError as exc:
        raise QlabError(f"{path} failed verification: {str(exc).removeprefix(f'{path}: ')}") from None


def run(args) -> int:
    """Learn, evaluate, compare with the exact references and print."""
    _check_numbers(args)
    path = Path(args.db)  # resolved from a name or a path by the command (--db-dir, $QLAB_DB_DIR, shipped)
    if args.out:  # checked against the file the name resolved to, so a name cannot hide the input
        _check_out(args.out, str(path), args.force)
    db = _load(path)
    args.db = str(path)
    from qlab.formats.reward_db import noise_warning

    warning = noise_warning(db, args.reward)
    if warning:
        print(f"qlab learn: {warning}", file=sys.stderr)
    from qlab.offline import compiled
    from qlab.offline.session import LearningSession

    compiled.ensure_built(lambda line: print(f"qlab learn: {line}", file=sys.stderr))
    source = db
    if args.history:
        from qlab.offline.mdp import TabularMDP

        if args.failure_threshold is not None:
            raise QlabError("--history does not take --failure-threshold")
        source = TabularMDP.second_order(db, args.reward, start=args.start)
    session = LearningSession(
        source,
        args.reward,
        args.learner,
        alpha=args.alpha,
        gamma=args.gamma,
        steps=args.steps,
        runs=args.runs,
        seed=args.seed,
        policy=args.policy,
        epsilon=args.epsilon,
        tau=args.tau,
        eval_every=args.eval_every,
        threshold=args.threshold,
        start=args.start,
        failure_threshold=args.failure_threshold,
    )
    bar = None
    if session.n_runs * session.steps >= 50_000_000:  # about a second of learning or more
        from tqdm import tqdm

        bar = tqdm(total=session.n_runs, unit="run", desc="learning", file=sys.stderr, leave=False, disable=None)
    res = session.run(progress=None if bar is None else lambda i: bar.update(1))
    if bar is not None:
        bar.close()
    mdp, cfg = res.mdp, res.config
    if args.out:
        _write(args, db, res)
    aware = _history_aware(db, args.reward, res) if mdp.posture_of is None else None
    if args.json:
        from qlab.offline.compiled import backend

        out = {"database": Path(args.db).name, "terrain": db.terrain, **res.summary(curves=True), "kernels": backend()}
        if aware is not None:
            out["history_aware"] = aware
        if args.out:
            out["out"] = str(args.out)
        print(json.dumps(out))
        return 0

    unit = mdp.unit
    start = mdp.start if mdp.posture_of is None else int(mdp.posture_of[mdp.start])
    print(
        f"database   {Path(args.db).name} ({db.robot}, {db.terrain}), reward {args.reward} "
        f"(1.0 = {mdp.scale:.4g} {unit}), start posture {start}"
    )
    if mdp.posture_of is not None:
        so = db.second_order
        print(
            f"history    the history-aware MDP: {mdp.n_states} (previous, current) states; "
            + (f"{len(so.lookup)} measured triples" if so is not None else "no measured triples (the table's rewards)")
        )
    print(
        f"learning   {cfg.learner}, policy {cfg.policy}, alpha {cfg.alpha:g}, gamma {cfg.gamma:g}, "
        f"{res.steps} steps x {res.n_runs} runs, seed {res.seed}, evaluated every {res.eval_every}"
    )
    from qlab.offline.evaluation import format_form

    for i, (e, on) in enumerate(zip(res.evaluations, res.on_q_star, strict=True), start=1):
        c = "not converged" if e.converged_step is None else f"converged at {e.converged_step}"
        star = "Q*" if on else "  "
        print(
            f"run {i:<6} motion form {format_form(e.final_form):<16} {e.final_mean:8.3f} {unit}/step {star} "
            f"{c}, form fixed from step {e.stable_step}"
        )
    print(
        f"learned    motion form {format_form(res.consensus_form)} ({res.agreeing_runs}/{res.n_runs} runs)  "
        f"{res.consensus_mean:.3f} {unit}/step"
    )
    on = int(res.on_q_star.sum())
    print(
        f"Q* greedy  motion form {format_form(res.q_star_form)}  {res.q_star_mean:.3f} {unit}/step "
        f"(exact solution at gamma {cfg.gamma:g}); {on}/{res.n_runs} runs end on it ({res.fraction_on_q_star:.0%})"
    )
    print(
        f"optimum    motion form {format_form(res.optimum.states)}  {res.optimum.mean:.3f} {unit}/step "
        "(maximum mean cycle, Karp)"
    )
    if aware is not None:
        print(
            f"history    with the database's {aware['triples']} measured (previous, current, next) triples: optimum "
            f"{aware['optimum']} {aware['optimum_per_step']:.3f} {unit}/step ({aware['optimum_steps_from_triples']} of "
            f"{len(aware['optimum'].split('-'))} steps from triples); the learned form "
            f"{aware['learned_per_step']:.3f} {unit}/step ({aware['learned_steps_from_triples']} from triples)"
        )
    n_conv = sum(c is not None for c in res.converged_steps)
    cs = f"{n_conv}/{res.n_runs} runs" + ("" if res.converged_step is None else f", all by step {res.converged_step}")
    late = int(res.changed_after_convergence.sum())
    print(
        f"converged  {cs} (threshold {res.threshold:g} per update, 20 points in a row); "
        f"form changed after convergence in {late} run(s)"
    )
    from qlab.offline.compiled import backend

    how = "ahead-of-time kernels" if backend() == "aot" else "numba JIT kernels (qlab compile starts faster)"
    print(f"speed      {res.updates_per_second / 1e6:.1f} M updates/s, {how}")
    if args.out:
        print(f"wrote      {args.out}")
    return 0


def _history_aware(db, reward: str, res) -> dict | None:
    """The optimum and the learned form valued with the database's measured triples, or None if it has none."""
    import numpy as np
    from qlab.measure.second_order import history_aware_optimum
    from qlab.offline.evaluation import format_form
    from qlab.units import REWARD_MEASURE

    so = db.second_order
    measure = REWARD_MEASURE.get(reward)
    if so is None or measure not in ("dx", "dy", "dyaw"):
        return None
    form, per_step, _ = history_aware_optimum(db, measure)
    table = np.asarray(db.mean[measure], dtype=np.float64)
    _, used_opt = so.cycle_mean(form, table, measure)
    learned, used = so.cycle_mean(res.consensus_form, table, measure)
    return {
        "triples": len(so.lookup),
        "optimum": format_form(form),
        "optimum_per_step": per_step,
        "optimum_steps_from_triples": used_opt,
        "learned_form": format_form(res.consensus_form),
        "learned_per_step": learned,
        "learned_steps_from_triples": used,
    }


def _write(args, db, res) -> None:
    from qlab.formats.results import write_results

    write_results(
        args.out,
        mdp=res.mdp,
        runs=res.runs,
        evaluations=res.evaluations,
        optimum=res.optimum,
        config={
            "database": Path(args.db).name,
            "robot": db.robot,
            "terrain": db.terrain,
            "reward": args.reward,
            "steps": res.steps,
            "runs": res.n_runs,
            "seed": res.seed,
            "eval_every": res.eval_every,
            "threshold": res.threshold,
            "learner": res.config.to_dict(),
            "start": res.mdp.start,
            "fraction_on_q_star": res.fraction_on_q_star,
            "q_star_form": list(res.q_star_form),
        },
    )
