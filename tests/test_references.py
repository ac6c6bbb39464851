"""Exact references: value iteration, Karp's maximum mean cycle, convergence ratio."""

from __future__ import annotations

import itertools
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from qlab.errors import QlabError
from qlab.formats import reward_db
from qlab.offline.evaluation import form_mean, greedy_actions, motion_form
from qlab.offline.exact import convergence_ratio, karp, max_mean_cycle, value_iteration
from qlab.offline.gridworld import LAYOUT, gridworld, parse_layout
from qlab.offline.mdp import TabularMDP

from tests.conftest import random_mdp, robot_mdp, write_synthetic


def brute_force_max_mean(n, edges):
    """Max mean over all simple cycles (a maximum mean cycle is always simple)."""
    adj = {}
    for (u, v), w in edges.items():
        adj.setdefault(u, {})[v] = max(w, adj.get(u, {}).get(v, -np.inf))
    best = None
    for k in range(1, n + 1):
        for combo in itertools.permutations(range(n), k):
            if combo[0] != min(combo):
                continue
            total = 0.0
            ok = True
            for i in range(k):
                u, v = combo[i], combo[(i + 1) % k]
                if v not in adj.get(u, {}):
                    ok = False
                    break
                total += adj[u][v]
            if ok:
                mean = total / k
                best = mean if best is None else max(best, mean)
    return best


@st.composite
def graphs(draw):
    n = draw(st.integers(1, 5))
    pairs = [(u, v) for u in range(n) for v in range(n)]
    chosen = draw(st.lists(st.sampled_from(pairs), min_size=1, max_size=len(pairs), unique=True))
    weights = draw(
        st.lists(
            st.integers(-20, 20).map(lambda x: x / 4.0),
            min_size=len(chosen),
            max_size=len(chosen),
        )
    )
    return n, dict(zip(chosen, weights, strict=True))


@settings(max_examples=200, deadline=None)
@given(graphs())
def test_karp_matches_brute_force(graph):
    n, edges = graph
    nxt = np.zeros((n, n), dtype=np.int64)
    w = np.zeros((n, n))
    ok = np.zeros((n, n), dtype=bool)
    for (u, v), weight in edges.items():
        nxt[u, v] = v
        w[u, v] = weight
        ok[u, v] = True
    expected = brute_force_max_mean(n, edges)
    if expected is None:
        with pytest.raises(QlabError, match="no cycle"):
            karp(nxt, w, ok)
        return
    cyc = karp(nxt, w, ok)
    assert cyc.mean == pytest.approx(expected, abs=1e-9)
    # the returned cycle is a real cycle of the graph with that mean
    k = len(cyc.states)
    assert cyc.states[0] == min(cyc.states) and len(set(cyc.states)) == k
    for i in range(k):
        u, a = cyc.states[i], cyc.actions[i]
        assert ok[u, a] and nxt[u, a] == cyc.states[(i + 1) % k]
    assert np.mean([w[s, a] for s, a in zip(cyc.states, cyc.actions, strict=True)]) == (
        pytest.approx(expected, abs=1e-9)
    )


def test_value_iteration_is_the_bellman_fixed_point():
    mdp = random_mdp(n_s=8, n_a=4, seed=3)
    for gamma in (0.0, 0.5, 0.9, 0.999):
        q = value_iteration(mdp, gamma)
        v = q.max(axis=1)
        np.testing.assert_allclose(q, mdp.reward + gamma * v[mdp.next_state], rtol=0, atol=1e-9)


def test_value_iteration_closed_form_chain():
    # two states, one action each: 0 -> 1 (reward 1), 1 -> 0 (reward 0)
    mdp = TabularMDP(
        next_state=np.array([[1], [0]]),
        reward=np.array([[1.0], [0.0]]),
        failure=np.zeros((2, 1), bool),
        terminal=np.zeros(2, bool),
        start_states=np.array([0]),
        valid=np.ones((2, 1), bool),
        physical=np.zeros((2, 1)),
    )
    g = 0.8
    q = value_iteration(mdp, g)
    assert q[0, 0] == pytest.approx(1 / (1 - g**2), rel=1e-12)
    assert q[1, 0] == pytest.approx(g / (1 - g**2), rel=1e-12)


