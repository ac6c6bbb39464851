"""[Lamp robot]: behaviours learned by Q-learning, coordinated by subsumption; the learning-rate sweep.

Rules:

- ``fastest_0.5`` (per behaviour, Fig. 10): alpha 0.5 has the lowest median number of scenarios
  to converge of 0.25, 0.5, 0.75 and 1.0, at least 10 % below every other rate's median. Null
  model: the learning-rate labels shuffled among the runs (every rate equally fast); bootstrap:
  the seeds resampled.
- ``fastest_goal_0.5`` (per behaviour, Fig. 10 read by a goal-reaching criterion, beside the
  paper's): alpha 0.5 has the lowest median number of scenarios until the greedy policy ends at
  the goal from 80 % of 25 starts (checked every 20 scenarios), at least 10 % below every other
  rate's; the same null model and bootstrap. Under the paper's criterion (the Q table stops
  changing) a small learning rate can "converge" before anything is learned; this one cannot.
- ``goal`` (per behaviour, Figs. 4-5): run greedily in the scene from 25 starts, the learned
  behaviour ends in its goal posture (light on, for the light) from at least 80 % of them. Null
  model: policies reaching the goal as often as random actions did (binomial over the 25 starts).
- ``reward_rises`` (per behaviour, Fig. 8): the mean reward per tick of the latter half of the
  10-scenario blocks exceeds the first fifth's by at least 0.5. Null model: the blocks in random
  order (a curve without a trend).
"""

from __future__ import annotations

import numpy as np
from qlab.analysis.report import SECTIONS, Context, Section
from qlab.analysis.report.claims import RULES, Outcome, Rule, judge, kendall_trend, not_run, rng_stream
from qlab.paper import LAMP, LAMP_PARAMS

BEHAVIOURS = ("person", "light")
TARGET = float(LAMP_PARAMS["fastest_learning_rate"])


def _medians(ev: dict) -> dict[float, float]:
    cap = ev["cap"]
    return {a: float(np.median([cap if c is None else c for c in runs])) for a, runs in ev["runs"].items()}


def _t_fastest(ev: dict) -> Outcome:
    med = _medians(ev)
    best = min(med, key=med.get)
    others = [m for a, m in med.items() if a != TARGET]
    holds = TARGET in med and best == TARGET and all(med[TARGET] <= 0.9 * m for m in others)
    txt = f"fastest median at alpha {best:g}; " + ", ".join(f"{a:g}: {m:.0f}" for a, m in med.items())
    return Outcome(holds, txt + " scenarios")


def _why_fastest_goal(ev: dict) -> str:
    med = _medians(ev)
    best = min(med, key=med.get)
    return (
        f"the goal criterion is met fastest at alpha {best:g} (median {med[best]:.0f} scenarios); alpha "
        f"{TARGET:g} needs {med.get(TARGET, float('nan')):.0f}"
    )


def _t_goal(rate: float) -> Outcome:
    return Outcome(rate >= 0.8, f"goal reached from {rate:.0%} of 25 starts", rate, partly=rate >= 0.5)


TREND_P = 0.01  # the rank trend test's one-sided level


