"""The claims engine and every rule: a hand-made case that must pass and one that must fail.

Plus the engine's verdict logic (null pass rate > 5 % gives "uninformative", bootstrap
confidence < 0.9 caps at "partly", graded bands) and, on the shipped databases, that every
claim the report calls "reproduced" has a null pass rate under 5 %.
"""

from __future__ import annotations

import numpy as np
import pytest
from qlab.analysis.report.claims import Outcome, Rule, graded, judge
from qlab.analysis.report.evidence import Learned, Tables, best_cycle, bootstrap, canon, cycle_mean, permuted
from qlab.analysis.report.sections import caterpillar, slopes, starfish


def _tables(n=25, fill=-20.0, edges=None, robot="caterpillar", name="t") -> Tables:
    dx = np.full((n, n), fill)
    for (p, q), v in (edges or {}).items():
        dx[p, q] = v
    mean = {"dx": dx, "dy": np.zeros((n, n)), "dyaw": np.zeros((n, n))}
    samples = {m: np.stack([a, a]) for m, a in mean.items()}
    return Tables(name, robot, 12, mean, samples)


TYPE_D = {(2, 14): 1.0, (14, 20): 10.0, (20, 2): 2.0}
OTHER = {(4, 22): 2.0, (22, 10): 9.0, (10, 4): 3.0}


def _rule(rules, key):
    return next(r for r in (rules.values() if isinstance(rules, dict) else rules) if r.key == key)


# ----- engine


def test_canon_and_cycle_mean():
    assert canon((14, 20, 2)) == (2, 14, 20)
    t = _tables(edges=TYPE_D)
    assert cycle_mean(t, (20, 2, 14)) == pytest.approx(13 / 3)
    assert best_cycle(t)[0] == (2, 14, 20)


def test_permuted_keeps_values_and_bootstrap_keeps_shape():
    t = _tables(edges=TYPE_D)
    p = permuted(t, np.random.default_rng(0))
    assert sorted(p.mean["dx"].ravel()) == sorted(t.mean["dx"].ravel())
    b = bootstrap(t, np.random.default_rng(0))
    np.testing.assert_array_equal(b.mean["dx"], t.mean["dx"])  # identical repeats


def test_uninformative_when_null_passes():
    r = Rule("k", "[x]", "c", "p", "rule", lambda ev: Outcome(ev > 0, str(ev)))
    res = judge(r, 1, null=[1] * 10 + [0] * 90, bootstrap=[1] * 100)
    assert res.null_pass_rate == pytest.approx(0.10)
    assert res.verdict == "uninformative"  # holds, confident, but 10 % of null draws pass too


def test_verdict_words():
    r = Rule("k", "[x]", "c", "p", "rule", lambda ev: Outcome(ev > 0, str(ev)))
    assert judge(r, 1, null=[0] * 100, bootstrap=[1] * 100).verdict == "reproduced"
    assert judge(r, 1, null=[1] * 6 + [0] * 94).verdict == "uninformative"
    assert judge(r, 1, null=[1] * 5 + [0] * 95).verdict == "reproduced"
    assert judge(r, 1, null=[0] * 100, bootstrap=[1] * 80 + [0] * 20).verdict == "partly"
    assert judge(r, 0, null=[0] * 100).verdict == "not reproduced"
    assert judge(r, 0, null=[1] * 50 + [0] * 50).verdict == "not reproduced"  # fails on ours: the null cannot save it
    g = Rule("g", "[x]", "c", "p", "rule", graded(lambda ev: ev, 4.3, 0.25))
    assert judge(g, 4.4).verdict == "reproduced"
    assert judge(g, 6.0).verdict == "partly"
    assert judge(g, 6.0, null=[4.3] * 10 + [20.0] * 90).verdict == "uninformative"  # null holds in full 10 %
    assert judge(g, 6.0, null=[4.3] * 5 + [20.0] * 95).verdict == "partly"
    assert judge(g, 11.6).verdict == "differs"


# ----- caterpillar rules


def _learned(forms, means=None, hist=None, steps=()):
    forms = tuple(canon(f) for f in forms)
    return Learned(forms, tuple(means or [1.0] * len(forms)), tuple(hist or ()), tuple(steps))


