"""[Hara] 4.1-4.2: the caterpillar learns to advance on flat carpet; motion forms during learning.

Rules (each a function evidence -> Outcome, unit-tested with a passing and a failing case):

- ``type_d_best``: Karp's best cycle on the flat database is Type D (2, 14, 20), any rotation;
- ``learns_type_d``: every learning run ends in Type D;
- ``mm_per_step``: the learned form's travel per step is within 25 % of 4.3 mm (partly 50 %);
- ``little_change``: the form at step 800 is the form at step 4800 in every run;
- ``several_early``: every run shows at least 3 distinct forms before step 800;
- ``effective_action``: the learned form's largest-travel step is the push 14 -> 20 or 14 -> 21.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
from qlab.analysis.report import SECTIONS, Context, Section
from qlab.analysis.report.claims import RULES as REGISTRY
from qlab.analysis.report.claims import Outcome, Rule, graded, rng_stream
from qlab.analysis.report.evidence import (
    Learned,
    best_cycle,
    bootstrap,
    canon,
    case_table,
    cycle_mean,
    learn_forms,
    permuted,
)
from qlab.offline.evaluation import format_form as fmt
from qlab.paper import HARA, HARA_RESULTS
from qlab.robots import load_robot

TYPE_D = canon(HARA_RESULTS["type_d_form"])
_STEPS = load_robot("caterpillar").learning.steps  # the shipped caterpillar's [learning] section
PUSH = ((14, 20), (14, 21))
EARLY, LATE = 800, 4800
NULL_PERMUTED = "rewards permuted among the 625 transitions (each transition keeps its dx, dy, dyaw)"


def _t_type_d_best(t) -> Outcome:
    form, mean = best_cycle(t, "dx")
    return Outcome(form == TYPE_D, f"best cycle {fmt(form)} ({mean:.2f} mm/step)")


def _t_learns_type_d(ev: Learned) -> Outcome:
    n = sum(f == TYPE_D for f in ev.forms)
    return Outcome(n == len(ev.forms), f"{n} of {len(ev.forms)} runs end in Type D; consensus {fmt(ev.consensus)}")


def _learned_mm(ev: Learned) -> float:
    return ev.means[ev.forms.index(ev.consensus)]


def _t_little_change(ev: Learned) -> Outcome:
    i8, i48 = ev.history_steps.index(EARLY), ev.history_steps.index(LATE)
    k = sum(h[i8] == h[i48] for h in ev.history)
    return Outcome(k == len(ev.history), f"form at 800 = form at 4800 in {k} of {len(ev.history)} runs")


def _t_several_early(ev: Learned) -> Outcome:
    i8 = ev.history_steps.index(EARLY)
    n = [len(set(h[1 : i8 + 1])) for h in ev.history]
    return Outcome(min(n) >= 3, f"{min(n)}-{max(n)} distinct forms per run before step 800")


def effective_step(t, form) -> tuple[tuple[int, int], float]:
    """The step of a cycle with the largest travel, and its share of the cycle's travel."""
    f = tuple(form)
    steps = list(zip(f, f[1:] + f[:1], strict=True))
    travel = np.array([t.mean["dx"][p, q] for p, q in steps])
    i = int(np.argmax(travel))
    total = float(travel.sum())
    return steps[i], (float(travel[i] / total) if total > 0 else float("nan"))


def _t_effective(ev) -> Outcome:
    t, learned = ev
    step, share = effective_step(t, learned.consensus)
    return Outcome(step in PUSH, f"{step[0]} -> {step[1]} carries {100 * share:.0f} % of the cycle's travel")


