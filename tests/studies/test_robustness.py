"""The robustness study: the box, its points, the claims judged per point, the map, resume.

The real study builds a robot per point (minutes each); here the points' measurement is replaced
by hand-made tables where a test needs a study's worth of them, and the map is computed on
synthetic results whose answer is known by construction.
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


def _type_d_tables(push: float):
    from qlab.analysis.report.evidence import case_table

    dx = np.full((25, 25), -1.0)
    dx[2, 14] = dx[20, 2] = 1.0
    dx[14, 20] = push
    return case_table(dx)


def test_each_point_is_judged_by_the_report_s_own_rules():
    from qlab.analysis.report.sections import caterpillar as C
    from qlab.analysis.report.sections import slopes as SL

    tables = {("caterpillar", t): _type_d_tables(5.0) for t in ("flat", "uphill", "downhill")}
    out = R.judge_tables("caterpillar", tables)
    assert set(out) == {r.key for r in C.RULES.values()} | {r.key for r in SL.RULES.values()}
    assert out["caterpillar.type_d_best"]["holds"] and "2-14-20" in out["caterpillar.type_d_best"]["ours"]
    assert not out["slopes.three_forms"]["holds"]  # the same table on every terrain: one form
    weak = {**tables, ("caterpillar", "flat"): _type_d_tables(-5.0)}
    assert not R.judge_tables("caterpillar", weak)["caterpillar.type_d_best"]["holds"]


def _result(n=48, seed=0):
    """A synthetic study: claim a holds where friction > 0.75, b at random, c everywhere."""
    box = R.load_box()
    pts = R.points(box, "caterpillar", n, seed=seed)
    rng = np.random.default_rng(1)
    dims, opts = box.for_robot("caterpillar")
    import dataclasses

    entries = []
    for i, p in enumerate(pts):
        f = p["values"]["carpet.lateral_friction"]
        claims = {"a": {"holds": f > 0.75}, "b": {"holds": bool(rng.random() < 0.5)}, "c": {"holds": True}}
        td = 3.0 + 4.0 * (f - 0.5)  # Type D 3.0 .. 5.0 mm/step, best (by construction) at friction above 0.9
        best = td if f > 0.9 else td + 1.0
        claims["caterpillar.type_d_best"] = {"holds": f > 0.9}
        flat = {"type_d_mm_per_step": td, "best_mm_per_step": best, "best_cycle": [2, 14, 20] if f > 0.9 else [14, 20]}
        entries.append({"index": i, **p, "claims": claims, "numbers": {"caterpillar-flat": flat}})
    noise = [{"claims": {"a": {"holds": True}, "b": {"holds": k % 2 == 0}, "c": {"holds": True}}} for k in range(4)]
    for n in noise:
        n["claims"]["caterpillar.type_d_best"] = {"holds": False}
    return {
        "robot": "caterpillar", "seed": seed, "box_fingerprint": box.fingerprint("caterpillar"), "points": entries, "noise": noise,
        "dimensions": [dataclasses.asdict(d) for d in dims], "options": [dataclasses.asdict(o) for o in opts],
    }  # fmt: skip


def test_the_map_finds_the_parameter_that_decides_a_claim_by_construction_and_none_for_noise():
    m = {r["key"]: r for r in R.summarize(_result())["claims"]}
    a, b, c = m["a"], m["b"], m["c"]
    assert [d["parameter"] for d in a["deciding"]] == ["carpet.lateral_friction"]
    assert a["deciding"][0]["effect"] > 0.8
    assert b["deciding"] == []  # holding at random: nothing decides it
    assert c["fraction"] == 1.0 and c["ci95"][0] > 0.9 and c["deciding"] == []
    assert a["ci95"][0] < a["fraction"] < a["ci95"][1]
    assert b["noise_flip_rate"] == 0.5 and a["noise_flip_rate"] == 0.0


def test_a_study_resumes_from_its_file_and_refuses_another_study_s(tmp_path, monkeypatch):
    box = R.load_box()
    calls = []

    def fake(box_, kind, point, *, seed, executor=None):
        calls.append(seed)
        return {"claims": {"k": {"holds": seed % 2 == 0}}, "numbers": {}, "failed_transitions": 0, "seconds": 0.0,
                "_tables": {"caterpillar-flat": {"dx": np.zeros((2, 2))}}}  # fmt: skip

    monkeypatch.setattr(R, "run_point", fake)
    res = R.run_study(box, "caterpillar", 3, tmp_path, noise=1, seed=5)
    assert calls == [5, 6, 7, 1_000_005] and len(res["points"]) == 3 and len(res["noise"]) == 1
    calls.clear()
    res = R.run_study(box, "caterpillar", 5, tmp_path, noise=1, seed=5)  # extends: only the two new points
    assert calls == [8, 9] and [p["index"] for p in res["points"]] == [0, 1, 2, 3, 4]
    on_disk = json.loads((tmp_path / "robustness-caterpillar.json").read_text())
    assert on_disk["points"] == res["points"]
    with pytest.raises(QlabError, match="another box, robot or seed"):
        R.run_study(box, "caterpillar", 5, tmp_path, seed=6)
    assert not list(tmp_path.glob(".*.lock"))


def test_the_targets_region_is_where_type_d_is_best_and_travels_about_4_3_mm_per_step():
    res = _result()
    t = R.summarize(res)["targets"]
    f = {p["index"]: p["values"]["carpet.lateral_friction"] for p in res["points"]}
    want = [i for i, v in f.items() if v > 0.9 and abs(3.0 + 4.0 * (v - 0.5) - 4.3) <= 0.25 * 4.3]
    assert t["both"] == want and want  # by construction: friction above 0.9 (Type D best) and within the band
    assert t["type_d_best"] == sum(v > 0.9 for v in f.values())
    assert t["closest"][0]["type_d_shortfall"] == 0.0 and t["closest"][0]["index"] in t["both"] + [
        i for i, v in f.items() if v > 0.9
    ]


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
