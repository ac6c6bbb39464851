"""The certificate of the best gait and the adaptive build.

Hand-made posture graphs: the certificate must refuse two near-tied cycles with wide bounds,
must certify one dominant cycle early, and must not certify while an unmeasured transition's
physical bound could still beat the incumbent. Then the adaptive loop on synthetic
measurements, replayed against a shipped exhaustive database, and run for real (PyBullet) on
the tests' two-joint robot: database, certificate in its provenance, resume from a checkpoint.
"""

from __future__ import annotations

import json
import math
from dataclasses import replace

import numpy as np
import pytest
from qlab.errors import QlabError
from qlab.formats import reward_db
from qlab.formats.catalog import find_database
from qlab.measure.adaptive import (
    AdaptiveConfig,
    Measurements,
    adaptive_build,
    bound_violations,
    physical_bound,
    replay_build,
    run_loop,
)
from qlab.measure.builder import BuildConfig, NoiseConfig, run_walk
from qlab.offline.certify import bonferroni_z, certify, edge_bounds, next_cycles, normal_quantile, partial_mdp
from qlab.offline.exact import karp, max_mean_cycle

from tests.conftest import assert_one_line_error, run_cli

S = 4


def graph(means: dict, *, default: float = -5.0, std: float = 0.1, count: int = 16):
    """(mean, std, count) of a 4-posture graph: every transition measured, ``means`` overriding."""
    mean = np.full((S, S), default)
    for (s, t), v in means.items():
        mean[s, t] = v
    return mean, np.full((S, S), std), np.full((S, S), count)


def test_normal_quantile_and_bonferroni():
    assert normal_quantile(0.975) == pytest.approx(1.959964, abs=1e-6)
    assert normal_quantile(0.5) == pytest.approx(0.0, abs=1e-9)
    assert bonferroni_z(0.95, 1) == pytest.approx(1.959964, abs=1e-6)
    assert bonferroni_z(0.95, 625) > bonferroni_z(0.95, 25) > bonferroni_z(0.95, 1)
    with pytest.raises(QlabError):
        bonferroni_z(1.0, 3)


def test_refuses_two_near_tied_cycles_with_wide_bounds():
    # cycle 0-1 at 10.0 mm/step, cycle 2-3 at 9.9: 1 % apart, each transition measured twice with spread 2 mm
    mean, std, count = graph({(0, 1): 10.0, (1, 0): 10.0, (2, 3): 9.9, (3, 2): 9.9}, std=2.0, count=2)
    b = edge_bounds(mean, std, count, np.full((S, S), 50.0), confidence=0.95)
    cert = certify(b, mean, tolerance=0.02)
    assert not cert.certified
    assert cert.incumbent is not None and cert.upper - cert.lower > 0.02 * cert.lower
    # both cycles can still win: the next batch measures both
    chosen = {tuple(sorted(c)) for c in next_cycles(b, cert, max_cycles=4)}
    assert {(0, 1), (2, 3)} <= chosen


def test_near_tie_stays_refused_even_with_many_repeats_at_a_tight_tolerance():
    mean, std, count = graph({(0, 1): 10.0, (1, 0): 10.0, (2, 3): 9.9, (3, 2): 9.9}, std=2.0, count=64)
    cert = certify(edge_bounds(mean, std, count, np.full((S, S), 50.0)), mean, tolerance=0.005)
    assert not cert.certified


def test_certifies_one_dominant_cycle_early():
    # one cycle at 10 mm/step, everything else at -5: eight repeats are enough at 2 %
    mean, std, count = graph({(0, 1): 10.0, (1, 0): 10.0}, std=0.02, count=8)
    b = edge_bounds(mean, std, count, np.full((S, S), 50.0))
    cert = certify(b, mean, tolerance=0.02)
    assert cert.certified
    assert cert.incumbent.states == (0, 1)
    assert cert.lower <= 10.0 <= cert.upper
    assert cert.upper - cert.lower <= 0.02 * cert.lower
    rec = cert.to_dict()
    assert rec["cycle"] == [0, 1] and rec["certified"] is True and rec["confidence"] == 0.95
    json.dumps(rec)


