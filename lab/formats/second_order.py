"""History-aware rewards stored with a reward database (root attr ``second_order``).

Where the history check (:mod:`qlab.formats.history`) finds that a transition's travel depends on
the posture before it, the averaged table predicts a cycle the robot does not run. ``qlab build
--history`` then measures, for the cycles that could be optimal, each step in the context the
cycle gives it: the second-order reward r(previous, current, next) of every (p, c, n) triple along
the cycle (docs/history.md). This module is the record: its fields, and the lookup the
predictions use.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
from qlab.errors import QlabError

ATTR = "second_order"
RECORD_FORMAT = "qlab-second-order"
RECORD_VERSION = 1
MEASURES = ("dx", "dy", "dyaw")


@dataclasses.dataclass(frozen=True)
class SecondOrder:
    """Measured r(previous, current, next) triples of a database.

    Attributes:
        triples: (N, 3) int: previous, current and next posture of each triple.
        mean: measure -> (N,) mean over its executions (mm, mm, deg).
        std: measure -> (N,) sample standard deviation (NaN where count < 2).
        count: (N,) executions of each triple.
        cycles: the cycles that were executed to measure them (posture ids), each as a tuple.
        sessions: rig sessions each cycle ran in (the database's repeats' perturbations).
        rounds: times round each cycle per session after the first (which is discarded); 0 for the
            triples of an adaptive build's own walks.
        executions: transitions executed in PyBullet in all (the discarded first rounds included).
        candidates_rule: how the cycles were chosen, in words.
    """

    triples: np.ndarray
    mean: dict
    std: dict
    count: np.ndarray
    cycles: tuple
    sessions: int
    rounds: int
    executions: int
    candidates_rule: str = ""

    def __post_init__(self):
        t = np.asarray(self.triples, dtype=np.int64).reshape(-1, 3)
        object.__setattr__(self, "triples", t)
        object.__setattr__(self, "count", np.asarray(self.count, dtype=np.int64).reshape(-1))
        for name in ("mean", "std"):
            d = {m: np.asarray(v, dtype=np.float64).reshape(-1) for m, v in dict(getattr(self, name)).items()}
            if set(d) != set(MEASURES) or any(v.size != t.shape[0] for v in d.values()):
                raise QlabError(f"second-order {name} must give {', '.join(MEASURES)} for each of {t.shape[0]} triples")
            object.__setattr__(self, name, d)
        if self.count.size != t.shape[0]:
            raise QlabError("second-order count must have one entry per triple")
        object.__setattr__(self, "cycles", tuple(tuple(int(p) for p in c) for c in self.cycles))

    @property
    def lookup(self) -> dict[tuple[int, int, int], tuple[float, float, float]]:
        """(previous, current, next) -> mean (dx, dy, dyaw), for the triples measured at least once."""
        out = {}
        for k, (p, c, n) in enumerate(self.triples):
            if self.count[k] > 0:
                out[(int(p), int(c), int(n))] = tuple(float(self.mean[m][k]) for m in MEASURES)
        return out

    def cycle_mean(self, form, mean_table: np.ndarray, measure: str = "dx") -> tuple[float, int]:
        """(travel per step of ``form`` run round and round, steps that used a measured triple).

        Each step c -> n of the cycle, entered from the cycle's previous posture p, takes the
        triple's mean where it was measured and the table's ``mean_table[c, n]`` elsewhere.
        """
        f = [int(p) for p in form]
        k = MEASURES.index(measure)
        look = self.lookup
        total, used = 0.0, 0
        for i in range(len(f)):
            p, c, n = f[i - 1], f[i], f[(i + 1) % len(f)]
            if (p, c, n) in look:
                total += look[(p, c, n)][k]
                used += 1
            else:
                total += float(mean_table[c, n])
        return total / len(f), used

    def to_dict(self) -> dict:
        """JSON-able dict."""

        def nums(a):
            return [None if not math.isfinite(float(v)) else float(v) for v in a]

        return {
            "format": RECORD_FORMAT,
            "format_version": RECORD_VERSION,
            "triples": self.triples.tolist(),
            "mean": {m: nums(v) for m, v in self.mean.items()},
            "std": {m: nums(v) for m, v in self.std.items()},
            "count": self.count.tolist(),
            "cycles": [list(c) for c in self.cycles],
            "sessions": self.sessions,
            "rounds": self.rounds,
            "executions": self.executions,
            "candidates_rule": self.candidates_rule,
        }

    @classmethod
    def from_dict(cls, d: dict) -> SecondOrder:
        """Read a stored record (a QlabError names what is wrong)."""
        try:
            if d.get("format") != RECORD_FORMAT:
                raise ValueError("not a second-order record")
            if int(d.get("format_version", 0)) > RECORD_VERSION:
                raise ValueError(f"format version {d['format_version']} is newer than this qlab reads")

            def arr(v):
                return np.array([math.nan if x is None else x for x in v], dtype=np.float64)

            return cls(
                triples=np.asarray(d["triples"], dtype=np.int64).reshape(-1, 3),
                mean={m: arr(d["mean"][m]) for m in MEASURES},
                std={m: arr(d["std"][m]) for m in MEASURES},
                count=np.asarray(d["count"], dtype=np.int64),
                cycles=tuple(tuple(c) for c in d["cycles"]),
                sessions=int(d["sessions"]),
                rounds=int(d["rounds"]),
                executions=int(d["executions"]),
                candidates_rule=str(d.get("candidates_rule", "")),
            )
        except (KeyError, TypeError, ValueError, AttributeError) as exc:
            raise QlabError(f"the stored second-order rewards are malformed ({exc})") from None

    def summary_line(self) -> str:
        """One line for ``qlab show``."""
        if self.rounds == 0:  # an adaptive build's own walks
            return (
                f"{self.triples.shape[0]} (previous, current, next) triples executed at least twice in the "
                f"adaptive build's walks (of its {self.executions} executions)"
            )
        return (
            f"{self.triples.shape[0]} (previous, current, next) triples measured on {len(self.cycles)} candidate "
            f"cycles x {self.sessions} sessions x {self.rounds} rounds ({self.executions} executions)"
        )

    def __eq__(self, other) -> bool:
        return isinstance(other, SecondOrder) and self.to_dict() == other.to_dict()

    __hash__ = None
