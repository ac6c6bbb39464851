"""The history check of a reward database: does a transition remember the posture before it?

Each repeat of an exhaustive build executes every transition once, inside a random Euler tour,
so every transition a -> b was reached from up to ``repeats`` different predecessors p. The check
(docs/history.md) tests, per transition and per measure:

- **dependence on the predecessor**: the samples regressed on how the robot arrived in ``a``:
  for each enabled joint the direction it came from (sign of angle(a) - angle(p): +1, 0 or -1; a
  servo with a dead band stops short of its target on the side it came from), and whether the
  transition started from a settle (the first transition of a work unit, or the one after a
  failure). The statistic is the regression's R^2 and its F-test p-value; the flags are
  Benjamini-Hochberg at a false discovery rate of 0.05 over the tested transitions, among those
  whose permutation p-value (the samples shuffled among the predecessors, ``permutations``
  times) is at most 0.01 too, a guard against the F-test's normal errors where the samples are
  heavy-tailed. (A permutation p-value alone cannot go below 1 / (permutations + 1), too coarse
  for a false discovery rate over hundreds of transitions.)
- **two regimes**: the best split of the sorted samples into two groups of at least 3 explains
  at least 80 % of the variance and leaves a gap of at least 4 pooled within-group standard
  deviations (and 1 % of the measure's scale, and 0.1 mm). Simulated on 20,000 normal samples of 16 it fires
  on 0.035 % of them, on skewed (log-normal) ones on 1.4 %.

A measure is checked when it carries motion: its scale (largest mean) is at least a rig's
resolution, 1 mm (the caterpillar's dy, a fraction of a millimetre, is not). Both are computed
from what a database stores (its samples and its build config, which fix the
tours), so the check of a shipped database can be recomputed and compared.
"""

from __future__ import annotations

import math
import tomllib
import warnings

import numpy as np
from qlab.formats.history import (
    FDR,
    MULTIMODAL_GAP_MIN,
    MULTIMODAL_GAP_SCALE,
    MULTIMODAL_GAP_SD,
    MULTIMODAL_SPLIT_R2,
    PERMUTATION_GUARD,
    HistoryCheck,
    MeasureHistory,
)
from qlab.stats import f_sf

SETTLED = -1  # predecessor code: the transition started from a settle
NOT_RUN = -2  # the transition was not executed in that repeat
PERMUTATIONS = 999

FEATURES = "direction each enabled joint came from (+1, 0, -1), and a start from a settle"
MEASURES = ("dx", "dy")


def predecessors(
    n_states: int, home: int, seed: int, repeats: int, segment_length: int, failed: np.ndarray | None = None
) -> np.ndarray:
    """(R, S, S) int32: the posture each execution of a transition was reached from.

    :data:`SETTLED` where it started from a settle (a work unit's first transition, the one
    after a failed transition); the tours are the build's own (:func:`qlab.measure.builder.repeat_tour`).
    """
    from qlab.measure.builder import repeat_streams
    from qlab.measure.tours import random_euler_tour

    out = np.full((repeats, n_states, n_states), NOT_RUN, dtype=np.int32)
    for r in range(repeats):
        tour = random_euler_tour(n_states, repeat_streams(seed, r)[0], start=home)
        frm, to = tour[:-1], tour[1:]
        prev = np.empty(frm.size, dtype=np.int32)
        prev[0] = SETTLED
        prev[1:] = frm[:-1]
        prev[np.arange(frm.size) % segment_length == 0] = SETTLED  # each unit settles first
        if failed is not None:
            after = np.zeros(frm.size, dtype=bool)
            after[1:] = failed[r, frm[:-1], to[:-1]]
            prev[after] = SETTLED
        out[r, frm, to] = prev
    return out


def _features(postures: np.ndarray, a: int, prev: np.ndarray) -> np.ndarray:
    """(n, J + 1) features of the executions of a transition from ``a``: approach signs, settled."""
    settled = prev == SETTLED
    p = np.where(settled, a, prev)
    signs = np.sign(postures[a][None, :] - postures[p])
    signs[settled] = 0.0
    return np.column_stack([signs, settled.astype(np.float64)])