def test_an_unmeasured_transition_within_its_physical_bound_blocks_the_certificate():
    mean, std, count = graph({(0, 1): 10.0, (1, 0): 10.0}, std=0.02, count=8)
    mean[2, 3], std[2, 3], count[2, 3] = np.nan, np.nan, 0
    b_big = np.full((S, S), 50.0)  # 2->3 could move 50 mm: a cycle 2-3-2 might average 22 mm/step
    cert = certify(edge_bounds(mean, std, count, b_big), mean, tolerance=0.02)
    assert not cert.certified and cert.unmeasured_on_challenger == 1
    assert (2, 3) in {tuple(c[:2]) for c in next_cycles(edge_bounds(mean, std, count, b_big), cert)}
    b_small = np.full((S, S), 50.0)
    b_small[2, 3] = 1.0  # physically it cannot move more than 1 mm: nothing to measure
    cert = certify(edge_bounds(mean, std, count, b_small), mean, tolerance=0.02)
    assert cert.certified


def test_failing_transitions_are_not_part_of_any_gait():
    mean, std, count = graph({(0, 1): 10.0, (1, 0): 10.0, (2, 3): 3.0, (3, 2): 3.0}, std=0.02, count=4)
    failed = np.zeros((S, S), bool)
    failed[1, 0] = True
    cert = certify(edge_bounds(mean, std, count, np.full((S, S), 50.0), failed=failed), mean, tolerance=0.02)
    assert cert.incumbent.states == (2, 3)


def test_certificate_bounds_contain_the_truth_on_noisy_graphs():
    # random graphs, noisy repeats: the certified cycle's true mean is within tolerance of the optimum
    rng = np.random.default_rng(3)
    n = 6
    for _ in range(20):
        truth = rng.normal(0.0, 3.0, (n, n))
        noise = 0.5
        reps = rng.integers(2, 10, (n, n))
        samples = [rng.normal(truth[s, t], noise, reps[s, t]) for s in range(n) for t in range(n)]
        mean = np.array([x.mean() for x in samples]).reshape(n, n)
        std = np.array([x.std(ddof=1) for x in samples]).reshape(n, n)
        cert = certify(edge_bounds(mean, std, reps, np.full((n, n), 30.0)), mean, tolerance=0.2)
        opt = karp(np.broadcast_to(np.arange(n), (n, n)), truth, np.ones((n, n), bool)).mean
        assert cert.upper >= opt
        if cert.certified:
            inc = cert.incumbent.states
            true_inc = np.mean([truth[s, t] for s, t in zip(inc, inc[1:] + inc[:1], strict=True)])
            assert true_inc >= (1 - 0.2) * opt


def synthetic_executor(truth: np.ndarray, noise: float, seed: int, context=None):
    """An execute callable of run_loop drawing N(truth, noise) per execution.

    ``context``: optional {(previous, current, next): value} overriding ``truth`` for a step
    entered from ``previous`` (a robot that remembers its last step, by construction).
    """
    rng = np.random.default_rng(seed)
    context = context or {}

    def execute(walks, batch, meas):
        out = []
        for w in walks:
            s, t = np.array(w[:-1]), np.array(w[1:])
            mu = truth[s, t].astype(float)
            for i in range(1, len(s)):
                mu[i] = context.get((w[i - 1], w[i], w[i + 1]), mu[i])
            dx = rng.normal(mu, noise)
            out.append(
                {
                    "start": s.astype(np.int32),
                    "target": t.astype(np.int32),
                    "dx": dx,
                    "dy": np.zeros_like(dx),
                    "dyaw": np.zeros_like(dx),
                    "tilt": np.zeros_like(dx),
                    "steps": np.ones(len(s), np.int32),
                    "flags": np.zeros(len(s), np.int32),
                }
            )
        return out

    return execute


