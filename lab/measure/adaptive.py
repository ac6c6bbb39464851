"""The adaptive, certified build: find the best gait without executing every transition.

An exhaustive build executes all S^2 transitions ``repeats`` times. The adaptive build executes
transitions in **batches** chosen by the certificate of :mod:`qlab.offline.certify` and stops as
soon as the best cycle under lower confidence bounds is within ``tolerance`` of the best
possible cycle under upper bounds (certified at ``confidence``), or at a budget of executions:

1. From the executions so far: means, sample standard deviations and counts per transition;
   simultaneous confidence bounds for measured transitions and the physical bound
   :func:`physical_bound` for unmeasured ones.
2. The certificate: incumbent (Karp on lower bounds), challenger (Karp on upper bounds).
3. If not certified: the cycles that can still beat the incumbent by more than the tolerance
   (:func:`qlab.offline.certify.next_cycles`), each walked ``reps`` times in a row (a cycle is a
   closed walk: every transition on it is executed once per lap, the Euler-tour property of
   the exhaustive build restricted to the chosen transitions), the cycles chained into walks
   of about ``unit_length`` transitions. The posture graph is complete, so a connecting step
   between two cycles is a single transition; it is executed and recorded like every other.
4. The walks of a batch run as work units on the same executors as the exhaustive build
   (local process pool, ``--workers 1`` in-process, or a Dask cluster), through
   :func:`qlab.measure.builder.run_walk`, which uses the exhaustive build's world, rig
   perturbation (one per walk, a "session"), settle-in and rebase policy. Every unit is
   checkpointed (:class:`qlab.measure.builder.Checkpoint`, with the build's fingerprint and a
   checksum); the choice of batches is a deterministic function of the executions, so a
   killed build resumes by replaying its decisions over the checkpointed units. One build per
   target (:class:`qlab.measure.builder.BuildLock`).

The published database stores every execution: ``samples`` has as many repeats as the most
executed transition; a transition executed fewer times has NaN samples (never executed) in
the remaining repeats and ``count`` 0 where it was never executed (``complete`` is False, as
the format allows). The root attr ``certificate`` holds the certificate (cycle, bounds,
tolerance, confidence, certified or not), the physical bound's derivation and the counts.

**Physical bound of an unmeasured transition** (stated assumption): during one transition at
least one point of the robot stays in contact with the ground without slipping, and the robot
does not tip over as a whole. Then the measured point moves by at most the change of its
position relative to that contact point, and rotating joint j by |d theta_j| moves any point
relative to any other by at most |d theta_j| r_j (arc length), r_j the largest distance from
joint j's axis to any corner of any link's bounding box over all postures. So
``B(s, t) = sum_j |theta_j(t) - theta_j(s)| r_j + slack``, the slack (default 1 mm) covering
settling without joint motion. :func:`bound_violations` checks the assumption on exhaustive
databases (every sample against its bound).
"""

from __future__ import annotations

import concurrent.futures as cf
import dataclasses
import hashlib
import json
import math
import os
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
from qlab import __version__
from qlab.errors import QlabError
from qlab.formats import h5io
from qlab.formats import reward_db as dbfile
from qlab.formats.second_order import SecondOrder
from qlab.measure import builder
from qlab.offline.certify import (
    OWN_SPREAD_MIN,
    Bounds,
    Certificate,
    anytime_error,
    certify,
    closes,
    edge_bounds,
    next_cycles,
    normal_quantile,
    t_quantile,
)
from qlab.offline.exact import Cycle

__all__ = [
    "AdaptiveConfig",
    "AdaptiveResult",
    "Measurements",
    "physical_bound",
    "bound_violations",
    "run_loop",
    "replay_build",
    "context_intervals",
    "pair_bounds",
    "certify_pairs",
    "adaptive_build",
]

ADAPTIVE_VERSION = 1  # part of the fingerprint


TOLERANCE_RANGE = (0.01, 0.5)  # relative tolerance of a certificate: the documented range of --tolerance


