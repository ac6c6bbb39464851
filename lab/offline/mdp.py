"""Tabular MDPs as plain arrays: the model the off-line simulator learns on ([Hara], 3.3).

A :class:`TabularMDP` is deterministic: taking action ``a`` in state ``s`` leads to
``next_state[s, a]`` with reward ``reward[s, a]``. It is built from a reward database
(:meth:`TabularMDP.from_database`: the action is the target posture, so ``T[s, a] = a``) or
from the grid world of [Park 2004] (:mod:`qlab.offline.gridworld`).

Step semantics shared by the learners, the exact references and the environments:

- A step ends the trial ("done") when it is a failure (``failure[s, a]``) or enters a terminal
  state (``terminal[next_state[s, a]]``). A done step is not bootstrapped (its target is the
  reward alone) and the next trial starts at the next start state (``start_states`` rotate).
- Only ``valid`` actions may be taken (edge cells of the grid world have 3 of 4 actions).
  Invalid entries hold ``next_state = s`` and zero rewards so that every array stays finite.
- ``physical`` is the reward in physical units (e.g. mean dx in mm), used only for evaluation.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from qlab.errors import QlabError

__all__ = ["TabularMDP", "MDPArrays", "DEFAULT_REWARD"]

DEFAULT_REWARD = "rx"


def _frozen(arr: np.ndarray) -> np.ndarray:
    arr = np.array(arr, copy=True, order="C")  # one memory layout for every kernel
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True, eq=False)
class MDPArrays:
    """A :class:`TabularMDP` as the transition and reward arrays other MDP libraries take.

    Attributes:
        P: transition probabilities, (S', A, S') float64 ndarray, or a ``scipy.sparse`` CSR
            matrix of shape (S' * A, S') whose row ``s * A + a`` is the distribution of the next
            state (``sparse=True``). Every row sums to 1.
        R: (S', A) float64 expected reward of each state-action.
        valid: (S', A) bool, the action exists in the original MDP.
        absorbing: index of the added absorbing state that done steps lead to, or None.
        invalid_reward: the reward given to invalid actions (self-loops).
    """

    P: object
    R: np.ndarray
    valid: np.ndarray
    absorbing: int | None
    invalid_reward: float

    @property
    def n_states(self) -> int:
        """Number of states S' (the MDP's states plus the absorbing one, if added)."""
        return int(self.R.shape[0])

    def by_action(self):
        """P in the action-major form (A, S', S') of pymdptoolbox and MDPtoolbox.

        Returns:
            An (A, S', S') ndarray (dense P), or a list of A sparse (S', S') CSR matrices.
        """
        n, n_a = self.R.shape
        if isinstance(self.P, np.ndarray):
            return np.ascontiguousarray(self.P.transpose(1, 0, 2))
        rows = np.arange(n) * n_a
        return [self.P[rows + a].tocsr() for a in range(n_a)]


@dataclass(frozen=True, eq=False)
class TabularMDP:
    """A deterministic tabular MDP held as plain arrays (S states, A actions).

    Attributes:
        next_state: (S, A) int64, the state reached by action a in state s.
        reward: (S, A) float64, the learning reward (normalised, dimensionless for databases).
        failure: (S, A) bool, the step is a failure (ends the trial; two-mode learning records
            the trace that led to it, [Park 2004] section 2).
        terminal: (S,) bool, entering this state ends the trial (grid world success / fail).
        start_states: (K,) int64, trial i starts at ``start_states[i % K]``.
        valid: (S, A) bool, the action exists in this state.
        physical: (S, A) float64, the reward in physical units (``unit``) for evaluation.
        unit: physical unit of ``physical`` ("mm", "deg", or "" for the grid world).
        name: a label, e.g. "caterpillar-flat:rx".
        robot: robot name for robot databases ("" otherwise).
        learning: the robot's learning defaults (alpha, gamma, steps, runs) from its description,
            as a robot database stores it (empty: qlab's generic defaults).
        reward_name: the database reward used ("" otherwise).
        scale: physical units that a reward of 1.0 stands for (1.0 if not from a database).
    """

    next_state: np.ndarray
    reward: np.ndarray
    failure: np.ndarray
    terminal: np.ndarray
    start_states: np.ndarray
    valid: np.ndarray
    physical: np.ndarray
    unit: str = ""
    name: str = ""
    robot: str = ""
    reward_name: str = ""
    scale: float = 1.0
    learning: dict = field(default_factory=dict)
    posture_of: np.ndarray | None = None  # (S,) the posture a state stands for, where states are not postures

    def __post_init__(self):
        set_ = object.__setattr__
        try:
            ns = np.asarray(self.next_state)
            if ns.ndim != 2 or ns.shape[0] < 1 or ns.shape[1] < 1:
                raise QlabError(f"next_state must be a non-empty (S, A) array, got {ns.shape}")
            if not np.issubdtype(ns.dtype, np.integer):
                raise QlabError(f"next_state must hold integers, got dtype {ns.dtype}")
            n_s, n_a = ns.shape
            set_(self, "next_state", _frozen(ns.astype(np.int64)))
            for name in ("reward", "physical"):
                arr = np.asarray(getattr(self, name), dtype=np.float64)
                if arr.shape != (n_s, n_a):
                    raise QlabError(f"{name} must have shape {(n_s, n_a)}, got {arr.shape}")
                set_(self, name, _frozen(arr))
            for name in ("failure", "valid"):
                arr = np.asarray(getattr(self, name))
                if arr.shape != (n_s, n_a) or arr.dtype != np.bool_:
                    raise QlabError(f"{name} must be a bool array of shape {(n_s, n_a)}, got {arr.dtype} {arr.shape}")
                set_(self, name, _frozen(arr))
            term = np.asarray(self.terminal)
            if term.shape != (n_s,) or term.dtype != np.bool_:
                raise QlabError(f"terminal must be a bool array of shape {(n_s,)}")
            set_(self, "terminal", _frozen(term))
            starts = np.atleast_1d(np.asarray(self.start_states))
            if starts.ndim != 1 or starts.size < 1 or not np.issubdtype(starts.dtype, np.integer):
                raise QlabError("start_states must be a non-empty 1-D integer array")
            set_(self, "start_states", _frozen(starts.astype(np.int64)))
        except (TypeError, ValueError) as exc:
            raise QlabError(f"invalid MDP arrays: {exc}") from None

        if ((self.next_state < 0) | (self.next_state >= n_s)).any():
            raise QlabError(f"next_state entries must lie in [0, {n_s})")
        v = self.valid
        if not np.isfinite(self.reward[v]).all():
            raise QlabError("reward must be finite on every valid action")
        if not np.isfinite(self.physical[v]).all():
            raise QlabError("physical must be finite on every valid action")
        if (self.failure & ~v).any():
            raise QlabError("failure is set on an invalid action")
        live = ~self.terminal
        no_action = live & ~v.any(axis=1)
        if no_action.any():
            raise QlabError(f"non-terminal state(s) {np.flatnonzero(no_action)[:10].tolist()} have no valid action")
        if ((self.start_states < 0) | (self.start_states >= n_s)).any():
            raise QlabError(f"start_states must lie in [0, {n_s})")
        if self.terminal[self.start_states].any():
            raise QlabError("a start state is terminal")
        if not (isinstance(self.scale, int | float | np.floating) and np.isfinite(self.scale)):
            raise QlabError(f"scale must be a finite number, got {self.scale!r}")
        if self.scale <= 0:
            raise QlabError(f"scale must be positive, got {self.scale!r}")
        set_(self, "scale", float(self.scale))
        for name in ("unit", "name", "robot", "reward_name"):
            if not isinstance(getattr(self, name), str):
                raise QlabError(f"{name} must be a string")

    @property
    def n_states(self) -> int:
        """Number of states S."""
        return int(self.next_state.shape[0])

    @property
    def n_actions(self) -> int:
        """Number of actions A (the table width; some may be invalid in some states)."""
        return int(self.next_state.shape[1])

    @property
    def done(self) -> np.ndarray:
        """(S, A) bool: the step ends the trial (failure or entering a terminal state)."""
        return self.valid & (self.failure | self.terminal[self.next_state])

    @property
    def episodic(self) -> bool:
        """Whether any step can end a trial (False for a robot database without failures)."""
        return bool(self.done.any())

    @property
    def start(self) -> int:
        """The first start state: where evaluation walks begin."""
        return int(self.start_states[0])

    def reset_next(self) -> np.ndarray:
        """(S, A) int64: the state after each step when done steps restart at :attr:`start`.

        This is the functional graph greedy walks follow during evaluation.
        """
        return np.where(self.done, self.start, self.next_state)

    def to_arrays(self, *, sparse: bool = False, invalid_reward: float | None = None) -> MDPArrays:
        """The MDP as a transition array P and a reward array R, for other libraries' solvers.

        The semantics are this module's: a done step (failure, or entering a terminal state)
        is not bootstrapped, so it leads to an absorbing zero-reward state; terminal states are
        absorbing with reward 0 (their value is 0). If any done step exists, one absorbing
        state is appended as id S (a terminal state could not stand in for it, because a
        failure step of a robot database leads to an ordinary posture). An invalid action is a
        self-loop with ``invalid_reward``, far below any valid reward so that no optimal policy
        takes it. With these conventions Q*(s, a) of the arrays equals
        :func:`qlab.offline.exact.value_iteration` on every valid action of every non-terminal
        state.

        Args:
            sparse: return P as a ``scipy.sparse`` CSR matrix (S' * A, S') instead of a dense
                (S', A, S') array (needs scipy; the starfish's dense P is 4.3 MB, its sparse one
                0.1 MB).
            invalid_reward: reward of invalid actions (default: the lowest valid reward minus
                10^6 times (1 + the reward range)).

        Returns:
            An :class:`MDPArrays`.
        """
        n, n_a = self.n_states, self.n_actions
        done = self.done
        absorbing = n if done.any() else None
        n_out = n + (absorbing is not None)
        live = self.valid & ~self.terminal[:, None]
        if invalid_reward is None:
            r_valid = self.reward[live] if live.any() else np.zeros(1)
            invalid_reward = float(r_valid.min() - 1e6 * (1.0 + np.ptp(r_valid)))
        if not np.isfinite(invalid_reward):
            raise QlabError(f"invalid_reward must be finite, got {invalid_reward!r}")
        nxt = np.tile(np.arange(n_out, dtype=np.int64)[:, None], (1, n_a))  # self-loops
        nxt[:n] = np.where(live, self.next_state, np.arange(n)[:, None])
        if absorbing is not None:
            nxt[:n][live & done] = absorbing
        r = np.zeros((n_out, n_a))
        r[:n] = np.where(live, self.reward, 0.0)
        r[:n][~self.valid & ~self.terminal[:, None]] = invalid_reward
        valid = np.zeros((n_out, n_a), dtype=bool)
        valid[:n] = self.valid
        if sparse:
            try:
                from scipy import sparse as sp
            except ImportError:  # pragma: no cover - scipy comes with the test extra
                raise QlabError("sparse=True needs scipy (pip install scipy)") from None
            p = sp.csr_matrix(
                (np.ones(n_out * n_a), (np.arange(n_out * n_a), nxt.ravel())),
                shape=(n_out * n_a, n_out),
            )
        else:
            p = np.zeros((n_out, n_a, n_out))
            p[np.arange(n_out)[:, None], np.arange(n_a)[None, :], nxt] = 1.0
        return MDPArrays(P=p, R=r, valid=valid, absorbing=absorbing, invalid_reward=float(invalid_reward))

    @classmethod
    def from_database(
        cls,
        db,
        reward: str = DEFAULT_REWARD,
        *,
        start: int | None = None,
        failure_threshold: float | None = None,
    ) -> TabularMDP:
        """Build the MDP of a reward database ([Hara], 3.3 and Fig. 4).

        The action is the target posture, so ``T[s, a] = a`` and every action is valid; the
        reward is ``db.reward[reward][s, a]``; ``physical`` is the mean measure the reward
        normalises (``db.mean["dx"]`` for "rx", in mm), or ``reward * scale`` for an extra
        reward such as the weighting rule's "combined". The robot never terminates.

        Args:
            db: a :class:`qlab.formats.reward_db.RewardDatabase`.
            reward: reward name: "rx", "ry", "ryaw" or any extra reward of the database.
            start: start posture id; default the posture closest to all joints at 0 degrees
                (the straight caterpillar, id 12; the level starfish, id 40).
            failure_threshold: if given, a transition whose fraction of failed repeats is at
                least this (0 < f <= 1) is a failure step (the robot is reset to the start
                posture). Default: no failures, as with the paper's robots.

        Raises:
            QlabError: unknown reward name (the message lists the available ones), a
                transition without a finite reward (incomplete database), a bad start.
        """
        available = sorted(db.reward)
        if reward not in db.reward:
            raise QlabError(f"unknown reward {reward!r}; this database has: {', '.join(available)}")
        r = np.asarray(db.reward[reward], dtype=np.float64)
        n = r.shape[0]
        if r.shape != (n, n) or np.asarray(db.postures).shape[0] != n:
            raise QlabError(f"reward {reward!r} has shape {r.shape}, expected ({n}, {n})")
        failure = np.zeros((n, n), dtype=bool)
        failed = np.asarray(db.samples.get("failed", np.zeros((1, n, n), bool)), dtype=bool)
        if failure_threshold is not None:
            f = float(failure_threshold)
            if not (np.isfinite(f) and 0.0 < f <= 1.0):
                raise QlabError(f"failure_threshold must lie in (0, 1], got {failure_threshold!r}")
            failure = failed.mean(axis=0) >= f
        undefined = ~np.isfinite(r) & ~failure
        if undefined.any():
            every = undefined & failed.all(axis=0)
            never = int(undefined.sum() - every.sum())
            parts = []
            if every.any():
                parts.append(
                    f"{int(every.sum())} failed in every repeat (learn with a failure threshold, e.g. "
                    "--failure-threshold 0.5, to make them failure steps, or rebuild with more repeats)"
                )
            if never:
                parts.append(f"{never} never measured (finish building the database)")
            raise QlabError(
                f"reward {reward!r} is undefined for {int(undefined.sum())} transition(s): {'; '.join(parts)}"
            )
        r = np.where(np.isfinite(r), r, 0.0)  # a failure step's reward: it only sends the robot back to the start
        from qlab.formats.reward_db import REWARDS  # no PyBullet: the format module is h5py only

        scale = float(db.scale[reward])
        if reward in REWARDS:
            physical = np.asarray(db.mean[REWARDS[reward]], dtype=np.float64)
        else:
            physical = r * scale
        unit = str(db.reward_unit.get(reward, ""))
        if start is None:
            postures = np.asarray(db.postures, dtype=np.float64)
            start = int(np.argmin(np.abs(postures).sum(axis=1)))
        if isinstance(start, bool) or not isinstance(start, int | np.integer):
            raise QlabError(f"start posture must be an integer id, got {start!r}")
        if not 0 <= start < n:
            raise QlabError(f"start posture {start} is not a posture id in [0, {n})")
        physical = np.where(np.isfinite(physical), physical, 0.0)
        return cls.target_posture(
            r,
            start=start,
            failure=failure,
            physical=physical,
            unit=unit,
            name=f"{db.robot}-{db.terrain}:{reward}",
            robot=str(db.robot),
            learning=db.learning.as_dict(),
            reward_name=reward,
            scale=scale,
        )

    @classmethod
    def second_order(cls, db, reward: str = DEFAULT_REWARD, *, start: int | None = None) -> TabularMDP:
        """The history-aware MDP of a database: a state is (previous posture, current posture).

        State ``p * S + c`` stands for posture ``c`` entered from ``p``; action ``n`` moves to
        ``c * S + n``. Its reward is the measured second-order reward r(p, c, n) where the database
        holds that triple (``db.second_order``, normalised by the reward's scale), else the
        averaged table's r(c, n), so without measured triples it is the first-order problem with
        S times the states. The trial starts in (start, start). ``posture_of`` maps the states to
        postures, so motion forms and optima come out as posture cycles.

        Raises:
            QlabError: as :meth:`from_database`, or a reward that is not a measure (rx, ry, ryaw).
        """
        from qlab.formats.reward_db import REWARDS

        base = cls.from_database(db, reward, start=start)
        if reward not in REWARDS:
            raise QlabError(f"the history-aware MDP needs a measured reward ({', '.join(REWARDS)}), not {reward!r}")
        s = base.n_states
        cur = np.tile(np.arange(s), s)
        nxt = cur[:, None] * s + np.arange(s)[None, :]
        r = np.array(base.reward[cur])
        phys = np.array(base.physical[cur])
        so = getattr(db, "second_order", None)
        if so is not None:
            measure = REWARDS[reward]
            for k, (p, c, n) in enumerate(so.triples):
                if so.count[k] > 0 and np.isfinite(so.mean[measure][k]):
                    phys[p * s + c, n] = so.mean[measure][k]
                    r[p * s + c, n] = so.mean[measure][k] / base.scale
        return cls(
            next_state=nxt,
            reward=r,
            failure=np.array(base.failure[cur]),
            terminal=np.zeros(s * s, dtype=bool),
            start_states=np.array([base.start * s + base.start]),
            valid=np.ones((s * s, s), dtype=bool),
            physical=phys,
            unit=base.unit,
            name=base.name + " (history-aware)",
            robot=base.robot,
            reward_name=base.reward_name,
            scale=base.scale,
            learning=base.learning,
            posture_of=cur,
        )

    @classmethod
    def target_posture(cls, reward, *, start: int, failure=None, physical=None, **meta) -> TabularMDP:
        """The robot problem from an (S, S) reward matrix: action = target posture, T[s, a] = a.

        Every action is valid, nothing terminates, one start posture; ``failure`` defaults to
        none and ``physical`` to the reward itself. ``meta`` are the remaining fields (unit,
        name, robot, reward_name, scale).
        """
        r = np.asarray(reward, dtype=np.float64)
        n = r.shape[0]
        return cls(
            next_state=np.broadcast_to(np.arange(n, dtype=np.int64), (n, n)),
            reward=r,
            failure=np.zeros((n, n), dtype=bool) if failure is None else failure,
            terminal=np.zeros(n, dtype=bool),
            start_states=np.array([start], dtype=np.int64),
            valid=np.ones((n, n), dtype=bool),
            physical=r if physical is None else physical,
            **meta,
        )
