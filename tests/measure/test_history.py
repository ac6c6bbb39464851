"""The history check: does a transition depend on the posture it was reached from?

Synthetic robots whose travel depends on the predecessor by construction must be flagged, ones
whose travel does not must not; two regimes decided by the rig (not by the predecessor) must be
flagged as multimodal only; a build stores the check and ``qlab show`` prints it.
"""

from __future__ import annotations

import numpy as np
import pytest
from qlab.formats import reward_db
from qlab.formats.history import HistoryCheck
from qlab.measure.builder import repeat_streams
from qlab.measure.history import SETTLED, check_measure, history_of, predecessors
from qlab.measure.tours import random_euler_tour
from qlab.robots import load_robot

from tests.conftest import run_cli

SPEC = load_robot("caterpillar")
POSTURES = SPEC.posture_table
R = 16


@pytest.fixture(scope="module")
def prev():
    return predecessors(SPEC.n_postures, SPEC.home, seed=3, repeats=R, segment_length=625)


def test_predecessors_are_the_tours_own(prev):
    S = SPEC.n_postures
    for r in (0, 7):
        tour = random_euler_tour(S, repeat_streams(3, r)[0], start=SPEC.home)
        assert prev[r, tour[0], tour[1]] == SETTLED
        for i in range(1, tour.size - 1):
            assert prev[r, tour[i], tour[i + 1]] == tour[i - 1]
    assert (prev >= SETTLED).all()  # every transition executed once per repeat
    short = predecessors(S, SPEC.home, seed=3, repeats=1, segment_length=100)
    tour = random_euler_tour(S, repeat_streams(3, 0)[0], start=SPEC.home)
    assert short[0, tour[100], tour[101]] == SETTLED and short[0, tour[101], tour[102]] == tour[100]


def _synthetic(prev, planted: dict, seed: int = 0, noise: float = 0.3) -> np.ndarray:
    """dx of a robot: a base per transition, plus ``effect`` mm where the front joint came from below."""
    rng = np.random.default_rng(seed)
    S = SPEC.n_postures
    base = rng.normal(0, 5, (S, S))
    x = base[None] + rng.normal(0, noise, (R, S, S))
    for (a, b), effect in planted.items():
        p = prev[:, a, b]
        came_up = (p != SETTLED) & (POSTURES[a, 0] > POSTURES[np.where(p == SETTLED, a, p), 0])
        x[:, a, b] += effect * came_up
    return x


# transitions from postures whose front joint is mid-range (26, 0 or -26 deg), so that it arrives
# from above in some repeats and from below in others
PLANTED = {(14, 20): 4.0, (9, 14): 4.0, (12, 22): -4.0, (13, 3): 4.0, (6, 18): -4.0}


def test_a_robot_that_remembers_its_predecessor_is_flagged(prev):
    """Planted: five transitions whose travel changes by 4 mm with the way the front joint came."""
    rec, arrays = check_measure(_synthetic(prev, PLANTED), POSTURES, prev, measure="dx", seed=0)
    flagged = {tuple(map(int, ab)) for ab in zip(*np.nonzero(arrays["flag"]), strict=True)}
    assert set(PLANTED) <= flagged, flagged
    assert len(flagged - set(PLANTED)) <= 1  # at a false discovery rate of 5 %
    assert rec.flagged == len(flagged) and rec.variance_share > 0
    assert rec.rows[0]["flag"] and (rec.rows[0]["from"], rec.rows[0]["to"]) in PLANTED


def test_a_robot_without_memory_is_not_flagged(prev):
    rec, arrays = check_measure(_synthetic(prev, {}), POSTURES, prev, measure="dx", seed=0)
    assert rec.tested == SPEC.n_postures**2
    assert rec.flagged == 0 and rec.multimodal == 0, rec.rows[:3]


def test_two_regimes_of_the_rig_are_multimodal_not_history(prev):
    """Half the rig sessions slip back 5 mm more on one transition, whatever came before it."""
    x = _synthetic(prev, {}, noise=0.2)
    x[::2, 20, 9] -= 5.0
    rec, arrays = check_measure(x, POSTURES, prev, measure="dx", seed=0)
    assert arrays["multimodal"][20, 9] and not arrays["flag"][20, 9]
    row = next(r for r in rec.rows if (r["from"], r["to"]) == (20, 9))
    lo, hi = row["regimes"]
    assert hi - lo == pytest.approx(5.0, abs=0.5)


def test_the_check_is_deterministic_and_round_trips(prev):
    x = _synthetic(prev, PLANTED)
    a, _ = check_measure(x, POSTURES, prev, measure="dx", seed=5)
    b, _ = check_measure(x, POSTURES, prev, measure="dx", seed=5)
    assert a == b
    check = HistoryCheck("features", 999, (a,))
    assert HistoryCheck.from_dict(check.to_dict()) == check


def test_a_build_stores_the_check_and_show_prints_it(six_repeat_db):
    path = six_repeat_db
    db = reward_db.read(path)
    stored = db.history
    assert stored is not None and stored.measure("dx").tested > 0
    assert stored == history_of(db)  # what is stored is what the samples and tours give
    show = run_cli("show", path)
    assert "history" in show.stdout and "depend on the posture before them" in show.stdout


def test_show_of_a_database_without_the_check_says_how_to_add_it(tmp_path, tiny_db):
    import shutil

    path = tmp_path / "old.h5"
    shutil.copy(tiny_db, path)
    db = reward_db.read(path)
    attrs = {k: v for k, v in db.attrs.items() if k != "history_check"}
    reward_db._rewrite(db, path, extra_attrs={k: v for k, v in attrs.items() if k not in reward_db._RESERVED_ATTRS})
    assert reward_db.read(path).history is None
    assert "not checked" in run_cli("show", path).stdout