@dataclass(frozen=True)
class AdaptiveConfig:
    """How the adaptive build decides (all part of the build's fingerprint).

    Attributes:
        tolerance: relative tolerance of the certificate (0.02: within 2 % of the optimum).
        confidence: simultaneous confidence of all bounds.
        budget: at most this many transition executions (None: until certified or stuck).
        max_repeats: at most this many executions of one transition.
        cycles_per_batch: cycles chosen per batch (0: max(16, S / 2)).
        unit_length: transitions per work unit (walk), about.
        slack_mm: mm, the physical bound's allowance for settling without joint motion.
        history: history-aware certificate (:func:`certify_pairs`) on the graph of (previous,
            current) posture pairs, each step bounded in the context it was executed in; used
            where the robot has at most 1024 pairs (the caterpillar's 625), else first order.
    """

    tolerance: float = 0.02
    confidence: float = 0.95
    budget: int | None = None
    max_repeats: int = 1024
    cycles_per_batch: int = 0
    unit_length: int = 200
    slack_mm: float = 1.0
    history: bool = True

    def __post_init__(self):
        if not (isinstance(self.tolerance, float | int) and 0.0 < self.tolerance < 1.0):
            raise QlabError(f"--tolerance must lie in (0, 1), got {self.tolerance!r}")
        if not (isinstance(self.confidence, float | int) and 0.0 < self.confidence < 1.0):
            raise QlabError(f"--confidence must lie in (0, 1), got {self.confidence!r}")
        if self.budget is not None and (isinstance(self.budget, bool) or not isinstance(self.budget, int)):
            raise QlabError(f"--budget must be a whole number of executions, got {self.budget!r}")
        if self.budget is not None and self.budget < 1:
            raise QlabError(f"--budget must be at least 1 execution, got {self.budget}")
        if not (isinstance(self.max_repeats, int) and 1 <= self.max_repeats <= builder.MAX_REPEATS):
            raise QlabError(f"max_repeats must be an integer in 1..{builder.MAX_REPEATS}, got {self.max_repeats!r}")
        if not (isinstance(self.cycles_per_batch, int) and self.cycles_per_batch >= 0):
            raise QlabError(f"cycles_per_batch must be an integer >= 0, got {self.cycles_per_batch!r}")
        if not (isinstance(self.unit_length, int) and self.unit_length >= 2):
            raise QlabError(f"unit_length must be an integer >= 2, got {self.unit_length!r}")
        if not (math.isfinite(self.slack_mm) and self.slack_mm >= 0):
            raise QlabError(f"slack_mm must be finite and >= 0, got {self.slack_mm!r}")


# ----- physical bound ----------------------------------------------------------------------
def joint_reach_mm(robot) -> np.ndarray:
    """The reach r_j (mm) of every enabled joint, in posture order.

    r_j is the largest distance from the joint's axis point to any corner of any link's
    bounding box, over all postures (PyBullet, joints set directly, no physics).
    """
    from qlab.sim.world import World

    with World(robot, "flat") as world:
        return world.reach_mm(list(robot.order))


def physical_bound(robot, postures_deg: np.ndarray | None = None, *, slack_mm: float = 1.0) -> tuple[np.ndarray, dict]:
    """The physical bound B (mm) of one transition's travel (module docstring) and its record.

    Args:
        robot: a :class:`qlab.robots.RobotSpec`.
        postures_deg: (S, J) posture table (degrees, enabled joints in order); default the
            robot's (pass a database's own table to bound that database's ids).
        slack_mm: mm added to every bound.

    Returns:
        (S, S) B in mm and a JSON-able description (reach per joint, slack, assumption).
    """
    table = robot.posture_table if postures_deg is None else np.asarray(postures_deg, dtype=np.float64)
    reach = joint_reach_mm(robot)
    d = np.abs(np.radians(table)[:, None, :] - np.radians(table)[None, :, :])
    b = d @ reach + float(slack_mm)
    info = {
        "rule": "B(s,t) = sum_j |theta_j(t) - theta_j(s)| (rad) * r_j + slack",
        "reach_mm": {n: round(float(r), 3) for n, r in zip(robot.order, reach, strict=True)},
        "slack_mm": float(slack_mm),
        "assumption": "a contact point holds without slipping during a transition and the robot does not tip over",
        "max_mm": float(b.max()),
    }
    return b, info


def bound_violations(db, bound: np.ndarray) -> dict:
    """How many of an exhaustive database's dx samples exceed their physical bound.

    Args:
        db: a reward database.
        bound: (S, S) physical bound in mm.

    Returns:
        samples, violations, worst ratio |dx| / B.
    """
    dx = np.asarray(db.samples["dx"])
    finite = np.isfinite(dx)
    ratio = np.abs(np.where(finite, dx, 0.0)) / bound[None]
    return {
        "samples": int(finite.sum()),
        "violations": int((ratio > 1.0).sum()),
        "worst_ratio": float(ratio.max()),
    }


