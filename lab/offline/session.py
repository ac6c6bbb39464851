"""One learning session: the robot's defaults, seeds, learning, evaluation and the exact references.

A session is what ``qlab learn`` runs and what the analyses build on, written once::

    from qlab.offline.session import LearningSession

    result = LearningSession(db, reward="rx").run()
    result.fraction_on_q_star      # share of runs whose final motion form is Q*'s greedy cycle
    result.consensus_form          # the final form most runs agree on
    result.optimum.states          # Karp's best mean cycle of the posture graph
    result.summary()               # a JSON-able dict

Steps of :meth:`LearningSession.run`:

1. the MDP of the database and reward (:meth:`qlab.offline.mdp.TabularMDP.from_database`);
2. the robot's alpha, gamma, step count and run count, from the ``[learning]`` section of the
   robot description stored in the database (:attr:`qlab.robots.RobotSpec.learning`), unless given;
3. run i learns from child i of ``seed`` (:func:`qlab.seeding.spawn`), so a run's result
   depends only on its own seed;
4. every run is evaluated (:func:`qlab.offline.evaluation.evaluate`: motion forms, travel,
   convergence step by the [Lamp robot] criterion, and the step the form stopped changing);
5. the exact references of the same problem: Q* at the session's gamma
   (:func:`qlab.offline.exact.value_iteration`) with its greedy cycle from the start posture,
   which is what learning converges to, and the maximum mean cycle (Karp,
   :func:`qlab.offline.exact.max_mean_cycle`), the best travel per step any periodic motion
   gets. The two differ when discounting prefers a cycle that is reached sooner (the docs'
   learning page lists where they do on the shipped databases).

Budgets are bounded (:data:`MAX_STEPS`, :data:`MAX_RUNS`, :data:`MAX_TOTAL_UPDATES`,
:data:`MAX_RECORD_BYTES`) so that a
mistyped count fails at once with one line instead of allocating tens of GiB.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np
from qlab.checks import parse_count
from qlab.errors import QlabError
from qlab.offline.mdp import DEFAULT_REWARD, TabularMDP

__all__ = [
    "MAX_STEPS",
    "MAX_RUNS",
    "MAX_TOTAL_UPDATES",
    "MAX_RECORD_BYTES",
    "LearningSession",
    "SessionResult",
]

MAX_STEPS = 100_000_000  # updates per run: 1.5 s per run at the measured ~65 M updates/s
MAX_RUNS = 10_000  # independent runs per session
MAX_TOTAL_UPDATES = 10_000_000_000  # over all runs: about 2.5 minutes of learning on one core
MAX_RECORD_BYTES = 2 * 1024**3  # evaluation record of all runs (greedy policy per point): 2 GiB


@dataclass(frozen=True, eq=False)
class SessionResult:
    """Everything one session measured, with its settings.

    Attributes:
        mdp: the problem learned.
        config: the learner's parameters (:class:`qlab.offline.learners.LearnerConfig`).
        seed: the root seed; run i used child i.
        steps: the step budget of every run.
        eval_every: evaluation interval (steps).
        threshold: the convergence threshold (reward units per update).
        runs: the :class:`qlab.offline.learners.LearningRun` of every run.
        evaluations: the :class:`qlab.offline.evaluation.RunEvaluation` of every run.
        consensus_form: the final motion form most runs agree on (ties: the faster).
        consensus_mean: its physical reward per step (``mdp.unit`` per step).
        agreeing_runs: how many runs ended on it.
        optimum: Karp's maximum mean cycle (:class:`qlab.offline.exact.Cycle`, physical units).
        q_star: (S, A) the exact action values at the session's gamma.
        q_star_form: the greedy cycle of Q* from the start posture.
        q_star_mean: its physical reward per step.
        wall_seconds: wall time of learning (the compiled loops, without evaluation).
    """

    mdp: TabularMDP
    config: object
    seed: int
    steps: int
    eval_every: int
    threshold: float
    runs: list = field(repr=False)
    evaluations: list = field(repr=False)
    consensus_form: tuple[int, ...]
    consensus_mean: float
    agreeing_runs: int
    optimum: object
    q_star: np.ndarray = field(repr=False)
    q_star_form: tuple[int, ...]
    q_star_mean: float
    wall_seconds: float

    @property
    def n_runs(self) -> int:
        """Number of runs."""
        return len(self.runs)

    @property
    def on_q_star(self) -> np.ndarray:
        """(R,) bool: the run's final motion form is Q*'s greedy cycle."""
        return np.array([e.final_form == self.q_star_form for e in self.evaluations], dtype=bool)

    @property
    def fraction_on_q_star(self) -> float:
        """Share of runs whose final motion form is Q*'s greedy cycle (the exact solution)."""
        return float(self.on_q_star.mean())

    @property
    def on_optimum(self) -> np.ndarray:
        """(R,) bool: the run's final motion form is Karp's maximum mean cycle."""
        return np.array([e.final_form == self.optimum.states for e in self.evaluations], dtype=bool)

    @property
    def converged_steps(self) -> list[int | None]:
        """Each run's convergence step ([Lamp robot] criterion), None if it never converged."""
        return [e.converged_step for e in self.evaluations]

    @property
    def stable_steps(self) -> list[int]:
        """Each run's first step from which its motion form never changed again."""
        return [e.stable_step for e in self.evaluations]

    @property
    def converged_step(self) -> int | None:
        """The last run's convergence step, or None unless every run converged."""
        steps = self.converged_steps
        return None if any(c is None for c in steps) else max(steps)

    @property
    def fraction_converged(self) -> float:
        """Share of runs that met the convergence criterion within the budget."""
        return float(np.mean([c is not None for c in self.converged_steps]))

    @property
    def changed_after_convergence(self) -> np.ndarray:
        """(R,) bool: the motion form still changed after the reported convergence step."""
        return np.array(
            [c is not None and s > c for c, s in zip(self.converged_steps, self.stable_steps, strict=True)],
            dtype=bool,
        )

    @property
    def updates_per_second(self) -> float:
        """Learning throughput of the compiled loop over all runs."""
        seconds = sum(r.seconds for r in self.runs)
        return sum(r.steps for r in self.runs) / seconds if seconds > 0 else float("inf")

    def summary(self, *, curves: bool = False) -> dict:
        """The session as a JSON-able dict (keys documented in the docs' learning page).

        Args:
            curves: include every run's learning curve (step, travel per step, 20-step travel).
        """
        cfg = self.config
        runs = []
        for run, e, on in zip(self.runs, self.evaluations, self.on_q_star, strict=True):
            item = {
                "motion_form": list(e.final_form),
                "mm_per_step": e.final_mean,
                "on_q_star": bool(on),
                "converged_step": e.converged_step,
                "stable_step": e.stable_step,
                "steps": run.steps,
            }
            if curves:
                item["curve"] = {
                    "step": e.steps.tolist(),
                    "mm_per_step": e.mean.tolist(),
                    "travel_20": e.travel.tolist(),
                }
            runs.append(item)
        return {
            "mdp": self.mdp.name,
            "robot": self.mdp.robot,
            "reward": self.mdp.reward_name,
            "unit": self.mdp.unit,
            "start": self.mdp.start,
            "learner": cfg.learner,
            "policy": cfg.policy,
            "alpha": cfg.alpha,
            "gamma": cfg.gamma,
            "epsilon": cfg.epsilon,
            "tau": cfg.tau,
            "steps": self.steps,
            "n_runs": self.n_runs,
            "seed": self.seed,
            "eval_every": self.eval_every,
            "threshold": self.threshold,
            "motion_form": list(self.consensus_form),
            "mm_per_step": self.consensus_mean,
            "agreeing_runs": self.agreeing_runs,
            "optimum": {"motion_form": list(self.optimum.states), "mm_per_step": self.optimum.mean},
            "q_star": {"motion_form": list(self.q_star_form), "mm_per_step": self.q_star_mean},
            "fraction_on_q_star": self.fraction_on_q_star,
            "fraction_on_optimum": float(self.on_optimum.mean()),
            "q_star_is_optimum": self.q_star_form == tuple(self.optimum.states),
            "fraction_converged": self.fraction_converged,
            "converged_step": self.converged_step,
            "changed_after_convergence": int(self.changed_after_convergence.sum()),
            "updates_per_second": self.updates_per_second if math.isfinite(self.updates_per_second) else None,
            "wall_seconds": self.wall_seconds,
            "runs": runs,
        }


