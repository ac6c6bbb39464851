"""The claim-robustness map: each point judged by the report's own rules, the map, the targets.

The map is computed on synthetic studies whose answer is known by construction: a claim decided
by one parameter, one holding at random, one holding everywhere.
"""

from __future__ import annotations

import numpy as np
import pytest
from qlab.analysis import robustness as A
from qlab.errors import QlabError
from qlab.studies import robustness as R


def _type_d_tables(push: float) -> dict:
    dx = np.full((25, 25), -1.0)
    dx[2, 14] = dx[20, 2] = 1.0
    dx[14, 20] = push
    return {"dx": dx, "dy": np.zeros_like(dx), "dyaw": np.zeros_like(dx)}


def test_each_point_is_judged_by_the_report_s_own_rules():
    from qlab.analysis.report.sections import caterpillar as C
    from qlab.analysis.report.sections import slopes as SL

    tables = {f"caterpillar-{t}": _type_d_tables(5.0) for t in ("flat", "uphill", "downhill")}
    out = A.judge_point("caterpillar", {}, tables)
    assert set(out) == {r.key for r in C.RULES.values()} | {r.key for r in SL.RULES.values()}
    assert out["caterpillar.type_d_best"]["holds"] and "2-14-20" in out["caterpillar.type_d_best"]["ours"]
    assert not out["slopes.three_forms"]["holds"]  # the same table on every terrain: one form
    weak = {**tables, "caterpillar-flat": _type_d_tables(-5.0)}
    assert not A.judge_point("caterpillar", {}, weak)["caterpillar.type_d_best"]["holds"]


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
    m = {r["key"]: r for r in A.summarize(_result())["claims"]}
    a, b, c = m["a"], m["b"], m["c"]
    assert [d["parameter"] for d in a["deciding"]] == ["carpet.lateral_friction"]
    assert a["deciding"][0]["effect"] > 0.8
    assert b["deciding"] == []  # holding at random: nothing decides it
    assert c["fraction"] == 1.0 and c["ci95"][0] > 0.9 and c["deciding"] == []
    assert a["ci95"][0] < a["fraction"] < a["ci95"][1]
    assert b["noise_flip_rate"] == 0.5 and a["noise_flip_rate"] == 0.0


def test_the_targets_region_is_where_type_d_is_best_and_travels_about_4_3_mm_per_step():
    res = _result()
    t = A.summarize(res)["targets"]
    f = {p["index"]: p["values"]["carpet.lateral_friction"] for p in res["points"]}
    want = [i for i, v in f.items() if v > 0.9 and abs(3.0 + 4.0 * (v - 0.5) - 4.3) <= 0.25 * 4.3]
    assert t["both"] == want and want  # by construction: friction above 0.9 (Type D best) and within the band
    assert t["type_d_best"] == sum(v > 0.9 for v in f.values())
    assert t["closest"][0]["type_d_shortfall"] == 0.0 and t["closest"][0]["index"] in t["both"] + [
        i for i, v in f.items() if v > 0.9
    ]
    # the trends: Type D's travel is friction's by construction (rank correlation 1), nothing else's
    trends = {r["parameter"]: r for r in t["trends"] if "rho_type_d" in r}
    assert trends["carpet.lateral_friction"]["rho_type_d"] == pytest.approx(1.0)
    moving = [k for k, r in trends.items() if r["p_adjusted_type_d"] <= A.DECIDE_P]
    assert moving == ["carpet.lateral_friction"]
    assert A.trends_lines(t)[0].startswith("carpet.lateral_friction: Type D's travel rho +1.00")


def test_a_lamp_point_is_judged_from_its_stored_evidence():
    sweep = {"max_scenarios": 100, "per_alpha": [
        {"alpha": a, "scenarios": [m] * 5, "goal_reached": [g] * 5}
        for a, m, g in ((0.25, 50, 90), (0.5, 10, 20), (0.75, 40, 30), (1.0, 60, 40))
    ]}  # fmt: skip
    ev = {
        b: {"sweep": sweep, "goal_rate": 0.9, "reward_per_10": list(np.linspace(0, 2, 30))} for b in ("person", "light")
    }
    out = A.judge_point("lamp", {"evidence": ev}, None)
    assert out["lamp.fastest_0.5.person"]["holds"] and out["lamp.fastest_goal_0.5.light"]["holds"]
    assert out["lamp.goal.person"]["holds"] and out["lamp.reward_rises.light"]["holds"]
    ev["light"]["goal_rate"] = 0.1
    assert not A.judge_point("lamp", {"evidence": ev}, None)["lamp.goal.light"]["holds"]


