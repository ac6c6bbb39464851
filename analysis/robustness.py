"""The claim-robustness map: every claim of the report judged on each point of a robustness study.

``qlab study robustness`` (:mod:`qlab.studies.robustness`) measures the points of the box of
plausible robots: per point its tables (one repeat of every transition per terrain) or, for the
lamp, the evidence of its claims under one reading of its paper. This module judges them with the
report's own rules and evidence functions and draws the map:

- per point and claim, whether its rule holds (:func:`judge_point`);
- per claim, the fraction of points where it holds with a 95 % Wilson interval, the flip rate of
  the shipped robot's verdict on repeat noise alone, and the parameters that decide it: per
  dimension, the holding fraction in the upper half of its range minus that in the lower half
  (per option, between its values), with a permutation p-value adjusted by Holm over the
  parameters; a parameter decides a claim at adjusted p <= 0.05 (:func:`summarize`);
- for the caterpillar, where the flat targets can be met: Type D the best cycle and travelling
  within 25 % of 4.3 mm/step (:func:`targets`).

``qlab-analyze robustness DIR`` runs it on a study's folder and writes ``robustness-ROBOT-claims.json``
beside the study (the report's robustness section reads the shipped one).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
from qlab.errors import QlabError

__all__ = [
    "judge_point",
    "judge_study",
    "summarize",
    "targets",
    "targets_line",
    "target_trends",
    "trends_lines",
    "region_targets",
    "wilson",
    "CLAIMS_FORMAT",
]

CLAIMS_FORMAT = "qlab-robustness-claims"
DECIDE_P = 0.05
PERMUTATIONS = 2000
TARGET_BAND = 0.25  # Type D's travel within 25 % of the paper's 4.3 mm/step (the report's band)


def _tables(key: str, robot: str, tab: dict):
    from qlab.analysis.report.evidence import Tables
    from qlab.robots import load_robot

    spec = load_robot(robot)
    return Tables(
        name=key,
        robot=spec.name,
        home=int(spec.home),
        mean={k: np.asarray(tab[k], dtype=np.float64) for k in ("dx", "dy", "dyaw")},
        samples=None,
        learning=spec.learning.as_dict(),
    )


def _finite(x: float | None) -> float | None:
    return None if x is None or not math.isfinite(x) else float(x)


def _outcome(rule, ev) -> dict:
    o = rule.test(ev)
    e = getattr(o, "effect", None)
    effect = None
    if e is not None:  # an effect claim: its estimate and interval, for the figures (the "ours" text says it too)
        effect = {"estimate": _finite(e.estimate), "ci95": [_finite(v) for v in e.ci95], "n": int(e.n),
                  "paper": _finite(e.paper)}  # fmt: skip
    return {"holds": bool(o.holds), "partly": bool(getattr(o, "partly", False)), "ours": o.ours, "effect": effect}


def judge_point(kind: str, entry: dict, tables: dict | None, seed: int = 0) -> dict[str, dict]:
    """Every claim a point decides, by the report's rules: key -> {holds, partly, ours, effect}.

    ``effect`` is {estimate, ci95, n, paper} for a claim that is an effect (the biped's), else None.

    Args:
        kind: the study's robot ("caterpillar", "starfish" or "lamp").
        entry: the point as the study stored it (its robots, or for the lamp its evidence).
        tables: "<robot>-<terrain>" -> {"dx", "dy", "dyaw"} (S, S) arrays (None for the lamp).
        seed: seed of the learning runs some rules need.
    """
    from qlab.analysis.report.evidence import q_star_form

    out = {}
    robots = entry.get("robots", {})
    t = {k: _tables(k, robots.get(k, k.split("-")[0]), v) for k, v in (tables or {}).items()}
    if kind == "caterpillar":
        from qlab.analysis.report.sections import caterpillar as C
        from qlab.analysis.report.sections import slopes as SL

        flat = t["caterpillar-flat"]
        ev = {"t": flat, "learned": C._learn(flat, seed, history=True)}
        for k, view in C.VIEWS.items():
            out[C.RULES[k].key] = _outcome(C.RULES[k], view(ev))
        sev = SL.evidence({tr: t[f"caterpillar-{tr}"] for tr in SL.TERRAINS}, seed, split=False)
        for rule in SL.RULES.values():
            out[rule.key] = _outcome(rule, sev)
    elif kind == "starfish":
        from qlab.analysis.report.sections import starfish as SF

        cat_mm = q_star_form(t["caterpillar-flat"], "dx")[1]
        ev = SF.evidence(t["starfish-flat"], cat_mm)
        for rule in SF.RULES:
            out[rule.key] = _outcome(rule, ev)
    elif kind == "lamp":
        from qlab.analysis.report.sections import lamp as LS

        for b, ev in entry["evidence"].items():
            rules = LS._rules(b)
            for key, field in (("fastest", "scenarios"), ("fastest_goal", "goal_reached")):
                out[rules[key].key] = _outcome(rules[key], LS._sweep_evidence(ev["sweep"], field))
            out[rules["goal"].key] = _outcome(rules["goal"], float(ev["goal_rate"]))
            out[rules["rises"].key] = _outcome(rules["rises"], np.asarray(ev["reward_per_10"], dtype=np.float64))
    elif kind == "biped":
        from qlab.analysis import balance as B

        ev = entry["evidence"]
        for key, rule in B.RULES.items():
            paired = {lr: np.asarray(ev[lr][key], dtype=float) for lr in ("q", "two-mode")}
            out[rule.key] = _outcome(rule, {**paired, "test_trials": ev.get("test_trials", 80)})
    else:
        raise QlabError(f"unknown study robot {kind!r}; valid: caterpillar, starfish, lamp, biped")
    return out


def judge_study(out_dir: str | Path, kind: str, *, progress=None) -> dict:
    """Judge every point of the study in ``out_dir``; write and return ``robustness-<kind>-claims.json``.

    The file holds the study's points (parameters, options, numbers, a reading's evidence) with
    each point's claims, the same for the noise runs, and the study's identity; a point judged before (same study) is
    not judged again.
    """
    from qlab.formats.h5io import write_json_atomic
    from qlab.studies.robustness import tables_of

    out_dir = Path(out_dir)
    if out_dir.is_file():
        raise QlabError(f"{out_dir} is a file; give the study's folder (qlab study robustness --out)")
    path = out_dir / f"robustness-{kind}.json"
    try:
        res = json.loads(path.read_text())
    except FileNotFoundError:
        raise QlabError(
            f"{path}: no study of {kind} here; run qlab study robustness --robot {kind} --out {out_dir}"
        ) from None
    except (OSError, ValueError) as exc:
        raise QlabError(f"{path}: not a readable study result ({exc})") from None
    if res.get("format") != "qlab-robustness" or res.get("robot") != kind:
        raise QlabError(f"{path}: not a robustness study of {kind}")
    target = out_dir / f"robustness-{kind}-claims.json"
    ident = {k: res.get(k) for k in ("box_fingerprint", "robot", "seed", "study_version")}
    done: dict = {}
    if target.exists():
        try:
            old = json.loads(target.read_text())
            if {k: old.get(k) for k in ident} == ident:
                # judged the way this version judges: each claim with its effect. Judged before effects were
                # kept, only the biped's claims are effects, judged again from the evidence the study keeps
                # (the tables the others would need may be gone; their effect is None).
                done = {
                    (w, p["index"]): {k: {"effect": None, **c} for k, c in p["claims"].items()}
                    for w in ("points", "noise", "calibrated")
                    for p in old.get(w, [])
                    if kind != "biped" or all("effect" in c for c in p["claims"].values())
                }
        except (OSError, ValueError):
            done = {}
    out = {**{k: v for k, v in res.items() if k not in ("points", "noise", "calibrated")}, "format": CLAIMS_FORMAT}
    total = len(res["points"]) + len(res.get("noise", [])) + len(res.get("calibrated", []))
    n = 0
    for what, name in (("points", "point"), ("noise", "noise"), ("calibrated", "calibrated")):
        rows = []
        for p in res.get(what, []):
            claims = done.get((what, p["index"]))
            if claims is None:
                tables = None if kind in ("lamp", "biped") else tables_of(out_dir, kind, name, p["index"])
                claims = judge_point(kind, p, tables, seed=int(p.get("seed", 0)))
            # a reading's evidence (the lamp's sweeps, the biped's successes per seed) is small and is what its
            # claims were judged from: kept, so a shipped claims file can be judged again and checked
            rows.append({**{k: v for k, v in p.items() if k != "claims"}, "claims": claims})
            n += 1
            if progress is not None:
                progress(n, total)
        out[what] = rows
    write_json_atomic(target, out)
    out["path"] = str(target)
    return out


def wilson(k: int, n: int, z: float = 1.959964) -> tuple[float, float]:
    """95 % Wilson interval of a proportion k / n."""
    if n == 0:
        return (0.0, 1.0)
    p = k / n
    d = 1 + z * z / n
    c = (p + z * z / (2 * n)) / d
    h = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / d
    return (max(0.0, c - h), min(1.0, c + h))


def _holm(p: list[float]) -> list[float]:
    order = np.argsort(p)
    m = len(p)
    adj = np.empty(m)
    running = 0.0
    for rank, i in enumerate(order):
        running = max(running, min(1.0, (m - rank) * p[i]))
        adj[i] = running
    return adj.tolist()


def _screen(y: np.ndarray, effects: list[tuple[str, np.ndarray]], rng) -> tuple[list, list[float]]:
    """Per split (name, upper mask): the mean of ``y`` in the upper part minus the lower's.

    With each its Holm-adjusted two-sided permutation p-value (``PERMUTATIONS`` relabellings; never 0).
    """
    eff, pv = [], []
    for name, upper in effects:
        if upper.all() or not upper.any():
            eff.append((name, None))
            pv.append(1.0)
            continue
        obs = y[upper].mean() - y[~upper].mean()
        masks = rng.permuted(np.tile(upper, (PERMUTATIONS, 1)), axis=1)  # each row a permutation
        k_up = masks.sum(axis=1)
        perm = (masks @ y) / k_up - ((~masks) @ y) / (y.size - k_up)
        eff.append((name, float(obs)))
        pv.append(float(((np.abs(perm) >= abs(obs) - 1e-12).sum() + 1) / (PERMUTATIONS + 1)))
    return eff, (_holm(pv) if pv else [])


def _splits(eff: list, adj: list[float]) -> list[dict]:
    """Every split a screen tried, with its effect and adjusted p."""
    return [{"parameter": nm, "effect": e, "p_adjusted": a} for (nm, e), a in zip(eff, adj, strict=True)]


def _deciding(eff: list, adj: list[float]) -> list[dict]:
    """The splits that pass the screen, the largest effect first."""
    return sorted([r for r in _splits(eff, adj) if r["p_adjusted"] <= DECIDE_P], key=lambda r: -abs(r["effect"] or 0.0))


def summarize(res: dict, *, seed: int = 0) -> dict:
    """The claim-robustness map of a judged study (:func:`judge_study`'s result; see the module's description)."""
    pts = res["points"]
    from qlab.studies.robustness import Dimension, Option

    dims = [Dimension(**{**d, "robots": tuple(d["robots"])}) for d in res["dimensions"]]
    opts = [Option(**o) for o in res["options"]]
    keys = list(pts[0]["claims"]) if pts else []
    rng = np.random.default_rng(np.random.SeedSequence([seed, 30]))
    rng_effect = np.random.default_rng(np.random.SeedSequence([seed, 31]))  # the holding screen's draws unchanged
    rows = []
    for key in keys:
        holds = np.array([p["claims"][key]["holds"] for p in pts], dtype=float)
        k, n = int(holds.sum()), holds.size
        effects = []
        for d in dims:
            x = np.array([p["values"][d.name] for p in pts], dtype=float)
            mid = d.value(0.5)
            effects.append((d.name, x >= mid))
        for o in opts:
            first, *others = list(o.values)
            label = f"{o.name}: {'/'.join(others)} - {first}"
            effects.append((label, np.array([p["options"][o.name] != first for p in pts])))
        eff, adj = _screen(holds, effects, rng)
        deciding = _deciding(eff, adj)
        estimates = [(p["claims"][key].get("effect") or {}).get("estimate") for p in pts]
        moved = screened = None
        if pts and all(isinstance(v, int | float) for v in estimates):  # an effect claim: what moves its effect
            m_eff, m_adj = _screen(np.array(estimates, dtype=float), effects, rng_effect)
            moved = _deciding(m_eff, m_adj)
            screened = _splits(m_eff, m_adj)
        noise = [p["claims"][key]["holds"] for p in res.get("noise", []) if key in p["claims"]]
        flip = None
        if noise:
            major = sum(noise) * 2 >= len(noise)
            flip = sum(v != major for v in noise) / len(noise)
        lo, hi = wilson(k, n)
        rows.append(
            {
                "key": key,
                "points": n,
                "holding": k,
                "fraction": k / n if n else None,
                "ci95": [lo, hi],
                "deciding": deciding,
                "effects": _splits(eff, adj),
                **({} if moved is None else {"effect_deciding": moved, "effect_effects": screened}),
                "noise_runs": len(noise),
                "noise_flip_rate": flip,
                "shipped_robot_holds": None if not noise else bool(sum(noise) * 2 >= len(noise)),
            }
        )
    out = {
        "robot": res["robot"],
        "points": len(pts),
        "noise_runs": len(res.get("noise", [])),
        "box_fingerprint": res["box_fingerprint"],
        "seed": res["seed"],
        "rule": (
            "fraction of the box's points on which the claim's rule holds (95 % Wilson interval); a parameter "
            "decides a claim when the holding fraction in the upper half of its range differs from the lower "
            f"half's with a permutation p-value <= {DECIDE_P} after Holm's adjustment over the parameters "
            f"({PERMUTATIONS} permutations); for a claim that is an effect, effect_deciding screens the effect's "
            "estimate the same way (the mean estimate in the upper half minus the lower half's)"
        ),
        "claims": rows,
        "options": [{"name": o["name"], "robot": o["robot"], "values": o["values"]} for o in res.get("options", [])],
    }
    if res["robot"] == "caterpillar":
        out["targets"] = targets(res)
    out["calibrated"] = [
        {
            "record": c["record"],
            "record_sha256": c["record_sha256"],
            "values": c["values"],
            "options": c["options"],
            "numbers": c.get("numbers", {}),
            "claims": {k: bool(v["holds"]) for k, v in c["claims"].items()},
            "ours": {k: v["ours"] for k, v in c["claims"].items()},
        }
        for c in res.get("calibrated", [])
    ]
    return out


def targets(res: dict) -> dict:
    """Where the flat targets can be met: Type D the best cycle and travelling about 4.3 mm/step.

    Per point on flat: Type D's travel, the best cycle's, and Type D's shortfall (best - Type D) /
    best. Returns the points meeting both targets, those meeting each, and the five closest to
    meeting both (smallest shortfall) with their parameters: the region a calibration would search.
    """
    from qlab.paper import HARA_RESULTS

    paper = float(HARA_RESULTS["caterpillar_mm_per_step"])
    rows = []
    for p in res["points"]:
        n = p["numbers"]["caterpillar-flat"]
        td, best = n["type_d_mm_per_step"], n["best_mm_per_step"]
        short = (best - td) / abs(best) if best else float("inf")
        rows.append(
            {
                "index": p["index"],
                "type_d_mm_per_step": td,
                "best_cycle": n["best_cycle"],
                "best_mm_per_step": best,
                "type_d_shortfall": short,
                "type_d_best": bool(p["claims"]["caterpillar.type_d_best"]["holds"]),
                "speed_within_band": abs(td - paper) <= TARGET_BAND * paper,
                "values": p["values"],
                "options": p["options"],
            }
        )
    both = [r for r in rows if r["type_d_best"] and r["speed_within_band"]]
    closest = sorted(rows, key=lambda r: (r["type_d_shortfall"], abs(r["type_d_mm_per_step"] - paper)))[:5]
    return {
        "paper_mm_per_step": paper,
        "band": TARGET_BAND,
        "points": len(rows),
        "type_d_best": sum(r["type_d_best"] for r in rows),
        "speed_within_band": sum(r["speed_within_band"] for r in rows),
        "both": [r["index"] for r in both],
        "closest": closest,
        "type_d_mm_per_step_range": [min((r["type_d_mm_per_step"] for r in rows), default=None),
                                     max((r["type_d_mm_per_step"] for r in rows), default=None)],
        "shortfall_range": [min((r["type_d_shortfall"] for r in rows), default=None),
                            max((r["type_d_shortfall"] for r in rows), default=None)],
        "trends": target_trends(res, rows),
    }  # fmt: skip


def target_trends(res: dict, rows: list[dict]) -> list[dict]:
    """Which parameters move the flat targets: Spearman's rank correlation over the points.

    Per box dimension, of the parameter with Type D's travel and with its shortfall against the
    best cycle (p-values Holm-adjusted over the dimensions, each quantity apart); per structural
    option, the mean difference of both between its values. Continuous where the claims are
    all-or-nothing: it says in which direction the paper's 4.3 mm/step and a best Type D lie, even
    where no point reaches them.
    """
    from scipy.stats import spearmanr

    if len(rows) < 4:
        return []
    td = np.array([r["type_d_mm_per_step"] for r in rows], dtype=float)
    short = np.array([r["type_d_shortfall"] for r in rows], dtype=float)
    out = []
    for d in res["dimensions"]:
        x = np.array([r["values"][d["name"]] for r in rows], dtype=float)
        if np.ptp(x) == 0:
            continue
        rt, pt = spearmanr(x, td)
        rs, ps = spearmanr(x, short)
        out.append({"parameter": d["name"], "rho_type_d": float(rt), "p_type_d": float(pt),
                    "rho_shortfall": float(rs), "p_shortfall": float(ps)})  # fmt: skip
    for key in ("p_type_d", "p_shortfall"):
        for row, adj in zip(out, _holm([r[key] for r in out]), strict=True):
            row[key.replace("p_", "p_adjusted_")] = adj
    for o in res["options"]:
        labels = [r["options"].get(o["name"]) for r in rows]
        first, *others = list(o["values"])
        sel = np.array([lab != first for lab in labels])
        if sel.all() or not sel.any():
            continue
        out.append({"parameter": f"{o['name']}: {'/'.join(others)} - {first}",
                    "type_d_difference": float(td[sel].mean() - td[~sel].mean()),
                    "shortfall_difference": float(short[sel].mean() - short[~sel].mean())})  # fmt: skip
    return out


def trends_lines(t: dict) -> list[str]:
    """The parameters that move Type D's travel or its shortfall (adjusted p <= 0.05), one line each."""
    lines = []
    for r in t.get("trends", []):
        if "rho_type_d" in r:
            parts = [f"{q} rho {r[f'rho_{k}']:+.2f} (adjusted p {r[f'p_adjusted_{k}']:.3g})"
                     for k, q in (("type_d", "Type D's travel"), ("shortfall", "its shortfall"))
                     if r[f"p_adjusted_{k}"] <= DECIDE_P]  # fmt: skip
            if parts:
                lines.append(f"{r['parameter']}: " + "; ".join(parts))
        else:
            lines.append(
                f"{r['parameter']}: Type D's travel {r['type_d_difference']:+.2f} mm/step, its shortfall "
                f"{100 * r['shortfall_difference']:+.1f} points"
            )
    return lines