def _t_rises(blocks) -> Outcome:
    r = np.asarray(blocks, dtype=np.float64)
    first, late = float(r[: max(1, r.size // 5)].mean()), float(r[r.size // 2 :].mean())
    tau, p = kendall_trend(r)
    return Outcome(
        p <= TREND_P,
        f"Kendall's tau {tau:+.2f} over {r.size} blocks (one-sided p {p:.2g}); {first:.2f} in the first fifth, "
        f"{late:.2f} in the latter half (per tick)",
        tau,
    )


def _why_fastest(ev: dict) -> str:
    med = _medians(ev)
    best = min(med, key=med.get)
    return (
        f"the fastest median is alpha {best:g} ({med[best]:.0f} scenarios); alpha {TARGET:g} needs "
        f"{med.get(TARGET, float('nan')):.0f}"
    )


def _why_goal(rate) -> str:
    return f"the greedy policy reaches the goal from {float(rate):.0%} of the 25 starts"


def _why_rises(blocks) -> str:
    tau, p = kendall_trend(np.asarray(blocks, dtype=np.float64))
    return f"the blocks' reward has Kendall's tau {tau:+.2f} against time (one-sided p {p:.2g})"


def _rules(b: str) -> dict[str, Rule]:
    what = "faces the person" if b == "person" else "faces the desk and lights it"
    return {
        "fastest": Rule(
            f"lamp.fastest_0.5.{b}",
            f"{LAMP.tag} 4, Fig. 10",
            f"convergence is fastest at a learning rate of 0.5 ({b} behaviour)",
            "alpha 0.5 fastest of 0.25, 0.5, 0.75, 1.0",
            "holds if alpha 0.5 has the lowest median scenarios to converge (perturbation of the accumulated Q "
            "table under the threshold 20 scenarios in a row), at least 10 % below every other rate's",
            _t_fastest,
            "learning-rate labels shuffled among the runs",
            why=_why_fastest,
        ),
        "fastest_goal": Rule(
            f"lamp.fastest_goal_0.5.{b}",
            f"{LAMP.tag} 4, Fig. 10",
            f"learning is fastest at a learning rate of 0.5, by a goal-reaching criterion ({b} behaviour)",
            "alpha 0.5 fastest of 0.25, 0.5, 0.75, 1.0",
            "holds if alpha 0.5 has the lowest median scenarios until the greedy policy ends at the goal from 80 % of "
            "25 starts (checked every 20 scenarios), at least 10 % below every other rate's",
            _t_fastest,
            "learning-rate labels shuffled among the runs",
            why=_why_fastest_goal,
        ),
        "goal": Rule(
            f"lamp.goal.{b}",
            f"{LAMP.tag} 3-1, Figs. 4-5",
            f"after learning, the lamp {what}",
            "shown in simulation",
            "holds if, run greedily in the scene from 25 starts over the posture grid, the behaviour ends in its goal "
            "posture from at least 80 % of them, partly from 50 %",
            lambda rate: _t_goal(float(rate)),
            "policies reaching the goal as often as random actions did (binomial over the 25 starts)",
            why=_why_goal,
        ),
        "rises": Rule(
            f"lamp.reward_rises.{b}",
            f"{LAMP.tag} 4, Fig. 8",
            f"the reward grows while learning ({b} behaviour)",
            "rises to about 2.0",
            "holds if the reward per tick of the 10-scenario blocks rises by a rank trend test (Mann-Kendall, "
            "one-sided p <= 0.01)",
            _t_rises,
            "the 10-scenario blocks in random order",
            why=_why_rises,
        ),
    }


def _sweep_case(fastest: float) -> dict:
    speeds = {0.25: 50, 0.5: 50, 0.75: 40, 1.0: 60} | {fastest: 10}
    return {"cap": 100, "runs": {a: [m] * 5 for a, m in speeds.items()}}


for _b in BEHAVIOURS:
    _r = _rules(_b)
    RULES.add(_r["fastest"], section="lamp", holds=lambda: _sweep_case(0.5), fails=lambda: _sweep_case(0.75))
    RULES.add(_r["fastest_goal"], section="lamp", holds=lambda: _sweep_case(0.5), fails=lambda: _sweep_case(0.75))
    RULES.add(_r["goal"], section="lamp", holds=lambda: 0.9, fails=lambda: 0.1)
    RULES.add(_r["rises"], section="lamp", holds=lambda: np.linspace(0.0, 2.0, 20), fails=lambda: np.ones(20))


def _sweep_evidence(sweep: dict, key: str = "scenarios") -> dict:
    """The runs' scenarios to convergence (``key`` "scenarios") or to the goal criterion ("goal_reached")."""
    return {"cap": sweep["max_scenarios"], "runs": {p["alpha"]: list(p[key]) for p in sweep["per_alpha"]}}


def _shuffled(ev: dict, rng) -> dict:
    alphas = list(ev["runs"])
    pool = [c for a in alphas for c in ev["runs"][a]]
    order = rng.permutation(len(pool))
    n = len(ev["runs"][alphas[0]])
    return {"cap": ev["cap"], "runs": {a: [pool[j] for j in order[k * n : (k + 1) * n]] for k, a in enumerate(alphas)}}


def _resampled(ev: dict, rng) -> dict:
    n = len(next(iter(ev["runs"].values())))
    pick = rng.integers(0, n, size=n)
    return {"cap": ev["cap"], "runs": {a: [runs[j] for j in pick] for a, runs in ev["runs"].items()}}


def _median_reached(reached: list, cap: int) -> str:
    vals = [cap if r is None else r for r in reached]
    return f"{np.median(vals):.0f} ({sum(r is None for r in reached)})"


@SECTIONS.add("lamp", order=70)
def build(ctx: Context) -> Section:
    """Learn both behaviours (Figs. 7-9), sweep the learning rate (Fig. 10), judge the claims."""
    from qlab.analysis import lamp as L
    from qlab.tasks.lamp.backends import build_database
    from qlab.tasks.lamp.scenarios import database_configurations

    db = build_database(database_configurations(), seed=ctx.seed)
    figure_stage = L.learning_study(scenarios=int(LAMP_PARAMS["figure_scenarios"]), seed=ctx.seed, db=db)
    learned = L.learning_study(scenarios=500 if ctx.quick else 2000, seed=ctx.seed, db=db)
    seeds = 6 if ctx.quick else 20
    sweeps = {b: L.sweep_study(behaviour=b, seeds=seeds, seed=ctx.seed, db=db) for b in BEHAVIOURS}
    s = Section("lamp", f"The lamp robot: behaviours, subsumption and the learning rate ({LAMP.tag})")
    for b in BEHAVIOURS:
        rules = _rules(b)
        ev = _sweep_evidence(sweeps[b])
        rn, rb = rng_stream(ctx.seed, f"lamp:{b}:null"), rng_stream(ctx.seed, f"lamp:{b}:boot")
        s.claims.append(
            judge(
                rules["fastest"],
                ev,
                null=[_shuffled(ev, rn) for _ in range(ctx.draws)],
                bootstrap=[_resampled(ev, rb) for _ in range(ctx.draws)],
            )
        )
        eg = _sweep_evidence(sweeps[b], "goal_reached")
        rn, rb = rng_stream(ctx.seed, f"lamp:{b}:goal-null"), rng_stream(ctx.seed, f"lamp:{b}:goal-boot")
        s.claims.append(
            judge(
                rules["fastest_goal"],
                eg,
                null=[_shuffled(eg, rn) for _ in range(ctx.draws)],
                bootstrap=[_resampled(eg, rb) for _ in range(ctx.draws)],
            )
        )
        d = learned["behaviours"][b]
        rg = rng_stream(ctx.seed, f"lamp:{b}:goal")
        random_rate = float(d["random_goal_rate"])
        # null: a policy that reaches the goal as often as random actions did, from the same 25 starts
        null = [rg.binomial(25, random_rate) / 25 for _ in range(ctx.draws)]
        if ctx.quick:  # 500 of the full report's 2000 learning scenarios: short of what the behaviour needs
            s.claims.append(
                not_run(
                    rules["goal"],
                    f"quick mode learns for 500 scenarios, the full report for 2000; after 500 the policy reaches the "
                    f"goal from {d['goal_rate']:.0%} of the 25 starts",
                )
            )
        else:
            s.claims.append(judge(rules["goal"], d["goal_rate"], null=null))
        blocks = np.asarray(figure_stage["behaviours"][b]["reward_per_10"], dtype=np.float64)
        rr = rng_stream(ctx.seed, f"lamp:{b}:rises")
        s.claims.append(judge(rules["rises"], blocks, null=[rr.permutation(blocks) for _ in range(ctx.draws)]))
    fig = L.plot_learning(figure_stage)
    s.figures.append(
        (
            ctx.figure("lamp_learning.png", fig),
            f"Accumulated Q table, reward per 10 scenarios and perturbation during {LAMP_PARAMS['figure_scenarios']} "
            "learning scenarios of each behaviour (Figs. 7-9), learned from the lamp's reward database.",
        )
    )
    for b in BEHAVIOURS:
        fig = L.plot_sweep(sweeps[b])
        s.figures.append(
            (
                ctx.figure(f"lamp_sweep_{b}.png", fig),
                f"Scenarios to converge per learning rate, {seeds} seeds each ({b} behaviour; Fig. 10).",
            )
        )
    if not ctx.quick:
        gif = L.lamp_gif(learned["q"], ctx.out / "lamp_subsumption.gif", seed=ctx.seed)
        s.figures.append(
            (
                "lamp_subsumption.gif",
                "The learned behaviours under subsumption in the scene: a person walks in and the lamp turns; an "
                "object is set down and the light comes on (the winning layer is shown per tick).",
            )
        )
        s.data["subsumption_winners"] = gif["winners"]
    rows = []
    for b in BEHAVIOURS:
        for p in sweeps[b]["per_alpha"]:
            rows.append(
                [
                    b,
                    f"{p['alpha']:g}",
                    f"{p['median']:.0f}",
                    f"{p['q1']:.0f}-{p['q3']:.0f}",
                    str(p["censored"]),
                    f"{100 * p['goal_rate_mean']:.0f} %",
                    _median_reached(p["goal_reached"], sweeps[b]["max_scenarios"]),
                ]
            )
    s.tables.append(
        (
            f"Scenarios to converge per learning rate ({seeds} seeds, threshold "
            f"{sweeps['person']['threshold']:g} per Q entry, 20 in a row)",
            [
                "behaviour",
                "alpha",
                "median",
                "interquartile range",
                "runs not converged",
                "goal reached at convergence",
                "scenarios to the goal criterion: median (not met)",
            ],
            rows,
        )
    )
    s.text = (
        "The lamp's two learned behaviours each have their own Q table (1000 states: shoulder, head and distance in "
        "10 bins each; actions servo up or down and light on or off; alpha 0.5, gamma 0.5, epsilon 0.1), learned "
        "off-line from the lamp's reward database of every (posture, action) outcome in the scene. The sweep is the "
        "paper's experiment on the paper's robot; the convergence criterion is the one the off-line learners use. "
        "Beside it, the same runs are timed by a goal-reaching criterion (the greedy policy ends at the goal from "
        "80 % of 25 starts, checked every 20 scenarios; a run goes on after convergence until it is met or 1000 "
        "scenarios): a calm Q table is not yet a good policy, and a small learning rate calms early."
    )
    s.data.update(
        {
            "sweeps": sweeps,
            "figure_stage": {k: v for k, v in figure_stage.items() if k != "q"},
            "learned": {k: v for k, v in learned.items() if k != "q"},
        }
    )
    return s