def test_a_starfish_point_is_judged_by_the_starfish_and_weighting_rules():
    from qlab.analysis.report.sections import starfish as SF

    rng = np.random.default_rng(0)
    star = {m: rng.normal(0.0, 3.0, (81, 81)) for m in ("dx", "dy", "dyaw")}
    cat = _type_d_tables(5.0)
    out = A.judge_point(
        "starfish",
        {"robots": {"starfish-flat": "starfish-module-legs"}},
        {"starfish-flat": star, "caterpillar-flat": cat},
    )
    assert set(out) == {r.key for r in SF.RULES}
    assert all(isinstance(v["holds"], bool) and v["ours"] for v in out.values())


def test_a_biped_point_is_judged_by_the_paired_rules():
    ev = {"q": {"successes": [10, 20, 15, 25, 12, 18, 22, 16], "longer_than_100": [5] * 8}, "test_trials": 80}
    ev["two-mode"] = {"successes": [x + 20 for x in ev["q"]["successes"]], "longer_than_100": [5] * 8}
    out = A.judge_point("biped", {"evidence": ev}, None)
    assert out["biped.two_mode_more_successes"]["holds"] and not out["biped.two_mode_more_longer_than_100"]["holds"]


def test_the_region_targets_file_spans_the_points_meeting_both_targets_and_reads_as_a_calibration(tmp_path):
    import dataclasses

    from qlab.calibration.targets import read_targets

    res = _result()
    text, info = A.region_targets(res)
    f = {p["index"]: p["values"] for p in res["points"]}
    chosen = info["points"]
    assert chosen == A.targets(res)["both"] and info["robot"] in ("caterpillar", "caterpillar-rounded")
    lo, hi = info["free"]["carpet.lateral_friction"]
    assert lo == min(f[i]["carpet.lateral_friction"] for i in chosen) and lo > 0.9
    assert "world.rest_linear_speed" not in info["free"]  # not a calibration parameter
    p = tmp_path / "region.toml"
    p.write_text(text)
    t = read_targets(p)
    assert {x.name for x in t.free} == set(info["free"]) and [x.kind for x in t.targets] == [
        "cycle_speed",
        "cycle_is_best",
    ]
    assert dataclasses.is_dataclass(t)


def test_the_robot_a_calibration_record_describes_is_judged_on_every_claim_beside_the_map(tmp_path, monkeypatch):
    import json

    def fake(box_, kind, point, *, seed, executor=None, workers=1, progress=None):
        push = 5.0 if point is not None and "record" in point else -5.0  # only the calibrated robot: Type D best
        tabs = {f"caterpillar-{t}": _type_d_tables(push) for t in ("flat", "uphill", "downhill")}
        return {"robots": {k: "caterpillar" for k in tabs}, "numbers": R._numbers(tabs), "failed_transitions": 0,
                "seconds": 1.0, "_tables": tabs}  # fmt: skip

    monkeypatch.setattr(R, "run_point", fake)
    rec = tmp_path / "region.json"
    rec.write_text(json.dumps({"robot": "caterpillar", "fitted": {"servo.dead_band_deg": 1.0}, "held": {}}))
    R.run_study(R.load_box(), "caterpillar", 2, tmp_path, at=[rec])
    res = A.judge_study(tmp_path, "caterpillar")
    summary = A.summarize(res)
    assert [r["holding"] for r in summary["claims"] if r["key"] == "caterpillar.type_d_best"] == [0]
    (c,) = summary["calibrated"]
    assert c["record"] == "region.json" and c["claims"]["caterpillar.type_d_best"] is True
    assert set(c["claims"]) == {r["key"] for r in summary["claims"]}
    from tests.conftest import run_cli

    proc = run_cli("robustness", tmp_path, "--robot", "caterpillar", prog="qlab.analysis.cli")
    assert proc.returncode == 0, proc.stderr
    assert "at the robot of region.json (tip_shape box):" in proc.stdout
    assert "caterpillar.type_d_best" in proc.stdout.split("at the robot of")[1]


def test_a_calibrated_robot_s_structure_names_whose_option_it_is_and_what_stays_as_shipped():
    starfish = [{"name": "module_layout", "robot": "starfish", "values": {"hub": "starfish", "legs": "x"}}]
    # a caterpillar record in a starfish study: its tip is the caterpillar's, the starfish's layout stays shipped
    got = A.structure_text({"options": {"tip_shape": "box"}}, starfish)
    assert got == "the caterpillar's tip_shape box, module_layout hub as shipped"
    assert A.structure_text({"options": {"module_layout": "legs"}}, starfish) == "module_layout legs"
    assert A.structure_text({"options": {}}, []) == "the shipped structure"