# ----- measurements ------------------------------------------------------------------------
class Measurements:
    """Every execution so far, per transition (in the order executed)."""

    KEYS = ("dx", "dy", "dyaw", "tilt")

    def __init__(self, n_states: int):
        self.n = n_states
        self.runs: dict[tuple[int, int], list[tuple]] = {}
        self.executions = 0
        self.sessions = 0
        self.sim_steps = 0
        self.settles = 0

    def add(self, res: dict) -> None:
        """Add one unit's arrays (from :func:`qlab.measure.builder.run_walk` or a replay)."""
        from qlab.sim.world import FAILED_FLAGS

        failed = (np.asarray(res["flags"]) & FAILED_FLAGS) != 0
        starts = res["start"].tolist()
        for i, (s, t) in enumerate(zip(starts, res["target"].tolist(), strict=True)):
            vals = tuple(math.nan if failed[i] else float(res[k][i]) for k in self.KEYS)
            prev = starts[i - 1] if i > 0 else -1  # the walk's first step starts from a settle
            self.runs.setdefault((s, t), []).append((*vals, int(res["steps"][i]), bool(failed[i]), prev))
        self.executions += len(res["start"])
        self.sessions += 1
        self.settles += 1
        self.sim_steps += int(res.get("sim_steps", 0))

    def executed(self) -> np.ndarray:
        """(S, S) executions per transition (failed ones included)."""
        c = np.zeros((self.n, self.n), dtype=np.int64)
        for (s, t), r in self.runs.items():
            c[s, t] = len(r)
        return c

    def stats(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(mean dx, std dx (ddof 1), count of finite samples, any failed) per transition."""
        n = self.n
        mean = np.full((n, n), np.nan)
        std = np.full((n, n), np.nan)
        count = np.zeros((n, n), dtype=np.int64)
        failed = np.zeros((n, n), dtype=bool)
        for (s, t), r in self.runs.items():
            x = np.array([v[0] for v in r])
            ok = np.isfinite(x)
            count[s, t] = int(ok.sum())
            failed[s, t] = any(v[5] for v in r)
            if ok.any():
                mean[s, t] = x[ok].mean()
            if ok.sum() >= 2:
                std[s, t] = x[ok].std(ddof=1)
        return mean, std, count, failed

    def contexts(self) -> dict[tuple[int, int, int], np.ndarray]:
        """(previous, start, target) -> the finite dx of the executions entered from ``previous``.

        The first step of each walk (entered from a settle, previous -1) is in no context.
        """
        out: dict[tuple[int, int, int], list[float]] = {}
        for (s, t), r in self.runs.items():
            for v in r:
                if v[6] >= 0 and math.isfinite(v[0]):
                    out.setdefault((v[6], s, t), []).append(v[0])
        return {k: np.asarray(v) for k, v in out.items()}

    def samples(self) -> dict[str, np.ndarray]:
        """(R, S, S) sample arrays for the database, R = most executions of one transition."""
        n = self.n
        r_max = max((len(r) for r in self.runs.values()), default=1)
        out = {k: np.full((r_max, n, n), np.nan) for k in self.KEYS}
        out["steps"] = np.zeros((r_max, n, n), dtype=np.int32)
        out["failed"] = np.zeros((r_max, n, n), dtype=bool)
        for (s, t), r in self.runs.items():
            for i, v in enumerate(r):
                for j, k in enumerate(self.KEYS):
                    out[k][i, s, t] = v[j]
                out["steps"][i, s, t] = v[4]
                out["failed"][i, s, t] = v[5]
        return out


# ----- history-aware bounds --------------------------------------------------------------
HISTORY_MAX_PAIRS = 1024  # (previous, current) pairs up to which the certificate runs on the pair graph
HISTORY_RULE = (
    "history-aware: the certificate on the graph of (previous, current) posture pairs, each step c -> n "
    "entered from p bounded by the interval of the triple (p, c, n) where it was executed (anytime, "
    "simultaneous over all S^3 triples: Student's t from 16 executions, below it the normal quantile "
    "with the larger of its own and the pooled spread), elsewhere by the transition's interval widened "
    "to cover every context it was executed in; the error budget split in half between transitions "
    "and triples. Assumed: a context never executed lies within its transition's widened interval"
)


def history_applies(acfg: AdaptiveConfig, n_states: int) -> bool:
    """Whether the build's certificate runs on the pair graph (history on, at most 1024 pairs)."""
    return bool(acfg.history and n_states * n_states <= HISTORY_MAX_PAIRS)


def context_intervals(
    ctx: dict, pooled: float, confidence: float, n_states: int, physical: np.ndarray
) -> dict[tuple[int, int, int], tuple[float, float, float, int]]:
    """(previous, current, next) -> (mean, lower, upper, count) of the executions in that context.

    Anytime intervals like the transitions' (:func:`qlab.offline.certify.edge_bounds`), simultaneous
    over all S^3 triples: Student's t from ``OWN_SPREAD_MIN`` executions, the normal quantile with
    the larger of its own and the pooled spread below; clipped to the physical bound.
    """
    out = {}
    n_int = n_states**3
    for (p, s, t), x in ctx.items():
        n = int(x.size)
        m = float(x.mean())
        sd = float(x.std(ddof=1)) if n >= 2 else math.nan
        pr = 1.0 - float(anytime_error(confidence, n_int, n)) / 2.0
        if n >= OWN_SPREAD_MIN and math.isfinite(sd):
            half = t_quantile(pr, n - 1.0) * sd / math.sqrt(n)
        elif math.isfinite(pooled):
            half = normal_quantile(pr) * max(0.0 if math.isnan(sd) else sd, pooled) / math.sqrt(n)
        else:
            half = math.inf
        b = float(physical[s, t])
        out[(p, s, t)] = (m, max(m - half, -b), min(m + half, b), n)
    return out


@dataclass(frozen=True)
class PairBounds:
    """Bounds on the pair graph: state p*S + c (previous p, current c), action n (the next posture).

    Attributes:
        lower, upper, mean: (S^2, S) per triple (p, c, n).
        executed: (S^2, S) bool, the triple was executed (its own interval).
        allowed: (S^2, S) bool, the triple may be part of a gait (p -> c and c -> n allowed).
        measured: (S^2, S) bool, c -> n was measured (some context).
        n_states: S.
    """

    lower: np.ndarray
    upper: np.ndarray
    mean: np.ndarray
    executed: np.ndarray
    allowed: np.ndarray
    measured: np.ndarray
    n_states: int

    @property
    def next_state(self) -> np.ndarray:
        """(S^2, S) edge heads: (p, c) --n--> (c, n)."""
        n = self.n_states
        return (np.arange(n * n, dtype=np.int64) % n)[:, None] * n + np.arange(n, dtype=np.int64)[None, :]


def pair_bounds(bounds: Bounds, intervals: dict, mean: np.ndarray) -> PairBounds:
    """The triples' bounds: their own interval where executed, else the widened transition's."""
    n = bounds.lower.shape[0]
    lo_t, hi_t = bounds.lower.copy(), bounds.upper.copy()
    for (_p, c, t), (_m, lo, hi, _k) in intervals.items():  # widen each transition to its contexts
        if bounds.measured[c, t]:
            lo_t[c, t] = min(lo_t[c, t], lo)
            hi_t[c, t] = max(hi_t[c, t], hi)
    rep = lambda a: np.tile(a, (n, 1))  # noqa: E731  row p*S + c holds transition c's row
    lower, upper, m2 = rep(lo_t), rep(hi_t), rep(np.where(np.isfinite(mean), mean, 0.0))
    executed = np.zeros((n * n, n), bool)
    for (p, c, t), (m, lo, hi, _k) in intervals.items():
        v = p * n + c
        lower[v, t], upper[v, t], m2[v, t], executed[v, t] = lo, hi, m, True
    allowed = rep(bounds.allowed) & np.repeat(bounds.allowed.reshape(-1), n).reshape(n * n, n)
    measured = rep(bounds.measured) & allowed
    return PairBounds(lower, upper, m2, executed & allowed, allowed, measured, n)


def _posture_cycle(c: Cycle, n: int) -> Cycle:
    """A cycle of the pair graph as a cycle of postures (the current posture of each pair)."""
    states = [v % n for v in c.states]
    acts = list(c.actions)
    r = states.index(min(states))
    states, acts = states[r:] + states[:r], acts[r:] + acts[:r]
    return Cycle(tuple(int(x) for x in states), tuple(int(a) for a in acts), float(c.mean))


def _pair_edges(form) -> list[tuple[int, int, int]]:
    f = list(form)
    return [(f[i - 1], f[i], f[(i + 1) % len(f)]) for i in range(len(f))]


def certify_pairs(pb: PairBounds, bounds: Bounds, *, tolerance: float) -> Certificate:
    """The certificate on the pair graph (the incumbent over measured transitions, in context)."""
    from qlab.offline.exact import karp

    n = pb.n_states
    nxt = pb.next_state
    challenger = _posture_cycle(karp(nxt, pb.upper, pb.allowed), n)
    incumbent, lower, inc_mean = None, -math.inf, math.nan
    if pb.measured.any() and _has_pair_cycle(pb):
        incumbent = _posture_cycle(karp(nxt, np.where(pb.measured, pb.lower, 0.0), pb.measured), n)
        lower = incumbent.mean
        inc_mean = float(np.mean([pb.mean[p * n + c, t] for p, c, t in _pair_edges(incumbent.states)]))
    upper = challenger.mean
    ok = incumbent is not None and closes(lower, upper, tolerance)
    unmeasured = sum(1 for p, c, t in _pair_edges(challenger.states) if not bounds.measured[c, t])
    used = 0 if incumbent is None else sum(pb.executed[p * n + c, t] for p, c, t in _pair_edges(incumbent.states))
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
        extra={"history": {"rule": HISTORY_RULE, "steps_in_context": int(used)}},
        anytime=bounds.anytime,
        t_max=bounds.t_max,
    )