RULES = {
    "type_d_best": Rule(
        "caterpillar.type_d_best",
        f"{HARA.tag} 4.2",
        "the optimal motion form on flat carpet is Type D",
        "Type D (2, 14, 20)",
        "holds if Karp's maximum mean cycle of mean dx on the flat database is the cycle 2-14-20 (any rotation)",
        _t_type_d_best,
        NULL_PERMUTED,
    ),
    "learns_type_d": Rule(
        "caterpillar.learns_type_d",
        f"{HARA.tag} 4.1-4.2",
        "Q-learning converges to the optimal form, Type D",
        "3 of 3 runs",
        f"holds if every run (paper's alpha 0.9, gamma 0.8, random actions, {_STEPS:,} steps) ends in 2-14-20",
        _t_learns_type_d,
        NULL_PERMUTED,
    ),
    "mm_per_step": Rule(
        "caterpillar.mm_per_step",
        f"{HARA.tag} 4.1",
        "travel per step of the learned form",
        "about 4.3 mm/step",
        "holds within 25 % of 4.3 mm/step, partly within 50 % (the learned consensus form, database means, whole "
        "cycles; both bands widened by the database's stored numerical error)",
        graded(_learned_mm, HARA_RESULTS["caterpillar_mm_per_step"], 0.25, unit="mm/step"),
        NULL_PERMUTED,
    ),
    "little_change": Rule(
        "caterpillar.little_change",
        f"{HARA.tag} 4.2",
        "little change of the motion form between 800 and 4800 steps",
        "no major change 800-4800",
        "holds if the greedy form at step 800 is the greedy form at step 4800 in every run",
        _t_little_change,
        NULL_PERMUTED,
    ),
    "several_early": Rule(
        "caterpillar.several_early",
        f"{HARA.tag} 4.2",
        "several forms appear and disappear early in learning",
        "Types A-C until about 800 steps",
        "holds if every run shows at least 3 distinct greedy forms at the evaluation points before step 800",
        _t_several_early,
        NULL_PERMUTED,
    ),
    "effective_action": Rule(
        "caterpillar.effective_action",
        f"{HARA.tag} 4.3",
        "the pushing step carries the form's travel",
        "the push 14 -> 20 (or 21)",
        "holds if the largest-travel step of the learned form is 14 -> 20 or 14 -> 21",
        _t_effective,
        NULL_PERMUTED,
    ),
}


# ----- the rules' cases: evidence each must hold on and evidence it must not
def _type_d_table(push: float = 5.0, fast_pair: float = 0.0):
    dx = np.full((25, 25), -1.0)
    dx[2, 14] = dx[20, 2] = 1.0
    dx[14, 20] = push
    dx[14, 8] = dx[8, 14] = fast_pair  # a two-posture cycle that beats Type D when fast_pair is large
    return case_table(dx)


# ----- the measured cause of each rule's miss (one sentence, from the rule's own evidence)
def _steps(form):
    f = tuple(form)
    return list(zip(f, f[1:] + f[:1], strict=True))


def _why_type_d(t) -> str:
    form, best = best_cycle(t, "dx")
    td = cycle_mean(t, TYPE_D)
    push = max(_steps(TYPE_D), key=lambda s: t.mean["dx"][s])
    other = max(_steps(form), key=lambda s: t.mean["dx"][s])
    return (
        f"{fmt(form)} beats Type D by {100 * (best - td) / abs(td):.0f} % ({best:.2f} against {td:.2f} mm/step): its "
        f"push {other[0]} -> {other[1]} travels {t.mean['dx'][other]:.1f} mm in {len(form)} steps where Type D's "
        f"{push[0]} -> {push[1]} travels {t.mean['dx'][push]:.1f} mm in 3"
    )


def _why_forms(ev: Learned) -> str:
    counts = {f: ev.forms.count(f) for f in dict.fromkeys(ev.forms)}
    return "the runs end in " + ", ".join(
        f"{fmt(f)} ({ev.means[ev.forms.index(f)]:.2f} mm/step) x{n}" for f, n in counts.items()
    )


def _why_mm(ev: Learned) -> str:
    v = _learned_mm(ev)
    paper = HARA_RESULTS["caterpillar_mm_per_step"]
    return (
        f"the learned form {fmt(ev.consensus)} travels {v:.2f} mm/step, {100 * (v - paper) / paper:+.0f} % against the "
        f"paper's {paper}: the simulated robot is {'faster' if v > paper else 'slower'} than theirs"
    )


def _why_change(ev: Learned) -> str:
    i8, i48 = ev.history_steps.index(EARLY), ev.history_steps.index(LATE)
    moved = [f"{fmt(h[i8])} -> {fmt(h[i48])}" for h in ev.history if h[i8] != h[i48]]
    return f"the greedy form changes between steps 800 and 4800 in {len(moved)} run(s): " + "; ".join(moved)


def _why_early(ev: Learned) -> str:
    i8 = ev.history_steps.index(EARLY)
    n = [len(set(h[1 : i8 + 1])) for h in ev.history]
    return f"before step 800 the runs show {min(n)}-{max(n)} distinct greedy forms (the rule needs 3 in every run)"


def _why_effective(ev) -> str:
    t, learned = ev
    step, share = effective_step(t, learned.consensus)
    return f"the largest step of {fmt(learned.consensus)} is {step[0]} -> {step[1]} ({100 * share:.0f} % of its travel)"


WHY = {
    "type_d_best": _why_type_d,
    "learns_type_d": _why_forms,
    "mm_per_step": _why_mm,
    "little_change": _why_change,
    "several_early": _why_early,
    "effective_action": _why_effective,
}
RULES = {k: replace(r, why=WHY[k]) for k, r in RULES.items()}

_HISTORY_STEPS = (0, 200, 400, 600, EARLY, LATE)


