"""The robustness study's measuring side: the box, its points, the lamp's readings, resume.

The real study builds a robot per point (minutes each); here the points' measurement is replaced
where a test needs a study's worth of them. Judging and the map: tests/analysis/test_robustness.py.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from qlab.errors import QlabError
from qlab.studies import robustness as R

from tests.conftest import assert_one_line_error, run_cli


def test_the_shipped_box_names_a_source_for_every_range_and_both_structural_options():
    box = R.load_box()
    names = {d.name for d in box.dimensions}
    assert {
        "carpet.lateral_friction",
        "servo.dead_band_deg",
        "servo.rotor_inertia_kgm2",
        "world.rest_linear_speed",
    } <= names
    assert all(d.source and d.low < d.high for d in box.dimensions)
    opts = {o.name: o for o in box.options}
    assert set(opts["tip_shape"].values) == {"box", "rounded"}
    assert set(opts["module_layout"].values.values()) == {"starfish", "starfish-module-legs"}
    from qlab.robots import load_robot

    for o in box.options:  # every structural option names a robot that loads
        for robot in o.values.values():
            assert load_robot(robot).n_postures in (25, 81)


def test_points_are_quasi_random_within_the_box_and_a_longer_study_extends_a_shorter_one():
    box = R.load_box()
    a, b = R.points(box, "caterpillar", 8, seed=3), R.points(box, "caterpillar", 16, seed=3)
    assert b[:8] == a  # the first points do not depend on how many are asked for
    assert R.points(box, "caterpillar", 8, seed=4) != a
    dims, _ = box.for_robot("caterpillar")
    for d in dims:
        v = np.array([p["values"][d.name] for p in b])
        assert (v >= d.low).all() and (v <= d.high).all()
        assert (v < d.value(0.5)).sum() == 8  # a Sobol sequence fills each half evenly
    assert {p["options"]["tip_shape"] for p in b} == {"box", "rounded"}


@pytest.mark.parametrize(
    "text, fragment",
    [
        ("format = 'x'", "not a robustness box"),
        ("format = 'qlab-robustness-box'\n[[dimension]]\nname = 'servo.nonsense'\nlow = 0\nhigh = 1\n"
         "robots = ['caterpillar']\nsource = 's'", "unknown quantity"),
        ("format = 'qlab-robustness-box'\n[[dimension]]\nname = 'servo.dead_band_deg'\nlow = 2\nhigh = 1\n"
         "robots = ['caterpillar']\nsource = 's'", "low must be below high"),
        ("format = 'qlab-robustness-box'\n[[dimension]]\nname = 'servo.dead_band_deg'\nlow = 0\nhigh = 1\n"
         "robots = ['caterpillar']\nsource = ''", "needs its source"),
        ("format = 'qlab-robustness-box'\n[[dimension]]\nname = 'servo.dead_band_deg'\nlow = 0\nhigh = 1\n"
         "scale = 'log'\nrobots = ['caterpillar']\nsource = 's'", "log needs low > 0"),
        ("not toml [", "not a TOML file"),
    ],
)  # fmt: skip
def test_a_bad_box_is_refused_with_one_line(tmp_path, text, fragment):
    p = tmp_path / "box.toml"
    p.write_text(text)
    with pytest.raises(QlabError, match=fragment) as exc:
        R.load_box(p)
    assert "\n" not in str(exc.value)
    assert_one_line_error(run_cli("study", "robustness", "--box", p, "--points", "1", "--out", tmp_path / "o"))


def test_a_study_resumes_from_its_file_and_refuses_another_study_s(tmp_path, monkeypatch):
    box = R.load_box()
    calls = []

    def fake(box_, kind, point, *, seed, executor=None, workers=1, progress=None):
        calls.append(seed)
        return {"robots": {"caterpillar-flat": "caterpillar"}, "numbers": {}, "failed_transitions": 0, "seconds": 0.0,
                "_tables": {"caterpillar-flat": {"dx": np.full((2, 2), float(seed))}}}  # fmt: skip

    monkeypatch.setattr(R, "run_point", fake)
    res = R.run_study(box, "caterpillar", 3, tmp_path, noise=1, seed=5)
    assert calls == [5, 6, 7, 1_000_005] and len(res["points"]) == 3 and len(res["noise"]) == 1
    calls.clear()
    on_disk = tmp_path / "robustness-caterpillar.json"
    old = json.loads(on_disk.read_text())
    assert old["box"] == "qlab/data/robustness-box.toml"
    on_disk.write_text(json.dumps({**old, "box": "/somewhere/on/another/machine/robustness-box.toml"}))
    res = R.run_study(box, "caterpillar", 5, tmp_path, noise=1, seed=5)  # extends: only the two new points
    assert res["box"] == "qlab/data/robustness-box.toml"  # the resumed file names the box as this run does
    assert calls == [8, 9] and [p["index"] for p in res["points"]] == [0, 1, 2, 3, 4]
    on_disk = json.loads((tmp_path / "robustness-caterpillar.json").read_text())
    assert on_disk["points"] == res["points"]
    assert R.tables_of(tmp_path, "caterpillar", "point", 4)["caterpillar-flat"]["dx"][0, 0] == 9.0  # point 4: seed 9
    with pytest.raises(QlabError, match="missing"):
        R.tables_of(tmp_path, "caterpillar", "point", 7)
    with pytest.raises(QlabError, match="another box, robot or seed"):
        R.run_study(box, "caterpillar", 5, tmp_path, seed=6)
    assert not list(tmp_path.glob(".*.lock"))


def test_a_study_s_identity_is_its_own_robot_s_part_of_the_box(tmp_path):
    text = R.DEFAULT_BOX.read_text()
    more = tmp_path / "box.toml"
    more.write_text(
        text.replace('values = ["at the desk", "whenever off", "none"]', 'values = ["at the desk", "none"]')
    )
    a, b = R.load_box(), R.load_box(more)
    assert a.sha256 != b.sha256 and a.fingerprint("caterpillar") == b.fingerprint("caterpillar")
    assert a.fingerprint("lamp") != b.fingerprint("lamp")
    assert len(R.points(a, "lamp", 99)) == 6 and len(R.points(b, "lamp", 99)) == 4  # every combination of readings


def test_the_biped_s_readings_are_sampled_evenly_and_each_sets_what_it_names(monkeypatch):
    box = R.load_box()
    pts = R.points(box, "biped", 24, seed=0)
    assert len(pts) == 24 and len({tuple(p["options"].values()) for p in pts}) == 24  # every combination once
    first8 = R.points(box, "biped", 8, seed=0)
    assert first8 == pts[:8] and {p["options"]["tau"] for p in first8} == {"3", "10", "30"}
    seen = {}

    def fake_runs(configs, seeds, *, workers=1, record_test=None, progress=None, executor=None):
        seen["configs"], seen["seeds"], seen["executor"] = configs, seeds, executor
        return [{"learner": c.learner, "successes": 1, "longer_than_100": 2} for c in configs]

    import qlab.tasks.balance.learning as L

    monkeypatch.setattr(L, "run_many", fake_runs)
    p = {
        "values": {},
        "options": {"step_length": "m/c", "failure_limits": "one bin beyond", "push_decay": "30 ticks", "tau": "3"},
    }
    cluster = object()  # a --scheduler's executor: the runs go there
    out = R.run_point(box, "biped", p, seed=5, executor=cluster)
    assert seen["executor"] is cluster
    c = seen["configs"][0]
    assert (c.step_length, c.tau, c.task.angle_limit_deg, c.task.zmp_limit_mm, c.task.push_decay_ticks) == (
        "m/c",
        3.0,
        14.0,
        95.0,
        30,
    )
    assert seen["seeds"][: R.BIPED_SEEDS] == seen["seeds"][R.BIPED_SEEDS :] == list(range(5, 5 + R.BIPED_SEEDS))
    assert out["evidence"]["q"]["successes"] == [1] * R.BIPED_SEEDS


def test_rewording_a_source_keeps_a_study_s_identity_and_a_new_range_changes_it(tmp_path):
    text = R.DEFAULT_BOX.read_text()
    reworded = tmp_path / "a.toml"
    reworded.write_text(text.replace("published carpet coefficients", "carpet coefficients in the literature"))
    moved = tmp_path / "b.toml"
    moved.write_text(text.replace("low = 0.5\nhigh = 1.0", "low = 0.4\nhigh = 1.0", 1))
    box = R.load_box()
    assert R.load_box(reworded).fingerprint("caterpillar") == box.fingerprint("caterpillar")
    assert R.load_box(moved).fingerprint("caterpillar") != box.fingerprint("caterpillar")


def _record(tmp_path, robot="caterpillar-rounded", **fitted):
    path = tmp_path / f"{robot}.json"
    fitted = fitted or {"servo.dead_band_deg": 1.5, "carpet.lateral_friction": 0.9}
    path.write_text(json.dumps({"robot": robot, "fitted": fitted, "held": {}, "fixed": {}}))
    return path


def test_the_robot_of_a_calibration_record_is_measured_once_with_its_values_and_structure(tmp_path, monkeypatch):
    box = R.load_box()
    seen = []

    def fake(box_, kind, point, *, seed, executor=None, workers=1, progress=None):
        seen.append((seed, point))
        return {"robots": {"caterpillar-flat": "caterpillar-rounded"}, "numbers": {}, "failed_transitions": 0,
                "seconds": 0.0, "_tables": {"caterpillar-flat": {"dx": np.zeros((2, 2))}}}  # fmt: skip

    monkeypatch.setattr(R, "run_point", fake)
    rec = _record(tmp_path)
    p = R.record_point(box, "caterpillar", rec)
    assert p["options"] == {"tip_shape": "rounded"} and p["values"]["servo.dead_band_deg"] == 1.5
    res = R.run_study(box, "caterpillar", 1, tmp_path / "s", at=[rec])
    assert [s for s, _ in seen] == [0, 2_000_000] and seen[1][1]["options"] == {"tip_shape": "rounded"}
    (c,) = res["calibrated"]
    assert c["record"] == rec.name and c["values"] == p["values"] and c["index"] == 0
    assert R.tables_of(tmp_path / "s", "caterpillar", "calibrated", 0)["caterpillar-flat"]["dx"].shape == (2, 2)
    seen.clear()
    res = R.run_study(box, "caterpillar", 1, tmp_path / "s", at=[rec])  # the same record: not measured again
    assert seen == [] and len(res["calibrated"]) == 1
    # the model of that point is the rounded caterpillar with the record's numbers
    robot, terrain, _ = R._model(box, "caterpillar", "flat", p)
    assert robot.name == "caterpillar-rounded"


@pytest.mark.parametrize(
    ("robot", "fitted", "fragment"),
    [
        ("caterpillar", {"servo.gear_ratio": 3.0}, "is not a calibration parameter"),
        ("caterpillar", {"servo.dead_band_deg": float("nan")}, "finite numbers"),
        ("lamp", {"servo.dead_band_deg": 1.0}, "a record of lamp"),
    ],
)
def test_a_record_that_cannot_describe_a_study_robot_is_refused(tmp_path, robot, fitted, fragment):
    with pytest.raises(QlabError, match=fragment):
        R.record_point(R.load_box(), "caterpillar", _record(tmp_path, robot, **fitted))
    with pytest.raises(QlabError, match="no such calibration record"):
        R.record_point(R.load_box(), "caterpillar", tmp_path / "none.json")
    (tmp_path / "bad.json").write_text("{")
    with pytest.raises(QlabError, match="not a readable"):
        R.record_point(R.load_box(), "caterpillar", tmp_path / "bad.json")


def test_a_point_reports_its_progress_as_its_work_goes(tmp_path, monkeypatch):
    """A biped reading runs ~10 minutes: the study says how far the point is, not only which points are done."""
    seen = []

    def fake(box_, kind, point, *, seed, executor=None, workers=1, progress=None):
        for d in (1, 2, 4):
            progress(d, 4)
        return {"evidence": {}, "numbers": {}, "failed_transitions": 0, "seconds": 0.0, "_tables": {}}

    monkeypatch.setattr(R, "run_point", fake)
    R.run_study(R.load_box(), "biped", 2, tmp_path, within=lambda label, d, t: seen.append((label, d, t)))
    assert seen == [("point 0", 1, 4), ("point 0", 2, 4), ("point 0", 4, 4)] + [("point 1", d, 4) for d in (1, 2, 4)]
    # the real biped point counts trials of its runs up to all of them
    counts = []
    R._biped_point(None, seed=0, trials=2, progress=lambda d, t: counts.append((d, t)))
    total = 2 * R.BIPED_SEEDS * (2 + 1)
    assert counts[-1] == (total, total) and [d for d, _ in counts] == sorted(d for d, _ in counts)


def test_a_caterpillar_point_s_progress_spans_its_three_terrains(monkeypatch):
    counts = []

    def fake_measure(robot, terrain, world, *, seed, segment_length, executor=None, progress=None):
        for d in range(1, 6):
            progress(d, 5)
        return {k: np.zeros((2, 2)) for k in ("dx", "dy", "dyaw")} | {"failed": np.zeros((2, 2), dtype=int)}

    monkeypatch.setattr(R, "measure", fake_measure)
    monkeypatch.setattr(R, "_model", lambda box, name, terrain, point: (type("Robot", (), {"name": name}), None, None))
    monkeypatch.setattr(R, "_numbers", lambda raw: {})
    R.run_point(R.load_box(), "caterpillar", None, seed=0, progress=lambda d, t: counts.append((d, t)))
    assert counts == [(d, 15) for d in range(1, 16)]


def test_the_study_prints_a_biped_reading_s_means():
    from qlab.cli.study import _evidence_line

    ev = {"q": {"successes": [1, 3], "longer_than_100": [10, 20]}, "two-mode": {"successes": [5, 7],
          "longer_than_100": [30, 30]}, "test_trials": 80}  # fmt: skip
    assert _evidence_line(ev) == (
        "two-mode vs Q-learning of 80 test trials (mean over 2 seeds): successes 6.0 vs 2.0; "
        "longer than 100 ticks 30.0 vs 15.0"
    )
    assert _evidence_line({"person": {}}) == _evidence_line(None) == "evidence stored"  # the lamp's: judged later
