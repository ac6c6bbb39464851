"""The lamp robot of [Lamp robot]: its learning curves, the learning-rate sweep, the GIF, its claims.

Compute functions return plain dicts (JSON-able); plot functions take those dicts and return a
matplotlib Figure (or draw on an ``ax``); claim functions take the dicts and return a verdict
dict with the keys of the report's claims table (section, claim, paper, ours, verdict, rule).

Typical use (wall times measured on the 2-core machine, shared; a database passed in saves
about 1-3 s per call)::

    db = qlab.tasks.lamp.backends.build_database(qlab.tasks.lamp.scenarios.database_configurations())
    fig_stage = learning_study(scenarios=300, db=db)      # Figs. 7-9 curves + goal rates, ~15 s
    learned = learning_study(scenarios=2000, db=db)       # policies for Figs. 4-5 and the GIF, ~20 s
    sweeps = {b: sweep_study(behaviour=b, seeds=20, db=db) for b in ("person", "light")}  # ~20 + ~35 s
    plot_learning(fig_stage); plot_sweep(sweeps["person"])  # Figures, ~2 s each
    lamp_gif(learned["q"], "lamp.gif")                    # the run under subsumption, ~4-7 s
    claims(fig_stage, sweeps, goal_study=learned)         # 10 verdict dicts, instant
    methods_study(scenarios=2000, db=db)                  # on-line vs database side by side, ~5 min

Drop the "q" entry (numpy arrays) of a study before writing it as JSON.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import numpy as np
from qlab.paper import LAMP, LAMP_PARAMS

__all__ = [
    "learning_study",
    "methods_study",
    "sweep_study",
    "lamp_gif",
    "plot_accumulated_q",
    "plot_reward",
    "plot_perturbation",
    "plot_learning",
    "plot_sweep",
    "claim_fastest_rate",
    "claim_reward_rises",
    "claim_perturbation_falls",
    "claim_q_stabilises",
    "claim_goal_postures",
    "claims",
]

TAG = LAMP.tag


# ---------------------------------------------------------------------- compute
def _database(seed: int):
    from qlab.tasks.lamp.backends import build_database
    from qlab.tasks.lamp.scenarios import database_configurations

    return build_database(database_configurations(), seed=seed)


def learning_study(
    *, method: str = "database", scenarios: int = int(LAMP_PARAMS["figure_scenarios"]), seed: int = 0, db=None
) -> dict:
    """Learn both behaviours by one method (Figs. 7-9 curves) and measure the greedy goal rates in the scene.

    Args:
        method: "database" or "online".
        scenarios: learning scenarios per behaviour.
        seed: root seed.
        db: a :class:`qlab.tasks.lamp.backends.LampDatabase` (default: built here).

    Returns:
        {"method", "scenarios", "database_s", "behaviours": {name: LearningResult.to_dict() plus
        "goal_rate" and "random_goal_rate" (fractions of 25 starts, in the scene)}, "q": {name: Q}}.
        ``q`` holds numpy arrays (drop it before writing JSON).
    """
    from qlab.tasks.lamp.study import learn_behaviours

    out = learn_behaviours(methods=(method,), scenarios=scenarios, seed=seed, db=db)
    return {
        "method": method,
        "scenarios": scenarios,
        "database_s": out["database_s"],
        "behaviours": {b: res[method] for b, res in out["behaviours"].items()},
        "q": {b: qs[method] for b, qs in out["q"].items()},
    }


def methods_study(*, scenarios: int = 2000, seed: int = 0, db=None) -> dict:
    """The two ways side by side: on-line in PyBullet and from the lamp's database, same seed.

    Returns :func:`qlab.tasks.lamp.study.learn_behaviours`'s dict for both methods (per
    behaviour: both runs with their goal rates in the scene, and "comparison").
    """
    from qlab.tasks.lamp.study import learn_behaviours

    return learn_behaviours(methods=("online", "database"), scenarios=scenarios, seed=seed, db=db)


def sweep_study(
    *, behaviour: str = "person", seeds: int = 20, max_scenarios: int = 1000, seed: int = 0, db=None
) -> dict:
    """Fig. 10: scenarios to converge per learning rate (0.25, 0.5, 0.75, 1.0), on the lamp's database.

    Returns :func:`qlab.tasks.lamp.learning.sweep`'s dict.
    """
    from qlab.tasks.lamp.learning import sweep

    db = db if db is not None else _database(seed)
    return sweep(db, behaviour, seeds=seeds, max_scenarios=max_scenarios, seed=seed)


def lamp_gif(q_tables: Mapping[str, np.ndarray], path: str | Path, *, seed: int = 0) -> dict:
    """Write the GIF of the learned behaviours under subsumption; return the run's ticks.

    Returns:
        {"gif": path, "ticks": [TickRecord dicts], "winners": {layer: ticks won}}.
    """
    from qlab.sim.replay import write_gif
    from qlab.tasks.lamp.demo import run_demo

    records, frames = run_demo(q_tables, seed=seed, render=True)
    write_gif(frames, path, fps=4)
    winners: dict[str, int] = {}
    for r in records:
        winners[r.winner] = winners.get(r.winner, 0) + 1
    return {"gif": str(path), "ticks": [r.to_dict() for r in records], "winners": winners}


# ---------------------------------------------------------------------- plots
def _new_ax(ax):
    if ax is not None:
        return ax.figure, ax
    from matplotlib.figure import Figure

    fig = Figure(figsize=(6.4, 3.8), layout="constrained")
    return fig, fig.add_subplot(1, 1, 1)


def _curves(results: Mapping[str, dict]) -> Mapping[str, dict]:
    return results["behaviours"] if "behaviours" in results else results


def plot_accumulated_q(results: Mapping, ax=None):
    """Fig. 7: the accumulated Q table after each scenario, per behaviour."""
    fig, ax = _new_ax(ax)
    for b, d in _curves(results).items():
        acc = np.asarray(d["accumulated"])
        ax.plot(np.arange(1, acc.size + 1), acc, label=b)
    ax.set_xlabel("learning scenario")
    ax.set_ylabel("accumulated Q table (sum of Q)")
    ax.set_title(f"Accumulated Q table (cf. {TAG} Fig. 7)")
    ax.legend()
    return fig


def plot_reward(results: Mapping, ax=None):
    """Fig. 8: the mean reward per tick per block of 10 scenarios, per behaviour."""
    fig, ax = _new_ax(ax)
    every = int(LAMP_PARAMS["reward_every"])
    for b, d in _curves(results).items():
        r = np.asarray(d["reward_per_10"])
        ax.plot(every * np.arange(1, r.size + 1), r, marker=".", label=b)
    ax.axhline(float(LAMP_PARAMS["reward_late"]), color="grey", lw=0.8, ls="--", label="paper: about 2.0")
    ax.set_xlabel("learning scenario")
    ax.set_ylabel("reward per tick (mean of 10 scenarios)")
    ax.set_title(f"Reward while learning (cf. {TAG} Fig. 8)")
    ax.legend()
    return fig


def plot_perturbation(results: Mapping, ax=None):
    """Fig. 9: the perturbation of the accumulated Q table, with the threshold and convergence."""
    fig, ax = _new_ax(ax)
    for b, d in _curves(results).items():
        p = np.asarray([np.nan if x is None else x for x in d["perturbation"]], dtype=np.float64)
        (line,) = ax.semilogy(np.arange(1, p.size + 1), p, lw=0.8, label=b)
        if d.get("converged"):
            ax.axvline(d["converged"], color=line.get_color(), ls=":", lw=1)
        thr = d["threshold"]
    ax.axhline(thr, color="grey", lw=0.8, ls="--", label=f"threshold {thr:g}")
    ax.set_ylim(bottom=thr / 100)
    ax.set_xlabel("learning scenario (dotted: converged)")
    ax.set_ylabel("|change of accumulated Q| per entry")
    ax.set_title(f"Perturbation (cf. {TAG} Fig. 9)")
    ax.legend()
    return fig


def plot_learning(results: Mapping):
    """Figs. 7-9 side by side in one Figure."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(15, 4.2), layout="constrained")
    axes = fig.subplots(1, 3)
    plot_accumulated_q(results, axes[0])
    plot_reward(results, axes[1])
    plot_perturbation(results, axes[2])
    return fig


