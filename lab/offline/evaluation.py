"""Evaluation during learning: motion forms, travel per step, learning curves, convergence.

The greedy policy of a Q table, followed from the start posture, falls into a cycle of
postures: the **motion form** ([Hara], 4.2). Its mean physical reward per step (mm of travel
for "rx") is the learning curve of [Hara] Fig. 6 and 14; the 20-step cumulative travel from
the start posture is Fig. 11's measure. Convergence follows [Lamp robot], 3.1: the perturbation of
the accumulated Q table between evaluation points stays under a threshold 20 times in a row.

Conventions (documented once, used everywhere):

- Greedy ties go to the lowest action id (``numpy.argmax`` over the valid actions).
- A motion form is the tuple of states of the cycle in visiting order, rotated to start at
  its smallest id. A done step (failure, or entering a terminal state) restarts the walk at the
  start state, so an episodic greedy walk's "cycle" is its path from the start.
- The perturbation at evaluation point i is ``|A_i - A_{i-1}| / (t_i - t_{i-1})`` with A the
  accumulated Q table (the sum of all valid, non-terminal Q entries) and t the learning step:
  the net change of the table per update, in reward units. Per update rather than per entry,
  because a random-policy update touches one entry whatever the table's size: with the
  per-entry form the threshold that marks a stable greedy cycle differed 30-fold between the
  caterpillar (625 entries) and the starfish (6561), while per update one threshold
  (:data:`DEFAULT_THRESHOLD`) fits both. It is NaN at the first point.
- :data:`DEFAULT_THRESHOLD` was chosen so that the criterion agrees with the greedy policy's
  stability: on every shipped database and reward, over 40 runs with the paper's alpha and
  gamma, the motion form no longer changed after the reported step in >= 95 % of runs (see
  the docs' learning page for the measurement; ``tests/test_session.py`` re-checks it).
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from qlab import paper
from qlab.errors import QlabError
from qlab.offline.compiled import kernel
from qlab.offline.learners import LearningRun
from qlab.offline.mdp import TabularMDP

__all__ = [
    "predict",
    "CONVERGENCE_WINDOW",
    "DEFAULT_THRESHOLD",
    "TRAVEL_STEPS",
    "RunEvaluation",
    "greedy_actions",
    "motion_form",
    "form_mean",
    "cumulative_travel",
    "convergence_step",
    "stable_step",
    "evaluate",
    "consensus",
]

CONVERGENCE_WINDOW = paper.CONVERGENCE_WINDOW  # consecutive points under the threshold ([Lamp robot] 3.1)
DEFAULT_THRESHOLD = 1e-4  # net change of the accumulated Q table per update, reward units
TRAVEL_STEPS = 20  # [Hara] Fig. 11: cumulative travel over 20 steps


def _triples_of(db) -> dict:
    """The measured (previous, current, next) -> (dx, dy, dyaw) means of a database, or {}."""
    so = getattr(db, "second_order", None)
    return so.lookup if so is not None else {}


def history_steps(db, sequence: Sequence[int]) -> int:
    """How many steps of ``sequence`` :func:`predict` takes from measured history-aware triples."""
    look = _triples_of(db)
    seq = [int(s) for s in sequence]
    return sum((seq[k - 2], seq[k - 1], seq[k]) in look for k in range(2, len(seq)))


def format_form(form: Sequence[int]) -> str:
    """``(2, 14, 20)`` -> ``"2-14-20"``: the project's way of writing a motion form."""
    return "-".join(str(int(s)) for s in form)


def greedy_actions(mdp: TabularMDP, q: np.ndarray) -> np.ndarray:
    """(S,) greedy action of every state, ties to the lowest id; -1 for terminal states."""
    q = np.asarray(q, dtype=np.float64)
    if q.shape != (mdp.n_states, mdp.n_actions):
        raise QlabError(f"Q table has shape {q.shape}, expected {(mdp.n_states, mdp.n_actions)}")
    masked = np.where(mdp.valid, q, -np.inf)
    g = np.argmax(masked, axis=1).astype(np.int64)
    g[mdp.terminal] = -1
    return g


