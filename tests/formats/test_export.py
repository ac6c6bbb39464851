"""qlab list and qlab export; the P dictionary of a database, solved by another tabular method."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest
from qlab.formats import reward_db
from qlab.formats.catalog import find_database
from qlab.formats.export import gym_p, table
from qlab.offline.exact import value_iteration
from qlab.offline.mdp import TabularMDP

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
    proc = run_cli("export", "caterpillar-flat", "--to", fmt, "--out", out, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    db = reward_db.read(find_database("caterpillar-flat"))
    cols = table(db)
    if fmt == "csv":
        with open(out) as fh:
            rows = list(csv.DictReader(fh))
        assert len(rows) == 625
        assert float(rows[7]["dx_mean_mm"]) == cols["dx_mean_mm"][7]  # 17 digits: exact
    elif fmt == "npz":
        d = np.load(out)
        np.testing.assert_array_equal(d["reward_rx"], cols["reward_rx"])
        assert dict(d["units"].tolist())["dx_mean_mm"] == "mm"
    else:
        pq = pytest.importorskip("pyarrow.parquet")
        t = pq.read_table(out)
        np.testing.assert_array_equal(t.column("dx_mean_mm").to_numpy(), cols["dx_mean_mm"])
        assert t.schema.field("dx_mean_mm").metadata[b"unit"] == b"mm"
        assert json.loads(t.schema.metadata[b"qlab"])["qlab"]["robot"] == "caterpillar"
    again = run_cli("export", "caterpillar-flat", "--to", fmt, "--out", out)
    assert_one_line_error(again)  # exists: needs --force


def test_pandas_reads_the_csv_as_it_is(tmp_path):
    pd = pytest.importorskip("pandas")
    proc = run_cli("export", "caterpillar-flat", "--to", "csv", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    df = pd.read_csv(tmp_path / "caterpillar-flat.csv")  # no options: the file is the table
    assert df.shape[0] == 625
    assert list(df.columns[:2]) == ["from_posture", "to_posture"]
    assert {"dx_mean_mm", "dy_mean_mm", "dyaw_mean_deg", "dx_std_mm", "count", "reward_rx"} <= set(df.columns)
    assert df["from_posture"].dtype.kind == "i" and df["dx_mean_mm"].dtype.kind == "f"
    db = reward_db.read(find_database("caterpillar-flat"))
    row = df[(df.from_posture == 14) & (df.to_posture == 20)].iloc[0]
    assert row.dx_mean_mm == db.mean["dx"][14, 20]
    meta = json.loads((tmp_path / "caterpillar-flat.csv-metadata.json").read_text())
    assert meta["url"] == "caterpillar-flat.csv"
    units = {c["name"]: c["unit"] for c in meta["tableSchema"]["columns"]}
    assert list(units) == list(df.columns)
    assert units["dx_mean_mm"] == "mm" and units["dyaw_mean_deg"] == "deg" and units["from_posture"] == "posture id"
    assert meta["qlab"]["robot"] == "caterpillar" and meta["qlab"]["n_repeats"] == db.n_repeats
    pq = pytest.importorskip("pyarrow")  # noqa: F841 - parquet through pandas, as a user reads it
    run_cli("export", "caterpillar-flat", "--to", "parquet", cwd=tmp_path)
    back = pd.read_parquet(tmp_path / "caterpillar-flat.parquet")
    assert back.shape == df.shape and list(back.columns) == list(df.columns)


def test_an_existing_sidecar_is_not_replaced_without_force(tmp_path):
    side = tmp_path / "c.csv-metadata.json"
    side.write_text("mine")
    proc = run_cli("export", "caterpillar-flat", "--to", "csv", "--out", tmp_path / "c.csv")
    assert_one_line_error(proc)
    assert side.read_text() == "mine" and not (tmp_path / "c.csv").exists()
    proc = run_cli("export", "caterpillar-flat", "--to", "csv", "--out", tmp_path / "c.csv", "--force")
    assert proc.returncode == 0, proc.stderr
    assert json.loads(side.read_text())["url"] == "c.csv"


def test_every_database_verb_takes_db_dir_and_the_env_var(tmp_path):
    import shutil

    mine = tmp_path / "mine"
    mine.mkdir()
    shutil.copy(find_database("caterpillar-flat"), mine / "my-cat.h5")
    for argv in (
        ("show", "my-cat"),
        ("verify", "my-cat"),
        ("learn", "my-cat", "--steps", "2000", "--runs", "1"),
        ("export", "my-cat", "--to", "npz", "--out", tmp_path / "x.npz"),
        ("replay", "my-cat", "--cycle", "14,20", "--transitions", "2"),
    ):
        assert_one_line_error(run_cli(*argv, cwd=tmp_path))  # unknown name without the folder
        proc = run_cli(*argv, "--db-dir", mine, cwd=tmp_path)
        assert proc.returncode == 0, (argv, proc.stderr)
    proc = run_cli("show", "my-cat", cwd=tmp_path, env={"QLAB_DB_DIR": str(mine)})
    assert proc.returncode == 0, proc.stderr
    assert_one_line_error(run_cli("show", "my-cat", "--db-dir", tmp_path / "nope"))


def test_every_verb_reading_a_database_has_db_dir():
    """The parsers, walked: any argument typed as a database comes with --db-dir."""
    import argparse

    from qlab.analysis.cli import build_parser as analyze_parser
    from qlab.cli import args as A
    from qlab.cli import build_parser

    def walk(p, path):
        if any(a.type is A.database for a in p._actions):
            yield path, p
        for a in p._actions:
            if isinstance(a, argparse._SubParsersAction):
                for name, sub in a.choices.items():
                    yield from walk(sub, f"{path} {name}")

    found = list(walk(build_parser(), "qlab")) + list(walk(analyze_parser(), "qlab-analyze"))
    assert {"qlab show", "qlab verify", "qlab learn", "qlab export", "qlab replay"} <= {p for p, _ in found}
    for path, p in found:
        assert any("--db-dir" in a.option_strings for a in p._actions), path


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
