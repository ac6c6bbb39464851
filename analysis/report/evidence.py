"""Evidence for the reward-database claims: mean tables, their null draws and bootstrap resamples.

Rules about the caterpillar and the starfish are judged on :class:`Tables` (the mean travel of
every transition, and the repeats it came from). Three ways to draw evidence:

- :func:`permuted`: the null model "the rewards carry no structure": one random permutation of
  the S x S transitions applied to every measure at once (a transition keeps its dx, dy and dyaw
  together), so the scale and the distribution of travels are the database's own;
- :func:`bootstrap`: whole repeats (each one a random Euler tour over every transition) drawn
  with replacement and averaged again: how sure the repeats make us;
- :func:`exchangeable`: the null model for terrain claims, "the slope changes nothing": the
  terrains' repeats pooled and dealt out again without replacement (a permutation test).

Learning and cycles on tables use the library's own learner and exact references, so the report
and ``qlab learn`` cannot disagree.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np
from qlab.offline.exact import max_mean_cycle
from qlab.offline.mdp import TabularMDP
from qlab.robots import LearningDefaults
from qlab.units import home_posture

MEASURES = ("dx", "dy", "dyaw")


@dataclass(frozen=True, eq=False)
class Tables:
    """Mean travel of every transition of one database, and the repeats behind it.

    Attributes:
        name: e.g. "caterpillar-flat".
        robot: robot name.
        home: start posture (straight / level).
        mean: measure -> (S, S) mean over repeats (mm, mm, deg).
        samples: measure -> (R, S, S) repeats (NaN where not executed), or None.
        learning: the robot's learning defaults (alpha, gamma, steps, runs), from the database.
        numerical_error_pct: the database's stored numerics check, its worst top-ten cycle change
            (%): how far a cycle's speed may move by the simulation's step size alone (0 if unchecked).
    """

    name: str
    robot: str
    home: int
    mean: dict
    samples: dict | None
    learning: dict = field(default_factory=lambda: LearningDefaults().as_dict())
    numerical_error_pct: float = 0.0

    @property
    def n_states(self) -> int:
        """Number of postures."""
        return self.mean["dx"].shape[0]


def case_table(dx: np.ndarray, robot: str = "caterpillar", home: int = 12) -> Tables:
    """A hand-made table of mean dx (dy and dyaw zero): the evidence of a rule's test cases."""
    dx = np.asarray(dx, dtype=np.float64)
    return Tables("case", robot, home, {"dx": dx, "dy": np.zeros_like(dx), "dyaw": np.zeros_like(dx)}, None)


def tables_of(db) -> Tables:
    """The :class:`Tables` of a loaded reward database."""
    postures = np.asarray(db.postures, dtype=np.float64)
    home = home_posture(postures)
    mean = {m: np.asarray(db.mean[m], dtype=np.float64) for m in MEASURES}
    samples = {m: np.asarray(db.samples[m], dtype=np.float64) for m in MEASURES}
    check = db.numerics
    err = float(check.cycle_error_pct) if check is not None and math.isfinite(check.cycle_error_pct) else 0.0
    return Tables(f"{db.robot}-{db.terrain}", str(db.robot), home, mean, samples, db.learning.as_dict(), err)


def permuted(t: Tables, rng: np.random.Generator) -> Tables:
    """Null draw: the transitions' records shuffled among transitions (one permutation)."""
    n = t.n_states
    perm = rng.permutation(n * n)
    mean = {m: a.reshape(-1)[perm].reshape(n, n) for m, a in t.mean.items()}
    return Tables(t.name + ":permuted", t.robot, t.home, mean, None, t.learning, t.numerical_error_pct)


def bootstrap(t: Tables, rng: np.random.Generator) -> Tables:
    """Bootstrap draw: whole repeats resampled with replacement, then averaged again."""
    r = t.samples["dx"].shape[0]
    pick = rng.integers(0, r, size=r)
    with np.errstate(invalid="ignore"):
        mean = {m: np.nanmean(a[pick], axis=0) for m, a in t.samples.items()}
    for m in mean:  # a transition that only failed in the drawn repeats keeps its full mean
        bad = ~np.isfinite(mean[m])
        mean[m][bad] = t.mean[m][bad]
    picked = {m: a[pick] for m, a in t.samples.items()}
    return Tables(t.name + ":bootstrap", t.robot, t.home, mean, picked, t.learning, t.numerical_error_pct)