def test_the_report_section_draws_the_map_and_the_calibrated_robot_from_a_shipped_claims_file(tmp_path, monkeypatch):
    import json

    from qlab.analysis.report import Context
    from qlab.analysis.report.sections import robustness as RS

    res = _result(n=24)
    res["noise"] = res["noise"][:3]
    res["calibrated"] = [
        {"record": "region.json", "record_sha256": "0" * 64, "values": {"servo.dead_band_deg": 1.0},
         "options": {"tip_shape": "rounded"}, "numbers": {},
         "claims": {k: {"holds": k == "c", "ours": f"ours of {k}"} for k in res["points"][0]["claims"]}}
    ]  # fmt: skip
    (tmp_path / "robustness-caterpillar-claims.json").write_text(json.dumps(res))
    monkeypatch.setattr(RS, "preset", lambda robot: tmp_path / f"robustness-{robot}-claims.json")
    monkeypatch.setattr(RS, "STUDIES", ("caterpillar",))
    with pytest.raises(QlabError, match="fingerprint changed"):  # not the shipped study: refused
        RS.build(Context(out=tmp_path / "out"))
    monkeypatch.setattr(RS, "PRESET_SHA256", {})
    sec = RS.build(Context(out=tmp_path / "out"))
    (caption, header, rows), (cal_caption, cal_header, cal_rows) = sec.tables
    assert len(rows) == 4 and header[0] == "claim"
    assert "region.json (tip_shape rounded; servo.dead_band_deg 1)" in cal_caption
    got = {r[0]: r[1:] for r in cal_rows}
    assert got["c"][0] == "holds" and got["a"][0] == "does not hold" and got["a"][1] == "ours of a"
    assert got["c"][3] == "24 of 24" and got["c"][2] == "holds"  # the box and the shipped robot beside it
    assert "the optimal motion form on flat carpet is Type D" in got  # a registered rule: its claim's words
    assert len(sec.data["robustness"]["caterpillar"]["calibrated"][0]["claims"]) == len(got) == 4
    assert " --at region.json " in sec.data["robustness"]["caterpillar"]["command"]  # rebuilt with its record
    assert "fitted on" not in cal_caption  # its record is not shipped beside the study
    # the record shipped beside it (the one measured, by its checksum): what it was fitted on, its residuals
    import hashlib

    record = {"robot": "caterpillar", "terrain": "flat", "evaluations": 24, "loss": 0.969, "best_cycle": [19, 20],
              "best_mm_per_step": 11.15, "residuals": [{"target": "cycle 2-14-20 travels 4.3 mm/step",
                                                         "model": 8.4, "want": 4.3, "residual": 0.95}]}  # fmt: skip
    raw = json.dumps(record).encode()
    (tmp_path / "region.json").write_bytes(raw)
    monkeypatch.setattr(RS, "presets_dir", lambda: tmp_path)
    assert "fitted on" not in RS.build(Context(out=tmp_path / "out")).tables[1][0]  # another record's checksum
    res["calibrated"][0]["record_sha256"] = hashlib.sha256(raw).hexdigest()
    (tmp_path / "robustness-caterpillar-claims.json").write_text(json.dumps(res))
    cal_caption = RS.build(Context(out=tmp_path / "out")).tables[1][0]
    assert "fitted on caterpillar-flat only (24 evaluations, loss 0.969" in cal_caption
    assert "cycle 2-14-20 travels 4.3 mm/step: 8.40 against 4.3)" in cal_caption


def test_the_shipped_studies_match_their_pinned_fingerprints_and_name_the_box_as_the_package_does():
    from qlab.analysis.report.sections import robustness as RS

    assert set(RS.PRESET_SHA256) <= set(RS.STUDIES)
    for robot in RS.PRESET_SHA256:
        res = RS.load_preset(robot)
        assert res is not None and res["robot"] == robot and res["box"] == "qlab/data/robustness-box.toml"
        assert res["box_fingerprint"] == R.load_box().fingerprint(robot)  # measured over today's box
    # the biped's readings ship with their evidence: each reading's claims are what its evidence gives
    res = RS.load_preset("biped")
    assert res["points"] and all("evidence" in p for p in res["points"])
    for p in res["points"]:
        again = A.judge_point("biped", p, None)
        assert {k: (c["holds"], c["ours"], c["effect"]) for k, c in again.items()} == {
            k: (c["holds"], c["ours"], c["effect"]) for k, c in p["claims"].items()
        }, p["options"]


