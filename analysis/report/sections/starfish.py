"""[Hara] 5.1-5.2: the starfish advancing in x and y, and planar motion by the weighting rule.

Rules, on the starfish database (learned consensus forms, database means, whole cycles):

- ``y_is_rotated_x``: the +y form is the +x form turned by 90 degrees (the robot's rotate_90 map);
- ``xy_same``: +x and +y travel per step within 10 % of each other;
- ``mm_per_step``: +x travel per step within 25 % of 9.0 mm (partly 50 %);
- ``ratio``: starfish / caterpillar travel per step within 20 % of 2.1 (partly 40 %);
- ``weighting_45`` / ``weighting_225``: the form learned on the weighting rule with w = +0.5 /
  -0.5 heads within 15 degrees of its aim (partly 30), dead-reckoned over whole cycles.

Null model: the starfish's transitions permuted (each keeps its dx, dy, dyaw), which destroys
the robot's symmetry and any structure of the table but keeps its scale.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
from qlab.analysis.report import SECTIONS, Context, Section
from qlab.analysis.report.claims import RULES as REGISTRY
from qlab.analysis.report.claims import Outcome, Rule, graded, rng_stream
from qlab.analysis.report.evidence import bootstrap, permuted, q_star_form, rotated
from qlab.offline.evaluation import format_form as fmt
from qlab.offline.evaluation import predict
from qlab.paper import HARA, HARA_RESULTS
from qlab.units import direction_deg, wrap_deg

NULL = "starfish rewards permuted among the 6561 transitions (each keeps its dx, dy, dyaw)"
WEIGHTS = (0.5, -0.5)


def dead_reckoned(t, form, min_steps: int = 20) -> tuple[float, float, float]:
    """(x, y, direction in degrees) after whole cycles of ``form`` (at least ``min_steps``), from the means."""
    f = tuple(form)
    n = -(-min_steps // len(f)) * len(f)
    x, y, _ = predict(t, [f[k % len(f)] for k in range(n + 1)])[-1]
    return float(x), float(y), direction_deg(x, y)


def aim_of(t, w: float) -> tuple[dict, float]:
    """Weights over measures of the weighting rule r = w rx + sgn(w) (1 - |w|) ry, and its aim (deg).

    rx and ry are normalised by their own scales (max |mean|), so the rule's effective aim in mm
    is atan2(b / sy, a / sx) (the scale-corrected aim).
    """
    a, b = w, math.copysign(1.0, w) * (1.0 - abs(w))
    sx, sy = float(np.nanmax(np.abs(t.mean["dx"]))), float(np.nanmax(np.abs(t.mean["dy"])))
    weights = {"dx": a / sx, "dy": b / sy}
    return weights, direction_deg(a / sx, b / sy)


def evidence(star, cat_mm: float, seed: int = 0) -> dict:
    """+x, +y and weighting-rule forms of a starfish table: the greedy cycles of Q* (what learning converges to)."""
    fx, mx = q_star_form(star, "dx")
    fy, my = q_star_form(star, "dy")
    ev = {"x_form": fx, "y_form": fy, "x_mm": mx, "y_mm": my, "rotated_x": rotated(fx, star.robot), "cat_mm": cat_mm}
    ev["numerical_error_pct"] = star.numerical_error_pct
    for w in WEIGHTS:
        weights, aim = aim_of(star, w)
        fw, _ = q_star_form(star, weights=weights)
        x, y, d = dead_reckoned(star, fw)
        ev[f"w{w:+g}"] = {"form": fw, "aim": aim, "direction": d, "error": wrap_deg(d - aim)}
    return ev


def _t_rot(ev) -> Outcome:
    ok = ev["rotated_x"] is not None and ev["rotated_x"] == ev["y_form"]
    return Outcome(ok, f"+x {fmt(ev['x_form'])} turned: {fmt(ev['rotated_x'] or ())}; +y {fmt(ev['y_form'])}")


def _t_same(ev) -> Outcome:
    d = abs(ev["x_mm"] - ev["y_mm"]) / max(abs(ev["x_mm"]), 1e-9)
    return Outcome(d <= 0.10, f"{ev['x_mm']:.2f} vs {ev['y_mm']:.2f} mm/step ({100 * d:.1f} %)", d)


def _t_heading(w: float):
    def test(ev) -> Outcome:
        c = ev[f"w{w:+g}"]
        err = abs(c["error"])
        return Outcome(
            err <= 15,
            f"{fmt(c['form'])} heads {c['direction']:.0f} deg (aim {c['aim']:.0f}, {c['error']:+.0f})",
            err,
            partly=err <= 30,
        )

    return test


RULES = [
    Rule(
        "starfish.y_is_rotated_x",
        f"{HARA.tag} 5.1",
        "the +y form is the +x form turned by 90 degrees",
        "same form, rotated",
        "holds if the +y form equals the +x form under the robot's rotate_90 posture map (forms: Q*'s greedy cycles "
        "at the paper's gamma, which learning converges to)",
        _t_rot,
        NULL,
    ),
    Rule(
        "starfish.xy_same",
        f"{HARA.tag} 5.1",
        "x and y performance almost the same",
        "Fig. 14: same curves",
        "holds if +x and +y travel per step differ by at most 10 % (database means of Q*'s greedy cycles)",
        _t_same,
        NULL,
    ),
    Rule(
        "starfish.mm_per_step",
        f"{HARA.tag} 5.1",
        "starfish travel per step",
        "about 9.0 mm/step",
        "holds within 25 % of 9.0 mm/step, partly within 50 % (+x form = Q*'s greedy cycle, database means, whole "
        "cycles; both bands widened by the database's stored numerical error)",
        graded(lambda ev: ev["x_mm"], HARA_RESULTS["starfish_mm_per_step"], 0.25, unit="mm/step"),
        NULL,
    ),
    Rule(
        "starfish.ratio",
        f"{HARA.tag} 5.1",
        "the starfish is twice as fast as the caterpillar",
        "9.0 / 4.3 = 2.1x",
        "holds within 20 % of 2.1, partly within 40 % (Q*'s greedy cycles on the two flat databases; both bands "
        "widened by the starfish database's stored numerical error)",
        graded(lambda ev: ev["x_mm"] / ev["cat_mm"], HARA_RESULTS["starfish_over_caterpillar"], 0.20, unit="x"),
        NULL,
    ),
    *[
        Rule(
            f"weighting.w{w:+g}",
            f"{HARA.tag} 5.2",
            f"the weighting rule with w = {w:+g} steers towards its aim",
            "roughly there (Fig. 16: 45 and 225 deg aimed)",
            "holds if the form's dead-reckoned heading (Q*'s greedy cycle of the weighted reward; database means, "
            "whole cycles, >= 20 steps) is within 15 deg of the scale-corrected aim, partly within 30 deg",
            _t_heading(w),
            NULL,
        )
        for w in WEIGHTS
    ],
]


def _why_starfish(key: str):
    def why(ev) -> str:
        if key == "starfish.y_is_rotated_x":
            turned = fmt(ev["rotated_x"] or ())
            return f"the +x form {fmt(ev['x_form'])} turned by 90 deg is {turned}; the +y form is {fmt(ev['y_form'])}"
        if key == "starfish.xy_same":
            return f"+x travels {ev['x_mm']:.2f} and +y {ev['y_mm']:.2f} mm/step"
        if key == "starfish.mm_per_step":
            paper = HARA_RESULTS["starfish_mm_per_step"]
            off = 100 * (ev["x_mm"] - paper) / paper
            return f"the +x form travels {ev['x_mm']:.2f} mm/step, {off:+.0f} % against the paper's {paper}"
        if key == "starfish.ratio":
            return (
                f"starfish {ev['x_mm']:.2f} over caterpillar {ev['cat_mm']:.2f} mm/step = "
                f"{ev['x_mm'] / ev['cat_mm']:.2f}, "
                f"against the paper's {HARA_RESULTS['starfish_over_caterpillar']}"
            )
        c = ev[key.removeprefix("weighting.")]
        return (
            f"the form {fmt(c['form'])} heads {c['direction']:.0f} deg, {c['error']:+.0f} deg off its aim of "
            f"{c['aim']:.0f}"
        )

    return why


RULES = [replace(r, why=_why_starfish(r.key)) for r in RULES]


def _case(**change) -> dict:
    """Starfish evidence of the paper's robot (the +y form the +x form turned, 9 mm/step, aims met)."""
    ev = {"x_form": (0, 1), "y_form": (2, 3), "rotated_x": (2, 3), "x_mm": 9.0, "y_mm": 9.0, "cat_mm": 4.3}
    for w in WEIGHTS:
        aim = 45.0 if w > 0 else 225.0
        ev[f"w{w:+g}"] = {"form": (0, 1), "aim": aim, "direction": aim + 5, "error": 5.0}
    for k, v in change.items():
        if k.startswith("w"):
            ev[k] = ev[k] | {"error": v, "direction": ev[k]["aim"] + v}
        else:
            ev[k] = v
    return ev


