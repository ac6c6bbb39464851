"""The calibrated robots: what was fitted to the paper's caterpillar, and what was held out.

Read from the calibration record that the robot files carry (``qlab calibrate`` wrote it): the
targets with their residuals, the fitted parameters (and which sit at the edge of their range),
how much each parameter moves the optimum, and every held-out claim with our number beside the
paper's. Nothing here is judged again: the held-out claims that the report's rules test are in
the sections above, on the databases built from these robots.
"""

from __future__ import annotations

from qlab.analysis.report import SECTIONS, Context, Section
from qlab.paper import HARA


def _agrees(h: dict) -> str:
    """Whether a calibration claim holds: the record's yes / no, or a number's distance from the paper's."""
    if "holds" in h:
        return "yes" if h["holds"] else "no"
    ours, paper = h.get("ours"), h.get("paper")
    if isinstance(ours, int | float) and isinstance(paper, int | float) and paper:
        return f"{100 * (ours - paper) / abs(paper):+.0f} % off"
    return "-"


def _fmt(v) -> str:
    if isinstance(v, dict):
        return ", ".join(f"{k} {_fmt(x)}" for k, x in v.items())
    if isinstance(v, float):
        return f"{v:.3g}"
    if isinstance(v, list | tuple):
        return "-".join(str(x) for x in v)
    return str(v)


@SECTIONS.add("calibration", order=5)
def build(ctx: Context) -> Section:
    """Targets and residuals, fitted values, sensitivity, held-out claims."""
    from qlab.calibration import load_record

    rec = load_record("caterpillar")
    stages = [*rec.get("earlier_stages", []), rec]  # a fit in stages: each stage's record, the last one last
    s = Section("calibration", f"The calibrated robots: fitted on the caterpillar, the rest held out ({HARA.tag})")
    edge = {name for st in stages for name in st.get("at_range_edge", [])}
    s.tables.append(
        (
            "Fitted targets (caterpillar on flat carpet), after each stage of the fit, as the fit evaluated them "
            "(its own tables, one repeat of each transition; the shipped databases' numbers are the claims')",
            ["stage", "target", "paper", "model", "residual"],
            [
                [
                    str(k),
                    r["target"],
                    _fmt(r["want"]) if "want" in r else "the best cycle",
                    _fmt(r["model"]) + (f" (best cycle: {_fmt(r['best'])})" if "best" in r else ""),
                    f"{r['residual']:.3f}",
                ]
                for k, st in enumerate(stages, 1)
                for r in st["residuals"]
            ],
        )
    )
    rows = []
    for k, st in enumerate(stages, 1):
        free = {f["name"]: f for f in st["free"]}
        for name, value in st["fitted"].items():
            unit = free.get(name, {}).get("unit", "")
            rows.append(
                [
                    str(k),
                    name,
                    f"{value:.4g}",
                    {"1": "-", "": "-"}.get(unit, unit),
                    f"{free.get(name, {}).get('low', '')} - {free.get(name, {}).get('high', '')}",
                    "yes" if name in edge else "no",
                ]
            )
    s.tables.append(
        (
            "Fitted parameters (the starfish uses the same servo and carpet; a later stage holds the earlier fits)",
            ["stage", "parameter", "fitted", "unit", "range", "at the edge of its range"],
            rows,
        )
    )
    s.tables.append(
        (
            "Sensitivity: the best cycle's travel when one parameter moves to the ends of its probe",
            ["parameter", "fitted", "probe values", "best cycles there", "optimum change"],
            [
                [
                    p["parameter"],
                    f"{p['fitted']:.3g} {p.get('unit', '') if p.get('unit') != '1' else ''}".rstrip(),
                    ", ".join(f"{pt['value']:.3g}" for pt in p["points"]),
                    ", ".join(_fmt(pt["best_cycle"]) for pt in p["points"]),
                    ", ".join(f"{c:+.1f} %" for c in p["optimum_change_pct"]),
                ]
                for p in rec["sensitivity"]
            ],
        )
    )
    before = rec.get("held_out_before", {})

    def unit(h) -> str:
        return f" {h['unit']}" if h.get("unit") not in ("cycle", "form", None) else ""

    s.tables.append(
        (
            "Every claim beside the paper's number (fitted ones marked; the others were held out of the fit), "
            "on the converged numerics and before them (the bristle pile at 1/480 s, fitted with it)",
            ["claim", "paper", "ours", "agrees", "before: on the bristle pile", "fitted or held out"],
            [
                [
                    h["claim"],
                    _fmt(h["paper"]) + unit(h),
                    _fmt(h["ours"]) + unit(h),
                    _agrees(h),
                    (_fmt(before[h["claim"]]["ours"]) + unit(h)) if h["claim"] in before else "-",
                    "fitted" if h.get("fitted") else "held out",
                ]
                for h in rec.get("held_out", [])
            ],
        )
    )
    how = "; ".join(
        (f"stage {k}: " if len(stages) > 1 else "")
        + f"{', '.join(st['fitted'])} by {st['method']} ({st['evaluations']} evaluations, "
        f"{st['search_seconds'] / 60:.0f} min)"
        for k, st in enumerate(stages, 1)
    )
    s.text = (
        "The carpet contact is rigid Coulomb friction at 1/960 s, the one model studied whose numbers converge "
        "as the step shrinks (the earlier bristle pile did not; its numbers are the 'before' column below). The "
        "free parameters are the carpet's friction, the servo's dead band, and the servo's finite stiffness and "
        "damping under load; everything "
        "else of the robots is their geometry, the servo's catalogue numbers and an estimate of its rotor's "
        "inertia reflected through the gears (the calibration page of the docs gives each number's source and "
        "range). Only the caterpillar on flat "
        "carpet was fitted (its Type D speed and Type D being the best cycle); the slopes, the starfish and the "
        f"learning claims are predictions. The fit{', in stages' if len(stages) > 1 else ''}: {how}. In the fit's "
        "own last evaluation the best cycle of the fitted model is "
        f"{_fmt(rec['best_cycle'])} at {rec['best_mm_per_step']:.2f} mm/step (one repeat; the shipped database, "
        "built with the fitted numbers and more repeats, gives the claims' figures)."
        + (f" At the edge of its range: {', '.join(sorted(edge))}." if edge else "")
    )
    s.data = {k: v for k, v in rec.items() if k not in ("history", "world")}
    return s