def _has_pair_cycle(pb: PairBounds) -> bool:
    from qlab.offline.certify import _has_cycle

    n = pb.n_states
    return _has_cycle(pb.measured.reshape(n, n, n).any(axis=0))


def next_cycles_pairs(
    pb: PairBounds, cert: Certificate, *, max_cycles: int, max_repeats: int, count: np.ndarray
) -> list[tuple[int, ...]]:
    """:func:`qlab.offline.certify.next_cycles` on the pair graph: the cycles that can still change the answer."""
    from qlab.offline.exact import karp

    n = pb.n_states
    nxt = pb.next_state
    upper = pb.upper.copy()
    full = np.tile(np.asarray(count) >= max_repeats, (n, 1)) & pb.measured
    threshold = cert.lower + cert.tolerance * max(cert.lower, 0.0) if cert.incumbent is not None else -math.inf
    out: list[tuple[int, ...]] = []
    seen: set[tuple[int, ...]] = set()
    if cert.incumbent is not None:
        width = pb.upper - pb.lower
        idx = lambda e: (e[0] * n + e[1], e[2])  # noqa: E731
        w_inc = np.mean([width[idx(e)] for e in _pair_edges(cert.incumbent.states)])
        w_ch = np.mean([width[idx(e)] for e in _pair_edges(cert.challenger.states)])
        if w_inc >= w_ch and not all(full[idx(e)] for e in _pair_edges(cert.incumbent.states)):
            out.append(cert.incumbent.states)
            seen.add(cert.incumbent.states)
    for _ in range(50 * max_cycles):
        if len(out) >= max_cycles:
            break
        c = karp(nxt, upper, pb.allowed)
        if c.mean <= threshold:
            break
        form = _posture_cycle(c, n).states
        edges = [(p * n + cc, t) for p, cc, t in _pair_edges(form)]
        for e in edges:
            upper[e] = pb.lower[e] if pb.measured[e] else min(pb.lower[e], 0.0)
        if all(full[e] for e in edges) or form in seen:
            continue
        out.append(form)
        seen.add(form)
    return out