def _runs(forms, means=None, history=None) -> Learned:
    forms = tuple(tuple(f) for f in forms)
    return Learned(
        forms,
        tuple(means or [4.3] * len(forms)),
        tuple(history or [(f,) * len(_HISTORY_STEPS) for f in forms]),
        _HISTORY_STEPS,
    )


_EARLY_FORMS = ((1, 2), (2, 3), (3, 4), (4, 5))
CASES = {
    "type_d_best": (lambda: _type_d_table(), lambda: _type_d_table(fast_pair=8.0)),
    "learns_type_d": (lambda: _runs([TYPE_D] * 3), lambda: _runs([TYPE_D, TYPE_D, (14, 20)])),
    "mm_per_step": (lambda: _runs([TYPE_D] * 3, [4.3] * 3), lambda: _runs([TYPE_D] * 3, [9.0] * 3)),
    "little_change": (
        lambda: _runs([TYPE_D] * 3),
        lambda: _runs([TYPE_D] * 3, history=[((1, 2),) * 5 + (TYPE_D,)] * 3),
    ),
    "several_early": (
        lambda: _runs([TYPE_D] * 3, history=[(TYPE_D, *_EARLY_FORMS, TYPE_D)] * 3),
        lambda: _runs([TYPE_D] * 3),
    ),
    "effective_action": (
        lambda: (_type_d_table(push=5.0), _runs([TYPE_D] * 3)),
        lambda: (_type_d_table(push=0.5), _runs([TYPE_D] * 3)),
    ),
}
for _k, (_holds, _fails) in CASES.items():
    REGISTRY.add(RULES[_k], section="caterpillar", holds=_holds, fails=_fails)


def _learn(t, seed, history=False) -> Learned:
    return learn_forms(t, "dx", runs=3, seed=seed, history_every=100 if history else 0, steps=None)


# The part of the section's evidence each rule is judged on ({"t": the table, "learned": the runs}).
VIEWS = {
    "type_d_best": lambda ev: ev["t"],
    "learns_type_d": lambda ev: ev["learned"],
    "mm_per_step": lambda ev: ev["learned"],
    "effective_action": lambda ev: (ev["t"], ev["learned"]),
    "several_early": lambda ev: ev["learned"],
    "little_change": lambda ev: ev["learned"],
}


def check_views() -> None:
    """Every rule of the section has a view, so none can drop out of the report."""
    if set(VIEWS) != set(RULES):
        raise ValueError(f"caterpillar rules without a view: {sorted(set(RULES) - set(VIEWS))}")