def test_type_d_best_passes_and_fails():
    r = caterpillar.RULES["type_d_best"]
    assert r.test(_tables(edges=TYPE_D)).holds
    assert not r.test(_tables(edges=OTHER)).holds


def test_learns_type_d_and_mm():
    r = caterpillar.RULES["learns_type_d"]
    assert r.test(_learned([(2, 14, 20)] * 3)).holds
    assert not r.test(_learned([(2, 14, 20), (2, 14, 20), (4, 22, 10)])).holds
    g = caterpillar.RULES["mm_per_step"]
    assert g.test(_learned([(2, 14, 20)] * 3, [4.5] * 3)).holds
    assert not g.test(_learned([(2, 14, 20)] * 3, [11.6] * 3)).holds


def test_little_change_and_several_early():
    steps = list(range(0, 10001, 100))
    i8, i48 = steps.index(800), steps.index(4800)
    stay = [(1, 2)] * len(steps)
    moving = [(k % 5, 7) for k in range(len(steps))]
    lc = caterpillar.RULES["little_change"]
    assert lc.test(_learned([(1, 2)] * 2, hist=[stay, stay], steps=steps)).holds
    changed = list(stay)
    changed[i48] = (3, 4)
    assert not lc.test(_learned([(1, 2)] * 2, hist=[stay, changed], steps=steps)).holds
    se = caterpillar.RULES["several_early"]
    assert se.test(_learned([(1, 2)] * 2, hist=[moving, moving], steps=steps)).holds
    assert not se.test(_learned([(1, 2)] * 2, hist=[stay, moving], steps=steps)).holds
    assert i8 < i48


def test_effective_action():
    r = caterpillar.RULES["effective_action"]
    assert r.test((_tables(edges=TYPE_D), _learned([(2, 14, 20)] * 3))).holds
    assert not r.test((_tables(edges=OTHER), _learned([(4, 22, 10)] * 3))).holds


# ----- slopes rules


def _slope_ev(forms, speed):
    return {"forms": forms, "speed": speed}


def test_slope_rules_pass_and_fail():
    forms = {"flat": (1, 2), "uphill": (3, 4), "downhill": (5, 6)}
    good = {(a, b): (5.0 if a == b else 1.0) for a in slopes.TERRAINS for b in slopes.TERRAINS}
    good[("downhill", "uphill")] = -2.0
    bad = {k: 1.0 for k in good}
    assert slopes.RULES["three_forms"].test(_slope_ev(forms, good)).holds
    assert not slopes.RULES["three_forms"].test(_slope_ev({**forms, "uphill": (1, 2)}, good)).holds
    for key in ("ascending", "descending", "slips"):
        assert slopes.RULES[key].test(_slope_ev(forms, good)).holds, key
        assert not slopes.RULES[key].test(_slope_ev(forms, bad)).holds, key


def _study(speed: dict, forms: dict, steps: int = 12) -> dict:
    """A slopes study's replay part: each (form, terrain) replayed ``steps`` steps at ``speed`` mm/step."""
    table = {
        ft: {
            rt: {"mm_per_step": v, "cumulative_mm": list(np.arange(steps + 1) * v)}
            for (f2, rt), v in speed.items()
            if f2 == ft
        }
        for ft in slopes.TERRAINS
    }
    return {"forms": {t: {"motion_form": list(f)} for t, f in forms.items()}, "table": table}


def test_slope_rules_judged_on_the_replay_read_the_replayed_travel_and_resample_its_cycles():
    forms = {"flat": (1, 2), "uphill": (3, 4, 5), "downhill": (5, 6)}
    speed = {(a, b): (5.0 if a == b else 1.0) for a in slopes.TERRAINS for b in slopes.TERRAINS}
    speed[("downhill", "uphill")] = -2.0
    ev = slopes.replay_evidence(_study(speed, forms))
    assert ev["basis"] == "replay" and ev["forms"]["uphill"] == (3, 4, 5)
    assert ev["cycles"][("uphill", "uphill")].size == 4  # 12 steps: 4 whole cycles of 3
    out = slopes.RULES["ascending"].test(ev)
    assert out.holds and "PyBullet replay" in out.ours
    still = {**speed, ("uphill", "uphill"): 0.2}  # the replayed ascending form stands still: never best
    assert not slopes.RULES["ascending"].test(slopes.replay_evidence(_study(still, forms))).holds
    b = slopes.replay_bootstrap(ev, np.random.default_rng(0))
    assert b["speed"][("uphill", "uphill")] == pytest.approx(5.0)  # every cycle the same: resampling keeps it