_FAILS = {
    "starfish.y_is_rotated_x": {"rotated_x": (4, 5)},
    "starfish.xy_same": {"y_mm": 6.0},
    "starfish.mm_per_step": {"x_mm": 20.0},
    "starfish.ratio": {"cat_mm": 9.0},
    **{f"weighting.w{w:+g}": {f"w{w:+g}": 90.0} for w in WEIGHTS},
}
for _r in RULES:
    REGISTRY.add(_r, section="starfish", holds=_case, fails=lambda f=_FAILS[_r.key]: _case(**f))


@SECTIONS.add("starfish", order=40)
def build(ctx: Context) -> list[Section]:
    """+x / +y forms, symmetry, speed; the weighting rule and the heading sweep."""
    from qlab.analysis.forms import form_travels
    from qlab.analysis.pictures import draw_form_strip, strip_pitch
    from qlab.analysis.planar import heading_sweep, planar_study, plot_headings, plot_trajectories
    from qlab.analysis.style import new_figure
    from qlab.sim.replay import database_robot

    star, cat = ctx.tables["starfish"], ctx.tables["flat"]
    cat_mm = q_star_form(cat, "dx")[1]
    ours = evidence(star, cat_mm)
    ctx.progress("starfish: null controls and bootstrap")

    def nulls(n):
        rng = rng_stream(ctx.seed, "starfish:null")
        return [evidence(permuted(star, rng), cat_mm) for _ in range(n)]

    def boots(n):
        rng = rng_stream(ctx.seed, "starfish:boot")
        out = []
        for _ in range(n):
            out.append(evidence(bootstrap(star, rng), q_star_form(bootstrap(cat, rng), "dx")[1]))
        return out

    claims = ctx.judge_all(RULES, ours, depends=["starfish", "flat"], null=nulls, bootstrap=boots)

    a = Section("starfish", f"Starfish: advancing in x and y ({HARA.tag} 5.1, Figs. 13-15)")
    a.claims = [c for c in claims if c.key.startswith("starfish.")]
    db = ctx.dbs["starfish"]
    robot = database_robot(db)[0]  # the robot the database was built with
    pitch = strip_pitch(robot, (ours["x_form"], ours["y_form"]))
    slots = max(len(ours["x_form"]), len(ours["y_form"]))
    fig, axes = new_figure(8.5, 5.6, nrows=2)
    for ax, (name, form, m) in zip(axes, (("+x", ours["x_form"], "dx"), ("+y", ours["y_form"], "dy")), strict=True):
        draw_form_strip(robot, form, form_travels(db, form, m), ax, pitch=pitch, slots=slots)
        ax.set_title(f"{name} form {fmt(form)}", fontsize=10, loc="left")
    a.figures.append(
        (
            ctx.figure("starfish_forms.png", fig),
            "The learned +x and +y forms (top view; triangles: leg raised / lowered); travel per step along x resp. "
            "y (mm).",
        )
    )
    st = planar_study(ctx.paths["starfish"], runs=2 if ctx.quick else 3, seed=ctx.seed)
    if not ctx.quick:
        x_case = next(c for c in st["cases"] if c["name"] == "+x")
        name = ctx.gif("starfish_motion.gif", "starfish", x_case["motion_form"])
        a.figures.append((name, f"The +x form {fmt(x_case['motion_form'])} executed in PyBullet (real time)."))
    a.tables.append(
        (
            "Learned forms replayed for 20 steps in PyBullet",
            ["reward", "motion form", "database mm/step", "replayed mm/step (along the aim)", "direction (deg)"],
            [
                [
                    c["name"],
                    fmt(c["motion_form"]),
                    f"{c['predicted_mm_per_step']:.2f}",
                    f"{c['mm_per_step']:.2f}",
                    f"{c['direction_deg']:.1f}",
                ]
                for c in st["cases"]
            ],
        )
    )
    a.text = (
        f"The forms learning converges to (Q*'s greedy cycles at the paper's gamma): +x {fmt(ours['x_form'])} at "
        f"{ours['x_mm']:.2f} mm/step, +y {fmt(ours['y_form'])} at {ours['y_mm']:.2f} mm/step (database means); the "
        f"caterpillar's makes {cat_mm:.2f} mm/step, a ratio of {ours['x_mm'] / cat_mm:.2f}. The replay table below "
        "learns with the paper's parameters and executes the learned forms in PyBullet."
    )
    so = db.second_order
    aware = None
    if so is not None:
        from qlab.measure.second_order import history_aware_optimum

        form, per_step, _ = history_aware_optimum(db, "dx")
        table = np.asarray(db.mean["dx"], dtype=np.float64)
        used_opt = so.cycle_mean(form, table, "dx")[1]
        x_aware, used_x = so.cycle_mean(ours["x_form"], table, "dx")
        aware = {
            "triples": len(so.lookup),
            "optimum": list(form),
            "optimum_mm_per_step": per_step,
            "x_form_mm_per_step": x_aware,
            "x_form_steps_from_triples": used_x,
        }
        a.text += (
            f" The database holds {len(so.lookup)} measured history-aware rewards (each step in the context of the "
            f"posture before it): with them the best +x cycle is {fmt(form)} at {per_step:.2f} mm/step ({used_opt} of "
            f"its {len(form)} steps from them); the +x form above takes {used_x} of its {len(ours['x_form'])} steps "
            f"from them ({x_aware:.2f} mm/step), and the replay table's database column uses them wherever a step "
            "has one."
        )
    a.data = {k: (list(v) if isinstance(v, tuple) else v) for k, v in ours.items() if not k.startswith("w")}
    a.data["history_aware"] = aware
    a.data["replay"] = {k: v for k, v in st.items() if k != "cases"} | {"cases": st["cases"]}

    b = Section("weighting", f"Planar motion by reward manipulation ({HARA.tag} 5.2, Fig. 16)")
    b.claims = [c for c in claims if c.key.startswith("weighting.")]
    step = 45 if ctx.quick else 15
    sweep = heading_sweep(ctx.paths["starfish"], step_deg=step, runs=2 if ctx.quick else 3, seed=ctx.seed)
    fig, ax = new_figure(6.5, 6.5)
    plot_trajectories(st, ax)
    b.figures.append(
        (
            ctx.figure("weighting_trajectories.png", fig),
            "20-step trajectories in PyBullet of the forms learned on rx, ry and the weighting rule (w = +0.5, "
            "-0.5); dotted: the database's prediction; dashed: the aimed directions.",
        )
    )
    fig, ax = new_figure(6.5, 6.5, subplot_kw={"projection": "polar"})
    plot_headings(sweep, ax)
    b.figures.append(
        (
            ctx.figure("weighting_headings.png", fig),
            "Heading form cos(theta) rx + sin(theta) ry: aimed heading (open) and direction reached in PyBullet "
            "(filled), radius = speed (mm/step); an arc joins them, and an error over 10 degrees is written just "
            "outside its aim (several aims reach the same diagonal gait).",
        )
    )
    sm = sweep["summary"]
    b.text = (
        f"Aimed headings every {step} degrees, replayed in PyBullet: mean absolute error "
        f"{sm['mean_abs_error_deg']:.1f} deg, largest {sm['max_abs_error_deg']:.1f} deg, "
        f"{sm['within_15_deg']} of {len(sweep['headings'])} within 15 deg, {sm['distinct_forms']} distinct forms."
    )
    b.data = {
        "database": {k: {**v, "form": list(v["form"])} for k, v in ours.items() if k.startswith("w")},
        "sweep": sweep,
    }
    return [a, b]
