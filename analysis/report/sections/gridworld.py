"""[Park 2004] section 2.2, Fig. 3: two-mode Q-learning against Q-learning on the grid world.

Rules ``two_mode_better`` (per trial) and ``two_mode_better_per_update``: one pooled, paired
test over the 3 layouts and the 3 trial counts (300, 1000, 3000). Iteration i of both learners
is seeded alike in every cell, so for each iteration the relative paired difference
(two-mode - Q) / mean Q is averaged over the 9 cells, and the iterations' averages, independent,
give a t-interval. The rule holds if its 95 % interval lies above 0. Per update, Q-learning is
given as many updates as two-mode made in the same iteration (the paper compares per trial). The
paper's layout figure is lost, so three layouts of its kind are judged. Null model: the two
learners' results swapped at random within each pair; bootstrap: iterations resampled (in every
cell alike).
"""

from __future__ import annotations

import numpy as np
from qlab.analysis.report import SECTIONS, Context, Section
from qlab.analysis.report.claims import RULES, Effect, Outcome, Rule, judge, rng_stream
from qlab.offline.gridworld import better_learner
from qlab.paper import PARK

TRIALS = (300, 1000, 3000)
ARMS = {"trial": 0, "update": 2}  # which Q-learning arm of a cell's (q, two-mode, q at equal updates)


def pooled_effect(ev, against: str = "trial") -> Effect:
    """The pooled paired effect in %: per iteration, 100 (two-mode - Q) / mean Q over the cells, as a t-interval."""
    k = ARMS[against]
    cells = [v for v in ev.values() if v[k] is not None]
    if not cells:
        return Effect(float("nan"), (float("-inf"), float("inf")), 0)
    per_iter = 100 * np.mean([(np.asarray(v[1]) - np.asarray(v[k])) / np.mean(v[k]) for v in cells], axis=0)
    return Effect.of_mean(per_iter)


def _test(against: str):
    def test(ev) -> Outcome:
        eff = pooled_effect(ev, against)
        lo, hi = eff.ci95
        k = ARMS[against]
        wins = sum(better_learner(v[k], v[1])["better"] == "two-mode" for v in ev.values() if v[k] is not None)
        return Outcome(
            bool(lo > 0),
            f"two-mode - Q: {eff.estimate:+.2f} % (95 % interval [{lo:+.2f}, {hi:+.2f}] %) pooled "
            f"over {len(ev)} (layout, trial count) cells and {eff.n} paired iterations; two-mode ahead by more than "
            f"2 SE in {wins} of {len(ev)} cells",
            eff.estimate,
            effect=eff,
        )

    return test


def _why(against: str):
    def why(ev) -> str:
        eff = pooled_effect(ev, against)
        lo, hi = eff.ci95
        return (
            f"pooled over the cells, two-mode - Q is {eff.estimate:+.2f} % (95 % interval "
            f"[{lo:+.2f}, {hi:+.2f}] %) over {eff.n} paired iterations"
        )

    return why


RULE = Rule(
    "gridworld.two_mode_better",
    f"{PARK.tag} 2.2",
    "two-mode Q-learning converges better than Q-learning",
    "better at 300, 1000 and 3000 trials (Fig. 3, 20 iterations)",
    "holds if the pooled paired difference of the convergence ratio Q / Q* (two-mode - Q-learning, relative to "
    "Q-learning's mean, averaged over 3 layouts x 3 trial counts per iteration) has a 95 % t-interval above 0",
    _test("trial"),
    "the two learners' results swapped at random within each paired iteration",
    why=_why("trial"),
)
RULE_UPDATES = Rule(
    "gridworld.two_mode_better_per_update",
    f"{PARK.tag} 2.2",
    "two-mode Q-learning converges better than Q-learning, per update",
    "not compared in the paper (it compares per trial)",
    "holds if the same pooled paired difference, with Q-learning given as many updates as two-mode made in the "
    "same iteration, has a 95 % t-interval above 0",
    _test("update"),
    "the two learners' results swapped at random within each paired iteration",
    why=_why("update"),
)


def _case(ahead: float, n: int = 20, seed: int = 0) -> dict:
    """Grid-world evidence: two-mode's ratios ``ahead`` (relative) above Q-learning's, iteration noise 1 %."""
    rng = np.random.default_rng(seed)
    out = {}
    for layout in range(3):
        for t in TRIALS:
            q = 0.9 + 0.009 * rng.standard_normal(n)
            out[(layout, t)] = (q, q * (1 + ahead) + 0.009 * rng.standard_normal(n), q)
    return out


for _rule in (RULE, RULE_UPDATES):
    RULES.add(_rule, section="gridworld", holds=lambda: _case(0.05), fails=lambda: _case(0.0))


def _shuffled(ev, rng, against: str = "trial") -> dict:
    """Null: within each paired iteration two-mode's and the compared Q-learning arm's results swapped (p = 1/2)."""
    k = ARMS[against]
    out = {}
    for key, cell in ev.items():
        cell = [None if v is None else np.asarray(v) for v in cell]
        if cell[k] is not None:
            swap = rng.random(cell[1].size) < 0.5
            cell[k], cell[1] = np.where(swap, cell[1], cell[k]), np.where(swap, cell[k], cell[1])
        out[key] = tuple(cell)
    return out


def _resampled(ev, rng) -> dict:
    """Bootstrap: the iterations resampled with replacement, the same ones in every cell (they share seeds)."""
    n = len(next(iter(ev.values()))[1])
    pick = rng.integers(0, n, n)
    return {
        key: (np.asarray(q)[pick], np.asarray(tm)[pick], None if qu is None else np.asarray(qu)[pick])
        for key, (q, tm, qu) in ev.items()
    }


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
    axes[0].legend(fontsize=9)
    return fig


@SECTIONS.add("gridworld", order=60)
def build(ctx: Context) -> Section:
    """Run the comparison on three layouts and judge the paper's claim."""
    from qlab.offline.gridworld import study

    iterations = 10 if ctx.quick else 20
    st = study(TRIALS, iterations, seed=ctx.seed)
    ev = {
        (lay, t): (
            np.asarray(r["q"]["ratios"][i]),
            np.asarray(r["two_mode"]["ratios"][i]),
            np.asarray(r["q_equal_updates"]["ratios"][i]) if "q_equal_updates" in r else None,
        )
        for lay, r in st["layouts"].items()
        for i, t in enumerate(r["trials"])
    }
    s = Section("gridworld", f"Two-mode Q-learning on the grid world ({PARK.tag} 2.2, Fig. 3)")
    for rule, against in ((RULE, "trial"), (RULE_UPDATES, "update")):
        rn, rb = rng_stream(ctx.seed, rule.key + ":null"), rng_stream(ctx.seed, rule.key + ":boot")
        s.claims.append(
            judge(
                rule,
                ev,
                null=[_shuffled(ev, rn, against) for _ in range(ctx.draws)],
                bootstrap=[_resampled(ev, rb) for _ in range(ctx.draws)],
            )
        )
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
