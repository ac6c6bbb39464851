"""Learners: golden values, Q* convergence, determinism, two-mode properties, bad input."""

from __future__ import annotations

import math

import numpy as np
import pytest
from qlab.errors import QlabError
from qlab.offline.evaluation import greedy_actions
from qlab.offline.exact import value_iteration
from qlab.offline.gridworld import gridworld
from qlab.offline.learners import LearnerConfig, failure_q, learn, learn_grid, q_learning_python
from qlab.offline.mdp import TabularMDP
from qlab.seeding import spawn

from tests.conftest import random_mdp, robot_mdp

# Golden Q table: the 3-state MDP below, alpha 0.5, gamma 0.8, random policy, 40 steps, seed 7.
# Pins the random stream (xoshiro256++ from SeedSequence(7)) and the update rule together.
GOLDEN_Q = [
    [1.5191873437499999, 0.6009459999999999],
    [1.2444988750000001, 1.686389],
    [0.15374678125000002, 1.3846356],
]


def tiny_mdp():
    r = np.array([[0.5, -0.2], [0.1, 1.0], [-1.0, 0.3]])
    return TabularMDP(
        next_state=np.array([[1, 2], [0, 2], [0, 1]]),
        reward=r,
        failure=np.zeros((3, 2), bool),
        terminal=np.zeros(3, bool),
        start_states=np.array([0]),
        valid=np.ones((3, 2), bool),
        physical=r,
    )


def test_golden_q_table():
    run = learn(tiny_mdp(), LearnerConfig(alpha=0.5, gamma=0.8), seeds=[7], steps=40)[0]
    assert run.q.tolist() == GOLDEN_Q
    assert run.eval_step.tolist() == [0, 40]


def test_compiled_loop_equals_plain_python_reference():
    mdp = robot_mdp()
    cfg = LearnerConfig(alpha=0.9, gamma=0.8)
    run = learn(mdp, cfg, seeds=[3], steps=5000, eval_every=0)[0]
    ref = q_learning_python(mdp.next_state, mdp.reward, alpha=0.9, gamma=0.8, start=mdp.start, steps=5000, seed=3)
    np.testing.assert_array_equal(run.q, ref)


def test_random_policy_converges_to_q_star():
    mdp = random_mdp()
    q_star = value_iteration(mdp, 0.8)
    run = learn(mdp, LearnerConfig(alpha=0.5, gamma=0.8), seeds=[11], steps=20000)[0]
    assert np.abs(run.q - q_star).max() < 1e-3


def test_same_seed_alone_or_among_many():
    mdp = robot_mdp()
    cfg = LearnerConfig(alpha=0.9, gamma=0.8)
    seeds = spawn(5, 4)
    many = learn(mdp, cfg, seeds, steps=3000, eval_every=50)
    for i in (0, 3):
        alone = learn(mdp, cfg, [seeds[i]], steps=3000, eval_every=50)[0]
        np.testing.assert_array_equal(alone.q, many[i].q)
        np.testing.assert_array_equal(alone.eval_greedy, many[i].eval_greedy)
        np.testing.assert_array_equal(alone.eval_accumulated, many[i].eval_accumulated)
    assert not np.array_equal(many[0].q, many[1].q)


def test_grid_of_rates_matches_single_runs():
    mdp = robot_mdp()
    base = LearnerConfig(policy="egreedy", epsilon=0.3)
    grid = learn_grid(mdp, base, alphas=[0.25, 1.0], gammas=[0.5, 0.9], seeds=[1, 2], steps=2000)
    assert len(grid) == 8
    run = grid[5]  # alpha 1.0, gamma 0.5, seed 2
    assert (run.config.alpha, run.config.gamma, run.seed) == (1.0, 0.5, 2)
    alone = learn(mdp, LearnerConfig(policy="egreedy", epsilon=0.3, alpha=1.0, gamma=0.5), [2], steps=2000)[0]
    np.testing.assert_array_equal(alone.q, run.q)


