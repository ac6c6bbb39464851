"""One learning session: the API, its limits, and learning as the papers measured it.

The properties on the shipped databases are checked on whatever databases ship (their posture
ids and physics may change); nothing here pins a form of today's tables.
"""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
from qlab.errors import QlabError
from qlab.formats import reward_db
from qlab.offline.evaluation import DEFAULT_THRESHOLD, convergence_step
from qlab.offline.mdp import TabularMDP
from qlab.offline.session import MAX_RUNS, MAX_STEPS, LearningSession
from qlab.robots import load_robot

from tests.conftest import REPO, write_synthetic

SHIPPED = sorted((REPO / "databases").glob("*.h5"))
CASES = [(p, "rx") for p in SHIPPED] + [(p, "ry") for p in SHIPPED if p.name.startswith("starfish")]
RUNS = 40  # runs per shipped case: a fraction of 0.95 is then at most 2 runs off the exact solution
MIN_ON_Q_STAR = 0.95
# Tolerance of the convergence criterion against the greedy cycle's stability, as a share of
# the step budget: the reported step may follow the cycle's last change by at most this much
# (the criterion is conservative: measured at most 0.58 of the budget), and it may precede it in
# at most 5 % of the runs.
MAX_LAG = 0.75
MAX_EARLY = 0.05


@pytest.fixture(scope="module")
def synth(tmp_path_factory):
    return write_synthetic(tmp_path_factory.mktemp("session") / "caterpillar-flat.h5")


@pytest.fixture(scope="module")
def shipped_results():
    out = {}
    for path, reward in CASES:
        out[(path.name, reward)] = LearningSession(reward_db.read(path), reward, runs=RUNS, seed=0).run()
    return out


def test_session_defaults_and_summary(synth):
    s = LearningSession(synth)
    d = load_robot("caterpillar").learning.as_dict()  # a file without stored robot files: the built-in of its name
    assert (s.config.alpha, s.config.gamma, s.steps, s.n_runs) == (d["alpha"], d["gamma"], d["steps"], d["runs"])
    assert s.config.policy == "random" and s.threshold == DEFAULT_THRESHOLD
    res = LearningSession(synth, steps=3000, runs=2, seed=5).run()
    out = res.summary(curves=True)
    json.dumps(out)  # JSON-able
    assert out["n_runs"] == 2 and len(out["runs"]) == 2 and out["steps"] == 3000
    assert out["fraction_on_q_star"] == np.mean([r["on_q_star"] for r in out["runs"]])
    assert out["q_star"]["motion_form"] == list(res.q_star_form)
    assert out["optimum"]["motion_form"] == list(res.optimum.states)
    assert out["q_star_is_optimum"] == (out["q_star"]["motion_form"] == out["optimum"]["motion_form"])
    assert out["fraction_on_optimum"] == np.mean(
        [r["motion_form"] == out["optimum"]["motion_form"] for r in out["runs"]]
    )
    assert res.runs[0].steps == 3000 and len(res.evaluations) == 2


def test_same_seed_same_session(synth):
    a = LearningSession(synth, steps=2000, runs=2, seed=3).run().summary(curves=True)
    b = LearningSession(synth, steps=2000, runs=2, seed=3).run().summary(curves=True)
    c = LearningSession(synth, steps=2000, runs=2, seed=4).run().summary(curves=True)
    strip = ("updates_per_second", "wall_seconds")
    assert {k: v for k, v in a.items() if k not in strip} == {k: v for k, v in b.items() if k not in strip}
    assert a["runs"] != c["runs"]


def test_session_on_an_mdp_and_two_mode(synth):
    mdp = TabularMDP.from_database(reward_db.read(synth), "ry")
    res = LearningSession(mdp, learner="two-mode", steps=500, runs=1).run()
    assert res.config.policy == "boltzmann" and res.mdp is mdp


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"steps": MAX_STEPS + 1}, "at most"),
        ({"steps": "1e11"}, "at most"),
        ({"runs": MAX_RUNS + 1}, "at most"),
        ({"runs": 0}, ">= 1"),
        ({"runs": 5000, "steps": 10_000_000}, "updates in all"),
        ({"runs": 1000, "steps": 10_000_000, "eval_every": 10}, "GiB"),
        ({"threshold": 0.0}, "threshold"),
        ({"alpha": 0.0}, "alpha"),
        ({"seed": -1}, ">= 0"),
        ({"colour": "red"}, "unknown learner option"),
        ({"learner": "sarsa"}, "unknown learner"),
    ],
)
def test_session_limits(synth, kwargs, message):
    with pytest.raises(QlabError, match=message):
        LearningSession(synth, **kwargs)


def test_convergence_criterion_can_report_early_convergence():
    """The agreement test below can fail: a lax threshold fires before the cycle settles."""
    steps = np.arange(0, 10_001, 100)
    pert = np.full(steps.size, 1e-5)
    assert convergence_step(steps, pert, threshold=1e-4) == 2000  # 20 points in a row, whatever follows


@pytest.mark.parametrize(("path", "reward"), CASES, ids=lambda c: getattr(c, "name", c))
def test_defaults_end_on_q_stars_greedy_cycle(shipped_results, path, reward):
    res = shipped_results[(path.name, reward)]
    assert res.fraction_on_q_star >= MIN_ON_Q_STAR, (res.fraction_on_q_star, res.q_star_form)


@pytest.mark.parametrize(("path", "reward"), CASES, ids=lambda c: getattr(c, "name", c))
def test_convergence_step_agrees_with_the_greedy_cycles_last_change(shipped_results, path, reward):
    res = shipped_results[(path.name, reward)]
    conv = res.converged_steps
    assert res.fraction_converged >= MIN_ON_Q_STAR, conv
    early = res.changed_after_convergence  # the form changed after the reported step
    assert early.mean() <= MAX_EARLY, list(zip(conv, res.stable_steps, strict=True))
    lag = [c - s for c, s in zip(conv, res.stable_steps, strict=True) if c is not None]
    assert max(lag) <= MAX_LAG * res.steps, lag


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: p.name)
def test_qlab_learn_reports_fraction_on_q_star(path):
    proc = subprocess.run(
        [sys.executable, "-m", "qlab.cli", "learn", str(path), "--json"], capture_output=True, text=True, timeout=300
    )
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    assert out["fraction_on_q_star"] >= 2 / 3  # 3 runs by default; the 40-run test above is the real check
    assert out["wall_seconds"] > 0  # timed, not judged: speed is measured in benchmarks/, not asserted