def test_adaptive_loop_stops_early_on_a_dominant_cycle_and_is_deterministic():
    n = 8
    truth = np.full((n, n), -2.0)
    truth[0, 1] = truth[1, 0] = 10.0  # the dominant gait
    truth[2, 3] = truth[3, 2] = 6.0
    acfg = AdaptiveConfig(tolerance=0.05, confidence=0.95, max_repeats=64, history=False)
    bound = np.full((n, n), 20.0)
    res, meas = run_loop(n, bound, synthetic_executor(truth, 0.3, 0), acfg)
    assert res.certificate.certified and res.stop == "certified"
    assert res.certificate.incumbent.states == (0, 1)
    assert res.executions < n * n * 16 * 0.5  # far below an exhaustive 16-repeat build
    assert meas.executed().sum() == res.executions
    again, _ = run_loop(n, bound, synthetic_executor(truth, 0.3, 0), acfg)
    assert again.executions == res.executions and again.history == res.history


def test_adaptive_loop_respects_the_budget():
    n = 8
    truth = np.full((n, n), 1.0)
    acfg = AdaptiveConfig(tolerance=0.001, budget=100)
    res, _ = run_loop(n, np.full((n, n), 20.0), synthetic_executor(truth, 1.0, 1), acfg)
    assert res.stop == "budget" and res.executions == 100 and not res.certificate.certified


def test_replay_against_a_shipped_exhaustive_database():
    db = reward_db.read(find_database("caterpillar-flat"))
    from qlab.robots import load_robot

    bound, info = physical_bound(load_robot(db.robot), db.postures)
    assert bound_violations(db, bound)["violations"] == 0  # the stated assumption holds on every sample
    assert info["assumption"] and all(r > 0 for r in info["reach_mm"].values())
    tol = 0.1
    res, meas = replay_build(db, AdaptiveConfig(tolerance=tol), bound=bound)
    n = db.n_states
    opt = karp(np.broadcast_to(np.arange(n), (n, n)), db.mean["dx"], np.ones((n, n), bool)).mean
    inc = res.certificate.incumbent.states
    true_inc = np.mean([db.mean["dx"][s, t] for s, t in zip(inc, inc[1:] + inc[:1], strict=True)])
    cert = res.certificate
    assert cert.lower <= true_inc <= opt <= cert.upper  # the bracket holds (the database's means as truth)
    # anytime bounds: the build stops at the first batch whose certificate holds, not later
    assert cert.anytime
    closed = [h["lower"] > 0 and h["upper"] - h["lower"] <= tol * h["lower"] for h in res.history]
    assert not any(closed[:-1]) and closed[-1] == cert.certified
    if cert.certified:
        assert true_inc >= (1 - tol) * opt
    assert res.executions < n * n * db.n_repeats  # fewer executions than the exhaustive build
    assert meas.executed().max() <= db.n_repeats


@pytest.fixture
def tiny_robot(user_robot_dir):
    return str(user_robot_dir / "robot.toml")


def test_run_walk_executes_an_arbitrary_walk(tiny_robot):
    cfg = BuildConfig(tiny_robot, "flat", repeats=1, noise=NoiseConfig(False)).to_dict()
    res = run_walk(cfg, [4, 0, 8, 4], 0)
    assert res["start"].tolist() == [4, 0, 8] and res["target"].tolist() == [0, 8, 4]
    assert np.isfinite(res["dx"]).all()
    assert run_walk(cfg, [4, 0, 8, 4], 0)["dx"].tolist() == res["dx"].tolist()  # same walk, same session: same numbers
    with pytest.raises(QlabError):
        run_walk(cfg, [4], 0)


def test_adaptive_build_on_a_tiny_robot_writes_a_partial_database_with_its_certificate(tiny_robot, tmp_path):
    config = BuildConfig(tiny_robot, "flat", repeats=1, noise=NoiseConfig(False))
    acfg = AdaptiveConfig(tolerance=0.3, budget=120, max_repeats=8, unit_length=40)
    res = adaptive_build(config, tmp_path / "db", acfg, workers=1, progress=False, created_utc="2026-01-01T00:00:00Z")
    assert res.path.exists() and 0 < res.executions <= 120
    db = reward_db.read(res.path)
    assert reward_db.verify(res.path).ok
    cert = json.loads(db.attrs["certificate"])
    assert cert["executions"] == res.executions and cert["tolerance"] == 0.3 and cert["confidence"] == 0.95
    assert cert["physical_bound"]["assumption"]
    executed = int(np.isfinite(db.samples["dx"]).sum() + db.samples["failed"].sum())
    assert executed == res.executions
    # the learners' MDP of a partial database: unmeasured transitions are not actions
    mdp = partial_mdp(db)
    assert np.array_equal(mdp.valid, db.count >= 1)
    if res.certificate.incumbent is not None:
        assert max_mean_cycle(mdp).mean >= res.certificate.lower - 1e-9
    # a second run is up to date; `qlab show` prints the certificate
    again = adaptive_build(config, tmp_path / "db", acfg, workers=1, progress=False)
    assert again.skipped
    proc = run_cli("show", res.path)
    assert proc.returncode == 0 and "certificate" in proc.stdout and "executions" in proc.stdout


