"""Learning the lamp's behaviours: one loop for the scene and the database, convergence, the sweep.

[Lamp robot] 3-1: Q-learning with alpha 0.5, gamma 0.5 and epsilon 0.1 (e-greedy); a learning
scenario is repeated; after every scenario the accumulated Q table (the sum of the behaviour's
1000 x 6 Q entries) is recorded (Fig. 7), the reward is followed every 10 scenarios (Fig. 8),
and the perturbation of the accumulated Q table between scenarios (Fig. 9) judges convergence:
converged when it stays under a threshold 20 times in a row. The criterion is the one the
off-line learners use (:func:`qlab.offline.evaluation.convergence_step`). The lamp's evaluation
point is the scenario (every scenario has the same 40 ticks), and its perturbation is the change
per Q entry, so the threshold (:data:`THRESHOLD`, qlab's: the paper gives none) reads the same for
any table size; the off-line learners divide by the updates between their points instead.

The agent is :class:`qlab.offline.agents.QAgent`; the loop drives it tick by tick on a backend
(:mod:`.backends`), the same loop on-line (PyBullet) and off-line (the lamp's database).
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from qlab.errors import QlabError
from qlab.offline.agents import QAgent
from qlab.offline.evaluation import CONVERGENCE_WINDOW, convergence_step
from qlab.paper import LAMP_PARAMS
from qlab.seeding import make_rng, spawn
from qlab.tasks.lamp.rewards import LEARNED, QLAB_READING, Reading, goal_posture, reward
from qlab.tasks.lamp.scenarios import draw_start, learning_timeline
from qlab.tasks.lamp.spaces import N_ACTIONS, N_STATES, distance_bin, encode

__all__ = [
    "THRESHOLD",
    "LearningResult",
    "learn",
    "perturbation",
    "converged_at",
    "greedy_episode",
    "goal_rate",
    "sweep",
    "check_alpha",
    "GOAL_STARTS",
    "compare_policies",
    "save_q_tables",
    "load_q_tables",
]

GOAL_STARTS = tuple((i, j) for i in range(0, 10, 2) for j in range(0, 10, 2))  # 25 starts over the posture grid
THRESHOLD = 1e-3  # reward units per Q entry between scenarios (qlab's; docs/lamp.md shows the curves)
GOAL_LEVEL = 0.8  # the goal-reaching criterion: the greedy policy ends at the goal from this fraction of GOAL_STARTS
GOAL_EVERY = 20  # ... checked every this many learning scenarios
DEFAULTS = {k: float(LAMP_PARAMS[k]) for k in ("alpha", "gamma", "epsilon")}


def check_alpha(alpha) -> float:
    """A learning rate in (0, 1] ([Lamp robot] eq. (1)), else QlabError."""
    if isinstance(alpha, bool) or not isinstance(alpha, int | float | np.floating | np.integer):
        raise QlabError(f"learning rate must be a number in (0, 1], got {alpha!r}")
    a = float(alpha)
    if not (0.0 < a <= 1.0):
        raise QlabError(f"learning rate must be in (0, 1], got {alpha!r}")
    return a


def _behaviour(name: str) -> str:
    if name not in LEARNED:
        raise QlabError(f"unknown behaviour {name!r}; learned behaviours: {', '.join(LEARNED)}")
    return name


def state_of(obs) -> int:
    """State id of an observation (Table 1)."""
    return encode(obs.shoulder_bin, obs.head_bin, distance_bin(obs.distance_cm))


def perturbation(accumulated: np.ndarray) -> np.ndarray:
    """(n,) |A_i - A_(i-1)| / 6000: the accumulated Q table's change per Q entry (NaN at the first scenario)."""
    acc = np.asarray(accumulated, dtype=np.float64)
    out = np.full(acc.size, np.nan)
    out[1:] = np.abs(np.diff(acc)) / (N_STATES * N_ACTIONS)
    return out


def converged_at(pert: np.ndarray, threshold: float = THRESHOLD, window: int = CONVERGENCE_WINDOW) -> int | None:
    """Scenario (1-based) at which learning is judged converged, or None."""
    return convergence_step(np.arange(1, len(pert) + 1), np.asarray(pert), threshold, window)


