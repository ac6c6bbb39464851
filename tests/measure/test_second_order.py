"""History-aware rewards: measured (previous, current, next) triples, stored, and used by the predictions."""

from __future__ import annotations

import json

import numpy as np
import pytest
from qlab.errors import QlabError
from qlab.formats import reward_db
from qlab.formats.second_order import SecondOrder
from qlab.measure.second_order import _record, _triples, _walk, candidate_cycles, measure_second_order
from qlab.offline.evaluation import history_steps, predict

from tests.conftest import run_cli


def _record_of(triples, dx):
    n = len(triples)
    z = np.zeros(n)
    return SecondOrder(
        np.asarray(triples), {"dx": dx, "dy": z, "dyaw": z}, {"dx": z, "dy": z, "dyaw": z}, [4] * n, ((1, 2),), 4, 3, 48
    )


def test_a_walk_round_a_cycle_gives_each_step_its_cycle_context():
    walk = _walk((2, 14, 20), rounds=2)
    assert walk == [2, 14, 20, 2, 14, 20, 2, 14, 20, 2]
    assert _triples(walk, 3) == [(20, 2, 14), (2, 14, 20), (14, 20, 2)] * 2  # step i: walk[i] -> walk[i + 1]


def test_record_round_trips_and_the_cycle_mean_takes_measured_triples():
    rec = _record_of([(2, 1, 2), (1, 2, 1)], [5.0, 7.0])
    assert SecondOrder.from_dict(rec.to_dict()) == rec
    table = np.full((3, 3), 1.0)
    assert rec.cycle_mean((1, 2), table) == (6.0, 2)
    assert rec.cycle_mean((0, 1), table) == (1.0, 0)
    with pytest.raises(QlabError, match="malformed"):
        SecondOrder.from_dict({"format": "qlab-second-order", "triples": "x"})


class _Table:
    def __init__(self, so):
        self.mean = {k: np.ones((3, 3)) for k in ("dx", "dy", "dyaw")}
        self.mean["dyaw"] = np.zeros((3, 3))
        self.second_order = so


def test_predict_uses_a_triple_where_the_step_has_its_predecessor():
    t = _Table(_record_of([(2, 1, 2)], [5.0]))
    seq = [1, 2, 1, 2, 1]  # steps: 1->2 (no predecessor), 2->1 from 1, 1->2 from 2 (measured), 2->1 from 1
    x = predict(t, seq)[:, 0]
    assert list(np.diff(x)) == [1.0, 1.0, 5.0, 1.0]
    assert history_steps(t, seq) == 1
    assert list(np.diff(predict(t, seq, history=False)[:, 0])) == [1.0] * 4


def test_record_from_runs_discards_the_first_round():
    cycle = (0, 4)
    walk = _walk(cycle, 2)  # 0 4 0 4 0 4 0: six steps, the first two discarded
    done = {"0-4@0": {m: [99.0, 99.0, 1.0, 2.0, 1.0, 2.0] for m in ("dx", "dy", "dyaw")}}
    rec = _record(done, [cycle], sessions=1, rounds=2)
    look = rec.lookup
    assert look[(4, 0, 4)][0] == 1.0 and look[(0, 4, 0)][0] == 2.0
    assert rec.executions == len(walk) - 1 and set(rec.count.tolist()) == {2}


def test_measured_triples_are_stored_and_replay_says_it_uses_them(tmp_path, six_repeat_db):
    import shutil

    out = tmp_path / "db"
    out.mkdir()
    path = out / six_repeat_db.name
    shutil.copy(six_repeat_db, path)
    rec = measure_second_order(path, cycles=[(0, 4)], sessions=2, rounds=2, workers=2)
    db = reward_db.read(path)
    assert db.second_order == rec and rec.executions == 2 * 6
    assert set(rec.lookup) == {(4, 0, 4), (0, 4, 0)}
    assert not list(out.glob(".*history-ckpt*")) and not list(out.glob(".*.lock"))
    show = run_cli("show", path).stdout
    assert "history-aware: 2 (previous, current, next) triples" in show
    rep = run_cli("replay", path, "--cycle", "0,4", "--transitions", "6")
    assert rep.returncode == 0, rep.stderr
    assert "predicted steps from history-aware rewards" in rep.stdout
    learn = run_cli("learn", path, "--steps", "2000", "--runs", "1", "--json")
    aware = json.loads(learn.stdout)["history_aware"]
    assert aware["triples"] == 2 and aware["optimum_steps_from_triples"] <= len(aware["optimum"].split("-"))
    db_path_cycles = candidate_cycles(db)  # its history check exists: the candidates can be asked for
    assert isinstance(db_path_cycles, list)


def test_a_database_without_a_history_check_has_no_candidates_to_measure(tiny_db):
    db = reward_db.read(tiny_db)
    import dataclasses

    bare = dataclasses.replace(db, attrs={k: v for k, v in db.attrs.items() if k != "history_check"})
    with pytest.raises(QlabError, match="no history check"):
        candidate_cycles(bare)