@SECTIONS.add("caterpillar", order=10)
def build(ctx: Context) -> list[Section]:
    """Advancement (4.1) and motion forms (4.2) of the caterpillar on flat carpet."""
    check_views()
    from qlab.analysis.forms import form_travels
    from qlab.analysis.pictures import draw_form_strip, strip_pitch
    from qlab.analysis.studies import learning_curves, plot_learning_curves
    from qlab.analysis.style import new_figure
    from qlab.sim.replay import database_robot

    t = ctx.tables["flat"]
    ours = _learn(t, ctx.seed, history=True)

    ctx.progress("caterpillar: null controls and bootstrap")

    def draws(kind):
        def make(n):
            rng = rng_stream(ctx.seed, f"caterpillar:{kind}")
            draw = permuted if kind == "null" else bootstrap
            out = []
            for i in range(n):
                x = draw(t, rng)
                out.append({"t": x, "learned": _learn(x, i, history=True)})
            return out

        return make

    def on(test, pick):
        return lambda ev: test(pick(ev))

    views = VIEWS
    rules = [
        replace(RULES[k], test=on(RULES[k].test, v), why=on(RULES[k].why, v) if RULES[k].why else None)
        for k, v in views.items()
    ]
    for r, k in zip(rules, views, strict=True):
        if getattr(RULES[k].test, "graded", False):
            r.test.graded = True
    claims = ctx.judge_all(
        rules, {"t": t, "learned": ours}, depends=["flat"], null=draws("null"), bootstrap=draws("boot")
    )

    # ----- the page: learning curves, forms, strips
    cur = learning_curves(ctx.paths["flat"], runs=3, seed=ctx.seed, quick=ctx.quick)
    adv = Section("advancement", f"Caterpillar: learning to advance ({HARA.tag} 4.1, Fig. 6)")
    adv.claims = [c for c in claims if c.key in ("caterpillar.learns_type_d", "caterpillar.mm_per_step")]
    fig, ax = new_figure(6.4, 4.0)
    plot_learning_curves(cur, ax)
    adv.figures.append(
        (
            ctx.figure("advancement_curves.png", fig),
            f"Travel per step of the greedy motion form during learning (database means), runs 1-{len(cur['runs'])}; "
            "dashed: the exact optimum (maximum mean cycle)"
            + (
                "; dotted: the greedy cycle of Q*."
                if cur["q_star"]["form"] != cur["optimum"]["form"]
                else ", which is also the greedy cycle of Q*."
            ),
        )
    )
    best_form, best_mean = best_cycle(t, "dx")
    cons = ours.consensus
    if not ctx.quick:
        name = ctx.gif("advancement_motion.gif", "flat", cons)
        adv.figures.append((name, f"The learned form {fmt(cons)} executed in PyBullet (real time, 12 transitions)."))
    adv.data = {
        "learned_forms": [list(f) for f in ours.forms],
        "learned_mm_per_step": list(ours.means),
        "consensus_form": list(cons),
        "best_cycle": list(best_form),
        "best_cycle_mm_per_step": best_mean,
        "q_star_form": list(cur["q_star"]["form"]),
        "q_star_mm_per_step": cur["q_star"]["mean"],
        "curves": cur,
    }
    adv.text = (
        f"Off-line Q-learning on the flat caterpillar database (alpha {cur['alpha']:g}, gamma {cur['gamma']:g}, "
        f"random actions, {t.learning['steps']:,} steps, runs 1-3). "
        f"The runs end in {fmt(cons)} at {_learned_mm(ours):.2f} "
        "mm/step. The best periodic motion the database allows (Karp's maximum mean cycle) is "
        f"{fmt(best_form)} at {best_mean:.2f} "
        f"mm/step; the greedy cycle of the exact Q* at gamma {cur['gamma']:g} is {fmt(cur['q_star']['form'])} at "
        f"{cur['q_star']['mean']:.2f} mm/step. The paper's Type D is {fmt(TYPE_D)} "
        f"({cycle_mean(t, TYPE_D):.2f} mm/step on this database)."
    )
    forms = Section("forms", f"Motion forms during learning ({HARA.tag} 4.2, Figs. 7-8)")
    forms.claims = [c for c in claims if c not in adv.claims]
    names: dict = {}
    for h in ours.history:
        for f in h[1:]:
            names.setdefault(f, f"F{len(names) + 1}")
    if TYPE_D in names:
        names[TYPE_D] = "D (paper's Type D)"
    rows = []
    used = set()  # every form the runs table names is defined in the next table
    for run, h in enumerate(ours.history, start=1):
        seq = [names[f] for f in h[1:]]
        changes = sum(a != b for a, b in zip(seq, seq[1:], strict=False))
        i8, i48 = ours.history_steps.index(EARLY), ours.history_steps.index(LATE)
        rows.append([str(run), names[h[i8]], names[h[i48]], names[h[-1]], str(changes)])
        used |= {h[i8], h[i48], h[-1]}
    listed = [f for k, f in enumerate(names) if k < 12 or f in used]
    forms.tables.append(
        ("Greedy forms of each run", ["run", "form at step 800", "form at step 4800", "final form", "changes"], rows)
    )
    forms.tables.append(
        (
            "The forms named above",
            ["name", "motion form", "mm/step (flat database)"],
            [[names[f], fmt(f), f"{cycle_mean(t, f):.2f}"] for f in listed],
        )
    )
    top = [f for f in list(names)[:4]]
    db = ctx.dbs["flat"]
    robot = database_robot(db)[0]  # the robot the database was built with
    fig, axes = new_figure(10, 2.3 * len(top), nrows=len(top))
    pitch, slots = strip_pitch(robot, top), max(len(f) for f in top)
    for ax, f in zip(np.atleast_1d(axes), top, strict=True):
        draw_form_strip(robot, f, form_travels(db, f), ax, pitch=pitch, slots=slots)
        ax.set_title(f"{names[f]}: {fmt(f)}", fontsize=10, loc="left")
    first = np.atleast_1d(axes)[0]
    (x0, x1), (y0, y1) = first.get_xlim(), first.get_ylim()
    fig.set_size_inches(10, len(top) * (10 * (y1 - y0) / (x1 - x0) + 0.35))  # rows at their drawn aspect
    forms.figures.append(
        (
            ctx.figure("forms_strips.png", fig),
            "The first forms to appear, as postures (side view, one scale); under each posture the travel (mm) of "
            "the step leaving it.",
        )
    )
    step, share = effective_step(t, cons)
    forms.text = (
        f"{len(names)} distinct forms were greedy at some evaluation point (every 100 steps) of the 3 runs; the "
        f"table names the first 12 and every form the runs table uses. The learned form {fmt(cons)} has "
        f"{len(cons)} postures; its largest step is {step[0]} -> {step[1]} ({100 * share:.0f} % of the cycle's "
        "travel)."
    )
    forms.data = {"names": {nm: list(f) for f, nm in names.items()}, "history_steps": list(ours.history_steps)}
    return [adv, forms]