def _r2(hat: np.ndarray, y: np.ndarray) -> np.ndarray:
    """R^2 of the regression with hat matrix ``hat`` (intercept included) for each column of ``y``."""
    yc = y - y.mean(axis=0)
    tss = (yc**2).sum(axis=0)
    rss = ((y - hat @ y) ** 2).sum(axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(tss > 0, 1.0 - rss / tss, 0.0)


def _best_split(x: np.ndarray) -> tuple[float, float, float, float]:
    """(share of variance, gap in pooled sd, low mean, high mean) of the best 2-split (groups >= 3)."""
    x = np.sort(x)
    n = x.size
    if n < 6:
        return 0.0, 0.0, math.nan, math.nan
    tss = float(((x - x.mean()) ** 2).sum())
    if tss <= 0:
        return 0.0, 0.0, math.nan, math.nan
    best = (0.0, 0.0, math.nan, math.nan)
    c = np.cumsum(x)
    c2 = np.cumsum(x**2)
    for k in range(3, n - 2):
        ma, mb = c[k - 1] / k, (c[-1] - c[k - 1]) / (n - k)
        wa = c2[k - 1] - k * ma**2
        wb = (c2[-1] - c2[k - 1]) - (n - k) * mb**2
        share = 1.0 - (wa + wb) / tss
        if share > best[0]:
            w = math.sqrt(max(wa + wb, 0.0) / (n - 2))
            gap = (x[k] - x[k - 1]) / w if w > 0 else math.inf
            best = (float(share), float(gap), float(ma), float(mb))
    return best


def _bh(p: np.ndarray, q: float) -> np.ndarray:
    """Benjamini-Hochberg discoveries at false discovery rate ``q``."""
    m = p.size
    if m == 0:
        return np.zeros(0, dtype=bool)
    order = np.argsort(p, kind="stable")
    ok = p[order] <= q * np.arange(1, m + 1) / m
    out = np.zeros(m, dtype=bool)
    if ok.any():
        out[order[: int(np.max(np.nonzero(ok)[0])) + 1]] = True
    return out


def check_measure(
    values: np.ndarray,
    postures: np.ndarray,
    prev: np.ndarray,
    *,
    measure: str,
    unit: str = "mm",
    permutations: int = PERMUTATIONS,
    seed: int = 0,
) -> tuple[MeasureHistory, dict]:
    """The history check of one measure: its record, and per transition {"r2", "p", "flag", "multimodal"} arrays.

    Args:
        values: (R, S, S) samples (NaN: not executed or failed).
        postures: (S, J) posture angles.
        prev: (R, S, S) predecessors (:func:`predecessors`).
        measure: its name ("dx", "dy").
        unit: its unit.
        permutations: permutations per transition for the p-value.
        seed: root seed of the permutations.
    """
    stream = MEASURES.index(measure) if measure in MEASURES else len(MEASURES)
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 7701, stream]))
    _, S, _ = values.shape
    r2 = np.full((S, S), np.nan)
    pval = np.full((S, S), np.nan)
    pperm = np.full((S, S), np.nan)
    tss = np.zeros((S, S))
    multimodal = np.zeros((S, S), dtype=bool)
    regimes: dict[tuple[int, int], tuple[float, float]] = {}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # transitions never measured
        scale = float(np.nanmax(np.abs(np.nanmean(values, axis=0)))) if np.isfinite(values).any() else 0.0
    for a in range(S):
        for b in range(S):
            ok = np.isfinite(values[:, a, b]) & (prev[:, a, b] != NOT_RUN)
            y = values[ok, a, b]
            n = y.size
            if n < 6:
                continue
            tss[a, b] = float(((y - y.mean()) ** 2).sum())
            share, gap, lo, hi = _best_split(y)
            if (
                share >= MULTIMODAL_SPLIT_R2
                and gap >= MULTIMODAL_GAP_SD
                and (hi - lo) >= max(MULTIMODAL_GAP_SCALE * scale, MULTIMODAL_GAP_MIN)
            ):
                multimodal[a, b] = True
                regimes[(a, b)] = (lo, hi)
            x = np.column_stack([np.ones(n), _features(postures, a, prev[ok, a, b])])
            rank = np.linalg.matrix_rank(x)
            if rank < 2 or n < rank + 3 or tss[a, b] <= 0:
                continue
            hat = x @ np.linalg.pinv(x)
            obs = float(_r2(hat, y[:, None])[0])
            perm = np.argsort(rng.random((n, permutations)), axis=0)
            null = _r2(hat, y[perm])
            r2[a, b] = obs
            pperm[a, b] = (1.0 + float(np.sum(null >= obs - 1e-12))) / (1.0 + permutations)
            f = (obs / (rank - 1)) / max(1.0 - obs, 1e-300) * (n - rank)
            pval[a, b] = f_sf(f, rank - 1, n - rank)
    tested = np.isfinite(pval)
    flags = np.zeros((S, S), dtype=bool)
    flags[tested] = _bh(pval[tested], FDR) & (pperm[tested] <= PERMUTATION_GUARD)
    total = float(tss[tested].sum())
    share = float((r2[flags] * tss[flags]).sum() / total) if total > 0 else math.nan
    rows = []
    for a, b in zip(*np.nonzero(flags | multimodal), strict=True):
        a, b = int(a), int(b)
        rows.append(
            {
                "from": a,
                "to": b,
                "r2": None if not np.isfinite(r2[a, b]) else round(float(r2[a, b]), 4),
                "p": None if not np.isfinite(pval[a, b]) else float(f"{pval[a, b]:.4g}"),
                "p_perm": None if not np.isfinite(pperm[a, b]) else float(pperm[a, b]),
                "flag": bool(flags[a, b]),
                "multimodal": bool(multimodal[a, b]),
                "regimes": [round(v, 4) for v in regimes[(a, b)]] if (a, b) in regimes else None,
                "explained": float((r2[a, b] if np.isfinite(r2[a, b]) else 0.0) * tss[a, b]),
            }
        )
    rows.sort(key=lambda r: (-(r["flag"] + r["multimodal"]), -r["explained"], r["from"], r["to"]))
    for r in rows:
        r.pop("explained")
    record = MeasureHistory(
        measure, unit, int(tested.sum()), int(flags.sum()), int(multimodal.sum()), share, tuple(rows)
    )
    return record, {"r2": r2, "p": pval, "p_perm": pperm, "flag": flags, "multimodal": multimodal}