def test_shipped_push_size_runs_are_paired_with_the_studys_readings():
    """Each half-range run is a shipped reading with only the push's size changed: its seeds, and its command
    gives the study's run configuration of that reading with the push's range in the half."""
    import json
    import shlex
    from dataclasses import replace

    from qlab.analysis.report.sections import robustness as RS
    from qlab.cli import build_parser
    from qlab.cli.balance import run_config
    from qlab.packaged import presets_dir

    shipped = RS.load_preset("biped")["points"]
    runs = json.loads((presets_dir() / "robustness-biped-push-size.json").read_text())["points"]
    assert {(r["index"], tuple(r["push_n"])) for r in runs} == {
        (i, h) for i in (5, 6) for h in ((3.5, 5.0), (5.0, 6.5))
    }
    for r in runs:
        reading = shipped[r["index"]]
        assert r["options"] == reading["options"] and r["evidence"]["seeds"] == reading["evidence"]["seeds"]
        assert r["evidence"]["test_trials"] == reading["evidence"]["test_trials"]
        assert len(r["evidence"]["q"]["successes"]) == len(r["evidence"]["two-mode"]["successes"]) == R.BIPED_SEEDS
        args = build_parser().parse_args(shlex.split(r["command"])[1:])
        assert (args.seed, args.runs) == (r["evidence"]["seeds"][0], R.BIPED_SEEDS)
        want = R.biped_run_config(r["options"], push_min_n=r["push_n"][0], push_max_n=r["push_n"][1])
        assert replace(run_config(args), learner=want.learner) == want, r["command"]


def test_judging_a_file_or_an_empty_folder_says_what_to_give(tmp_path):
    from tests.conftest import run_cli

    f = tmp_path / "robustness-starfish-claims.json"
    f.write_text("{}")
    for target, says in ((f, "is a file; give the study's folder"), (tmp_path, "no study of starfish here")):
        proc = run_cli("robustness", target, "--robot", "starfish", prog="qlab.analysis.cli")
        assert proc.returncode == 1 and says in proc.stderr and "Traceback" not in proc.stderr
        assert len(proc.stderr.strip().splitlines()) == 1, proc.stderr
    assert f.read_text() == "{}"


def test_a_biped_study_s_effects_are_kept_and_drawn_and_older_judgements_are_redone(tmp_path, monkeypatch):
    import json

    from qlab.analysis.report import Context
    from qlab.analysis.report.sections import robustness as RS

    def fake(box_, kind, point, *, seed, executor=None, workers=1, progress=None):
        q = [10, 20, 15, 25, 12, 18, 22, 16]
        lift = 20 if point["options"]["tau"] == "30" else 0  # only tau 30: two-mode well ahead
        ev = {"q": {"successes": q, "longer_than_100": q}, "two-mode": {"successes": [x + lift for x in q],
              "longer_than_100": q}, "seeds": list(range(8)), "test_trials": 80}  # fmt: skip
        return {"evidence": ev, "numbers": {}, "failed_transitions": 0, "seconds": 1.0, "_tables": {}}

    monkeypatch.setattr(R, "run_point", fake)
    R.run_study(R.load_box(), "biped", 6, tmp_path)
    res = A.judge_study(tmp_path, "biped")
    for p in res["points"]:
        c = p["claims"]["biped.two_mode_more_successes"]
        e = c["effect"]
        assert e["n"] == 8 and e["paper"] == 14.0 and e["ci95"][0] <= e["estimate"] <= e["ci95"][1]
        assert c["holds"] == (p["options"]["tau"] == "30") and (e["estimate"] == 20.0) == c["holds"]
    lines = A.effect_lines(res)
    assert len(lines) == 6 and all(("+20.0 [+20.0, +20.0]*" in ln) == ("; 30:" in ln) for ln in lines), lines
    # a claims file judged before effects were kept: judged again, not reused
    target = tmp_path / "robustness-biped-claims.json"
    old = json.loads(target.read_text())
    for p in old["points"]:
        for c in p["claims"].values():
            c.pop("effect")
            c["ours"] = "stale"
    target.write_text(json.dumps(old))
    again = A.judge_study(tmp_path, "biped")
    assert all(c["ours"] != "stale" and "effect" in c for p in again["points"] for c in p["claims"].values())
    monkeypatch.setattr(RS, "preset", lambda robot: target)
    monkeypatch.setattr(RS, "STUDIES", ("biped",))
    monkeypatch.setattr(RS, "PRESET_SHA256", {})
    sec = RS.build(Context(out=tmp_path / "out"))
    assert any("robustness_biped_effects.png" in str(f[0]) for f in sec.figures)
    assert (tmp_path / "out" / "robustness_biped_effects.png").stat().st_size > 0


