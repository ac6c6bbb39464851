"""The step-wise agents against the compiled learner and against hand-computed updates."""

from __future__ import annotations

import math

import numpy as np
import pytest
from qlab.errors import QlabError
from qlab.offline.agents import QAgent, TwoModeAgent, make_agent
from qlab.offline.learners import LearnerConfig, _PyXoshiro, learn, seed_state
from qlab.offline.mdp import TabularMDP
from qlab.seeding import make_rng


class XoshiroDraws:
    """The compiled loop's random stream behind the two Generator methods the agents use."""

    def __init__(self, seed):
        self._x = _PyXoshiro(seed_state(seed))

    def random(self) -> float:
        return (self._x.next() >> 11) * (1.0 / 9007199254740992.0)

    def integers(self, n: int) -> int:
        return self._x.below(n)


def chain_mdp() -> TabularMDP:
    """7 states in a row, 3 actions (left, stay, right); falling off the left end fails,
    reaching state 6 succeeds (terminal); trials start at 2 and 3 in turn."""
    n_s, n_a = 7, 3
    nxt = np.zeros((n_s, n_a), dtype=np.int64)
    rew = np.zeros((n_s, n_a))
    fail = np.zeros((n_s, n_a), dtype=bool)
    for s in range(n_s):
        for a, d in enumerate((-1, 0, 1)):
            t = min(max(s + d, 0), n_s - 1)
            nxt[s, a] = t
            rew[s, a] = 1.0 / (1 + abs(s - 3))
            if s == 0 and a == 0:
                fail[s, a] = True
                rew[s, a] = -100.0
            if t == n_s - 1:
                rew[s, a] = 100.0
    terminal = np.zeros(n_s, dtype=bool)
    terminal[n_s - 1] = True
    valid = np.ones((n_s, n_a), dtype=bool)
    valid[n_s - 1] = False
    return TabularMDP(nxt, rew, fail, terminal, np.array([2, 3]), valid, rew.copy())


def drive(agent: QAgent, mdp: TabularMDP, trials: int, max_steps: int) -> None:
    """The compiled loop's trial logic, one agent call at a time."""
    done_tab = mdp.done
    k = 0
    while k < trials:
        s = int(mdp.start_states[k % mdp.start_states.size])
        for t in range(max_steps):
            a = agent.act(s)
            s2 = int(mdp.next_state[s, a])
            d = bool(done_tab[s, a])
            agent.update(s, a, float(mdp.reward[s, a]), s2, d)
            if d or t == max_steps - 1:
                agent.end_trial(bool(mdp.failure[s, a]))
                break
            s = s2
        k += 1


@pytest.mark.parametrize(
    "learner,policy,tau",
    [("q", "boltzmann", 5.0), ("q", "egreedy", 1.0), ("two-mode", "boltzmann", 5.0), ("two-mode", "boltzmann", 40.0)],
)
def test_agent_matches_compiled_learner(learner, policy, tau):
    mdp = chain_mdp()
    cfg = LearnerConfig(learner=learner, alpha=0.1, gamma=0.9, policy=policy, tau=tau, epsilon=0.3, c=4)
    (run,) = learn(mdp, cfg, 7, trials=300, max_episode_steps=30, eval_every=0)
    agent = make_agent(
        learner, 7, 3, alpha=0.1, gamma=0.9, policy=policy, tau=tau, epsilon=0.3, c=4, rng=XoshiroDraws(7)
    )
    drive(agent, mdp, 300, 30)
    assert agent.trial == run.trials == 300
    np.testing.assert_array_equal(agent.q, run.q)
    if learner == "two-mode":
        assert (agent.kf >= 0).any()  # failures happened, so the failure module was exercised
        np.testing.assert_allclose(agent.q_failure(), run.q_failure, rtol=0, atol=1e-12)


def test_two_mode_differs_from_q_on_the_same_stream():
    """The failure module changes the choices (so the agreement above is not vacuous)."""
    mdp = chain_mdp()
    q = make_agent("q", 7, 3, alpha=0.1, gamma=0.9, tau=40.0, rng=XoshiroDraws(3))
    tm = make_agent("two-mode", 7, 3, alpha=0.1, gamma=0.9, tau=40.0, c=4, rng=XoshiroDraws(3))
    drive(q, mdp, 200, 30)
    drive(tm, mdp, 200, 30)
    assert not np.array_equal(q.q, tm.q)


def test_watkins_update_by_hand():
    ag = QAgent(2, 2, alpha=0.5, gamma=0.9, rng=make_rng(0))
    ag.q[1] = [2.0, 4.0]
    assert ag.update(0, 1, 1.0, 1, False) == pytest.approx(0.5 * (1.0 + 0.9 * 4.0))
    assert ag.q[0, 1] == pytest.approx(2.3)
    assert ag.update(0, 1, -1.0, 1, True) == pytest.approx(abs(0.5 * (-1.0 - 2.3)))
    assert ag.q[0, 1] == pytest.approx(0.65)


