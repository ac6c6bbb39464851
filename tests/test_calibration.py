"""Calibration: targets files, the objective, the search, records, optimum stability, the CLI."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from qlab import calibration as C
from qlab.calibration.fit import _model
from qlab.errors import QlabError
from qlab.robots import load_robot
from qlab.terrains import load_terrain

from tests.conftest import REPO, assert_one_line_error, run_cli

TARGETS = REPO / "urdf" / "caterpillar" / "targets.toml"


def test_shipped_targets_file_reads():
    t = C.read_targets(TARGETS)
    assert t.robot == "caterpillar" and t.terrain == "flat" and t.needs_table
    assert {f.name for f in t.free} <= set(C.PARAMETERS)
    assert [tg.kind for tg in t.targets] == ["cycle_speed", "cycle_is_best"]
    assert t.targets[0].cycle == (2, 14, 20) and t.targets[0].value == 4.3


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ('robot = "caterpillar"\ncolour = 1\n', "unknown key 'colour'"),
        (
            '[[free]]\nname = "servo.gearing"\nlow = 0\nhigh = 1\n[[target]]\nkind = "cycle_is_best"\ncycle = [1]\n',
            "unknown",
        ),
        (
            '[[free]]\nname = "servo.dead_band_deg"\nlow = 2\nhigh = 1\n[[target]]\nkind = "cycle_is_best"\ncycle = [1]\n',
            "low < high",
        ),
        (
            '[[free]]\nname = "servo.dead_band_deg"\nlow = 0\nhigh = 1\n[[target]]\nkind = "fastest"\ncycle = [1]\n',
            "kind",
        ),
        (
            '[[free]]\nname = "servo.dead_band_deg"\nlow = 0\nhigh = 1\n[[target]]\nkind = "cycle_speed"\ncycle = [1]\n',
            "value",
        ),
        ('[[free]]\nname = "servo.dead_band_deg"\nlow = 0\nhigh = 1\n', "at least one"),
        ("[[target]]\nkind = 'cycle_is_best'\ncycle = [1]\n", "at least one \\[\\[free\\]\\]"),
        ("not toml [", "cannot read"),
    ],
)
def test_bad_targets_are_one_line_errors(tmp_path, text, match):
    p = tmp_path / "t.toml"
    p.write_text(text)
    with pytest.raises(QlabError, match=match) as exc:
        C.read_targets(p)
    assert "\n" not in str(exc.value)


def test_csv_targets(tmp_path):
    p = tmp_path / "rig.csv"
    p.write_text("from,to,dx,dy,dyaw\n12,2,1.5,0.1,0.0\n2,14,-0.4,0,0.2\n")
    free = [C.FreeParameter("servo.dead_band_deg", 0.0, 4.0)]
    t = C.read_targets(p, robot="caterpillar", free=free)
    assert t.transitions == ((12, 2, 1.5, 0.1, 0.0), (2, 14, -0.4, 0.0, 0.2)) and not t.needs_table
    p.write_text("from,to,dx,dy,dyaw\n12,2,x,0,0\n")
    with pytest.raises(QlabError, match="line 2"):
        C.read_targets(p, robot="caterpillar", free=free)
    with pytest.raises(QlabError, match="--free"):
        C.read_targets(p)


def test_with_parameters_changes_only_the_named_numbers():
    robot, terrain = load_robot("caterpillar"), load_terrain("flat")
    r, t = C.with_parameters(robot, terrain, {"servo.dead_band_deg": 2.5, "carpet.pile_damping": 1.25})
    assert r.servo.dead_band_deg == 2.5 and t.surface.pile_damping == 1.25
    assert (
        r.servo.stall_torque_nm == robot.servo.stall_torque_nm
        and t.surface.pile_stiffness == terrain.surface.pile_stiffness
    )
    assert robot.servo.dead_band_deg != 2.5 or terrain.surface.pile_damping != 1.25  # originals untouched
    with pytest.raises(QlabError, match="unknown parameter"):
        C.with_parameters(robot, terrain, {"servo.colour": 1})
    with pytest.raises(QlabError, match="dead_band_deg"):
        C.with_parameters(robot, terrain, {"servo.dead_band_deg": -1.0})


def test_cycle_speed_and_best_cycle_find_a_planted_cycle():
    rng = np.random.default_rng(0)
    dx = rng.normal(0.0, 1.0, (25, 25))
    for a, b in ((2, 14), (14, 20), (20, 2)):
        dx[a, b] = 10.0
    assert C.cycle_speed(dx, (2, 14, 20)) == pytest.approx(10.0)
    assert C.best_cycle(dx) == ((2, 14, 20), pytest.approx(10.0))
    dx[14, 20] = -10.0  # break it: no longer the best
    assert C.best_cycle(dx)[0] != (2, 14, 20)


def test_optimum_stability_counts_resamples():
    rng = np.random.default_rng(1)
    base = rng.normal(0.0, 1.0, (25, 25))
    for a, b in ((2, 14), (14, 20), (20, 2)):
        base[a, b] = 10.0
    clear = base + rng.normal(0.0, 0.01, (8, 25, 25))
    out = C.optimum_stability(clear, n_boot=50, seed=0)
    assert out["cycle"] == [2, 14, 20] and out["fraction"] == 1.0 and out["runner_up"] is None
    # a second cycle just as fast, noisy repeats: the optimum is undecided and the fraction says so
    tie = base.copy()
    tie[5, 6] = tie[6, 5] = 10.0
    noisy = tie + rng.normal(0.0, 2.0, (8, 25, 25))
    out = C.optimum_stability(noisy, n_boot=100, seed=0)
    assert 0.05 < out["fraction"] < 0.95 and out["runner_up"] is not None
    assert C.optimum_stability(noisy, n_boot=100, seed=0) == out  # seeded
    with pytest.raises(QlabError):
        C.optimum_stability(np.zeros((3, 4)))


def test_evaluate_a_cycle_speed_target_and_a_tiny_search(tmp_path):
    p = tmp_path / "t.toml"
    p.write_text(
        'robot = "caterpillar"\nterrain = "flat"\n'
        '[[free]]\nname = "servo.dead_band_deg"\nlow = 0.0\nhigh = 6.0\n'
        '[[target]]\nkind = "cycle_speed"\ncycle = [2, 14, 20]\nvalue = 4.3\n'
    )
    t = C.read_targets(p)
    robot, terrain = load_robot("caterpillar"), load_terrain("flat")
    slow = C.evaluate(t, robot, terrain, {"servo.dead_band_deg": 6.0})
    fast = C.evaluate(t, robot, terrain, {"servo.dead_band_deg": 0.0})
    # a wider dead band shortens every stroke: the cycle gets slower, and the residual says so
    assert slow["targets"][0]["model"] < fast["targets"][0]["model"]
    for ev in (slow, fast):
        r = ev["targets"][0]
        assert r["residual"] == pytest.approx((r["model"] - 4.3) / 4.3) and ev["loss"] == pytest.approx(
            r["residual"] ** 2
        )
    rec = C.calibrate(t, budget=3, design=2, workers=1, sensitivity_step=0.25)
    assert rec["evaluations"] == 3 and len(rec["history"]) == 3
    assert rec["loss"] == min(h["loss"] for h in rec["history"])
    assert 0.0 <= rec["fitted"]["servo.dead_band_deg"] <= 6.0
    assert rec["sensitivity"][0]["parameter"] == "servo.dead_band_deg" and len(rec["sensitivity"][0]["points"]) == 2
    path = C.write_record(rec, tmp_path / "calibration.json")
    assert json.loads(path.read_text())["fitted"] == rec["fitted"]
    again = C.calibrate(t, budget=3, design=2, workers=1, sensitivity_step=0.0)
    assert again["fitted"] == rec["fitted"]  # same seed, same search


def test_shipped_record_is_cited_and_its_values_are_the_files_values():
    robot = load_robot("caterpillar")
    assert robot.calibration is not None and robot.calibration.name == C.RECORD_FILE
    rec = C.load_record("caterpillar")
    for key in ("targets", "fitted", "residuals", "sensitivity", "history", "free", "search_seconds"):
        assert key in rec
    assert rec["robot"] == "caterpillar" and rec["terrain"] == "flat"
    assert len(rec["residuals"]) == len(rec["targets"]) and all(math.isfinite(r["residual"]) for r in rec["residuals"])
    # the robot and carpet files carry exactly the fitted numbers of every stage, for both robots
    fitted = {}
    for stage in [*rec["earlier_stages"], rec]:
        fitted |= stage["fitted"]
    values = C.current_values(robot, load_terrain("flat"), fitted)
    assert values == pytest.approx(fitted, rel=1e-3)
    # the last stage held every earlier stage's fit fixed, at the values the files give
    for stage in rec["earlier_stages"]:
        assert {k: rec["fixed"][k] for k in stage["fitted"]} == pytest.approx(stage["fitted"], rel=1e-3)
    star = load_robot("starfish")
    assert star.calibration == robot.calibration and star.servo == robot.servo
    for row in rec["sensitivity"]:
        assert row["parameter"] in fitted and len(row["points"]) == 2


def test_a_fit_in_stages_is_read_with_its_earlier_records(tmp_path):
    import shutil

    d = tmp_path / "cat"
    shutil.copytree(load_robot("caterpillar").urdf_path.parent, d)
    # the shipped fit is in two stages: the carpet and dead band, then the servo's stiffness
    rec = C.load_record(d)
    (stage,) = rec["earlier_stages"]
    assert stage["file"] == "calibration-stage1.json" and "carpet.lateral_friction" in stage["fitted"]
    assert "servo.proportional_band_deg" in rec["fitted"]
    for name, value in stage["fitted"].items():  # the last stage held the first one's values fixed
        assert rec["fixed"][name] == pytest.approx(value, rel=1e-5)
    (d / "calibration-stage2.json").write_text("{not json")
    with pytest.raises(QlabError, match="calibration-stage2.json is not valid JSON"):
        C.load_record(d)
    for extra in d.glob("calibration-stage*.json"):
        extra.unlink()
    assert C.load_record(d)["earlier_stages"] == []


def test_cli_help_and_bad_input(tmp_path):
    proc = run_cli("calibrate", "--help")
    assert proc.returncode == 0 and "qlab calibrate caterpillar --targets" in proc.stdout
    bad = tmp_path / "bad.toml"
    bad.write_text("robot = 3\n")
    assert_one_line_error(run_cli("calibrate", "caterpillar", "--targets", bad))
    assert_one_line_error(run_cli("calibrate", "caterpillar", "--targets", tmp_path / "none.toml"))
    assert_one_line_error(run_cli("calibrate", "snake", "--targets", TARGETS))
    csv = tmp_path / "rig.csv"
    csv.write_text("from,to,dx,dy,dyaw\n12,2,1,0,0\n")
    assert_one_line_error(run_cli("calibrate", "caterpillar", "--targets", csv, "--free", "servo.dead_band_deg"))
    assert_one_line_error(run_cli("calibrate", "caterpillar", "--targets", TARGETS, "--budget", "1"))
    for step in ("0", "1.5", "nan"):
        proc = run_cli("calibrate", "caterpillar", "--targets", TARGETS, "--step", step)
        assert_one_line_error(proc)
        assert "--step" in proc.stderr


def test_calibrate_fits_the_robot_it_was_given_and_checks_postures_first(tmp_path, user_robot_dir):
    """A user's robot named like a built-in one is calibrated as itself; its posture ids are checked up front."""
    mine = tmp_path / "caterpillar"
    mine.mkdir()
    for f in user_robot_dir.iterdir():
        (mine / f.name).write_bytes(f.read_bytes())
    toml = mine / "robot.toml"
    toml.write_text(toml.read_text().replace('name = "inchworm"', 'name = "caterpillar"'))
    spec = load_robot(toml)
    assert spec.name == "caterpillar" and spec.n_postures == 9
    wrong = tmp_path / "paper.toml"  # the built-in caterpillar's target: postures the user's robot lacks
    wrong.write_text(
        'robot = "caterpillar"\n[[free]]\nname = "servo.dead_band_deg"\nlow = 0.0\nhigh = 2.0\n'
        '[[target]]\nkind = "cycle_speed"\ncycle = [2, 14, 20]\nvalue = 4.3\n'
    )
    proc = run_cli("calibrate", toml, "--targets", wrong, "--budget", "2", "--out", tmp_path / "c.json")
    assert_one_line_error(proc)
    assert "posture 14" in proc.stderr and "0..8" in proc.stderr
    assert not (tmp_path / "c.json").exists()
    with pytest.raises(QlabError, match="posture 14"):
        C.calibrate(C.read_targets(wrong), robot=spec, budget=2, design=1, workers=1)
    right = tmp_path / "mine.toml"
    right.write_text(wrong.read_text().replace("[2, 14, 20]", "[0, 8]"))
    rec = C.calibrate(C.read_targets(right), robot=spec, budget=2, design=1, workers=1, sensitivity_step=0.0)
    assert rec["robot_sha256"] == spec.urdf_sha256 != load_robot("caterpillar").urdf_sha256


