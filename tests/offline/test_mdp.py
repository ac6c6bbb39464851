"""TabularMDP: construction from reward databases, validation, no PyBullet."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
from qlab.errors import QlabError
from qlab.formats import reward_db
from qlab.offline.mdp import TabularMDP

from tests.conftest import synthetic_samples, write_samples, write_synthetic


@pytest.fixture(scope="module")
def cat_db(tmp_path_factory):
    return reward_db.read(write_synthetic(tmp_path_factory.mktemp("db") / "cat.h5"))


def tiny(**over):
    arrays = dict(
        next_state=np.array([[1, 2], [0, 2], [0, 1]]),
        reward=np.array([[0.5, -0.2], [0.1, 1.0], [-1.0, 0.3]]),
        failure=np.zeros((3, 2), bool),
        terminal=np.zeros(3, bool),
        start_states=np.array([0]),
        valid=np.ones((3, 2), bool),
        physical=np.zeros((3, 2)),
    )
    arrays.update(over)
    return TabularMDP(**arrays)


def test_from_database_is_target_posture_mdp(cat_db):
    mdp = TabularMDP.from_database(cat_db, "rx")
    n = cat_db.n_states
    assert mdp.next_state.shape == (n, n)
    assert (mdp.next_state == np.arange(n)[None, :]).all()
    np.testing.assert_array_equal(mdp.reward, cat_db.reward["rx"])
    np.testing.assert_array_equal(mdp.physical, cat_db.mean["dx"])
    assert mdp.start == 12  # the straight caterpillar: both joints at 0
    assert mdp.unit == "mm" and mdp.scale == pytest.approx(cat_db.scale["rx"])
    assert not mdp.episodic and not mdp.terminal.any() and mdp.valid.all()
    np.testing.assert_allclose(mdp.reward * mdp.scale, mdp.physical, rtol=1e-12, atol=1e-12)


def test_from_database_other_rewards_and_start(cat_db):
    mdp = TabularMDP.from_database(cat_db, "ryaw", start=3)
    assert mdp.unit == "deg" and mdp.start == 3
    np.testing.assert_array_equal(mdp.physical, cat_db.mean["dyaw"])


def test_unknown_reward_lists_available(cat_db):
    with pytest.raises(QlabError, match=r"unknown reward 'rz'.*rx, ry, ryaw"):
        TabularMDP.from_database(cat_db, "rz")


def test_bad_start_posture(cat_db):
    with pytest.raises(QlabError, match="start posture 25"):
        TabularMDP.from_database(cat_db, "rx", start=25)


def test_failure_threshold(tmp_path):
    postures, samples = synthetic_samples()
    failed = np.zeros_like(samples["dx"], dtype=bool)
    failed[:, 3, 4] = [True, False]  # half of the repeats failed
    for k in ("dx", "dy", "dyaw", "tilt"):
        samples[k][failed] = np.nan
    samples["failed"] = failed
    path = write_samples(tmp_path / "f.h5", postures, samples)
    db = reward_db.read(path)
    assert not TabularMDP.from_database(db).failure.any()
    mdp = TabularMDP.from_database(db, failure_threshold=0.5)
    assert mdp.failure.sum() == 1 and mdp.failure[3, 4]
    assert not TabularMDP.from_database(db, failure_threshold=1.0).failure.any()
    with pytest.raises(QlabError, match="failure_threshold"):
        TabularMDP.from_database(db, failure_threshold=0.0)


def test_arrays_are_frozen_copies():
    r = np.array([[0.5, -0.2], [0.1, 1.0], [-1.0, 0.3]])
    mdp = tiny(reward=r)
    r[0, 0] = 99.0
    assert mdp.reward[0, 0] == 0.5
    with pytest.raises(ValueError):
        mdp.reward[0, 0] = 1.0
    with pytest.raises(AttributeError):
        mdp.unit = "mm"


@pytest.mark.parametrize(
    ("over", "message"),
    [
        ({"next_state": np.array([[1, 3], [0, 2], [0, 1]])}, "next_state entries"),
        ({"next_state": np.zeros((3, 2)) + 0.5}, "integers"),
        ({"reward": np.array([[np.nan, 0], [0, 0], [0, 0]])}, "reward must be finite"),
        ({"reward": np.zeros((2, 2))}, "reward must have shape"),
        ({"failure": np.zeros((3, 2), int)}, "failure must be a bool"),
        ({"terminal": np.array([True, False, False])}, "start state is terminal"),
        ({"start_states": np.array([5])}, "start_states must lie"),
        ({"valid": np.array([[True, True], [False, False], [True, True]])}, "no valid action"),
    ],
)
def test_validation(over, message):
    with pytest.raises(QlabError, match=message):
        tiny(**over)


def test_nan_allowed_on_invalid_action():
    valid = np.array([[True, False], [True, True], [True, True]])
    mdp = tiny(reward=np.array([[0.5, np.nan], [0.1, 1.0], [-1.0, 0.3]]), valid=valid)
    assert not mdp.valid[0, 1]


def test_offline_simulator_never_imports_pybullet():
    code = (
        "import sys\n"
        "import qlab.offline.mdp, qlab.offline.learners, qlab.offline.evaluation, qlab.offline.exact, qlab.offline.gridworld\n"
        "import qlab.offline.envs, qlab.formats.results, qlab.cli.learn, qlab.cli.gridworld\n"
        "assert 'pybullet' not in sys.modules, 'pybullet imported'\n"
        "print('ok')\n"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == "ok"


def test_arrays_are_c_ordered_for_the_kernels(cat_db):
    mdp = TabularMDP.from_database(cat_db)
    for name in ("next_state", "reward", "failure", "valid", "physical"):
        assert getattr(mdp, name).flags.c_contiguous, name


def test_to_arrays_shapes_and_invalid_actions():
    valid = np.array([[True, False], [True, True], [True, True]])
    mdp = tiny(valid=valid)
    arrays = mdp.to_arrays()
    assert arrays.P.shape == (3, 2, 3) and arrays.R.shape == (3, 2) and arrays.absorbing is None
    np.testing.assert_allclose(arrays.P.sum(axis=2), 1.0)
    assert arrays.P[0, 1, 0] == 1.0  # an invalid action is a self-loop ...
    assert arrays.R[0, 1] == arrays.invalid_reward < mdp.reward[valid].min() - 1e5  # ... far below every reward
    assert arrays.by_action().shape == (2, 3, 3)
    sparse = mdp.to_arrays(sparse=True)
    np.testing.assert_array_equal(sparse.P.toarray().reshape(3, 2, 3), arrays.P)
    assert [m.shape for m in sparse.by_action()] == [(3, 3), (3, 3)]
    with pytest.raises(QlabError, match="finite"):
        mdp.to_arrays(invalid_reward=float("-inf"))
