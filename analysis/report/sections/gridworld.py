"""[Park 2004] section 2.2, Fig. 3: two-mode Q-learning against Q-learning on the grid world.

Rule ``two_mode_better``: at 300, 1000 and 3000 trials, on every layout, two-mode's mean
convergence ratio exceeds Q-learning's by more than two standard errors (the library's one
"which learner is better" rule). The paper's layout figure is lost, so three layouts of its
kind are judged. Null model: the learner labels shuffled among the iterations of each (layout,
trial count), so both arms come from one distribution; bootstrap: iterations resampled.

The comparison at equal update counts (Q-learning given as many updates as two-mode made) is
shown beside it; the paper does not make that comparison.
"""

from __future__ import annotations

import numpy as np
from qlab.analysis.report import SECTIONS, Context, Section
from qlab.analysis.report.claims import RULES, Outcome, Rule, judge, rng_stream
from qlab.offline.gridworld import better_learner
from qlab.paper import PARK

TRIALS = (300, 1000, 3000)


def _verdicts(ev) -> dict:
    """(layout, trials) -> better_learner(...) from {(layout, trials): (q_ratios, two_mode_ratios)}."""
    return {k: better_learner(q, tm)["better"] for k, (q, tm) in ev.items()}


def _t_better(ev) -> Outcome:
    v = _verdicts(ev)
    wins = sum(b == "two-mode" for b in v.values())
    return Outcome(wins == len(v), f"two-mode better in {wins} of {len(v)} (layout, trial count) cases")


RULE = Rule(
    "gridworld.two_mode_better",
    f"{PARK.tag} 2.2",
    "two-mode Q-learning converges better than Q-learning",
    "better at 300, 1000 and 3000 trials (Fig. 3, 20 iterations)",
    "holds if, at every trial count on every one of 3 layouts, two-mode's mean convergence ratio Q / Q* exceeds "
    "Q-learning's by more than 2 standard errors",
    _t_better,
    "learner labels shuffled among the iterations of each layout and trial count",
)


def _case(ahead: float) -> dict:
    """Grid-world evidence: two-mode's ratios ``ahead`` above Q-learning's in every cell (spread 0.02)."""
    q = 0.5 + 0.02 * np.linspace(-1, 1, 20)
    return {(layout, n): (q, q + ahead) for layout in range(3) for n in TRIALS}


RULES.add(RULE, section="gridworld", holds=lambda: _case(0.1), fails=lambda: _case(0.0))


def _shuffled(ev, rng) -> dict:
    out = {}
    for k, (q, tm) in ev.items():
        pool = np.concatenate([q, tm])
        rng.shuffle(pool)
        out[k] = (pool[: len(q)], pool[len(q) :])
    return out


def _resampled(ev, rng) -> dict:
    return {k: (rng.choice(q, len(q)), rng.choice(tm, len(tm))) for k, (q, tm) in ev.items()}


def plot_comparison(st: dict):
    """Grouped bars: per layout and trial count, Q-learning, two-mode and Q at equal updates."""
    from qlab.analysis.style import new_figure

    layouts = list(st["layouts"])
    fig, axes = new_figure(4.0 * len(layouts), 3.8, ncols=len(layouts), sharey=True)
    axes = np.atleast_1d(axes)
    for ax, lay in zip(axes, layouts, strict=True):
        r = st["layouts"][lay]
        x = np.arange(len(r["trials"]))
        bars = [("q", "Q-learning", "#4c72b0", None), ("two_mode", "two-mode", "#c44e52", None)]
        if "q_equal_updates" in r:
            bars.append(("q_equal_updates", "Q, equal updates", "white", "#4c72b0"))
        w = 0.8 / len(bars)
        for k, (key, label, color, edge) in enumerate(bars):
            ax.bar(
                x + (k - (len(bars) - 1) / 2) * w,
                r[key]["mean"],
                w,
                yerr=r[key]["std"],
                color=color,
                edgecolor=edge or color,
                label=label,
                capsize=2,
            )
        ax.set_xticks(x, [str(t) for t in r["trials"]])
        ax.set_xlabel("trials")
        ax.set_title(f"layout {lay}", fontsize=10)
        ax.grid(axis="y", alpha=0.3)
    axes[0].set_ylabel("convergence ratio Q / Q*")
    axes[0].legend(fontsize=8)
    return fig


@SECTIONS.add("gridworld", order=60)
def build(ctx: Context) -> Section:
    """Run the comparison on three layouts and judge the paper's claim."""
    from qlab.offline.gridworld import study

    iterations = 10 if ctx.quick else 20
    st = study(TRIALS, iterations, seed=ctx.seed)
    ev = {
        (lay, t): (np.asarray(r["q"]["ratios"][i]), np.asarray(r["two_mode"]["ratios"][i]))
        for lay, r in st["layouts"].items()
        for i, t in enumerate(r["trials"])
    }
    rn, rb = rng_stream(ctx.seed, RULE.key + ":null"), rng_stream(ctx.seed, RULE.key + ":boot")
    claim = judge(
        RULE,
        ev,
        null=[_shuffled(ev, rn) for _ in range(ctx.draws)],
        bootstrap=[_resampled(ev, rb) for _ in range(ctx.draws)],
    )
    s = Section("gridworld", f"Two-mode Q-learning on the grid world ({PARK.tag} 2.2, Fig. 3)")
    s.claims = [claim]
    rows = []
    for lay, r in st["layouts"].items():
        for i, t in enumerate(r["trials"]):
            pt = r["per_trial"][i]
            pu = r.get("per_update", [None] * len(r["trials"]))[i]
            rows.append(
                [
                    lay,
                    str(t),
                    f"{r['q']['mean'][i]:.4f} +/- {r['q']['std'][i]:.4f}",
                    f"{r['two_mode']['mean'][i]:.4f} +/- {r['two_mode']['std'][i]:.4f}",
                    f"{100 * pt['relative']:+.1f} % ({pt['z']:+.1f} SE): {pt['better']}",
                    "-" if pu is None else f"{100 * pu['relative']:+.1f} % ({pu['z']:+.1f} SE): {pu['better']}",
                    f"{np.mean(r['two_mode']['trial_length'][i]) / max(np.mean(r['q']['trial_length'][i]), 1e-9):.2f}",
                ]
            )
    s.tables.append(
        (
            f"Convergence ratio Q / Q* (mean +/- std over {iterations} iterations)",
            [
                "layout",
                "trials",
                "Q-learning",
                "two-mode",
                "two-mode - Q per trial",
                "two-mode - Q at equal updates",
                "trial length two-mode / Q",
            ],
            rows,
        )
    )
    fig = plot_comparison(st)
    s.figures.append(
        (
            ctx.figure("gridworld_ratios.png", fig),
            f"Convergence ratio Q / Q* after 300, 1000 and 3000 trials, mean and standard deviation over {iterations} "
            "iterations, per layout; open bars: Q-learning given as many updates as two-mode made.",
        )
    )
    cut = sum(sum(r[k]["cut"][i] for k in ("q", "two_mode")) for r in st["layouts"].values() for i in range(3))
    s.text = (
        "Both learners select by Boltzmann on 17 x 17 grids with 4 start corners and 16 fail cells, on three layouts "
        "of that kind (the paper's figure of its layout is lost). Two-mode avoids fail states, so its trials are "
        "longer and it makes more updates per trial; the column 'at equal updates' gives Q-learning exactly as many "
        f"updates as two-mode made. Trials cut by the 1,000,000-step safeguard: {cut}."
    )
    s.data = {"study": st, "iterations": iterations}
    return s
