"""The reproduce report: every experiment of the seed papers on the shipped databases.

``qlab-analyze reproduce [--out report/] [--quick]`` runs each study, writes the figures (PNG),
``summary.json`` (every number in the page) and a self-contained ``index.html`` (figures
embedded, each also linked as a file) with a table of the paper's claims beside ours and a
verdict per claim. Verdicts come from explicit rules on the measured numbers (stated in the
table), never from hard-coded outcomes.

Sections (seed 001 unless stated):
    advancement   4.1  caterpillar on flat: learning curves, convergence, mm per step
    forms         4.2  motion forms during learning, names, timeline, effective action
    slopes        4.3  flat / uphill / downhill forms, each replayed on each terrain
    starfish      5.1  +x and +y forms, mm per step, the 90-degree symmetry
    weighting     5.2  the x/y weighting rule at w = +/-0.5 and the heading sweep
    alpha         seed 002, 3.1: steps to converge vs learning rate
    two_mode      seed 000, 2: convergence ratio of two-mode vs Q-learning on the grid world
"""

from __future__ import annotations

import base64
import html
import json
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from lab.errors import QlabError
from lab.offline.evaluation import format_form as _fmt


@dataclass
class Claim:
    """One claim of the paper beside our measurement."""

    section: str  # e.g. "seed 001, 4.1"
    claim: str  # what the paper says
    paper: str  # the paper's figure, as text
    ours: str  # our figure, as text
    verdict: str  # "reproduced" / "partly" / "not reproduced" / "differs"
    rule: str  # how the verdict was decided

    def to_dict(self) -> dict:
        """JSON-able dict."""
        return dict(self.__dict__)


@dataclass
class Section:
    """A section of the report: data, figures, claims and a few sentences."""

    key: str
    title: str
    text: str = ""
    data: dict = field(default_factory=dict)
    figures: list[tuple[str, str]] = field(default_factory=list)  # (file name, caption)
    tables: list[tuple[str, list[str], list[list[str]]]] = field(default_factory=list)  # caption, header, rows
    claims: list[Claim] = field(default_factory=list)
    seconds: float = 0.0


def verdict_close(ours: float, paper: float, rel: float) -> str:
    """'reproduced' within ``rel`` relative difference, 'partly' within 2x that, else 'differs'."""
    if not (math.isfinite(ours) and math.isfinite(paper)) or paper == 0:
        return "not reproduced"
    d = abs(ours - paper) / abs(paper)
    return "reproduced" if d <= rel else ("partly" if d <= 2 * rel else "differs")


