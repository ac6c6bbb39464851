"""The numerics check: refined settings, the best cycles, the check itself, stored with a database."""

from __future__ import annotations

import itertools
import json
import math
import os
import shutil

import numpy as np
import pytest
from qlab.errors import QlabError
from qlab.formats import numerics as record
from qlab.formats import reward_db
from qlab.measure.numerics import check_numerics, refined, top_cycles
from qlab.sim.world import WorldConfig

from tests.conftest import TWO_JOINT_TOML, TWO_JOINT_URDF, run_cli


def _brute_force(dx, k, max_len):
    s = dx.shape[0]
    found = []
    for n in range(1, max_len + 1):
        for first in range(s):
            for rest in itertools.permutations(range(first + 1, s), n - 1):
                c = (first, *rest)
                found.append((float(np.mean([dx[c[i], c[(i + 1) % n]] for i in range(n)])), c))
    found.sort(key=lambda f: (-f[0], f[1]))
    return [(c, v) for v, c in found[:k]]


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_top_cycles_are_the_best_simple_cycles_by_brute_force(seed):
    dx = np.random.default_rng(seed).normal(size=(7, 7))
    got = top_cycles(dx, 10, 4)
    want = _brute_force(dx, 10, 4)
    assert [c for c, _ in got] == [c for c, _ in want]
    np.testing.assert_allclose([v for _, v in got], [v for _, v in want], rtol=1e-12)


def test_top_cycles_skip_transitions_never_measured():
    dx = np.full((4, 4), 1.0)
    dx[0, 1] = 50.0  # the best edge, but its way back is unmeasured
    dx[1, 0] = np.nan
    assert all((0, 1) != c[:2] for c, _ in top_cycles(dx, 10, 2))


def test_refined_settings_halve_the_step_and_keep_the_correction_per_second():
    w = WorldConfig()
    r = WorldConfig(**refined(w))
    assert r.time_step == w.time_step / 2 and r.solver_iterations == 2 * w.solver_iterations
    assert r.check_every * r.time_step == pytest.approx(w.check_every * w.time_step)
    assert (1 - r.position_gain) ** 2 == pytest.approx(1 - w.position_gain)
    assert r.pile_model == w.pile_model and r.transition_cap == w.transition_cap


def _check(**kw):
    base = {
        "time_step": 1 / 960,
        "solver_iterations": 100,
        "pile_model": "off",
        "reference_time_step": 1 / 1920,
        "reference_solver_iterations": 200,
        "transitions": 100,
        "transition_error_se": 0.5,
        "transition_error_sd": 0.12,
        "within_2se": 0.9,
        "cycles": ({"cycle": "1-2", "mm_per_step": 5.0, "reference_mm_per_step": 5.05, "change_pct": 1.0},),
        "cycle_error_pct": 1.0,
        "reproduces_database_mm": 0.0,
    }
    return record.NumericsCheck(**(base | kw))


@pytest.mark.parametrize(
    ("kw", "passes"),
    [
        ({}, True),
        ({"cycle_error_pct": 2.6}, False),
        ({"transition_error_se": 1.01}, False),
        ({"cycle_error_pct": 2.5}, True),
    ],
)
def test_the_criterion_is_the_declared_one(kw, passes):
    c = _check(**kw)
    assert c.passes is passes
    assert c.to_dict()["passes"] is passes
    assert record.NumericsCheck.from_dict(json.loads(json.dumps(c.to_dict()))) == c


@pytest.fixture(scope="module")
def noisy_db(tmp_path_factory):
    """The two-joint robot, 2 repeats with the rig's noise (a repeat sd to measure against)."""
    from qlab.measure.builder import BuildConfig, build

    root = tmp_path_factory.mktemp("numerics")
    robot = root / "inchworm"
    robot.mkdir()
    (robot / "inchworm.urdf").write_text(TWO_JOINT_URDF)
    (robot / "robot.toml").write_text(TWO_JOINT_TOML)
    (summary,) = build(
        [BuildConfig(str(robot / "robot.toml"), "flat", repeats=2)], root / "db", workers=1, progress=False
    )
    return summary.path


def test_the_check_reproduces_the_database_and_is_stored_with_it(noisy_db, tmp_path):
    path = tmp_path / noisy_db.name
    shutil.copy(noisy_db, path)
    db = reward_db.read(path)
    assert db.numerics is None
    check = check_numerics(db, workers=1, sample=30, top=3, cycle_reps=3)
    assert check_numerics(db, workers=2, sample=30, top=3, cycle_reps=3) == check  # any workers, the same record
    assert check.reproduces_database_mm == 0.0  # the base run is the database's own repeat 0, bit for bit
    assert check.transitions > 0 and math.isfinite(check.transition_error_se)
    assert len(check.cycles) == 3 and math.isfinite(check.cycle_error_pct)
    assert check.time_step == WorldConfig().time_step and check.reference_time_step == check.time_step / 2
    reward_db.store_numerics_check(path, check)
    again = reward_db.read(path)
    assert again.numerics == check
    from qlab.analysis.report.evidence import tables_of

    assert tables_of(again).numerical_error_pct == check.cycle_error_pct  # the report's graded bands count it
    assert tables_of(db).numerical_error_pct == 0.0
    for k in ("dx", "dy", "dyaw", "steps"):
        np.testing.assert_array_equal(again.samples[k], db.samples[k])
    assert again.attrs["created_utc"] == db.attrs["created_utc"]
    assert reward_db.verify(path).ok
    proc = run_cli("show", path)
    assert proc.returncode == 0, proc.stderr
    assert "numerics" in proc.stdout and "against 1/1920 s, 200 iterations" in proc.stdout