@dataclass(frozen=True, eq=False)
class LearningResult:
    """One learning run of one behaviour.

    Attributes:
        behaviour: "person" or "light".
        method: "online" (PyBullet) or "database".
        alpha: learning rate; gamma: discount; epsilon: random action ratio.
        seed: the run's seed.
        q: (1000, 6) the learned Q table.
        accumulated: (n,) accumulated Q table after each scenario (reward units).
        perturbation: (n,) its change per Q entry (NaN first).
        reward: (n,) mean reward per tick of each scenario.
        at_goal: (n,) the scenario ended in the behaviour's goal posture.
        converged: scenario of convergence (1-based), None if not within the run.
        threshold: perturbation threshold; window: points in a row.
        goal_reached: the goal-reaching criterion's scenario (the first check, every ``goal_every``
            scenarios, at which the greedy policy ends at the goal from ``GOAL_LEVEL`` of the 25
            starts), None if not reached or not checked.
        q_converged: the Q table at convergence where the run went on after it (to meet the
            goal-reaching criterion), else None (``q`` is it).
        wall_s: wall time of the run (s).
        cpu_s: CPU time of the process during the run (s; the fair figure on a shared machine).
    """

    behaviour: str
    method: str
    alpha: float
    gamma: float
    epsilon: float
    seed: int
    q: np.ndarray
    accumulated: np.ndarray
    perturbation: np.ndarray
    reward: np.ndarray
    at_goal: np.ndarray
    converged: int | None
    threshold: float
    window: int
    wall_s: float
    cpu_s: float = float("nan")
    goal_reached: int | None = None
    q_converged: np.ndarray | None = None

    @property
    def scenarios(self) -> int:
        """Scenarios run."""
        return int(self.accumulated.size)

    def reward_per(self, every: int = int(LAMP_PARAMS["reward_every"])) -> np.ndarray:
        """(n // every,) mean reward per tick of each block of ``every`` scenarios (Fig. 8)."""
        n = self.scenarios // every
        return self.reward[: n * every].reshape(n, every).mean(axis=1) if n else np.zeros(0)

    def to_dict(self) -> dict:
        """JSON-able summary and curves (the Q table as its greedy policy's summary only)."""
        return {
            "behaviour": self.behaviour,
            "method": self.method,
            "alpha": self.alpha,
            "gamma": self.gamma,
            "epsilon": self.epsilon,
            "seed": self.seed,
            "scenarios": self.scenarios,
            "converged": self.converged,
            "goal_reached": self.goal_reached,
            "threshold": self.threshold,
            "window": self.window,
            "wall_s": self.wall_s,
            "cpu_s": self.cpu_s,
            "accumulated": self.accumulated.tolist(),
            "perturbation": [None if not np.isfinite(x) else float(x) for x in self.perturbation],
            "reward": self.reward.tolist(),
            "reward_per_10": self.reward_per().tolist(),
            "at_goal": [bool(x) for x in self.at_goal],
        }


