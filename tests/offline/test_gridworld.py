"""The grid world of [Park 2004], the learner comparison and the qlab gridworld verb."""

from __future__ import annotations

import json

import numpy as np
import pytest
import qlab.cli
from qlab.errors import QlabError
from qlab.offline.gridworld import (
    FAIL_REWARD,
    GRID_DEFAULTS,
    LAYOUT,
    LAYOUTS,
    SUCCESS_REWARD,
    better_learner,
    check_params,
    compare,
    gridworld,
    parse_layout,
    runs_needed,
    study,
)


def test_layout_counts():
    grid, starts = parse_layout(LAYOUT)
    assert grid.shape == (17, 17)
    assert (grid == "S").sum() == 4 and (grid == "F").sum() == 16 and (grid == "G").sum() == 1
    assert starts == [0, 16, 288, 272]  # corners clockwise from the top left


def test_actions_rewards_and_terminals():
    mdp = gridworld()
    assert mdp.n_states == 289 and mdp.n_actions == 4
    live = ~mdp.terminal
    n_valid = mdp.valid.sum(axis=1)
    r, c = np.divmod(np.arange(289), 17)
    edge = (r == 0) | (r == 16) | (c == 0) | (c == 16)
    corner = (r % 16 == 0) & (c % 16 == 0)
    assert (n_valid[live & edge & ~corner] == 3).all()
    assert (n_valid[corner] == 2).all()
    assert (n_valid[live & ~edge] == 4).all()
    assert mdp.terminal.sum() == 17
    assert set(np.unique(mdp.reward[mdp.valid])) == {0.0, SUCCESS_REWARD, FAIL_REWARD}
    np.testing.assert_array_equal(mdp.failure, mdp.valid & (mdp.reward == FAIL_REWARD))
    # moves go where they say: north of (8, 8) is (7, 8)
    assert mdp.next_state[8 * 17 + 8 - 17, 1] == 8 * 17 + 8  # south of (7, 8) is the goal
    assert mdp.reward[7 * 17 + 8, 1] == SUCCESS_REWARD


def test_bad_layouts():
    with pytest.raises(QlabError, match="equal length"):
        parse_layout("S..\n.G")
    with pytest.raises(QlabError, match="success"):
        parse_layout("S..\n...")
    with pytest.raises(QlabError, match="unknown layout"):
        parse_layout("S.X\n..G")


def test_small_layout():
    mdp = gridworld("S.G\n.F.\n...")
    assert mdp.n_states == 9 and mdp.start_states.tolist() == [0]
    assert mdp.failure.sum() == 4


def test_every_layout_has_the_papers_counts_and_a_safe_path():
    for name, text in LAYOUTS.items():
        grid, starts = parse_layout(text)
        assert grid.shape == (17, 17), name
        assert len(starts) == 4 and (grid == "F").sum() == 16 and (grid == "G").sum() == 1, name
        check_params([name])  # every start reaches the success state without failing


def test_unreachable_layout_is_refused():
    with pytest.raises(QlabError, match="cannot reach"):
        check_params(["S.F.\n.F..\nF...\n...G"])


def test_better_learner_rule():
    q = [0.30, 0.31, 0.29, 0.30]
    assert better_learner(q, [0.40, 0.41, 0.39, 0.40])["better"] == "two-mode"
    assert better_learner([0.40, 0.41, 0.39, 0.40], q)["better"] == "q"
    # a difference inside the spread is no verdict (this is the test that must be able to fail)
    v = better_learner(q, [0.31, 0.28, 0.32, 0.30])
    assert v["better"] == "neither" and abs(v["z"]) < 2
    one = better_learner([0.3], [0.9])
    assert one["better"] == "neither" and one["z"] is None and one["se"] is None  # one iteration: spread unknown
    v = better_learner(q, [0.35] * 4)
    assert v["two_mode_ahead"] == 1.0 and v["relative"] == pytest.approx(0.05 / 0.30)


def test_better_learner_null_control():
    """On data without signal (both learners drawn from one distribution) the rule rarely picks one."""
    rng = np.random.default_rng(0)
    picks = [better_learner(rng.normal(0.3, 0.01, 20), rng.normal(0.3, 0.01, 20))["better"] for _ in range(400)]
    assert picks.count("neither") / len(picks) > 0.9


