"""The lamp robot of [Lamp robot]: scene and sonar, Table 1 and 2, learning, subsumption, CLI, claims."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
from qlab.errors import QlabError
from qlab.seeding import make_rng
from qlab.sim.lamp import DESK_TOP_Z, OBJECT_SIZE, PERSON_BODY, LampScene, default_lamp_dir, load_lamp_description
from qlab.tasks.lamp import rewards, spaces
from qlab.tasks.lamp.backends import DatabaseBackend, LampDatabase, SceneBackend, build_database
from qlab.tasks.lamp.behaviours import BEHAVIOURS, Coordinator, Percept, run_timeline
from qlab.tasks.lamp.learning import THRESHOLD, converged_at, goal_rate, learn, perturbation
from qlab.tasks.lamp.scenarios import Tick, database_configurations, demo_timeline

from tests.conftest import assert_one_line_error, run_cli

STARTS = [(i, j) for i in range(0, 10, 3) for j in range(0, 10, 3)]  # 16 starts over the posture grid


@pytest.fixture(scope="module")
def scene():
    s = LampScene()
    yield s
    s.close()


@pytest.fixture(scope="module")
def db():
    return build_database(database_configurations(), repeats=4, seed=0)


@pytest.fixture(scope="module")
def learned(db):
    return {b: learn(DatabaseBackend(db, noise_rng=make_rng(1)), b, scenarios=2000, seed=0).q for b in rewards.LEARNED}


# ---------------------------------------------------------------- robot and scene
def test_lamp_urdf_and_description_load():
    d = load_lamp_description()
    assert d.urdf_path.is_file() and d.min_cm == 3.0 and d.max_cm == 300.0
    assert d.stall_torque_nm == pytest.approx(0.98)


def test_lamp_urdf_loads_with_yourdfpy():
    import yourdfpy

    model = yourdfpy.URDF.load(str(load_lamp_description().urdf_path), load_meshes=False)
    assert set(model.actuated_joint_names) == {"shoulder", "head"}
    for name in ("shoulder", "head"):
        limit = model.joint_map[name].limit
        assert (limit.lower, limit.upper) == (0.0, pytest.approx(np.pi))


def test_servos_reach_one_bin_per_tick(scene):
    scene.place_person(None)
    scene.place_object(None)
    for sh, hd in [(0, 0), (4, 9), (9, 5)]:
        scene.set_posture(spaces.bin_centre_deg(sh), spaces.bin_centre_deg(hd))
        for a in range(4):
            targets, _ = spaces.apply_action((sh, hd), False, a)
            scene.set_posture(spaces.bin_centre_deg(sh), spaces.bin_centre_deg(hd))
            scene.command(spaces.bin_centre_deg(targets[0]), spaces.bin_centre_deg(targets[1]))
            scene.tick()
            got = scene.angles_deg()
            assert all(np.isfinite(got))
            assert tuple(spaces.angle_bin(x) for x in got) == targets


def test_sonar_reads_a_placed_object_within_its_accuracy(scene):
    """Beam straight down (shoulder 81, head 9 deg) over an object on the desk."""
    scene.place_person(None)
    scene.set_posture(81.0, 9.0)
    pos, _ = scene.sensor_pose()
    assert scene.beam_elevation_deg() == pytest.approx(-90.0, abs=0.5)
    scene.place_object((pos[0] * 100, 0.0))
    truth = (pos[2] - (DESK_TOP_Z + OBJECT_SIZE[2])) * 100
    rng = make_rng(3)
    reads = np.array([scene.sensor_cm(rng) for _ in range(50)])
    assert np.all(np.abs(reads - truth) <= 3 * scene.description.noise_sd_cm + scene.description.resolution_cm)
    assert abs(reads.mean() - truth) < 1.0
    scene.place_object(None)
    desk = (pos[2] - DESK_TOP_Z) * 100  # without the object the desk answers, farther
    assert scene.sensor_cm(None) == pytest.approx(desk, abs=1.0)


@pytest.mark.parametrize("person_cm", [80.0, 150.0, 250.0])
def test_sonar_reads_the_person(scene, person_cm):
    scene.place_object(None)
    scene.set_posture(90.0, 90.0)  # beam horizontal, forward
    pos, _ = scene.sensor_pose()
    scene.place_person(person_cm)
    truth = person_cm - PERSON_BODY[0] / 2 * 100 - pos[0] * 100
    reading = scene.sensor_cm(make_rng(0))
    assert reading == pytest.approx(truth, abs=4.0)


def test_sonar_sees_nothing_beyond_3_m(scene):
    scene.place_object(None)
    scene.set_posture(90.0, 90.0)
    scene.place_person(350.0)  # front of the person about 3.16 m from the sensor
    assert scene.echo_m() is None
    assert all(scene.sensor_cm(make_rng(k)) is None for k in range(10))
    scene.place_person(None)
    assert scene.sensor_cm(make_rng(0)) is None


def test_person_and_object_placement_is_checked(scene):
    with pytest.raises(QlabError):
        scene.place_person(20.0)  # inside the desk
    with pytest.raises(QlabError):
        scene.place_object((200.0, 0.0))  # off the desk


# ---------------------------------------------------------------- Table 1 and 2
def test_state_encoding_round_trips_over_1000_states():
    seen = set()
    for s in range(spaces.N_STATES):
        sh, hd, d = spaces.decode(s)
        assert spaces.encode(sh, hd, d) == s
        assert spaces.angle_bin(spaces.bin_centre_deg(sh)) == sh
        assert spaces.distance_bin((d + 0.5) * spaces.BIN_CM) == d
        seen.add((sh, hd, d))
    assert len(seen) == 1000 == spaces.N_STATES
    assert spaces.distance_bin(None) == 9 and spaces.distance_bin(3.0) == 0 and spaces.distance_bin(300.0) == 9
    assert spaces.angle_bin(0.0) == 0 and spaces.angle_bin(180.0) == 9
    with pytest.raises(QlabError):
        spaces.decode(1000)


def test_table2_reading_goals_and_best_rewards():
    assert rewards.goal_posture("person") == (4, 9, None)
    assert rewards.goal_posture("light") == (4, 0, True)
    assert rewards.best_reward("light") == pytest.approx(2.0)  # the value the paper's Fig. 8 reaches
    assert rewards.reward("light", 4, 0, False) == pytest.approx(1.0)
    assert rewards.best_reward("person") == pytest.approx(2.5)
    with pytest.raises(QlabError):
        rewards.reward("dance", 0, 0, False)


def test_goal_postures_face_the_person_and_the_desk(scene):
    """The reading produces Fig. 4 and 5: at the person goal the sonar sees the person at 50 cm,
    at the light goal the beam points down onto the object on the desk."""
    scene.place_object(None)
    scene.place_person(50.0)
    sh, hd, _ = rewards.goal_posture("person")
    scene.set_posture(spaces.bin_centre_deg(sh), spaces.bin_centre_deg(hd))
    assert scene.beam_elevation_deg() > 30
    assert scene.sensor_cm(None) == pytest.approx(43.0, abs=5.0)
    scene.place_person(None)
    assert scene.sensor_cm(None) is None  # it was the person
    scene.place_object((20.0, 0.0))
    sh, hd, _ = rewards.goal_posture("light")
    scene.set_posture(spaces.bin_centre_deg(sh), spaces.bin_centre_deg(hd))
    assert scene.beam_elevation_deg() < -60
    assert scene.sensor_cm(None) < 30.0
    scene.place_object(None)


# ---------------------------------------------------------------- learning
def test_learned_behaviours_reach_their_goal_where_random_does_not(db, learned, scene):
    for b in rewards.LEARNED:
        g_db = goal_rate(DatabaseBackend(db, noise_rng=make_rng(5)), b, learned[b], STARTS)
        r_db = goal_rate(DatabaseBackend(db, noise_rng=make_rng(5)), b, None, STARTS, seed=4)
        assert g_db >= 0.8, (b, g_db)
        assert r_db <= 0.1, (b, r_db)
    # and in the PyBullet scene itself, a few starts
    be = SceneBackend(scene, noise_rng=make_rng(9))
    starts = [(0, 0), (9, 9), (2, 7), (8, 1)]
    for b in rewards.LEARNED:
        assert goal_rate(be, b, learned[b], starts) >= 0.75
        assert goal_rate(be, b, None, starts, seed=2) <= 0.25


def test_learning_is_deterministic_per_seed(db, scene):
    a = learn(DatabaseBackend(db, noise_rng=make_rng(1)), "light", scenarios=30, seed=5)
    b = learn(DatabaseBackend(db, noise_rng=make_rng(1)), "light", scenarios=30, seed=5)
    c = learn(DatabaseBackend(db, noise_rng=make_rng(1)), "light", scenarios=30, seed=6)
    assert np.array_equal(a.q, b.q) and np.array_equal(a.accumulated, b.accumulated)
    assert not np.array_equal(a.q, c.q)
    on1 = learn(SceneBackend(scene, noise_rng=make_rng(2)), "person", scenarios=3, seed=1)
    on2 = learn(SceneBackend(scene, noise_rng=make_rng(2)), "person", scenarios=3, seed=1)
    assert np.array_equal(on1.q, on2.q)


def test_convergence_uses_the_shared_criterion():
    acc = np.concatenate([np.linspace(0, -2000, 50), np.full(30, -2000.0)])
    p = perturbation(acc)
    assert np.isnan(p[0])
    assert converged_at(p, THRESHOLD) == 70  # scenario 51 is the first flat change, 70 the 20th in a row
    assert converged_at(p[:60], THRESHOLD) is None


def test_stop_when_converged_stops_at_the_full_runs_convergence(db):
    full = learn(DatabaseBackend(db, noise_rng=make_rng(1)), "person", scenarios=400, seed=3)
    assert full.converged is not None
    early = learn(DatabaseBackend(db, noise_rng=make_rng(1)), "person", scenarios=400, seed=3, stop_when_converged=True)
    assert early.converged == full.converged == early.scenarios


def test_database_round_trips(db, tmp_path):
    p = db.save(tmp_path / "lamp-db.npz")
    back = LampDatabase.load(p)
    assert np.array_equal(back.next_posture, db.next_posture)
    assert np.array_equal(back.readings, db.readings, equal_nan=True)
    (tmp_path / "junk.npz").write_bytes(b"not a database")
    with pytest.raises(QlabError):
        LampDatabase.load(tmp_path / "junk.npz")
    with pytest.raises(QlabError):
        DatabaseBackend(db, noise_rng=make_rng(0)).begin(Tick(person_cm=123.0), (0, 0))


# ---------------------------------------------------------------- subsumption
def _percept(person=None, obj=None, stop=False):
    return Percept(Tick(person, obj, stop), 4, 4, None, False)


@pytest.mark.parametrize(
    ("person", "obj", "stop", "winner"),
    [
        (None, None, False, "ready"),
        (250.0, None, False, "ready"),
        (200.0, None, False, "person"),
        (50.0, None, False, "person"),
        (None, (20.0, 0.0), False, "light"),
        (50.0, (20.0, 0.0), False, "light"),
        (50.0, (40.0, 0.0), False, "person"),
        (50.0, (20.0, 0.0), True, "stop"),
        (None, None, True, "stop"),
    ],
)
def test_coordinator_priority(person, obj, stop, winner):
    q = {b: np.zeros((1000, 6)) for b in rewards.LEARNED}
    assert Coordinator(q).decide(_percept(person, obj, stop))[0] == winner
    assert [b.level for b in BEHAVIOURS.values()] == [0, 1, 2, 3]


def test_coordinator_tick_by_tick_in_the_scripted_scene(db, learned):
    records = run_timeline(DatabaseBackend(db, noise_rng=make_rng(0)), Coordinator(learned), _demo_in_db())
    want = ["ready"] * 18 + ["person"] * 22
    assert [r.winner for r in records] == want
    last = records[-1]
    assert (spaces.angle_bin(last.shoulder_deg), spaces.angle_bin(last.head_deg)) == (4, 9)


def _demo_in_db():
    """The demo's first 40 ticks with the person positions the learning database knows."""
    from qlab.tasks.lamp.scenarios import Timeline

    ticks = []
    for t in range(41):
        person = None if t < 18 else max(50.0, 200.0 - 10.0 * (t - 18))
        ticks.append(Tick(person_cm=person))
    return Timeline("demo-db", tuple(ticks))


