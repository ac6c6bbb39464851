"""The report's rules register themselves: each with its section, graded or not, and two cases.

Every registered rule must hold on its ``holds`` case and must not on its ``fails`` case (so every
rule can come out either way), and a section that does not judge one of its rules stops the report.
"""

from __future__ import annotations

import numpy as np
import pytest
from qlab.analysis.report import SECTIONS, Section
from qlab.analysis.report import sections as _sections  # noqa: F401  (registers every section and rule)
from qlab.analysis.report.claims import RULES, Rule, RuleRegistry
from qlab.errors import QlabError

KEYS = list(RULES)


def test_every_section_with_claims_registered_rules():
    assert len(RULES) >= 20
    # calibration judges its targets by its own record; robustness judges the other sections' rules over many robots
    assert {RULES[k].section for k in KEYS} == set(SECTIONS) - {"calibration", "robustness"}
    assert {k for k in KEYS if RULES[k].graded} >= {"caterpillar.mm_per_step", "starfish.mm_per_step", "starfish.ratio"}


@pytest.mark.parametrize("key", KEYS)
def test_every_rule_holds_on_its_passing_case_and_not_on_its_failing_case(key):
    reg = RULES[key]
    assert reg.rule.test(reg.holds()).holds is True, key
    assert reg.rule.test(reg.fails()).holds is False, key


def test_a_rule_registered_twice_under_one_key_is_refused():
    reg = RuleRegistry()
    r = Rule("x.y", "src", "claim", "paper", "holds if it does", lambda ev: None)
    reg.add(r, section="a", holds=lambda: 1, fails=lambda: 0)
    reg.add(r, section="a", holds=lambda: 1, fails=lambda: 0)  # the same rule again (a module imported twice)
    with pytest.raises(ValueError, match="registered twice"):
        reg.add(
            Rule("x.y", "src", "claim", "paper", "another text", lambda ev: None), section="a", holds=int, fails=int
        )
    assert reg.missing("a", []) == ["x.y"] and reg.missing("a", ["x.y"]) == []


def test_a_section_that_leaves_out_a_registered_rule_stops_the_report(monkeypatch, tmp_path):
    from qlab.analysis.report import reproduce

    def build(ctx):  # the grid world's section without its claim
        return Section("gridworld", "Grid world")

    monkeypatch.setitem(SECTIONS._items, "gridworld", (SECTIONS._items["gridworld"][0], build))
    with pytest.raises(QlabError, match="did not judge its rule.*gridworld.two_mode_better"):
        reproduce(tmp_path / "out", only=["gridworld"], progress=False, cache=False)


def _effect_rule():
    from qlab.analysis.report.claims import Effect, Outcome

    def test(d):
        eff = Effect.of_mean(d, paper=14.0)
        return Outcome(eff.ci95[0] > 0, f"{eff.estimate:+.1f}", eff.estimate, effect=eff)

    return Rule("x.effect", "src", "claim", "+14", "holds if the 95 % interval of the mean lies above 0", test)


def test_a_sample_too_small_to_decide_is_inconclusive_with_its_interval_and_the_samples_needed():
    from qlab.analysis.report.claims import judge

    small = judge(_effect_rule(), np.array([10.0, -30.0, 20.0, -5.0, 12.0]))
    assert small.verdict == "inconclusive" and small.n == 5
    lo, hi = small.ci95
    assert lo < 0 < 14 < hi and small.n_needed > 5 and "cannot decide" in small.reason
    rng = np.random.default_rng(0)
    big = judge(_effect_rule(), 14.0 + rng.normal(0, 20, 200))
    assert big.verdict == "reproduced" and big.ci95[0] > 0 and big.reason == ""
    none = judge(_effect_rule(), rng.normal(0, 2, 200))  # a tight interval around 0: not the paper's effect
    assert none.verdict == "not reproduced"


def test_the_pooled_grid_test_reproduces_a_2_percent_effect_with_enough_samples_and_not_none():
    from qlab.analysis.report.claims import judge
    from qlab.analysis.report.sections import gridworld as G

    rng = np.random.default_rng(1)
    ev = G._case(0.02, n=40)
    claim = judge(
        G.RULE,
        ev,
        null=[G._shuffled(ev, rng) for _ in range(200)],
        bootstrap=[G._resampled(ev, rng) for _ in range(200)],
    )
    assert claim.verdict == "reproduced" and claim.ci95[0] > 0 and claim.n == 40
    ev0 = G._case(0.0, n=40)
    assert judge(G.RULE, ev0, null=[G._shuffled(ev0, rng) for _ in range(200)]).verdict == "not reproduced"


@pytest.mark.parametrize("terrain", ["uphill", "downhill"])
def test_a_standing_still_form_is_never_best_at_advancing(terrain):
    """-0.05 mm/step against forms sliding back at -0.22: it leads, but it does not advance."""
    from qlab.analysis.report.sections import slopes as S

    key = "ascending" if terrain == "uphill" else "descending"
    others = {f"{t}_on_{terrain}": -0.22 for t in S.TERRAINS if t != terrain}
    ev = S._case(**{f"{terrain}_on_{terrain}": -0.05}, **others)
    out = S.RULES[key].test(ev)
    assert not out.holds and "does not advance" in out.ours


@pytest.mark.parametrize("key", KEYS)
def test_every_rule_gives_a_measured_reason_when_it_misses(key):
    """On its failing case every registered rule's miss carries one sentence of measured cause."""
    from qlab.analysis.report.claims import judge

    reg = RULES[key]
    claim = judge(reg.rule, reg.fails())
    if claim.verdict in ("not reproduced", "differs", "inconclusive"):
        assert claim.reason and any(ch.isdigit() for ch in claim.reason), (key, claim.reason)


def test_the_opening_says_what_reproduces_what_does_not_and_why_with_counts():
    from qlab.analysis.report.claims import judge
    from qlab.analysis.report.html import findings

    regs = [RULES[k] for k in KEYS[:6]]
    claims = [judge(r.rule, r.holds()) for r in regs[:3]] + [judge(r.rule, r.fails()) for r in regs[3:]]
    text = findings(claims)
    assert len(text) == 3 and text[0].startswith(f"Of {len(claims)} claims")
    misses = [c for c in claims if c.verdict in ("not reproduced", "differs")]
    if misses:
        assert f"{len(misses)} do not" in text[1] and misses[0].reason in text[1]
