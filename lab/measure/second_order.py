"""History-aware measurement: the second-order rewards r(previous, current, next) where they matter.

The history check flags the transitions whose travel depends on the posture before them. A cycle
made of such transitions runs each of them from one fixed predecessor, the cycle's own, so the
averaged table can mispredict it. This module measures those cycles in context
(docs/history.md):

1. **Candidates.** The 200 best simple cycles of up to four postures by mean dx. A flagged step's
   travel in a fixed context is bounded by what it did over the repeats (its samples' minimum and
   maximum); a cycle can be optimal once history is counted only if its optimistic mean (each
   flagged step at its maximum) reaches the best pessimistic mean of any cycle (each flagged step
   at its minimum). The candidates are the cycles that can, and that contain a flagged step.
2. **Measurement.** Each candidate is executed by the builder's own walk executor in each of the
   database's rig sessions (the perturbations of its repeats), ``rounds`` + 1 times round; the
   first time round is discarded (it starts from a settle). Every later step is one execution of
   the triple (previous, current, next) it ran in.
3. **Record.** Mean, standard deviation and count per triple (:class:`qlab.formats.second_order.SecondOrder`),
   stored in the database; the predictions use a triple's mean wherever it was measured.

``qlab build ... --history`` runs it on a database, under the build lock, resumable: each
(cycle, session) run is kept in a checkpoint next to the database until the record is stored.
"""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import numpy as np
from qlab.errors import QlabError
from qlab.formats import h5io
from qlab.formats.second_order import MEASURES, SecondOrder
from qlab.measure.tours import cycle_walk

TOP = 200  # cycles considered as candidates (the best by mean dx)
SESSIONS = 16  # rig sessions per candidate (the database's repeats' perturbations)
ROUNDS = 3  # times round each cycle per session after the discarded first
MAX_CANDIDATES = 40
CANDIDATES_RULE = (
    "cycles of up to 4 postures among the 200 best by mean dx that contain a step the history check "
    "flags and whose optimistic mean (flagged steps at their samples' maximum) reaches the best "
    "pessimistic mean (flagged steps at their minimum)"
)


def candidate_cycles(db, *, top: int = TOP, limit: int = MAX_CANDIDATES) -> list[tuple[int, ...]]:
    """The cycles worth measuring in context (see the module's description), best first."""
    from qlab.measure.numerics import top_cycles

    hist = db.history
    if hist is None:
        raise QlabError("the database has no history check; run qlab build on it first (it adds one)")
    flagged = set(hist.flagged_transitions("dx"))
    mean = np.asarray(db.mean["dx"], dtype=np.float64)
    x = np.asarray(db.samples["dx"], dtype=np.float64)
    with np.errstate(invalid="ignore"):
        hi = np.nanmax(np.where(np.isfinite(x), x, -np.inf), axis=0)
        lo = np.nanmin(np.where(np.isfinite(x), x, np.inf), axis=0)
    cycles = top_cycles(mean, top)
    rows = []
    for c, v in cycles:
        steps = list(zip(c, c[1:] + c[:1], strict=True))
        marked = [s for s in steps if s in flagged]
        up = sum(hi[s] - mean[s] for s in marked) / len(c)
        down = sum(mean[s] - lo[s] for s in marked) / len(c)
        rows.append((c, v, up, down, bool(marked)))
    best_pessimistic = max(v - d for _, v, _, d, _ in rows)
    out = [c for c, v, u, _, m in rows if m and v + u >= best_pessimistic]
    return out[:limit]


def _walk(cycle, rounds: int) -> list[int]:
    """The walk of one session: the discarded first time round, then ``rounds`` more."""
    return cycle_walk(cycle, rounds + 1)


def _triples(walk: list[int], skip: int) -> list[tuple[int, int, int]]:
    """(previous, current, next) of each step ``i >= skip`` of a walk (step i goes walk[i] -> walk[i+1])."""
    return [(walk[i - 1], walk[i], walk[i + 1]) for i in range(max(skip, 1), len(walk) - 1)]


class _Progress:
    """The (cycle, session) runs done so far, kept in a JSON file next to the database."""

    def __init__(self, target: Path, key: str):
        self.path = target.with_name(f".{target.name}.history-ckpt.json")
        self.key = key
        self.done: dict[str, dict] = {}
        try:
            d = json.loads(self.path.read_text())
            if d.get("key") == key:
                self.done = dict(d["runs"])
        except (OSError, ValueError, KeyError, TypeError, AttributeError):
            pass

    def save(self, name: str, result: dict) -> None:
        self.done[name] = result
        blob = json.dumps({"key": self.key, "runs": self.done}).encode()
        h5io.write_bytes_atomic(self.path, blob, suffix=".tmp")

    def remove(self) -> None:
        self.path.unlink(missing_ok=True)


