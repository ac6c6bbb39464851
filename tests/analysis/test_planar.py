"""The weighting rule, the heading form, qlab-analyze combine, the planar study and the sweep."""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math

import numpy as np
import pytest
from qlab.analysis.planar import (
    aimed_direction,
    combine,
    heading_reward,
    heading_sweep,
    planar_study,
    plot_headings,
    plot_trajectories,
    weighting_rule,
    with_reward,
    write_database,
)
from qlab.analysis.style import new_figure, save_figure
from qlab.errors import QlabError
from qlab.formats import reward_db

from tests.conftest import REPO, assert_one_line_error, run_cli

STARFISH = REPO / "databases" / "starfish-flat.h5"


@pytest.fixture(scope="module")
def db():
    return reward_db.read(STARFISH)


def _sha(path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


# ----------------------------------------------------------------------------- the rule


def test_weighting_rule_special_cases(db):
    rx, ry = db.reward["rx"], db.reward["ry"]
    assert np.array_equal(combine(db, 1.0, +1).values, rx)
    assert np.array_equal(combine(db, -1.0, +1).values, -rx)
    assert np.allclose(combine(db, 0.5, +1).values, (rx + ry) / 2, atol=1e-15)
    assert np.allclose(combine(db, 0.5, -1).values, (rx - ry) / 2, atol=1e-15)
    assert np.allclose(combine(db, -0.5, +1).values, -(rx + ry) / 2, atol=1e-15)
    assert np.allclose(weighting_rule(rx, ry, 0.25, "+"), 0.25 * rx + 0.75 * ry)
    assert np.allclose(weighting_rule(rx, ry, -0.25, "-"), -0.25 * rx + 0.75 * ry)


@pytest.mark.parametrize(
    "w, s, aim",
    [(0.5, 1, 45.0), (-0.5, 1, 225.0), (0.5, -1, 315.0), (-0.5, -1, 135.0), (1.0, 1, 0.0), (-1.0, 1, 180.0)],
)
def test_aimed_direction(w, s, aim):
    assert aimed_direction(w, s) == pytest.approx(aim)


@pytest.mark.parametrize("w", [1.5, -1.01, math.nan, math.inf, 0.0, True, "0.5"])
def test_invalid_weights(db, w):
    with pytest.raises(QlabError):
        combine(db, w, 1)


def test_zero_weight_points_to_the_heading_form(db):
    with pytest.raises(QlabError, match="heading"):
        combine(db, 0.0, 1)


@pytest.mark.parametrize("s", [0, 2, "x", None])
def test_invalid_sign(db, s):
    with pytest.raises(QlabError):
        combine(db, 0.5, s)


def test_scale_makes_the_reward_the_travel_along_the_effective_aim(db):
    """reward * scale = mean travel along atan2(b / sy, a / sx) (mm), for any mix."""
    sx, sy = db.scale["rx"], db.scale["ry"]
    for w in (0.5, -0.3, 0.9):
        extra = combine(db, w, 1)
        a, b = w, math.copysign(1.0, w) * (1 - abs(w))
        u = np.array([a / sx, b / sy])
        u /= np.linalg.norm(u)
        travel = db.mean["dx"] * u[0] + db.mean["dy"] * u[1]
        assert np.allclose(extra.values * extra.scale, travel, atol=1e-9)
        assert extra.unit == "mm" and np.abs(extra.values).max() <= 1.0
    assert combine(db, 1.0, 1).scale == pytest.approx(sx)


def test_heading_form(db):
    assert np.array_equal(heading_reward(db, 0).values, db.reward["rx"])
    assert np.array_equal(heading_reward(db, 90).values, db.reward["ry"])
    assert np.allclose(heading_reward(db, 180).values, -db.reward["rx"])
    # |cos| + |sin| > 1 can push a value past 1: then the reward is divided by its peak
    n = db.n_states
    ones = np.zeros((n, n))
    ones[0, 1] = 1.0
    fake = dataclasses.replace(db, reward={**db.reward, "rx": ones, "ry": ones})
    extra = heading_reward(fake, 45)
    assert np.abs(extra.values).max() == pytest.approx(1.0)
    assert "divided" in extra.source
    with pytest.raises(QlabError):
        heading_reward(db, math.nan)


# ----------------------------------------------------------------------------- new database


def test_written_database_verifies_and_learns(db, tmp_path):
    from qlab.offline.mdp import TabularMDP

    out = write_database(db, tmp_path / "c.h5", {"combined": combine(db, 0.5, 1)}, provenance={"w": 0.5})
    report = reward_db.verify(out)
    assert report.ok, report.problems
    new = reward_db.read(out)
    assert np.array_equal(new.reward["combined"], combine(db, 0.5, 1).values)
    assert np.array_equal(new.samples["dx"], db.samples["dx"], equal_nan=True)
    assert np.array_equal(new.mean["dy"], db.mean["dy"], equal_nan=True)
    derived = json.loads(new.attrs["derived"])
    assert derived["from_database"] == STARFISH.name and derived["w"] == 0.5
    mdp = TabularMDP.from_database(new, "combined")
    assert mdp.unit == "mm" and np.allclose(mdp.physical, new.reward["combined"] * new.scale["combined"])
    with pytest.raises(QlabError, match="exists"):
        write_database(db, out, {"combined2": combine(db, 0.5, 1)})
    with pytest.raises(QlabError, match="already has"):
        write_database(new, tmp_path / "d.h5", {"combined": combine(db, 0.5, 1)})


def test_cli_combine_writes_a_database_qlab_learn_accepts(tmp_path):
    before = _sha(STARFISH)
    out = tmp_path / "starfish-45.h5"
    proc = run_cli("combine", STARFISH, "--w", "0.5", "--sign", "+", "--out", out, "--json", prog="qlab.analysis.cli")
    assert proc.returncode == 0, proc.stderr
    info = json.loads(proc.stdout)
    assert info["verified"] and info["aimed_deg"] == 45.0
    assert reward_db.verify(out).ok
    proc = run_cli("learn", out, "--reward", "combined", "--runs", "1", "--steps", "20000", "--json")
    assert proc.returncode == 0, proc.stderr
    learned = json.loads(proc.stdout)
    assert learned["reward"] == "combined" and learned["unit"] == "mm" and learned["mm_per_step"] > 0
    # an existing --out is refused without --force, replaced with it; the input is never touched
    assert_one_line_error(run_cli("combine", STARFISH, "--w", "0.5", "--out", out, prog="qlab.analysis.cli"))
    proc = run_cli("combine", STARFISH, "--w", "-0.5", "--sign", "-", "--out", out, "--force", prog="qlab.analysis.cli")
    assert proc.returncode == 0, proc.stderr
    assert json.loads(reward_db.read(out).attrs["derived"])["rule"]["aimed_deg"] == 135.0
    assert _sha(STARFISH) == before


@pytest.mark.parametrize(
    "w, needle",
    [("1.5", "[-1, 1]"), ("-1.01", "[-1, 1]"), ("nan", "finite"), ("0", "heading"), ("0.0", "--heading 90")],
)
def test_cli_invalid_weight_is_one_line(tmp_path, w, needle):
    out = tmp_path / "bad.h5"
    proc = run_cli("combine", STARFISH, "--w", w, "--out", out, prog="qlab.analysis.cli")
    assert_one_line_error(proc)
    assert needle in proc.stderr
    assert not out.exists()


def test_cli_refuses_to_overwrite_the_input(tmp_path):
    copy = tmp_path / "in.h5"
    copy.write_bytes(STARFISH.read_bytes())
    before = _sha(copy)
    proc = run_cli("combine", copy, "--w", "0.5", "--out", copy, "--force", prog="qlab.analysis.cli")
    assert_one_line_error(proc)
    assert _sha(copy) == before


# ----------------------------------------------------------------------------- studies


@pytest.fixture(scope="module")
def study(db):
    return planar_study(db, runs=3, seed=0)


def test_planar_study_reaches_roughly_the_aimed_directions(study):
    json.dumps(study, allow_nan=False)
    names = [c["name"] for c in study["cases"]]
    assert names == ["+x", "+y", "w=+0.5", "w=-0.5"]
    for c in study["cases"]:
        assert len(c["trajectory"]) == 21 and c["completed_steps"] == 20
        assert c["error_deg"] == pytest.approx(((c["direction_deg"] - c["aimed_deg"] + 180) % 360) - 180)
        # a frame or sign slip would put the replay 90+ degrees away from the database's own prediction
        # (whether the gait goes where it was aimed is a finding, judged in the report, not a test)
        off = ((c["direction_deg"] - c["predicted_direction_deg"] + 180) % 360) - 180
        assert abs(off) < 20.0, c
        x, y = c["trajectory"][-1]
        assert c["direction_deg"] == pytest.approx(math.degrees(math.atan2(y, x)) % 360)
    assert {c["name"]: c["aimed_deg"] for c in study["cases"]}["w=-0.5"] == 225.0
    assert abs(study["scale_effect_deg"]["w=+0.5"]) < 3.0  # starfish rx and ry scales nearly equal (1.2 deg today)
    assert isinstance(study["y_form_is_rotated_x_form"], bool)


def test_heading_sweep_small(db):
    sweep = heading_sweep(db, step_deg=90, runs=1, steps=30000, replay_steps=4)
    json.dumps(sweep, allow_nan=False)
    assert [r["aimed_deg"] for r in sweep["headings"]] == [0.0, 90.0, 180.0, 270.0]
    errors = [r["error_deg"] for r in sweep["headings"]]
    assert sweep["summary"]["max_abs_error_deg"] == pytest.approx(max(abs(e) for e in errors))
    for r in sweep["headings"]:
        assert -180 < r["error_deg"] <= 180 and r["speed_mm_per_step"] > 0


def test_figures(study, db, tmp_path):
    fig, ax = new_figure()
    plot_trajectories(study, ax)
    assert len(ax.get_legend().get_texts()) == 4
    save_figure(fig, tmp_path / "t.png")
    sweep = {
        "step_deg": 90.0,
        "headings": [
            {"aimed_deg": a, "direction_deg": a + 10.0, "error_deg": 10.0, "speed_mm_per_step": 5.0}
            for a in (0.0, 90.0, 180.0, 270.0)
        ],
        "summary": {"mean_abs_error_deg": 10.0, "max_abs_error_deg": 10.0},
    }
    fig, ax = new_figure()
    with pytest.raises(QlabError, match="polar"):
        plot_headings(sweep, ax)
    fig, ax = new_figure(subplot_kw={"projection": "polar"})
    plot_headings(sweep, ax)
    save_figure(fig, tmp_path / "p.png")
    assert (tmp_path / "t.png").stat().st_size > 1000 and (tmp_path / "p.png").stat().st_size > 1000
    # four aims that all reach 45 deg: each error is written once, at its own aim, none on another
    same = {
        "step_deg": 15.0,
        "headings": [
            {"aimed_deg": a, "direction_deg": 45.0, "error_deg": 45.0 - a, "speed_mm_per_step": 18.0}
            for a in (15.0, 30.0, 60.0, 75.0)
        ],
        "summary": {"mean_abs_error_deg": 22.5, "max_abs_error_deg": 30.0},
    }
    fig, ax = new_figure(subplot_kw={"projection": "polar"})
    plot_headings(same, ax)
    labels = {t.get_text(): t.get_position() for t in ax.texts}
    assert sorted(labels) == ["+15\u00b0", "+30\u00b0", "-15\u00b0", "-30\u00b0"]
    assert len({round(p[0], 6) for p in labels.values()}) == 4


def test_cli_headings_smoke(tmp_path):
    png = tmp_path / "traj.png"
    proc = run_cli(
        "headings", STARFISH, "--runs", "1", "--steps", "30000", "--replay-steps", "3", "--no-sweep",
        "--trajectories", png, "--json", prog="qlab.analysis.cli",
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    assert out["sweep"] is None and len(out["planar"]["cases"]) == 4 and png.exists()


def test_with_reward_is_in_memory(db):
    extra = combine(db, 0.5, 1)
    new = with_reward(db, "combined", extra)
    assert "combined" in new.reward and "combined" not in db.reward
