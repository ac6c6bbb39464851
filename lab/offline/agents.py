"""Step-wise tabular agents for on-line tasks: Q-learning and two-mode Q-learning.

The compiled learner in :mod:`qlab.offline.learners` runs a whole learning run inside one loop over
a :class:`~qlab.offline.mdp.TabularMDP`. A task that lives in a simulator (the biped's balance, the
lamp's behaviours) cannot hand over its transition table; it needs an agent that it drives one
step at a time: ``a = agent.act(s)``, step the world, ``agent.update(s, a, r, s2, done)``, and
``agent.end_trial(failed)`` when a trial ends. These agents read the papers the same way the
compiled learner does (a test drives them with the compiled loop's random stream and gets its Q
table):

- Q-learning: Watkins' update Q <- Q + alpha (r + gamma max Q(s2) - Q), not bootstrapped on a
  done step ([Hara] eq. (1)).
- Two-mode Q-learning ([Park 2004] section 2): actions are drawn by Boltzmann over
  QT = QN + QF with QF = tau ln(1 - pF) (eq. (1)-(2)); on a failure in trial kf the last
  l(c) = c + 1 state-actions of the trace get pF = pmin + (pmax(k) - pmin) (j - (m - c)) / c
  (eq. (4); m: the failing step), with pmax(k) = min(p_cap, eta^(k - kf')) and kf' = kf + 1
  the first trial after the failure (eq. (5); the project's reading of the garbled text).
  An entry met again on a later failure trace is re-recorded from that failure.

Random numbers come from the ``rng`` given (a ``numpy.random.Generator``): one ``rng.random()``
per Boltzmann choice, and ``rng.random()`` then ``rng.integers(n)`` for an e-greedy exploration
step, as in the compiled loop. Greedy choices break ties by the lowest action id.
"""

from __future__ import annotations

import math

import numpy as np
from qlab.errors import QlabError
from qlab.paper import PARK_GRID

__all__ = ["AGENTS", "QAgent", "TwoModeAgent", "make_agent"]

AGENT_POLICIES = ("boltzmann", "egreedy")


def _number(name: str, value, lo: float, hi: float, *, lo_open: bool, hi_open: bool) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float | np.integer | np.floating):
        raise QlabError(f"{name} must be a number, got {value!r}")
    v = float(value)
    bad_lo = v <= lo if lo_open else v < lo
    bad_hi = v >= hi if hi_open else v > hi
    if not math.isfinite(v) or bad_lo or bad_hi:
        lb, rb = ("(" if lo_open else "["), (")" if hi_open else "]")
        raise QlabError(f"{name} must be a finite number in {lb}{lo:g}, {hi:g}{rb}, got {value!r}")
    return v