@kernel(signature=("none", ("i8[:, :]", "f8[:, :]", "i8[:, :]", "i8", "i8", "i8[:, :]", "i8[:]", "f8[:]", "f8[:]")))
def _forms(eff, phys, greedy, start, n_travel, out_ids, out_len, out_mean, out_travel):
    n_e, n_s = greedy.shape
    seen = np.full(n_s, -1, dtype=np.int64)
    path = np.zeros(n_s + 1, dtype=np.int64)
    for e in range(n_e):
        seen[:] = -1
        s = start
        t = 0
        while seen[s] < 0:
            seen[s] = t
            path[t] = s
            s = eff[s, greedy[e, s]]
            t += 1
        first = seen[s]
        length = t - first
        lo = first
        for i in range(first, t):
            if path[i] < path[lo]:
                lo = i
        total = 0.0
        for i in range(length):
            z = path[first + (lo - first + i) % length]
            out_ids[e, i] = z
            total += phys[z, greedy[e, z]]
        out_len[e] = length
        out_mean[e] = total / length
        s = start
        travel = 0.0
        for _ in range(n_travel):
            a = greedy[e, s]
            travel += phys[s, a]
            s = eff[s, a]
        out_travel[e] = travel


def _batch(mdp: TabularMDP, greedy: np.ndarray, n_travel: int = TRAVEL_STEPS):
    greedy = np.ascontiguousarray(np.atleast_2d(greedy), dtype=np.int64)
    n_e, n_s = greedy.shape
    ids = np.full((n_e, n_s), -1, dtype=np.int64)
    lens = np.zeros(n_e, dtype=np.int64)
    means = np.zeros(n_e)
    travel = np.zeros(n_e)
    _forms(mdp.reset_next(), mdp.physical, greedy, mdp.start, n_travel, ids, lens, means, travel)
    forms = [tuple(int(x) for x in ids[e, : lens[e]]) for e in range(n_e)]
    if mdp.posture_of is not None:  # states stand for postures (the history-aware MDP): forms of postures
        forms = [as_postures(mdp, f) for f in forms]
    return forms, means, travel


def as_postures(mdp: TabularMDP, states) -> tuple[int, ...]:
    """A cycle of states as the cycle of postures they stand for, rotated to start at the smallest id."""
    f = [int(mdp.posture_of[s]) for s in states] if mdp.posture_of is not None else [int(s) for s in states]
    if not f:
        return ()
    k = f.index(min(f))
    return tuple(f[k:] + f[:k])


def motion_form(mdp: TabularMDP, greedy: np.ndarray) -> tuple[int, ...]:
    """The motion form of a greedy policy from the start state ([Hara], 4.2).

    Args:
        mdp: the problem.
        greedy: (S,) action of every state (e.g. from :func:`greedy_actions`).

    Returns:
        The cycle's states in visiting order, rotated to start at the smallest id.
    """
    return _batch(mdp, greedy)[0][0]


def form_mean(mdp: TabularMDP, greedy: np.ndarray) -> float:
    """Mean physical reward per step over the motion form (e.g. mm per step for "rx")."""
    return float(_batch(mdp, greedy)[1][0])


def cumulative_travel(mdp: TabularMDP, greedy: np.ndarray, n: int = TRAVEL_STEPS) -> np.ndarray:
    """(n + 1,) cumulative physical reward of the greedy walk from the start (Fig. 11)."""
    eff = mdp.reset_next()
    s = mdp.start
    out = np.zeros(n + 1)
    for i in range(n):
        a = int(greedy[s])
        out[i + 1] = out[i] + mdp.physical[s, a]
        s = int(eff[s, a])
    return out


def convergence_step(
    steps: np.ndarray,
    perturbation: np.ndarray,
    threshold: float = DEFAULT_THRESHOLD,
    window: int = CONVERGENCE_WINDOW,
) -> int | None:
    """Step at which the perturbation has stayed under ``threshold`` ``window`` points in a row.

    [Lamp robot], 3.1: learning is judged converged (and may stop) at the window-th consecutive
    point under the threshold. Returns None if that never happens.
    """
    run = 0
    for i in range(1, len(steps)):
        run = run + 1 if perturbation[i] < threshold else 0
        if run >= window:
            return int(steps[i])
    return None


def stable_step(steps: np.ndarray, forms: Sequence[tuple[int, ...]]) -> int:
    """First evaluation step from which the motion form never changes again."""
    last = len(forms) - 1
    i = last
    while i > 0 and forms[i - 1] == forms[last]:
        i -= 1
    return int(steps[i])


@dataclass(frozen=True, eq=False)
class RunEvaluation:
    """Learning curves and convergence of one run.

    Attributes:
        steps: (E,) learning steps of the evaluation points.
        trials: (E,) trials completed there.
        forms: motion form at each point.
        mean: (E,) mean physical reward per step of the form (mm / deg per step).
        travel: (E,) cumulative physical reward of the first ``TRAVEL_STEPS`` greedy steps.
        accumulated: (E,) accumulated Q table.
        perturbation: (E,) net change of the accumulated Q table per update since the previous
            point, reward units (NaN at the first point).
        converged_step: step of convergence per [Lamp robot], or None.
        stable_step: first step from which the form never changes again.
        threshold: the perturbation threshold used.
        unit: physical unit of ``mean`` and ``travel``.
    """

    steps: np.ndarray
    trials: np.ndarray
    forms: list[tuple[int, ...]]
    mean: np.ndarray
    travel: np.ndarray
    accumulated: np.ndarray
    perturbation: np.ndarray
    converged_step: int | None
    stable_step: int
    threshold: float
    unit: str

    @property
    def final_form(self) -> tuple[int, ...]:
        """Motion form at the last evaluation point."""
        return self.forms[-1]

    @property
    def final_mean(self) -> float:
        """Mean physical reward per step of the final form."""
        return float(self.mean[-1])