def test_adaptive_build_resumes_from_its_checkpoint(tiny_robot, tmp_path):
    config = BuildConfig(tiny_robot, "flat", repeats=1, noise=NoiseConfig(False))
    acfg = AdaptiveConfig(tolerance=0.3, budget=120, max_repeats=8, unit_length=20)
    calls = []

    def dying(cfg, walk, session):
        if len(calls) == 3:
            raise RuntimeError("rig unplugged")
        calls.append(session)
        return run_walk(cfg, walk, session)

    with pytest.raises(QlabError, match="checkpointed"):
        adaptive_build(config, tmp_path / "a", acfg, workers=1, progress=False, unit_fn=dying)
    ran = []

    def counting(cfg, walk, session):
        ran.append(session)
        return run_walk(cfg, walk, session)

    res = adaptive_build(config, tmp_path / "a", acfg, workers=1, progress=False, unit_fn=counting)
    assert not set(ran) & set(calls)  # the checkpointed units were not executed again
    ref = adaptive_build(config, tmp_path / "b", acfg, workers=1, progress=False)
    a, b = reward_db.read(res.path), reward_db.read(ref.path)
    assert np.array_equal(a.count, b.count)
    assert np.allclose(a.mean["dx"], b.mean["dx"], equal_nan=True)
    assert res.certificate.to_dict() == ref.certificate.to_dict()


def test_cli_refuses_bad_adaptive_settings(tmp_path):
    for bad in (["--tolerance", "1.5"], ["--tolerance", "0"], ["--confidence", "1"], ["--budget", "0"]):
        proc = run_cli("build", "caterpillar", "--adaptive", *bad, "--out", tmp_path)
        assert_one_line_error(proc)
    assert "0.01" in run_cli("build", "caterpillar", "--adaptive", "--tolerance", "0", "--out", tmp_path).stderr
    assert_one_line_error(run_cli("build", "--preset", "paper", "--adaptive", "--out", tmp_path))
    for stray in (["--budget", "100"], ["--tolerance", "0.1"]):  # adaptive settings without --adaptive
        proc = run_cli("build", "caterpillar", *stray, "--out", tmp_path)
        assert_one_line_error(proc)
        assert "--adaptive" in proc.stderr
    assert not any(tmp_path.iterdir())  # refused before any work


def test_measurements_samples_hold_every_execution():
    m = Measurements(3)
    m.add(
        {
            "start": np.array([0, 1, 0], np.int32),
            "target": np.array([1, 0, 1], np.int32),
            "dx": np.array([1.0, 2.0, 3.0]),
            "dy": np.zeros(3),
            "dyaw": np.zeros(3),
            "tilt": np.zeros(3),
            "steps": np.ones(3, np.int32),
            "flags": np.zeros(3, np.int32),
        }
    )
    s = m.samples()
    assert s["dx"].shape == (2, 3, 3) and s["dx"][:, 0, 1].tolist() == [1.0, 3.0]
    assert s["dx"][0, 1, 0] == 2.0 and math.isnan(s["dx"][1, 1, 0])
    mean, std, count, failed = m.stats()
    assert mean[0, 1] == 2.0 and count[0, 1] == 2 and count[1, 0] == 1 and math.isnan(std[1, 0])