def learn(
    backend,
    behaviour: str,
    *,
    scenarios: int = int(LAMP_PARAMS["figure_scenarios"]),
    alpha: float = DEFAULTS["alpha"],
    gamma: float = DEFAULTS["gamma"],
    epsilon: float = DEFAULTS["epsilon"],
    seed: int = 0,
    threshold: float = THRESHOLD,
    window: int = CONVERGENCE_WINDOW,
    stop_when_converged: bool = False,
    progress: bool = False,
    goal_judge=None,
    goal_every: int = GOAL_EVERY,
    reading: Reading = QLAB_READING,
) -> LearningResult:
    """Learn ``behaviour`` by Q-learning over repeated learning scenarios on ``backend``.

    Args:
        backend: a :class:`~qlab.tasks.lamp.backends.SceneBackend` or ``DatabaseBackend``.
        behaviour: "person" or "light".
        scenarios: scenarios to run (the maximum with ``stop_when_converged``), >= 1.
        alpha: learning rate in (0, 1].
        gamma: discount rate in [0, 1).
        epsilon: random action ratio in [0, 1].
        seed: seed of the agent's choices and the scenarios' starts (the backend has its own
            noise stream).
        threshold: perturbation threshold (reward units per Q entry).
        window: scenarios in a row under the threshold that mean convergence.
        stop_when_converged: end the run at convergence, as the paper "finished learning" (with
            ``goal_judge``, once the goal-reaching criterion is met too).
        progress: progress bar on stderr.
        goal_judge: a backend on which to check the goal-reaching criterion every ``goal_every``
            scenarios (:func:`goal_rate` of the greedy policy from the 25 starts >= ``GOAL_LEVEL``);
            None: not checked.
        goal_every: scenarios between checks.
        reading: how Table 2 is read (:class:`qlab.tasks.lamp.rewards.Reading`; default qlab's).
    """
    from tqdm import tqdm

    behaviour = _behaviour(behaviour)
    alpha = check_alpha(alpha)
    if isinstance(scenarios, bool) or not isinstance(scenarios, int) or scenarios < 1:
        raise QlabError(f"scenarios must be an integer >= 1, got {scenarios!r}")
    if not (np.isfinite(threshold) and threshold > 0):
        raise QlabError(f"threshold must be a positive number, got {threshold!r}")
    agent_seq, scen_seq = spawn(seed, 2)
    agent = QAgent(
        N_STATES, N_ACTIONS, alpha=alpha, gamma=gamma, policy="egreedy", epsilon=epsilon, rng=make_rng(agent_seq)
    )
    scen_rng = make_rng(scen_seq)
    goal_full = goal_posture(behaviour, reading)
    goal = goal_full[:2]
    acc, rew, at_goal = [], [], []
    pert = []
    conv = goal_at = q_conv = None
    if goal_judge is not None and (isinstance(goal_every, bool) or not isinstance(goal_every, int) or goal_every < 1):
        raise QlabError(f"goal_every must be an integer >= 1, got {goal_every!r}")
    t0, c0 = time.perf_counter(), time.process_time()
    bar = tqdm(
        total=scenarios,
        desc=f"learn {behaviour} ({backend.method})",
        unit="scenario",
        disable=not progress,
        leave=False,
    )
    try:
        for i in range(scenarios):
            start, placement = draw_start(scen_rng, behaviour)
            timeline = learning_timeline(behaviour, placement)
            obs = backend.begin(timeline.ticks[0], start)
            s = state_of(obs)
            total = 0.0
            for t in range(timeline.n_ticks):
                a = agent.act(s)
                obs = backend.step(a, timeline.ticks[t + 1])
                r = reward(behaviour, obs.shoulder_bin, obs.head_bin, obs.light, reading)
                s2 = state_of(obs)
                agent.update(s, a, r, s2, False)
                s = s2
                total += r
            agent.end_trial(False)
            acc.append(float(agent.q.sum()))
            rew.append(total / timeline.n_ticks)
            at_goal.append((obs.shoulder_bin, obs.head_bin) == goal and (goal_full[2] is None or obs.light))
            pert.append(float("nan") if i == 0 else abs(acc[-1] - acc[-2]) / (N_STATES * N_ACTIONS))
            bar.update()
            if goal_judge is not None and goal_at is None and (i + 1) % goal_every == 0:
                rate = goal_rate(goal_judge, behaviour, agent.q, GOAL_STARTS, seed=seed + i, reading=reading)
                if rate >= GOAL_LEVEL:
                    goal_at = i + 1
            if stop_when_converged and conv is None and i >= window:
                # the criterion on the last window + 1 points holds exactly when the full run's first holds here
                tail = np.asarray(pert[-(window + 1) :])
                if converged_at(tail, threshold, window) is not None:
                    conv = i + 1
                    q_conv = agent.q.copy()
            if stop_when_converged and conv is not None and (goal_judge is None or goal_at is not None):
                break
    finally:
        bar.close()  # also on an interrupt
    pert_arr = perturbation(np.asarray(acc))
    if conv is None:
        conv = converged_at(pert_arr, threshold, window)
    return LearningResult(
        behaviour=behaviour,
        method=backend.method,
        alpha=alpha,
        gamma=float(gamma),
        epsilon=float(epsilon),
        seed=int(seed),
        q=agent.q.copy(),
        accumulated=np.asarray(acc),
        perturbation=pert_arr,
        reward=np.asarray(rew),
        at_goal=np.asarray(at_goal, dtype=bool),
        converged=conv,
        threshold=float(threshold),
        window=int(window),
        wall_s=time.perf_counter() - t0,
        cpu_s=time.process_time() - c0,
        goal_reached=goal_at,
        q_converged=None if q_conv is None or conv == len(acc) else q_conv,
    )