def test_a_database_without_a_check_says_so(noisy_db):
    proc = run_cli("show", noisy_db)
    assert "numerics      not checked" in proc.stdout


def test_storing_refuses_a_malformed_check_and_leaves_the_file(noisy_db, tmp_path):
    path = tmp_path / noisy_db.name
    shutil.copy(noisy_db, path)
    before = path.read_bytes()
    with pytest.raises(QlabError):
        reward_db.store_numerics_check(path, {"format": "something else"})
    assert path.read_bytes() == before


def test_a_failed_publish_leaves_the_file_and_no_temp_files(noisy_db, tmp_path, monkeypatch):
    import errno

    path = tmp_path / noisy_db.name
    shutil.copy(noisy_db, path)
    before = path.read_bytes()

    def full(*a, **k):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(os, "replace", full)
    with pytest.raises(QlabError, match="space"):
        reward_db.store_numerics_check(path, _check())
    monkeypatch.undo()
    assert path.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == [path.name]


def test_a_one_repeat_database_is_not_checked(tiny_db):
    with pytest.raises(QlabError, match="at least 2 repeats"):
        check_numerics(reward_db.read(tiny_db))


@pytest.mark.slow
def test_build_check_numerics_json_gives_the_figures_and_stores_them(user_robot_dir, tmp_path):
    out = tmp_path / "dbs"
    args = ("build", user_robot_dir / "robot.toml", "--repeats", "2", "--workers", "2", "--out", out, "--quiet")
    proc = run_cli(*args, "--check-numerics", "--json", timeout=900)
    assert proc.returncode == 0, proc.stderr
    (row,) = json.loads(proc.stdout)["databases"]
    n = row["numerics"]
    assert set(n) >= {"cycle_error_pct", "transition_error_se", "passes", "criterion"}
    assert n["reproduces_database_mm"] == 0.0
    assert n["passes"] == (n["cycle_error_pct"] <= 2.5 and n["transition_error_se"] <= 1.0)
    # rerun: the database is up to date and its stored check is read, not run again
    proc = run_cli(*args, "--json")
    (again,) = json.loads(proc.stdout)["databases"]
    assert again["skipped"] and again["numerics"] == n
    proc = run_cli(*args, "--no-check-numerics", "--json")
    assert json.loads(proc.stdout)["databases"][0]["numerics"] is None
    proc = run_cli(*args, "--check-numerics", "--no-check-numerics")
    assert proc.returncode != 0 and "not both" in proc.stderr


@pytest.mark.parametrize(
    ("cert", "err", "holds"),
    [
        ({"lower": 10.0, "upper": 10.5, "tolerance": 0.1, "certified": True}, 1.0, True),  # 10.605 - 9.9 <= 0.99
        ({"lower": 10.0, "upper": 10.5, "tolerance": 0.1, "certified": True}, 3.0, False),  # 10.815 - 9.7 > 0.97
        ({"lower": 10.0, "upper": 10.5, "tolerance": 0.1, "certified": False}, 0.0, False),
        ({"lower": None, "upper": 10.5, "tolerance": 0.1, "certified": True}, 0.0, False),
    ],
)
def test_a_certificate_counts_the_numerical_error(cert, err, holds):
    assert _check(cycle_error_pct=err).certificate_holds(cert) is holds


@pytest.mark.slow
def test_an_adaptive_build_checks_its_certificate_cycles(user_robot_dir, tmp_path):
    args = ("build", user_robot_dir / "robot.toml", "--adaptive", "--tolerance", "0.2", "--out", tmp_path, "--quiet")
    proc = run_cli(*args, "--workers", "2", "--json", timeout=900)
    assert proc.returncode == 0, proc.stderr
    (row,) = json.loads(proc.stdout)["databases"]
    n = row["numerics"]
    assert n["transitions"] == 0 and n["transition_error_se"] is None  # no tours to sample
    assert 1 <= len(n["cycles"]) <= 2 and {c["cycle"] for c in n["cycles"]} <= {
        "-".join(map(str, row["certificate"]["cycle"])),
        "-".join(map(str, row["certificate"]["challenger"])),
    }
    want = record.NumericsCheck.from_dict(n).certificate_holds(row["certificate"])
    assert row["certified_with_numerics"] is want
    text = run_cli(*args).stdout
    assert "numerics: the certificate's cycles move" in text