def test_compare_has_no_hidden_cap_and_same_budget():
    res = compare((30,), 3, layout="pinwheel", seed=1)
    assert res["params"]["max_episode_steps"] == GRID_DEFAULTS["max_episode_steps"] >= 1_000_000
    for key in ("q", "two_mode", "q_equal_updates"):
        assert res[key]["cut"] == [0]
        assert len(res[key]["ratios"][0]) == 3
    # the per-update comparison gives Q-learning exactly two-mode's updates
    assert res["q_equal_updates"]["updates"] == res["two_mode"]["updates"]
    assert res["two_mode"]["trial_length"][0] == pytest.approx(res["two_mode"]["updates"][0] / 30)
    assert res["per_trial"][0]["better"] in ("two-mode", "q", "neither")


def test_a_cap_is_counted():
    res = compare((20,), 2, layout="pinwheel", max_episode_steps=5, equal_updates=False)
    assert res["q"]["cut"][0] > 0 and res["two_mode"]["cut"][0] > 0
    assert res["q"]["updates"][0] <= 20 * 5


def test_compare_is_deterministic_and_seeded():
    a = compare((20,), 2, layout="bars", seed=3, equal_updates=False)
    b = compare((20,), 2, layout="bars", seed=3, equal_updates=False)
    c = compare((20,), 2, layout="bars", seed=4, equal_updates=False)
    assert a == b and a["q"]["ratios"] != c["q"]["ratios"]


def test_study_covers_layouts_and_summarises():
    res = study((10, 20), 2, seed=0)
    assert list(res["layouts"]) == list(LAYOUTS) and len(LAYOUTS) >= 3
    assert res["runs"] == runs_needed(2, 2, len(LAYOUTS))
    for row in res["summary"]["per_trial"] + res["summary"]["per_update"]:
        assert sum(row.values()) == len(LAYOUTS)


def test_cli_gridworld_json(capsys):
    code = qlab.cli.run(
        ["gridworld", "--trials", "20,5e1", "--iterations", "3", "--layouts", "pinwheel,scatter", "--json"]
    )
    assert code == 0
    out = json.loads(capsys.readouterr().out)
    assert out["trials"] == [20, 50] and out["iterations"] == 3
    assert list(out["layouts"]) == ["pinwheel", "scatter"]
    for lay in out["layouts"].values():
        for key in ("q", "two_mode", "q_equal_updates"):
            assert len(lay[key]["mean"]) == 2 and len(lay[key]["std"]) == 2
            assert all(0.0 <= m <= 1.0 for m in lay[key]["mean"])
            assert lay[key]["cut"] == [0, 0]
        assert lay["q"]["mean"][1] > lay["q"]["mean"][0]  # more trials, closer to Q*
        assert len(lay["per_trial"]) == len(lay["per_update"]) == 2


def test_cli_gridworld_json_is_strict_with_one_iteration(capsys):
    assert qlab.cli.run(["gridworld", "--trials", "5", "--iterations", "1", "--layouts", "bars", "--json"]) == 0
    json.loads(capsys.readouterr().out, parse_constant=lambda c: pytest.fail(f"non-JSON constant {c}"))


def test_cli_gridworld_human(capsys):
    assert qlab.cli.run(["gridworld", "--trials", "10", "--iterations", "2", "--layouts", "pinwheel"]) == 0
    out = capsys.readouterr().out
    assert "Q-learning" in out and "two-mode" in out and "equal updates" in out and "cut" in out


@pytest.mark.parametrize(
    "argv",
    [
        ["gridworld", "--trials", "0"],
        ["gridworld", "--trials", "ten"],
        ["gridworld", "--trials", "1e11"],
        ["gridworld", "--iterations", "0"],
        ["gridworld", "--iterations", "1e6"],
        ["gridworld", "--alpha", "nan"],
        ["gridworld", "--alpha", "2", "--trials", "5"],
        ["gridworld", "--layouts", "nowhere", "--trials", "5"],
        ["gridworld", "--max-episode-steps", "0", "--trials", "5"],
    ],
)
def test_cli_gridworld_bad_input(argv, capsys):
    assert qlab.cli.run(argv) != 0
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "error" in err[0]


def test_cli_gridworld_help_has_example(capsys):
    with pytest.raises(SystemExit):
        qlab.cli.run(["gridworld", "--help"])
    text = capsys.readouterr().out
    assert "example:" in text and "qlab gridworld --trials" in text and "--tau" in text