def evaluate(
    mdp: TabularMDP,
    run: LearningRun,
    *,
    threshold: float = DEFAULT_THRESHOLD,
    window: int = CONVERGENCE_WINDOW,
) -> RunEvaluation:
    """Evaluate every recorded point of a run: forms, curves, convergence.

    Args:
        mdp: the problem the run learned.
        run: a run with recorded evaluation points (``eval_every > 0``).
        threshold: perturbation threshold (reward units per update).
        window: consecutive points under the threshold that mean convergence.
    """
    if run.eval_step.size == 0:
        raise QlabError("the run recorded no evaluation points (eval_every was 0)")
    if not (np.isfinite(threshold) and threshold > 0):
        raise QlabError(f"threshold must be a positive number, got {threshold!r}")
    forms, means, travel = _batch(mdp, run.eval_greedy)
    pert = np.full(run.eval_step.size, np.nan)
    pert[1:] = np.abs(np.diff(run.eval_accumulated)) / np.maximum(np.diff(run.eval_step), 1)
    return RunEvaluation(
        steps=run.eval_step,
        trials=run.eval_trial,
        forms=forms,
        mean=means,
        travel=travel,
        accumulated=run.eval_accumulated,
        perturbation=pert,
        converged_step=convergence_step(run.eval_step, pert, threshold, window),
        stable_step=stable_step(run.eval_step, forms),
        threshold=float(threshold),
        unit=mdp.unit,
    )


def consensus(evals: Sequence[RunEvaluation]) -> tuple[tuple[int, ...], float, int]:
    """The final motion form most runs agree on; ties go to the faster form.

    Returns:
        (form, its mean physical reward per step, number of runs that ended in it).
    """
    if not evals:
        raise QlabError("no runs to summarise")
    counts = Counter(e.final_form for e in evals)
    speed = {e.final_form: e.final_mean for e in evals}
    form = max(counts, key=lambda f: (counts[f], speed[f], [-x for x in f]))
    return form, speed[form], counts[form]


def predict(db, sequence: Sequence[int], *, yaw0_deg: float = 0.0, history: bool = True) -> np.ndarray:
    """Dead-reckon the database's mean transitions along a posture sequence.

    Where the database holds history-aware rewards (``db.second_order``: measured means of
    (previous, current, next) triples) and ``history`` is true, a step entered from the posture
    before it takes its triple's mean instead of the averaged table's (:func:`history_steps`
    counts them). The first step has no predecessor: it takes the table's.

    Args:
        db: anything with ``mean["dx"]``, ``mean["dy"]``, ``mean["dyaw"]`` as (S, S) arrays (a
            :class:`qlab.formats.reward_db.RewardDatabase`, or a table of means).
        sequence: posture ids; ``sequence[0]`` is the start, each next id one transition.
        yaw0_deg: heading at the start (deg, counter-clockwise from +x).
        history: use the history-aware rewards where the database has them.

    Returns:
        (len(sequence), 3) float64: x, y (mm, plane frame, relative to the start) and heading
        (deg) before the first and after each transition.
    """
    seq = [int(s) for s in sequence]
    mdx, mdy, myaw = (np.asarray(db.mean[k], dtype=np.float64) for k in ("dx", "dy", "dyaw"))
    look = _triples_of(db) if history else {}
    out = np.zeros((len(seq), 3))
    x = y = 0.0
    yaw = float(yaw0_deg)
    out[0] = (x, y, yaw)
    for k, (a, b) in enumerate(zip(seq[:-1], seq[1:], strict=True), start=1):
        t = (seq[k - 2], a, b) if k >= 2 else None
        dx, dy, dw = look[t] if t in look else (mdx[a, b], mdy[a, b], myaw[a, b])
        if not (math.isfinite(dx) and math.isfinite(dy) and math.isfinite(dw)):
            raise QlabError(f"the database has no measured mean for transition {a} -> {b}")
        c, s = math.cos(math.radians(yaw)), math.sin(math.radians(yaw))
        x += c * dx - s * dy
        y += s * dx + c * dy
        yaw += dw
        out[k] = (x, y, yaw)
    return out