def structure_text(calibrated: dict, study_options: list[dict]) -> str:
    """The structural options of a calibrated robot, for a caption.

    "tip_shape box" for the study's own options, the robot named for an option of another robot the
    study also builds (the starfish study's caterpillar), and each of the study's options the record
    leaves as shipped.
    """
    from qlab.studies.robustness import load_box

    own = {o["name"]: o for o in study_options}
    try:
        of = {o.name: o.robot for o in load_box().options}
    except QlabError:  # the shipped box only names the options' robots; a caption does without
        of = {}
    parts = []
    for k, v in calibrated.get("options", {}).items():
        parts.append(f"{k} {v}" if k in own or k not in of else f"the {of[k]}'s {k} {v}")
    for name, o in own.items():
        if name not in calibrated.get("options", {}):
            shipped = [label for label, robot in o.get("values", {}).items() if robot == o.get("robot")]
            parts.append(f"{name} {shipped[0]} as shipped" if shipped else f"{name} as shipped")
    return ", ".join(parts) or "the shipped structure"


def deciding_text(row: dict, limit: int = 3) -> str:
    """A map row's deciding parameters in words, and for an effect claim what moves its effect."""
    dec = "; ".join(f"{d['parameter']} {d['effect']:+.2f}" for d in row["deciding"][:limit]) or "none found"
    if "effect_deciding" in row:
        moved = "; ".join(f"{d['parameter']} {d['effect']:+.1f}" for d in row["effect_deciding"][:limit])
        if not moved:
            moved = "none found"
            tried = [d for d in row.get("effect_effects", []) if d["effect"] is not None]
            near = min(tried, key=lambda d: d["p_adjusted"], default=None)
            if near is not None and near["p_adjusted"] < 1.0:  # the nearest miss, and how far from passing it was
                moved += (
                    f"; the nearest, {near['parameter']} {near['effect']:+.1f} at adjusted p {near['p_adjusted']:.2f}"
                )
        dec += f" (its effect moved by: {moved})"
    return dec


