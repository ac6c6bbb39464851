"""The report page and ``summary.json``: claims table, verdict words, sections, references, provenance."""

from __future__ import annotations

import base64
import html
import json
import math
import re
from pathlib import Path

import numpy as np
from qlab.analysis.report.claims import CONFIDENCE_MIN, NULL_MAX, VERDICTS
from qlab.paper import PAPERS

CSS = """
body{font-family:system-ui,-apple-system,Segoe UI,Roboto,sans-serif;max-width:1180px;margin:2em auto;padding:0 1em;
color:#222;line-height:1.45} h1{font-size:1.6em} h2{border-bottom:1px solid #ccc;padding-bottom:.2em;margin-top:2em}
table{border-collapse:collapse;margin:1em 0;font-size:.9em;width:100%;table-layout:auto}
td,th{border:1px solid #ccc;padding:.3em .5em;vertical-align:top;overflow-wrap:break-word}
table.claims td:first-child{white-space:nowrap} table.claims td:nth-child(5),table.claims td:nth-child(6){width:5.5em}
th{background:#f3f3f3;text-align:left} caption{caption-side:top;text-align:left;font-weight:600;padding:.3em 0}
figure{margin:1em 0} img{max-width:100%;border:1px solid #eee} figcaption{font-size:.9em;color:#555}
.v-reproduced{background:#e6f4e6} .v-partly{background:#fff6d6} .v-differs,.v-not{background:#fbe3e3}
.v-uninformative{background:#eeeeee} .v-inconclusive{background:#e8eefb} td.num{text-align:right;white-space:nowrap}
code{background:#f5f5f5;padding:0 .2em} footer{margin-top:3em;font-size:.85em;color:#555}
dl.verdicts dt{font-weight:600} dl.verdicts dd{margin:0 0 .4em 1.2em}
.claims-grid{display:grid;grid-template-columns:minmax(0,1fr) 13em;gap:1em;align-items:start}
table.claims td:nth-child(7){width:34%} table.claims td:nth-child(2){width:14%}
.claims-grid aside{font-size:.85em}
@media (max-width:900px){.claims-grid{grid-template-columns:minmax(0,1fr)}}
p.found{font-size:1.05em;background:#f7f7f7;padding:.6em .8em;border-left:4px solid #888}
"""


def findings(claims) -> list[str]:
    """The report's opening: what reproduces, what does not and why, what cannot be decided, with counts."""
    by: dict[str, list] = {}
    for c in claims:
        by.setdefault(c.verdict, []).append(c)

    def names(cs, k=4):
        shown = "; ".join(c.claim for c in cs[:k])
        return shown + (f"; and {len(cs) - k} more" if len(cs) > k else "")

    ok = by.get("reproduced", []) + by.get("partly", [])
    miss = by.get("not reproduced", []) + by.get("differs", [])
    undecided = ("inconclusive", "uninformative", "not run in quick mode")
    open_ = [c for v in undecided for c in by.get(v, [])]
    out = [
        f"Of {len(claims)} claims of the papers, {len(by.get('reproduced', []))} reproduce and "
        f"{len(by.get('partly', []))} partly" + (f": {names(ok)}." if ok else ".")
    ]
    if miss:
        why = "; ".join(f"{c.claim} ({c.reason})" if c.reason else c.claim for c in miss[:3])
        more = f"; {len(miss) - 3} more in the table" if len(miss) > 3 else ""
        out.append(f"{len(miss)} do not, each for a measured reason: {why}{more}.")
    else:
        out.append("None is contradicted by our data.")
    if open_:
        kinds = ", ".join(f"{len(by[v])} {v}" for v in undecided if by.get(v))
        out.append(f"{len(open_)} cannot be decided here ({kinds}): {names(open_, 3)}.")
    else:
        out.append("Every claim could be decided on the samples we have.")
    return out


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


def _e(x) -> str:
    return html.escape(str(x))


