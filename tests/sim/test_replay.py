"""Replay of motion forms in PyBullet (qlab.sim.replay, qlab replay)."""

from __future__ import annotations

import json
import math
from types import SimpleNamespace

import numpy as np
import pytest
from qlab.errors import QlabError
from qlab.formats import reward_db
from qlab.sim.replay import RenderConfig, predict, replay, write_gif
from qlab.sim.world import WorldConfig

from tests.conftest import REPO, assert_one_line_error, run_cli

CATERPILLAR_FLAT = REPO / "databases" / "caterpillar-flat.h5"


@pytest.fixture(scope="module")
def flat_db():
    return reward_db.read(CATERPILLAR_FLAT)


@pytest.fixture(scope="module")
def learned_form(flat_db):
    """The consensus form of three paper-parameter runs, as qlab learn computes it."""
    from qlab.offline.evaluation import consensus, evaluate
    from qlab.offline.learners import LearnerConfig, learn
    from qlab.offline.mdp import TabularMDP
    from qlab.seeding import spawn

    mdp = TabularMDP.from_database(flat_db, "rx")
    runs = learn(mdp, LearnerConfig(alpha=0.9, gamma=0.8, policy="random"), spawn(0, 3), steps=10000, eval_every=10000)
    form, mean, _ = consensus([evaluate(mdp, r) for r in runs])
    return form, mean


@pytest.fixture(scope="module")
def flat_replay(flat_db, learned_form):
    return replay(flat_db, learned_form[0], steps=20)


def test_learned_form_replays_within_10_percent_of_the_database(flat_replay, learned_form):
    res = flat_replay
    assert res.completed_steps == 20 and res.failure == ""
    assert res.mm_per_step > 0
    # the check: replayed travel per step within 10% of the database's prediction
    assert abs(res.relative_error) < 0.10, (res.mm_per_step, res.predicted_mm_per_step)
    # 20 steps of a form of length dividing 20 (or not): the dead-reckoned prediction of the same
    # transitions is close to the learner's form mean (the caterpillar barely turns)
    form, mean = learned_form
    if 20 % len(form) == 0:
        assert res.predicted_mm_per_step == pytest.approx(mean, rel=0.01)


def _replay_bar(name: str, which: str) -> None:
    """Replay a shipped database's learned form or optimum in whole cycles of about 20 steps.

    A form that does not travel (uphill, the paper's discount learns to stand still) has no
    relative error worth the name: it must stand still in PyBullet too (under 1 mm/step).
    """
    from qlab.formats.catalog import find_database
    from qlab.offline.session import LearningSession

    db = reward_db.read(find_database(name))
    session = LearningSession(db, "rx").run()
    form = session.consensus_form if which == "learned" else session.optimum.states
    steps = 20 - 20 % len(form) + len(form) if 20 % len(form) else 20  # whole cycles
    res = replay(db, form, steps=steps)
    assert res.completed_steps == steps and res.failure == ""
    if abs(res.predicted_mm_per_step) < 1.0:
        assert abs(res.mm_per_step) < 1.0, (name, form, res.mm_per_step)
    else:
        assert abs(res.relative_error) < 0.10, (name, form, res.mm_per_step, res.predicted_mm_per_step)


@pytest.mark.slow
@pytest.mark.parametrize("name", ["caterpillar-uphill", "caterpillar-downhill", "starfish-flat"])
def test_every_shipped_learned_form_replays_within_10_percent(name):
    """The replay bar on the other shipped databases: the form qlab learn finds."""
    _replay_bar(name, "learned")


@pytest.mark.slow
@pytest.mark.parametrize(
    "name",
    [
        "caterpillar-flat",
        # on the bristle pile the uphill optimum 9-14-20 replayed 65 % slower than its table (the
        # travel of 20 -> 9 depended on the posture before 20); on the converged contact it holds
        "caterpillar-uphill",
        "caterpillar-downhill",
        "starfish-flat",
    ],
)
def test_every_shipped_optimum_replays_within_10_percent(name):
    """Karp's optimum of each shipped database, replayed: the table's prediction holds in PyBullet."""
    _replay_bar(name, "optimum")


def test_trajectory_layout_and_consistency(flat_replay, learned_form):
    res = flat_replay
    form = learned_form[0]
    assert res.trajectory.shape == (21, 3) and res.predicted.shape == (21, 3)
    assert np.all(res.trajectory[0, :2] == 0.0)
    assert list(res.postures[:3]) == [form[0], form[1 % len(form)], form[2 % len(form)]]
    assert res.postures[len(form)] == form[0]  # cyclic
    assert res.travel_mm == pytest.approx(tuple(res.trajectory[-1, :2]))
    assert res.mm_per_step == pytest.approx(res.trajectory[-1, 0] / 20)
    assert res.cumulative_travel()[-1] == pytest.approx(res.trajectory[-1, 0])
    # the caterpillar crawls along +x: sideways drift is small against the travel
    assert abs(res.travel_mm[1]) < 0.1 * abs(res.travel_mm[0])
    assert min(res.direction_deg, 360 - res.direction_deg) < 5.0
    d = res.to_dict()
    json.dumps(d, allow_nan=False)
    assert len(d["trajectory"]) == 21 and set(d["trajectory"][0]) == {"x", "y", "yaw"}