def second_order_of(meas: Measurements, cycles) -> SecondOrder | None:
    """The triples the build executed at least twice, as a history-aware reward record."""
    acc: dict[tuple[int, int, int], list[tuple]] = {}
    for (s, t), r in meas.runs.items():
        for v in r:
            if v[6] >= 0 and all(math.isfinite(x) for x in v[:3]):
                acc.setdefault((v[6], s, t), []).append(v[:3])
    keys = sorted(k for k, v in acc.items() if len(v) >= 2)
    if not keys:
        return None
    names = ("dx", "dy", "dyaw")
    arr = {k: np.asarray(acc[k]) for k in keys}
    return SecondOrder(
        triples=np.asarray(keys, dtype=np.int64).reshape(-1, 3),
        mean={m: [float(arr[k][:, j].mean()) for k in keys] for j, m in enumerate(names)},
        std={m: [float(arr[k][:, j].std(ddof=1)) for k in keys] for j, m in enumerate(names)},
        count=[len(acc[k]) for k in keys],
        cycles=tuple(tuple(int(x) for x in c) for c in cycles),
        sessions=meas.sessions,
        rounds=0,
        executions=meas.executions,
        candidates_rule=(
            "the adaptive build's own walks: every (previous, current, next) triple it executed at least twice"
        ),
    )


# ----- the loop ----------------------------------------------------------------------------
@dataclass
class AdaptiveResult:
    """What an adaptive build (or its replay) did."""

    certificate: Certificate
    executions: int
    batches: int
    units: int
    measured_transitions: int
    n_states: int
    stop: str  # "certified", "budget" or "repeat cap reached ..."
    wall_seconds: float
    history: list = field(default_factory=list)  # per batch: executions, lower, upper
    path: Path | None = None
    skipped: bool = False

    def record(self) -> dict:
        """JSON-able summary."""
        return {
            "certificate": self.certificate.to_dict(),
            "executions": self.executions,
            "batches": self.batches,
            "units": self.units,
            "measured_transitions": self.measured_transitions,
            "transitions": self.n_states**2,
            "stop": self.stop,
            "wall_seconds": self.wall_seconds,
            "path": None if self.path is None else str(self.path),
            "skipped": self.skipped,
        }

    def line(self) -> str:
        """One-line summary for the CLI."""
        c = self.certificate
        where = "" if self.path is None else f"{self.path.name}: "
        if self.skipped:
            return f"{where}up to date (same config and robot), not rebuilt"
        cyc = "-".join(map(str, c.incumbent.states)) if c.incumbent is not None else "none"
        verdict = "certified" if c.certified else "NOT certified"
        return (
            f"{where}{verdict} ({self.stop}): cycle {cyc}, {c.incumbent_mean:.3f} mm/step "
            f"(lower {c.lower:.3f}, best possible {c.upper:.3f}; "
            f"tolerance {c.tolerance:g}, confidence {c.confidence:g}); "
            f"{self.executions} executions of {self.measured_transitions}/{self.n_states**2} transitions "
            f"in {self.batches} batches, {self.wall_seconds:.1f} s"
        )


def _chain(cycles, reps, width, unit_length: int) -> list[list[int]]:
    """Walks of about ``unit_length`` transitions through the cycles, each lapped ``reps`` times."""
    walks: list[list[int]] = []
    cur: list[int] = []
    for cyc, r in zip(cycles, reps, strict=True):
        if cur and len(cur) - 1 >= unit_length:
            walks.append(cur)
            cur = []
        cyc = list(cyc)
        if cur:  # rotate so the connecting step is the most uncertain one available
            k = int(np.argmax([width[cur[-1], s] for s in cyc]))
            cyc = cyc[k:] + cyc[:k]
            cur.append(cyc[0])
        else:
            cur = [cyc[0]]
        for _ in range(r):
            cur += cyc[1:] + [cyc[0]]
    if len(cur) >= 2:
        walks.append(cur)
    return walks


