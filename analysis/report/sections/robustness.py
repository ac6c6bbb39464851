"""Which findings are robust: every claim over the box of plausible robots (qlab's study).

The study takes hours of simulation, so the report reads its shipped results (one file per robot
under ``databases/presets``, with their fingerprints and the commands that rebuild them) and
draws the map: per claim the fraction of plausible robots on which its rule holds, its 95 %
interval, the repeat-noise flip rate of the shipped robot and the parameters that decide it; and
per deciding parameter a figure of the holding fraction along its range. It judges no claim of
the papers itself (its rows are the other sections' rules, over many robots).
"""

from __future__ import annotations

import json

import numpy as np
from qlab.analysis.report import SECTIONS, Context, Section
from qlab.analysis.report.claims import RULES
from qlab.packaged import presets_dir

STUDIES = ("caterpillar", "starfish", "lamp", "biped")
# sha256 of the shipped judged studies (the report refuses a file that no longer matches; a new
# study result is shipped with its fingerprint here and the command the section prints)
PRESET_SHA256 = {
    "caterpillar": "a06555bb80801ca0a9d86bfa5d1811ee9f746e52923a0d447c92c72a1e1815e4",
    "starfish": "73de43e89ce4c76a6a937607bcc10ea843b2561b04f837f77fb441652c99031c",
    "biped": "28e520775b0d007a1086f9d38c9e8766b9b1dbdaf98ee9b5346e98b57969a487",
    "lamp": "1db9b725a81cda1c159c29399849d87ac98de465d7e60921b8267dc8d1777f2b",
}


def load_preset(robot: str) -> dict | None:
    """The shipped judged study of ``robot``, its fingerprint checked; None where none is shipped.

    Raises:
        QlabError: the file is unreadable or not the one whose fingerprint is pinned.
    """
    import hashlib

    from qlab.errors import QlabError

    path = preset(robot)
    if not path.exists():
        return None
    raw = path.read_bytes()
    want = PRESET_SHA256.get(robot)
    if want is not None and hashlib.sha256(raw).hexdigest() != want:
        raise QlabError(
            f"{path}: not the shipped {robot} study (its fingerprint changed); rebuild it as docs/robustness.md says"
        )
    try:
        return json.loads(raw)
    except ValueError as exc:
        raise QlabError(f"{path}: not a readable study result ({exc})") from None


def preset(robot: str):
    """The shipped judged study of ``robot`` (``qlab-analyze robustness``'s claims file; may not exist)."""
    return presets_dir() / f"robustness-{robot}-claims.json"


def command(robot: str, res: dict) -> str:
    """The command that rebuilds a shipped study result."""
    n, k = len(res["points"]), len(res.get("noise", []))
    at = "".join(f" --at {c['record']}" for c in res.get("calibrated", []))  # the records, as shipped
    return (
        f"qlab study robustness --robot {robot} --points {n} --noise {k} --seed {res['seed']}{at} --workers 2 "
        f"--out study && qlab-analyze robustness study --robot {robot}"
    )