def test_value_iteration_rejects_gamma_one():
    with pytest.raises(QlabError, match="gamma"):
        value_iteration(random_mdp(), 1.0)


def test_gridworld_q_star_is_discounted_shortest_path():
    mdp = gridworld()
    q = value_iteration(mdp, 0.9)
    # breadth-first distance to the success state avoiding fail states
    n = mdp.n_states
    grid, _ = parse_layout(LAYOUT)
    success = int(np.flatnonzero(grid.ravel() == "G")[0])
    dist = np.full(n, -1)
    dist[success] = 0
    frontier = [success]
    while frontier:
        nxt_front = []
        for t in frontier:
            for s in range(n):
                if mdp.terminal[s] or dist[s] >= 0:
                    continue
                if any(mdp.valid[s, a] and mdp.next_state[s, a] == t for a in range(4)):
                    dist[s] = dist[t] + 1
                    nxt_front.append(s)
        frontier = nxt_front
    for s in mdp.start_states:
        assert q[s].max() == pytest.approx(100 * 0.9 ** (dist[s] - 1), rel=1e-12)


def test_greedy_cycle_of_q_star_is_karp_optimum_when_gamma_near_one(tmp_path):
    db = reward_db.read(write_synthetic(tmp_path / "c.h5", seed=4))
    mdp = TabularMDP.from_database(db, "rx")
    opt = max_mean_cycle(mdp, "physical")
    assert opt.states == (2, 14, 20)  # the planted cycle
    for gamma in (0.99, 0.999):
        g = greedy_actions(mdp, value_iteration(mdp, gamma))
        assert motion_form(mdp, g) == opt.states
        assert form_mean(mdp, g) == pytest.approx(opt.mean, rel=1e-12)


def test_greedy_cycle_of_q_star_is_karp_optimum_random_databases():
    for seed in range(5):
        mdp = robot_mdp(n=16, seed=seed)
        opt = max_mean_cycle(mdp, "reward")
        g = greedy_actions(mdp, value_iteration(mdp, 0.9999))
        assert motion_form(mdp, g) == opt.states
        assert form_mean(mdp, g) / 5.0 == pytest.approx(opt.mean, rel=1e-9)


def test_max_mean_cycle_excludes_done_steps():
    mdp = gridworld()
    cyc = max_mean_cycle(mdp, "reward")
    assert cyc.mean == 0.0  # every cycle avoids the terminal states


def test_convergence_ratio():
    mdp = gridworld()
    q = value_iteration(mdp, 0.9)
    assert convergence_ratio(mdp, q, q) == pytest.approx(1.0)
    assert convergence_ratio(mdp, 0.5 * q, q) == pytest.approx(0.5)
    assert convergence_ratio(mdp, np.zeros_like(q), q) == 0.0


# ----------------------------------------------------------------------------- peers

SHIPPED = sorted((Path(__file__).resolve().parents[1] / "databases").glob("*.h5"))
PEER_CASES = [(p, "rx") for p in SHIPPED] + [(p, "ry") for p in SHIPPED if p.name.startswith("starfish")]


def _peer_cases():
    return [pytest.param(p, r, id=f"{p.stem}:{r}") for p, r in PEER_CASES]


def _q_from_v(arrays, v, gamma):
    p = arrays.by_action()
    ev = np.stack([np.asarray(p[a] @ v).ravel() for a in range(arrays.R.shape[1])], axis=1)
    return arrays.R + gamma * ev


@pytest.mark.parametrize(("path", "reward"), _peer_cases())
@pytest.mark.parametrize("sparse", [False, True])
@pytest.mark.filterwarnings("ignore::scipy.sparse.SparseEfficiencyWarning")
def test_pymdptoolbox_policy_iteration_gives_qlabs_q_star(path, reward, sparse):
    import mdptoolbox.mdp as mdptoolbox  # pymdptoolbox, in the test extra

    db = reward_db.read(path)
    mdp = TabularMDP.from_database(db, reward)
    gamma = db.learning.gamma
    arrays = mdp.to_arrays(sparse=sparse)
    pi = mdptoolbox.PolicyIteration(arrays.by_action(), arrays.R, gamma, eval_type=0)
    pi.run()
    q_peer = _q_from_v(arrays, np.asarray(pi.V), gamma)
    q = value_iteration(mdp, gamma)
    np.testing.assert_allclose(q_peer, q, rtol=0, atol=1e-9)
    assert motion_form(mdp, np.asarray(pi.policy)) == motion_form(mdp, greedy_actions(mdp, q))