def _trim(walks: list[list[int]], left: int) -> list[list[int]]:
    out = []
    for w in walks:
        if left <= 0:
            break
        w = w[: left + 1]
        if len(w) >= 2:
            out.append(w)
            left -= len(w) - 1
    return out


def run_loop(
    n_states: int,
    bound: np.ndarray,
    execute: Callable[[list[list[int]], int, Measurements], list[dict]],
    acfg: AdaptiveConfig,
    *,
    progress=None,
) -> tuple[AdaptiveResult, Measurements]:
    """The adaptive loop (module docstring), independent of how walks are executed.

    Args:
        n_states: number of postures S.
        bound: (S, S) physical bound B (mm).
        execute: runs a batch's walks (batch index, current measurements) and returns one
            result dict per walk (the arrays of :func:`qlab.builder.run_walk`).
        acfg: the decision rule's settings.
        progress: optional tqdm bar (total = budget or S^2); advanced by executions.
    """
    t0 = time.perf_counter()
    meas = Measurements(n_states)
    per_batch = acfg.cycles_per_batch or max(16, n_states // 2)
    pairs = history_applies(acfg, n_states)
    history = []
    batch = units = 0
    while True:
        mean, std, count, failed = meas.stats()
        each = 1.0 - (1.0 - acfg.confidence) / 2.0 if pairs else acfg.confidence
        bounds = edge_bounds(mean, std, count, bound, confidence=each, failed=failed, anytime=True)
        if pairs:
            bounds = dataclasses.replace(bounds, confidence=float(acfg.confidence))
            intervals = context_intervals(meas.contexts(), bounds.pooled_std, each, n_states, bound)
            pb = pair_bounds(bounds, intervals, mean)
            cert = certify_pairs(pb, bounds, tolerance=acfg.tolerance)
        else:
            cert = certify(bounds, mean, tolerance=acfg.tolerance)
        history.append({"executions": meas.executions, "lower": cert.lower, "upper": cert.upper})
        if cert.certified:  # the bounds hold at any stopping time: the build may stop at any batch
            stop = "certified"
            break
        left = None if acfg.budget is None else acfg.budget - meas.executions
        if left is not None and left <= 0:
            stop = "budget"
            break
        executed = meas.executed()
        if pairs:
            cycles = next_cycles_pairs(pb, cert, max_cycles=per_batch, max_repeats=acfg.max_repeats, count=executed)
        else:
            cycles = next_cycles(bounds, cert, max_cycles=per_batch, max_repeats=acfg.max_repeats, count=executed)
        if not cycles:
            stop = "repeat cap reached on every transition that could change the answer"
            break
        reps = []
        for cyc in cycles:
            edges = list(zip(cyc, cyc[1:] + cyc[:1], strict=True))
            room = min(acfg.max_repeats - executed[e] for e in edges)
            have = min(count[e] for e in edges)
            reps.append(int(max(1, min(room, have, 8))))  # about doubling the fewest-measured transition
        walks = _chain(cycles, reps, bounds.width, acfg.unit_length)
        if left is not None:
            walks = _trim(walks, left)
        for res in execute(walks, batch, meas):
            meas.add(res)
            units += 1
            if progress is not None:
                progress.update(len(res["start"]))
        batch += 1
    result = AdaptiveResult(
        certificate=cert,
        executions=meas.executions,
        batches=batch,
        units=units,
        measured_transitions=int((count >= 1).sum()),
        n_states=n_states,
        stop=stop,
        wall_seconds=time.perf_counter() - t0,
        history=history,
    )
    return result, meas


# ----- replay: the adaptive decisions against an exhaustive database -----------------------
class ReplaySource:
    """Executes walks by drawing a database's stored repeats instead of simulating.

    The k-th execution of transition (s, t) returns stored repeat ``perm[s, t][k]``, a seeded
    permutation of the repeats, so no stored repeat is used twice (``max_repeats`` must not
    exceed the database's repeats). History dependence within a walk is not reproduced.
    """

    def __init__(self, db, seed: int = 0):
        self.db = db
        r = db.n_repeats
        rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(7,)))
        self.perm = np.argsort(rng.random((db.n_states, db.n_states, r)), axis=2)

    def __call__(self, walks, batch, meas: Measurements) -> list[dict]:
        """The execute callable of :func:`run_loop` (a transition whose stored repeats are used up is skipped)."""
        seen = meas.executed()
        samples, repeats = self.db.samples, self.db.n_repeats
        out = []
        for w in walks:
            keep = []
            for s, t in zip(w[:-1], w[1:], strict=True):
                if seen[s, t] < repeats:
                    keep.append((s, t, self.perm[s, t, seen[s, t]]))
                    seen[s, t] += 1
            if not keep:
                continue
            s, t, r = (np.array(v, dtype=np.int64) for v in zip(*keep, strict=True))
            res = {k: samples[k][r, s, t].astype(np.float64) for k in Measurements.KEYS}
            res["steps"] = samples["steps"][r, s, t].astype(np.int32)
            res["flags"] = np.where(samples["failed"][r, s, t], 8, 0).astype(np.int32)  # 8: implausible
            res["start"], res["target"] = s.astype(np.int32), t.astype(np.int32)
            out.append(res)
        return out