def test_demo_run_in_the_scene_shows_every_layer(learned):
    from qlab.tasks.lamp.demo import run_demo

    records, frames = run_demo(learned, render=False)
    winners = [r.winner for r in records]
    assert winners[:8] == ["ready"] * 8
    assert winners[18:52] == ["person"] * 34
    assert winners[52:80] == ["light"] * 28
    assert winners[80:88] == ["stop"] * 8
    lit = [r for r in records[52:80] if r.light]
    assert lit, "the light never came on while the light layer acted"
    assert records[79].light and spaces.angle_bin(records[79].head_deg) == 0
    assert frames == []
    assert len(demo_timeline().ticks) == 97


# ---------------------------------------------------------------- gym env
def test_gym_env_is_seeded():
    import gymnasium as gym
    from qlab.tasks.lamp.env import register_lamp_env

    register_lamp_env()
    register_lamp_env()
    env = gym.make("qlab/Lamp-v0", behaviour="light")
    try:
        runs = []
        for _ in range(2):
            s, info = env.reset(seed=11)
            traj = [s]
            for a in [0, 3, 4, 2, 5]:
                s, r, term, trunc, info = env.step(a)
                traj.append((s, r))
            runs.append(traj)
        assert runs[0] == runs[1]
        assert env.observation_space.n == 1000 and env.action_space.n == 6
    finally:
        env.close()