def _img_tag(path: Path, caption: str) -> str:
    data = base64.b64encode(path.read_bytes()).decode()
    mime = "image/gif" if path.suffix == ".gif" else "image/png"
    return (
        f'<figure><img alt="{_e(caption)}" src="data:{mime};base64,{data}">'
        f'<figcaption>{_e(caption)} <a href="{_e(path.name)}">{_e(path.name)}</a></figcaption></figure>'
    )


def _table(caption: str, header: list[str], rows: list[list[str]]) -> str:
    def cell(c):
        s = str(c)
        num = re.fullmatch(r"[+-]?\d+(\.\d+)?( %)?", s.strip()) is not None
        return f"<td class='num'>{_e(s)}</td>" if num else f"<td>{_e(s)}</td>"

    head = "".join(f"<th>{_e(h)}</th>" for h in header)
    body = "".join("<tr>" + "".join(cell(c) for c in r) + "</tr>" for r in rows)
    cap = f"<caption>{_e(caption)}</caption>" if caption else ""
    return f"<table>{cap}<thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>"


def _pct(x) -> str:
    return "-" if x is None else f"{100 * x:.0f} %"


def _effect_text(c) -> str:
    """An effect claim's interval, its sample and the sample 80 % power would need."""
    lo, hi = c.ci95
    need = f", {c.n_needed} needed for 80 % power at the paper's effect" if c.n_needed else ""
    return _e(f"effect 95 % interval [{lo:+.3g}, {hi:+.3g}], n = {c.n}{need}")


def render_html(sections, meta: dict, out: Path) -> str:
    """The self-contained page."""
    claims = [c for s in sections for c in s.claims]
    rows = "".join(
        f'<tr class="v-{_e(c.verdict.split()[0])}"><td>{_e(c.source)}</td><td>{_e(c.claim)}</td>'
        f"<td>{_e(c.paper)}</td><td>{_e(c.ours)}</td>"
        f"<td class='num'>{_pct(c.null_pass_rate)}</td><td class='num'>{_pct(c.confidence)}</td>"
        f"<td><b>{_e(c.verdict)}</b>"
        + (f"<br><i>{_e(c.reason)}</i>" if c.reason else "")
        + (f"<br>{_effect_text(c)}" if c.ci95 is not None else "")
        + f"<br><small>{_e(c.rule)}"
        + (f"<br>null: {_e(c.null_model)}" if c.null_model else "")
        + "</small></td></tr>"
        for c in claims
    )
    counts = {v: sum(c.verdict == v for c in claims) for v in VERDICTS}
    words = "".join(f"<dt>{_e(k)}</dt><dd>{_e(v)}</dd>" for k, v in VERDICTS.items())
    refs = "".join(f"<li>{_e(p.tag)} {_e(p.citation)} <small>({_e(p.topic)})</small></li>" for p in PAPERS.values())
    dbs = "".join(
        f"<li>{_e(n)}: <code>{_e(d['sha256'])}</code>; {_e(_numerics(d.get('numerics')))}; "
        f"{_e(_history(d.get('history')))}</li>"
        for n, d in meta["databases"].items()
    )
    vers = ", ".join(f"{k} {v}" for k, v in meta["versions"].items())
    out_html = [
        "<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'>",
        "<meta name='viewport' content='width=device-width, initial-scale=1'>",
        "<title>qlab reproduce report</title>",
        "<link rel='icon' href='data:,'>",  # self-contained: no favicon request
        f"<style>{CSS}</style></head><body>",
        "<h1>qlab: reproducing reward-database Q-learning in simulation</h1>",
        "<p>Every experiment of the papers below, run on qlab's reward databases: learning happens off-line on the "
        "databases, and learned motion forms are executed again in PyBullet. The robots are URDF models built from "
        "the papers' servo modules, not the papers' robots, so absolute distances are ours. Every verdict comes from "
        "a rule stated beside it, run also on null data that carry no signal and on bootstrap resamples of our "
        "repeats.</p>",
        "<p class='found'>" + " ".join(_e(x) for x in findings(claims)) + "</p>",
        "<h2 id='claims'>The papers' claims beside ours</h2>",
        "<p>" + ", ".join(f"{n} {_e(v)}" for v, n in counts.items() if n) + ".</p>",
        "<div class='claims-grid'>",
        "<table class='claims'><thead><tr><th>source</th><th>claim</th><th>paper</th><th>ours</th>"
        "<th>null pass rate</th><th>bootstrap confidence</th><th>verdict and rule</th></tr></thead>"
        f"<tbody>{rows}</tbody></table>",
        f"<aside><b>What the verdicts mean</b> (null pass rate at most {100 * NULL_MAX:.0f} %, "
        f"confidence at least {100 * CONFIDENCE_MIN:.0f} % for 'reproduced'; {meta['null_draws']} draws each)"
        f"<dl class='verdicts'>{words}</dl></aside></div>",
    ]
    for s in sections:
        out_html.append(f"<h2 id='{_e(s.key)}'>{_e(s.title)}</h2>")
        if s.text:
            out_html.extend(f"<p>{_e(p)}</p>" for p in s.text.split("\n\n"))
        for caption, header, trs in s.tables:
            out_html.append(_table(caption, header, trs))
        for name, caption in s.figures:
            out_html.append(_img_tag(out / name, caption))
        if s.seconds:  # a section built as several parts says it once, after its last part
            out_html.append(f"<p><small>computed in {s.seconds:.1f} s</small></p>")
    out_html += [
        f"<h2 id='references'>References</h2><ul>{refs}</ul>",
        f"<footer><p>Made by <code>{_e(meta['command'])}</code> ({'quick' if meta['quick'] else 'full'} run, seed "
        f"{meta['seed']}, {meta['seconds']:.0f} s) at git commit <code>{_e(meta['git_commit'])}</code>.</p>"
        f"<p>Databases (sha256):</p><ul>{dbs}</ul><p>{_e(vers)}</p></footer>",
        "</body></html>",
    ]
    return "\n".join(out_html)