def check_history(
    samples: dict,
    postures: np.ndarray,
    prev: np.ndarray,
    *,
    measures: tuple[str, ...] = MEASURES,
    permutations: int = PERMUTATIONS,
    seed: int = 0,
) -> HistoryCheck:
    """The history check of a database's samples (see the module's description)."""
    postures = np.asarray(postures, dtype=np.float64)
    out = []
    for m in measures:
        rec, _ = check_measure(
            np.asarray(samples[m], dtype=np.float64), postures, prev, measure=m, permutations=permutations, seed=seed
        )
        out.append(rec)
    return HistoryCheck(FEATURES, permutations, tuple(out))


def history_of(db, *, permutations: int = PERMUTATIONS) -> HistoryCheck | None:
    """The history check of a loaded exhaustive database, or None (an adaptive build has no tours)."""
    config = db.attrs.get("config")
    if not isinstance(config, dict) or "seed" not in config or db.attrs.get("certificate") is not None:
        return None
    toml = db.robot_files.get("robot.toml")
    home = 0
    if toml is not None:
        home = int(tomllib.loads(toml.decode() if isinstance(toml, bytes) else toml).get("postures", {}).get("home", 0))
    else:
        from qlab.robots import builtin_robots, load_robot

        if db.robot in builtin_robots("crawl"):
            home = load_robot(db.robot).home
    prev = predecessors(
        db.n_states,
        home,
        int(config["seed"]),
        db.n_repeats,
        int(config.get("segment_length", 625)),
        db.samples.get("failed"),
    )
    return check_history(
        db.samples,
        db.postures,
        prev,
        measures=moving_measures(db.samples),
        permutations=permutations,
        seed=int(config["seed"]),
    )


def moving_measures(samples: dict) -> tuple[str, ...]:
    """The measures of :data:`MEASURES` that carry motion: mean travel of some transition >= 1 mm."""
    from qlab.formats.reward_db import RESOLUTION

    out = []
    for m in MEASURES:
        v = np.asarray(samples[m], dtype=np.float64)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # a transition never measured: its mean is NaN
            mean = np.nanmean(v, axis=0)
        if np.isfinite(mean).any() and float(np.nanmax(np.abs(mean))) >= RESOLUTION["mm"]:
            out.append(m)
    return tuple(out)