def effect_lines(res: dict) -> list[str]:
    """One line per point whose claims are effects (the biped's readings): each effect with its interval."""
    out = []
    for p in res.get("points", []):
        parts = []
        for key, c in p["claims"].items():
            e = c.get("effect") or {}
            if e.get("estimate") is None:
                continue
            lo, hi = e["ci95"]
            parts.append(f"{key} {e['estimate']:+.1f} [{lo:+.1f}, {hi:+.1f}]{'*' if c['holds'] else ''}")
        if parts:
            out.append(f"{'; '.join(p['options'].values()) or p['index']}: {', '.join(parts)}")
    return out


def targets_line(t: dict) -> str:
    """One sentence on where the flat targets (Type D best, about 4.3 mm/step) can be met."""
    lo, hi = t["type_d_mm_per_step_range"]
    c = t["closest"][0] if t["closest"] else None
    near = (
        ""
        if c is None
        else f"; closest: point {c['index']}, Type D {c['type_d_mm_per_step']:.2f} mm/step, "
        f"{100 * c['type_d_shortfall']:.0f} % short of its best cycle {'-'.join(map(str, c['best_cycle']))}"
    )
    return (
        f"flat targets (Type D the best cycle and within {100 * t['band']:.0f} % of {t['paper_mm_per_step']} mm/step): "
        f"{len(t['both'])} of {t['points']} points; Type D best on {t['type_d_best']}, within the band on "
        f"{t['speed_within_band']}; Type D travels {lo:.2f}-{hi:.2f} mm/step over the box{near}"
    )


