"""The biped and its balance task: robot files, ZMP from the pads, encoding, trials, learning, CLI."""

from __future__ import annotations

import importlib.util
import json
import math
import shutil
import sys

import numpy as np
import pytest
from qlab.errors import QlabError
from qlab.paper import PARK_BIPED
from qlab.seeding import make_rng
from qlab.sim.biped import BipedConfig, BipedWorld, convex_hull, default_biped_dir, load_biped, zmp_from_pads
from qlab.studies.robustness import BIPED_READINGS
from qlab.tasks.balance import encoding as enc
from qlab.tasks.balance.learning import RunConfig, learn_and_test, learning_curve, run_many, summarize
from qlab.tasks.balance.results import read_balance_results, write_balance_results
from qlab.tasks.balance.task import BalanceConfig, BalanceTask, Push, draw_pushes, no_control, resist_push

from tests.conftest import assert_one_line_error, run_cli

G = 9.81


@pytest.fixture(scope="module")
def world():
    with BipedWorld() as w:
        yield w


@pytest.fixture(scope="module")
def task():
    with BalanceTask() as t:
        yield t


def _generator():
    spec = importlib.util.spec_from_file_location("biped_generate", default_biped_dir() / "generate.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


# ------------------------------------------------------------------------------------ robot files


def test_committed_files_are_the_generators_output():
    gen = _generator()
    assert (default_biped_dir() / "biped.urdf").read_text() == gen.urdf()
    assert (default_biped_dir() / "robot.toml").read_text() == gen.description()


def test_urdf_loads_in_yourdfpy_with_12_servos_and_8_pads():
    yourdfpy = pytest.importorskip("yourdfpy")
    robot = yourdfpy.URDF.load(str(default_biped_dir() / "biped.urdf"), build_scene_graph=False, load_meshes=False)
    revolute = [j for j in robot.robot.joints if j.type == "revolute"]
    assert len(revolute) == PARK_BIPED["servos"] == 12
    for j in revolute:
        assert j.limit.lower == pytest.approx(-math.pi / 2, abs=1e-4) and j.limit.upper == pytest.approx(
            math.pi / 2, abs=1e-4
        )
        assert j.limit.effort > 0 and j.limit.velocity > 0
    pads = [lk.name for lk in robot.robot.links if "_pad_" in lk.name]
    assert len(pads) == 2 * PARK_BIPED["pads_per_sole"]
    desc = load_biped()
    assert {j.name for j in revolute} == set(desc.joints)
    assert sum(lk.inertial.mass for lk in robot.robot.links) == pytest.approx(_generator().total_mass())


def test_world_loads_steps_and_stays_finite(world):
    world.reset()
    for _ in range(20):
        world.tick(0.0, 0.0)
    assert world.finite()
    assert world.mass == pytest.approx(_generator().total_mass())
    assert world.link_forces() == 0.0  # only the pads touch the ground
    assert np.abs(world.joint_positions_deg() - np.array(list(load_biped().standing_deg.values()))).max() < 1.0


def test_unknown_key_in_description_is_refused(tmp_path):
    shutil.copy(default_biped_dir() / "biped.urdf", tmp_path)
    text = (default_biped_dir() / "robot.toml").read_text().replace('name = "biped"', 'name = "biped"\ncolour = "red"')
    (tmp_path / "robot.toml").write_text(text)
    with pytest.raises(QlabError, match="unknown key"):
        load_biped(tmp_path)


def test_broken_urdf_is_a_user_error(tmp_path):
    shutil.copy(default_biped_dir() / "robot.toml", tmp_path)
    (tmp_path / "biped.urdf").write_text((default_biped_dir() / "biped.urdf").read_text()[:3000])
    with pytest.raises(QlabError, match="cannot load"):
        BipedWorld(robot=tmp_path)


# ------------------------------------------------------------------------------------ ZMP


def test_eq6_by_hand():
    f = np.array([1.0, 3.0, 0.0, 4.0])
    p = np.array([[0.0, 0.0], [2.0, 0.0], [5.0, 5.0], [0.0, 1.0]])
    np.testing.assert_allclose(zmp_from_pads(f, p), [6.0 / 8.0, 4.0 / 8.0])
    assert zmp_from_pads(np.zeros(4), p) is None


def test_zmp_of_the_robot_standing_still_is_its_com_projection(world):
    world.reset()
    forces = []
    for _ in range(40):
        world.tick(0.0, 0.0)
        forces.append(world.pad_forces())
    f = np.mean(forces[10:], axis=0)  # contact forces jitter from step to step: average 0.6 s
    assert f.sum() == pytest.approx(world.mass * G, rel=0.01)  # the pads carry the weight, N
    z = world.zmp(f)
    com = world.com()
    assert np.abs(z - com[:2]).max() < 1.5e-3  # m
    assert abs(z[1]) < 2e-3  # symmetric robot: the ZMP is between the feet
    hull = world.support_polygon()
    assert hull[:, 1].max() == pytest.approx(0.075, abs=1e-3) and hull[:, 1].min() == pytest.approx(-0.075, abs=1e-3)


@pytest.mark.parametrize("angle", [-6.0, 4.0])
def test_zmp_of_a_robot_leaning_at_a_known_angle(world, angle):
    """Ankle rolls at +angle, hip rolls at -angle: a parallelogram lean; statics says ZMP = COM projection."""
    world.reset()
    for _ in range(int(abs(angle) / 0.5)):  # at the task's speed, 0.5 deg per tick
        world.tick(math.copysign(0.5, angle), 0.0)
    forces = []
    for _ in range(50):
        world.tick(0.0, 0.0)
        forces.append(world.pad_forces())
    assert world.ankle_roll_deg() == pytest.approx(angle, abs=0.2)
    assert abs(world.pelvis_roll_deg()) < 0.1
    z, com = world.zmp(np.mean(forces[20:], axis=0)), world.com()
    assert np.abs(z - com[:2]).max() < 1.5e-3
    z_rel = z[1] - world.pad_positions()[:, 1].mean()  # from the feet's midpoint
    angle = world.ankle_roll_deg()
    # the COM's lateral shift from the kinematics: every link above the ankle swings about the
    # ankle roll axis, so the shift is sum m_i h_i sin(angle) / M (h_i: height above that axis)
    world.reset()
    for _ in range(25):
        world.tick(0.0, 0.0)
    c = world._c
    ankle_z = c.getLinkState(world.body, world._ankle[0])[4][2]
    moments = 0.0
    for lk in range(-1, c.getNumJoints(world.body)):
        m = c.getDynamicsInfo(world.body, lk)[0]
        pos = c.getBasePositionAndOrientation(world.body)[0] if lk < 0 else c.getLinkState(world.body, lk)[0]
        h = pos[2] - ankle_z
        if h > 1e-4:
            moments += m * h
    expected = moments * math.sin(math.radians(angle)) / world.mass
    assert z_rel == pytest.approx(expected, abs=1.5e-3)
    assert np.sign(z_rel) == np.sign(angle)


def test_zmp_under_a_steady_lateral_force(world):
    """Moment balance about the ground: M g (y_zmp - y_com) = F h, h the height the force acts at."""
    world.reset()
    for _ in range(40):
        world.tick(0.0, 1.0)
    z, com, h = world.zmp(), world.com(), world.pelvis_position()[2]
    assert z[1] - com[1] == pytest.approx(1.0 * h / (world.mass * G), rel=0.1)


def test_convex_hull_of_a_square_with_an_inner_point():
    hull = convex_hull(np.array([[0, 0], [1, 0], [1, 1], [0, 1], [0.5, 0.5]]))
    assert len(hull) == 4


# ------------------------------------------------------------------------------------ encoding


def test_encoding_covers_297_states_and_round_trips():
    assert enc.N_STATES == 297 and enc.N_ACTIONS == 3

    def mids(edges):
        e = list(edges)
        return [e[0] - 1.0] + [(a + b) / 2 for a, b in zip(e[:-1], e[1:], strict=True)] + [e[-1] + 1.0]

    seen = set()
    for i, a in enumerate(mids(enc.ANGLE_EDGES_DEG)):
        for j, v in enumerate(mids(enc.VELOCITY_EDGES_DEG)):
            for k, z in enumerate(mids(enc.ZMP_EDGES_MM)):
                s = enc.encode(a, v, z)
                assert enc.decode(s) == (i, j, k)
                lab = enc.bin_labels(s)
                assert lab["angle_deg"][0] <= a < lab["angle_deg"][1]
                assert lab["zmp_y_mm"][0] <= z < lab["zmp_y_mm"][1]
                seen.add(s)
    assert seen == set(range(297))


def test_bin_edges_are_figure_6_and_values_on_an_edge_fall_upwards():
    assert list(enc.ANGLE_EDGES_DEG) == [-10, -6, -3, -1, 1, 3, 6, 10]
    assert list(enc.ZMP_EDGES_MM) == [-70, -45, -25, -12, -4, 4, 12, 25, 45, 70]
    assert enc.decode(enc.encode(1.0, 0.0, 4.0)) == (5, 1, 6)
    assert enc.decode(enc.encode(0.0, 0.5, 0.0)) == (4, 2, 5)
    with pytest.raises(QlabError):
        enc.decode(297)
    with pytest.raises(QlabError):
        enc.encode(float("nan"), 0.0, 0.0)


def test_rewards_of_section_3_2():
    up, stay, down = 0, 1, 2  # +0.5, 0, -0.5 deg per tick
    assert enc.reward(down, 2.0, 30.0, False) == 100.0  # a push to +y is resisted by moving to -y
    assert enc.reward(up, -2.0, 30.0, False) == 100.0
    assert enc.reward(up, 2.0, 30.0, False) == pytest.approx(50.0 / 40.0)
    assert enc.reward(stay, 2.0, -15.0, False) == pytest.approx(50.0 / 25.0)
    assert enc.reward(down, 0.0, 0.0, False) == pytest.approx(5.0)
    assert enc.reward(down, 2.0, 30.0, True) == -100.0


# ------------------------------------------------------------------------------------ trials


PUSHES = [Push(20, 4.0, 1), Push(40, 6.0, -1), Push(60, 5.0, 1)]


@pytest.mark.parametrize("push", PUSHES)
def test_a_push_without_control_fails(task, push):
    res = task.run_trial(push, no_control)
    assert res.failed and res.reason == "zmp"


@pytest.mark.parametrize("push", PUSHES)
def test_a_hand_written_resisting_controller_succeeds(task, push):
    res = task.run_trial(push, resist_push, record=True)
    assert res.success and res.ticks == 200
    assert np.abs(res.trace["zmp_y_mm"]).max() <= task.config.zmp_limit_mm
    assert np.abs(res.trace["push_n"][-20:]).max() == 0.0  # the push was worn down


def test_a_controller_that_always_resists_one_way_hits_the_angle_constraint(task):
    res = task.run_trial(Push(20, 4.0, 1), lambda obs, tick: 2)
    assert res.failed and res.reason == "angle"


@pytest.mark.parametrize("onset", [10, 100])
def test_the_drawn_push_range_is_neither_trivial_nor_impossible_at_both_ends(task, onset):
    """The smallest push drawn topples the robot standing still; the largest is survived by resisting."""
    cfg = task.config
    for side in (1, -1):
        assert task.run_trial(Push(onset, cfg.push_min_n, side), no_control).reason == "zmp"
        assert task.run_trial(Push(onset, cfg.push_max_n, side), resist_push).success


def test_resisted_for_30_ticks_within_the_edges_the_largest_push_is_beyond_the_resisting_controller():
    """Why the study's readings with the limits on the edges and a 30-tick push learn nothing (docs)."""
    size = BalanceConfig().push_max_n
    limits = BIPED_READINGS["failure_limits"]
    edges = BalanceConfig(push_decay_ticks=30, **limits["on the outermost edges"])
    beyond = BalanceConfig(push_decay_ticks=30, **limits["one bin beyond"])
    with BalanceTask(edges) as t:
        assert not t.run_trial(Push(55, size, 1), resist_push).success
    with BalanceTask(beyond) as t:
        assert t.run_trial(Push(55, size, 1), resist_push).success


def test_pushes_are_drawn_in_the_configured_ranges_and_per_seed():
    cfg = BalanceConfig()
    a = draw_pushes(make_rng(5), 50, cfg)
    assert a == draw_pushes(make_rng(5), 50, cfg) != draw_pushes(make_rng(6), 50, cfg)
    assert all(cfg.push_min_n <= p.size_n <= cfg.push_max_n and p.side in (-1, 1) for p in a)
    assert {p.side for p in a} == {-1, 1}


@pytest.mark.parametrize(
    "kwargs",
    [
        {"trial_ticks": 0},
        {"angle_limit_deg": -1.0},
        {"zmp_limit_mm": float("nan")},
        {"push_min_n": 7.0},
        {"push_rise_ticks": 0},
    ],
)
def test_bad_task_config(kwargs):
    with pytest.raises(QlabError):
        BalanceConfig(**kwargs)


def test_bad_physics_config():
    with pytest.raises(QlabError):
        BipedConfig(time_step=0.003)  # 20 ms is not a whole number of 3 ms steps


# ------------------------------------------------------------------------------------ learning


TINY = {"trials": 4, "test_trials": 2}


def test_learning_is_deterministic_per_seed(task):
    cfg = RunConfig(learner="two-mode", **TINY)
    a = learn_and_test(cfg, 3, task=task)
    b = learn_and_test(cfg, 3)  # a fresh world: the same result
    c = learn_and_test(cfg, 4, task=task)
    for k in ("q", "q_total", "learning_ticks", "test_ticks"):
        np.testing.assert_array_equal(a[k], b[k])
    assert not np.array_equal(a["learning_ticks"], c["learning_ticks"]) or not np.array_equal(a["q"], c["q"])
    assert a["q"].shape == (297, 3) and a["q_failure"].shape == (297, 3)
    assert (a["q"] != 0).any()  # it learned something


def test_two_mode_records_failures_and_q_does_not(task):
    a = learn_and_test(RunConfig(learner="two-mode", **TINY), 1, task=task)
    q = learn_and_test(RunConfig(learner="q", **TINY), 1, task=task)
    assert a["learning_failures"].any()
    assert (a["q_failure"] < 0).any() and q["q_failure"] is None
    np.testing.assert_array_equal(q["q"], q["q_total"])


def test_summary_and_curve():
    assert learning_curve(np.array([1, 0, 1, 1, 0]), block=2).tolist() == [1, 2, 0]
    runs = [
        {"learner": "q", "seed": s, "successes": n, "longer_than_100": n + 1, "learning_failures": np.ones(4, np.int8),
         "test_ticks": np.zeros(3), "seconds": 1.0}
        for s, n in ((0, 2), (1, 4))
    ]  # fmt: skip
    s = summarize(runs, block=2)["q"]
    assert s["successes"] == [2, 4] and s["successes_mean"] == 3.0 and s["successes_std"] == pytest.approx(math.sqrt(2))
    assert s["learning_curve_mean"] == [2.0, 2.0]


def test_bad_run_configs():
    for kwargs in ({"learner": "sarsa"}, {"trials": 0}, {"test_trials": 10**9}, {"tau": 0.0}):
        with pytest.raises(QlabError):
            RunConfig(**kwargs)


def test_results_round_trip_and_fingerprint(tmp_path, task):
    runs = run_many([RunConfig(learner="two-mode", **TINY)], [0], record_test=0)
    path = write_balance_results(tmp_path / "r.h5", runs, {"x": 1}, "qlab balance --trials 4")
    back = read_balance_results(path)
    np.testing.assert_array_equal(back["runs"][0]["q_total"], runs[0]["q_total"])
    assert back["runs"][0]["successes"] == runs[0]["successes"]
    assert back["trace"]["push"] == runs[0]["trace"]["push"]
    assert back["command"] == "qlab balance --trials 4"
    import h5py

    with h5py.File(path, "r+") as f:  # tamper with the data: fletcher32 still fine, the fingerprint not
        del f["runs/0/q"]
        f["runs/0"].create_dataset("q", data=np.zeros((297, 3)), fletcher32=True, chunks=True)
    with pytest.raises(QlabError):
        read_balance_results(path)


def test_per_seed_files_merge_into_the_single_calls_content(tmp_path):
    from qlab.tasks.balance.results import merge_balance_results

    cfgs = [RunConfig(learner=ln, **TINY) for ln in ("q", "q", "two-mode", "two-mode")]
    whole = write_balance_results(tmp_path / "all.h5", run_many(cfgs, [0, 1, 0, 1], record_test=0), {}, "c")
    parts = []
    for s in (1, 0):
        runs = run_many([RunConfig(learner="q", **TINY), RunConfig(learner="two-mode", **TINY)], [s, s], record_test=0)
        parts.append(write_balance_results(tmp_path / f"s{s}.h5", runs, {}, "c"))
    merged = merge_balance_results(parts, tmp_path / "merged.h5", "c")
    assert read_balance_results(merged)["content_sha256"] == read_balance_results(whole)["content_sha256"]
    with pytest.raises(QlabError):
        merge_balance_results([parts[0], parts[0]], tmp_path / "twice.h5", "c")
    # a file older than a setting (it does not record the step length's reading) merges with a newer one at its
    # default, and not with one at another value
    runs = run_many([RunConfig(learner="q", **TINY)], [2], record_test=0)
    cfg = RunConfig(**TINY).to_dict()
    old = write_balance_results(tmp_path / "old.h5", runs, {k: v for k, v in cfg.items() if k != "step_length"}, "c")
    runs3 = run_many([RunConfig(learner="q", **TINY)], [3], record_test=0)
    new = write_balance_results(tmp_path / "new.h5", runs3, cfg, "c")
    assert len(read_balance_results(merge_balance_results([old, new], tmp_path / "on.h5", "c"))["runs"]) == 2
    other = write_balance_results(tmp_path / "other.h5", runs3, {**cfg, "step_length": "m/c"}, "c")
    with pytest.raises(QlabError, match="other settings"):
        merge_balance_results([old, other], tmp_path / "no.h5", "c")


# ------------------------------------------------------------------------------------ analysis


def _fake_runs(q, tm, n=80):
    runs = []
    for ln, vals in (("q", q), ("two-mode", tm)):
        for s, v in enumerate(vals):
            runs.append(
                {"learner": ln, "seed": s, "successes": v, "longer_than_100": min(n, v + 10),
                 "learning_failures": np.r_[np.ones(50), np.zeros(50)].astype(np.int8), "test_ticks": np.zeros(n)}
            )  # fmt: skip
    return runs


def test_shipped_preset_matches_its_fingerprint_and_settings():
    from qlab.analysis.balance import PRESET_COMMAND, load_results, success_table

    res = load_results()  # recomputes the content fingerprint and compares it with the pinned one
    assert res["command"] == PRESET_COMMAND
    assert len(res["runs"]) == 80 and {r["learner"] for r in res["runs"]} == {"q", "two-mode"}  # 40 paired seeds
    for r in res["runs"]:
        assert r["learning_failures"].size == 800 and r["test_ticks"].size == 80 and r["trace"] is not None
        assert r["successes"] == int((r["test_failed"] == 0).sum())
    assert res["config"]["alpha"] == 0.1 and res["config"]["c"] == 4 and res["config"]["tau"] == 10.0
    assert [row["runs"] for row in success_table(res["runs"])] == [40, 40]
    from qlab.analysis.balance import pick_trace

    tr = pick_trace(res["runs"])
    assert tr is not None and (not tr["failed"] or all(r["trace"]["failed"] for r in res["runs"]))
    with pytest.raises(QlabError):
        load_results(expect_sha256="0" * 64)


def test_every_point_of_the_tau_grid_is_shipped_with_its_fingerprint_command_and_seeds(monkeypatch, tmp_path):
    from qlab.analysis import balance as B

    assert B.TAU_DEFAULT in B.TAU_GRID and set(B.TAU_SHA256) == set(B.TAU_GRID) - {B.TAU_DEFAULT}
    for tau in B.TAU_SHA256:
        res = B.load_results(B.tau_preset(tau), expect_sha256=B.TAU_SHA256[tau])
        assert res["command"] == B.tau_command(tau) and res["config"]["tau"] == tau
        assert sorted((r["learner"], int(r["seed"])) for r in res["runs"]) == sorted(
            (ln, s) for ln in ("q", "two-mode") for s in range(B.TAU_SEEDS)
        )
    rows = B.tau_sensitivity(B.load_results()["runs"], null=50, bootstrap=50)
    assert [r["tau"] for r in rows] == list(B.TAU_GRID) and all(r["seeds"] == B.TAU_SEEDS for r in rows)
    verdicts = {c["verdict"] for r in rows for c in r["claims"].values()}
    assert verdicts <= {"reproduced", "not reproduced", "inconclusive"}
    # a point whose file is not there is a row that says how to build it, not a verdict
    monkeypatch.setattr(B, "tau_preset", lambda tau: tmp_path / f"none-{tau:g}.h5")
    missing = [r for r in B.tau_sensitivity(B.load_results()["runs"], null=20, bootstrap=20) if "missing" in r]
    assert [r["tau"] for r in missing] == [t for t in B.TAU_GRID if t != B.TAU_DEFAULT]
    assert all(r["missing"] == B.tau_command(r["tau"]) for r in missing)


def test_claim_holds_on_a_clear_signal_and_fails_on_the_reverse():
    from qlab.analysis.balance import claims

    good = {c.key: c for c in claims(_fake_runs([18, 20, 19, 17, 21], [33, 30, 35, 31, 34]), null=100, bootstrap=50)}
    c = good["biped.two_mode_more_successes"]
    assert c.verdict == "reproduced" and c.null_pass_rate <= 0.05 and c.confidence >= 0.9
    bad = {c.key: c for c in claims(_fake_runs([33, 30, 35, 31, 34], [18, 20, 19, 17, 21]), null=100, bootstrap=50)}
    assert bad["biped.two_mode_more_successes"].verdict == "not reproduced"


def test_claim_null_control_passes_rarely_on_data_without_signal():
    from qlab.analysis.balance import RULES, null_draws, paired

    rng = np.random.default_rng(0)
    passes = 0
    for _ in range(100):  # both learners from one distribution: the rule must rarely hold
        ev = paired(_fake_runs(list(rng.integers(15, 35, 5)), list(rng.integers(15, 35, 5))))
        passes += RULES["successes"].test(ev).holds
    assert passes <= 10
    ev = paired(_fake_runs([18, 20, 19, 17, 21], [33, 30, 35, 31, 34]))
    rate = np.mean([RULES["successes"].test(d).holds for d in null_draws(ev, 200)])
    assert rate <= 0.06


def test_paired_p_value_by_hand():
    from qlab.analysis.balance import paired_p_value

    assert paired_p_value([1, 1, 1, 1, 1]) == pytest.approx(1 / 32)
    assert paired_p_value([-1, -1]) == 1.0


def test_success_table_plots_and_frames(task):
    from qlab.analysis.balance import plot_learning_curves, plot_successes, success_table, trial_frames

    runs = _fake_runs([18, 20], [30, 34])
    rows = success_table(runs)
    assert rows[0]["paper_successes"] == 19 and rows[1]["paper_successes"] == 33
    assert rows[1]["successes"]["mean"] == 32.0 and rows[1]["successes"]["per_run"] == [30, 34]
    assert plot_successes(runs).axes and plot_learning_curves(runs).axes
    tr = task.run_trial(Push(10, 4.0, -1), resist_push, record=True).trace
    frames = trial_frames({k: v[:12] for k, v in tr.items()}, every=4)
    assert len(frames) == 3 and frames[0].ndim == 3 and frames[0].dtype == np.uint8
    assert not np.array_equal(frames[0], frames[-1])


# ------------------------------------------------------------------------------------ Gymnasium


def test_gymnasium_env():
    import gymnasium as gym
    from qlab.tasks.balance.env import ENV_ID, register_envs

    register_envs()
    env = gym.make(ENV_ID, seed=2)
    try:
        s, info = env.reset(seed=2)
        assert env.observation_space.n == 297 and env.action_space.n == 3
        assert 0 <= s < 297 and "push" in info
        total, steps, done = 0.0, 0, False
        while not done:
            s, r, term, trunc, info = env.step(1)
            total += r
            steps += 1
            done = term or trunc
        assert term and info["reason"] == "zmp"  # standing still under the push fails, as the task's own trial
        env.reset(seed=2)
        steps2 = 0
        while True:
            *_, term, trunc, _ = env.step(1)
            steps2 += 1
            if term or trunc:
                break
        assert steps2 == steps  # same seed, same push, same trial
    finally:
        env.close()


# ------------------------------------------------------------------------------------ CLI


def test_cli_json_out_and_gif(tmp_path):
    out, gif = tmp_path / "b.h5", tmp_path / "b.gif"
    proc = run_cli("balance", "--trials", 3, "--test-trials", 2, "--json", "--out", out, "--gif", gif)
    assert proc.returncode == 0, proc.stderr
    d = json.loads(proc.stdout)
    for learner in ("q", "two-mode"):
        s = d["learners"][learner]
        assert 0 <= s["successes_mean"] <= 2 and len(s["learning_curve"][0]) == 1
        assert {"successes_std", "longer_than_100_std", "longer_than_100"} <= set(s)
    assert d["paper"]["two-mode"]["successes"] == 33
    assert len(read_balance_results(out)["runs"]) == 2
    from PIL import Image

    assert Image.open(gif).n_frames >= 2


@pytest.mark.parametrize(
    "args",
    [
        ("--learner", "sarsa"),
        ("--trials", "0"),
        ("--trials", "1000000000"),
        ("--test-trials", "-3"),
        ("--runs", "0"),
        ("--seed", "-1"),
        ("--push-n", "5,3"),
        ("--push-n", "nan,4"),
        ("--push-n", "3.5"),
        ("--push-decay", "0"),
        ("--angle-limit", "inf"),
        ("--zmp-limit", "-2"),
    ],
)
def test_cli_bad_input_is_one_line(args):
    assert_one_line_error(run_cli("balance", *args))


def test_cli_reading_options_run_the_studys_reading(tmp_path):
    """--angle-limit/--zmp-limit/--push-decay/--push-n give the task the study's reading names; the command says so."""
    reading = BIPED_READINGS["failure_limits"]["one bin beyond"] | BIPED_READINGS["push_decay"]["30 ticks"]
    task = BalanceConfig(**reading, push_min_n=3.5, push_max_n=5.0)
    out = tmp_path / "r.h5"
    proc = run_cli(
        "balance", "--learner", "q", "--trials", 6, "--test-trials", 3, "--runs", 2, "--seed", 4, "--out", out,
        "--angle-limit", reading["angle_limit_deg"], "--zmp-limit", reading["zmp_limit_mm"],
        "--push-decay", reading["push_decay_ticks"], "--push-n", "3.5,5",
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    got = read_balance_results(out)
    assert got["config"]["task"] == task.to_dict()
    assert got["command"].endswith("--push-n 3.5,5 --push-decay 30 --angle-limit 14 --zmp-limit 95")
    want = run_many([RunConfig(learner="q", trials=6, test_trials=3, task=task)] * 2, [4, 5], record_test=0)
    default = run_many([RunConfig(learner="q", trials=6, test_trials=3)] * 2, [4, 5], record_test=0)
    for g, w, d in zip(got["runs"], want, default, strict=True):
        assert np.array_equal(g["learning_ticks"], w["learning_ticks"])
        assert np.array_equal(g["test_ticks"], w["test_ticks"])
        assert not np.array_equal(g["learning_ticks"], d["learning_ticks"])  # the options took effect


def test_cli_broken_urdf_is_one_line(tmp_path):
    shutil.copy(default_biped_dir() / "robot.toml", tmp_path)
    (tmp_path / "biped.urdf").write_text("<robot name='x'><link name='a'><inertial><mass value='oops'")
    assert_one_line_error(run_cli("balance", "--robot", tmp_path, "--trials", 2, "--test-trials", 1))


def test_cli_help_has_an_example():
    proc = run_cli("balance", "--help")
    assert proc.returncode == 0 and "example:" in proc.stdout and "[Park 2004]" in proc.stdout


def test_runs_on_a_local_pool_are_the_runs_of_one_process(tmp_path):
    """The same seeds give the same content whatever the number of workers (and the trials are all counted)."""
    cfgs = [RunConfig(learner=ln, **TINY) for ln in ("q", "q", "two-mode", "two-mode")]
    counted = []
    one = write_balance_results(tmp_path / "one.h5", run_many(cfgs, [0, 1, 0, 1], record_test=0), {}, "c")
    two = run_many(cfgs, [0, 1, 0, 1], workers=2, record_test=0, progress=counted.append)
    assert [r["learner"] for r in two] == ["q", "q", "two-mode", "two-mode"]
    assert [r["seed"] for r in two] == [0, 1, 0, 1]
    assert sum(counted) == 4 * (TINY["trials"] + TINY["test_trials"])
    pooled = write_balance_results(tmp_path / "two.h5", two, {}, "c")
    assert read_balance_results(pooled)["content_sha256"] == read_balance_results(one)["content_sha256"]


if __name__ == "__main__":  # pragma: no cover
    sys.exit(pytest.main([__file__, "-q"]))
