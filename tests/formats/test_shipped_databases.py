"""The databases shipped in databases/: sound, made by the current robots, reproducible."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from qlab.formats import reward_db
from qlab.measure.builder import BuildConfig, make_plan, run_unit
from qlab.robots import load_robot

from tests.conftest import REPO, run_cli

SHIPPED = sorted((REPO / "databases").glob("*.h5"))


def test_the_catalogue_lists_exactly_the_shipped_files_and_the_paper_preset_is_them():
    from qlab.formats.catalog import presets, shipped

    entries = shipped()
    assert {p.name for p in SHIPPED} == {f"{e.name}.h5" for e in entries}
    assert sorted(presets()["paper"]) == sorted((e.robot, e.terrain, e.repeats, e.refine) for e in entries)
    from qlab.cli.build import refined_world

    for e in entries:  # each entry is what its file holds, at the physics the catalogue names
        db = reward_db.read(REPO / "databases" / f"{e.name}.h5")
        assert (db.robot, db.terrain, db.n_repeats) == (e.robot, e.terrain, e.repeats)
        world = db.attrs["config"]["world"]
        want = refined_world({}, e.refine)
        assert (world["time_step"], world["solver_iterations"]) == (want["time_step"], want["solver_iterations"])
        assert db.numerics is not None and db.numerics.passes, e.name  # every shipped database meets the criterion
        assert db.history is not None, e.name


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: p.name)
def test_shipped_database_verifies(path: Path):
    report = reward_db.verify(path)
    assert report.ok, report.problems
    assert run_cli("verify", path).returncode == 0


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: p.name)
def test_shipped_database_matches_current_robot(path: Path):
    db = reward_db.read(path)
    robot = load_robot(db.robot)
    assert db.attrs["urdf_sha256"] == robot.urdf_sha256, (
        f"{path.name} was built from another version of the {db.robot} URDF/robot.toml: "
        "rebuild with `qlab build --preset paper --restart`"
    )
    assert np.array_equal(db.postures, robot.posture_table)
    assert db.complete and db.n_repeats == 16  # the paper preset: 16 repeats for every robot and terrain


@pytest.mark.slow
@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: p.name)
def test_reexecuting_transitions_reproduces_samples(path: Path):
    """20 transitions re-executed from the file's own config give its samples back."""
    db = reward_db.read(path)
    config = BuildConfig.from_dict(db.attrs["config"])
    plan = make_plan(config)
    rng = np.random.default_rng(0)
    units = rng.choice(plan.n_units, size=4, replace=False)
    checked = 0
    for unit in units:
        res = run_unit(config.to_dict(), int(unit), limit=5)
        r, _, _ = plan.unit_range(int(unit))
        for k in ("dx", "dy", "dyaw", "tilt"):
            stored = db.samples[k][r, res["start"], res["target"]]
            np.testing.assert_allclose(res[k], stored, rtol=0, atol=1e-9, err_msg=f"{k} of unit {unit}")
        assert np.array_equal(db.samples["steps"][r, res["start"], res["target"]], res["steps"])
        checked += len(res["dx"])
    assert checked == 20


STARFISH = REPO / "databases" / "starfish-flat.h5"


def test_starfish_database_is_symmetric_under_the_90_degree_turn():
    """A transition and its image under rotate_90 moved the robot alike: dx, dy >= 0.99."""
    from qlab.calibration.held_out import _rotation_correlations

    corr = _rotation_correlations(reward_db.read(STARFISH), "rotate_90")
    assert corr["dx"] >= 0.99 and corr["dy"] >= 0.99, corr


@pytest.mark.xfail(
    strict=True,
    reason="on the converged databases the turns of a transition and its 90-degree image correlate 0.9497, "
    "just below the held-out claim's 0.95 (0.995 on the bristle pile): a finding, reported as not held",
)
def test_starfish_turns_are_symmetric_under_the_90_degree_turn():
    from qlab.calibration.held_out import _rotation_correlations

    corr = _rotation_correlations(reward_db.read(STARFISH), "rotate_90")
    assert corr["dyaw"] >= 0.95, corr


def test_symmetry_check_fails_on_data_without_the_symmetry():
    """The same check on a starfish table whose images are shuffled: the correlations collapse."""
    from qlab.calibration.held_out import _rotation_correlations

    db = reward_db.read(STARFISH)
    rng = np.random.default_rng(0)
    perm = rng.permutation(db.n_states)
    shuffled = type(
        "DB", (), {"robot": db.robot, "mean": {k: db.mean[k][np.ix_(perm, perm)] for k in ("dx", "dy", "dyaw")}}
    )
    corr = _rotation_correlations(shuffled, "rotate_90")
    assert corr["dyaw"] < 0.5 and min(corr["dx"], corr["dy"]) < 0.9, corr


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: p.name)
def test_shipped_database_cites_the_calibration_record(path: Path):
    db = reward_db.read(path)
    robot = load_robot(db.robot)
    assert robot.calibration is not None
    assert db.robot_files[robot.calibration.name] == robot.calibration.read_bytes()


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: p.name)
def test_robot_files_of_a_shipped_database_load_on_their_own(path: Path, tmp_path):
    """The files a database stores, written side by side, are the robot it was built with."""
    db = reward_db.read(path)
    for name, data in db.robot_files.items():
        (tmp_path / name).write_bytes(data)
    spec = load_robot(tmp_path)
    assert spec.urdf_sha256 == db.attrs["urdf_sha256"] and spec.calibration.parent == tmp_path.resolve()
