"""Learning and testing on the biped's balance task, as [Park 2004] section 3.2-3.3.

One run: ``trials`` learning trials (800 in the paper) with an agent of :mod:`qlab.offline.agents`
(Q-learning, or two-mode Q-learning with pNmin 0.1, eta 0.9, c 4), alpha 0.1, gamma 0.9 and
Boltzmann selection; then ``test_trials`` test trials (80) with the learned table, greedy, no
learning. A test trial is a success when it stays within the constraints for all its 200 ticks;
trials longer than 100 ticks are counted too (Table 1 of the paper).

Random streams: a run's seed is split (:func:`qlab.seeding.spawn`) into the learning pushes, the
agent's choices and the test pushes, so Q-learning and two-mode Q-learning with the same seed
meet the same pushes (a paired comparison), and a run depends only on its seed, never on how
many runs or workers there are.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field

import numpy as np
from qlab.errors import QlabError
from qlab.offline.agents import make_agent
from qlab.paper import PARK_BIPED
from qlab.seeding import make_rng, seed_sequence, spawn
from qlab.tasks.balance import encoding as enc
from qlab.tasks.balance.task import BalanceConfig, BalanceTask, draw_pushes

__all__ = ["LEARNERS", "RunConfig", "learn_and_test", "run_many", "greedy_policy", "summarize", "BLOCK"]

LEARNERS = ("q", "two-mode")
BLOCK = 50  # learning trials per point of the learning curve
MAX_TRIALS = 100_000


def _count(name: str, v, lo: int, hi: int) -> int:
    if isinstance(v, bool) or not isinstance(v, int | np.integer) or not lo <= v <= hi:
        raise QlabError(f"{name} must be an integer in [{lo}, {hi}], got {v!r}")
    return int(v)


@dataclass(frozen=True)
class RunConfig:
    """One learning-and-testing run's parameters.

    Attributes:
        learner: "q" or "two-mode".
        trials: learning trials ([Park 2004]: 800).
        test_trials: test trials ([Park 2004]: 80).
        alpha: learning rate (0.1).
        gamma: discount rate (0.9).
        tau: Boltzmann temperature, reward units (the paper gives none: qlab's assumption).
        c: the constant c of two-mode's step length l(c) (4).
        step_length: how l(c) is read: "c" (l(c) = c, qlab's) or "m/c" (the failed trial's length m
            over c; :class:`qlab.offline.agents.TwoModeAgent`).
        p_min: two-mode pNmin (0.1).
        eta: two-mode decay of the maximum failure probability (0.9).
        p_cap: two-mode cap 1 - epsilon (0.99).
        task: the task's parameters.
    """

    learner: str = "two-mode"
    trials: int = PARK_BIPED["learning_trials"]
    test_trials: int = PARK_BIPED["test_trials"]
    alpha: float = PARK_BIPED["alpha"]
    gamma: float = PARK_BIPED["gamma"]
    tau: float = 10.0
    c: int = PARK_BIPED["c"]
    p_min: float = PARK_BIPED["p_min"]
    eta: float = PARK_BIPED["eta"]
    p_cap: float = PARK_BIPED["p_cap"]
    step_length: str = "c"
    task: BalanceConfig = field(default_factory=BalanceConfig)

    def __post_init__(self):
        if self.learner not in LEARNERS:
            raise QlabError(f"unknown learner {self.learner!r}; choose one of {', '.join(LEARNERS)}")
        _count("trials", self.trials, 1, MAX_TRIALS)
        _count("test_trials", self.test_trials, 1, MAX_TRIALS)
        if not isinstance(self.tau, int | float) or not math.isfinite(self.tau) or self.tau <= 0:
            raise QlabError(f"tau must be a positive finite number, got {self.tau!r}")

    def agent_kwargs(self) -> dict:
        """Constructor arguments of the agent."""
        return {
            "alpha": self.alpha,
            "gamma": self.gamma,
            "policy": "boltzmann",
            "tau": self.tau,
            "c": self.c,
            "p_min": self.p_min,
            "eta": self.eta,
            "p_cap": self.p_cap,
            "step_length": self.step_length,
        }

    def to_dict(self) -> dict:
        """Every parameter as plain data."""
        d = asdict(self)
        d["task"] = self.task.to_dict()
        return d


def greedy_policy(table: np.ndarray) -> Callable:
    """A policy that takes the largest entry of ``table`` (S, A) in the observed state (ties: lowest id)."""

    def policy(obs, tick):
        return int(np.argmax(table[obs.state]))

    return policy


def _streams(seed) -> tuple[np.random.Generator, np.random.Generator, np.random.Generator]:
    try:
        kids = spawn(seed_sequence(seed), 3)
    except ValueError as exc:
        raise QlabError(str(exc)) from None
    return make_rng(kids[0]), make_rng(kids[1]), make_rng(kids[2])


def learn_and_test(
    config: RunConfig,
    seed: int,
    *,
    task: BalanceTask | None = None,
    progress: Callable[[int], None] | None = None,
    record_test: int | None = None,
) -> dict:
    """One run: learn for ``config.trials`` trials, then test ``config.test_trials`` trials.

    Args:
        config: the run's parameters.
        seed: the run's seed (int >= 0).
        task: a task to reuse (its config must equal ``config.task``); None builds one.
        progress: called with 1 after every trial (learning and test).
        record_test: index of a test trial whose per-tick trace is kept (for a GIF).

    Returns:
        A dict: learner, seed, successes, longer_than_100, learning_failures (per trial, 0/1),
        learning_ticks, test_ticks, test_failed, test_reasons, q (S, A), q_failure (S, A or
        None), q_total (S, A), seconds, sim_seconds, and ``trace`` if recorded.
    """
    own = task is None
    task = BalanceTask(config.task) if own else task
    try:
        push_rng, agent_rng, test_rng = _streams(seed)
        agent = make_agent(config.learner, enc.N_STATES, enc.N_ACTIONS, rng=agent_rng, **config.agent_kwargs())
        t0 = time.perf_counter()
        learn_fail = np.zeros(config.trials, dtype=np.int8)
        learn_ticks = np.zeros(config.trials, dtype=np.int16)
        for i, push in enumerate(draw_pushes(push_rng, config.trials, config.task)):
            res = task.run_trial(push, None, learner=agent)
            learn_fail[i] = res.failed
            learn_ticks[i] = res.ticks
            if progress:
                progress(1)
        q_total = agent.q_total()
        policy = greedy_policy(q_total)
        test_ticks = np.zeros(config.test_trials, dtype=np.int16)
        test_failed = np.zeros(config.test_trials, dtype=np.int8)
        reasons = []
        trace = None
        for i, push in enumerate(draw_pushes(test_rng, config.test_trials, config.task)):
            res = task.run_trial(push, policy, record=(i == record_test))
            test_ticks[i] = res.ticks
            test_failed[i] = res.failed
            reasons.append(res.reason)
            if res.trace is not None:
                trace = res.trace | {"push": push.to_dict(), "failed": res.failed, "ticks": res.ticks}
            if progress:
                progress(1)
        seconds = time.perf_counter() - t0
    finally:
        if own:
            task.close()
    ticks = int(learn_ticks.sum()) + int(test_ticks.sum())
    out = {
        "learner": config.learner,
        "seed": int(seed),
        "successes": int((test_failed == 0).sum()),
        "longer_than_100": int((test_ticks > 100).sum()),
        "learning_failures": learn_fail,
        "learning_ticks": learn_ticks,
        "test_ticks": test_ticks,
        "test_failed": test_failed,
        "test_reasons": reasons,
        "q": agent.q.copy(),
        "q_failure": agent.q_failure() if config.learner == "two-mode" else None,
        "q_total": q_total,
        "seconds": seconds,
        "sim_seconds": ticks * config.task.physics.control_period,
    }
    if trace is not None:
        out["trace"] = trace
    return out


def _worker(args):
    config, seed, record = args
    return learn_and_test(config, seed, record_test=record)


def run_many(
    configs: list[RunConfig],
    seeds: list[int],
    *,
    workers: int = 1,
    progress: Callable[[int], None] | None = None,
    record_test: int | None = None,
    executor=None,
) -> list[dict]:
    """Runs for every (config, seed) pair, on ``workers`` processes; results in input order.

    Each run depends only on its config and seed, so the results do not depend on ``workers`` or
    on where they run. ``executor`` (a ``concurrent.futures`` executor, e.g. a Dask client's)
    runs them there instead of on local processes. ``progress`` is called with the number of
    trials of each finished run (per trial when ``workers`` is 1 and there is no executor).
    """
    if len(configs) != len(seeds):
        raise QlabError("one seed per config")
    _count("workers", workers, 1, 256)
    jobs = [(cfg, sd, record_test) for cfg, sd in zip(configs, seeds, strict=True)]

    def mapped(ex) -> list[dict]:  # each finished run in input order, its trials counted
        out = []
        for (cfg, _, _), res in zip(jobs, ex.map(_worker, jobs), strict=True):
            out.append(res)
            if progress:
                progress(cfg.trials + cfg.test_trials)
        return out

    if executor is not None:
        return mapped(executor)
    if workers == 1:
        out = []
        task = None
        try:
            for cfg, sd in zip(configs, seeds, strict=True):
                if task is None or task.config != cfg.task:
                    if task is not None:
                        task.close()
                    task = BalanceTask(cfg.task)
                out.append(learn_and_test(cfg, sd, task=task, progress=progress, record_test=record_test))
        finally:
            if task is not None:
                task.close()
        return out
    from qlab.measure.pools import worker_pool

    with worker_pool(min(workers, len(jobs))) as pool:  # workers die with the command, Ctrl-C included
        return mapped(pool)


def learning_curve(failures: np.ndarray, block: int = BLOCK) -> np.ndarray:
    """Failures per block of ``block`` learning trials (the last block may be shorter)."""
    f = np.asarray(failures, dtype=np.int64)
    return np.array([int(f[i : i + block].sum()) for i in range(0, f.size, block)], dtype=np.int64)


def summarize(runs: list[dict], block: int = BLOCK) -> dict:
    """Per learner: successes and longer_than_100 per run with their spread, and the learning curves.

    The spread is mean, sample standard deviation, min and max over runs; a learning curve is
    the failures per block of ``block`` learning trials, per run and averaged.
    """
    out = {}
    for learner in LEARNERS:
        rs = [r for r in runs if r["learner"] == learner]
        if not rs:
            continue
        entry = {"runs": len(rs), "seeds": [r["seed"] for r in rs]}
        for key in ("successes", "longer_than_100"):
            v = np.array([r[key] for r in rs], dtype=np.float64)
            entry[key] = [int(x) for x in v]
            entry[f"{key}_mean"] = float(v.mean())
            entry[f"{key}_std"] = float(v.std(ddof=1)) if v.size > 1 else 0.0
            entry[f"{key}_min"] = int(v.min())
            entry[f"{key}_max"] = int(v.max())
        curves = np.array([learning_curve(r["learning_failures"], block) for r in rs])
        entry["test_trials"] = int(len(rs[0]["test_ticks"]))
        entry["learning_trials"] = int(len(rs[0]["learning_failures"]))
        entry["curve_block"] = block
        entry["learning_curve"] = [[int(x) for x in c] for c in curves]
        entry["learning_curve_mean"] = [float(x) for x in curves.mean(axis=0)]
        entry["seconds_mean"] = float(np.mean([r["seconds"] for r in rs]))
        if all("sim_seconds" in r for r in rs):  # simulated robot time per wall-clock second
            entry["sim_seconds_mean"] = float(np.mean([r["sim_seconds"] for r in rs]))
            entry["sim_per_wall_second"] = float(sum(r["sim_seconds"] for r in rs) / sum(r["seconds"] for r in rs))
        out[learner] = entry
    return out
