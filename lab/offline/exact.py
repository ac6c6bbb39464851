"""Exact references that judge every learning result against the truth of its own MDP.

- :func:`value_iteration`: the optimal action values Q* for any discount 0 <= gamma < 1
  (the fixed point Q-learning converges to, [Hara] section 2).
- :func:`max_mean_cycle`: the cycle of the posture graph with the largest mean reward per step
  (Karp 1978, "A characterization of the minimum cycle mean in a digraph"), i.e. the best
  travel per step any periodic motion (motion form, [Hara] 4.2) can get.
- :func:`convergence_ratio`: [Park 2004] section 2.2's convergence ratio Q / Q*.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from qlab.errors import QlabError
from qlab.offline.compiled import kernel
from qlab.offline.mdp import TabularMDP

__all__ = ["Cycle", "value_iteration", "max_mean_cycle", "karp", "convergence_ratio"]


def _bellman(mdp: TabularMDP, v: np.ndarray, gamma: float) -> np.ndarray:
    cont = np.where(mdp.done, 0.0, v[mdp.next_state])
    return np.where(mdp.valid, mdp.reward + gamma * cont, 0.0)


def _values(mdp: TabularMDP, q: np.ndarray) -> np.ndarray:
    v = np.where(mdp.valid, q, -np.inf).max(axis=1)
    v[mdp.terminal] = 0.0
    return v


def value_iteration(mdp: TabularMDP, gamma: float, *, tol: float = 1e-12, max_iter: int = 2000) -> np.ndarray:
    """Optimal action values Q* of ``mdp`` at discount ``gamma``.

    Value iteration Q <- R + gamma (1 - done) max_a' Q(T, a') until the sup-norm change is at
    most ``tol`` (1 - gamma) / gamma or ``max_iter`` sweeps, then policy iteration from the
    greedy policy (exact policy evaluation by a linear solve, a policy switches only where it
    gains more than rounding) until no state can improve. The second stage makes the result
    exact to rounding for any gamma < 1, including gamma close to 1 where value iteration alone
    would need ~ log(tol) / log(gamma) sweeps.

    Args:
        mdp: the problem (done steps are not bootstrapped, as in the learners).
        gamma: discount rate in [0, 1).
        tol: target accuracy of the value-iteration stage (reward units).
        max_iter: sweep limit of the value-iteration stage.

    Returns:
        (S, A) Q*; invalid entries and terminal rows are 0.
    """
    gamma = float(gamma)
    if not (np.isfinite(gamma) and 0.0 <= gamma < 1.0):
        raise QlabError(f"gamma must lie in [0, 1), got {gamma!r}")
    q = np.zeros((mdp.n_states, mdp.n_actions))
    stop = tol * (1.0 - gamma) / max(gamma, 1e-300)
    for _ in range(max_iter):
        q_new = _bellman(mdp, _values(mdp, q), gamma)
        delta = np.abs(q_new - q).max()
        q = q_new
        if delta <= stop:
            break
    n = mdp.n_states
    rows = np.arange(n)
    live = ~mdp.terminal
    valid_q = np.where(mdp.valid, q, -np.inf)
    pol = np.where(live, np.argmax(valid_q, axis=1), 0)
    for _ in range(10 * n + 100):  # policy iteration terminates; the bound is a safeguard
        r = np.where(live, mdp.reward[rows, pol], 0.0)
        cont = live & ~mdp.done[rows, pol]
        m = np.eye(n)
        m[rows[cont], mdp.next_state[rows[cont], pol[cont]]] -= gamma
        v = np.linalg.solve(m, r)
        v[~live] = 0.0
        q = _bellman(mdp, v, gamma)
        q[mdp.terminal] = 0.0
        valid_q = np.where(mdp.valid, q, -np.inf)
        best = valid_q.max(axis=1)
        current = q[rows, pol]
        gain = live & (best > current + 1e-12 * np.maximum(1.0, np.abs(current)))
        if not gain.any():
            break
        pol = np.where(gain, np.argmax(valid_q, axis=1), pol)
    return q


@dataclass(frozen=True)
class Cycle:
    """A cycle of the state graph.

    Attributes:
        states: states in visiting order, rotated to start at the smallest id.
        actions: the action taken in each of ``states``.
        mean: mean edge weight per step over the cycle.
    """

    states: tuple[int, ...]
    actions: tuple[int, ...]
    mean: float


@kernel(signature=(("f8", "i8[:]", "i8[:]"), ("i8[:, :]", "f8[:, :]", "b1[:, :]")))
def _karp(nxt, w, ok):
    n, n_a = w.shape
    d = np.full((n + 1, n), -np.inf)
    d[0, :] = 0.0  # virtual source joined to every vertex by a 0-weight edge
    pred = np.full((n + 1, n), -1, dtype=np.int64)
    pred_a = np.full((n + 1, n), -1, dtype=np.int64)
    for k in range(1, n + 1):
        for u in range(n):
            du = d[k - 1, u]
            if du == -np.inf:
                continue
            for a in range(n_a):
                if ok[u, a]:
                    v = nxt[u, a]
                    val = du + w[u, a]
                    if val > d[k, v]:
                        d[k, v] = val
                        pred[k, v] = u
                        pred_a[k, v] = a
    best = -np.inf
    best_v = -1
    for v in range(n):
        if d[n, v] == -np.inf:
            continue
        worst = np.inf
        for k in range(n):
            if d[k, v] > -np.inf:
                val = (d[n, v] - d[k, v]) / (n - k)
                if val < worst:
                    worst = val
        if worst > best:
            best = worst
            best_v = v
    walk = np.full(n + 1, -1, dtype=np.int64)
    walk_a = np.full(n + 1, -1, dtype=np.int64)
    if best_v < 0:
        return best, walk, walk_a
    v = best_v
    for k in range(n, 0, -1):
        walk[k] = v
        walk_a[k - 1] = pred_a[k, v]
        v = pred[k, v]
    walk[0] = v
    return best, walk, walk_a


def karp(next_state: np.ndarray, weight: np.ndarray, allowed: np.ndarray) -> Cycle:
    """Maximum mean-weight cycle of the graph with edges s -> next_state[s, a] where allowed.

    Karp's theorem on walks D_k(v) of exactly k edges from a virtual source: the optimum is
    max_v min_k (D_n(v) - D_k(v)) / (n - k); every cycle on the optimal n-edge walk to the
    maximising v attains it. O(n * |E|).

    Args:
        next_state: (S, A) int edge heads.
        weight: (S, A) float edge weights.
        allowed: (S, A) bool, which edges exist.

    Raises:
        QlabError: the graph has no cycle.
    """
    nxt = np.ascontiguousarray(next_state, dtype=np.int64)
    w = np.ascontiguousarray(weight, dtype=np.float64)
    ok = np.ascontiguousarray(allowed, dtype=np.bool_)
    if not np.isfinite(w[ok]).all():
        raise QlabError("cycle weights must be finite")
    lam, walk, walk_a = _karp(nxt, w, ok)
    if walk[0] < 0:
        raise QlabError("the graph has no cycle")
    first: dict[int, int] = {}
    for i, s in enumerate(walk.tolist()):
        if s in first:
            lo, hi = first[s], i
            break
        first[s] = i
    states = walk[lo:hi].tolist()
    actions = walk_a[lo:hi].tolist()
    r = states.index(min(states))
    states = states[r:] + states[:r]
    actions = actions[r:] + actions[:r]
    mean = float(np.mean([w[s, a] for s, a in zip(states, actions, strict=True)]))
    return Cycle(tuple(int(s) for s in states), tuple(int(a) for a in actions), mean)


def max_mean_cycle(mdp: TabularMDP, weight: str | np.ndarray = "physical") -> Cycle:
    """The best periodic motion of ``mdp``: its maximum mean cycle (Karp).

    Edges are the valid steps that do not end a trial (failures and steps into terminal states
    are not part of any periodic motion).

    Args:
        mdp: the problem.
        weight: "physical" (mm / deg per step), "reward", or an (S, A) array.
    """
    if isinstance(weight, str):
        if weight not in ("physical", "reward"):
            raise QlabError(f"weight must be 'physical', 'reward' or an array, got {weight!r}")
        w = mdp.physical if weight == "physical" else mdp.reward
    else:
        w = np.asarray(weight, dtype=np.float64)
        if w.shape != (mdp.n_states, mdp.n_actions):
            raise QlabError(f"weight has shape {w.shape}, expected the MDP's")
    cyc = karp(mdp.next_state, w, mdp.valid & ~mdp.done)
    if mdp.posture_of is None:
        return cyc
    from qlab.offline.evaluation import as_postures

    form = as_postures(mdp, cyc.states)
    return Cycle(states=form, actions=form[1:] + form[:1], mean=cyc.mean)


def convergence_ratio(mdp: TabularMDP, q: np.ndarray, q_star: np.ndarray) -> float:
    """[Park 2004]'s convergence ratio: Q / Q* per state-action, averaged.

    The average runs over valid actions of non-terminal states with Q* != 0 (Q* = 0 carries no
    ratio); 1.0 means Q has reached Q* everywhere.
    """
    q = np.asarray(q, dtype=np.float64)
    q_star = np.asarray(q_star, dtype=np.float64)
    mask = mdp.valid & ~mdp.terminal[:, None] & (np.abs(q_star) > 1e-12)
    if not mask.any():
        raise QlabError("Q* is zero on every state-action: no convergence ratio")
    return float(np.mean(q[mask] / q_star[mask]))