class LearningSession:
    """A learning session on one reward database (or any :class:`TabularMDP`).

    Every argument left at None takes the robot's own default, from the ``[learning]`` section of
    the robot description the database stores (:class:`qlab.robots.LearningDefaults`; generic
    values where the description has none).

    Args:
        db: a :class:`qlab.formats.reward_db.RewardDatabase`, a path to one (read and verified),
            or a :class:`TabularMDP` (then ``reward``, ``start`` and ``failure_threshold`` are
            not used).
        reward: the database reward to learn ("rx", "ry", "ryaw" or an extra one).
        learner: "q" or "two-mode".
        alpha: learning rate in (0, 1].
        gamma: discount rate in [0, 1).
        steps: updates per run, at most :data:`MAX_STEPS`.
        runs: independent runs, at most :data:`MAX_RUNS`.
        seed: root seed (int >= 0); run i uses child i.
        policy: behaviour policy ("random", "egreedy", "boltzmann"; default random, and
            Boltzmann for two-mode).
        epsilon: e-greedy exploration probability.
        tau: Boltzmann temperature (reward units).
        eval_every: evaluation interval (steps).
        threshold: convergence threshold, reward units per update (default
            :data:`qlab.offline.evaluation.DEFAULT_THRESHOLD`).
        start: start posture id (default: all joints at 0).
        failure_threshold: transitions failed in at least this fraction of repeats are failures.
        **learner_options: further :class:`qlab.offline.learners.LearnerConfig` fields (c, p_min,
            eta, p_cap, q_init, failure_memory).

    Raises:
        QlabError: any bad value, in one line, before anything runs.
    """

    def __init__(
        self,
        db,
        reward: str = DEFAULT_REWARD,
        learner: str = "q",
        *,
        alpha: float | None = None,
        gamma: float | None = None,
        steps: int | None = None,
        runs: int | None = None,
        seed: int = 0,
        policy: str | None = None,
        epsilon: float = 0.1,
        tau: float = 0.1,
        eval_every: int = 100,
        threshold: float | None = None,
        start: int | None = None,
        failure_threshold: float | None = None,
        **learner_options,
    ):
        from qlab.offline.evaluation import DEFAULT_THRESHOLD
        from qlab.offline.learners import LearnerConfig
        from qlab.robots import LearningDefaults

        if isinstance(db, TabularMDP):
            self.mdp = db
        else:
            if not hasattr(db, "reward"):
                from qlab.formats.reward_db import as_database

                db = as_database(db)
            self.mdp = TabularMDP.from_database(db, reward, start=start, failure_threshold=failure_threshold)
        defaults = self.mdp.learning or LearningDefaults().as_dict()
        self.steps = parse_count(defaults["steps"] if steps is None else steps, "steps", maximum=MAX_STEPS)
        self.n_runs = parse_count(defaults["runs"] if runs is None else runs, "runs", maximum=MAX_RUNS)
        self.seed = parse_count(seed, "seed", minimum=0)
        self.eval_every = parse_count(eval_every, "eval_every", maximum=self.steps)
        self.threshold = DEFAULT_THRESHOLD if threshold is None else threshold
        if not (isinstance(self.threshold, int | float) and math.isfinite(self.threshold) and self.threshold > 0):
            raise QlabError(f"threshold must be a positive number, got {threshold!r}")
        self.threshold = float(self.threshold)
        if self.n_runs * self.steps > MAX_TOTAL_UPDATES:
            raise QlabError(
                f"{self.n_runs} runs x {self.steps:,} steps is more than {MAX_TOTAL_UPDATES:,} updates in all; "
                "run fewer or shorter runs"
            )
        record = self.n_runs * (self.steps // self.eval_every + 2) * self.mdp.n_states * 4
        if record > MAX_RECORD_BYTES:
            raise QlabError(
                f"{self.n_runs} runs x {self.steps:,} steps evaluated every {self.eval_every} would record "
                f"{record / 1024**3:.1f} GiB of greedy policies (limit {MAX_RECORD_BYTES / 1024**3:.0f} GiB); "
                "evaluate less often (eval_every) or run fewer or shorter runs"
            )
        known = set(LearnerConfig.__dataclass_fields__) - {"learner", "alpha", "gamma", "policy", "epsilon", "tau"}
        unknown = sorted(set(learner_options) - known)
        if unknown:
            raise QlabError(f"unknown learner option(s) {', '.join(unknown)}; known: {', '.join(sorted(known))}")
        if policy is None:
            policy = "boltzmann" if learner == "two-mode" else "random"
        self.config = LearnerConfig(
            learner=learner,
            alpha=defaults["alpha"] if alpha is None else alpha,
            gamma=defaults["gamma"] if gamma is None else gamma,
            policy=policy,
            epsilon=epsilon,
            tau=tau,
            **learner_options,
        )

    def run(self, progress=None) -> SessionResult:
        """Learn every run, evaluate it and compare with the exact references.

        Args:
            progress: optional callable ``progress(n)`` called after each finished run with
                the number of runs done (e.g. a tqdm bar's ``update``-style hook).

        Returns:
            The :class:`SessionResult`.
        """
        from qlab.offline.evaluation import consensus, evaluate, form_mean, greedy_actions, motion_form
        from qlab.offline.exact import max_mean_cycle, value_iteration
        from qlab.offline.learners import learn
        from qlab.seeding import spawn

        mdp, cfg = self.mdp, self.config
        seeds = spawn(self.seed, self.n_runs)
        learn(mdp, cfg, [0], steps=1, eval_every=1)  # load the compiled loop, so timings are learning only
        runs = []
        t0 = time.perf_counter()
        for i, sd in enumerate(seeds, start=1):
            runs.extend(learn(mdp, cfg, [sd], steps=self.steps, eval_every=self.eval_every))
            if progress is not None:
                progress(i)
        wall = time.perf_counter() - t0
        evals = [evaluate(mdp, r, threshold=self.threshold) for r in runs]
        form, mean, agree = consensus(evals)
        q_star = value_iteration(mdp, cfg.gamma)
        g_star = greedy_actions(mdp, q_star)
        return SessionResult(
            mdp=mdp,
            config=cfg,
            seed=self.seed,
            steps=self.steps,
            eval_every=self.eval_every,
            threshold=self.threshold,
            runs=runs,
            evaluations=evals,
            consensus_form=form,
            consensus_mean=float(mean),
            agreeing_runs=int(agree),
            optimum=max_mean_cycle(mdp, "physical"),
            q_star=q_star,
            q_star_form=motion_form(mdp, g_star),
            q_star_mean=form_mean(mdp, g_star),
            wall_seconds=wall,
        )