def replay_build(db, acfg: AdaptiveConfig, *, bound: np.ndarray, seed: int = 0) -> tuple[AdaptiveResult, Measurements]:
    """The adaptive build run against an exhaustive database (its stored repeats as executions).

    Args:
        db: an exhaustive reward database (the ground truth).
        acfg: decision settings (``max_repeats`` is capped at the database's repeats; first order,
            ``history`` off: the stored repeats carry no context of the walks drawn).
        bound: (S, S) physical bound in mm for the database's posture ids.
        seed: seeds the order in which stored repeats are drawn.
    """
    # the stored repeats were executed in the exhaustive build's tours, not in the walks drawn here:
    # they carry no context, so the replay's certificate is first order
    acfg = AdaptiveConfig(**{**asdict(acfg), "max_repeats": min(acfg.max_repeats, db.n_repeats), "history": False})
    return run_loop(db.n_states, bound, ReplaySource(db, seed), acfg)


# ----- the real build ----------------------------------------------------------------------
def _fingerprint(config: builder.BuildConfig, acfg: AdaptiveConfig, urdf_sha256: str) -> str:
    blob = json.dumps(
        {"build": config.fingerprint(urdf_sha256), "adaptive": asdict(acfg), "version": ADAPTIVE_VERSION},
        sort_keys=True,
    )
    return hashlib.sha256(blob.encode()).hexdigest()


def _walk_unit(config_dict: dict, walk: list[int], session: int) -> dict:
    return builder.run_walk(config_dict, walk, session)