def halves(t: Tables) -> tuple[Tables, Tables]:
    """The table of the even repeats and the table of the odd ones: learn on one, judge on the other.

    Judging a form on the table it was chosen on favours it (the winner's curse: a form picked as
    best on noisy means looks best there by construction); independent halves remove that.
    """
    out = []
    for part in (slice(0, None, 2), slice(1, None, 2)):
        with np.errstate(invalid="ignore"):
            mean = {m: np.nanmean(a[part], axis=0) for m, a in t.samples.items()}
        for m in mean:
            bad = ~np.isfinite(mean[m])
            mean[m][bad] = t.mean[m][bad]
        parts = {m: a[part] for m, a in t.samples.items()}
        out.append(Tables(t.name, t.robot, t.home, mean, parts, t.learning, t.numerical_error_pct))
    return out[0], out[1]


def exchangeable(tables: dict, rng: np.random.Generator) -> dict:
    """Null draw for terrain claims, "the slope changes nothing": the terrains' repeats pooled and dealt out again.

    Every repeat of every terrain goes into one pool; each terrain gets as many repeats as it had,
    drawn without replacement, so no repeat is in two tables (a permutation test over terrain
    labels). Under the null hypothesis the terrains are exchangeable and this is exact.
    """
    names = list(tables)
    pool = {m: np.concatenate([tables[n].samples[m] for n in names]) for m in MEASURES}
    sizes = [tables[n].samples["dx"].shape[0] for n in names]
    order = rng.permutation(sum(sizes))
    out, start = {}, 0
    for n, k in zip(names, sizes, strict=True):
        idx = order[start : start + k]
        start += k
        samples = {m: pool[m][idx] for m in MEASURES}
        with np.errstate(invalid="ignore"):
            mean = {m: np.nanmean(a, axis=0) for m, a in samples.items()}
        for m in mean:
            bad = ~np.isfinite(mean[m])
            mean[m][bad] = tables[n].mean[m][bad]
        t = tables[n]
        out[n] = Tables(t.name + ":exchanged", t.robot, t.home, mean, samples, t.learning, t.numerical_error_pct)
    return out


def canon(form) -> tuple[int, ...]:
    """A cycle in a canonical rotation (smallest posture first), for comparing cycles."""
    f = tuple(int(x) for x in form)
    if not f:
        return f
    i = f.index(min(f))
    return f[i:] + f[:i]


def cycle_mean(t: Tables, form, measure: str = "dx") -> float:
    """Mean travel per step of ``form`` executed as a cycle (whole cycles, so exact)."""
    f = tuple(form)
    nxt = f[1:] + f[:1]
    return float(np.mean([t.mean[measure][p, q] for p, q in zip(f, nxt, strict=True)]))


def _mdp(t: Tables, weights: dict) -> TabularMDP:
    phys = sum(w * t.mean[m] for m, w in weights.items())
    scale = float(np.nanmax(np.abs(phys))) or 1.0
    return TabularMDP.target_posture(
        phys / scale, start=t.home, physical=phys, robot=t.robot, name=t.name, learning=t.learning
    )


def best_cycle(t: Tables, measure: str = "dx", weights: dict | None = None) -> tuple[tuple[int, ...], float]:
    """Karp's maximum mean cycle of the mean table (the best periodic motion there is)."""
    cyc = max_mean_cycle(_mdp(t, weights or {measure: 1.0}))
    return canon(cyc.states), float(cyc.mean)


@dataclass(frozen=True)
class Learned:
    """Final motion forms of independent learning runs on a table."""

    forms: tuple[tuple[int, ...], ...]
    means: tuple[float, ...]
    history: tuple[tuple[tuple[int, ...], ...], ...] = ()
    history_steps: tuple[int, ...] = ()
    numerical_error_pct: float = 0.0  # of the table learned on (:class:`Tables`)

    @property
    def consensus(self) -> tuple[int, ...]:
        """The form most runs end in (ties: the faster)."""
        best = max(set(self.forms), key=lambda f: (self.forms.count(f), self.means[self.forms.index(f)]))
        return best