def test_pymdptoolbox_on_the_grid_world_with_terminals_and_invalid_actions():
    import mdptoolbox.mdp as mdptoolbox

    mdp = gridworld()
    arrays = mdp.to_arrays()
    assert arrays.absorbing == mdp.n_states and arrays.P.shape == (290, 4, 290)
    np.testing.assert_allclose(arrays.P.sum(axis=2), 1.0)
    pi = mdptoolbox.PolicyIteration(arrays.by_action(), arrays.R, 0.9, eval_type=0)
    pi.run()
    q_peer = _q_from_v(arrays, np.asarray(pi.V), 0.9)
    q = value_iteration(mdp, 0.9)
    live = mdp.valid & ~mdp.terminal[:, None]
    np.testing.assert_allclose(q_peer[: mdp.n_states][live], q[live], rtol=0, atol=1e-9)
    # the peer's policy is optimal for qlab too (ties may be broken differently)
    pol = np.asarray(pi.policy)[: mdp.n_states]
    rows = np.flatnonzero(~mdp.terminal)
    np.testing.assert_allclose(q[rows, pol[rows]], np.where(mdp.valid, q, -np.inf)[rows].max(axis=1), atol=1e-9)


@pytest.mark.parametrize(("path", "reward"), _peer_cases())
def test_pymdptoolbox_average_reward_equals_karp(path, reward):
    """Relative value iteration on the aperiodic transform (I + P) / 2, which keeps the gain."""
    import mdptoolbox.mdp as mdptoolbox

    mdp = TabularMDP.from_database(reward_db.read(path), reward)
    phys = TabularMDP.target_posture(mdp.physical, start=mdp.start)
    p = phys.to_arrays().by_action()
    p = 0.5 * p + 0.5 * np.eye(p.shape[1])[None]
    rvi = mdptoolbox.RelativeValueIteration(p, phys.reward, epsilon=1e-11, max_iter=100_000)
    rvi.run()
    assert rvi.average_reward == pytest.approx(max_mean_cycle(mdp).mean, abs=1e-8)


def test_to_arrays_failure_steps_go_to_the_absorbing_state():
    r = np.array([[1.0, 2.0], [0.5, -1.0]])
    failure = np.array([[False, True], [False, False]])
    mdp = TabularMDP.target_posture(r, start=0, failure=failure)
    arrays = mdp.to_arrays(sparse=True)
    assert arrays.absorbing == 2 and arrays.P.shape == (6, 3)
    dense = mdp.to_arrays()
    assert dense.P[0, 1, 2] == 1.0 and dense.P[0, 0, 0] == 1.0 and dense.P[2, :, 2].tolist() == [1.0, 1.0]
    np.testing.assert_array_equal(arrays.P.toarray().reshape(3, 2, 3), dense.P)
    q_peer = _q_from_v(dense, _v_by_solve(dense, 0.5), 0.5)
    np.testing.assert_allclose(q_peer[:2], value_iteration(mdp, 0.5), atol=1e-12)


def _v_by_solve(arrays, gamma):
    """Optimal values by plain policy iteration with numpy (a second, independent peer)."""
    n, n_a = arrays.R.shape
    p = arrays.P
    pol = np.zeros(n, dtype=int)
    for _ in range(100):
        v = np.linalg.solve(np.eye(n) - gamma * p[np.arange(n), pol], arrays.R[np.arange(n), pol])
        q = arrays.R + gamma * p @ v
        new = np.argmax(q, axis=1)
        if np.array_equal(new, pol):
            return v
        pol = new
    raise AssertionError("policy iteration did not stop")