@pytest.mark.parametrize("policy", ["random", "egreedy", "boltzmann"])
def test_incremental_argmax_matches_greedy(policy):
    mdp = gridworld()
    run = learn(
        mdp,
        LearnerConfig(policy=policy, tau=5.0, alpha=0.5, gamma=0.9),
        [4],
        trials=50,
        eval_every=100,
        max_episode_steps=500,
    )[0]
    np.testing.assert_array_equal(run.eval_greedy[-1], greedy_actions(mdp, run.q))
    assert np.isfinite(run.q).all() and run.trials == 50
    # invalid actions are never taken and never learned
    assert (run.q[~mdp.valid] == 0).all()


def test_accumulated_q_is_the_table_sum():
    mdp = robot_mdp()
    run = learn(mdp, LearnerConfig(), [0], steps=1000, eval_every=100)[0]
    assert run.eval_accumulated[-1] == pytest.approx(run.q.sum(), rel=1e-12, abs=1e-9)
    assert run.eval_accumulated[0] == 0.0


def test_episodic_start_rotates_and_done_is_not_bootstrapped():
    mdp = gridworld()
    run = learn(mdp, LearnerConfig(alpha=1.0, gamma=0.9), [1], trials=8, eval_every=0, record_steps=100000)[0]
    states, actions = run.trajectory
    done = mdp.done[states, actions]
    starts = np.r_[states[0], states[1:][done[:-1]]]
    assert starts.tolist() == [mdp.start_states[i % 4] for i in range(8)]
    # with alpha 1 the entering-fail step has Q = -100 exactly (no bootstrap)
    fails = mdp.failure[states, actions]
    assert (run.q[states[fails], actions[fails]] == -100.0).all()


def failure_trace_entries(mdp, states, actions, c):
    """(s, a) pairs within c steps before (and at) each failure, inside the same trial."""
    done = mdp.done[states, actions]
    entries = set()
    trial_start = 0
    for t in range(len(states)):
        if mdp.failure[states[t], actions[t]]:
            for j in range(max(trial_start, t - c), t + 1):
                entries.add((int(states[j]), int(actions[j])))
        if done[t]:
            trial_start = t + 1
    return entries


def test_two_mode_failure_values_only_on_failure_traces():
    mdp = gridworld()
    cfg = LearnerConfig(learner="two-mode", policy="boltzmann", alpha=0.1, gamma=0.9, tau=10.0)
    run = learn(mdp, cfg, [2], trials=200, eval_every=0, max_episode_steps=1000, record_steps=10**7)[0]
    assert run.steps < 10**7
    states, actions = run.trajectory
    expected = failure_trace_entries(mdp, states, actions, cfg.c)
    assert len(expected) > 10
    qf = run.q_failure
    assert np.isfinite(qf).all()
    negative = {(int(s), int(a)) for s, a in zip(*np.nonzero(qf < 0), strict=True)}
    assert negative == expected
    assert (qf <= 0).all()
    # bounds: pF in [pmin-ish, cap] -> QF in [tau ln(1 - cap), 0)
    assert qf.min() >= cfg.tau * math.log(1 - cfg.p_cap) - 1e-12


def test_two_mode_without_failures_is_boltzmann_q_learning():
    layout = """
    S....
    .....
    ..G..
    .....
    ....S
    """
    from qlab.offline.gridworld import gridworld as make

    mdp = make(layout)
    assert not mdp.failure.any()
    kw = dict(alpha=0.3, gamma=0.9, tau=7.0, policy="boltzmann")
    a = learn(mdp, LearnerConfig(learner="two-mode", **kw), [9], trials=300, eval_every=0)[0]
    b = learn(mdp, LearnerConfig(learner="q", **kw), [9], trials=300, eval_every=0)[0]
    np.testing.assert_array_equal(a.q, b.q)
    assert a.steps == b.steps
    assert (a.q_failure == 0).all()