# ---------------------------------------------------------------- bad input
def test_broken_lamp_description_and_urdf(tmp_path):
    bad = tmp_path / "lamp"
    shutil.copytree(default_lamp_dir(), bad)
    (bad / "lamp.urdf").write_text("<robot name='lamp'><link name='base'>")
    with pytest.raises(QlabError, match="broken"):
        load_lamp_description(bad)
    shutil.copy(default_lamp_dir() / "lamp.urdf", bad / "lamp.urdf")
    (bad / "robot.toml").write_text((default_lamp_dir() / "robot.toml").read_text() + "\nwobble = 1\n")
    with pytest.raises(QlabError, match="unknown key"):
        load_lamp_description(bad)


@pytest.mark.parametrize(
    "args",
    [
        ["lamp", "learn", "--behaviour", "dance"],
        ["lamp", "learn", "--alpha", "0"],
        ["lamp", "learn", "--alpha", "1.5"],
        ["lamp", "sweep", "--alphas", "0.5,2"],
        ["lamp", "sweep", "--behaviour", "all"],
        ["lamp", "run", "--q", "/nonexistent/q.npz"],
    ],
)
def test_cli_bad_input_is_one_line(args):
    assert_one_line_error(run_cli(*args))


def test_cli_broken_urdf_is_one_line(tmp_path):
    bad = tmp_path / "lamp"
    shutil.copytree(default_lamp_dir(), bad)
    (bad / "lamp.urdf").write_text("<robot name='lamp'><link name='base'>")
    assert_one_line_error(run_cli("lamp", "run", "--lamp", bad))