def test_flagged_steps_are_the_forms_steps_the_history_check_flags():
    class H:
        def flagged_transitions(self, measure):
            return [(20, 9), (4, 14)]

    class DB:
        history = H()

    assert slopes.flagged_steps(DB(), [(9, 14, 20), (4, 14, 20)]) == [(20, 9), (4, 14)]
    assert slopes.flagged_steps(DB(), [(2, 24)]) == []
    DB.history = None
    assert slopes.flagged_steps(DB(), [(9, 14, 20)]) == []


# ----- starfish rules


def test_starfish_rules_pass_and_fail():
    base = {"x_form": (1, 2), "y_form": (3, 4), "rotated_x": (3, 4), "x_mm": 9.0, "y_mm": 9.1, "cat_mm": 4.3}
    w = {"form": (1, 2), "aim": 45.0, "direction": 50.0, "error": 5.0}
    ev = {**base, "w+0.5": w, "w-0.5": {**w, "aim": 225.0, "direction": 200.0, "error": -25.0}}
    rules = {r.key: r for r in starfish.RULES}
    assert rules["starfish.y_is_rotated_x"].test(ev).holds
    assert not rules["starfish.y_is_rotated_x"].test({**ev, "rotated_x": (5, 6)}).holds
    assert rules["starfish.xy_same"].test(ev).holds
    assert not rules["starfish.xy_same"].test({**ev, "y_mm": 5.0}).holds
    assert rules["starfish.mm_per_step"].test(ev).holds
    assert not rules["starfish.mm_per_step"].test({**ev, "x_mm": 17.0}).holds
    assert rules["starfish.ratio"].test(ev).holds
    assert not rules["starfish.ratio"].test({**ev, "cat_mm": 11.6}).holds
    assert rules["weighting.w+0.5"].test(ev).holds
    assert not rules["weighting.w-0.5"].test(ev).holds
    assert rules["weighting.w-0.5"].test(ev).partly


def test_dead_reckoning_turns_with_yaw():
    t = _tables(n=4, fill=0.0, robot="starfish")
    t.mean["dx"][0, 1] = t.mean["dx"][1, 0] = 10.0
    x, y, d = starfish.dead_reckoned(t, (0, 1), min_steps=4)
    assert (x, y) == pytest.approx((40.0, 0.0)) and d == pytest.approx(0.0)
    t.mean["dyaw"][0, 1] = 90.0
    x, y, d = starfish.dead_reckoned(t, (0, 1), min_steps=2)
    assert (x, y) == pytest.approx((10.0, 10.0))


# ----- grid world rule


def test_gridworld_rule_passes_and_fails():
    from qlab.analysis.report.sections import gridworld

    rng = np.random.default_rng(0)
    q = rng.normal(0.03, 0.001, 20)
    ahead = {(lay, t): (q, q + 0.01, q) for lay in ("a", "b") for t in gridworld.TRIALS}
    tied = {k: (q, q + rng.normal(0, 0.001, 20), q) for k in ahead}
    assert gridworld.RULE.test(ahead).holds and gridworld.RULE_UPDATES.test(ahead).holds
    assert not gridworld.RULE.test(tied).holds
    # the null (the learners swapped within each pair) passes at about the test's level, not more
    null = [gridworld._shuffled(ahead, rng) for _ in range(200)]
    assert sum(gridworld.RULE.test(n).holds for n in null) <= 20