def test_the_history_aware_mdp_without_triples_has_the_tables_optimum_and_with_one_uses_it(tiny_db):
    import dataclasses

    from qlab.offline.exact import max_mean_cycle
    from qlab.offline.mdp import TabularMDP

    db = reward_db.read(tiny_db)
    first = max_mean_cycle(TabularMDP.from_database(db, "rx"))
    pairs = TabularMDP.second_order(db, "rx")
    assert pairs.n_states == db.n_states**2 and pairs.posture_of is not None
    second = max_mean_cycle(pairs)
    assert second.states == first.states and second.mean == pytest.approx(first.mean)
    # a measured triple that makes the cycle 0-4 far better than anything in the table
    rec = _record_of([(4, 0, 4), (0, 4, 0)], [100.0, 100.0])
    boosted = dataclasses.replace(db, attrs={**db.attrs, "second_order": rec.to_dict()})
    best = max_mean_cycle(TabularMDP.second_order(boosted, "rx"))
    assert best.states == (0, 4) and best.mean == pytest.approx(100.0)


def test_learn_history_prints_the_history_aware_mdp(tiny_db):
    proc = run_cli("learn", tiny_db, "--history", "--steps", "2000", "--runs", "1")
    assert proc.returncode == 0, proc.stderr
    assert "the history-aware MDP: 81 (previous, current) states; no measured triples" in proc.stdout


def test_history_measurement_resumes_from_its_checkpoint(tmp_path, six_repeat_db):
    """A run kept in the checkpoint (as after an interrupt) is used, not executed again."""
    import json
    import shutil

    from qlab.formats.reward_db import read
    from qlab.measure.builder import BuildConfig
    from qlab.measure.second_order import MEASURES, _Progress

    path = tmp_path / six_repeat_db.name
    shutil.copy(six_repeat_db, path)
    db = read(path)
    names = {f for f in BuildConfig.__dataclass_fields__}
    cd = BuildConfig.from_dict({k: v for k, v in db.attrs["config"].items() if k in names}).to_dict()
    key = json.dumps({"config": cd, "cycles": [(0, 4)], "sessions": 2, "rounds": 1}, sort_keys=True)
    planted = {m: [99.0, 99.0, 123.0, 321.0] for m in MEASURES}  # walk 0 4 0 4 0: four steps, two kept
    _Progress(path, key).save("0-4@0", planted)
    rec = measure_second_order(path, cycles=[(0, 4)], sessions=2, rounds=1, workers=1)
    look_counts = dict(zip(map(tuple, rec.triples.tolist()), rec.count.tolist(), strict=True))
    assert look_counts == {(4, 0, 4): 2, (0, 4, 0): 2}
    # session 0's kept steps are the planted ones: the mean of (4, 0, 4) mixes 123 with session 1's value
    i = [tuple(t) for t in rec.triples.tolist()].index((4, 0, 4))
    assert rec.mean["dx"][i] > 50
    assert not _Progress(path, key).path.exists()


def test_history_aware_rewards_are_format_version_3_and_checked_on_read(tmp_path, six_repeat_db):
    """A file with triples is version 3; relabelled 2 it is refused, and a malformed record is refused on read."""
    import json
    import shutil

    import h5py
    from qlab.formats import h5io

    path = tmp_path / six_repeat_db.name
    shutil.copy(six_repeat_db, path)
    measure_second_order(path, cycles=[(0, 4)], sessions=1, rounds=1, workers=1)
    assert reward_db.read(path).attrs["format_version"] == 3

    def edited(name, edit):
        p = tmp_path / name
        shutil.copy(path, p)
        with h5py.File(p, "r+") as f:
            edit(f)
            h5io.write_digest(f)  # a consistent file, not a damaged one
        return p

    old = edited("v2.h5", lambda f: f.attrs.__setitem__("format_version", np.int64(2)))
    with pytest.raises(QlabError, match="version-3 contents") as exc:
        reward_db.read(old)
    assert "\n" not in str(exc.value)

    def bad_record(f):
        d = json.loads(f.attrs["second_order"])
        d["triples"] = [[0, 4, 99]]
        f.attrs["second_order"] = json.dumps(d)

    with pytest.raises(QlabError, match="second_order"):
        reward_db.read(edited("bad.h5", bad_record))


def test_a_forms_step_travel_takes_its_measured_triple(tiny_db):
    import dataclasses

    from qlab.analysis.forms import form_travels

    db = reward_db.read(tiny_db)
    plain = form_travels(db, (0, 4))
    rec = _record_of([(4, 0, 4)], [42.0])  # step 0 -> 4 entered from 4, as the form runs it
    aware = dataclasses.replace(db, attrs={**db.attrs, "second_order": rec.to_dict()})
    assert form_travels(aware, (0, 4)) == (42.0, plain[1])
    assert form_travels(aware, (0, 4), history=False) == plain