def _numerics(check) -> str:
    """One line on a database's stored numerics check."""
    if not check:
        return "numerics not checked"
    verdict = "meets" if check.get("passes") else "does not meet"
    return (
        f"numerics check at half the step and twice the iterations {verdict} the criterion: median transition "
        f"{check['transition_error_se']:.2f} standard errors of its mean, worst of the ten best cycles "
        f"{check['cycle_error_pct']:.2f} %"
    )


def _history(check) -> str:
    """One line on a database's stored history check."""
    if not check:
        return "history not checked"
    from qlab.formats.history import HistoryCheck

    parts = []
    for m in HistoryCheck.from_dict(check).measures:
        share = f"{100 * m.variance_share:.0f} %" if m.variance_share == m.variance_share else "n/a"
        parts.append(
            f"{m.flagged} of {m.tested} transitions' {m.measure} depend on the posture before them ({share} of the "
            f"within-transition variance), {m.multimodal} have two regimes"
        )
    return "history check: " + "; ".join(parts)


def write_report(sections, out: Path, meta: dict) -> dict:
    """Write index.html and summary.json into ``out``; return the summary."""
    summary = {
        "meta": meta,
        "verdict_words": VERDICTS,
        "findings": findings([c for s in sections for c in s.claims]),
        "claims": [c.to_dict() for s in sections for c in s.claims],
        "sections": {
            s.key: {"title": s.title, "seconds": s.seconds, "data": s.data, "figures": [n for n, _ in s.figures]}
            for s in sections
        },
    }
    summary = finite_json(summary)
    (out / "summary.json").write_text(json.dumps(summary, indent=1, sort_keys=True))
    (out / "index.html").write_text(render_html(sections, meta, out))
    return summary