def greedy_episode(
    backend,
    behaviour: str,
    q: np.ndarray | None,
    start: tuple[int, int],
    placement: int = 0,
    rng=None,
    reading: Reading = QLAB_READING,
):
    """Run one learning scenario greedily on ``q`` (None: uniformly random actions drawn from ``rng``).

    Returns:
        (final observation, mean reward per tick, list of actions).
    """
    behaviour = _behaviour(behaviour)
    timeline = learning_timeline(behaviour, placement)
    obs = backend.begin(timeline.ticks[0], start)
    total = 0.0
    actions = []
    for t in range(timeline.n_ticks):
        if q is None:
            a = int(rng.integers(N_ACTIONS))
        else:
            a = int(np.argmax(q[state_of(obs)]))
        actions.append(a)
        obs = backend.step(a, timeline.ticks[t + 1])
        total += reward(behaviour, obs.shoulder_bin, obs.head_bin, obs.light, reading)
    return obs, total / timeline.n_ticks, actions


def goal_rate(
    backend,
    behaviour: str,
    q: np.ndarray | None,
    starts: Sequence[tuple[int, int]],
    *,
    seed: int = 0,
    reading: Reading = QLAB_READING,
) -> float:
    """Fraction of ``starts`` from which a greedy (or, with ``q`` None, random) scenario ends at the goal."""
    goal = goal_posture(behaviour, reading)
    rng = make_rng(seed)
    hits = 0
    for k, start in enumerate(starts):
        obs, _, _ = greedy_episode(
            backend, behaviour, q, start, placement=k % 4 if behaviour == "light" else 0, rng=rng, reading=reading
        )
        ok = (obs.shoulder_bin, obs.head_bin) == goal[:2] and (goal[2] is None or obs.light == goal[2])
        hits += ok
    return hits / max(1, len(starts))


def compare_policies(q_a: np.ndarray, q_b: np.ndarray) -> dict:
    """How alike two learned Q tables act: greedy agreement on the states both learned about.

    A state counts as learned about when its Q row is not all zero (the initial value).

    Returns:
        {"states_both_visited": n, "greedy_agreement": fraction of those with the same greedy action}.
    """
    qa, qb = np.asarray(q_a), np.asarray(q_b)
    seen = (qa != 0).any(axis=1) & (qb != 0).any(axis=1)
    agree = float((np.argmax(qa[seen], 1) == np.argmax(qb[seen], 1)).mean()) if seen.any() else float("nan")
    return {"states_both_visited": int(seen.sum()), "greedy_agreement": agree}


