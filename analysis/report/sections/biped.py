"""[Park 2004] section 3: the biped keeps its ZMP inside its feet under a push (Table 1).

The runs take minutes each, so the report reads the shipped results of a preset run (800
learning and 80 test trials per learner and seed; its fingerprint is checked, and the command
that rebuilds it is printed). The rules and their controls (learner labels swapped within each
seed; seeds resampled) are defined with the task's analysis and judged by the claims engine.
"""

from __future__ import annotations

import numpy as np
from qlab.analysis import balance as B
from qlab.analysis.report import SECTIONS, Context, Section
from qlab.analysis.report.claims import RULES
from qlab.paper import PARK


def _paired(ahead: float) -> dict:
    q = np.array([10.0, 20, 15, 25, 12, 18, 22, 16])
    return {"q": q, "two-mode": q + ahead, "test_trials": 80}


for _rule in B.RULES.values():
    RULES.add(_rule, section="biped", holds=lambda: _paired(10.0), fails=lambda: _paired(-10.0))


@SECTIONS.add("biped", order=65)
def build(ctx: Context) -> Section:
    """Success table beside Table 1, learning curves, a test trial as a GIF, the claims."""
    res = B.load_results()
    runs = res["runs"]
    s = Section("biped", f"The biped under a push: Q-learning and two-mode Q-learning ({PARK.tag} 3, Table 1)")
    s.claims = B.claims(runs, null=ctx.draws, bootstrap=ctx.draws, seed=ctx.seed)
    rows = []
    for row in B.success_table(runs):
        for key, label in (("successes", "successes"), ("longer_than_100", "trials longer than 100 ticks")):
            v = row[key]
            rows.append(
                [
                    row["name"],
                    label,
                    f"{v['mean']:.1f} +/- {v['std']:.1f}",
                    ", ".join(str(x) for x in v["per_run"]),
                    f"{row[f'paper_{key}']} of {row['paper_test_trials']}",
                ]
            )
    s.tables.append(
        (
            f"Of {runs[0]['test_ticks'].__len__()} test trials after 800 learning trials ({len(runs) // 2} seeds per "
            "learner, mean +/- standard deviation)",
            ["learner", "count", "ours", "per seed", f"{PARK.tag} Table 1"],
            rows,
        )
    )
    s.figures.append(
        (
            ctx.figure("biped_successes.png", B.plot_successes(runs)),
            "Successes and trials longer than 100 ticks out of 80 test trials, per seed, beside the paper's Table 1.",
        )
    )
    s.figures.append(
        (
            ctx.figure("biped_learning.png", B.plot_learning_curves(runs)),
            "Failures per block of 50 learning trials (mean over seeds, band: min-max).",
        )
    )
    trace = B.pick_trace(runs)
    if not ctx.quick and trace:
        B.write_trial_gif(trace, ctx.out / "biped_trial.gif")
        s.figures.append(
            (
                "biped_trial.gif",
                "A test trial of the learned table resisting a push: the robot in its frontal plane with the push, and "
                "the soles from above with the pads' forces, the support polygon and the ZMP.",
            )
        )
    sens = B.tau_sensitivity(runs, null=ctx.draws, bootstrap=ctx.draws, seed=ctx.seed)
    trows = []
    for row in sens:
        if "missing" in row:
            trows.append([f"{row['tau']:g}", "-", "not shipped; build with: " + row["missing"], "", "", ""])
            continue
        cells = []
        for key in ("biped.two_mode_more_successes", "biped.two_mode_more_longer_than_100"):
            c = row["claims"][key]
            lo, hi = c["ci95"] if c["ci95"] else (float("nan"), float("nan"))
            cells += [f"{c['estimate']:+.1f} [{lo:+.1f}, {hi:+.1f}]", c["verdict"]]
        default = " (declared default)" if row["tau"] == B.TAU_DEFAULT else ""
        trows.append([f"{row['tau']:g}{default}", str(row["seeds"]), *cells])
    s.tables.append(
        (
            f"Sensitivity to the Boltzmann temperature tau, which {PARK.tag} does not give: the grid "
            f"{', '.join(f'{t:g}' for t in B.TAU_GRID)} was declared before its runs, {B.TAU_SEEDS} paired seeds each "
            f"(seeds 0-{B.TAU_SEEDS - 1}; the default's row uses the same seeds of the preset). The verdicts above "
            "are those at the declared default on all its seeds; this table is what another reading of tau would "
            "have said.",
            [
                "tau",
                "seeds",
                "successes: two-mode - Q, 95 % interval",
                "verdict",
                "longer than 100 ticks: two-mode - Q, 95 % interval",
                "verdict",
            ],
            trows,
        )
    )
    s.text = (
        "The HSR-IV-like lower body (12 servos; the legs move in parallel and the hip roll mirrors the ankle roll, so "
        "the ankle roll is the one actuator) is pushed in its frontal plane by a force that decreases gradually; the "
        "ZMP comes from four force pads per sole as the paper's eq. (6). States, actions and rewards are the paper's "
        "section 3.2 (297 states, 3 actions). Results from the shipped preset run, rebuilt by: " + res["command"]
    )
    s.data = {
        "table": B.success_table(runs),
        "command": res["command"],
        "content_sha256": res["content_sha256"],
        "tau_sensitivity": sens,
    }
    return s