def test_student_t_quantile_matches_tables():
    from qlab.offline.certify import t_quantile

    # two-sided 95 % critical values (any statistics table) and a Bonferroni-extreme one
    for df, want in ((1, 12.7062), (3, 3.1824), (15, 2.1314), (63, 1.9983), (1000, 1.9623)):
        assert t_quantile(0.975, df) == pytest.approx(want, abs=1e-4)
    assert t_quantile(1 - 0.05 / 1250, 15) > normal_quantile(1 - 0.05 / 1250) + 1.0


def test_anytime_errors_sum_over_all_transitions_and_counts_to_the_confidence():
    from qlab.offline.certify import ANYTIME_EXPONENT, ZETA_ANYTIME, anytime_error

    # zeta(1.2) by Euler-Maclaurin from N terms: the constant the errors are divided by
    s, N = ANYTIME_EXPONENT, 10_000
    k = np.arange(1, N, dtype=np.float64)
    zeta = (k**-s).sum() + N ** (1 - s) / (s - 1) + N**-s / 2 + s * N ** (-s - 1) / 12
    assert ZETA_ANYTIME == pytest.approx(zeta, rel=1e-9)
    S2 = 625
    total = S2 * anytime_error(0.95, S2, np.arange(1, 10**6 + 1)).sum()
    assert 0.9 * 0.05 < total <= 0.05  # the tail beyond a million repeats holds the rest
    # an anytime interval is wider than the fixed-count one, and more so at a higher count
    mean = np.array([[np.nan, 5.0], [4.0, np.nan]])
    std = np.array([[np.nan, 1.0], [1.0, np.nan]])
    b = np.full((2, 2), 50.0)
    ratios = []
    for n in (4, 64):
        count = np.array([[0, n], [n, 0]])
        fixed, anytime = edge_bounds(mean, std, count, b), edge_bounds(mean, std, count, b, anytime=True)
        ratios.append(anytime.width[0, 1] / fixed.width[0, 1])
    assert 1 < ratios[0] < ratios[1]


def test_fixed_count_bounds_checked_at_every_count_fail_and_anytime_bounds_do_not():
    # 400 transitions of true mean 0 and unit noise, the bounds checked after every repeat up to
    # 400: "sampling to a foregone conclusion". Fixed-count intervals are crossed in most of 10
    # such builds; anytime ones (valid at every count) in at most one.
    S, N = 20, 400
    ever = {False: 0, True: 0}
    for seed in range(10):
        x = np.random.default_rng(seed).normal(0.0, 1.0, (N, S, S))
        cs, cs2 = np.cumsum(x, 0), np.cumsum(x * x, 0)
        crossed = {False: False, True: False}
        for n in range(2, N + 1):
            m = cs[n - 1] / n
            sd = np.sqrt((cs2[n - 1] - n * m * m) / (n - 1))
            for anytime in (False, True):
                bd = edge_bounds(m, sd, np.full((S, S), n), np.full((S, S), 1e3), anytime=anytime)
                crossed[anytime] |= bool(((bd.lower > 0) | (bd.upper < 0)).any())
        for k in ever:
            ever[k] += crossed[k]
    assert ever[False] >= 3 and ever[True] <= 1


def test_own_spread_uses_student_t_and_few_repeats_the_pooled_normal():
    from qlab.offline.certify import OWN_SPREAD_MIN

    mean = np.full((3, 3), 5.0)
    std = np.full((3, 3), 1.0)
    count = np.full((3, 3), 4)
    count[:] = OWN_SPREAD_MIN  # own spread, Student's t
    count[0, 1] = 2  # fewer than OWN_SPREAD_MIN: pooled spread, normal quantile
    b = np.full((3, 3), 100.0)
    bd = edge_bounds(mean, std, count, b)
    half_own = (bd.upper[1, 2] - bd.lower[1, 2]) / 2
    assert half_own == pytest.approx(bd.t_max * 1.0 / np.sqrt(OWN_SPREAD_MIN))
    assert bd.t_max > bd.z
    half_few = (bd.upper[0, 1] - bd.lower[0, 1]) / 2
    assert half_few == pytest.approx(bd.z * 1.0 / np.sqrt(2))