def learn_forms(
    t: Tables,
    measure: str = "dx",
    *,
    runs: int = 3,
    seed: int = 0,
    steps: int | None = None,
    weights: dict | None = None,
    history_every: int = 0,
) -> Learned:
    """Learn off-line on the table with [Hara]'s parameters; the final form of every run.

    Args:
        t: the table.
        measure: the measure rewarded ("dx", "dy" or "dyaw"), unless ``weights`` mixes them.
        runs: independent runs (seeds spawned from ``seed``).
        seed: root seed.
        steps: learning steps (default: the paper's for the robot).
        weights: measure -> weight, a reward mixing measures (the weighting rule).
        history_every: also record the motion form every this many steps.
    """
    from qlab.offline.session import LearningSession

    mdp = _mdp(t, weights or {measure: 1.0})
    n_steps = int(steps or t.learning["steps"])
    session = LearningSession(mdp, steps=n_steps, runs=runs, seed=seed, eval_every=history_every or n_steps)
    res = session.run()
    forms = tuple(canon(e.final_form) for e in res.evaluations)
    means = tuple(float(e.final_mean) for e in res.evaluations)
    err = t.numerical_error_pct
    if not history_every:
        return Learned(forms, means, numerical_error_pct=err)
    hist = tuple(tuple(canon(f) for f in e.forms) for e in res.evaluations)
    return Learned(forms, means, hist, tuple(int(x) for x in res.runs[0].eval_step), err)


@lru_cache(maxsize=8)
def _rotate_map(robot: str) -> np.ndarray | None:
    from qlab.robots import load_robot

    spec = load_robot(robot)
    for sym in spec.symmetries:
        if sym.name.startswith("rotate"):
            return np.asarray(sym.state_map, dtype=np.int64)
    return None


def rotated(form, robot: str) -> tuple[int, ...] | None:
    """``form`` under the robot's 90-degree rotation of postures (None if it has none)."""
    m = _rotate_map(robot)
    return None if m is None else canon(int(m[s]) for s in form)


def _policy_iteration(r: np.ndarray, gamma: float) -> np.ndarray:
    """Greedy policy of Q* for the action-is-the-next-posture problem (exact, Howard's policy iteration).

    Q(s, a) = r[s, a] + gamma V(a): policy evaluation is one (S, S) linear solve, and a handful of
    improvements reach the optimum. Equal to :func:`qlab.offline.exact.value_iteration`'s greedy
    policy (a test checks it on the shipped databases); specialised only for speed, because the
    null and bootstrap draws solve the same problem hundreds of times.
    """
    n = r.shape[0]
    v = np.zeros(n)
    for _ in range(60):  # a warm start for the policy: value iteration sweeps are cheap here
        v = (r + gamma * v[None, :]).max(axis=1)
    pi = np.argmax(r + gamma * v[None, :], axis=1)
    eye = np.eye(n)
    for _ in range(200):
        p = np.zeros((n, n))
        p[np.arange(n), pi] = 1.0
        v = np.linalg.solve(eye - gamma * p, r[np.arange(n), pi])
        q = r + gamma * v[None, :]
        best = np.argmax(q, axis=1)
        gain = q[np.arange(n), best] - q[np.arange(n), pi]
        improve = gain > 1e-12 * (1.0 + np.abs(q).max())
        if not improve.any():
            return pi
        pi = np.where(improve, best, pi)
    return pi


def q_star_form(t: Tables, measure: str = "dx", *, weights: dict | None = None) -> tuple[tuple[int, ...], float]:
    """The greedy cycle of the exact Q* at the paper's gamma: the form learning converges to.

    Used where a claim is about the learned form of a table and learning it 400 times for the
    null and bootstrap draws would cost minutes: the same procedure (Q*'s greedy cycle) is applied
    to our table and to every draw. How often learning itself ends there is measured on the real
    databases (``qlab learn`` reports it).

    Returns:
        (cycle in canonical rotation, its mean physical reward per step).
    """
    phys = sum(w * t.mean[m] for m, w in (weights or {measure: 1.0}).items())
    scale = float(np.nanmax(np.abs(phys))) or 1.0
    pi = _policy_iteration(phys / scale, t.learning["gamma"])
    seen, s, path = {}, t.home, []
    while s not in seen:
        seen[s] = len(path)
        path.append(s)
        s = int(pi[s])
    cyc = path[seen[s] :]
    nxt = cyc[1:] + cyc[:1]
    return canon(cyc), float(np.mean([phys[p, q] for p, q in zip(cyc, nxt, strict=True)]))