def test_a_map_judged_before_effects_were_kept_still_reads_without_its_tables(tmp_path, monkeypatch):
    import json
    import shutil

    def fake(box_, kind, point, *, seed, executor=None, workers=1, progress=None):
        tabs = {f"caterpillar-{t}": _type_d_tables(-5.0) for t in ("flat", "uphill", "downhill")}
        return {"robots": {k: "caterpillar" for k in tabs}, "numbers": R._numbers(tabs), "failed_transitions": 0,
                "seconds": 1.0, "_tables": tabs}  # fmt: skip

    monkeypatch.setattr(R, "run_point", fake)
    R.run_study(R.load_box(), "caterpillar", 2, tmp_path)
    first = A.judge_study(tmp_path, "caterpillar")
    target = tmp_path / "robustness-caterpillar-claims.json"
    old = json.loads(target.read_text())
    for p in old["points"]:
        for c in p["claims"].values():
            assert c.pop("effect") is None  # no caterpillar claim is an effect
    target.write_text(json.dumps(old))
    shutil.rmtree(tmp_path / "robustness-caterpillar-tables")  # the tables of an old study, gone
    again = A.judge_study(tmp_path, "caterpillar")
    assert [p["claims"] for p in again["points"]] == [p["claims"] for p in first["points"]]


def test_what_moves_an_effect_is_screened_beside_what_makes_the_claim_hold(tmp_path, monkeypatch):
    def fake(box_, kind, point, *, seed, executor=None, workers=1, progress=None):
        q = [10, 20, 15, 25, 12, 18, 22, 16]
        lift = 6 if point["options"]["step_length"] == "m/c" else 0  # m/c moves the effect (and the claim holds)
        ev = {"q": {"successes": q, "longer_than_100": q}, "two-mode": {"successes": [x + lift for x in q],
              "longer_than_100": q}, "seeds": list(range(8)), "test_trials": 80}  # fmt: skip
        return {"evidence": ev, "numbers": {}, "failed_transitions": 0, "seconds": 1.0, "_tables": {}}

    monkeypatch.setattr(R, "run_point", fake)
    R.run_study(R.load_box(), "biped", 24, tmp_path)
    rows = {r["key"]: r for r in A.summarize(A.judge_study(tmp_path, "biped"))["claims"]}
    succ = rows["biped.two_mode_more_successes"]
    assert [d["parameter"] for d in succ["effect_deciding"]] == ["step_length: m/c - c"]
    assert succ["effect_deciding"][0]["effect"] == 6.0
    assert [d["parameter"] for d in succ["deciding"]] == ["step_length: m/c - c"]  # holding: the same split
    assert rows["biped.two_mode_more_longer_than_100"]["effect_deciding"] == []  # no effect anywhere: nothing moves it
    assert "its effect moved by: step_length: m/c - c +6.0" in A.deciding_text(succ)
    screened = {d["parameter"]: d for d in succ["effect_effects"]}  # every split the effect screen tried
    assert set(screened) == {d["parameter"] for d in succ["effects"]}
    assert all(d["p_adjusted"] > 0.05 for name, d in screened.items() if name != "step_length: m/c - c")
    assert A.deciding_text(rows["biped.two_mode_more_longer_than_100"]).endswith("(its effect moved by: none found)")


def test_an_effect_screen_that_passes_nothing_names_its_nearest_miss():
    row = {"deciding": [], "effect_deciding": [], "effect_effects": [
        {"parameter": "tau", "effect": 2.0, "p_adjusted": 0.6},
        {"parameter": "failure_limits: one bin beyond - on the outermost edges", "effect": 8.3, "p_adjusted": 0.08},
        {"parameter": "push_decay", "effect": None, "p_adjusted": 1.0}]}  # fmt: skip
    assert A.deciding_text(row) == (
        "none found (its effect moved by: none found; the nearest, "
        "failure_limits: one bin beyond - on the outermost edges +8.3 at adjusted p 0.08)"
    )
    row["effect_effects"] = [{"parameter": "tau", "effect": 0.0, "p_adjusted": 1.0}]
    assert A.deciding_text(row) == "none found (its effect moved by: none found)"