def sweep(
    db,
    behaviour: str = "person",
    *,
    alphas: Sequence[float] = tuple(LAMP_PARAMS["learning_rates"]),
    seeds: int = 20,
    max_scenarios: int = 1000,
    threshold: float = THRESHOLD,
    seed: int = 0,
    progress: bool = False,
    goal: bool = True,
    reading: Reading = QLAB_READING,
) -> dict:
    """Fig. 10 of [Lamp robot]: scenarios to converge per learning rate, many seeds, on the database.

    Runs that do not converge within ``max_scenarios`` are censored (counted at
    ``max_scenarios`` in the statistics and reported). Each run stops at convergence, as the
    paper's did; its greedy policy is then judged on the database from 25 starts over the
    posture grid (``goal_rate``: the fraction ending in the goal posture), since a calm Q table
    is not yet a good policy. With ``goal`` each run also checks the goal-reaching criterion
    every 20 scenarios (the greedy policy ends at the goal from 80 % of the 25 starts) and goes on
    after convergence until it is met (or ``max_scenarios``): ``goal_reached`` per seed, the
    criterion that a small learning rate's early "convergence" cannot meet.

    Returns:
        JSON-able dict: per learning rate the scenarios of every seed, median, quartiles, min,
        max, censored count and the goal rates at convergence; the settings; the wall time (s).
    """
    from qlab.tasks.lamp.backends import DatabaseBackend
    from tqdm import tqdm

    behaviour = _behaviour(behaviour)
    alphas = [check_alpha(a) for a in alphas]
    if not alphas:
        raise QlabError("the sweep needs at least one learning rate")
    if isinstance(seeds, bool) or not isinstance(seeds, int) or seeds < 1:
        raise QlabError(f"seeds must be an integer >= 1, got {seeds!r}")
    t0, c0 = time.perf_counter(), time.process_time()
    children = spawn(seed, seeds)
    per = []
    bar = tqdm(total=len(alphas) * seeds, desc="lamp sweep", unit="run", disable=not progress)
    for a in alphas:
        conv, goals, reached = [], [], []
        for k in range(seeds):
            run_seed = int(children[k].generate_state(1)[0])
            backend = DatabaseBackend(db, noise_rng=make_rng(run_seed + 1))
            res = learn(
                backend,
                behaviour,
                scenarios=max_scenarios,
                alpha=a,
                seed=run_seed,
                threshold=threshold,
                stop_when_converged=True,
                goal_judge=DatabaseBackend(db, noise_rng=make_rng(run_seed + 3)) if goal else None,
                reading=reading,
            )
            conv.append(res.converged)
            reached.append(res.goal_reached)
            judge = DatabaseBackend(db, noise_rng=make_rng(run_seed + 2))
            q_conv = res.q if res.q_converged is None else res.q_converged  # the policy at convergence
            goals.append(goal_rate(judge, behaviour, q_conv, GOAL_STARTS, seed=run_seed, reading=reading))
            bar.update()
        vals = np.asarray([max_scenarios if c is None else c for c in conv], dtype=np.float64)
        q1, med, q3 = np.percentile(vals, [25, 50, 75])
        per.append(
            {
                "alpha": a,
                "scenarios": conv,
                "median": float(med),
                "q1": float(q1),
                "q3": float(q3),
                "min": float(vals.min()),
                "max": float(vals.max()),
                "censored": int(sum(c is None for c in conv)),
                "goal_rate": goals,
                "goal_rate_mean": float(np.mean(goals)),
                **({"goal_reached": reached} if goal else {}),
            }
        )
    bar.close()
    return {
        "behaviour": behaviour,
        "method": "database",
        "seeds": seeds,
        "max_scenarios": max_scenarios,
        "threshold": threshold,
        "window": CONVERGENCE_WINDOW,
        "goal_level": GOAL_LEVEL if goal else None,
        "goal_every": GOAL_EVERY if goal else None,
        "gamma": DEFAULTS["gamma"],
        "epsilon": DEFAULTS["epsilon"],
        "per_alpha": per,
        "wall_s": time.perf_counter() - t0,
        "cpu_s": time.process_time() - c0,
    }


def save_q_tables(q_tables: dict, path, meta: dict | None = None):
    """Write {"person": Q, "light": Q} as one .npz (atomically); returns the path."""
    import json
    from pathlib import Path

    path = Path(path)
    for k, q in q_tables.items():
        _behaviour(k)
        if np.shape(q) != (N_STATES, N_ACTIONS):
            raise QlabError(f"Q table of {k!r} has shape {np.shape(q)}, expected {(N_STATES, N_ACTIONS)}")
    from qlab.formats.h5io import write_npz_atomic

    arrays = {"format": np.array("qlab-lamp-q"), "meta": np.array(json.dumps(meta or {})), **q_tables}
    return write_npz_atomic(path, arrays)


def load_q_tables(path) -> dict:
    """Read Q tables written by :func:`save_q_tables`."""
    from pathlib import Path

    path = Path(path)
    if not path.is_file():
        raise QlabError(f"no Q tables at {path}")
    try:
        with np.load(path, allow_pickle=False) as z:
            if "format" not in z or str(z["format"]) != "qlab-lamp-q":
                raise QlabError(f"{path} is not a lamp Q-table file (write one with 'qlab lamp learn --out')")
            out = {k: np.asarray(z[k], dtype=np.float64) for k in LEARNED if k in z}
    except (OSError, ValueError) as exc:
        raise QlabError(f"{path} is not a readable lamp Q-table file ({exc})") from None
    for k, q in out.items():
        if q.shape != (N_STATES, N_ACTIONS):
            raise QlabError(f"{path}: Q table of {k!r} has shape {q.shape}")
    return out