def plot_sweep(sweep: Mapping, ax=None):
    """Fig. 10: box plots of scenarios to converge per learning rate (censored runs at the cap).

    Under each rate: the mean fraction of 25 starts from which the greedy policy at convergence
    ends in the goal posture. Where the sweep timed the goal-reaching criterion too, its boxes
    stand beside the paper's criterion's (hatched), one pair per rate.
    """
    fig, ax = _new_ax(ax)
    per = sweep["per_alpha"]
    cap = sweep["max_scenarios"]
    data = [[cap if c is None else c for c in p["scenarios"]] for p in per]
    pos = np.arange(1, len(per) + 1, dtype=float)
    goal = all("goal_reached" in p for p in per)
    width = 0.35 if goal else 0.5
    b1 = ax.boxplot(data, positions=pos - (0.2 if goal else 0.0), widths=width, patch_artist=True)
    for box in b1["boxes"]:
        box.set_facecolor("#cfe0f3")
    handles = [b1["boxes"][0]]
    names = ["Q table calm (the paper's criterion)"]
    if goal:
        g = [[cap if c is None else c for c in p["goal_reached"]] for p in per]
        b2 = ax.boxplot(g, positions=pos + 0.2, widths=width, patch_artist=True)
        for box in b2["boxes"]:
            box.set_facecolor("#f6d7b8")
            box.set_hatch("//")
        handles.append(b2["boxes"][0])
        names.append(f"goal from {sweep.get('goal_level', 0.8):.0%} of 25 starts")
        ax.legend(handles, names, fontsize=9, loc="upper right")
    labels = [f"{p['alpha']:g}" for p in per]
    if all("goal_rate_mean" in p for p in per):
        labels = [f"{lab}\ngoal {p['goal_rate_mean']:.0%}" for lab, p in zip(labels, per, strict=True)]
    ax.set_xticks(pos, labels)
    ax.set_xlabel("learning rate alpha (goal: greedy policy at convergence ends at the goal)")
    ax.set_ylabel(f"scenarios (runs not done by {cap} at {cap})")
    ax.set_title(f"{sweep['behaviour']}: {sweep['seeds']} seeds per rate (cf. {TAG} Fig. 10)")
    return fig


