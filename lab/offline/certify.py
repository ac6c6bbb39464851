"""A certificate of the best gait from a partly measured posture graph, and what to measure next.

The exact optimum of a reward database is its maximum mean cycle ([Hara] 4.2's motion forms
are cycles; :func:`qlab.offline.exact.karp`). When only some transitions have been executed, and
those only a few times, the optimum can still be bracketed:

- **Measured transitions** get a two-sided confidence interval ``mean +/- q s / sqrt(n)``. A
  transition with at least :data:`OWN_SPREAD_MIN` repeats uses its own sample standard
  deviation ``s`` and Student's t quantile with ``n - 1`` degrees of freedom (exact for normal
  noise); one with fewer uses the larger of its own spread and the robot's pooled spread (the
  :data:`POOLED_QUANTILE` quantile of the per-transition standard deviations measured so far)
  with the normal quantile. A few repeats say little about a transition's own noise, and
  Student's t with 3 degrees of freedom at the levels below is about 1,000: the pooled spread is
  an assumption (that no transition is much noisier than the robot's 90th percentile), stated in
  every certificate.
- **Simultaneous, at any stopping time** (``anytime=True``, the adaptive build). A build chooses
  how often to execute each transition from what it has seen, and stops when the certificate
  says so, so a transition's count ``n`` is itself random. Its interval at count ``n`` is
  therefore taken at error ``a / (S^2 zeta(1.2) n^1.2)``, ``a = 1 - confidence``: summed over
  all ``S^2`` transitions and all counts ``n = 1, 2, ...`` the errors add up to ``a``, so with
  probability at least ``confidence`` *every* interval holds at *every* count, whatever the
  build measured and whenever it stopped (a union bound over each transition's sample path: a
  confidence sequence per transition). The certificate may be checked after every batch.
- **Fixed counts** (``anytime=False``, a database whose counts were fixed in advance, such as an
  exhaustive build): Bonferroni over the ``m`` measured transitions, each interval at error
  ``a / m``.
- **Unmeasured transitions** get the deterministic physical bound ``[-B, B]`` of one
  transition's travel (``B`` from the robot's geometry, computed by the caller; the adaptive
  build states its derivation and assumption). Measured intervals are clipped to it.
- **Failing transitions** (any execution flagged failed) are not part of any gait, in either
  graph, as for the exact optimum of a database (failures end a trial).

The **incumbent** is the maximum mean cycle under the lower bounds over measured transitions
only; its value ``L`` is a lower bound of its true mean. The **challenger** is the maximum mean
cycle under the upper bounds over every transition (unmeasured ones at ``B``); its value ``U``
bounds the true optimum from above. If every interval holds, ``L <= true(incumbent) <= opt <= U``.
The incumbent is **certified** when ``L > 0`` and ``U - L <= tolerance * L``; then, at the
stated confidence, its true mean falls short of the optimum by at most ``tolerance`` of the
optimum: opt - true(inc) <= U - L <= tol L <= tol true(inc) <= tol opt.

:func:`next_cycles` chooses what to measure next: the optimistic cycles (upper-bound weights)
that could still beat the incumbent by more than the tolerance, plus the incumbent itself
when it is the widest, in the LUCB manner of best-arm identification (Kalyanakrishnan et al.
2012, "PAC subset selection in stochastic multi-armed bandits").

numpy only (no simulator): the adaptive build (``qlab.measure.adaptive``) runs it between batches.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from qlab.errors import QlabError
from qlab.offline.exact import Cycle, karp
from qlab.offline.mdp import TabularMDP
from qlab.stats import t_quantile, t_sf  # noqa: F401  (t_quantile is part of this module's API)

__all__ = [
    "t_quantile",
    "anytime_error",
    "Bounds",
    "Certificate",
    "normal_quantile",
    "bonferroni_z",
    "edge_bounds",
    "certify",
    "closes",
    "next_cycles",
    "partial_mdp",
    "OWN_SPREAD_MIN",
    "POOLED_QUANTILE",
]

OWN_SPREAD_MIN = 16  # repeats from which a transition's own sample std (and Student's t) is used alone
POOLED_QUANTILE = 0.9  # quantile of measured per-transition stds used below OWN_SPREAD_MIN repeats
ANYTIME_EXPONENT = 1.2  # the error at count n falls as n ** -1.2 (anytime bounds)
ZETA_ANYTIME = 5.591582441177751  # zeta(1.2) = sum over n >= 1 of n ** -1.2


def normal_quantile(p: float) -> float:
    """Phi^-1(p) of the standard normal, by bisection on ``math.erfc`` (to 1e-12).

    Args:
        p: probability in (0, 1).
    """
    if not 0.0 < p < 1.0:
        raise QlabError(f"probability must lie in (0, 1), got {p!r}")
    lo, hi = -40.0, 40.0
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if 0.5 * math.erfc(-mid / math.sqrt(2.0)) < p:
            lo = mid
        else:
            hi = mid
        if hi - lo < 1e-12:
            break
    return 0.5 * (lo + hi)


def anytime_error(confidence: float, n_transitions: int, count) -> np.ndarray:
    """Each interval's two-sided error at ``count`` repeats (anytime bounds).

    Over ``n_transitions`` transitions and every count 1, 2, ... the errors sum to ``1 - confidence``.
    """
    c = np.maximum(np.asarray(count, dtype=np.float64), 1.0)
    return (1.0 - float(confidence)) / (max(1, int(n_transitions)) * ZETA_ANYTIME * c**ANYTIME_EXPONENT)


def bonferroni_z(confidence: float, n_intervals: int) -> float:
    """The normal quantile of ``n_intervals`` two-sided normal intervals that hold together with ``confidence``."""
    if not (isinstance(confidence, float | int) and 0.0 < confidence < 1.0):
        raise QlabError(f"confidence must lie in (0, 1), got {confidence!r}")
    m = max(1, int(n_intervals))
    return normal_quantile(1.0 - (1.0 - float(confidence)) / (2.0 * m))


@dataclass(frozen=True)
class Bounds:
    """Per-transition bounds of the mean travel (physical units, e.g. mm per step).

    Attributes:
        lower: (S, S) lower bounds; -B where unmeasured.
        upper: (S, S) upper bounds; +B where unmeasured.
        measured: (S, S) bool, at least one finite sample and no failure.
        allowed: (S, S) bool, may be part of a gait (no failed execution).
        z: the largest normal quantile used with the pooled spread (below :data:`OWN_SPREAD_MIN` repeats).
        pooled_std: the pooled spread used below :data:`OWN_SPREAD_MIN` repeats (NaN if none).
        confidence: the confidence all intervals hold at together.
        anytime: the intervals hold at every count (a confidence sequence per transition), not
            only at counts fixed in advance.
        t_max: the largest Student-t quantile used (NaN if none).
    """

    lower: np.ndarray
    upper: np.ndarray
    measured: np.ndarray
    allowed: np.ndarray
    z: float
    pooled_std: float
    confidence: float
    anytime: bool = False
    t_max: float = math.nan

    @property
    def width(self) -> np.ndarray:
        """(S, S) upper - lower."""
        return self.upper - self.lower


def edge_bounds(
    mean: np.ndarray,
    std: np.ndarray,
    count: np.ndarray,
    physical: np.ndarray,
    *,
    confidence: float = 0.95,
    failed: np.ndarray | None = None,
    anytime: bool = False,
) -> Bounds:
    """Simultaneous confidence bounds of every transition's mean (module docstring).

    Args:
        mean: (S, S) mean travel per transition (NaN where unmeasured), e.g. mm.
        std: (S, S) sample std over repeats (NaN where fewer than 2 repeats), same unit.
        count: (S, S) number of finite samples.
        physical: (S, S) physical bound B >= 0 of one transition's |travel|, same unit.
        confidence: simultaneous confidence of all intervals, in (0, 1).
        failed: (S, S) bool, transitions with a failed execution (not part of any gait).
        anytime: intervals valid at every count and any stopping time (the counts were chosen
            from the data, as by the adaptive build); False: Bonferroni over the measured
            transitions, valid when the counts were fixed in advance.
    """
    mean = np.asarray(mean, dtype=np.float64)
    std = np.asarray(std, dtype=np.float64)
    count = np.asarray(count)
    b = np.asarray(physical, dtype=np.float64)
    n = mean.shape[0]
    for name, arr in (("std", std), ("count", count), ("physical", b)):
        if arr.shape != mean.shape or mean.shape != (n, n):
            raise QlabError(f"{name} has shape {arr.shape}, expected {(n, n)}")
    if not (np.isfinite(b).all() and (b >= 0).all()):
        raise QlabError("physical bounds must be finite and >= 0")
    allowed = np.ones((n, n), bool) if failed is None else ~np.asarray(failed, dtype=bool)
    measured = (count >= 1) & np.isfinite(mean) & allowed
    m = int(measured.sum())
    if anytime:
        err = anytime_error(confidence, n * n, count)
    else:
        err = np.full(mean.shape, (1.0 - float(confidence)) / max(1, m))
    spread_known = measured & (count >= 2) & np.isfinite(std)
    pooled = float(np.quantile(std[spread_known], POOLED_QUANTILE)) if spread_known.any() else math.nan
    s = np.where(spread_known, std, 0.0)
    few = measured & (count < OWN_SPREAD_MIN)
    own = measured & ~few
    q = np.zeros(mean.shape)
    for n_i in np.unique(count[measured]):  # one quantile per count (the error depends on nothing else)
        sel = measured & (count == n_i)
        p = 1.0 - float(err[sel][0]) / 2.0
        q[sel & few] = normal_quantile(p)
        if n_i >= OWN_SPREAD_MIN:
            q[sel & own] = t_quantile(p, float(n_i) - 1.0)
    z = float(q[few].max()) if few.any() else normal_quantile(1.0 - float(err.min() if m else err.max()) / 2.0)
    t_max = float(q[own].max()) if own.any() else math.nan
    if math.isnan(pooled):
        half = np.where(measured, np.inf, 0.0)  # no spread known anywhere: the physical bound is all we have
    else:
        s = np.where(few, np.maximum(s, pooled), s)
        half = q * s / np.sqrt(np.maximum(count, 1))
    lower = np.where(measured, np.maximum(mean - half, -b), -b)
    upper = np.where(measured, np.minimum(mean + half, b), b)
    lower = np.minimum(lower, upper)  # a mean outside +/-B (the assumption broke) keeps an interval
    return Bounds(lower, upper, measured, allowed, float(z), pooled, float(confidence), bool(anytime), t_max)


@dataclass(frozen=True)
class Certificate:
    """The bracket of the best cycle's mean (physical units per step).

    Attributes:
        incumbent: best cycle under lower bounds over measured transitions (None if none).
        lower: its lower-bound mean L (-inf without an incumbent).
        incumbent_mean: its mean under the measured means.
        challenger: best cycle under upper bounds over all allowed transitions.
        upper: its upper-bound mean U.
        tolerance: relative tolerance.
        confidence: simultaneous confidence of the bounds.
        certified: L > 0 and U - L <= tolerance * L.
        z: the normal quantile of the bounds.
        unmeasured_on_challenger: unmeasured transitions on the challenger.
    """

    incumbent: Cycle | None
    lower: float
    incumbent_mean: float
    challenger: Cycle
    upper: float
    tolerance: float
    confidence: float
    certified: bool
    z: float
    unmeasured_on_challenger: int = 0
    extra: dict = field(default_factory=dict)
    anytime: bool = False
    t_max: float = math.nan

    @property
    def gap(self) -> float:
        """U - L (inf without an incumbent)."""
        return self.upper - self.lower

    def to_dict(self) -> dict:
        """JSON-able record (what a database's provenance stores)."""

        def cyc(c):
            return None if c is None else [int(s) for s in c.states]

        finite = lambda x: float(x) if math.isfinite(x) else None  # noqa: E731
        return {
            "cycle": cyc(self.incumbent),
            "lower": finite(self.lower),
            "mean": finite(self.incumbent_mean),
            "challenger": cyc(self.challenger),
            "upper": finite(self.upper),
            "gap": finite(self.gap),
            "tolerance": float(self.tolerance),
            "confidence": float(self.confidence),
            "z": float(self.z),
            "anytime": bool(self.anytime),
            "t_max": finite(self.t_max),
            "certified": bool(self.certified),
            **self.extra,
        }


def _cycle_edges(c: Cycle) -> list[tuple[int, int]]:
    s = list(c.states)
    return list(zip(s, s[1:] + s[:1], strict=True))


def closes(lower: float, upper: float, tolerance: float) -> bool:
    """The certificate's rule: L > 0 and U - L <= tolerance x L (the incumbent within tolerance of the optimum)."""
    return bool(lower > 0 and upper - lower <= tolerance * lower)


def certify(bounds: Bounds, mean: np.ndarray, *, tolerance: float = 0.02) -> Certificate:
    """The certificate of the bounds (module docstring).

    Args:
        bounds: from :func:`edge_bounds`.
        mean: (S, S) measured means (for the incumbent's point estimate).
        tolerance: relative tolerance (0.02 = the certified gait is within 2 % of the optimum).
    """
    if not (isinstance(tolerance, float | int) and 0.0 <= tolerance < 1.0):
        raise QlabError(f"tolerance must lie in [0, 1), got {tolerance!r}")
    n = bounds.lower.shape[0]
    nxt = np.broadcast_to(np.arange(n, dtype=np.int64), (n, n))
    challenger = karp(nxt, bounds.upper, bounds.allowed)
    incumbent = None
    lower = -math.inf
    inc_mean = math.nan
    has_cycle = bounds.measured.any() and _has_cycle(bounds.measured)
    if has_cycle:
        incumbent = karp(nxt, np.where(bounds.measured, bounds.lower, 0.0), bounds.measured)
        lower = incumbent.mean
        inc_mean = float(np.mean([mean[s, t] for s, t in _cycle_edges(incumbent)]))
    upper = challenger.mean
    ok = incumbent is not None and closes(lower, upper, tolerance)
    unmeasured = sum(1 for s, t in _cycle_edges(challenger) if not bounds.measured[s, t])
    return Certificate(
        incumbent,
        lower,
        inc_mean,
        challenger,
        upper,
        float(tolerance),
        bounds.confidence,
        ok,
        bounds.z,
        unmeasured,
        anytime=bounds.anytime,
        t_max=bounds.t_max,
    )


def _has_cycle(edges: np.ndarray) -> bool:
    """True if the directed graph of ``edges`` (S, S bool) has a cycle (Kahn's algorithm)."""
    e = edges.copy()
    indeg = e.sum(axis=0)
    alive = np.ones(e.shape[0], bool)
    stack = list(np.flatnonzero(indeg == 0))
    while stack:
        v = stack.pop()
        alive[v] = False
        for w in np.flatnonzero(e[v]):
            e[v, w] = False
            indeg[w] -= 1
            if indeg[w] == 0:
                stack.append(int(w))
    return bool(alive.any())


def next_cycles(
    bounds: Bounds, cert: Certificate, *, max_cycles: int = 16, max_repeats: int | None = None, count=None
) -> list[tuple[int, ...]]:
    """The cycles to execute next: those that can still change the answer.

    Repeatedly takes the best cycle under upper bounds; if its upper mean exceeds
    ``L (1 + tolerance)`` it could beat the incumbent, so it is chosen, and its transitions'
    upper bounds are lowered to their lower bounds before the next search (so the next cycle
    differs). The incumbent is added when its own width is at least the challenger's (both
    ends of the bracket must shrink). Transitions already at ``max_repeats`` cannot be refined:
    a cycle made only of them is not chosen (and its transitions are lowered likewise).

    Args:
        bounds: current bounds.
        cert: current certificate.
        max_cycles: at most this many cycles.
        max_repeats: repeat cap per transition (None: no cap).
        count: (S, S) executions so far (needed with ``max_repeats``).

    Returns:
        Cycles as posture tuples (closed: the last posture leads back to the first).
    """
    n = bounds.lower.shape[0]
    nxt = np.broadcast_to(np.arange(n, dtype=np.int64), (n, n))
    upper = bounds.upper.copy()
    full = np.zeros((n, n), bool)
    if max_repeats is not None and count is not None:
        full = (np.asarray(count) >= max_repeats) & bounds.measured
    threshold = cert.lower + cert.tolerance * max(cert.lower, 0.0) if cert.incumbent is not None else -math.inf
    out: list[tuple[int, ...]] = []
    seen: set[tuple[int, ...]] = set()
    if cert.incumbent is not None:
        inc_edges = _cycle_edges(cert.incumbent)
        ch_edges = _cycle_edges(cert.challenger)
        w_inc = np.mean([bounds.width[e] for e in inc_edges])
        w_ch = np.mean([bounds.width[e] for e in ch_edges])
        if w_inc >= w_ch and not all(full[e] for e in inc_edges):
            out.append(cert.incumbent.states)
            seen.add(cert.incumbent.states)
    for _ in range(50 * max_cycles):
        if len(out) >= max_cycles:
            break
        c = karp(nxt, upper, bounds.allowed)
        if c.mean <= threshold:
            break
        edges = _cycle_edges(c)
        for e in edges:
            upper[e] = bounds.lower[e] if bounds.measured[e] else min(bounds.lower[e], 0.0)
        if all(full[e] for e in edges) or c.states in seen:
            continue
        out.append(c.states)
        seen.add(c.states)
    return out


def partial_mdp(db, reward: str = "rx", *, start: int | None = None) -> TabularMDP:
    """The MDP of a partly measured database: unmeasured transitions are not actions.

    Valid actions are the transitions with at least one finite sample; the others are invalid
    (``next_state = s``, reward 0, as :class:`qlab.offline.mdp.TabularMDP` defines invalid
    entries), so learners and exact references never take them. A complete database gives
    the same MDP as ``TabularMDP.from_database``.

    Args:
        db: a :class:`qlab.formats.reward_db.RewardDatabase` (possibly incomplete).
        reward: reward name.
        start: start posture; default the posture closest to all joints at 0 degrees (it must
            have a measured transition).
    """
    if reward not in db.reward:
        raise QlabError(f"unknown reward {reward!r}; this database has: {', '.join(sorted(db.reward))}")
    r = np.asarray(db.reward[reward], dtype=np.float64)
    n = r.shape[0]
    valid = (np.asarray(db.count) >= 1) & np.isfinite(r)
    if not valid.any():
        raise QlabError("the database has no measured transition")
    from qlab.formats.reward_db import REWARDS

    phys = np.asarray(db.mean[REWARDS[reward]], dtype=np.float64) if reward in REWARDS else r * float(db.scale[reward])
    if start is None:
        order = np.argsort(np.abs(np.asarray(db.postures, dtype=np.float64)).sum(axis=1), kind="stable")
        start = int(next((s for s in order if valid[s].any()), order[0]))
    if not 0 <= start < n or not valid[start].any():
        raise QlabError(f"start posture {start} has no measured transition")
    nxt = np.where(valid, np.arange(n)[None, :], np.arange(n)[:, None]).astype(np.int64)
    return TabularMDP(
        next_state=nxt,
        reward=np.where(valid, r, 0.0),
        failure=np.zeros((n, n), dtype=bool),
        terminal=np.zeros(n, dtype=bool),
        start_states=np.array([start], dtype=np.int64),
        valid=valid,
        physical=np.where(valid, phys, 0.0),
        unit=str(db.reward_unit.get(reward, "")),
        name=f"{db.robot}-{db.terrain}:{reward} (measured transitions only)",
        robot=str(db.robot),
        reward_name=reward,
        scale=float(db.scale[reward]),
    )