REGION_POINTS = 5  # points that make the region when none meets both targets: the closest ones


def region_targets(claims: dict, *, robot_targets: str | Path | None = None) -> tuple[str, dict]:
    """A targets file for ``qlab calibrate`` that searches the region of the box the map found.

    The region is the points meeting both flat targets (Type D the best cycle, within 25 % of 4.3
    mm/step) or, if none does, the :data:`REGION_POINTS` closest to meeting them: every box
    dimension the calibration can free (servo and carpet numbers) spans those points' values,
    and the structural option most of them share names the robot. The targets are the robot's
    own flat targets (the calibration stays fitted on caterpillar-flat only).

    Returns:
        (TOML text, {"robot", "points", "basis", "free": {name: [low, high]}}).
    """
    import tomllib

    from qlab.calibration.model import PARAMETERS
    from qlab.robots import load_robot

    t = targets(claims)
    by_index = {p["index"]: p for p in claims["points"]}
    chosen = t["both"] or [r["index"] for r in t["closest"][:REGION_POINTS]]
    basis = "meet both flat targets" if t["both"] else f"are the {len(chosen)} closest to meeting both"
    pts = [by_index[i] for i in chosen]
    opts = [p["options"].get("tip_shape", "box") for p in pts]
    shape = max(set(opts), key=opts.count)
    option = next((o for o in claims["options"] if o["name"] == "tip_shape"), None)
    robot = option["values"][shape] if option else "caterpillar"
    free = {}
    for d in claims["dimensions"]:
        if d["name"] in PARAMETERS:
            v = [p["values"][d["name"]] for p in pts]
            free[d["name"]] = [min(v), max(v)] if max(v) > min(v) else [d["low"], d["high"]]
    src = Path(robot_targets) if robot_targets else load_robot("caterpillar").urdf_path.parent / "targets.toml"
    own = tomllib.loads(src.read_text())
    lines = [
        "# The region of the box of plausible robots where the flat targets can be met, from the robustness",
        f"# study ({len(claims['points'])} points; the region: the points that {basis}:",
        f"# {', '.join(map(str, chosen))}).",
        "# Written by qlab-analyze robustness --region-targets; the targets are the robot's own flat ones.",
        f'robot = "{robot}"',
        'terrain = "flat"',
        "",
    ]
    for name, (lo, hi) in free.items():
        lines += ["[[free]]", f'name = "{name}"', f"low = {lo:.6g}", f"high = {hi:.6g}", ""]
    for tg in own.get("target", []):
        lines.append("[[target]]")
        for k, v in tg.items():
            lines.append(f"{k} = {json.dumps(v)}")
        lines.append("")
    return "\n".join(lines), {"robot": robot, "points": chosen, "basis": basis, "free": free}