def test_two_mode_changes_behaviour_with_failures():
    mdp = gridworld()
    kw = dict(alpha=0.1, gamma=0.9, tau=10.0, policy="boltzmann")
    a = learn(mdp, LearnerConfig(learner="two-mode", **kw), [9], trials=100, eval_every=0, max_episode_steps=1000)[0]
    b = learn(mdp, LearnerConfig(learner="q", **kw), [9], trials=100, eval_every=0, max_episode_steps=1000)[0]
    assert not np.array_equal(a.q, b.q)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"alpha": 0.0}, "alpha must lie in"),
        ({"alpha": 1.5}, "alpha must lie in"),
        ({"alpha": float("nan")}, "alpha must be a finite"),
        ({"gamma": 1.0}, "gamma must lie in"),
        ({"gamma": -0.1}, "gamma must lie in"),
        ({"policy": "greedy"}, "unknown policy"),
        ({"learner": "sarsa"}, "unknown learner"),
        ({"learner": "two-mode", "policy": "random"}, "Boltzmann"),
        ({"tau": 0.0}, "tau"),
        ({"c": 0}, "step length"),
        ({"p_min": 0.995}, "p_cap"),
    ],
)
def test_config_validation(kwargs, message):
    with pytest.raises(QlabError, match=message):
        LearnerConfig(**kwargs)


def test_budget_validation():
    mdp = robot_mdp()
    with pytest.raises(QlabError, match="steps must be >= 1"):
        learn(mdp, LearnerConfig(), [0], steps=0)
    with pytest.raises(QlabError, match="budget"):
        learn(mdp, LearnerConfig(), [0])
    with pytest.raises(QlabError, match="continuing task"):
        learn(mdp, LearnerConfig(), [0], trials=10)
    with pytest.raises(QlabError, match="configs but"):
        learn(mdp, [LearnerConfig()] * 2, [0, 1, 2], steps=10)
    with pytest.raises(QlabError, match="non-negative"):
        learn(mdp, LearnerConfig(), [-1], steps=10)


def test_alpha_one_gamma_zero_learns_immediate_rewards():
    mdp = tiny_mdp()
    run = learn(mdp, LearnerConfig(alpha=1.0, gamma=0.0), [0], steps=500)[0]
    np.testing.assert_array_equal(run.q, mdp.reward)


def test_failure_memory_readings():
    """ "next-trial": the trial after a failure sees pmax = cap; "failure-trial": already eta^1."""
    mdp = gridworld()
    kw = dict(learner="two-mode", policy="boltzmann", alpha=0.1, gamma=0.9, tau=10.0)
    nxt = LearnerConfig(**kw)
    now = LearnerConfig(failure_memory="failure-trial", **kw)
    a = learn(mdp, nxt, [4], trials=60, eval_every=0, record_steps=10**6)[0]
    b = learn(mdp, now, [4], trials=60, eval_every=0, record_steps=10**6)[0]
    assert not np.array_equal(a.q, b.q)
    # one failure, seen from the next trial: the failing step's pF is the cap, or eta
    kf = np.array([[1]])
    wf = np.array([[1.0]])
    assert failure_q(kf, wf, 1, nxt)[0, 0] == pytest.approx(nxt.tau * math.log(1 - nxt.p_cap))
    assert failure_q(kf - 1, wf, 1, now)[0, 0] == pytest.approx(now.tau * math.log(1 - now.eta))
    with pytest.raises(QlabError, match="failure memory"):
        LearnerConfig(failure_memory="forever")


def test_truncated_trials_are_counted():
    mdp = gridworld()
    cfg = LearnerConfig(policy="boltzmann", alpha=0.1, gamma=0.9, tau=10.0)
    capped = learn(mdp, cfg, [1], trials=30, eval_every=0, max_episode_steps=3)[0]
    assert capped.trials == 30 and 0 < capped.truncated <= 30 and capped.steps <= 90
    free = learn(mdp, cfg, [1], trials=30, eval_every=0)[0]
    assert free.truncated == 0 and free.trials == 30
