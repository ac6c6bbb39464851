"""Tabular learners for the off-line simulator: Q-learning and two-mode Q-learning.

Every learner runs on a :class:`qlab.offline.mdp.TabularMDP` in a numba loop (compiled once and cached
on disk). Many independent runs (a list of seeds, or a grid of alpha / gamma values) are
computed by one call of :func:`learn` / :func:`learn_grid`; each run draws its random numbers
from its own stream derived from its own seed through :mod:`qlab.seeding`, so a run's result
depends only on (MDP, config, seed, budget), never on the other runs computed with it.

Random numbers: each run owns a xoshiro256++ generator (Blackman and Vigna) whose 256-bit state
is ``seed_sequence(seed).generate_state(4, uint64)``; a bounded integer in ``[0, n)`` is
``((x >> 32) * n) >> 32`` and a uniform float is ``(x >> 11) * 2**-53``. The generator lives
inside the compiled loop (no per-step call back into NumPy), and :func:`q_learning_python`
reproduces the same stream in plain Python, which the tests use to check the compiled loop
bit for bit.

Greedy choices (the e-greedy exploit step, and the evaluation's greedy policy) break ties by
the lowest action id. The loop keeps, for every state, the maximum Q value and its lowest
argmax incrementally (a row is rescanned only when its argmax entry decreases), so a random-
policy update costs O(1) instead of O(A).
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field, replace

import numpy as np
from qlab.errors import QlabError
from qlab.offline.compiled import kernel
from qlab.offline.mdp import TabularMDP
from qlab.paper import PARK_GRID
from qlab.seeding import seed_sequence

__all__ = [
    "LEARNERS",
    "POLICIES",
    "LearnerConfig",
    "LearningRun",
    "learn",
    "learn_grid",
    "seed_state",
    "q_learning_python",
    "failure_q",
    "FAILURE_MEMORY",
]

LEARNERS = ("q", "two-mode")
POLICIES = ("random", "egreedy", "boltzmann")
FAILURE_MEMORY = ("next-trial", "failure-trial")
_LEARNER_CODE = {name: i for i, name in enumerate(LEARNERS)}
# pmax(k) = min(p_cap, eta^(k - kf)) counts from kf = failure trial + offset
_KF_OFFSET = {"next-trial": 1, "failure-trial": 0}
_POLICY_CODE = {name: i for i, name in enumerate(POLICIES)}


def _finite(name: str, value, lo: float, hi: float, *, lo_open: bool, hi_open: bool) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float | np.integer | np.floating):
        raise QlabError(f"{name} must be a number, got {value!r}")
    v = float(value)
    if not math.isfinite(v):
        raise QlabError(f"{name} must be a finite number, got {value!r}")
    bad_lo = v <= lo if lo_open else v < lo
    bad_hi = v >= hi if hi_open else v > hi
    if bad_lo or bad_hi:
        lb = "(" if lo_open else "["
        rb = ")" if hi_open else "]"
        raise QlabError(f"{name} must lie in {lb}{lo:g}, {hi:g}{rb}, got {value!r}")
    return v


@dataclass(frozen=True)
class LearnerConfig:
    """Parameters of one learner (qlab.paper lists the papers' values).

    Attributes:
        learner: "q" (Q-learning, [Hara] eq. (1)) or "two-mode" ([Park 2004] section 2).
        alpha: learning rate, in (0, 1].
        gamma: discount rate, in [0, 1).
        policy: behaviour policy: "random" ([Hara]'s), "egreedy" or "boltzmann". Two-mode
            Q-learning always selects by Boltzmann over QT = QN + QF ([Park 2004] eq. (1)).
        epsilon: e-greedy exploration probability, in [0, 1].
        tau: Boltzmann temperature, in reward units, > 0.
        c: two-mode step length l(c) = c of the failure ramp ([Park 2004]: c = 2), >= 1.
        p_min: two-mode minimum failure probability pNmin ([Park 2004]: 0.1), in [0, 1).
        eta: two-mode decay of the maximum failure probability per trial ([Park 2004]: 0.9),
            in (0, 1].
        p_cap: two-mode cap 1 - epsilon of the failure probability ([Park 2004]: 0.99), in
            (p_min, 1).
        q_init: initial value of every Q entry.
        failure_memory: the reading of [Park 2004] eq. (5) pmax(k) = eta^(k - kf):
            "next-trial" (default) counts k - kf from the first trial after the failure, so that
            trial sees pmax = p_cap and each later trial multiplies it by eta; "failure-trial"
            counts from the failure trial itself, so the next trial already sees eta^1.
    """

    learner: str = "q"
    alpha: float = 0.9
    gamma: float = 0.8
    policy: str = "random"
    epsilon: float = 0.1
    tau: float = 1.0
    c: int = PARK_GRID["c"]
    p_min: float = PARK_GRID["p_min"]
    eta: float = PARK_GRID["eta"]
    p_cap: float = PARK_GRID["p_cap"]
    q_init: float = 0.0
    failure_memory: str = "next-trial"

    def __post_init__(self):
        if self.learner not in LEARNERS:
            raise QlabError(f"unknown learner {self.learner!r}; choose one of {', '.join(LEARNERS)}")
        if self.policy not in POLICIES:
            raise QlabError(f"unknown policy {self.policy!r}; choose one of {', '.join(POLICIES)}")
        if self.failure_memory not in FAILURE_MEMORY:
            raise QlabError(
                f"unknown failure memory {self.failure_memory!r}; choose one of {', '.join(FAILURE_MEMORY)}"
            )
        if self.learner == "two-mode" and self.policy != "boltzmann":
            raise QlabError(
                "two-mode Q-learning selects actions by Boltzmann over QN + QF ([Park 2004] eq. (1)); "
                f"use policy 'boltzmann', not {self.policy!r}"
            )
        set_ = object.__setattr__
        set_(self, "alpha", _finite("alpha", self.alpha, 0.0, 1.0, lo_open=True, hi_open=False))
        set_(self, "gamma", _finite("gamma", self.gamma, 0.0, 1.0, lo_open=False, hi_open=True))
        set_(
            self,
            "epsilon",
            _finite("epsilon", self.epsilon, 0.0, 1.0, lo_open=False, hi_open=False),
        )
        set_(self, "tau", _finite("tau", self.tau, 0.0, math.inf, lo_open=True, hi_open=True))
        if isinstance(self.c, bool) or not isinstance(self.c, int | np.integer) or self.c < 1:
            raise QlabError(f"c (two-mode step length) must be an integer >= 1, got {self.c!r}")
        set_(self, "c", int(self.c))
        set_(self, "p_min", _finite("p_min", self.p_min, 0.0, 1.0, lo_open=False, hi_open=True))
        set_(self, "eta", _finite("eta", self.eta, 0.0, 1.0, lo_open=True, hi_open=False))
        set_(self, "p_cap", _finite("p_cap", self.p_cap, 0.0, 1.0, lo_open=True, hi_open=True))
        if self.p_cap <= self.p_min:
            raise QlabError(f"p_cap ({self.p_cap}) must exceed p_min ({self.p_min})")
        set_(
            self,
            "q_init",
            _finite("q_init", self.q_init, -math.inf, math.inf, lo_open=True, hi_open=True),
        )

    def to_dict(self) -> dict:
        """Plain dict of every parameter."""
        return {k: getattr(self, k) for k in self.__dataclass_fields__}


@dataclass(frozen=True, eq=False)
class LearningRun:
    """The outcome of one learning run.

    Attributes:
        config: the learner's parameters.
        seed: the seed the run's random stream came from (int or SeedSequence).
        q: (S, A) final Q table (QN for two-mode); invalid entries hold ``q_init``.
        q_failure: (S, A) final failure Q values QF = tau ln(1 - pF) (two-mode only, else None);
            0 outside the recorded failure traces.
        eval_step: (E,) learning steps (updates) at which the table was evaluated; starts at 0
            and ends at the last step.
        eval_trial: (E,) trials completed at those points.
        eval_greedy: (E, S) greedy action of every state at those points (-1: terminal).
        eval_accumulated: (E,) the accumulated Q table (sum of every valid entry) there.
        steps: updates performed.
        trials: trials completed (done steps plus truncations).
        truncated: trials cut by ``max_episode_steps`` (0 when there is no cap).
        seconds: wall time of the compiled loop (excluding compilation after the first call).
        trajectory: (states, actions) of the first steps if recorded, else None.
    """

    config: LearnerConfig
    seed: object
    q: np.ndarray
    q_failure: np.ndarray | None
    eval_step: np.ndarray
    eval_trial: np.ndarray
    eval_greedy: np.ndarray
    eval_accumulated: np.ndarray
    steps: int
    trials: int
    seconds: float
    truncated: int = 0
    trajectory: tuple[np.ndarray, np.ndarray] | None = field(default=None)


# ----------------------------------------------------------------------------- random numbers

_U64 = np.uint64


def seed_state(seed) -> np.ndarray:
    """The (4,) uint64 xoshiro256++ state of a run's seed.

    Args:
        seed: an int >= 0 or a SeedSequence (through :func:`qlab.seeding.seed_sequence`), or a
            ``numpy.random.Generator`` (4 raw 64-bit draws are taken from it).
    """
    if isinstance(seed, np.random.Generator):
        state = seed.bit_generator.random_raw(4).astype(np.uint64)
    else:
        try:
            state = seed_sequence(seed).generate_state(4, np.uint64)
        except ValueError as exc:
            raise QlabError(str(exc)) from None
    if not state.any():  # the all-zero state is xoshiro's one fixed point
        state[0] = _U64(0x9E3779B97F4A7C15)
    return state


@kernel(inline="always")
def _rotl(x, k):
    return (x << k) | (x >> (_U64(64) - k))


@kernel(inline="always")
def _next_u64(st):
    s0 = st[0]
    s1 = st[1]
    s2 = st[2]
    s3 = st[3]
    result = _rotl(s0 + s3, _U64(23)) + s0
    t = s1 << _U64(17)
    s2 ^= s0
    s3 ^= s1
    s1 ^= s2
    s0 ^= s3
    s2 ^= t
    s3 = _rotl(s3, _U64(45))
    st[0] = s0
    st[1] = s1
    st[2] = s2
    st[3] = s3
    return result


@kernel(inline="always")
def _below(st, n):
    """Uniform integer in [0, n) for 1 <= n < 2**32."""
    return np.int64(((_next_u64(st) >> _U64(32)) * _U64(n)) >> _U64(32))


@kernel(inline="always")
def _uniform(st):
    return np.float64(_next_u64(st) >> _U64(11)) * (1.0 / 9007199254740992.0)


# ----------------------------------------------------------------------------- compiled loop
#
# The loop is a handful of small helpers: one per behaviour policy (_act_random, _act_egreedy,
# _act_boltzmann), the Q-learning update and the incremental row maximum (_q_update, _row_max),
# the two-mode failure module (_two_mode_weight, _two_mode_record) and the evaluation snapshot.
# Helpers on the per-step path that take scalars are inlined by numba (inline="always"); the
# ones with loops over arrays are ordinary compiled calls, because numba's inliner adds
# reference counting of every array argument on each step (measured: 2.7x slower), while the
# plain call costs nothing where it is rare (Boltzmann's row loop dominates its own cost). The
# loop reads its inputs from tuples so that it takes six arguments:
#
#   model  = (next_state, reward, done, failure, acts, n_act, starts)    the MDP as arrays
#   params = (alpha, gamma, epsilon, tau, p_min, eta, p_cap)             float64 parameters
#   counts = (learner, policy, c, n_steps, n_trials, eval_every, max_episode_steps, kf_offset)
#   table  = (q, kf, wf)                                                 learner state, in place
#   record = (ev_step, ev_trial, ev_greedy, ev_acc, traj_s, traj_a)      outputs, in place


_KERNEL_SIGNATURE = (
    ("i8", "i8", "i8", "i8"),
    (
        ("i8[:, :]", "f8[:, :]", "b1[:, :]", "b1[:, :]", "i8[:, :]", "i8[:]", "i8[:]"),  # model
        ("f8",) * 7,  # params
        ("i8",) * 8,  # counts
        "u8[:]",  # random state
        ("f8[:, :]", "i8[:, :]", "f8[:, :]"),  # table
        ("i8[:]", "i8[:]", "i4[:, :]", "f8[:]", "i8[:]", "i8[:]"),  # record
    ),
)


@kernel()
def _rescan(q, acts, n_act, s, qmax, qarg):
    best = q[s, acts[s, 0]]
    besta = acts[s, 0]
    for i in range(1, n_act[s]):
        a = acts[s, i]
        if q[s, a] > best:
            best = q[s, a]
            besta = a
    qmax[s] = best
    qarg[s] = besta


@kernel(inline="always")
def _act_random(st, acts, na, s):
    """[Hara] 4.1's random action policy."""
    return acts[s, _below(st, na)]


@kernel(inline="always")
def _act_egreedy(st, acts, na, s, greedy, epsilon):
    """e-greedy; ``greedy`` is the row's incremental argmax (ties: lowest id)."""
    if _uniform(st) < epsilon:
        return acts[s, _below(st, na)]
    return greedy


@kernel(inline="always")
def _two_mode_weight(kf, wf, s, b, trials, p_min, eta, p_cap):
    """exp(QF / tau) = 1 - pF of one state-action ([Park 2004] eq. (2)-(5), the ramp reading)."""
    if kf[s, b] < 0:
        return 1.0
    pmax = eta ** (trials - kf[s, b])
    if pmax > p_cap:
        pmax = p_cap
    return 1.0 - (p_min + (pmax - p_min) * wf[s, b])


@kernel()
def _act_boltzmann(st, q, qmax, acts, na, s, tau, probs, two_mode, kf, wf, trials, p_min, eta, p_cap):
    """Boltzmann over QN, or over QT = QN + QF for two-mode ([Park 2004] eq. (1))."""
    m = qmax[s]
    total = 0.0
    for i in range(na):
        b = acts[s, i]
        w = math.exp((q[s, b] - m) / tau)
        if two_mode:
            w *= _two_mode_weight(kf, wf, s, b, trials, p_min, eta, p_cap)
        total += w
        probs[i] = total
    u = _uniform(st) * total
    for i in range(na):
        if u < probs[i]:
            return acts[s, i]
    return acts[s, na - 1]


@kernel(inline="always")
def _q_update(old, target, alpha):
    """[Hara] eq. (1): Q <- Q + alpha (target - Q)."""
    return old + alpha * (target - old)


@kernel(inline="always")
def _row_max(new, a, qmax, qarg):
    """A row's (maximum, lowest argmax, needs a rescan) after its entry a became ``new``.

    Only when the argmax entry itself fell is the row rescanned (by the caller).
    """
    if new > qmax:
        return new, a, False
    if new == qmax:
        return qmax, min(a, qarg), False
    return qmax, qarg, a == qarg


@kernel()
def _two_mode_record(kf, wf, tr_s, tr_a, tr_n, c, trial_mark):
    """Record the failure trace: the last c + 1 state-actions get the ramp position (c - i) / c.

    ``trial_mark`` is the trial number pmax counts from; far to near, so the nearest
    occurrence of a state-action on the trace wins.
    """
    top = c if c < tr_n - 1 else tr_n - 1
    for i in range(top, -1, -1):
        idx = (tr_n - 1 - i) % (c + 1)
        kf[tr_s[idx], tr_a[idx]] = trial_mark
        wf[tr_s[idx], tr_a[idx]] = (c - i) / c


@kernel()
def _snapshot(record, n_ev, steps, trials, acc, qarg):
    ev_step, ev_trial, ev_greedy, ev_acc = record[0], record[1], record[2], record[3]
    ev_step[n_ev] = steps
    ev_trial[n_ev] = trials
    ev_acc[n_ev] = acc
    for z in range(qarg.shape[0]):
        ev_greedy[n_ev, z] = qarg[z]
    return n_ev + 1


@kernel(signature=_KERNEL_SIGNATURE)
def _kernel(model, params, counts, st, table, record):
    nxt, rew, done, fail, acts, n_act, starts = model
    alpha, gamma, epsilon, tau, p_min, eta, p_cap = params
    learner, policy, c, n_steps, n_trials, eval_every, max_ep, kf_offset = counts
    q, kf, wf = table
    traj_s, traj_a = record[4], record[5]
    two_mode = learner == 1
    n_s = q.shape[0]
    qmax = np.zeros(n_s)
    qarg = np.full(n_s, -1, dtype=np.int64)
    acc = 0.0
    for s in range(n_s):
        if n_act[s] > 0:
            _rescan(q, acts, n_act, s, qmax, qarg)
            for i in range(n_act[s]):
                acc += q[s, acts[s, i]]
    probs = np.zeros(q.shape[1])
    tr_s = np.zeros(c + 1, dtype=np.int64)
    tr_a = np.zeros(c + 1, dtype=np.int64)
    tr_n = 0
    steps = trials = ep_len = cut = n_ev = 0
    if eval_every > 0:
        n_ev = _snapshot(record, n_ev, steps, trials, acc, qarg)
    s = starts[0]
    if n_trials == 0:
        n_steps = 0
    while steps < n_steps:
        na = n_act[s]
        if policy == 0:
            a = _act_random(st, acts, na, s)
        elif policy == 1:
            a = _act_egreedy(st, acts, na, s, qarg[s], epsilon)
        else:
            a = _act_boltzmann(st, q, qmax, acts, na, s, tau, probs, two_mode, kf, wf, trials, p_min, eta, p_cap)
        s2 = nxt[s, a]
        d = done[s, a]
        target = rew[s, a] if d else rew[s, a] + gamma * qmax[s2]  # a done step is not bootstrapped
        old = q[s, a]
        q[s, a] = _q_update(old, target, alpha)
        acc += q[s, a] - old
        qmax[s], qarg[s], rescan = _row_max(q[s, a], a, qmax[s], qarg[s])
        if rescan:
            _rescan(q, acts, n_act, s, qmax, qarg)
        if steps < traj_s.shape[0]:
            traj_s[steps] = s
            traj_a[steps] = a
        steps += 1
        ep_len += 1
        if two_mode:
            tr_s[tr_n % (c + 1)] = s
            tr_a[tr_n % (c + 1)] = a
            tr_n += 1
            if fail[s, a]:
                _two_mode_record(kf, wf, tr_s, tr_a, tr_n, c, trials + kf_offset)
        if d or (max_ep > 0 and ep_len >= max_ep):
            if not d:
                cut += 1
            trials += 1
            ep_len = 0
            tr_n = 0
            s = starts[trials % starts.shape[0]]
        else:
            s = s2
        if eval_every > 0 and steps % eval_every == 0:
            n_ev = _snapshot(record, n_ev, steps, trials, acc, qarg)
        if n_trials >= 0 and trials >= n_trials:
            break
    if eval_every > 0 and record[0][n_ev - 1] != steps:
        n_ev = _snapshot(record, n_ev, steps, trials, acc, qarg)
    return n_ev, steps, trials, cut


# ----------------------------------------------------------------------------- public API


def _action_lists(mdp: TabularMDP) -> tuple[np.ndarray, np.ndarray]:
    valid = mdp.valid.copy()
    valid[mdp.terminal] = False
    n_act = valid.sum(axis=1).astype(np.int64)
    acts = np.full(valid.shape, -1, dtype=np.int64)
    for s in range(valid.shape[0]):
        ids = np.flatnonzero(valid[s])
        acts[s, : ids.size] = ids
    return acts, n_act


def _count(name: str, value, *, allow_none: bool, minimum: int) -> int | None:
    if value is None and allow_none:
        return None
    if isinstance(value, bool) or not isinstance(value, int | np.integer):
        raise QlabError(f"{name} must be an integer, got {value!r}")
    if value < minimum:
        raise QlabError(f"{name} must be >= {minimum}, got {value!r}")
    return int(value)


def learn(
    mdp: TabularMDP,
    config: LearnerConfig | Sequence[LearnerConfig] = LearnerConfig(),  # noqa: B008
    seeds=0,
    *,
    steps: int | None = None,
    trials: int | None = None,
    eval_every: int = 100,
    max_episode_steps: int | None = None,
    record_steps: int = 0,
) -> list[LearningRun]:
    """Run independent learning runs on ``mdp``, one per (config, seed) pair.

    Q-learning is eq. (1) of [Hara] (Q <- Q + alpha (r + gamma max Q' - Q)); a done step
    (failure, or entering a terminal state) is not bootstrapped and the next trial starts at
    the next start state ([Park 2004] section 2.2: the start state rotates each trial). Two-mode
    Q-learning ([Park 2004] section 2) learns QN by the same rule and selects actions by
    Boltzmann over QT = QN + QF, QF = tau ln(1 - pF). On a failure in trial kf the state-
    actions j = m - c, ..., m of the trace (m: the failing step; c = l(c)) get
    pF = p_min + (pmax(k) - p_min) (j - (m - c)) / c, with pmax(k) = min(p_cap, eta^(k - kf')),
    k the current trial and kf' = kf + 1 the first trial after the failure, so that trial
    sees pmax = p_cap = 1 - epsilon and every later trial multiplies it by eta (the project's
    reading of the garbled eq. (3)-(5); ``failure_memory="failure-trial"`` takes kf' = kf).
    An entry met again on a later failure
    trace is re-recorded from that failure. Everything else has QF = 0.

    Args:
        mdp: the problem.
        config: one config, or a sequence (one per run).
        seeds: one seed, or a sequence (one per run); a single config or seed is broadcast.
        steps: maximum number of updates per run (required unless ``trials`` is given).
        trials: stop after this many trials (episodic problems).
        eval_every: record the greedy policy and accumulated Q table every this many steps
            (and at steps 0 and the last step); 0 records nothing.
        max_episode_steps: truncate a trial after this many steps (None: never).
        record_steps: record the (state, action) of the first this many steps.

    Returns:
        One :class:`LearningRun` per run, in order.
    """
    configs = [config] if isinstance(config, LearnerConfig) else list(config)
    seed_list = list(seeds) if isinstance(seeds, list | tuple | np.ndarray) else [seeds]
    if not configs or not seed_list:
        raise QlabError("learn needs at least one config and one seed")
    if len(configs) == 1:
        configs = configs * len(seed_list)
    if len(seed_list) == 1:
        seed_list = seed_list * len(configs)
    if len(configs) != len(seed_list):
        raise QlabError(f"{len(configs)} configs but {len(seed_list)} seeds")
    for cfg in configs:
        if not isinstance(cfg, LearnerConfig):
            raise QlabError(f"config must be a LearnerConfig, got {type(cfg).__name__}")
    steps = _count("steps", steps, allow_none=True, minimum=1)
    trials = _count("trials", trials, allow_none=True, minimum=1)
    eval_every = _count("eval_every", eval_every, allow_none=False, minimum=0)
    max_ep = _count("max_episode_steps", max_episode_steps, allow_none=True, minimum=1)
    record_steps = _count("record_steps", record_steps, allow_none=False, minimum=0)
    if steps is None and trials is None:
        raise QlabError("give a budget: steps and/or trials")
    if steps is None:
        if max_ep is None and mdp.episodic is False:
            raise QlabError("a continuing task (no done step) needs a step budget")
        steps = np.iinfo(np.int64).max if max_ep is None else trials * max_ep
        if eval_every and max_ep is None:
            raise QlabError("evaluation needs a step budget: give steps or max_episode_steps")
    n_eval = steps // eval_every + 2 if eval_every else 1

    acts, n_act = _action_lists(mdp)
    done = mdp.done
    n_s, n_a = mdp.n_states, mdp.n_actions
    runs = []
    for cfg, seed in zip(configs, seed_list, strict=True):
        st = seed_state(seed)
        q = np.full((n_s, n_a), cfg.q_init, dtype=np.float64)
        kf = np.full((n_s, n_a), -1, dtype=np.int64)
        wf = np.zeros((n_s, n_a), dtype=np.float64)
        ev_step = np.zeros(n_eval, dtype=np.int64)
        ev_trial = np.zeros(n_eval, dtype=np.int64)
        ev_greedy = np.zeros((n_eval, n_s), dtype=np.int32)
        ev_acc = np.zeros(n_eval, dtype=np.float64)
        traj_s = np.zeros(record_steps, dtype=np.int64)
        traj_a = np.zeros(record_steps, dtype=np.int64)
        model = (mdp.next_state, mdp.reward, done, mdp.failure, acts, n_act, mdp.start_states)
        params = (cfg.alpha, cfg.gamma, cfg.epsilon, cfg.tau, cfg.p_min, cfg.eta, cfg.p_cap)
        counts = (
            _LEARNER_CODE[cfg.learner],
            _POLICY_CODE[cfg.policy],
            cfg.c,
            steps,
            -1 if trials is None else trials,
            eval_every,
            0 if max_ep is None else max_ep,
            _KF_OFFSET[cfg.failure_memory],
        )
        table = (q, kf, wf)
        record = (ev_step, ev_trial, ev_greedy, ev_acc, traj_s, traj_a)
        t0 = time.perf_counter()
        n_ev, n_done, n_trials, n_cut = _kernel(model, params, counts, st, table, record)
        seconds = time.perf_counter() - t0
        q_failure = None
        if cfg.learner == "two-mode":
            q_failure = failure_q(kf, wf, n_trials, cfg)
        n_ev = int(n_ev)
        runs.append(
            LearningRun(
                config=cfg,
                seed=seed,
                q=q,
                q_failure=q_failure,
                eval_step=ev_step[:n_ev].copy(),
                eval_trial=ev_trial[:n_ev].copy(),
                eval_greedy=ev_greedy[:n_ev].copy(),
                eval_accumulated=ev_acc[:n_ev].copy(),
                steps=int(n_done),
                trials=int(n_trials),
                seconds=seconds,
                truncated=int(n_cut),
                trajectory=(
                    traj_s[: min(record_steps, int(n_done))].copy(),
                    traj_a[: min(record_steps, int(n_done))].copy(),
                )
                if record_steps
                else None,
            )
        )
    return runs


def failure_q(kf: np.ndarray, wf: np.ndarray, trial: int, cfg: LearnerConfig) -> np.ndarray:
    """Failure Q values QF = tau ln(1 - pF) at trial ``trial`` ([Park 2004] eq. (2)).

    Args:
        kf: (S, A) first trial after the failure that recorded each entry (-1: never).
        wf: (S, A) ramp position (j - (m - c)) / c of each recorded entry, in [0, 1].
        trial: the current trial k.
        cfg: the two-mode parameters.
    """
    qf = np.zeros(kf.shape, dtype=np.float64)
    rec = kf >= 0
    pmax = np.minimum(cfg.p_cap, cfg.eta ** (trial - kf[rec]).astype(np.float64))
    pf = cfg.p_min + (pmax - cfg.p_min) * wf[rec]
    qf[rec] = cfg.tau * np.log1p(-pf)
    return qf


def learn_grid(
    mdp: TabularMDP,
    base: LearnerConfig = LearnerConfig(),  # noqa: B008
    *,
    alphas: Sequence[float] | None = None,
    gammas: Sequence[float] | None = None,
    seeds=(0,),
    **kwargs,
) -> list[LearningRun]:
    """Learning runs over the product alphas x gammas x seeds ([Lamp robot], 3.1's rate study).

    Args:
        mdp: the problem.
        base: the config whose alpha / gamma are replaced.
        alphas: learning rates (default: ``base.alpha`` only).
        gammas: discount rates (default: ``base.gamma`` only).
        seeds: seeds; every (alpha, gamma) cell uses the same seeds.
        **kwargs: budget and evaluation arguments of :func:`learn`.

    Returns:
        Runs in the order alpha (outer), gamma, seed (inner).
    """
    alphas = [base.alpha] if alphas is None else list(alphas)
    gammas = [base.gamma] if gammas is None else list(gammas)
    seed_list = list(seeds) if isinstance(seeds, list | tuple | np.ndarray) else [seeds]
    configs, run_seeds = [], []
    for a in alphas:
        for g in gammas:
            cfg = replace(base, alpha=a, gamma=g)
            for sd in seed_list:
                configs.append(cfg)
                run_seeds.append(sd)
    return learn(mdp, configs, run_seeds, **kwargs)


# ----------------------------------------------------------------------------- plain Python


_MASK = (1 << 64) - 1


class _PyXoshiro:
    """xoshiro256++ in plain Python: the same stream as the compiled loop."""

    def __init__(self, state: np.ndarray):
        self.s = [int(x) for x in state]

    def next(self) -> int:
        s = self.s
        r = ((((s[0] + s[3]) & _MASK) << 23 | ((s[0] + s[3]) & _MASK) >> 41) & _MASK) + s[0]
        r &= _MASK
        t = (s[1] << 17) & _MASK
        s[2] ^= s[0]
        s[3] ^= s[1]
        s[1] ^= s[2]
        s[0] ^= s[3]
        s[2] ^= t
        s[3] = ((s[3] << 45) | (s[3] >> 19)) & _MASK
        return r

    def below(self, n: int) -> int:
        return ((self.next() >> 32) * n) >> 32


def q_learning_python(
    next_state: np.ndarray,
    reward: np.ndarray,
    *,
    alpha: float,
    gamma: float,
    start: int,
    steps: int,
    seed,
) -> np.ndarray:
    """Reference: random-policy Q-learning ([Hara] eq. (1)) as a plain-Python loop.

    Continuing task, every action valid, the maximum of the next row rescanned every step; the
    random stream is the compiled loop's, so the result equals :func:`learn`'s bit for bit.
    Used by the tests and by ``benchmarks/bench_learning.py`` as the speed baseline.

    Args:
        next_state: (S, A) next state of each action.
        reward: (S, A) rewards.
        alpha: learning rate.
        gamma: discount rate.
        start: start state.
        steps: number of updates.
        seed: as for :func:`seed_state`.

    Returns:
        (S, A) final Q table.
    """
    nxt = next_state.tolist()
    rew = reward.tolist()
    n_a = len(rew[0])
    q = [[0.0] * n_a for _ in rew]
    rng = _PyXoshiro(seed_state(seed))
    s = int(start)
    for _ in range(steps):
        a = rng.below(n_a)
        s2 = nxt[s][a]
        old = q[s][a]
        q[s][a] = old + alpha * (rew[s][a] + gamma * max(q[s2]) - old)
        s = s2
    return np.array(q, dtype=np.float64)