def test_a_range_the_model_refuses_is_refused_before_any_work(tmp_path):
    bad = tmp_path / "neg.toml"
    bad.write_text(
        'robot = "caterpillar"\n[[free]]\nname = "servo.dead_band_deg"\nlow = -5.0\nhigh = 2.0\n'
        '[[target]]\nkind = "cycle_speed"\ncycle = [2, 14, 20]\nvalue = 4.3\n'
    )
    proc = run_cli(
        "calibrate", "caterpillar", "--targets", bad, "--budget", "4", "--out", tmp_path / "c.json", timeout=60
    )
    assert_one_line_error(proc)
    assert "-5" in proc.stderr and "refused" in proc.stderr and not (tmp_path / "c.json").exists()
    assert "calibrate:" not in proc.stderr  # no progress bar was started


def _targets_file(tmp_path, body: str):
    f = tmp_path / "t.toml"
    f.write_text(
        'robot = "caterpillar"\nterrain = "flat"\n[[free]]\nname = "servo.dead_band_deg"\nlow = 0.0\nhigh = 3.0\n'
        '[[target]]\nkind = "cycle_speed"\ncycle = [2, 14, 20]\nvalue = 4.3\n' + body
    )
    return f


def test_hold_sets_a_parameter_for_the_fit_and_is_recorded(tmp_path):
    t = C.read_targets(_targets_file(tmp_path, '[hold]\n"servo.proportional_band_deg" = 0.0\n'))
    assert t.hold == (("servo.proportional_band_deg", 0.0),)
    robot, _ = _model(t, None)
    assert robot.servo.proportional_band_deg == 0.0
    assert load_robot("caterpillar").servo.proportional_band_deg > 0  # the files are untouched


@pytest.mark.parametrize(
    ("body", "words"),
    [
        ('[hold]\n"servo.nonsense" = 1.0\n', "unknown"),
        ('[hold]\n"servo.dead_band_deg" = 1.0\n', "both free and held"),
        ('[hold]\n"servo.proportional_band_deg" = -1.0\n', ">= 0"),
        ('[hold]\n"servo.proportional_band_deg" = nan\n', ">= 0"),
        ("[[hold]]\nx = 1\n", "table"),
    ],
)
def test_bad_hold_is_refused(tmp_path, body, words):
    with pytest.raises(QlabError, match=words):
        C.read_targets(_targets_file(tmp_path, body))


def test_pile_parameters_are_refused_under_the_rigid_contact():
    from qlab.sim.world import CONTACT_MODELS, WorldConfig

    t = C.Targets("caterpillar", "flat", (C.FreeParameter("carpet.pile_stiffness", 50, 1000),))
    with pytest.raises(QlabError, match="no effect"):
        C.check_contact(t, WorldConfig())
    C.check_contact(t, WorldConfig(**CONTACT_MODELS["pile"]))  # the pile model uses them