def finite_json(obj):
    """Convert numpy types to Python and check every number is finite (raises otherwise)."""
    if isinstance(obj, dict):
        return {str(k): finite_json(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [finite_json(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return finite_json(obj.tolist())
    if isinstance(obj, np.integer | bool | np.bool_):
        return obj.item() if isinstance(obj, np.generic) else obj
    if isinstance(obj, float | np.floating):
        v = float(obj)
        if not math.isfinite(v):
            raise ValueError("non-finite number in the report data")
        return v
    return obj


def _img_tag(path: Path, caption: str) -> str:
    data = base64.b64encode(path.read_bytes()).decode()
    name = html.escape(path.name)
    mime = "image/gif" if path.suffix == ".gif" else "image/png"
    return (
        f'<figure><img alt="{html.escape(caption)}" src="data:{mime};base64,{data}">'
        f'<figcaption>{html.escape(caption)} <a href="{name}">{name}</a></figcaption></figure>'
    )


def _table(caption: str, header: list[str], rows: list[list[str]], cls: str = "") -> str:
    head = "".join(f"<th>{html.escape(str(h))}</th>" for h in header)
    body = "".join("<tr>" + "".join(f"<td>{html.escape(str(c))}</td>" for c in r) + "</tr>" for r in rows)
    cap = f"<caption>{html.escape(caption)}</caption>" if caption else ""
    return f'<table class="{cls}">{cap}<thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>'


CSS = """
body{font-family:system-ui,-apple-system,Segoe UI,Roboto,sans-serif;max-width:1100px;margin:2em auto;padding:0 1em;
color:#222;line-height:1.45} h1{font-size:1.6em} h2{border-bottom:1px solid #ccc;padding-bottom:.2em;margin-top:2em}
table{border-collapse:collapse;margin:1em 0;font-size:.92em} td,th{border:1px solid #ccc;padding:.3em .6em;
vertical-align:top} th{background:#f3f3f3} caption{caption-side:top;text-align:left;font-weight:600;padding:.3em 0}
figure{margin:1em 0} img{max-width:100%;border:1px solid #eee} figcaption{font-size:.9em;color:#555}
.v-reproduced{background:#e6f4e6} .v-partly{background:#fff6d6} .v-differs,.v-not{background:#fbe3e3}
code{background:#f5f5f5;padding:0 .2em}
"""


def render_html(sections: list[Section], meta: dict) -> str:
    """The self-contained page."""
    claims = [c for s in sections for c in s.claims]
    rows = "".join(
        f'<tr class="v-{html.escape(c.verdict.split()[0])}"><td>{html.escape(c.section)}</td>'
        f"<td>{html.escape(c.claim)}</td><td>{html.escape(c.paper)}</td><td>{html.escape(c.ours)}</td>"
        f"<td><b>{html.escape(c.verdict)}</b><br><small>{html.escape(c.rule)}</small></td></tr>"
        for c in claims
    )
    counts = {v: sum(c.verdict == v for c in claims) for v in ("reproduced", "partly", "differs", "not reproduced")}
    out = [
        "<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'>",
        "<title>qlab reproduce report</title>",
        f"<style>{CSS}</style></head><body>",
        "<h1>qlab: reproducing reward-database Q-learning in simulation</h1>",
        f"<p>{html.escape(meta['intro'])}</p>",
        f"<p><small>{html.escape(meta['provenance'])}</small></p>",
        "<h2 id='claims'>The paper's claims beside ours</h2>",
        "<p>" + ", ".join(f"{n} {html.escape(v)}" for v, n in counts.items()) + ".</p>",
        "<table class='claims'><thead><tr><th>source</th><th>claim</th><th>paper</th><th>ours</th>"
        f"<th>verdict</th></tr></thead><tbody>{rows}</tbody></table>",
    ]
    for s in sections:
        out.append(f"<h2 id='{s.key}'>{html.escape(s.title)}</h2>")
        if s.text:
            out.extend(f"<p>{html.escape(p)}</p>" for p in s.text.split("\n\n"))
        for caption, header, trs in s.tables:
            out.append(_table(caption, header, trs))
        for name, caption in s.figures:
            out.append(_img_tag(meta["out"] / name, caption))
        out.append(f"<p><small>computed in {s.seconds:.1f} s</small></p>")
    out.append("</body></html>")
    return "\n".join(out)


def write_report(sections: list[Section], out: Path, meta: dict) -> dict:
    """Write index.html and summary.json into ``out``; return the summary."""
    summary = {
        "meta": {k: v for k, v in meta.items() if k != "out"},
        "claims": [c.to_dict() for s in sections for c in s.claims],
        "sections": {
            s.key: {"title": s.title, "seconds": s.seconds, "data": s.data, "figures": [n for n, _ in s.figures]}
            for s in sections
        },
    }
    summary = finite_json(summary)
    (out / "summary.json").write_text(json.dumps(summary, indent=1, sort_keys=True))
    (out / "index.html").write_text(render_html(sections, meta))
    return summary


def run_sections(builders: list[Callable[[], Section]], progress: bool = True) -> list[Section]:
    """Run each section builder, timing it."""
    out = []
    for b in builders:
        t0 = time.perf_counter()
        s = b()
        s.seconds = time.perf_counter() - t0
        out.append(s)
    return out


def default_db_dir() -> Path:
    """The shipped databases: ``databases/`` of the source tree (editable install), else ./databases."""
    here = Path(__file__).resolve().parents[1] / "databases"
    if here.is_dir():
        return here
    return Path("databases")


def check_db_dir(db_dir: Path) -> dict[str, Path]:
    """Paths of the four shipped databases, or a one-line error saying how to build them."""
    names = {
        "flat": "caterpillar-flat.h5",
        "uphill": "caterpillar-uphill.h5",
        "downhill": "caterpillar-downhill.h5",
        "starfish": "starfish-flat.h5",
    }
    paths = {k: db_dir / v for k, v in names.items()}
    missing = [p.name for p in paths.values() if not p.is_file()]
    if missing:
        raise QlabError(
            f"missing databases in {db_dir}: {', '.join(missing)}; build them with `qlab build --preset paper "
            f"--out {db_dir}` or point --db-dir at them"
        )
    return paths


# ----- the sections --------------------------------------------------------------------------
PAPER = {
    "cat_mm": 4.3,  # seed 001, 4.1: mm per step of the learned caterpillar form
    "cat_converge": 5000,  # learning steps
    "star_mm": 9.0,  # seed 001, 5.1
    "forms_early": 800,  # seed 001, 4.2: forms appear and disappear until ~800 steps
    "forms_late": 4800,  # little change 800-4800
    "form_len": 3,  # Type D: 2, 14, 20
    "alpha_best": 0.5,  # seed 002, Fig. 10
}


def _fig(out: Path, name: str, plot, *, width=6.4, height=4.0, **kw) -> str:
    from analysis.style import new_figure, save_figure

    fig, ax = new_figure(width, height, **kw)
    plot(ax)
    save_figure(fig, out / name)
    return name


def _gif(out: Path, name: str, db_path: Path, form, steps: int = 10) -> str:
    """Replay ``form`` in PyBullet and write the motion as an animated GIF (real time)."""
    from lab.sim.replay import RenderConfig, replay, write_gif

    res = replay(db_path, form, steps=steps, render=RenderConfig(width=360, height=240, fps=15.0, realtime=True))
    write_gif(res.frames, out / name, fps=15.0)
    return name


def section_advancement(paths, out: Path, quick: bool, seed: int) -> Section:
    """Seed 001, 4.1: the caterpillar learns to advance on flat carpet."""
    from analysis.studies import learning_curves, plot_learning_curves

    cur = learning_curves(paths["flat"], runs=3, seed=seed, quick=quick)
    finals = [r["final_mean"] for r in cur["runs"]]
    forms = [tuple(r["final_form"]) for r in cur["runs"]]
    conv = [r["converged_step"] for r in cur["runs"]]
    best = max(set(forms), key=lambda f: (forms.count(f), finals[forms.index(f)]))
    mm = finals[forms.index(best)]
    s = Section("advancement", "Caterpillar: learning to advance (seed 001, 4.1, Fig. 6)")
    s.data = {"curves": cur, "learned_form": list(best), "mm_per_step": mm, "converged_steps": conv}
    name = _fig(out, "advancement_curves.png", lambda ax: plot_learning_curves(cur, ax))
    s.figures.append(
        (
            name,
            "Travel per step of the greedy motion form during learning (database means), "
            "3 runs; dashed: the exact optimum (maximum mean cycle).",
        )
    )
    if not quick:
        name = _gif(out, "advancement_motion.gif", paths["flat"], best)
        s.figures.append((name, f"The learned form {_fmt(best)} executed in PyBullet for 10 steps (real time)."))
    s.text = (
        f"Off-line Q-learning on caterpillar-flat.h5 (alpha {cur['alpha']:g}, gamma {cur['gamma']:g}, random action "
        f"policy, {len(cur['runs'])} runs). The runs end in {_fmt(best)} at {mm:.2f} mm/step; the best periodic "
        f"motion the database allows (Karp's maximum mean cycle) is {_fmt(cur['optimum']['form'])} at "
        f"{cur['optimum']['mean']:.2f} mm/step, and the greedy cycle of the exact Q* at gamma {cur['gamma']:g} is "
        f"{_fmt(cur['q_star']['form'])} at {cur['q_star']['mean']:.2f} mm/step."
    )
    ok_conv = [c for c in conv if c >= 0]
    conv_txt = f"{max(ok_conv)} steps (slowest run)" if len(ok_conv) == len(conv) else "not every run converged"
    v_conv = "not reproduced"
    if len(ok_conv) == len(conv):
        ratio = max(ok_conv) / PAPER["cat_converge"]
        v_conv = "reproduced" if 0.5 <= ratio <= 2 else ("partly" if 0.25 <= ratio <= 4 else "differs")
    s.claims += [
        Claim(
            "seed 001, 4.1",
            "Q-learning on the reward database converges",
            "around 5000 steps",
            conv_txt,
            v_conv,
            "reproduced within a factor 2 of 5000 steps (seed 002 perturbation criterion, 20 points in a row)",
        ),
        Claim(
            "seed 001, 4.1",
            "travel per step of the learned form",
            "about 4.3 mm/step",
            f"{mm:.2f} mm/step",
            verdict_close(mm, PAPER["cat_mm"], 0.25),
            "reproduced within 25 %; our robot is a simulated model, not the paper's AI-Motor caterpillar",
        ),
        Claim(
            "seed 001, 4.1",
            "the three trials reach the same performance",
            "3 of 3 runs",
            f"{forms.count(best)} of {len(forms)} runs end in {_fmt(best)}",
            "reproduced" if forms.count(best) == len(forms) else "partly",
            "reproduced if every run ends in one form",
        ),
        Claim(
            "seed 001, 4.2",
            "learning finds the optimal motion form",
            "Type D is optimal",
            f"{mm:.2f} of {cur['optimum']['mean']:.2f} mm/step possible ({100 * mm / cur['optimum']['mean']:.1f} %)",
            "reproduced"
            if tuple(best) == tuple(cur["q_star"]["form"]) and mm >= 0.95 * cur["optimum"]["mean"]
            else "partly",
            "reproduced if the learned form is Q*'s greedy cycle and within 5 % of Karp's optimum",
        ),
    ]
    return s


def section_forms(paths, out: Path, quick: bool, seed: int) -> Section:
    """Seed 001, 4.2: motion forms appear and disappear during learning."""
    from analysis.forms import (
        effective_actions,
        form_frequency,
        form_travels,
        history_summary,
        learn_histories,
        name_forms,
        plot_form_frequency,
        plot_timeline_runs,
    )
    from analysis.pictures import draw_form_strip
    from analysis.style import new_figure, save_figure

    runs = 3
    db, _, hist = learn_histories(paths["flat"], runs, seed, steps=10_000)
    names = name_forms(hist)
    stats = form_frequency(hist, names)
    summ = history_summary(hist, names)
    final = max({h.final_form for h in hist}, key=lambda f: sum(h.final_form == f for h in hist))
    eff = effective_actions(db, final)
    s = Section("forms", "Motion forms during learning (seed 001, 4.2, Fig. 7-8)")
    name = _fig(out, "forms_timeline.png", lambda ax: plot_timeline_runs(hist, names, ax, top=8), width=9, height=4.6)
    s.figures.append(
        (
            name,
            "Which motion form is greedy at each evaluation point (every 100 learning steps), "
            "every run; forms named by first appearance.",
        )
    )
    name = _fig(out, "forms_frequency.png", lambda ax: plot_form_frequency(stats, ax, top=12), width=8, height=4.2)
    s.figures.append((name, "How often each form was greedy (evaluation points, all runs)."))
    top = [st for st in stats[:4]]
    fig, axes = new_figure(10, 2.3 * len(top), nrows=len(top))
    axes = np.atleast_1d(axes)
    for ax, st in zip(axes, top, strict=True):
        draw_form_strip(db.robot, st.form, form_travels(db, st.form), ax)
        ax.set_title(f"Type {st.name}: {_fmt(st.form)}  ({st.mean:.2f} mm/step)", fontsize=10, loc="left")
    save_figure(fig, out / "forms_strips.png")
    s.figures.append(
        (
            "forms_strips.png",
            "The most frequent forms as postures (side view, set down on the ground); "
            "under each posture the travel (mm) of the step leaving it.",
        )
    )
    # changes per run in the early and later phases
    early, late, distinct_early = [], [], []
    for h in hist:
        st = np.asarray(h.steps)
        ch = [st[i] for i in range(1, len(h.forms)) if h.forms[i] != h.forms[i - 1]]
        early.append(sum(1 for c in ch if c <= PAPER["forms_early"]))
        late.append(sum(1 for c in ch if PAPER["forms_early"] < c <= PAPER["forms_late"]))
        distinct_early.append(len({f for f, t in zip(h.forms, st, strict=True) if t <= PAPER["forms_early"]}))
    rate_early = float(np.mean(early)) / (PAPER["forms_early"] / 1000)
    rate_late = float(np.mean(late)) / ((PAPER["forms_late"] - PAPER["forms_early"]) / 1000)
    s.data = {
        "summary": summ,
        "effective_action": eff.to_dict(),
        "changes_until_800": early,
        "changes_800_4800": late,
        "distinct_forms_until_800": distinct_early,
        "change_rate_early_per_1000": rate_early,
        "change_rate_late_per_1000": rate_late,
    }
    et = eff.effective_transition
    s.tables.append(
        (
            "Travel of each transition of the learned form " + _fmt(final),
            ["transition", "mean dx (mm)", "share of the cycle's travel"],
            [[f"{t.source} -> {t.target}", f"{t.travel:.2f}", f"{100 * t.share:.1f} %"] for t in eff.transitions],
        )
    )
    s.text = (
        f"{len(names)} distinct motion forms were greedy at some evaluation point of the {runs} runs; "
        f"{summ.get('n_forms', len(names))} are listed in the frequency figure. Until step {PAPER['forms_early']} the "
        f"greedy form changed {rate_early:.1f} times per 1000 steps on average, between {PAPER['forms_early']} and "
        f"{PAPER['forms_late']} {rate_late:.1f} times. The learned form {_fmt(final)} has {len(final)} postures; its "
        f"effective action is {et.source} -> {et.target} ({100 * et.share:.0f} % of the cycle's travel)."
    )
    share_bar = 1.5 / len(final)
    s.claims += [
        Claim(
            "seed 001, 4.2",
            "several forms appear and disappear early in learning",
            "Types A-C until ~800 steps",
            f"{min(distinct_early)}-{max(distinct_early)} distinct forms per run until step 800",
            "reproduced" if min(distinct_early) >= 2 else "not reproduced",
            "reproduced if every run shows at least 2 forms before step 800",
        ),
        Claim(
            "seed 001, 4.2",
            "little change between 800 and 4800 steps",
            "no major change 800-4800",
            f"{rate_late:.2f} vs {rate_early:.2f} changes per 1000 steps (800-4800 vs 0-800)",
            "reproduced" if rate_late < rate_early else "not reproduced",
            "reproduced if the form changes less often per 1000 steps after step 800 than before",
        ),
        Claim(
            "seed 001, 4.2",
            "the optimal form is a short cycle",
            "Type D: 3 postures (2, 14, 20)",
            f"{_fmt(final)}: {len(final)} postures",
            "reproduced" if len(final) == PAPER["form_len"] else ("partly" if len(final) <= 5 else "differs"),
            "reproduced with 3 postures, partly with at most 5",
        ),
        Claim(
            "seed 001, 4.3",
            "one transition (the effective action) carries the form's travel",
            "the pushing step 14 -> 20/21",
            f"{et.source} -> {et.target}: {100 * et.share:.0f} % of the travel",
            "reproduced" if et.share >= share_bar else "not reproduced",
            f"reproduced if the largest share exceeds 1.5x an even split ({100 * share_bar:.0f} %)",
        ),
    ]
    return s


def section_slopes(paths, out: Path, quick: bool, seed: int) -> Section:
    """Seed 001, 4.3: forms learned on flat, uphill and downhill, each replayed on each terrain."""
    from analysis.pictures import draw_form_strip
    from analysis.slopes import plot_slopes, slopes_study, slopes_table_rows
    from analysis.style import new_figure, save_figure

    st = slopes_study(paths["flat"].parent, runs=2 if quick else 3, seed=seed)
    s = Section("slopes", "Slopes: normal, ascending and descending forms (seed 001, 4.3, Fig. 10-11)")
    s.data = st
    terrains = list(st["terrains"])
    fig, axes = new_figure(12, 3.8, ncols=len(terrains))
    plot_slopes(st, axes)
    save_figure(fig, out / "slopes_travel.png")
    s.figures.append(
        (
            "slopes_travel.png",
            "Cumulative travel along the slope (mm) of each learned form replayed "
            "in PyBullet for 20 steps, one panel per terrain.",
        )
    )
    fig, axes = new_figure(10, 2.3 * len(terrains), nrows=len(terrains))
    from analysis.forms import form_travels
    from lab.formats.reward_db import read

    for ax, t in zip(np.atleast_1d(axes), terrains, strict=True):
        f = st["forms"][t]
        db = read(paths[t])
        draw_form_strip("caterpillar", f["motion_form"], form_travels(db, f["motion_form"]), ax)
        ax.set_title(f"{f['type']} form (learned {t}): {_fmt(f['motion_form'])}", fontsize=10, loc="left")
    save_figure(fig, out / "slopes_forms.png")
    s.figures.append(
        ("slopes_forms.png", "The three learned forms; travel per step from their own terrain's database.")
    )
    rows = slopes_table_rows(st)
    if rows:
        header = list(rows[0].keys())
        s.tables.append(
            (
                "20-step replay of every form on every terrain",
                header,
                [[f"{v:.2f}" if isinstance(v, float) else str(v) for v in r.values()] for r in rows],
            )
        )
    forms = {t: tuple(st["forms"][t]["motion_form"]) for t in terrains}
    distinct = len(set(forms.values()))
    v = st["verdicts"]
    tab = st["table"]
    s.text = (
        "; ".join(
            f"on {t} the best replayed form is the one learned on {v[t]['best_form_terrain']} "
            f"({v[t]['best_mm_per_step']:.2f} mm/step; own form {v[t]['own_mm_per_step']:.2f})"
            for t in terrains
        )
        + "."
    )
    devs = [
        abs(c["mm_per_step"] - c["predicted_mm_per_step"]) / abs(c["predicted_mm_per_step"])
        for row in tab.values()
        for c in row.values()
        if c["predicted_mm_per_step"]
    ]
    close = [t for t in terrains if abs(v[t]["margin_mm_per_step"]) < 0.05 * abs(v[t]["best_mm_per_step"])]
    s.data["replay_vs_database_max_relative_difference"] = max(devs) if devs else 0.0
    s.text += (
        f"\n\nEach cell is one deterministic 20-step replay; replayed travel differs from the database's prediction "
        f"for the same sequence by up to {100 * max(devs):.0f} %. "
        + (
            f"On {', '.join(close)} the top two forms are within 5 % of each other, less than that difference, so "
            "the ranking there is not a robust finding."
            if close
            else "Every terrain's winner leads by more than 5 %."
        )
    )
    slip = tab["downhill"]["uphill"]["travel_mm"]
    s.claims += [
        Claim(
            "seed 001, 4.3",
            "each environment yields its own optimal form",
            "3 different forms",
            f"{distinct} different forms ({', '.join(_fmt(f) for f in forms.values())})",
            "reproduced" if distinct == 3 else ("partly" if distinct == 2 else "not reproduced"),
            "reproduced if flat, uphill and downhill learn 3 different forms",
        ),
        Claim(
            "seed 001, 4.3",
            "the ascending form is best uphill",
            "best of 3 in Fig. 11a",
            f"best: form learned on {v['uphill']['best_form_terrain']} ({v['uphill']['best_mm_per_step']:.2f} mm/step; "
            f"own form {v['uphill']['own_mm_per_step']:.2f})",
            "reproduced" if v["uphill"]["own_form_best"] else "not reproduced",
            "20-step replay in PyBullet; reproduced if no other form travels further uphill",
        ),
        Claim(
            "seed 001, 4.3",
            "the descending form is best downhill",
            "best of 3 in Fig. 11b",
            f"best: form learned on {v['downhill']['best_form_terrain']} "
            f"({v['downhill']['best_mm_per_step']:.2f} mm/step; own form {v['downhill']['own_mm_per_step']:.2f})",
            "reproduced" if v["downhill"]["own_form_best"] else "not reproduced",
            "20-step replay in PyBullet; reproduced if no other form travels further downhill",
        ),
        Claim(
            "seed 001, 4.3",
            "the descending form slips back on the uphill",
            "negative travel in Fig. 11a",
            f"{slip:.1f} mm after 20 steps",
            "reproduced" if slip < 0 else "not reproduced",
            "reproduced if the downhill form's 20-step travel uphill is negative",
        ),
    ]
    return s


def section_planar(paths, out: Path, quick: bool, seed: int, cat_mm: float | None) -> list[Section]:
    """Seed 001, 5.1-5.2: the starfish's x and y forms, the weighting rule and the heading sweep."""
    from analysis.forms import form_travels
    from analysis.pictures import draw_form_strip
    from analysis.planar import heading_sweep, planar_study, plot_headings, plot_trajectories
    from analysis.style import new_figure, save_figure
    from lab.formats.reward_db import read

    st = planar_study(paths["starfish"], runs=2 if quick else 3, seed=seed)
    cases = {c["name"]: c for c in st["cases"]}
    x, y = cases["+x"], cases["+y"]
    a = Section("starfish", "Starfish: advancing in x and y (seed 001, 5.1, Fig. 13-15)")
    a.data = {k: v for k, v in st.items() if k != "cases"} | {"x": x, "y": y}
    db = read(paths["starfish"])
    fig, axes = new_figure(11, 4.2, ncols=2)
    for ax, c in zip(axes, (x, y), strict=True):
        draw_form_strip(db.robot, c["motion_form"], form_travels(db, c["motion_form"], "dx" if c is x else "dy"), ax)
        ax.set_title(f"{c['name']} form {_fmt(c['motion_form'])}", fontsize=10, loc="left")
    save_figure(fig, out / "starfish_forms.png")
    if not quick:
        name = _gif(out, "starfish_motion.gif", paths["starfish"], x["motion_form"])
        a.figures.append((name, f"The +x form {_fmt(x['motion_form'])} executed in PyBullet for 10 steps (real time)."))
    a.figures.append(
        (
            "starfish_forms.png",
            "The learned +x and +y forms (top view; triangles: leg raised / "
            "lowered); travel per step along x resp. y (mm).",
        )
    )
    rows = [
        [
            c["name"],
            _fmt(c["motion_form"]),
            f"{c['predicted_mm_per_step']:.2f}",
            f"{c['mm_per_step']:.2f}",
            f"{c['direction_deg']:.1f}",
        ]
        for c in st["cases"]
    ]
    a.tables.append(
        (
            "Learned forms replayed for 20 steps in PyBullet",
            [
                "reward",
                "motion form",
                "database mm/step",
                "replayed mm/step (along the aim)",
                "direction reached (deg)",
            ],
            rows,
        )
    )
    ratio = x["mm_per_step"] / cat_mm if cat_mm else float("nan")
    diff = abs(x["mm_per_step"] - y["mm_per_step"]) / max(abs(x["mm_per_step"]), 1e-9)
    # the symmetry on the database itself: the +x form turned by 90 degrees, scored on mean dy
    rot = st.get("rotated_x_form")
    rot_mm = 0.0
    if rot:
        rot_mm = float(np.mean([db.mean["dy"][p, q] for p, q in zip(rot, [*rot[1:], rot[0]], strict=True)]))
    y_db = float(y["predicted_mm_per_step"])
    share = rot_mm / y_db if y_db else 0.0
    a.data["rotated_x_form_dy_mm_per_step"] = rot_mm
    a.data["rotated_x_form_share_of_y_form"] = share
    if st["y_form_is_rotated_x_form"]:
        sym_verdict, sym_ours = (
            "reproduced",
            f"{_fmt(y['motion_form'])} = {_fmt(x['motion_form'])} turned by 90 deg",
        )
    else:
        sym_verdict = "partly" if share >= 0.97 else "not reproduced"
        sym_ours = (
            f"learned {_fmt(x['motion_form'])} (x) and {_fmt(y['motion_form'])} (y) differ; the x form turned by "
            f"90 deg ({_fmt(rot) if rot else '-'}) makes {rot_mm:.2f} mm/step in y, {100 * share:.1f} % of the "
            "y form's"
        )
    a.claims += [
        Claim(
            "seed 001, 5.1",
            "the +y form is the +x form turned by 90 degrees",
            "same form rotated",
            sym_ours,
            sym_verdict,
            "reproduced if the learned forms map onto each other by the robot's rotate_90 posture map; partly if "
            "the turned x form reaches 97 % of the y form's travel in the database (near-optimal ties)",
        ),
        Claim(
            "seed 001, 5.1",
            "x and y performance almost the same",
            "Fig. 14: same curves",
            f"{x['mm_per_step']:.2f} vs {y['mm_per_step']:.2f} mm/step replayed",
            "reproduced" if diff < 0.1 else "partly",
            "reproduced within 10 %",
        ),
        Claim(
            "seed 001, 5.1",
            "starfish travel per step",
            "about 9.0 mm/step",
            f"{x['mm_per_step']:.2f} mm/step",
            verdict_close(x["mm_per_step"], PAPER["star_mm"], 0.25),
            "reproduced within 25 % (replayed, +x)",
        ),
        Claim(
            "seed 001, 5.1",
            "the starfish is twice as fast as the caterpillar",
            "9.0 / 4.3 = 2.1x",
            f"{ratio:.2f}x",
            verdict_close(ratio, PAPER["star_mm"] / PAPER["cat_mm"], 0.2),
            "reproduced within 20 % of the paper's ratio (replayed starfish vs the caterpillar's learned form on "
            "its database)",
        ),
    ]
    b = Section("weighting", "Planar motion by reward manipulation (seed 001, 5.2, Fig. 16)")
    sweep = heading_sweep(paths["starfish"], step_deg=45 if quick else 15, runs=2 if quick else 3, seed=seed)
    b.data = {"cases": [c for c in st["cases"] if c["name"].startswith("w=")], "sweep": sweep}
    name = _fig(out, "weighting_trajectories.png", lambda ax: plot_trajectories(st, ax), width=6.5, height=6.5)
    b.figures.append(
        (
            name,
            "20-step trajectories in PyBullet of the forms learned on rx, ry and the weighting rule "
            "(w = +0.5, -0.5); dotted: the database's prediction; dashed: the aimed directions.",
        )
    )
    name = _fig(
        out,
        "weighting_headings.png",
        lambda ax: plot_headings(sweep, ax),
        width=6.5,
        height=6.5,
        subplot_kw={"projection": "polar"},
    )
    b.figures.append(
        (
            name,
            "Heading form cos(theta) rx + sin(theta) ry: aimed heading (open) and direction "
            "reached in PyBullet (filled), radius = speed (mm/step).",
        )
    )
    sm = sweep["summary"]
    b.text = (
        f"Aimed headings every {45 if quick else 15} degrees: mean absolute error {sm['mean_abs_error_deg']:.1f} deg, "
        f"largest {sm['max_abs_error_deg']:.1f} deg, {sm['within_15_deg']} of {len(sweep['headings'])} within 15 deg, "
        f"{sm['distinct_forms']} distinct forms."
    )
    for c in b.data["cases"]:
        err = abs(c["error_deg"])
        b.claims.append(
            Claim(
                "seed 001, 5.2",
                f"weighting rule {c['name']} steers towards {c['aimed_deg']:.0f} deg",
                "roughly there (Fig. 16)",
                f"{c['direction_deg']:.1f} deg ({c['error_deg']:+.1f})",
                "reproduced" if err <= 15 else ("partly" if err <= 30 else "not reproduced"),
                "reproduced within 15 deg of the aim, partly within 30 deg",
            )
        )
    n = len(sweep["headings"])
    b.claims.append(
        Claim(
            "seed 001, 5.2",
            "reward manipulation generates planar motions in any direction",
            "45 and 225 deg shown",
            f"{sm['within_15_deg']} of {n} aimed headings reached within 15 deg",
            "reproduced"
            if sm["within_15_deg"] >= 0.75 * n
            else ("partly" if sm["within_15_deg"] >= 0.5 * n else "not reproduced"),
            "reproduced if at least 3/4 of the headings are reached within 15 deg",
        )
    )
    return [a, b]


def section_alpha(paths, out: Path, quick: bool, seed: int) -> Section:
    """Seed 002, 3.1 / Fig. 10: steps to converge vs learning rate."""
    from analysis.studies import alpha_study, plot_alpha_box

    st = alpha_study(paths["flat"], runs=20, seed=seed, quick=quick)
    s = Section("alpha", "Learning rate and convergence (seed 002, 3.1, Fig. 10)")
    s.data = st
    name = _fig(out, "alpha_box.png", lambda ax: plot_alpha_box(st, ax), width=7, height=4.2)
    s.figures.append(
        (
            name,
            f"Learning steps until the accumulated-Q perturbation stays under {st['threshold']:g} "
            f"for {st['window']} points in a row, {st['runs']} runs per learning rate.",
        )
    )
    med = {p["alpha"]: p["median"] for p in st["per_alpha"]}
    best = min(med, key=med.get)
    s.tables.append(
        (
            "Steps to converge",
            ["alpha", "median", "q1", "q3", "censored runs", "runs ending in Q*'s form"],
            [
                [
                    f"{p['alpha']:g}",
                    f"{p['median']:.0f}",
                    f"{p['q1']:.0f}",
                    f"{p['q3']:.0f}",
                    str(p["censored"]),
                    str(p["q_star_runs"]),
                ]
                for p in st["per_alpha"]
            ],
        )
    )
    s.claims.append(
        Claim(
            "seed 002, 3.1",
            "convergence is fastest at a learning rate of 0.5",
            "alpha 0.5 fastest",
            f"fastest median at alpha {best:g} ({med[best]:.0f} steps)",
            "reproduced" if best == PAPER["alpha_best"] else "not reproduced",
            "median steps to converge on caterpillar-flat.h5 (a different task from seed 002's lamp robot)",
        )
    )
    return s


def section_two_mode(out: Path, quick: bool, seed: int) -> Section:
    """Seed 000, Fig. 3: two-mode Q-learning vs Q-learning on the grid world."""
    from analysis.studies import plot_two_mode, two_mode_study

    st = two_mode_study(seed=seed, quick=quick)
    s = Section("two_mode", "Two-mode Q-learning on the grid world (seed 000, Fig. 3)")
    s.data = st
    name = _fig(out, "two_mode.png", lambda ax: plot_two_mode(st, ax), width=6.5, height=4.2)
    s.figures.append((name, "Convergence ratio Q / Q* (averaged over state-actions) after 300, 1000 and 3000 trials."))
    rows = []
    better = 0
    points = _two_mode_points(st)
    n = int(st["iterations"])
    for k, (t, q, tm) in enumerate(points):
        se = math.hypot(st["q"]["std"][k], st["two_mode"]["std"][k]) / math.sqrt(n)
        z = (tm - q) / se if se > 0 else 0.0
        better += z > 2
        rows.append(
            [
                str(t),
                f"{q:.4f} +/- {st['q']['std'][k]:.4f}",
                f"{tm:.4f} +/- {st['two_mode']['std'][k]:.4f}",
                f"{tm - q:+.4f} ({z:+.1f} SE)",
                "yes" if z > 2 else "no",
            ]
        )
    s.data["difference_in_standard_errors"] = [float(r[3].split("(")[1].split()[0]) for r in rows]
    s.tables.append(
        (
            f"Convergence ratio (mean +/- std over {n} iterations)",
            ["trials", "Q-learning", "two-mode", "difference", "two-mode better"],
            rows,
        )
    )
    s.text = (
        "Both learners use Boltzmann action selection on the same 17 x 17 grid (layout in lab/gridworld.py); the "
        "convergence ratio is Q / Q* per state-action, averaged. 'Better' needs a difference of more than two "
        "standard errors."
    )
    s.claims.append(
        Claim(
            "seed 000, 3",
            "two-mode Q-learning converges better than Q-learning",
            "better at 300, 1000 and 3000 trials",
            f"better at {better} of {len(points)} trial counts",
            "reproduced" if better == len(points) else ("partly" if better else "not reproduced"),
            "mean ratio higher by more than 2 standard errors of the difference, per trial count",
        )
    )
    return s


def _two_mode_points(st: dict) -> list[tuple[int, float, float]]:
    """(trials, Q-learning ratio, two-mode ratio) from a two_mode_study dict."""
    return [
        (int(t), float(q), float(tm))
        for t, q, tm in zip(st["trials"], st["q"]["mean"], st["two_mode"]["mean"], strict=True)
    ]


def reproduce(
    out: Path, *, db_dir: Path | None = None, quick: bool = False, seed: int = 0, progress: bool = True
) -> dict:
    """Run every section and write the report into ``out``; return summary.json's content."""
    import sys

    from lab import __version__

    t0 = time.perf_counter()
    db_dir = Path(db_dir) if db_dir is not None else default_db_dir()
    paths = check_db_dir(db_dir)
    from lab.formats.reward_db import verify

    for p in paths.values():
        rep = verify(p)
        if not rep.ok:
            raise QlabError(f"{p.name} does not verify ({rep.problems[0]}); rebuild it with qlab build --preset paper")
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise QlabError(f"--out {out} exists and is not a folder")
    out.mkdir(parents=True, exist_ok=True)

    def say(msg):
        if progress:
            print(f"[{time.perf_counter() - t0:6.1f} s] {msg}", file=sys.stderr, flush=True)

    sections: list[Section] = []

    def run(label, fn):
        say(label)
        t = time.perf_counter()
        res = fn()
        for r in res if isinstance(res, list) else [res]:
            r.seconds = time.perf_counter() - t
            sections.append(r)
        return res

    adv = run("caterpillar learning curves", lambda: section_advancement(paths, out, quick, seed))
    run("motion forms", lambda: section_forms(paths, out, quick, seed))
    run("slopes (learn, replay 3 x 3 in PyBullet)", lambda: section_slopes(paths, out, quick, seed))
    run(
        "starfish and the weighting rule (learn, replay)",
        lambda: section_planar(paths, out, quick, seed, adv.data["mm_per_step"]),
    )
    run("learning-rate study", lambda: section_alpha(paths, out, quick, seed))
    run("two-mode Q-learning on the grid world", lambda: section_two_mode(out, quick, seed))
    meta = {
        "out": out,
        "intro": "Every experiment of the seed papers, run on qlab's shipped reward databases: learning happens "
        "off-line on the databases; every learned motion form is then executed again in PyBullet. The "
        "robots are URDF models built from the paper's servo modules, not the paper's robots, so "
        "absolute distances are ours; verdicts compare like with like and state their rule.",
        "provenance": f"qlab {__version__}; databases from {db_dir.name}/ ("
        + ", ".join(f"{p.name}" for p in paths.values())
        + f"); seed {seed}; {'quick' if quick else 'full'} run; "
        f"{time.perf_counter() - t0:.0f} s.",
        "quick": quick,
        "seed": seed,
        "seconds": time.perf_counter() - t0,
    }
    summary = write_report(sections, out, meta)
    say(f"wrote {out / 'index.html'} and summary.json")
    return summary
