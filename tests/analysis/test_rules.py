"""The report's rules register themselves: each with its section, graded or not, and two cases.

Every registered rule must hold on its ``holds`` case and must not on its ``fails`` case (so every
rule can come out either way), and a section that does not judge one of its rules stops the report.
"""

from __future__ import annotations

import pytest
from qlab.analysis.report import SECTIONS, Section
from qlab.analysis.report import sections as _sections  # noqa: F401  (registers every section and rule)
from qlab.analysis.report.claims import RULES, Rule, RuleRegistry
from qlab.errors import QlabError

KEYS = list(RULES)


def test_every_section_with_claims_registered_rules():
    assert len(RULES) >= 20
    assert {RULES[k].section for k in KEYS} == set(SECTIONS) - {"calibration"}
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