# ---------------------------------------------------------------------- claims
def _claim(section: str, claim: str, paper: str, ours: str, verdict: str, rule: str) -> dict:
    return {
        "section": f"{TAG} {section}",
        "claim": claim,
        "paper": paper,
        "ours": ours,
        "verdict": verdict,
        "rule": rule,
    }


def claim_fastest_rate(sweep: Mapping) -> dict:
    """Fig. 10: learning converges most rapidly at a learning rate of 0.5.

    Rule: reproduced if 0.5 has the lowest median scenarios to converge of the rates swept;
    partly if its median is within the interquartile range of the fastest rate's; else not
    reproduced.
    """
    per = {p["alpha"]: p for p in sweep["per_alpha"]}
    target = float(LAMP_PARAMS["fastest_learning_rate"])
    best = min(per, key=lambda a: per[a]["median"])
    ours = f"fastest median at alpha {best:g} ({per[best]['median']:.0f} scenarios); " + ", ".join(
        f"{a:g}: {p['median']:.0f}" for a, p in per.items()
    )
    if target not in per:
        verdict = "not reproduced"
    elif best == target:
        verdict = "reproduced"
    elif per[best]["q1"] <= per[target]["median"] <= per[best]["q3"]:
        verdict = "partly"
    else:
        verdict = "not reproduced"
    return _claim(
        "4, Fig. 10",
        "convergence is fastest at a learning rate of 0.5 (of 0.25, 0.5, 0.75, 1.0)",
        "alpha 0.5 fastest",
        ours,
        verdict,
        "reproduced if alpha 0.5 has the lowest median; partly if its median lies in the fastest rate's "
        "interquartile range",
    )


def _blocks(d: Mapping) -> np.ndarray:
    return np.asarray(d["reward_per_10"], dtype=np.float64)


