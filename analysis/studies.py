"""Learning studies on reward databases: learning rate vs convergence (ours) and learning curves.

Two studies on the off-line simulator, each a data function returning a JSON-able dict of
finite numbers (no None, no NaN) and a plot function taking an ``Axes``:

- ``alpha_study(db_path, alphas=ALPHAS, runs=20, seed=0, *, gamma=0.8, policy="random",
  epsilon=0.1, steps=None, eval_every=100, threshold=STUDY_THRESHOLD, quick=False) -> dict``
  and ``plot_alpha_box(study, ax)``. Ours, after [Lamp robot] 3.1 and Fig. 10 (which measured it
  on the lamp robot; qlab's lamp sweep is ``qlab lamp sweep``): learning steps until the
  perturbation of the accumulated Q table stays under a threshold 20 evaluation points in a
  row (:func:`qlab.offline.evaluation.convergence_step`), for learning rates 0.25, 0.5, 0.75, 1.0, 20
  runs each (the same 20 seeds for every rate). Also the step from which the motion form
  never changes again (:func:`qlab.offline.evaluation.stable_step`), a threshold-free second measure.
- ``learning_curves(db_path, runs=3, seed=0, *, steps=None, eval_every=100, quick=False)
  -> dict`` and ``plot_learning_curves(curves, ax)``. [Hara] Fig. 6 / 14: travel per step of
  the greedy motion form against the learning step, with the exact optimum.

Choices, stated once:

- **Action policy of the alpha study: random** ([Hara] 4.1's policy and the one the
  databases are learned with), not [Lamp robot]'s e-greedy 0.1: on the caterpillar database
  e-greedy 0.1 locks onto early cycles (most runs end in a slower form than Q*'s and many never
  meet the criterion within 100000 steps); ``policy="egreedy"`` runs it anyway.
- **Threshold 1e-3** (reward units per Q entry between points 100 steps apart), not the lab
  default 1e-2: the perturbation scales with alpha and starts at zero (an all-zero table moves
  little), so with 1e-2 alpha = 0.25 "converges" at step 2000, the earliest possible point
  (20 points), before anything is learned. The study also reports each alpha's median at the
  lab default (``median_at_default_threshold``) to show this.
- A run that never meets the criterion within the budget counts as the budget (a lower bound)
  in the statistics and is counted in ``censored``.

The two-mode comparison on [Park 2004]'s grid world is :func:`qlab.offline.gridworld.study`
(``qlab gridworld``).

Sizes: ``quick=True`` cuts the alpha study to 5 runs and the curves to 2 runs (each study then
runs in well under a second after compilation).
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from qlab.errors import QlabError

__all__ = [
    "ALPHAS",
    "STUDY_THRESHOLD",
    "alpha_study",
    "learning_curves",
    "plot_alpha_box",
    "plot_learning_curves",
]

ALPHAS = (0.25, 0.5, 0.75, 1.0)  # [Lamp robot] 3.1 Fig. 10
STUDY_THRESHOLD = 1e-4  # net change of the accumulated Q table per update (the learners' default criterion)
ALPHA_STEPS = 60_000  # learning steps per run of the alpha study (all random-policy runs converge)
QUICK_RUNS = 5
QUICK_CURVE_RUNS = 2


def _count(name: str, value, minimum: int = 1) -> int:
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < minimum:
        raise QlabError(f"{name} must be an integer >= {minimum}, got {value!r}")
    return int(value)


def _mdp(db_path):
    from qlab.formats.reward_db import as_database
    from qlab.offline.mdp import TabularMDP

    db = as_database(db_path)
    return db, TabularMDP.from_database(db)


def _q_star_form(mdp, gamma: float) -> tuple[tuple[int, ...], float]:
    from qlab.offline.evaluation import form_mean, greedy_actions, motion_form
    from qlab.offline.exact import value_iteration

    g = greedy_actions(mdp, value_iteration(mdp, gamma))
    return motion_form(mdp, g), form_mean(mdp, g)


def _stats(values: Sequence[float]) -> dict:
    v = np.asarray(values, dtype=np.float64)
    q1, med, q3 = np.percentile(v, [25, 50, 75])
    return {
        "median": float(med),
        "q1": float(q1),
        "q3": float(q3),
        "min": float(v.min()),
        "max": float(v.max()),
        "mean": float(v.mean()),
    }


def _db_name(db, db_path) -> str:
    if isinstance(db_path, str | os.PathLike):
        return Path(db_path).name
    return f"{db.robot}-{db.terrain}.h5"


# ----------------------------------------------------------------------------- alpha study


def alpha_study(
    db_path,
    alphas: Sequence[float] = ALPHAS,
    runs: int = 20,
    seed: int = 0,
    *,
    gamma: float = 0.8,
    policy: str = "random",
    epsilon: float = 0.1,
    steps: int | None = None,
    eval_every: int = 100,
    threshold: float = STUDY_THRESHOLD,
    quick: bool = False,
) -> dict:
    """Steps to converge for each learning rate ([Lamp robot] 3.1 and Fig. 10).

    Args:
        db_path: reward database path (or a loaded :class:`qlab.formats.reward_db.RewardDatabase`).
        alphas: learning rates, each in (0, 1].
        runs: runs per rate; run i uses child i of ``seed`` for every rate.
        seed: root seed (:func:`qlab.seeding.spawn`).
        gamma: discount rate ([Hara] 4.1: 0.8 for the caterpillar).
        policy: "random" (default, [Hara]) or "egreedy" ([Lamp robot] with ``epsilon``).
        epsilon: e-greedy exploration probability.
        steps: learning steps per run (default 60000).
        eval_every: evaluation interval (learning steps).
        threshold: perturbation threshold (reward units per Q entry between points).
        quick: 5 runs instead of ``runs``.

    Returns:
        ``{"database", "robot", "terrain", "alphas", "runs", "seed", "gamma", "policy",
        "epsilon", "steps", "eval_every", "threshold", "default_threshold", "window",
        "q_star": {"form", "mean"}, "unit", "per_alpha": [{"alpha", "converged_steps" (per run,
        censored runs at ``steps``), "censored", "median", "q1", "q3", "min", "max", "mean",
        "stable_steps", "stable_median", "median_at_default_threshold", "final_mean_median",
        "q_star_runs" (runs ending in Q*'s greedy form)}]}``; steps in learning steps, means in
        the database's unit per step.
    """
    from qlab.offline.evaluation import CONVERGENCE_WINDOW, DEFAULT_THRESHOLD, evaluate
    from qlab.offline.learners import LearnerConfig, learn
    from qlab.seeding import spawn

    runs = QUICK_RUNS if quick else _count("runs", runs)
    steps = ALPHA_STEPS if steps is None else _count("steps", steps)
    eval_every = _count("eval_every", eval_every)
    seed = _count("seed", seed, 0)
    alphas = [float(a) for a in alphas]
    if not alphas:
        raise QlabError("alpha_study needs at least one learning rate")
    if not (np.isfinite(threshold) and threshold > 0):
        raise QlabError(f"threshold must be a positive number, got {threshold!r}")
    if policy not in ("random", "egreedy"):
        raise QlabError(f"policy must be 'random' or 'egreedy', got {policy!r}")
    db, mdp = _mdp(db_path)
    star_form, star_mean = _q_star_form(mdp, gamma)
    seeds = spawn(seed, runs)
    per_alpha = []
    for a in alphas:
        cfg = LearnerConfig(alpha=a, gamma=gamma, policy=policy, epsilon=epsilon)
        learned = learn(mdp, cfg, seeds, steps=steps, eval_every=eval_every)
        evals = [evaluate(mdp, r, threshold=threshold) for r in learned]
        conv = [e.converged_step for e in evals]
        lax = [evaluate(mdp, r, threshold=DEFAULT_THRESHOLD).converged_step for r in learned]
        steps_c = [steps if c is None else int(c) for c in conv]
        stable = [int(e.stable_step) for e in evals]
        per_alpha.append(
            {
                "alpha": a,
                "converged_steps": steps_c,
                "censored": sum(c is None for c in conv),
                **_stats(steps_c),
                "stable_steps": stable,
                "stable_median": float(np.median(stable)),
                "median_at_default_threshold": float(np.median([steps if c is None else c for c in lax])),
                "final_mean_median": float(np.median([e.final_mean for e in evals])),
                "q_star_runs": sum(e.final_form == star_form for e in evals),
            }
        )
    return {
        "database": _db_name(db, db_path),
        "robot": str(db.robot),
        "terrain": str(db.terrain),
        "alphas": alphas,
        "runs": runs,
        "seed": seed,
        "gamma": float(gamma),
        "policy": policy,
        "epsilon": float(epsilon),
        "steps": steps,
        "eval_every": eval_every,
        "threshold": float(threshold),
        "default_threshold": float(DEFAULT_THRESHOLD),
        "window": CONVERGENCE_WINDOW,
        "q_star": {"form": list(star_form), "mean": float(star_mean)},
        "unit": mdp.unit,
        "per_alpha": per_alpha,
    }


def plot_alpha_box(study: dict, ax) -> None:
    """[Lamp robot] Fig. 10: box plot of steps to converge per learning rate.

    Per alpha, two boxes: the perturbation criterion (blue) and the step from which the motion
    form stayed fixed (grey); every run is a dot. Medians are written over the boxes.

    Args:
        study: from :func:`alpha_study`.
        ax: matplotlib Axes.
    """
    rows = study["per_alpha"]
    pos = np.arange(len(rows), dtype=float)
    conv = [r["converged_steps"] for r in rows]
    stable = [r["stable_steps"] for r in rows]
    kw = {"widths": 0.32, "patch_artist": True, "showfliers": False, "medianprops": {"color": "black"}}
    b1 = ax.boxplot(conv, positions=pos - 0.19, **kw)
    b2 = ax.boxplot(stable, positions=pos + 0.19, **kw)
    for box in b1["boxes"]:
        box.set_facecolor("#a6c1e6")
    for box in b2["boxes"]:
        box.set_facecolor("#d9d9d9")
    rng = np.random.default_rng(0)  # jitter of the dots only
    for k in range(len(rows)):
        for vals, dx, color in ((conv[k], -0.19, "#2b5d9e"), (stable[k], 0.19, "#555555")):
            jit = rng.uniform(-0.07, 0.07, len(vals))
            ax.plot(pos[k] + dx + jit, vals, ".", color=color, ms=3, alpha=0.8)
        ax.text(pos[k] - 0.19, max(conv[k]), f"{rows[k]['median']:.0f}", ha="center", va="bottom", fontsize=7)
    ax.set_xticks(pos)
    ax.set_xticklabels([f"{r['alpha']:g}" for r in rows])
    ax.set_xlabel("learning rate alpha")
    ax.set_ylabel("learning steps")
    ax.set_ylim(0, max(max(max(c) for c in conv), max(max(s) for s in stable)) * 1.12)
    ax.legend(
        [b1["boxes"][0], b2["boxes"][0]],
        [f"converged (perturbation < {study['threshold']:g}, {study['window']} points)", "motion form fixed from"],
        fontsize=7,
        loc="upper right",
    )
    cens = sum(r["censored"] for r in rows)
    note = f"; {cens} runs censored at {study['steps']}" if cens else ""
    ax.set_title(
        f"{study['database']}: steps to converge, {study['runs']} runs per alpha "
        f"({study['policy']} policy, gamma {study['gamma']:g}){note}",
        fontsize=9,
    )
    ax.grid(axis="y", alpha=0.3)


# ----------------------------------------------------------------------------- learning curves


def learning_curves(
    db_path,
    runs: int = 3,
    seed: int = 0,
    *,
    steps: int | None = None,
    eval_every: int = 100,
    quick: bool = False,
) -> dict:
    """Travel per step of the greedy form during learning ([Hara] Fig. 6 / 14).

    The paper's parameters for the database's robot (the ``[learning]`` section of its stored description,
    random action policy); run i uses child i of ``seed``, as ``qlab learn`` does.

    Args:
        db_path: reward database path (or a loaded database).
        runs: number of runs ([Hara]: 3).
        seed: root seed.
        steps: learning steps per run (default: the paper's).
        eval_every: evaluation interval (learning steps).
        quick: 2 runs instead of ``runs``.

    Returns:
        ``{"database", "robot", "terrain", "unit", "alpha", "gamma", "steps" (evaluation
        steps), "runs": [{"run", "mean" (per point, unit per step), "final_form",
        "final_mean", "converged_step" (-1: never)}], "optimum": {"form", "mean"} (maximum
        mean cycle, Karp), "q_star": {"form", "mean"} (greedy form of Q* at gamma)}``.
    """
    from qlab.offline.session import LearningSession

    runs = QUICK_CURVE_RUNS if quick else _count("runs", runs)
    seed = _count("seed", seed, 0)
    eval_every = _count("eval_every", eval_every)
    db, mdp = _mdp(db_path)
    res = LearningSession(db, steps=steps, runs=runs, seed=seed, eval_every=eval_every).run()
    d = {"alpha": res.config.alpha, "gamma": res.config.gamma}
    evals, opt = res.evaluations, res.optimum
    star_form, star_mean = res.q_star_form, res.q_star_mean
    return {
        "database": _db_name(db, db_path),
        "robot": str(db.robot),
        "terrain": str(db.terrain),
        "unit": mdp.unit,
        "alpha": float(d["alpha"]),
        "gamma": float(d["gamma"]),
        "seed": seed,
        "steps": [int(s) for s in evals[0].steps],
        "runs": [
            {
                "run": i,
                "mean": [float(m) for m in e.mean],
                "final_form": list(e.final_form),
                "final_mean": e.final_mean,
                "converged_step": -1 if e.converged_step is None else int(e.converged_step),
            }
            for i, e in enumerate(evals)
        ],
        "optimum": {"form": list(opt.states), "mean": float(opt.mean)},
        "q_star": {"form": list(star_form), "mean": float(star_mean)},
    }


def plot_learning_curves(curves: dict, ax) -> None:
    """[Hara] Fig. 6 / 14: travel per step of the greedy form vs learning step.

    One line per run; dashed: the exact optimum (maximum mean cycle); dotted: the greedy form
    of Q* at the run's gamma (what Q-learning converges to), drawn only where it differs from the
    optimum (the optimum's label says so otherwise). The step axis ends where the last greedy
    form changed, with room after it.

    Args:
        curves: from :func:`learning_curves`.
        ax: matplotlib Axes.
    """
    steps = np.asarray(curves["steps"])
    colors = ("#4c72b0", "#c44e52", "#55a868", "#8172b2", "#937860", "#da8bc3")
    for k, r in enumerate(curves["runs"]):
        ax.plot(steps, r["mean"], lw=1.1, color=colors[k % len(colors)], label=f"run {r['run'] + 1}")
    unit = curves["unit"]
    opt, star = curves["optimum"], curves["q_star"]
    fmt = "-".join
    ax.axhline(
        opt["mean"],
        ls="--",
        color="black",
        lw=1,
        label=f"optimum {fmt(map(str, opt['form']))}: {opt['mean']:.2f} {unit}/step"
        + (" (also Q*'s greedy form)" if star["form"] == opt["form"] else ""),
    )
    if star["form"] != opt["form"]:
        ax.axhline(
            star["mean"],
            ls=":",
            color="grey",
            lw=1.2,
            label=f"Q* greedy (gamma {curves['gamma']:g}) {fmt(map(str, star['form']))}: {star['mean']:.2f}",
        )
    ax.set_xlabel("learning step")
    ax.set_ylabel(f"travel per step ({unit}/step)")
    # the axis ends where the last run's greedy form last changed (with room after it), not at the step budget
    last = 0
    for r in curves["runs"]:
        m = np.asarray(r["mean"])
        moved = np.nonzero(np.diff(m) != 0)[0]
        if moved.size:
            last = max(last, int(steps[moved[-1] + 1]))
    end = min(int(steps[-1]), max(1000, int(1.5 * last)))
    ax.set_xlim(0, end)
    if end < steps[-1]:  # said under the axis, where no legend or curve can hide it
        ax.set_xlabel(f"learning step (no greedy form changes after step {last:,} of {int(steps[-1]):,})")
    lo = min(min(r["mean"]) for r in curves["runs"])
    ax.set_ylim(min(lo, 0.0) - 0.5, opt["mean"] * 1.12)
    ax.legend(fontsize=9, loc="lower right")
    ax.set_title(
        f"{curves['database']}: greedy form during learning (alpha {curves['alpha']:g}, gamma {curves['gamma']:g})",
        fontsize=9,
    )
    ax.grid(alpha=0.3)
