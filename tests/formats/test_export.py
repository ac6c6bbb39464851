"""qlab list and qlab export; the P dictionary of a database, solved by another tabular method."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest

from lab.formats import reward_db
from lab.formats.catalog import find_database
from lab.formats.export import gym_p, table
from lab.offline.exact import value_iteration
from lab.offline.mdp import TabularMDP
from tests.conftest import assert_one_line_error, run_cli


def test_list_shows_shipped_databases(tmp_path):
    proc = run_cli("list", "--json", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    d = json.loads(proc.stdout)
    names = {x["name"] for x in d["databases"]}
    assert {"caterpillar-flat", "starfish-flat"} <= names
    assert {"caterpillar", "starfish"} <= {r["name"] for r in d["robots"]}
    assert_one_line_error(run_cli("list", "--db-dir", tmp_path / "nope"))


def test_find_database_by_name_from_anywhere(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert find_database("caterpillar-flat").is_file()
    with pytest.raises(Exception, match="no database named"):
        find_database("caterpillar-moon")


@pytest.mark.parametrize("fmt", ["csv", "npz", "parquet"])
def test_export_round_trip(tmp_path, fmt):
    out = tmp_path / f"c.{fmt}"
    proc = run_cli("export", "caterpillar-flat", "--to", fmt, "--out", out)
    assert proc.returncode == 0, proc.stderr
    db = reward_db.read(find_database("caterpillar-flat"))
    cols = table(db)
    if fmt == "csv":
        with open(out) as fh:
            assert fh.readline().startswith("# qlab reward database")
            rows = list(csv.DictReader(fh))
        assert len(rows) == 625
        assert float(rows[7]["dx_mean_mm"]) == pytest.approx(cols["dx_mean_mm"][7], rel=1e-8)
    elif fmt == "npz":
        d = np.load(out)
        np.testing.assert_array_equal(d["reward_rx"], cols["reward_rx"])
    else:
        pq = pytest.importorskip("pyarrow.parquet")
        t = pq.read_table(out)
        np.testing.assert_array_equal(t.column("dx_mean_mm").to_numpy(), cols["dx_mean_mm"])
    again = run_cli("export", "caterpillar-flat", "--to", fmt, "--out", out)
    assert_one_line_error(again)  # exists: needs --force


def test_p_dictionary_solved_by_plain_value_iteration():
    db = reward_db.read(find_database("caterpillar-flat"))
    mdp = TabularMDP.from_database(db, "rx")
    p = gym_p(mdp)
    gamma = 0.8
    v = np.zeros(mdp.n_states)
    for _ in range(500):  # value iteration written against P only, as a tabular library would
        v = np.array(
            [max(sum(pr * (r + gamma * v[s2] * (not d)) for pr, s2, r, d in p[s][a]) for a in p[s]) for s in p]
        )
    q = np.array(
        [
            [sum(pr * (r + gamma * v[s2]) for pr, s2, r, _ in p[s][a]) for a in range(mdp.n_actions)]
            for s in range(mdp.n_states)
        ]
    )
    np.testing.assert_allclose(q, value_iteration(mdp, gamma), atol=1e-9)