def _plot(res: dict, summary: dict, rows: list[dict]):
    """Holding fraction along each deciding parameter's range (quartiles of the sampled values)."""
    from qlab.analysis.style import new_figure

    pairs = [(r["key"], d["parameter"]) for r in rows for d in r["deciding"][:1]]
    pairs = [(k, p) for k, p in pairs if p in res["points"][0]["values"]][:6]  # the continuous ones
    if not pairs:
        return None
    ncols = min(3, len(pairs))
    nrows = -(-len(pairs) // ncols)
    fig, axes = new_figure(4.2 * ncols, 3.2 * nrows, ncols=ncols, nrows=nrows)
    axes = np.atleast_1d(axes).ravel()
    for ax, (key, param) in zip(axes, pairs, strict=False):
        x = np.array([p["values"][param] for p in res["points"]], dtype=float)
        y = np.array([p["claims"][key]["holds"] for p in res["points"]], dtype=float)
        edges = np.quantile(x, [0, 0.25, 0.5, 0.75, 1.0])
        mids, frac = [], []
        for a, b in zip(edges[:-1], edges[1:], strict=True):
            sel = (x >= a) & (x <= b)
            if sel.any():
                mids.append(float(np.median(x[sel])))
                frac.append(float(y[sel].mean()))
        ax.plot(mids, frac, "o-", color="#4c72b0")
        jitter = np.random.default_rng(0).uniform(-0.04, 0.04, y.size)
        ax.plot(x, y + jitter, ".", color="0.6", ms=4)
        ax.set_ylim(-0.1, 1.1)
        ax.set_xlabel(param, fontsize=9)
        ax.set_ylabel("fraction holding", fontsize=9)
        ax.set_title(key, fontsize=9)
    for ax in axes[len(pairs) :]:
        ax.set_visible(False)
    return fig


SHORT = {"on the outermost edges": "edges", "one bin beyond": "beyond"}


def _plot_effects(res: dict, rows: list[dict], xlabel: str):
    """Per effect claim, every reading's estimate with its 95 % interval, beside no effect and the paper's.

    One panel per claim whose points carry an effect (the biped's); a reading where the claim holds
    is filled. None where no point carries one.
    """
    from qlab.analysis.style import new_figure

    pts = [p for p in res["points"] if any((c.get("effect") or {}).get("ci95") for c in p["claims"].values())]
    keys = [r["key"] for r in rows if any((p["claims"].get(r["key"]) or {}).get("effect") for p in pts)]
    if not pts or not keys:
        return None
    order = {o["name"]: list(o["values"]) for o in res.get("options", [])}  # each choice's values as declared

    def rank(p: dict) -> tuple:  # readings that share choices side by side
        return tuple(order[k].index(v) if v in order.get(k, ()) else 0 for k, v in p["options"].items())

    pts = sorted(pts, key=rank)
    labels = ["; ".join(SHORT.get(v, v) for v in p["options"].values()) for p in pts]
    fig, axes = new_figure(5.0 * len(keys), 1.2 + 0.26 * len(pts), ncols=len(keys), sharey=True)
    axes = np.atleast_1d(axes)
    y = np.arange(len(pts))[::-1]
    for ax, key in zip(axes, keys, strict=True):
        paper = None
        for yi, p in zip(y, pts, strict=True):
            c = p["claims"][key]
            e = c.get("effect") or {}
            if e.get("estimate") is None:
                continue
            lo, hi = e["ci95"]
            paper = e.get("paper", paper)
            color = "#c44e52" if c["holds"] else "#4c72b0"
            ax.plot([lo, hi], [yi, yi], color=color, lw=1.5)
            ax.plot(e["estimate"], yi, "o", ms=5, color=color, mfc=color if c["holds"] else "white")
        ax.axvline(0.0, color="0.4", lw=0.8)
        if paper is not None:
            ax.axvline(paper, color="#c44e52", ls="--", lw=1)
        ax.set_title(key + ("" if paper is None else f" (dashed: the paper's {paper:+g})"), fontsize=9)
        ax.set_xlabel(xlabel, fontsize=8)
        ax.grid(axis="x", color="0.9")
    axes[0].set_yticks(y, labels, fontsize=8)
    fig.tight_layout()
    return fig


def record_fit(calibrated: dict) -> str | None:
    """What the shipped calibration record a calibrated point names was fitted on, and its residuals.

    None where the record is not shipped beside the studies (or is not the one measured).
    """
    import hashlib

    path = presets_dir() / calibrated["record"]
    try:
        raw = path.read_bytes()
    except OSError:
        return None
    if hashlib.sha256(raw).hexdigest() != calibrated.get("record_sha256"):
        return None
    rec = json.loads(raw)
    parts = []
    for r in rec.get("residuals", []):
        if "want" in r:
            parts.append(f"{r['target']}: {r['model']:.2f} against {r['want']:g}")
        else:
            best = "-".join(map(str, rec.get("best_cycle", []))) or "the best cycle"
            parts.append(f"{r['target']}: {r['model']:.2f} against {best}'s {r['best']:.2f}")
    return (
        f"The record was fitted on {rec['robot']}-{rec['terrain']} only ({rec.get('evaluations', '?')} evaluations, "
        f"loss {rec['loss']:.3f}; {'; '.join(parts)}); every claim here was held out of it"
    )


@SECTIONS.add("robustness", order=90)
def build(ctx: Context) -> Section:
    """The claim-robustness map from the shipped study results."""
    from qlab.analysis.robustness import deciding_text, structure_text, summarize

    s = Section("robustness", "Which findings are robust: every claim over the box of plausible robots (qlab's study)")
    table, data = [], {}
    for robot in STUDIES:
        res = load_preset(robot)
        if res is None:
            continue
        summary = summarize(res, seed=0)
        data[robot] = {"command": command(robot, res), "map": summary}
        for r in summary["claims"]:
            lo, hi = r["ci95"]
            flip = "-" if r["noise_flip_rate"] is None else f"{r['noise_flip_rate']:.0%} of {r['noise_runs']}"
            dec = deciding_text(r)
            claim = RULES[r["key"]].rule.claim if r["key"] in RULES else r["key"]
            unit = "readings" if robot in ("lamp", "biped") else "robots"
            table.append(
                [
                    f"{claim} ({r['key']})",
                    robot,
                    f"{r['holding']} of {r['points']} {unit}",
                    f"{100 * lo:.0f}-{100 * hi:.0f} %",
                    flip,
                    dec,
                ]
            )
        eff = _plot_effects(res, summary["claims"], "two-mode minus Q-learning, of 80 test trials")
        if eff is not None:
            s.figures.append(
                (
                    ctx.figure(f"robustness_{robot}_effects.png", eff),
                    f"{robot}: each reading (step length; failure limits; push decay; tau) with its effect and 95 % "
                    "interval (filled, red: the claim holds there; open: it does not), beside no effect (grey) and "
                    "the paper's effect (dashed).",
                )
            )
        fig = _plot(res, summary, summary["claims"])
        if fig is not None:
            s.figures.append(
                (
                    ctx.figure(f"robustness_{robot}.png", fig),
                    f"{robot}: for the claims a parameter decides, the fraction of points holding in each quarter "
                    "of the parameter's sampled values (line) and every point (grey, 1 holds, 0 does not).",
                )
            )
    if not table:
        s.text = "No study results are shipped with this installation; run qlab study robustness (docs/robustness.md)."
        return s
    s.tables.append(
        (
            "Claim-robustness map: per claim, the points of the box where its rule holds, the 95 % Wilson interval, "
            "how often the shipped robot's verdict flips on repeat noise alone, and the parameters that decide it "
            "(holding fraction in the upper half of the range minus the lower half's, Holm-adjusted permutation "
            "p <= 0.05)",
            ["claim", "robot", "holds on", "95 % interval", "noise flips", "deciding parameters"],
            table,
        )
    )
    s.text = (
        "For the caterpillar and the starfish, each point of the box is a robot of this build with servo, carpet and "
        "rest-detection numbers within their plausible ranges and a choice of its structural options (the box, its "
        "sources and what is not tuned: docs/robustness.md), built with one repeat of every transition on each "
        "terrain; for the lamp, each point is one reading of its paper's Table 2 (the shoulder term as printed or "
        "centred, the light term at the desk, whenever off or none); for the biped, one reading of its paper's open "
        "choices (the two-mode step length, the failure limits, the push's decay, tau), each on paired seeds of both "
        "learners. Every point is judged by the other sections' own rules. Rebuilt by: "
        + "; ".join(d["command"] for d in data.values())
        + "."
    )
    for robot, d in data.items():  # the robots calibration records describe: every claim beside the map
        for c in d["map"].get("calibrated", []):
            byk = {r["key"]: r for r in d["map"]["claims"]}
            rows = []
            for key, holds in c["claims"].items():
                r = byk.get(key, {})
                shipped = r.get("shipped_robot_holds")
                rows.append(
                    [
                        RULES[key].rule.claim if key in RULES else key,
                        "holds" if holds else "does not hold",
                        c["ours"][key],
                        "-" if shipped is None else ("holds" if shipped else "does not hold"),
                        f"{r['holding']} of {r['points']}" if r else "-",
                    ]
                )
            opts = structure_text(c, d["map"].get("options", []))
            vals = ", ".join(f"{k} {v:.4g}" for k, v in c["values"].items())
            fit = record_fit(c)
            s.tables.append(
                (
                    f"{robot}: every claim on the robot of the calibration record {c['record']} ({opts}; {vals}), "
                    "measured as a point of the study (one repeat of every transition), beside the shipped robot "
                    "(the majority of its repeat-noise runs) and the box" + (f". {fit}" if fit else ""),
                    ["claim", "at the calibrated robot", "ours there", "shipped robot", "box"],
                    rows,
                )
            )
    cat = data.get("caterpillar", {}).get("map", {})
    if cat.get("targets"):
        from qlab.analysis.robustness import targets_line, trends_lines

        line = targets_line(cat["targets"])
        s.text += " Can a plausible robot meet the paper's flat measurements? " + line[:1].upper() + line[1:] + "."
        moving = trends_lines(cat["targets"])
        if moving:
            s.text += (
                " What moves Type D towards them (Spearman's rank correlation over the points, Holm-adjusted; "
                "options: the mean difference): " + "; ".join(moving) + "."
            )
    s.data = {"robustness": {k: {"command": v["command"], **v["map"]} for k, v in data.items()}}
    return s