def test_cli_learn_and_run(tmp_path):
    q = tmp_path / "q.npz"
    proc = run_cli("lamp", "learn", "--behaviour", "all", "--scenarios", "30", "--out", q, "--json")
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    assert set(out["behaviours"]) == {"person", "light"} and q.is_file()
    gif = tmp_path / "lamp.gif"
    proc = run_cli("lamp", "run", "--q", q, "--gif", gif, "--json")
    assert proc.returncode == 0, proc.stderr
    ticks = json.loads(proc.stdout)["ticks"]
    assert len(ticks) == 96 and {t["winner"] for t in ticks} == {"ready", "person", "light", "stop"}
    assert gif.stat().st_size > 10_000
    help_text = run_cli("lamp", "learn", "--help").stdout
    assert "qlab lamp learn" in help_text and "seed 00" not in help_text


# ---------------------------------------------------------------- claims
def _sweep(medians, spread=10.0):
    return {
        "per_alpha": [
            {"alpha": a, "median": m, "q1": m - spread, "q3": m + spread, "scenarios": [m]}
            for a, m in zip((0.25, 0.5, 0.75, 1.0), medians, strict=True)
        ],
        "max_scenarios": 1000,
        "behaviour": "person",
        "seeds": 1,
    }


def test_claim_fastest_rate_passes_and_fails():
    from qlab.analysis.lamp import claim_fastest_rate

    assert claim_fastest_rate(_sweep([200, 100, 150, 300]))["verdict"] == "reproduced"
    assert claim_fastest_rate(_sweep([100, 200, 150, 300]))["verdict"] == "not reproduced"
    assert claim_fastest_rate(_sweep([100, 105, 150, 300]))["verdict"] == "partly"


def test_claim_fastest_rate_null_control():
    """Medians that carry no signal: 0.5 wins about a quarter of the time, not more."""
    from qlab.analysis.lamp import claim_fastest_rate

    rng = make_rng(0)
    wins = sum(
        claim_fastest_rate(_sweep(list(rng.normal(200, 30, 4)), 0.0))["verdict"] == "reproduced" for _ in range(400)
    )
    assert 0.18 <= wins / 400 <= 0.32


def _run(reward_blocks, pert, acc, converged):
    return {
        "behaviour": "light",
        "reward_per_10": list(reward_blocks),
        "perturbation": [None] + list(pert),
        "accumulated": list(acc),
        "converged": converged,
    }