def measure_second_order(
    path,
    *,
    cycles: list[tuple[int, ...]] | None = None,
    sessions: int | None = None,
    rounds: int = ROUNDS,
    pool=None,
    workers: int = 1,
    progress=None,
) -> SecondOrder:
    """Measure the candidates' triples of the database at ``path`` and store them in it.

    Args:
        path: an exhaustive database built by ``qlab build`` (with a history check).
        cycles: the cycles to execute (default: :func:`candidate_cycles`).
        sessions: rig sessions per cycle (default: the database's repeats, at most 16).
        rounds: times round per session after the discarded first.
        pool: an executor (default: a pool of ``workers`` processes).
        workers: size of the default pool.
        progress: called with (runs done, runs in all).

    Raises:
        QlabError: not such a database, the database locked by a build, a worker's other files.
    """
    import concurrent.futures as cf

    from qlab.formats import reward_db
    from qlab.measure.builder import BuildConfig, BuildLock, check_worker, make_plan, run_walk, worker_identity
    from qlab.measure.numerics import _borrowed
    from qlab.measure.pools import worker_pool

    path = Path(path)
    db = reward_db.read(path)
    config = db.attrs.get("config")
    if not isinstance(config, dict) or "robot" not in config or db.attrs.get("certificate") is not None:
        raise QlabError("history-aware measurement needs an exhaustive database made by qlab build")
    if rounds < 1:
        raise QlabError("rounds must be >= 1")
    names = {f.name for f in dataclasses.fields(BuildConfig)}
    base = BuildConfig.from_dict({k: v for k, v in config.items() if k in names})
    cd = base.to_dict()
    cycles = [tuple(int(p) for p in c) for c in (cycles if cycles is not None else candidate_cycles(db))]
    sessions = int(sessions if sessions is not None else min(db.n_repeats, SESSIONS))
    if sessions < 1:
        raise QlabError("sessions must be >= 1")
    jobs = [(c, s) for c in cycles for s in range(sessions)]
    key = json.dumps({"config": cd, "cycles": cycles, "sessions": sessions, "rounds": rounds}, sort_keys=True)
    lock = BuildLock(path).acquire()
    try:
        prog = _Progress(path, key)
        todo = [(c, s) for c, s in jobs if f"{'-'.join(map(str, c))}@{s}" not in prog.done]
        identity = worker_identity(make_plan(base).robot.urdf_sha256)
        n_done = len(jobs) - len(todo)
        if todo:
            with worker_pool(workers) if pool is None else _borrowed(pool) as ex:
                futs = {ex.submit(run_walk, cd, _walk(c, rounds), s): (c, s) for c, s in todo}
                for fut in cf.as_completed(futs):
                    c, s = futs[fut]
                    res = check_worker(fut.result(), identity, "a history-aware run")
                    prog.save(f"{'-'.join(map(str, c))}@{s}", {m: [float(v) for v in res[m]] for m in MEASURES})
                    n_done += 1
                    if progress is not None:
                        progress(n_done, len(jobs))
        record = _record(prog.done, cycles, sessions, rounds)
        reward_db.store_second_order(path, record)
        prog.remove()
    finally:
        lock.release()
    return record


def _record(done: dict, cycles, sessions: int, rounds: int) -> SecondOrder:
    acc: dict[tuple[int, int, int], dict[str, list[float]]] = {}
    executions = 0
    for c in cycles:
        walk = _walk(c, rounds)
        steps = _triples(walk, len(c))
        for s in range(sessions):
            res = done[f"{'-'.join(map(str, c))}@{s}"]
            executions += len(walk) - 1
            for i, t in zip(range(len(c), len(walk) - 1), steps, strict=True):
                vals = {m: res[m][i] for m in MEASURES}
                if all(math.isfinite(v) for v in vals.values()):
                    for m in MEASURES:
                        acc.setdefault(t, {k: [] for k in MEASURES})[m].append(vals[m])
    triples = sorted(acc)
    mean = {m: [float(np.mean(acc[t][m])) for t in triples] for m in MEASURES}
    std = {m: [float(np.std(acc[t][m], ddof=1)) if len(acc[t][m]) > 1 else math.nan for t in triples] for m in MEASURES}
    count = [len(acc[t]["dx"]) for t in triples]
    return SecondOrder(
        triples=np.asarray(triples, dtype=np.int64).reshape(-1, 3),
        mean=mean,
        std=std,
        count=count,
        cycles=tuple(cycles),
        sessions=sessions,
        rounds=rounds,
        executions=executions,
        candidates_rule=CANDIDATES_RULE,
    )


def history_aware_optimum(db, measure: str = "dx") -> tuple[tuple[int, ...], float, bool]:
    """The best cycle once the measured triples are counted: (form, travel per step, uses triples).

    The first-order optimum (Karp's maximum mean cycle of the table) against every measured
    cycle at its history-aware travel (:meth:`SecondOrder.cycle_mean`); the first-order optimum is
    re-valued with the triples too when they cover it.
    """
    from qlab.offline.exact import max_mean_cycle
    from qlab.offline.mdp import TabularMDP

    reward = {"dx": "rx", "dy": "ry", "dyaw": "ryaw"}[measure]
    cyc = max_mean_cycle(TabularMDP.from_database(db, reward))
    form = tuple(int(s) for s in cyc.states)
    mean_table = np.asarray(db.mean[measure], dtype=np.float64)
    so = db.second_order
    if so is None:
        return form, float(cyc.mean), False
    best = (form, *so.cycle_mean(form, mean_table, measure))
    for c in so.cycles:
        v, used = so.cycle_mean(c, mean_table, measure)
        if v > best[1]:
            best = (tuple(c), v, used)
    return best[0], float(best[1]), bool(best[2])