def _count(name: str, value, minimum: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < minimum:
        raise QlabError(f"{name} must be an integer >= {minimum}, got {value!r}")
    return int(value)


class QAgent:
    """Tabular Q-learning driven one step at a time (Watkins' update, [Hara] eq. (1)).

    Args:
        n_states: number of states S (>= 1).
        n_actions: number of actions A (>= 1).
        alpha: learning rate, in (0, 1].
        gamma: discount rate, in [0, 1).
        policy: "boltzmann" (temperature ``tau``) or "egreedy" (``epsilon``).
        tau: Boltzmann temperature, in reward units, > 0.
        epsilon: e-greedy exploration probability, in [0, 1].
        q_init: initial value of every Q entry, in reward units.
        rng: the random stream of every choice (see :mod:`qlab.seeding`).

    Attributes:
        q: (S, A) float64 normal Q table (QN).
        trial: trials ended so far (k, 0-based index of the running trial).
    """

    learner = "q"

    def __init__(
        self,
        n_states: int,
        n_actions: int,
        *,
        alpha: float,
        gamma: float,
        policy: str = "boltzmann",
        tau: float = 1.0,
        epsilon: float = 0.1,
        q_init: float = 0.0,
        rng: np.random.Generator,
    ):
        self.n_states = _count("n_states", n_states, 1)
        self.n_actions = _count("n_actions", n_actions, 1)
        self.alpha = _number("alpha", alpha, 0.0, 1.0, lo_open=True, hi_open=False)
        self.gamma = _number("gamma", gamma, 0.0, 1.0, lo_open=False, hi_open=True)
        if policy not in AGENT_POLICIES:
            raise QlabError(f"unknown policy {policy!r}; choose one of {', '.join(AGENT_POLICIES)}")
        self.policy = policy
        self.tau = _number("tau", tau, 0.0, math.inf, lo_open=True, hi_open=True)
        self.epsilon = _number("epsilon", epsilon, 0.0, 1.0, lo_open=False, hi_open=False)
        self.q_init = _number("q_init", q_init, -math.inf, math.inf, lo_open=True, hi_open=True)
        if rng is None or not hasattr(rng, "random"):
            raise QlabError("rng must be a numpy.random.Generator (see qlab.seeding.make_rng)")
        self.rng = rng
        self.q = np.full((self.n_states, self.n_actions), self.q_init, dtype=np.float64)
        self.trial = 0

    # ------------------------------------------------------------------ choices
    def _state(self, s) -> int:
        if isinstance(s, bool) or not isinstance(s, int | np.integer) or not 0 <= s < self.n_states:
            raise QlabError(f"state must be an integer in [0, {self.n_states}), got {s!r}")
        return int(s)

    def greedy(self, s) -> int:
        """The action of largest QN in state ``s`` (ties: lowest id)."""
        return int(np.argmax(self.q[self._state(s)]))

    def weights(self, s) -> np.ndarray:
        """(A,) unnormalised Boltzmann weights exp((QT - max QN) / tau) of state ``s``."""
        s = self._state(s)
        row = self.q[s]
        m = float(row.max())
        return np.array([math.exp((float(row[b]) - m) / self.tau) for b in range(self.n_actions)])

    def probabilities(self, s) -> np.ndarray:
        """(A,) Boltzmann selection probabilities of state ``s`` (eq. (1) of [Park 2004])."""
        w = self.weights(s)
        return w / w.sum()

    def act(self, s) -> int:
        """Choose an action in state ``s`` by the behaviour policy (draws from ``rng``)."""
        s = self._state(s)
        if self.policy == "egreedy":
            if float(self.rng.random()) < self.epsilon:
                return int(self.rng.integers(self.n_actions))
            return self.greedy(s)
        w = self.weights(s)
        total = 0.0
        cum = []
        for x in w:  # cumulated in action order, as the compiled loop does
            total += float(x)
            cum.append(total)
        u = float(self.rng.random()) * total
        for b, c in enumerate(cum):
            if u < c:
                return b
        return self.n_actions - 1

    # ------------------------------------------------------------------ learning
    def update(self, s, a, r, s2, done: bool) -> float:
        """Watkins' update of QN(s, a) from reward ``r`` and next state ``s2``.

        Args:
            s: state the action was taken in.
            a: action taken.
            r: reward received, in reward units (finite).
            s2: next state (ignored when ``done``).
            done: the step ended the trial (failure or terminal state): no bootstrap.

        Returns:
            |delta QN(s, a)|, the size of the change.
        """
        s = self._state(s)
        if isinstance(a, bool) or not isinstance(a, int | np.integer) or not 0 <= a < self.n_actions:
            raise QlabError(f"action must be an integer in [0, {self.n_actions}), got {a!r}")
        r = float(r)
        if not math.isfinite(r):
            raise QlabError(f"reward must be finite, got {r!r}")
        if done:
            target = r
        else:
            target = r + self.gamma * float(self.q[self._state(s2)].max())
        old = float(self.q[s, a])
        new = old + self.alpha * (target - old)
        self.q[s, a] = new
        self._observe(s, int(a))
        return abs(new - old)

    def _observe(self, s: int, a: int) -> None:
        """Hook: a step (s, a) was taken (two-mode keeps the failure trace)."""

    def end_trial(self, failed: bool) -> None:
        """End the running trial (``failed``: it ended by a failure). Q-learning only counts it."""
        self.trial += 1

    def q_total(self) -> np.ndarray:
        """(S, A) the table that selects actions: QN for Q-learning."""
        return self.q.copy()


class TwoModeAgent(QAgent):
    """Two-mode Q-learning ([Park 2004] section 2) driven one step at a time.

    Selection is Boltzmann over QT = QN + QF, QF = tau ln(1 - pF), whatever ``policy`` says
    (eq. (1)); QN learns by Watkins' update. Extra args (besides :class:`QAgent`'s):

    Args:
        c: the constant c of the failure ramp's step length l(c) (>= 1).
        step_length: how l(c) is read. [Park 2004] eq. (4) calls l(c) "the step length of the
            state-action trace counted from the fail state", with "c the constant value" (c = 4):
            ``"c"`` reads l(c) = c (the failing step and the c steps before it are recorded;
            qlab's), ``"m/c"`` reads it as the trace's length m over c (the last round(m / c)
            steps and the failing one; a longer trial spreads the blame further back).
        p_min: minimum failure probability pNmin, in [0, 1).
        eta: decay of the maximum failure probability per trial, in (0, 1].
        p_cap: the cap 1 - epsilon of the failure probability, in (p_min, 1).

    Attributes:
        kf: (S, A) int64 first trial after the failure that recorded the entry (-1: never).
        wf: (S, A) float64 ramp position (j - (m - c)) / c of the recorded entry, in [0, 1].
    """

    learner = "two-mode"

    def __init__(
        self,
        n_states: int,
        n_actions: int,
        *,
        alpha: float,
        gamma: float,
        policy: str = "boltzmann",
        tau: float = 1.0,
        epsilon: float = 0.1,
        q_init: float = 0.0,
        rng: np.random.Generator,
        c: int = PARK_GRID["c"],
        p_min: float = PARK_GRID["p_min"],
        eta: float = PARK_GRID["eta"],
        p_cap: float = PARK_GRID["p_cap"],
        step_length: str = "c",
    ):
        if policy != "boltzmann":
            raise QlabError(
                "two-mode Q-learning selects actions by Boltzmann over QN + QF ([Park 2004] eq. (1)); "
                f"use policy 'boltzmann', not {policy!r}"
            )
        super().__init__(
            n_states,
            n_actions,
            alpha=alpha,
            gamma=gamma,
            policy=policy,
            tau=tau,
            epsilon=epsilon,
            q_init=q_init,
            rng=rng,
        )
        self.c = _count("c", c, 1)
        if step_length not in STEP_LENGTHS:
            raise QlabError(f"step_length must be one of {', '.join(STEP_LENGTHS)}, got {step_length!r}")
        self.step_length = step_length
        self.p_min = _number("p_min", p_min, 0.0, 1.0, lo_open=False, hi_open=True)
        self.eta = _number("eta", eta, 0.0, 1.0, lo_open=True, hi_open=False)
        self.p_cap = _number("p_cap", p_cap, 0.0, 1.0, lo_open=True, hi_open=True)
        if self.p_cap <= self.p_min:
            raise QlabError(f"p_cap ({self.p_cap}) must exceed p_min ({self.p_min})")
        self.kf = np.full((self.n_states, self.n_actions), -1, dtype=np.int64)
        self.wf = np.zeros((self.n_states, self.n_actions), dtype=np.float64)
        self._trace: list[tuple[int, int]] = []

    def failure_probability(self, s, a) -> float:
        """pF(s, a) at the running trial (0 if the entry was never on a failure trace)."""
        s = self._state(s)
        kf = int(self.kf[s, a])
        if kf < 0:
            return 0.0
        pmax = self.eta ** (self.trial - kf)
        if pmax > self.p_cap:
            pmax = self.p_cap
        return self.p_min + (pmax - self.p_min) * float(self.wf[s, a])

    def weights(self, s) -> np.ndarray:
        """(A,) exp((QN - max QN) / tau) * (1 - pF): exp(QF / tau) = 1 - pF by eq. (2)."""
        w = super().weights(s)
        for b in range(self.n_actions):
            if self.kf[s, b] >= 0:
                w[b] = float(w[b]) * (1.0 - self.failure_probability(s, b))
        return w

    def act(self, s) -> int:
        """Boltzmann choice over QT in state ``s`` (draws one ``rng.random()``)."""
        return super().act(s)

    def _observe(self, s: int, a: int) -> None:
        self._trace.append((s, a))
        if self.step_length == "c" and len(self._trace) > self.c + 1:
            del self._trace[0]  # l(c) = c: only the last c + 1 are ever recorded

    def end_trial(self, failed: bool) -> None:
        """End the trial; on a failure record its last l(c) + 1 state-actions (eq. (4)-(5))."""
        if failed and self._trace:
            length = self.c if self.step_length == "c" else max(1, round(len(self._trace) / self.c))
            trace = self._trace[-(length + 1) :]
            n = len(trace)
            for i in range(n - 1, -1, -1):  # far to near: the nearest occurrence wins
                s, a = trace[n - 1 - i]
                self.kf[s, a] = self.trial + 1
                self.wf[s, a] = (length - i) / length
        self._trace = []
        self.trial += 1

    def q_failure(self) -> np.ndarray:
        """(S, A) failure Q values QF = tau ln(1 - pF) at the running trial (eq. (2))."""
        qf = np.zeros_like(self.q)
        for s, a in zip(*np.nonzero(self.kf >= 0), strict=True):
            qf[s, a] = self.tau * math.log1p(-self.failure_probability(int(s), int(a)))
        return qf

    def q_total(self) -> np.ndarray:
        """(S, A) QT = QN + QF at the running trial."""
        return self.q + self.q_failure()


STEP_LENGTHS = ("c", "m/c")  # the readings of [Park 2004]'s l(c) (TwoModeAgent's step_length)
AGENTS = {"q": QAgent, "two-mode": TwoModeAgent}


def make_agent(learner: str, n_states: int, n_actions: int, **kwargs) -> QAgent:
    """The agent of ``learner`` ("q" or "two-mode"); two-mode-only arguments are dropped for "q".

    Args:
        learner: "q" or "two-mode".
        n_states: number of states.
        n_actions: number of actions.
        **kwargs: constructor arguments of :class:`QAgent` / :class:`TwoModeAgent`.
    """
    if learner not in AGENTS:
        raise QlabError(f"unknown learner {learner!r}; choose one of {', '.join(AGENTS)}")
    if learner == "q":
        for key in ("c", "p_min", "eta", "p_cap", "step_length"):
            kwargs.pop(key, None)
    return AGENTS[learner](n_states, n_actions, **kwargs)
