"""The biped's balance under a push ([Park 2004] section 3): success table, learning curves, GIF, claims.

Compute functions take the results of :func:`qlab.tasks.balance.learning.run_many` (or of a
results file, :func:`load_results`) and return plain data; plot functions return a matplotlib
Figure; :func:`trial_frames` draws a recorded test trial frame by frame (the robot in its
frontal plane with the push, and the soles from above with the pads' forces, the support
polygon and the ZMP); the claim rules are :class:`qlab.analysis.report.claims.Rule` objects judged
by :func:`claims` with a null control (learner labels swapped within each seed) and a
bootstrap over seeds.

Typical use (the full runs take minutes per run, so the report reads the shipped preset):

    res = load_results()                      # databases/presets/biped-balance.h5, fingerprint checked
    table = success_table(res["runs"])        # rows beside Table 1 of [Park 2004]
    fig = plot_successes(res["runs"]); fig2 = plot_learning_curves(res["runs"])
    trace = pick_trace(res["runs"])           # a recorded test trial (a success if there is one)
    frames = trial_frames(trace); write_trial_gif(trace, "balance.gif")
    results = claims(res["runs"])             # list of ClaimResult
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
from qlab.packaged import presets_dir
from qlab.paper import PARK, PARK_BIPED, PARK_BIPED_RESULTS

__all__ = [
    "PRESET_PATH",
    "PRESET_SHA256",
    "PRESET_COMMAND",
    "load_results",
    "success_table",
    "paired",
    "plot_successes",
    "plot_learning_curves",
    "trial_frames",
    "pick_trace",
    "write_trial_gif",
    "paired_p_value",
    "RULES",
    "null_draws",
    "bootstrap_draws",
    "claims",
    "TAU_GRID",
    "tau_preset",
    "tau_sensitivity",
]

TAG = PARK.tag
PRESET_PATH = presets_dir() / "biped-balance.h5"
PRESET_COMMAND = (
    "qlab balance --learner q,two-mode --trials 800 --test-trials 80 --seed 0 --runs 40 --workers 2 "
    "--out databases/presets/biped-balance.h5"
)
PRESET_SHA256 = "08880c8d231866efaa4932f6fa67d454808a45f8909117a64b7441d0a1d64390"  # content of the shipped preset
# The Boltzmann temperature, which [Park 2004] does not give: a grid declared before its runs were
# made (a factor of about 3 either side of the default, 10 reward units), each point 5 paired seeds
# (seeds 0..4; declared with 10, cut to 5 for machine time before any of its runs); the verdict is
# the one at the declared default, the grid a sensitivity table beside it.
TAU_DEFAULT = 10.0
TAU_GRID = (3.0, 10.0, 30.0)
TAU_SEEDS = 5


def tau_preset(tau: float) -> Path:
    """The shipped results of the sensitivity run at ``tau`` (the default's are :data:`PRESET_PATH`)."""
    return presets_dir() / f"biped-balance-tau{tau:g}.h5"


def tau_command(tau: float) -> str:
    """The command that rebuilds :func:`tau_preset`."""
    return (
        f"qlab balance --learner q,two-mode --trials 800 --test-trials 80 --seed 0 --runs {TAU_SEEDS} --tau {tau:g} "
        f"--workers 2 --out databases/presets/biped-balance-tau{tau:g}.h5"
    )


TAU_SHA256: dict[float, str] = {  # content fingerprints of the shipped sensitivity presets
    3.0: "98cfc15c9f55a6ea8aa001b6b4aa0a23cf3a2f6d60c319b39fcf47764c3c791e",
    30.0: "8aa51448e5065771170e54656eef8b87a965b2b7d469e105a17b7e48d0d704f2",
}
LEARNER_NAMES = {"q": "Q-learning", "two-mode": "two-mode Q-learning"}
COLORS = {"q": "#4c72b0", "two-mode": "#c44e52"}


# ---------------------------------------------------------------------- compute
def load_results(path: str | Path | None = None, *, expect_sha256: str | None = None) -> dict:
    """Read a balance-results file (default: the shipped preset) and check its fingerprint.

    Args:
        path: the file; None reads :data:`PRESET_PATH`.
        expect_sha256: the content fingerprint it must carry (default for the preset:
            :data:`PRESET_SHA256`, when set). The file's own ``content_sha256`` is always
            recomputed from its content.

    Raises:
        QlabError: missing or damaged file, or a fingerprint that does not match.
    """
    from qlab.errors import QlabError
    from qlab.tasks.balance.results import read_balance_results

    preset = path is None
    res = read_balance_results(PRESET_PATH if preset else path, verify=True)
    want = expect_sha256 if expect_sha256 is not None else (PRESET_SHA256 if preset else "")
    if want and res["content_sha256"] != want:
        raise QlabError(
            f"{PRESET_PATH if preset else path}: not the expected balance results (fingerprint "
            f"{res['content_sha256'][:12]}..., expected {want[:12]}...); rebuild with: {PRESET_COMMAND}"
        )
    return res


def paired(runs: Sequence[Mapping], key: str = "successes") -> dict:
    """{"seeds": [...], "q": [...], "two-mode": [...]}: ``key`` per seed run by both learners."""
    by = {ln: {int(r["seed"]): int(r[key]) for r in runs if r["learner"] == ln} for ln in ("q", "two-mode")}
    seeds = sorted(set(by["q"]) & set(by["two-mode"]))
    return {"seeds": seeds, "key": key} | {ln: [by[ln][s] for s in seeds] for ln in by}


def success_table(runs: Sequence[Mapping]) -> list[dict]:
    """One row per learner beside Table 1 of [Park 2004]: successes and trials over 100 ticks.

    Each row: learner, runs, test_trials, successes / longer_than_100 as mean, std (sample), min,
    max and the per-run values, and the paper's two numbers (of 80 test trials).
    """
    rows = []
    for ln in ("q", "two-mode"):
        rs = [r for r in runs if r["learner"] == ln]
        if not rs:
            continue
        row = {
            "learner": ln,
            "name": LEARNER_NAMES[ln],
            "runs": len(rs),
            "test_trials": int(len(rs[0]["test_ticks"])),
        }
        for key in ("successes", "longer_than_100"):
            v = np.array([r[key] for r in rs], dtype=float)
            row[key] = {
                "per_run": [int(x) for x in v],
                "mean": float(v.mean()),
                "std": float(v.std(ddof=1)) if v.size > 1 else 0.0,
                "min": int(v.min()),
                "max": int(v.max()),
            }
            row[f"paper_{key}"] = int(PARK_BIPED_RESULTS[ln][key])
        row["paper_test_trials"] = int(PARK_BIPED["test_trials"])
        rows.append(row)
    return rows


def _curves(runs: Sequence[Mapping], block: int) -> dict:
    from qlab.tasks.balance.learning import learning_curve

    out = {}
    for ln in ("q", "two-mode"):
        rs = [r for r in runs if r["learner"] == ln]
        if rs:
            out[ln] = np.array([learning_curve(r["learning_failures"], block) for r in rs], dtype=float)
    return out


# ---------------------------------------------------------------------- plots
def plot_successes(runs: Sequence[Mapping]):
    """Bars: mean successes and trials over 100 ticks per learner (runs as dots) beside the paper's."""
    from qlab.analysis.style import new_figure

    rows = success_table(runs)
    fig, ax = new_figure(8.4, 3.8)
    keys = (("successes", "successes"), ("longer_than_100", "longer than 100 ticks"))
    width = 0.35
    for i, (key, _label) in enumerate(keys):
        for j, row in enumerate(rows):
            x = i + (j - 0.5) * width
            st = row[key]
            ax.bar(x, st["mean"], width * 0.9, color=COLORS[row["learner"]], alpha=0.75,
                   label=f"{row['name']} (ours, {row['runs']} runs)" if i == 0 else None)  # fmt: skip
            ax.errorbar(x, st["mean"], yerr=st["std"], color="black", capsize=3, lw=1)
            ax.plot([x] * len(st["per_run"]), st["per_run"], "o", color="black", ms=3, alpha=0.6)
            ax.plot([x - width * 0.45, x + width * 0.45], [row[f"paper_{key}"]] * 2, color="black", lw=2.5, ls="--",
                    label=f"{TAG} Table 1" if (i == 0 and j == 0) else None)  # fmt: skip
    ax.set_xticks(range(len(keys)), [lab for _, lab in keys])
    n = rows[0]["test_trials"] if rows else 80
    ax.set_ylabel(f"test trials (of {n})")
    ax.set_ylim(0, n)
    ax.set_title("biped balance: test trials after learning")
    ax.legend(fontsize=9, loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0)  # clear of the runs' dots
    fig.subplots_adjust(right=0.68)
    return fig


def plot_learning_curves(runs: Sequence[Mapping], block: int = 50):
    """Failures per block of learning trials, mean over runs with the min-max band."""
    from qlab.analysis.style import new_figure

    fig, ax = new_figure(6.4, 3.8)
    for ln, c in _curves(runs, block).items():
        x = (np.arange(c.shape[1]) + 1) * block
        ax.plot(x, c.mean(axis=0), color=COLORS[ln], label=f"{LEARNER_NAMES[ln]} ({c.shape[0]} runs)")
        ax.fill_between(x, c.min(axis=0), c.max(axis=0), color=COLORS[ln], alpha=0.2)
    ax.set_xlabel("learning trial")
    ax.set_ylabel(f"failures per {block} trials")
    ax.set_ylim(0, block)
    ax.set_title("biped balance: failures while learning")
    ax.legend(fontsize=9)
    return fig


# ---------------------------------------------------------------------- frames
def trial_frames(
    trace: Mapping, *, every: int = 2, zmp_limit_mm: float = 70.0, size: tuple[float, float] = (7.2, 3.4), dpi: int = 80
) -> list[np.ndarray]:
    """RGB frames of a recorded trial: frontal plane (left) and soles from above (right).

    Left: the legs as a parallelogram leaning by the recorded ankle roll (schematic lengths),
    the push as an arrow at the pelvis (N). Right: the pads as circles whose area grows with
    their force (N), the support polygon (hull of the loaded pads), the ZMP of eq. (6) with its
    recent trail, and the ZMP constraint (dashed).

    Args:
        trace: a recorded trial (``TrialResult.trace`` or the results file's ``trace``).
        every: one frame per this many ticks.
        zmp_limit_mm: the ZMP constraint drawn, mm.
        size: figure size, inches.
        dpi: resolution.
    """
    import matplotlib.pyplot as plt
    from qlab.sim.biped import convex_hull

    ang = np.asarray(trace["angle_deg"])
    push = np.asarray(trace["push_n"])
    pads_n = np.asarray(trace["pads_n"])
    pads = np.asarray(trace["pads_mm"])
    n = len(ang)
    zmp = np.array([_zmp(pads_n[t], pads[t]) for t in range(n)])
    mid = pads[0].mean(axis=0)
    feet_y = np.array([pads[0][:4, 1].mean(), pads[0][4:, 1].mean()]) - mid[1]
    leg, pelvis_h = 250.0, 290.0  # mm, schematic
    from matplotlib.patches import FancyArrowPatch, Polygon, Rectangle

    fig, (a1, a2) = plt.subplots(1, 2, figsize=size, dpi=dpi)
    # static scenery
    a1.axhline(0, color="0.5", lw=1)
    for fy in feet_y:
        a1.add_patch(Rectangle((fy - 37, 0), 74, 8, color="0.3"))
    a1.set_xlim(-260, 260)
    a1.set_ylim(-10, pelvis_h + 90)
    a1.set_aspect("equal")
    a1.set_xlabel("y (mm)")
    for s in (-1, 1):
        a2.axvline(s * zmp_limit_mm, color="#c00000", ls="--", lw=0.8)
    a2.set_xlim(-100, 100)
    a2.set_ylim(-70, 70)
    a2.set_aspect("equal")
    a2.set_xlabel("y (mm)")
    a2.set_ylabel("x (mm)")
    # moving artists
    legs = [a1.plot([], [], color="0.2", lw=6, solid_capstyle="round")[0] for _ in feet_y]
    body = Rectangle((0, 0), np.ptp(feet_y) + 40, 40, color="#1f4e99")
    a1.add_patch(body)
    arrow = FancyArrowPatch((0, 0), (0, 0), arrowstyle="-|>", mutation_scale=15, color="#e08000", lw=2.5)
    a1.add_patch(arrow)
    force_text = a1.text(0, 0, "", ha="center", fontsize=8, color="#e08000")
    title1 = a1.text(0.5, 1.02, "", transform=a1.transAxes, ha="center", fontsize=9)
    poly = Polygon(np.zeros((3, 2)), closed=True, color="#9ecae1", alpha=0.6, label="support polygon")
    a2.add_patch(poly)
    p0 = pads[0] - mid
    dots = a2.scatter(p0[:, 1], p0[:, 0], s=10, color="#e08000", alpha=0.8, label="pads (area ~ N)")
    (trail,) = a2.plot([], [], color="#c00000", lw=1, alpha=0.6)
    (zdot,) = a2.plot([], [], "o", color="#c00000", ms=7, label="ZMP")
    a2.legend(fontsize=8, loc="upper center", bbox_to_anchor=(0.5, -0.2), ncol=3, frameon=False)  # off the pads
    title2 = a2.text(0.5, 1.02, "", transform=a2.transAxes, ha="center", fontsize=9)
    movers = [(a1, x) for x in (*legs, body, arrow, force_text, title1)] + [
        (a2, x) for x in (poly, dots, trail, zdot, title2)
    ]
    for _, x in movers:
        x.set_animated(True)  # blitting: the axes, ticks and legend are drawn once
    fig.tight_layout()
    fig.canvas.draw()
    background = fig.canvas.copy_from_bbox(fig.bbox)
    z = zmp - mid
    frames = []
    for t in range(0, n, every):
        th = math.radians(ang[t])
        dy = leg * math.sin(th)
        top = 40 + leg * math.cos(th)
        for ln, fy in zip(legs, feet_y, strict=True):
            ln.set_data([fy, fy + dy], [40, top])
        body.set_xy((feet_y.min() + dy - 20, top - 5))
        if push[t]:
            s = np.sign(push[t])
            length = 25 * abs(push[t])
            arrow.set_positions((-s * (85 + length) + dy, top + 15), (-s * 85 + dy, top + 15))
            arrow.set_visible(True)
            force_text.set_position((-s * (95 + length) + dy, top + 35))
            force_text.set_text(f"{abs(push[t]):.1f} N")
        else:
            arrow.set_visible(False)
            force_text.set_text("")
        title1.set_text(f"t = {t * 0.02:.2f} s, ankle roll {ang[t]:+.1f} deg")
        p = pads[t] - mid
        f = pads_n[t]
        loaded = p[f > 1e-3]
        if len(loaded) >= 3:
            hull = convex_hull(loaded)
            poly.set_xy(hull[:, ::-1])
            poly.set_visible(True)
        else:
            poly.set_visible(False)
        dots.set_offsets(p[:, ::-1])
        dots.set_sizes(10 + 25 * f)
        lo = max(0, t - 25)
        trail.set_data(z[lo : t + 1, 1], z[lo : t + 1, 0])
        zdot.set_data([z[t, 1]], [z[t, 0]])
        title2.set_text(f"ZMP_y {trace['zmp_y_mm'][t]:+.0f} mm")
        fig.canvas.restore_region(background)
        for ax, x in movers:
            ax.draw_artist(x)
        frames.append(np.asarray(fig.canvas.buffer_rgba())[:, :, :3].copy())
    plt.close(fig)
    return frames


def pick_trace(runs: Sequence[Mapping], prefer: str = "two-mode") -> Mapping | None:
    """A recorded test trial to show (a success if there is one; None if nothing was recorded).

    The first success of the ``prefer`` learner, else any learner's first success, else the
    longest recorded trial; the trace gets the run's ``learner`` and ``seed``.
    """
    recorded = [r for r in runs if r.get("trace") is not None]
    if not recorded:
        return None
    order = [r for r in recorded if r["learner"] == prefer] + [r for r in recorded if r["learner"] != prefer]
    for r in order:
        if not r["trace"]["failed"]:
            return r["trace"] | {"learner": r["learner"], "seed": r["seed"]}
    r = max(recorded, key=lambda r: r["trace"]["ticks"])
    return r["trace"] | {"learner": r["learner"], "seed": r["seed"]}


def _zmp(f: np.ndarray, p: np.ndarray) -> np.ndarray:
    from qlab.sim.biped import zmp_from_pads

    z = zmp_from_pads(f, p)
    return np.array([np.nan, np.nan]) if z is None else z


def write_trial_gif(trace: Mapping, path: str | Path, *, every: int = 2) -> Path:
    """Write :func:`trial_frames` as a real-time GIF (50 / ``every`` frames per second)."""
    from qlab.sim.replay import write_gif

    return write_gif(trial_frames(trace, every=every), path, fps=50.0 / every)


# ---------------------------------------------------------------------- claims
def paired_p_value(diffs: Sequence[float], *, draws: int = 4096, seed: int = 0) -> float:
    """One-sided sign-flip permutation p-value that the mean paired difference exceeds 0.

    Exact over all 2^n sign patterns for n <= 12, otherwise ``draws`` random patterns. The
    observed pattern counts, so p >= 1 / 2^n (with 5 seeds, p >= 1/32).
    """
    d = np.asarray(diffs, dtype=float)
    if d.size == 0:
        return 1.0
    obs = d.mean()
    if d.size <= 12:
        signs = np.array(list(itertools.product((1.0, -1.0), repeat=d.size)))
    else:
        rng = np.random.default_rng(seed)
        signs = rng.choice((1.0, -1.0), size=(draws, d.size))
        signs[0] = 1.0
    means = (signs * d).mean(axis=1)
    return float((means >= obs - 1e-12).mean())


def _paired_rule(key: str, what: str, paper: str):
    from qlab.analysis.report.claims import Effect, Outcome, Rule

    paper_effect = float(PARK_BIPED_RESULTS["two-mode"][key] - PARK_BIPED_RESULTS["q"][key])

    def test(ev: Mapping) -> Outcome:
        q, tm = np.asarray(ev["q"], float), np.asarray(ev["two-mode"], float)
        if q.size == 0:
            return Outcome(False, "no paired runs", None)
        d = tm - q
        p = paired_p_value(d)
        holds = bool(d.mean() > 0 and p <= 0.05)
        eff = Effect.of_mean(d, paper=paper_effect)
        lo, hi = eff.ci95
        ours = (
            f"two-mode {tm.mean():.1f} vs Q-learning {q.mean():.1f} {what} of {ev.get('test_trials', 80)} "
            f"(mean over {q.size} paired seeds; two-mode ahead in {int((d > 0).sum())}, behind in "
            f"{int((d < 0).sum())}; one-sided sign-flip p = {p:.3f}; difference {eff.estimate:+.1f}, 95 % interval "
            f"[{lo:+.1f}, {hi:+.1f}] against the paper's {paper_effect:+.0f})"
        )
        return Outcome(holds, ours, float(d.mean()), effect=eff)

    return Rule(
        key=f"biped.two_mode_more_{key}",
        source=f"{TAG} 3.3, Table 1",
        claim=f"two-mode Q-learning has more {what} than Q-learning in 80 test trials",
        paper=paper,
        text=(
            f"holds if two-mode's mean {what} over the seeds exceed Q-learning's, paired by seed (both "
            "learners meet the same pushes), with a one-sided sign-flip permutation p-value <= 0.05; "
            "inconclusive if the 95 % t-interval of the paired difference contains both 0 and the paper's "
            f"difference ({paper_effect:+.0f})"
        ),
        test=test,
        null="learner labels swapped at random within each seed's pair",
        why=lambda ev: test(ev).ours,
    )


RULES = {
    "successes": _paired_rule("successes", "successes", "33 vs 19 of 80"),
    "longer_than_100": _paired_rule("longer_than_100", "trials longer than 100 ticks", "49 vs 30 of 80"),
}


def _evidence(runs: Sequence[Mapping], key: str) -> dict:
    ev = paired(runs, key)
    tt = [len(r["test_ticks"]) for r in runs if "test_ticks" in r]
    ev["test_trials"] = tt[0] if tt else int(PARK_BIPED["test_trials"])
    return ev


def null_draws(evidence: Mapping, n: int = 200, seed: int = 0):
    """Evidence with the learner labels swapped at random within each seed (no learner effect)."""
    rng = np.random.default_rng(np.random.SeedSequence([seed, 12]))
    q, tm = np.asarray(evidence["q"]), np.asarray(evidence["two-mode"])
    for _ in range(n):
        swap = rng.random(q.size) < 0.5
        yield dict(evidence) | {"q": np.where(swap, tm, q), "two-mode": np.where(swap, q, tm)}


def bootstrap_draws(evidence: Mapping, n: int = 200, seed: int = 0):
    """Evidence resampled over seeds with replacement (pairs kept together)."""
    rng = np.random.default_rng(np.random.SeedSequence([seed, 13]))
    q, tm = np.asarray(evidence["q"]), np.asarray(evidence["two-mode"])
    for _ in range(n):
        idx = rng.integers(0, q.size, q.size)
        yield dict(evidence) | {"q": q[idx], "two-mode": tm[idx]}


def claims(runs: Sequence[Mapping], *, null: int = 200, bootstrap: int = 200, seed: int = 0) -> list:
    """Judge every rule of :data:`RULES` on ``runs``: a list of ``ClaimResult`` (the report's rows)."""
    from qlab.analysis.report.claims import judge

    out = []
    for key, rule in RULES.items():
        ev = _evidence(runs, key)
        out.append(judge(rule, ev, null=null_draws(ev, null, seed), bootstrap=bootstrap_draws(ev, bootstrap, seed)))
    return out


def tau_sensitivity(runs_default: Sequence[Mapping], *, null: int = 200, bootstrap: int = 200, seed: int = 0) -> list:
    """One row per tau of :data:`TAU_GRID`: each rule judged on that tau's paired seeds.

    The default's row uses the first :data:`TAU_SEEDS` seeds of ``runs_default`` (the same seeds
    as the other rows); a tau whose preset is not shipped gets a row saying so.

    Returns:
        [{"tau", "seeds", "command", "claims": {rule key: {"verdict", "estimate", "ci95", "n"}}} or
        {"tau", "missing": command}].
    """
    from qlab.analysis.report.claims import judge

    rows = []
    for tau in TAU_GRID:
        if tau == TAU_DEFAULT:
            keep = set(range(TAU_SEEDS))
            runs = [r for r in runs_default if int(r["seed"]) in keep]
            command = PRESET_COMMAND
        else:
            path = tau_preset(tau)
            if not path.exists():
                rows.append({"tau": tau, "missing": tau_command(tau)})
                continue
            res = load_results(path, expect_sha256=TAU_SHA256.get(tau, ""))
            runs, command = res["runs"], res["command"]
        row = {"tau": tau, "seeds": len({int(r["seed"]) for r in runs}), "command": command, "claims": {}}
        for key, rule in RULES.items():
            ev = _evidence(runs, key)
            c = judge(rule, ev, null=null_draws(ev, null, seed), bootstrap=bootstrap_draws(ev, bootstrap, seed))
            row["claims"][rule.key] = {
                "verdict": c.verdict,
                "estimate": c.value,
                "ci95": None if c.ci95 is None else [float(v) for v in c.ci95],
                "n": c.n,
            }
        rows.append(row)
    return rows