def adaptive_build(
    config: builder.BuildConfig,
    out_dir: Path,
    acfg: AdaptiveConfig,
    *,
    executor: cf.Executor | None = None,
    workers: int | None = None,
    restart: bool = False,
    force: bool = False,
    progress: bool = True,
    unit_fn: Callable = _walk_unit,
    created_utc: str | None = None,
) -> AdaptiveResult:
    """Build one database adaptively into ``out_dir/<robot>-<terrain>.h5``.

    Args:
        config: the build config (``repeats`` is ignored: ``acfg.max_repeats`` caps them).
        out_dir: output folder.
        acfg: decision settings.
        executor: where units run (default a local pool of ``workers``; 1 = in-process).
        workers: local workers.
        restart: discard the checkpoint (and rebuild an up-to-date database).
        force: replace an existing database made otherwise.
        progress: tqdm bar on stderr.
        unit_fn: runs one walk: (config dict, walk, session) -> arrays.
        created_utc: fixed creation time for reproducible bytes.

    Raises:
        QlabError: bad settings, locked target, foreign database without ``force``, a failed unit.
    """
    out_dir = Path(out_dir)
    if out_dir.exists() and not out_dir.is_dir():
        raise QlabError(f"--out {out_dir} exists and is not a folder")
    plan = builder.make_plan(config)
    robot = plan.robot
    target = out_dir / f"{robot.name}-{config.terrain}.h5"
    fp = _fingerprint(config, acfg, robot.urdf_sha256)
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise QlabError(f"cannot create --out {out_dir}: {h5io.os_error_text(exc)}") from None
    lock = builder.BuildLock(target).acquire()
    pool = None
    try:
        if target.exists() and not restart:
            try:
                old = dbfile.read(target)
                same = old.attrs.get("build_fingerprint") == fp
            except QlabError:
                same = False
            if same:
                c = json.loads(old.attrs["certificate"]) if isinstance(old.attrs.get("certificate"), str) else {}
                return _skipped(target, robot.n_postures, c)
            if not force:
                raise QlabError(
                    f"{target} holds a different build; pass --force to replace it (or build into another --out)"
                )
        ckpt = builder.Checkpoint(target, fp, {"build": config.to_dict(), "adaptive": asdict(acfg)})
        done = ckpt.open(restart)
        bound, bound_info = physical_bound(robot, slack_mm=acfg.slack_mm)
        cfg_dict = config.to_dict()
        if executor is None:
            n = workers or os.cpu_count() or 1
            pool = (
                builder.InlineExecutor()
                if n == 1
                else cf.ProcessPoolExecutor(
                    max_workers=n,
                    mp_context=builder._mp_context(),
                    initializer=builder._worker_init,
                    initargs=(os.getpid(),),
                )
            )
            executor = pool
        session = [0]

        def execute(walks, batch, meas):
            ids = list(range(session[0], session[0] + len(walks)))
            session[0] += len(walks)
            results: dict[int, dict] = {}
            futures = {}
            for u, w in zip(ids, walks, strict=True):
                if u in done:
                    try:
                        res = ckpt.load(u)
                        if np.array_equal(res["start"], w[:-1]) and np.array_equal(res["target"], w[1:]):
                            results[u] = res
                            continue
                    except ValueError:
                        pass
                    ckpt.path(u).unlink(missing_ok=True)
                futures[executor.submit(unit_fn, cfg_dict, w, u)] = u
            finished = (
                executor.run_pending() if isinstance(executor, builder.InlineExecutor) else cf.as_completed(futures)
            )
            for fut in finished:
                u = futures[fut]
                try:
                    res = fut.result()
                except cf.BrokenExecutor:
                    raise QlabError(
                        f"a worker process of the {target.name} build died; "
                        "completed units are checkpointed, rerun to resume"
                    ) from None
                except Exception as exc:
                    for f in futures:
                        f.cancel()
                    raise QlabError(
                        f"unit {u} of {target.name} (adaptive batch {batch}) failed: {type(exc).__name__}: "
                        f"{h5io.one_line(str(exc))}; completed units are checkpointed, rerun to resume"
                    ) from None
                res = builder.check_worker(
                    res, builder.worker_identity(plan.robot.urdf_sha256), f"unit {u} of {target.name}"
                )
                ckpt.save(u, res)
                results[u] = res
            return [results[u] for u in ids]

        bar = None
        if progress:
            from tqdm import tqdm

            bar = tqdm(total=acfg.budget, unit="tr", desc="adaptive build", dynamic_ncols=True)  # no total: open-ended
        try:
            result, meas = run_loop(robot.n_postures, bound, execute, acfg, progress=bar)
        finally:
            if bar is not None:
                bar.close()
        cert = result.certificate
        record = {
            **cert.to_dict(),
            "executions": result.executions,
            "measured_transitions": result.measured_transitions,
            "transitions": robot.n_postures**2,
            "batches": result.batches,
            "stop": result.stop,
            "budget": acfg.budget,
            "max_repeats": acfg.max_repeats,
            "physical_bound": bound_info,
            "bounds": "two-sided intervals mean +/- q s/sqrt(n), simultaneous over all S^2 transitions and "
            "every count n (error (1 - confidence) / (S^2 zeta(1.2) n^1.2) at count n: valid whenever the build "
            f"stopped); q Student's t with n - 1 degrees of freedom from {OWN_SPREAD_MIN} repeats, the normal "
            "quantile with the larger of its own spread and a pooled one (the 90th percentile of all "
            "transitions' spreads) below; unmeasured transitions at +/- B",
        }
        samples = meas.samples()
        extra = {}
        so = second_order_of(meas, [] if cert.incumbent is None else [cert.incumbent.states])
        if history_applies(acfg, robot.n_postures) and so is not None:
            extra["second_order"] = json.dumps(so.to_dict(), sort_keys=True)
        try:
            dbfile.write(
                target,
                robot=robot.name,
                terrain=config.terrain,
                postures=robot.posture_table,
                samples=samples,
                config={**cfg_dict, "adaptive": asdict(acfg)},
                seed=config.seed,
                urdf_sha256=robot.urdf_sha256,
                complete=False,
                extra_attrs={
                    "build_fingerprint": fp,
                    "builder": f"qlab {__version__} (adaptive)",
                    "certificate": json.dumps(record, sort_keys=True),
                    **extra,
                },
                created_utc=created_utc,
                robot_files=builder.robot_files(robot, config.robot),
                terrain_spec=builder.terrain_spec(config.terrain),
            )
        except ValueError as exc:
            raise QlabError(f"cannot write {target.name}: {h5io.one_line(exc)}") from None
        ckpt.remove()
        result.path = target
        return result
    finally:
        if pool is not None:
            pool.shutdown(wait=True, cancel_futures=True)
        lock.release()


def _skipped(target: Path, n_states: int, record: dict) -> AdaptiveResult:
    from qlab.offline.exact import Cycle

    cyc = record.get("cycle")
    inc = None if cyc is None else Cycle(tuple(cyc), tuple(cyc[1:] + cyc[:1]), float(record.get("mean") or math.nan))

    def num(k):
        v = record.get(k)
        return math.nan if v is None else float(v)

    ch = record.get("challenger") or []
    cert = Certificate(
        inc,
        num("lower"),
        num("mean"),
        Cycle(tuple(ch), tuple(ch[1:] + ch[:1]), num("upper")),
        num("upper"),
        num("tolerance"),
        num("confidence"),
        bool(record.get("certified")),
        num("z"),
        anytime=bool(record.get("anytime")),
        t_max=num("t_max"),
    )
    return AdaptiveResult(
        cert,
        int(record.get("executions", 0)),
        int(record.get("batches", 0)),
        0,
        int(record.get("measured_transitions", 0)),
        n_states,
        str(record.get("stop", "")),
        0.0,
        path=target,
        skipped=True,
    )