def _in_context_mean(cycle, truth, context):
    f = list(cycle)
    return float(
        np.mean(
            [
                context.get((f[i - 1], f[i], f[(i + 1) % len(f)]), truth[f[i], f[(i + 1) % len(f)]])
                for i in range(len(f))
            ]
        )
    )


def test_history_aware_loop_values_the_gait_in_the_context_it_runs_in():
    """A robot whose step 1 -> 0 travels 16 mm when entered from 2 and 4 mm from anywhere else.

    Gait 0-1 runs at 7 mm/step; gait 2-1-0, where 1 -> 0 is entered from 2, at 9.33. A first-order
    certificate knows 1 -> 0 from the gait 0-1's laps and certifies 0-1; the history-aware one
    bounds each step in the context it was executed in, finds 2-1-0 and values it in its own
    context, and its bracket holds the best gait's true travel.
    """
    n = 6
    truth = np.full((n, n), -2.0)
    truth[0, 1] = 10.0
    truth[1, 0] = 4.0
    truth[2, 1] = truth[0, 2] = 6.0
    context = {(2, 1, 0): 16.0}
    bound = np.full((n, n), 20.0)
    acfg = AdaptiveConfig(tolerance=0.1, max_repeats=256)
    res, meas = run_loop(n, bound, synthetic_executor(truth, 0.3, 3, context), acfg)
    cert = res.certificate
    best = 28.0 / 3.0
    assert cert.certified and sorted(cert.incumbent.states) == [0, 1, 2]
    assert cert.extra["history"]["steps_in_context"] == 3
    assert abs(cert.incumbent_mean - best) < 0.3  # in context
    assert cert.lower <= best <= cert.upper
    ctx = meas.contexts()
    assert abs(ctx[(2, 1, 0)].mean() - 16.0) < 0.3 and len(ctx[(2, 1, 0)]) >= 16
    # the same robot, first order
    first, meas1 = run_loop(n, bound, synthetic_executor(truth, 0.3, 3, context), replace(acfg, history=False))
    fc = first.certificate
    assert fc.upper < best  # first order, the bracket misses the best gait: 1 -> 0 is known from 0 only
    assert abs(fc.incumbent_mean - _in_context_mean(fc.incumbent.states, truth, context)) < 0.3
    assert res.executions > first.executions  # what knowing the history costs here


def test_pair_bounds_use_each_triple_where_executed_and_the_widened_transition_elsewhere():
    from qlab.measure.adaptive import certify_pairs, context_intervals, pair_bounds

    n = 3
    mean = np.full((n, n), 1.0)
    std = np.full((n, n), 0.1)
    count = np.full((n, n), 32)
    b = edge_bounds(mean, std, count, np.full((n, n), 20.0), anytime=True)
    rng = np.random.default_rng(0)
    ctx = {(2, 0, 1): rng.normal(3.0, 0.1, 16), (1, 0, 1): np.array([-1.0])}
    iv = context_intervals(ctx, b.pooled_std, 0.975, n, np.full((n, n), 20.0))
    pb = pair_bounds(b, iv, mean)
    assert pb.lower[2 * n + 0, 1] == iv[(2, 0, 1)][1] and pb.upper[2 * n + 0, 1] == iv[(2, 0, 1)][2]
    assert pb.executed[2 * n, 1] and pb.executed[1 * n, 1] and not pb.executed[0, 1]
    # the context never executed, (0, 0, 1): the transition's interval widened to both contexts
    assert pb.upper[0, 1] == iv[(2, 0, 1)][2] > 3.0 > b.upper[0, 1]
    assert pb.lower[0, 1] == iv[(1, 0, 1)][1] < -1.0 < b.lower[0, 1]
    assert iv[(1, 0, 1)][2] - iv[(1, 0, 1)][1] > iv[(2, 0, 1)][2] - iv[(2, 0, 1)][1]  # one execution: wider
    assert (pb.lower[:, 2] == b.lower[np.arange(n * n) % n, 2]).all()  # untouched transitions
    cert = certify_pairs(pb, b, tolerance=0.1)
    assert cert.lower <= cert.incumbent_mean <= cert.upper and "history" in cert.extra