def claim_reward_rises(d: Mapping) -> dict:
    """Fig. 8: the reward grows while learning and is about 2.0 in the latter half.

    Rule: the mean reward per tick of the latter half of the 10-scenario blocks exceeds the
    first fifth's by at least 0.5; reproduced if the latter half's mean is also within 25 % of
    2.0, partly if only the rise holds.
    """
    r = _blocks(d)
    if r.size < 4:
        return _claim("4, Fig. 8", "reward rises to about 2.0", "about 2.0", "too few scenarios", "not reproduced", "")
    first = float(r[: max(1, r.size // 5)].mean())
    late = float(r[r.size // 2 :].mean())
    target = float(LAMP_PARAMS["reward_late"])
    rises = late - first >= 0.5
    near = abs(late - target) <= 0.25 * target
    verdict = "reproduced" if (rises and near) else ("partly" if rises else "not reproduced")
    return _claim(
        "4, Fig. 8",
        f"the reward grows while learning and is about 2.0 in the latter half ({d['behaviour']})",
        "rises to about 2.0",
        f"{first:.2f} in the first fifth, {late:.2f} in the latter half (per tick)",
        verdict,
        "latter-half mean at least 0.5 above the first fifth's (rise); reproduced if also within 25 % of 2.0",
    )


def _pert(d: Mapping) -> np.ndarray:
    return np.asarray([np.nan if x is None else x for x in d["perturbation"]], dtype=np.float64)


def claim_perturbation_falls(d: Mapping) -> dict:
    """Fig. 9: the perturbation of the accumulated Q table is greatly reduced while learning.

    Rule: the median perturbation of the last third of the scenarios is at most a tenth of the
    first tenth's; reproduced if the run also converged (20 in a row under the threshold),
    partly if only the fall holds.
    """
    p = _pert(d)[1:]
    n = p.size
    if n < 30:
        return _claim("4, Fig. 9", "perturbation falls", "greatly reduced", "too few scenarios", "not reproduced", "")
    early = float(np.median(p[: n // 10]))
    late = float(np.median(p[-n // 3 :]))
    falls = late <= 0.1 * early
    conv = d.get("converged")
    verdict = "reproduced" if (falls and conv) else ("partly" if falls else "not reproduced")
    return _claim(
        "4, Fig. 9",
        f"the perturbation of the accumulated Q table is greatly reduced and converges ({d['behaviour']})",
        "greatly reduced, some fluctuation",
        f"median {early:.2g} in the first tenth, {late:.2g} in the last third; "
        + (f"converged at scenario {conv}" if conv else "not converged"),
        verdict,
        "last third's median at most 1/10 of the first tenth's; reproduced if the run also converged",
    )


def claim_q_stabilises(d: Mapping) -> dict:
    """Fig. 7: the increase of the accumulated Q table becomes gentle and stabilises.

    Rule: the mean absolute change per scenario of the accumulated Q table over the last third
    is at most a fifth of that over the first tenth (it stabilises); reproduced if the table also
    grew overall, partly if it stabilised while falling.
    """
    acc = np.asarray(d["accumulated"], dtype=np.float64)
    n = acc.size
    if n < 30:
        return _claim("4, Fig. 7", "accumulated Q stabilises", "gentle", "too few scenarios", "not reproduced", "")
    early = float(np.mean(np.abs(np.diff(acc[: max(2, n // 10)]))))
    late = float(np.mean(np.abs(np.diff(acc[-n // 3 :]))))
    stable = late <= 0.2 * early
    rises = acc[-1] > acc[0]
    verdict = "reproduced" if (stable and rises) else ("partly" if stable else "not reproduced")
    return _claim(
        "4, Fig. 7",
        f"the accumulated Q table's increase becomes gentle and stabilises ({d['behaviour']})",
        "increases, gentle, stabilised",
        f"{early:.2f} per scenario in the first tenth, {late:.2f} in the last third; "
        f"{'increases' if rises else 'decreases'} overall ({acc[0]:.0f} to {acc[-1]:.0f})",
        verdict,
        "mean |change| per scenario in the last third at most 1/5 of the first tenth's (stabilises); "
        "reproduced if the table also grew overall, partly if it stabilised while falling",
    )


def claim_goal_postures(d: Mapping) -> dict:
    """Figs. 4-5: the lamp faces the person / faces the desk with the light on, once learned.

    Rule: run greedily in the scene from 25 starts over the posture grid, the learned behaviour
    ends in its goal posture (and, for the light, with the light on) from at least 80 % of them
    and a random policy from at most 10 %; partly if the learned one reaches at least 50 %.
    """
    g, rnd = float(d["goal_rate"]), float(d["random_goal_rate"])
    verdict = "reproduced" if (g >= 0.8 and rnd <= 0.1) else ("partly" if g >= 0.5 and rnd <= 0.1 else "not reproduced")
    what = "faces the person" if d["behaviour"] == "person" else "faces the desk and lights it"
    return _claim(
        "3-1, Figs. 4-5",
        f"after learning the lamp {what}",
        "shown in simulation",
        f"greedy ends at the goal from {g:.0%} of 25 starts, random actions from {rnd:.0%}",
        verdict,
        "greedy >= 80 % and random <= 10 % of 25 starts in the scene; partly if greedy >= 50 %",
    )


def claims(
    study: Mapping, sweeps: Mapping[str, Mapping] | None = None, goal_study: Mapping | None = None
) -> list[dict]:
    """Every lamp claim.

    Args:
        study: a :func:`learning_study` dict at the paper's figure stage (300 scenarios): Figs. 7-9.
        sweeps: {behaviour: :func:`sweep_study` dict}: Fig. 10.
        goal_study: a :func:`learning_study` dict whose goal rates judge Figs. 4-5 (e.g. 2000
            scenarios; default: ``study``).
    """
    out = []
    goals = _curves(goal_study if goal_study is not None else study)
    for b, d in _curves(study).items():
        out += [
            claim_goal_postures(goals[b]),
            claim_q_stabilises(d),
            claim_reward_rises(d),
            claim_perturbation_falls(d),
        ]
    for s in (sweeps or {}).values():
        out.append(claim_fastest_rate(s))
    return out