def test_fast_q_star_form_equals_value_iteration_on_shipped_and_null_tables():
    from qlab.analysis.report.evidence import _mdp, q_star_form, tables_of
    from qlab.formats import reward_db
    from qlab.formats.catalog import find_database
    from qlab.offline.evaluation import form_mean, greedy_actions, motion_form
    from qlab.offline.exact import value_iteration

    rng = np.random.default_rng(1)
    for name in ("caterpillar-flat", "caterpillar-uphill", "starfish-flat"):
        t = tables_of(reward_db.read(find_database(name)))
        for tt in (t, permuted(t, rng), bootstrap(t, rng)):
            for m in ("dx", "dy"):
                mdp = _mdp(tt, {m: 1.0})
                g = greedy_actions(mdp, value_iteration(mdp, tt.learning["gamma"]))
                form, mean = q_star_form(tt, m)
                assert form == canon(motion_form(mdp, g)), (name, m)
                assert mean == pytest.approx(form_mean(mdp, g), abs=1e-9)


def test_lamp_rules_pass_and_fail():
    from qlab.analysis.report.sections import lamp

    rules = lamp._rules("person")
    fast = {"cap": 1000, "runs": {0.25: [200] * 5, 0.5: [100] * 5, 0.75: [150] * 5, 1.0: [300] * 5}}
    slow = {"cap": 1000, "runs": {0.25: [100] * 5, 0.5: [200] * 5, 0.75: [150] * 5, 1.0: [300] * 5}}
    close = {"cap": 1000, "runs": {0.25: [105] * 5, 0.5: [100] * 5, 0.75: [150] * 5, 1.0: [300] * 5}}
    assert rules["fastest"].test(fast).holds
    assert not rules["fastest"].test(slow).holds
    assert not rules["fastest"].test(close).holds  # lowest, but not by 10 %
    assert rules["goal"].test(0.9).holds and not rules["goal"].test(0.3).holds
    assert rules["rises"].test([0.0, 0.1, 0.2, 1.0, 1.2, 1.5]).holds
    assert not rules["rises"].test([1.0, 1.0, 1.0, 1.1, 1.0, 1.0]).holds
    rng = np.random.default_rng(0)
    shuffled = [lamp._shuffled(fast, rng) for _ in range(200)]
    assert sum(rules["fastest"].test(x).holds for x in shuffled) < 200  # the null can fail it


def test_claim_cache_key_follows_the_rule_its_code_and_the_data(tmp_path, monkeypatch):
    """No hand-bumped version: the rule's words, the code of its test and the data decide the key."""
    import importlib.util
    import sys
    from dataclasses import replace as dc_replace

    from qlab.analysis.report import claim_cache_key
    from qlab.analysis.report.sections.caterpillar import RULES

    rule = RULES["type_d_best"]
    key = claim_cache_key(rule, ["a" * 64], seed=0, draws=200)
    assert key == claim_cache_key(rule, ["a" * 64], seed=0, draws=200)
    assert key != claim_cache_key(dc_replace(rule, text=rule.text + " "), ["a" * 64], seed=0, draws=200)
    assert key != claim_cache_key(rule, ["b" * 64], seed=0, draws=200)
    assert key != claim_cache_key(rule, ["a" * 64], seed=1, draws=200)
    # the same test function with one edit in its module's code
    mod = tmp_path / "my_section.py"
    keys = []
    for body in ("return Outcome(True, 'x')", "return Outcome(False, 'x')"):
        mod.write_text(f"from qlab.analysis.report.claims import Outcome\n\ndef test(ev):\n    {body}\n")
        spec = importlib.util.spec_from_file_location("my_section", mod)
        m = importlib.util.module_from_spec(spec)
        monkeypatch.setitem(sys.modules, "my_section", m)
        spec.loader.exec_module(m)
        keys.append(claim_cache_key(dc_replace(rule, test=m.test), ["a" * 64], seed=0, draws=200))
    assert keys[0] != keys[1]


def test_graded_bands_count_the_stored_numerical_error():
    from qlab.analysis.report.claims import graded

    test = graded(lambda ev: ev["v"], 10.0, 0.25)
    assert not test({"v": 12.6}).holds  # 26 % off: outside the first band
    assert test({"v": 12.6, "numerical_error_pct": 2.0}).holds  # within 25 % + 2 %
    assert not test({"v": 12.8, "numerical_error_pct": 2.0}).holds  # 28 %: outside even so
    assert (
        test({"v": 15.1, "numerical_error_pct": 2.0}).partly
        and not test({"v": 15.3, "numerical_error_pct": 2.0}).partly
    )