def test_learning_claims_pass_on_learning_and_fail_on_noise():
    from qlab.analysis.lamp import claim_perturbation_falls, claim_q_stabilises, claim_reward_rises

    n = 300
    learning = _run(
        np.concatenate([np.linspace(-1, 2, 10), np.full(20, 2.0)]),
        np.geomspace(1e-2, 1e-5, n - 1),
        100 * (1 - np.exp(-np.arange(n) / 20)),
        150,
    )
    assert claim_reward_rises(learning)["verdict"] == "reproduced"
    assert claim_perturbation_falls(learning)["verdict"] == "reproduced"
    assert claim_q_stabilises(learning)["verdict"] == "reproduced"
    rng = make_rng(1)
    passes = 0
    for _ in range(100):
        noise = _run(rng.normal(0, 0.3, 30), np.abs(rng.normal(0, 1e-3, n - 1)), np.cumsum(rng.normal(0, 1, n)), None)
        passes += claim_reward_rises(noise)["verdict"] != "not reproduced"
        passes += claim_perturbation_falls(noise)["verdict"] != "not reproduced"
        passes += claim_q_stabilises(noise)["verdict"] != "not reproduced"
    assert passes <= 5


def test_plots_return_figures(db):
    from qlab.analysis.lamp import plot_learning, plot_sweep

    r = learn(DatabaseBackend(db, noise_rng=make_rng(1)), "person", scenarios=40, seed=0).to_dict()
    fig = plot_learning({"behaviours": {"person": r}})
    assert len(fig.axes) == 3
    fig = plot_sweep(_sweep([200, 100, 150, 300]))
    assert fig.axes


def test_render_and_beam_projection(scene):
    scene.set_posture(81.0, 9.0)
    img = scene.render(160, 120)
    assert img.shape == (120, 160, 3) and img.dtype == np.uint8 and img.std() > 0
    px = scene.project(scene.beam_points(0.3), 160, 120)
    assert px.shape == (3, 2) and np.all(np.isfinite(px))
    assert px[1:, 1].mean() > px[0, 1]  # the beam points down: its ends lie lower in the image


def test_study_database_only_and_claims(db):
    from qlab.analysis.lamp import claims
    from qlab.tasks.lamp.study import learn_behaviours

    out = learn_behaviours(["light"], ["database"], scenarios=40, db=db)
    d = out["behaviours"]["light"]["database"]
    assert 0.0 <= d["goal_rate"] <= 1.0 and d["random_goal_rate"] <= 0.2
    assert out["q"]["light"]["database"].shape == (1000, 6)
    json.dumps(d)
    verdicts = claims({"behaviours": {"light": d}})
    assert [c["section"].split()[0:2] for c in verdicts] == [["[Lamp", "robot]"]] * 4
    assert all(c["verdict"] in ("reproduced", "partly", "not reproduced") for c in verdicts)
    with pytest.raises(QlabError):
        learn_behaviours(["light"], ["telepathy"], scenarios=1, db=db)


def test_sweep_is_deterministic_and_judges_convergence(db):
    from qlab.tasks.lamp.learning import sweep

    a = sweep(db, "person", alphas=(0.5, 1.0), seeds=2, max_scenarios=120, seed=3)
    b = sweep(db, "person", alphas=(0.5, 1.0), seeds=2, max_scenarios=120, seed=3)
    a.pop("wall_s"), b.pop("wall_s")
    timing = ("wall_s", "cpu_s")
    assert {k: v for k, v in a.items() if k not in timing} == {k: v for k, v in b.items() if k not in timing}
    assert [p["alpha"] for p in a["per_alpha"]] == [0.5, 1.0]
    for p in a["per_alpha"]:
        assert len(p["scenarios"]) == 2 and len(p["goal_rate"]) == 2
        assert p["censored"] == sum(c is None for c in p["scenarios"])
    with pytest.raises(QlabError):
        sweep(db, "person", alphas=(1.5,), seeds=1)


def test_claim_goal_postures_passes_and_fails():
    from qlab.analysis.lamp import claim_goal_postures

    def d(g, r):
        return {"behaviour": "person", "goal_rate": g, "random_goal_rate": r}

    assert claim_goal_postures(d(0.96, 0.0))["verdict"] == "reproduced"
    assert claim_goal_postures(d(0.6, 0.0))["verdict"] == "partly"
    assert claim_goal_postures(d(0.3, 0.0))["verdict"] == "not reproduced"
    assert claim_goal_postures(d(0.96, 0.5))["verdict"] == "not reproduced"  # a random policy would do it too