def test_replay_is_deterministic_and_measures_along_any_direction(flat_db):
    a = replay(flat_db, (22, 1, 19, 20, 9), steps=3)
    b = replay(flat_db, (22, 1, 19, 20, 9), steps=3, along_deg=90.0)
    assert np.array_equal(a.trajectory, b.trajectory)
    assert b.mm_per_step == pytest.approx(b.trajectory[-1, 1] / 3)
    stored = reward_db.read(CATERPILLAR_FLAT).attrs["config"]["world"]
    assert a.world_config == WorldConfig.from_dict(stored).to_dict()


def test_predict_dead_reckons_turns():
    # two postures; 0 -> 1 moves 10 mm forward and turns +90 deg, 1 -> 0 moves 10 mm forward
    mean = {
        "dx": np.array([[0.0, 10.0], [10.0, 0.0]]),
        "dy": np.zeros((2, 2)),
        "dyaw": np.array([[0.0, 90.0], [0.0, 0.0]]),
    }
    traj = predict(SimpleNamespace(mean=mean), [0, 1, 0])
    assert traj[1] == pytest.approx([10.0, 0.0, 90.0])
    assert traj[2] == pytest.approx([10.0, 10.0, 90.0])  # the second step goes along +y
    traj = predict(SimpleNamespace(mean=mean), [0, 1], yaw0_deg=180.0)
    assert traj[1][:2] == pytest.approx([-10.0, 0.0])


def test_bare_robot_has_no_prediction():
    res = replay("caterpillar", (12, 22), steps=2)
    assert res.predicted is None and res.predicted_mm_per_step is None and res.relative_error is None
    assert res.to_dict()["predicted_trajectory"] is None
    assert res.terrain == "flat"


@pytest.mark.parametrize(
    "form, kw",
    [((), {}), ((2, 25), {}), (("2",), {}), ((2,), {"steps": 0}), ((2,), {"along_deg": math.nan})],
)
def test_bad_input_is_a_qlab_error(flat_db, form, kw):
    with pytest.raises(QlabError):
        replay(flat_db, form, **kw)


def test_render_config_and_gif_validation(tmp_path):
    with pytest.raises(QlabError):
        RenderConfig(width=4)
    with pytest.raises(QlabError):
        write_gif([], tmp_path / "x.gif")


def test_cli_json_keys():
    proc = run_cli("replay", CATERPILLAR_FLAT, "--cycle", "22,1,19,20,9", "--transitions", "4", "--json")
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    for key in ("mm_per_step", "predicted_mm_per_step", "travel_mm", "trajectory", "relative_error"):
        assert key in out
    assert set(out["travel_mm"]) == {"x", "y"}
    assert len(out["trajectory"]) == 5
    assert out["travel_mm"]["x"] == pytest.approx(out["trajectory"][-1]["x"])
    assert out["mm_per_step"] * 4 == pytest.approx(out["travel_mm"]["x"])
    assert out["terrain"] == "flat" and out["motion_form"] == [22, 1, 19, 20, 9]


def test_cli_gif_is_a_readable_animation(tmp_path):
    from PIL import Image

    gif = tmp_path / "replay.gif"
    args = ["replay", CATERPILLAR_FLAT, "--cycle", "22,1", "--transitions", "2", "--gif", gif, "--gif-size", "64x48"]
    proc = run_cli(*args, "--per-step")
    assert proc.returncode == 0, proc.stderr
    with Image.open(gif) as im:
        assert im.format == "GIF" and im.size == (64, 48)
        assert im.n_frames == 3  # the settled start and one frame per step
        im.seek(2)
        pixels = np.asarray(im.convert("RGB"))
    assert pixels.std() > 1.0  # not a blank frame
    assert not list(tmp_path.glob(".*tmp*"))
    assert run_cli(*args).returncode != 0  # the GIF exists: replacing it takes --force
    proc = run_cli(*args, "--force")  # default: the motion in real time, 20 frames per simulated second
    assert proc.returncode == 0, proc.stderr
    with Image.open(gif) as im:
        assert im.n_frames > 6


@pytest.mark.parametrize(
    "args",
    [
        ["--cycle", "2,99"],
        ["--cycle", "2,x"],
        ["--cycle", "2", "--terrain", "moon"],
        ["--cycle", "2", "--transitions", "0"],
        ["--cycle", "2", "--gif", "x.gif", "--gif-size", "big"],
    ],
)
def test_cli_errors_are_one_line(args, tmp_path):
    proc = run_cli("replay", CATERPILLAR_FLAT, *args, cwd=tmp_path)
    assert_one_line_error(proc)
    assert not (tmp_path / "x.gif").exists()


def test_cli_missing_database_is_one_line(tmp_path):
    assert_one_line_error(run_cli("replay", tmp_path / "none.h5", "--cycle", "2"))


def test_realtime_render_records_motion_without_changing_it():
    plain = replay(CATERPILLAR_FLAT, (22, 1, 19), steps=3)
    shown = replay(
        CATERPILLAR_FLAT, (22, 1, 19), steps=3, render=RenderConfig(width=48, height=32, fps=20.0, realtime=True)
    )
    assert np.array_equal(plain.trajectory, shown.trajectory)
    per_step = replay(CATERPILLAR_FLAT, (22, 1, 19), steps=3, render=RenderConfig(width=48, height=32))
    assert len(per_step.frames) == 4  # the settled start and one frame per step
    assert len(shown.frames) > 2 * len(per_step.frames)  # frames during the motion too
