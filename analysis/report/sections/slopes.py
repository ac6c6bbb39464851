"""[Hara] 4.3: forms learned on flat, uphill and downhill carpet, each judged on each terrain.

Rules, on the databases (mean travel over whole cycles) with the form learning converges to on
each terrain (the greedy cycle of Q* at the paper's gamma; the same procedure for every draw):

- ``three_forms``: flat, uphill and downhill learn three different forms;
- ``ascending_best_uphill``: uphill, the form learned uphill travels further per step than both
  other forms;
- ``descending_best_downhill``: likewise downhill;
- ``descending_slips_uphill``: the downhill form travels backwards uphill.

Forms are chosen on the even repeats of each database and judged on the odd ones (no winner's
curse). Null model "the slope changes nothing": the three databases' repeats pooled and dealt out
to the terrains again at random, so forms differ only by noise (a permutation test). The
PyBullet replays (whole cycles, at least 20 steps; 60 in the full report) are shown beside the
rule as a check of the databases' predictions.

**Where the table cannot be trusted, the replay judges.** A terrain's database whose history check
flags a step of one of the learned forms (its travel depends on the posture before it, so the
averaged table may mispredict the form) has the rules that read travel on it judged on the
PyBullet replays instead: the forms learned on the full databases, each replayed on each terrain,
the confidence from the replayed cycles resampled; the null control stays the databases' (how
often the rule would pass if the slope changed nothing).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
from qlab.analysis.report import SECTIONS, Context, Section
from qlab.analysis.report.claims import RULES as REGISTRY
from qlab.analysis.report.claims import Outcome, Rule, rng_stream
from qlab.analysis.report.evidence import bootstrap, cycle_mean, exchangeable, halves, q_star_form
from qlab.offline.evaluation import format_form as fmt
from qlab.paper import HARA

TERRAINS = ("flat", "uphill", "downhill")
MARGIN = 0.10  # the own form must lead by this fraction of the runner-up's travel
ADVANCE_MIN = 0.5  # mm/step: a form slower than this stands still, and cannot be "best at advancing"
NAMES = {"flat": "normal", "uphill": "ascending", "downhill": "descending"}
NULL = "no slope effect: the three databases' repeats pooled and dealt out to the terrains again at random"


def evidence(tables: dict, seed: int = 0, *, split: bool = True) -> dict:
    """The form learning converges to per terrain (Q*'s greedy cycle) and every form's mm/step on every terrain.

    With ``split`` the forms are chosen on the even repeats of each terrain and judged on the odd
    ones, so a terrain's own form gets no advantage from being picked on the same noise.
    """
    pick, judge_on = {}, {}
    for tr in TERRAINS:
        pick[tr], judge_on[tr] = halves(tables[tr]) if split else (tables[tr], tables[tr])
    forms = {tr: q_star_form(pick[tr], "dx")[0] for tr in TERRAINS}
    speed = {(ft, rt): cycle_mean(judge_on[rt], forms[ft]) for ft in TERRAINS for rt in TERRAINS}
    return {"forms": forms, "speed": speed}


def _t_three(ev) -> Outcome:
    n = len(set(ev["forms"].values()))
    return Outcome(n == 3, f"{n} different forms: " + ", ".join(f"{t} {fmt(f)}" for t, f in ev["forms"].items()))


def _basis(ev) -> str:
    return " (PyBullet replay)" if ev.get("basis") == "replay" else ""


def _own_best(terrain: str):
    def test(ev) -> Outcome:
        sp = ev["speed"]
        own = sp[(terrain, terrain)]
        others = {ft: sp[(ft, terrain)] for ft in TERRAINS if ft != terrain}
        best_other = max(others.values())
        advances = own >= ADVANCE_MIN
        return Outcome(
            advances and own > best_other + MARGIN * abs(best_other),
            f"{NAMES[terrain]} form {own:.2f} mm/step on {terrain}; others "
            + ", ".join(f"{NAMES[k]} {v:.2f}" for k, v in others.items())
            + ("" if advances else f" (it does not advance: below {ADVANCE_MIN:g} mm/step)")
            + _basis(ev),
        )

    return test


def _t_slips(ev) -> Outcome:
    v = ev["speed"][("downhill", "uphill")]
    return Outcome(v < 0, f"descending form uphill: {v:+.2f} mm/step{_basis(ev)}")


RULES = {
    "three_forms": Rule(
        "slopes.three_forms",
        f"{HARA.tag} 4.3",
        "each environment yields its own optimal form",
        "3 different forms",
        "holds if flat, uphill and downhill give 3 different forms (Q*'s greedy cycles at the paper's gamma, which "
        "learning converges to)",
        _t_three,
        NULL,
    ),
    "ascending": Rule(
        "slopes.ascending_best_uphill",
        f"{HARA.tag} 4.3",
        "the ascending form is best uphill",
        "best of 3 in Fig. 11a",
        "holds if, on the uphill database (odd repeats, whole cycles), the form learned uphill (on the even repeats) "
        "advances (at least 0.5 mm/step) and travels at least 10 % further per step than the forms learned on flat "
        "and downhill",
        _own_best("uphill"),
        NULL,
    ),
    "descending": Rule(
        "slopes.descending_best_downhill",
        f"{HARA.tag} 4.3",
        "the descending form is best downhill",
        "best of 3 in Fig. 11b",
        "holds if, on the downhill database (odd repeats, whole cycles), the form learned downhill (on the even "
        "repeats) advances (at least 0.5 mm/step) and travels at least 10 % further per step than the forms learned "
        "on flat and uphill",
        _own_best("downhill"),
        NULL,
    ),
    "slips": Rule(
        "slopes.descending_slips_uphill",
        f"{HARA.tag} 4.3",
        "the descending form slips back on the uphill",
        "negative travel in Fig. 11a",
        "holds if the downhill form's mean travel per step on the uphill database (whole cycles) is negative",
        _t_slips,
        NULL,
    ),
}


def _why_three(ev) -> str:
    same = [f"{a} and {b} both converge to {fmt(ev['forms'][a])}" for a, b in (("flat", "uphill"), ("flat", "downhill"),
            ("uphill", "downhill")) if ev["forms"][a] == ev["forms"][b]]  # fmt: skip
    return "; ".join(same)


def _why_best(terrain: str):
    def why(ev) -> str:
        sp = ev["speed"]
        row = ", ".join(f"{NAMES[ft]} form {fmt(ev['forms'][ft])} {sp[(ft, terrain)]:+.2f}" for ft in TERRAINS)
        where = "replayed on the" if ev.get("basis") == "replay" else "on the"
        return f"{where} {terrain} {'carpet' if ev.get('basis') == 'replay' else 'database'}: {row} mm/step"

    return why


def _why_slips(ev) -> str:
    v = ev["speed"][("downhill", "uphill")]
    return f"the descending form {fmt(ev['forms']['downhill'])} advances uphill by {v:+.2f} mm/step{_basis(ev)}"


for _k, _w in {"three_forms": _why_three, "ascending": _why_best("uphill"), "descending": _why_best("downhill"),
               "slips": _why_slips}.items():  # fmt: skip
    RULES[_k] = replace(RULES[_k], why=_w)


def _case(forms=None, **speeds) -> dict:
    """Slope evidence: every form 1 mm/step on every terrain unless ``speeds`` says otherwise."""
    forms = forms or {"flat": (14, 20), "uphill": (9, 14, 20), "downhill": (6, 24)}
    speed = {(ft, rt): 1.0 for ft in TERRAINS for rt in TERRAINS}
    for k, v in speeds.items():
        ft, rt = k.split("_on_")
        speed[(ft, rt)] = v
    return {"forms": forms, "speed": speed}


_SAME = {"flat": (14, 20), "uphill": (14, 20), "downhill": (6, 24)}
CASES = {
    "three_forms": (lambda: _case(), lambda: _case(_SAME)),
    "ascending": (lambda: _case(uphill_on_uphill=2.0), lambda: _case(uphill_on_uphill=1.05)),
    "descending": (lambda: _case(downhill_on_downhill=2.0), lambda: _case(flat_on_downhill=3.0)),
    "slips": (lambda: _case(downhill_on_uphill=-0.5), lambda: _case(downhill_on_uphill=0.5)),
}
for _k, (_holds, _fails) in CASES.items():
    REGISTRY.add(RULES[_k], section="slopes", holds=_holds, fails=_fails)

READS = {"ascending": "uphill", "descending": "downhill", "slips": "uphill"}  # the terrain whose travel a rule reads


def flagged_steps(db, forms) -> list[tuple[int, int]]:
    """The steps of ``forms`` that ``db``'s history check flags (dx), in order; [] if it has none."""
    hist = db.history
    if hist is None:
        return []
    flagged = set(hist.flagged_transitions("dx"))
    out = []
    for f in forms:
        f = list(f)
        for e in zip(f, f[1:] + f[:1], strict=True):
            if e in flagged and e not in out:
                out.append(e)
    return out


def replay_evidence(st: dict) -> dict:
    """The slope rules' evidence from the PyBullet replays: forms learned on the full databases."""
    forms = {t: tuple(st["forms"][t]["motion_form"]) for t in TERRAINS}
    speed = {(ft, rt): float(st["table"][ft][rt]["mm_per_step"]) for ft in TERRAINS for rt in TERRAINS}
    return {"forms": forms, "speed": speed, "basis": "replay", "cycles": _cycles(st, forms)}


def _cycles(st: dict, forms: dict) -> dict:
    """(form terrain, replay terrain) -> travel of each whole replayed cycle, mm per step."""
    out = {}
    for ft in TERRAINS:
        n = len(forms[ft])
        for rt in TERRAINS:
            cum = np.asarray(st["table"][ft][rt]["cumulative_mm"], dtype=np.float64)
            k = (cum.size - 1) // n
            out[(ft, rt)] = np.diff(cum[: k * n + 1 : n]) / n
    return out


def replay_bootstrap(ev: dict, rng) -> dict:
    """The replay evidence with each replay's whole cycles resampled."""
    speed = {}
    for key, c in ev["cycles"].items():
        speed[key] = float(c[rng.integers(0, c.size, c.size)].mean()) if c.size else ev["speed"][key]
    return {**ev, "speed": speed}


@SECTIONS.add("slopes", order=30)
def build(ctx: Context) -> Section:
    """Learn per terrain, judge on the databases, replay in PyBullet as a check."""
    from qlab.analysis.slopes import plot_slopes, slopes_study
    from qlab.analysis.style import new_figure

    tables = {t: ctx.tables[t] for t in TERRAINS}
    ours = evidence(tables, ctx.seed)
    s = Section("slopes", f"Slopes: normal, ascending and descending forms ({HARA.tag} 4.3, Figs. 10-11)")
    ctx.progress("slopes: null controls and bootstrap")

    def nulls(n):
        rng = rng_stream(ctx.seed, "slopes:null")
        return [evidence(exchangeable(tables, rng), i) for i in range(n)]

    def boots(n):
        rng = rng_stream(ctx.seed, "slopes:boot")
        return [evidence({t: bootstrap(tables[t], rng) for t in TERRAINS}, i) for i in range(n)]

    s.claims = ctx.judge_all(RULES.values(), ours, depends=list(TERRAINS), null=nulls, bootstrap=boots)

    st = slopes_study(
        ctx.paths["flat"].parent, runs=2 if ctx.quick else 3, seed=ctx.seed, replay_steps=20 if ctx.quick else 60
    )
    forms = [st["forms"][t]["motion_form"] for t in TERRAINS] + [ours["forms"][t] for t in TERRAINS]
    flags = {t: flagged_steps(ctx.dbs[t], forms) for t in TERRAINS}
    on_replay = {k: t for k, t in READS.items() if flags[t]}
    if on_replay:
        from qlab.analysis.report.claims import judge

        ev_r = replay_evidence(st)
        rb = rng_stream(ctx.seed, "slopes:replay-boot")
        boot_r = [replay_bootstrap(ev_r, rb) for _ in range(ctx.draws)]
        null_r = nulls(ctx.draws)
        keys = list(RULES)
        for k in on_replay:
            s.claims[keys.index(k)] = judge(RULES[k], ev_r, null=null_r, bootstrap=boot_r)
    fig, axes = new_figure(12, 3.8, ncols=3)
    plot_slopes(st, axes)
    s.figures.append(
        (
            ctx.figure("slopes_travel.png", fig),
            "Cumulative travel along the slope (mm) of each learned form replayed in PyBullet (whole cycles, at "
            "least 20 steps), one panel per terrain.",
        )
    )
    header = ["form (learned on)", "motion form"] + [f"{t}: mm/step" for t in TERRAINS]
    rows = [
        [f"{NAMES[ft]} ({ft})", fmt(ours["forms"][ft])] + [f"{ours['speed'][(ft, rt)]:.2f}" for rt in TERRAINS]
        for ft in TERRAINS
    ]
    if not ctx.quick:
        name = ctx.gif("slopes_uphill_motion.gif", "uphill", st["forms"]["uphill"]["motion_form"])
        s.figures.append((name, "The form learned uphill executed on the +5 degree slope in PyBullet (real time)."))
    s.tables.append(
        (
            "The rules' evidence: forms from the even repeats, judged on the odd (database means, whole cycles)",
            header,
            rows,
        )
    )
    rows = []
    for ft in TERRAINS:
        f = st["forms"][ft]["motion_form"]
        cells = [st["table"][ft][rt] for rt in TERRAINS]
        rows.append(
            [f"{NAMES[ft]} ({ft})", fmt(f)]
            + [f"{c['mm_per_step']:.2f} (database {c['predicted_mm_per_step']:.2f})" for c in cells]
        )
    s.tables.append(
        (
            "Forms learned with the paper's parameters on each full database, replayed in PyBullet on every terrain",
            header,
            rows,
        )
    )
    devs = [
        abs(c["mm_per_step"] - c["predicted_mm_per_step"]) / abs(c["predicted_mm_per_step"])
        for row in st["table"].values()
        for c in row.values()
        if c["predicted_mm_per_step"]
    ]
    s.text = (
        "The rules judge the databases over whole cycles; the replays execute each learned form again in PyBullet "
        f"and differ from the database's prediction for the same sequence by up to {100 * max(devs):.0f} %."
    )
    notes = []
    for t in TERRAINS:
        if flags[t]:
            steps = ", ".join(f"{a} -> {b}" for a, b in flags[t])
            judged = [RULES[k].claim for k, rt in on_replay.items() if rt == t]
            notes.append(
                f"On the {t} database the history check flags {len(flags[t])} step(s) of the learned forms ({steps}): "
                + ("the rules reading its travel (" + "; ".join(judged) + ") are judged on the replays." if judged
                   else "no rule reads its travel.")
            )  # fmt: skip
    if notes:
        s.text += " " + " ".join(notes)
    s.data = {
        "judged_on_replay": {k: t for k, t in on_replay.items()},
        "history_flagged_steps": {t: [list(e) for e in v] for t, v in flags.items()},
        "forms": {t: list(f) for t, f in ours["forms"].items()},
        "database_mm_per_step": {f"{a}->{b}": v for (a, b), v in ours["speed"].items()},
        "replay": st,
        "replay_vs_database_max_relative_difference": float(np.max(devs)) if devs else 0.0,
    }
    return s