def test_failure_ramp_by_hand():
    """c = 4: the failing step gets pmax, the step 4 before it pmin, linear in between."""
    ag = TwoModeAgent(10, 2, alpha=0.1, gamma=0.9, tau=2.0, c=4, p_min=0.1, eta=0.9, rng=make_rng(0))
    for s in range(6):  # trace (0,0) (1,0) ... (5,0); the last c + 1 = 5 are recorded
        ag.update(s, 0, 0.0, s + 1, False)
    ag.end_trial(failed=True)  # trial 0 failed: kf' = 1, and trial 1 runs now
    assert ag.kf[0, 0] == -1
    for j, s in enumerate(range(1, 6)):
        assert ag.kf[s, 0] == 1
        assert ag.failure_probability(s, 0) == pytest.approx(0.1 + (0.99 - 0.1) * j / 4)
    assert ag.q_failure()[5, 0] == pytest.approx(2.0 * math.log(1 - 0.99))
    ag.end_trial(failed=False)
    ag.end_trial(failed=False)  # trial 3: pmax = 0.9 ** 2
    assert ag.failure_probability(5, 0) == pytest.approx(0.81)
    assert ag.failure_probability(3, 0) == pytest.approx(0.1 + (0.81 - 0.1) * 0.5)
    p = ag.probabilities(5)
    assert p[0] / p[1] == pytest.approx(1 - 0.81)
    assert ag.q_total()[5, 0] == pytest.approx(2.0 * math.log(0.19))


def test_nearest_occurrence_wins_and_short_traces():
    ag = TwoModeAgent(3, 2, alpha=0.1, gamma=0.9, c=4, rng=make_rng(0))
    ag.update(0, 1, 0.0, 1, False)
    ag.update(1, 1, 0.0, 0, False)
    ag.update(0, 1, 0.0, 1, True)  # (0, 1) at i = 2 and at i = 0: the failing step wins
    ag.end_trial(failed=True)
    assert ag.wf[0, 1] == 1.0
    assert ag.wf[1, 1] == pytest.approx(3 / 4)


def test_the_step_length_read_as_m_over_c_blames_a_share_of_the_trial():
    """[Park 2004]'s l(c) read as m / c: a 20-step failed trial with c = 4 records its last 5 + 1 steps."""
    ag = TwoModeAgent(30, 1, alpha=0.1, gamma=0.9, c=4, rng=make_rng(0), step_length="m/c")
    for s in range(20):
        ag.update(s, 0, 0.0, s + 1, False)
    ag.end_trial(failed=True)
    recorded = [s for s in range(30) if ag.kf[s, 0] >= 0]
    assert recorded == list(range(14, 20))  # round(20 / 4) = 5 steps before the failing one, and it
    assert ag.wf[19, 0] == 1.0 and ag.wf[14, 0] == 0.0 and ag.wf[17, 0] == pytest.approx(3 / 5)
    c_reading = TwoModeAgent(30, 1, alpha=0.1, gamma=0.9, c=4, rng=make_rng(0))
    for s in range(20):
        c_reading.update(s, 0, 0.0, s + 1, False)
    c_reading.end_trial(failed=True)
    assert [s for s in range(30) if c_reading.kf[s, 0] >= 0] == list(range(15, 20))
    with pytest.raises(QlabError, match="step_length"):
        TwoModeAgent(3, 2, alpha=0.1, gamma=0.9, rng=make_rng(0), step_length="m")


def test_same_seed_same_choices():
    a = QAgent(5, 3, alpha=0.1, gamma=0.9, tau=1.0, rng=make_rng(11))
    b = QAgent(5, 3, alpha=0.1, gamma=0.9, tau=1.0, rng=make_rng(11))
    assert [a.act(i % 5) for i in range(50)] == [b.act(i % 5) for i in range(50)]


@pytest.mark.parametrize(
    "kwargs",
    [
        {"alpha": 0.0},
        {"alpha": float("nan")},
        {"gamma": 1.0},
        {"tau": 0.0},
        {"policy": "softmax"},
        {"epsilon": 2.0},
    ],
)
def test_bad_parameters_are_user_errors(kwargs):
    args = {"alpha": 0.1, "gamma": 0.9, "rng": make_rng(0)} | kwargs
    with pytest.raises(QlabError):
        QAgent(4, 3, **args)


def test_bad_two_mode_and_learner_names():
    with pytest.raises(QlabError):
        TwoModeAgent(4, 3, alpha=0.1, gamma=0.9, policy="egreedy", rng=make_rng(0))
    with pytest.raises(QlabError):
        TwoModeAgent(4, 3, alpha=0.1, gamma=0.9, c=0, rng=make_rng(0))
    with pytest.raises(QlabError):
        make_agent("sarsa", 4, 3, alpha=0.1, gamma=0.9, rng=make_rng(0))
    with pytest.raises(QlabError):
        QAgent(4, 3, alpha=0.1, gamma=0.9, rng=make_rng(0)).act(4)
