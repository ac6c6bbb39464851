"""The numerics check of a database: how far its numbers move when the physics is refined.

A database's numbers are a simulation's, so they carry a numerical error besides the rig's
noise. The check measures it the way the convergence study did (docs/numerics.md), on the
database's own settings:

- the *reference* is the same physics with half the time step and twice the solver iterations
  (the rest checks and the servo's position correction kept per simulated second:
  ``check_every`` doubled, ``position_gain`` g -> 1 - (1 - g)^(1/2));
- a *sample* of transitions, the first ``sample`` of repeat 0's Euler tour, is executed at both
  settings by the builder's own walk executor (same rig session, same history); each change of
  dx is divided by the standard error of that transition's mean in the database (its repeat sd
  over the square root of its count): ``transition_error_se`` is the median;
- the *ten best cycles* of the database (simple cycles of up to four postures by mean dx) are
  each executed ``cycle_reps`` times at both settings (the first time round discarded):
  ``cycle_error_pct`` is the largest change of a cycle's speed, in per cent.

The criterion (declared before the convergence study was run) is met when
``cycle_error_pct <= 2.5`` and ``transition_error_se <= 1``. The base runs also reproduce the
database's own repeat 0 (``reproduces_database_mm``, a check of the check).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
from qlab.errors import QlabError
from qlab.formats.numerics import CYCLE_TOLERANCE_PCT, TRANSITION_TOLERANCE_SE, NumericsCheck  # noqa: F401

SAMPLE = 150  # transitions of repeat 0's tour
TOP_CYCLES = 10
CYCLE_REPS = 20  # times round each cycle (the first discarded), as in the convergence study
MAX_CYCLE_LENGTH = 4


def refined(world) -> dict:
    """The reference settings of a world config: half the step, twice the iterations."""
    d = world.to_dict()
    d["time_step"] = world.time_step / 2
    d["solver_iterations"] = 2 * world.solver_iterations
    d["check_every"] = 2 * world.check_every
    d["position_gain"] = 1.0 - (1.0 - world.position_gain) ** 0.5
    return d


def top_cycles(
    dx: np.ndarray, k: int = TOP_CYCLES, max_len: int = MAX_CYCLE_LENGTH
) -> list[tuple[tuple[int, ...], float]]:
    """The ``k`` best simple cycles of up to ``max_len`` postures of a (S, S) table, by mean.

    Each cycle is rotated to start at its smallest posture id; ties are broken by the ids.
    """
    dx = np.where(np.isfinite(dx), dx, -np.inf)
    S = dx.shape[0]
    found: list[tuple[float, tuple[int, ...]]] = [(float(dx[a, a]), (a,)) for a in range(S)]
    for a in range(S):
        rest = np.arange(a + 1, S)
        if rest.size == 0:
            continue
        if max_len >= 2:
            v = (dx[a, rest] + dx[rest, a]) / 2
            found += [(float(v[i]), (a, int(rest[i]))) for i in np.argsort(-v, kind="stable")[:k]]
        if max_len >= 3 and rest.size >= 2:
            b, c = np.meshgrid(rest, rest, indexing="ij")
            v = (dx[a, b] + dx[b, c] + dx[c, a]) / 3
            v[b == c] = -np.inf
            flat = np.argsort(-v, axis=None, kind="stable")[:k]
            found += [(float(v.flat[i]), (a, int(b.flat[i]), int(c.flat[i]))) for i in flat]
        if max_len >= 4 and rest.size >= 3:
            b, c, e = np.meshgrid(rest, rest, rest, indexing="ij")
            v = (dx[a, b] + dx[b, c] + dx[c, e] + dx[e, a]) / 4
            v[(b == c) | (c == e) | (b == e)] = -np.inf
            flat = np.argsort(-v, axis=None, kind="stable")[:k]
            found += [(float(v.flat[i]), (a, int(b.flat[i]), int(c.flat[i]), int(e.flat[i]))) for i in flat]
    found = [f for f in found if math.isfinite(f[0])]
    found.sort(key=lambda f: (-f[0], f[1]))
    return [(c, v) for v, c in found[:k]]


def _cycle_name(c) -> str:
    return "-".join(str(int(p)) for p in c)


def check_numerics(
    db,
    *,
    pool=None,
    workers: int = 1,
    sample: int = SAMPLE,
    top: int = TOP_CYCLES,
    cycle_reps: int = CYCLE_REPS,
    progress=None,
) -> NumericsCheck:
    """Run the numerics check of a reward database (see the module's description).

    Args:
        db: a :class:`qlab.formats.reward_db.RewardDatabase` built by ``qlab build``.
        pool: an executor for the runs (default: a pool of ``workers`` processes).
        workers: size of the default pool.
        sample: transitions of repeat 0's tour to compare.
        top: how many of the best cycles to compare.
        cycle_reps: times round each cycle per run (the first discarded).
        progress: called with (runs done, runs in all) as runs finish.

    Raises:
        QlabError: the database has no build config or too few repeats for a standard error.
    """
    from qlab.measure.builder import BuildConfig, check_worker, make_plan, repeat_tour, run_walk, worker_identity
    from qlab.measure.pools import worker_pool
    from qlab.measure.tours import cycle_walk

    config = db.attrs.get("config")
    if not isinstance(config, dict) or "robot" not in config:
        raise QlabError("the numerics check needs a database made by qlab build (it has no build config)")
    cert = db.attrs.get("certificate")
    adaptive = cert is not None
    if adaptive:  # no tours to sample: the certificate's two cycles are what its bracket is about
        import json

        cert = json.loads(cert) if isinstance(cert, str) else cert
        sample = 0
    elif db.n_repeats < 2:
        raise QlabError("the numerics check needs a database of at least 2 repeats (for a standard error)")
    elif sample < 1:
        raise QlabError("sample must be >= 1 transitions")
    if top < 1 or cycle_reps < 2:
        raise QlabError("top must be >= 1 and cycle_reps >= 2")
    names = {f.name for f in dataclasses.fields(BuildConfig)}
    base = BuildConfig.from_dict({k: v for k, v in config.items() if k in names})  # an adaptive build adds its own
    world = base.world_config()
    ref = dataclasses.replace(base, world=refined(world))
    cd_base, cd_ref = base.to_dict(), ref.to_dict()
    walk = [int(p) for p in repeat_tour(make_plan(base), 0)[: sample + 1]]
    if adaptive:
        cycles = [(tuple(cert[k]), math.nan) for k in ("cycle", "challenger") if cert.get(k)]
        cycles = [c for i, c in enumerate(cycles) if c[0] not in [d[0] for d in cycles[:i]]]
    else:
        cycles = top_cycles(db.mean["dx"], top)
    # the sample walk at both settings (none for an adaptive build), then each cycle at both
    jobs = [("walk", None, cd_base, walk), ("walk", None, cd_ref, walk)] if sample else []
    for c, _ in cycles:
        w = cycle_walk(c, cycle_reps)
        jobs += [("cycle", c, cd_base, w), ("cycle", c, cd_ref, w)]
    results: list = [None] * len(jobs)
    with worker_pool(workers) if pool is None else _borrowed(pool) as ex:
        futs = {ex.submit(run_walk, cd, w, 0): i for i, (_, _, cd, w) in enumerate(jobs)}
        import concurrent.futures as cf

        identity = worker_identity(make_plan(base).robot.urdf_sha256)
        for n, fut in enumerate(cf.as_completed(futs), 1):
            results[futs[fut]] = check_worker(fut.result(), identity, "a run of the numerics check")
            if progress is not None:
                progress(n, len(jobs))
    z_se = z_sd = np.empty(0)
    reproduces = math.nan
    if sample:
        a, b = results[0], results[1]
        fr, to = a["start"], a["target"]
        se = db.std["dx"][fr, to] / np.sqrt(np.maximum(db.count[fr, to], 1))
        change = np.abs(b["dx"] - a["dx"])
        ok = np.isfinite(change) & np.isfinite(se) & (se > 0)
        z_se, z_sd = change[ok] / se[ok], change[ok] / db.std["dx"][fr, to][ok]
        rep0 = db.samples["dx"][0, fr, to]
        same = np.isfinite(rep0) & np.isfinite(a["dx"])
        reproduces = float(np.max(np.abs(a["dx"][same] - rep0[same]))) if same.any() else math.nan
    first = 2 if sample else 0
    rows = []
    for k, (c, _) in enumerate(cycles):
        ra, rb = results[first + 2 * k], results[first + 2 * k + 1]
        va, vb = float(np.nanmean(ra["dx"][len(c) :])), float(np.nanmean(rb["dx"][len(c) :]))
        pct = 100.0 * (vb - va) / abs(va) if va != 0 else math.inf
        rows.append({"cycle": _cycle_name(c), "mm_per_step": va, "reference_mm_per_step": vb, "change_pct": pct})
    return NumericsCheck(
        time_step=world.time_step,
        solver_iterations=world.solver_iterations,
        pile_model=world.pile_model,
        reference_time_step=world.time_step / 2,
        reference_solver_iterations=2 * world.solver_iterations,
        transitions=int(z_se.size),
        transition_error_se=float(np.median(z_se)) if z_se.size else math.nan,
        transition_error_sd=float(np.median(z_sd)) if z_sd.size else math.nan,
        within_2se=float(np.mean(z_se <= 2.0)) if z_se.size else math.nan,
        cycles=tuple(rows),
        cycle_error_pct=max((abs(r["change_pct"]) for r in rows), default=math.nan),
        reproduces_database_mm=reproduces,
    )


class _borrowed:
    """Use a caller's executor in a ``with`` without shutting it down."""

    def __init__(self, ex):
        self.ex = ex

    def __enter__(self):
        return self.ex

    def __exit__(self, *exc):
        return False
