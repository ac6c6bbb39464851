"""The grid world of seed 000 and the qlab gridworld verb."""

from __future__ import annotations

import json

import numpy as np
import pytest

import lab.cli
from lab.errors import QlabError
from lab.offline.gridworld import FAIL_REWARD, LAYOUT, SUCCESS_REWARD, gridworld, parse_layout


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


def test_cli_gridworld_json(capsys):
    code = lab.cli.run(["gridworld", "--trials", "20,50", "--iterations", "3", "--json"])
    assert code == 0
    out = json.loads(capsys.readouterr().out)
    assert out["trials"] == [20, 50] and out["iterations"] == 3
    for key in ("q", "two_mode"):
        assert len(out[key]["mean"]) == 2
        assert all(0.0 <= m <= 1.0 for m in out[key]["mean"])
        assert out[key]["mean"][1] > out[key]["mean"][0]  # more trials, closer to Q*


def test_cli_gridworld_human(capsys):
    assert lab.cli.run(["gridworld", "--trials", "10", "--iterations", "2"]) == 0
    out = capsys.readouterr().out
    assert "Q-learning" in out and "two-mode" in out


@pytest.mark.parametrize(
    "argv",
    [
        ["gridworld", "--trials", "0"],
        ["gridworld", "--trials", "ten"],
        ["gridworld", "--iterations", "0"],
        ["gridworld", "--alpha", "nan"],
    ],
)
def test_cli_gridworld_bad_input(argv, capsys):
    assert lab.cli.run(argv) != 0
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "error" in err[0]
