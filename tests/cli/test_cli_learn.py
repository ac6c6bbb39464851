"""qlab learn: output, JSON keys, results file, refusal of bad input."""

from __future__ import annotations

import json

import h5py
import numpy as np
import pytest
import qlab.cli
from qlab.formats.results import read_results
from qlab.robots import load_robot

from tests.conftest import REPO, assert_one_line_error, run_cli, write_synthetic


@pytest.fixture(scope="module")
def db_path(tmp_path_factory):
    return write_synthetic(tmp_path_factory.mktemp("learn") / "caterpillar-flat.h5")


def run_json(capsys, *argv):
    code = qlab.cli.run(["learn", *map(str, argv), "--json"])
    captured = capsys.readouterr()
    assert code == 0, captured.err
    return json.loads(captured.out)


def test_json_keys_and_paper_defaults(db_path, capsys):
    out = run_json(capsys, db_path)
    for key in ("motion_form", "mm_per_step", "optimum", "q_star", "converged_step", "updates_per_second"):
        assert key in out
    for key in ("fraction_on_q_star", "fraction_converged", "changed_after_convergence"):
        assert key in out
    assert out["alpha"] == 0.9 and out["gamma"] == 0.8 and out["steps"] == load_robot("caterpillar").learning.steps
    assert out["policy"] == "random" and out["unit"] == "mm" and out["start"] == 12
    assert len(out["runs"]) == 3
    for run in out["runs"]:
        assert set(run) >= {"motion_form", "mm_per_step", "curve"}
        assert run["curve"]["step"][0] == 0 and run["curve"]["step"][-1] == out["steps"]
        assert len(run["curve"]["step"]) == len(run["curve"]["mm_per_step"]) == out["steps"] // 100 + 1
        assert run["on_q_star"] == (run["motion_form"] == out["q_star"]["motion_form"])
    assert out["fraction_on_q_star"] == np.mean([r["on_q_star"] for r in out["runs"]])
    # the planted fast cycle is the exact optimum and the learners find it
    assert out["optimum"]["motion_form"] == [2, 14, 20]
    assert out["motion_form"] == out["optimum"]["motion_form"]
    assert out["mm_per_step"] == pytest.approx(out["optimum"]["mm_per_step"])
    # reported, not timed here (a shared machine's load would decide it; BENCHMARKS.md measures it)
    assert np.isfinite(out["updates_per_second"]) and out["updates_per_second"] > 0


def test_same_seed_same_output(db_path, capsys):
    a = run_json(capsys, db_path, "--steps", "2000", "--seed", "4")
    b = run_json(capsys, db_path, "--steps", "2000", "--seed", "4")
    c = run_json(capsys, db_path, "--steps", "2000", "--seed", "5")
    assert [r["curve"] for r in a["runs"]] == [r["curve"] for r in b["runs"]]
    assert [r["curve"] for r in a["runs"]] != [r["curve"] for r in c["runs"]]


def test_options(db_path, capsys):
    out = run_json(
        capsys,
        db_path,
        "--reward",
        "ryaw",
        "--alpha",
        "0.5",
        "--gamma",
        "0.5",
        "--steps",
        "500",
        "--runs",
        "2",
        "--policy",
        "egreedy",
        "--eval-every",
        "50",
    )
    assert out["unit"] == "deg" and len(out["runs"]) == 2
    assert len(out["runs"][0]["curve"]["step"]) == 11
    two = run_json(capsys, db_path, "--learner", "two-mode", "--steps", "500", "--runs", "1")
    assert two["policy"] == "boltzmann"


def test_human_output_and_results_file(db_path, tmp_path, capsys):
    out_file = tmp_path / "runs.h5"
    code = qlab.cli.run(["learn", str(db_path), "--steps", "3000", "--out", str(out_file)])
    text = capsys.readouterr().out
    assert code == 0
    for word in ("motion form", "mm/step", "optimum", "converge", "M updates/s"):
        assert word in text
    res = read_results(out_file)
    assert len(res.runs) == 3 and res.optimum_form == (2, 14, 20)
    run = res.runs[0]
    assert run.q.shape == (25, 25) and run.curve["step"][-1] == 3000
    assert len(run.forms) == len(run.curve["step"]) and run.forms[-1] == run.motion_form
    assert res.config["robot"] == "caterpillar" and res.config["steps"] == 3000
    assert not list(tmp_path.glob(".*tmp*"))


def test_subprocess_entry_point(db_path):
    proc = run_cli("learn", db_path, "--steps", "1000", "--json")
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout)["steps"] == 1000


def test_subprocess_bad_input_is_one_line(db_path):
    assert_one_line_error(run_cli("learn", db_path, "--alpha", "0"))


@pytest.fixture()
def tampered(db_path, tmp_path):
    bad = tmp_path / "tampered.h5"
    bad.write_bytes(db_path.read_bytes())
    with h5py.File(bad, "r+") as f:
        data = f["mean/dx"][()]
        data[0, 0] += 1.0
        del f["mean/dx"]
        f.create_dataset("mean/dx", data=data)
    return bad


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["--reward", "rz"], "unknown reward 'rz'"),
        (["--alpha", "0"], "--alpha must lie in (0, 1]"),
        (["--alpha", "1.5"], "--alpha must lie in (0, 1]"),
        (["--alpha", "nan"], "--alpha must be a finite number"),
        (["--gamma", "1"], "--gamma must lie in [0, 1)"),
        (["--gamma", "-0.5"], "--gamma must lie in [0, 1)"),
        (["--gamma", "nan"], "--gamma must be a finite number"),
        (["--steps", "0"], "argument --steps: must be >= 1"),
        (["--steps", "1.5"], "argument --steps: must be a whole number"),
        (["--steps", "lots"], "argument --steps: must be an integer"),
        (["--steps", "1e11"], "argument --steps: must be at most 100,000,000"),
        (["--runs", "0"], "argument --runs: must be >= 1"),
        (["--runs", "1e8"], "argument --runs: must be at most 10,000"),
        (["--runs", "9000", "--steps", "1e8"], "updates in all"),
        (["--runs", "1000", "--steps", "1e7", "--eval-every", "10"], "GiB"),
        (["--eval-every", "0"], "argument --eval-every: must be >= 1"),
        (["--learner", "two-mode", "--policy", "random"], "Boltzmann"),
        (["--start", "99"], "start posture 99"),
    ],
)
def test_bad_input(db_path, capsys, extra, message):
    try:
        code = qlab.cli.run(["learn", str(db_path), *extra])
    except SystemExit as exc:  # argparse's own one-line usage error, exit code 2
        code = exc.code
    err = capsys.readouterr().err
    assert code != 0
    lines = err.strip().splitlines()
    assert len(lines) == 1 and message in lines[0] and "Traceback" not in err


def test_refuses_database_that_fails_verification(tampered, capsys):
    code = qlab.cli.run(["learn", str(tampered)])
    err = capsys.readouterr().err.strip().splitlines()
    assert code != 0 and len(err) == 1 and "failed verification" in err[0]


def test_out_never_writes_over_a_database_given_by_name(capsys):
    shipped = sorted((REPO / "databases").glob("*.h5"))[0]
    before = shipped.read_bytes()
    argv = ["learn", shipped.stem, "--steps", "100", "--runs", "1", "--out", str(shipped), "--force"]
    code = qlab.cli.run(argv)
    err = capsys.readouterr().err.strip().splitlines()
    assert code != 0 and len(err) == 1 and "input" in err[0]
    assert shipped.read_bytes() == before


def test_steps_in_exponent_notation(db_path, capsys):
    assert run_json(capsys, db_path, "--steps", "2e3", "--runs", "1")["steps"] == 2000


def test_out_refuses_to_overwrite_and_never_writes_over_the_input(db_path, tmp_path, capsys):
    before = db_path.read_bytes()
    code = qlab.cli.run(["learn", str(db_path), "--steps", "500", "--out", str(db_path), "--force"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code != 0 and len(err) == 1 and "input" in err[0]
    assert db_path.read_bytes() == before
    out = tmp_path / "runs.h5"
    out.write_bytes(b"keep me")
    code = qlab.cli.run(["learn", str(db_path), "--steps", "500", "--out", str(out)])
    err = capsys.readouterr().err.strip().splitlines()
    assert code != 0 and len(err) == 1 and "--force" in err[0]
    assert out.read_bytes() == b"keep me"
    assert qlab.cli.run(["learn", str(db_path), "--steps", "500", "--out", str(out), "--force"]) == 0
    capsys.readouterr()
    assert len(read_results(out).runs) == 3


def test_missing_database(tmp_path, capsys):
    code = qlab.cli.run(["learn", str(tmp_path / "nope.h5")])
    err = capsys.readouterr().err.strip().splitlines()
    assert code != 0 and len(err) == 1


def test_help_has_example(capsys):
    with pytest.raises(SystemExit):
        qlab.cli.run(["learn", "--help"])
    text = capsys.readouterr().out
    assert "example:" in text and "\n  qlab learn " in text


def test_curve_reaches_optimum(db_path, capsys):
    out = run_json(capsys, db_path, "--runs", "1")
    curve = np.array(out["runs"][0]["curve"]["mm_per_step"])
    assert curve[0] < curve[-1] == pytest.approx(out["optimum"]["mm_per_step"])


@pytest.mark.slow
def test_a_renamed_copy_of_the_caterpillar_learns_with_its_defaults(tmp_path):
    """Learning defaults belong to the robot's description, not to its name."""
    import shutil

    from qlab.packaged import robots_dir

    folder = tmp_path / "my-worm"
    shutil.copytree(robots_dir() / "caterpillar", folder)
    toml = folder / "robot.toml"
    toml.write_text(toml.read_text().replace('name = "caterpillar"', 'name = "my-worm"', 1))
    proc = run_cli("build", folder, "--repeats", "1", "--workers", "2", "--out", tmp_path / "dbs", "--quiet")
    assert proc.returncode == 0, proc.stderr
    (db,) = (tmp_path / "dbs").glob("*.h5")
    assert db.name == "my-worm-flat.h5"
    proc = run_cli("learn", db, "--json", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    cat = load_robot("caterpillar").learning
    assert (out["alpha"], out["gamma"], out["steps"], len(out["runs"])) == (cat.alpha, cat.gamma, cat.steps, cat.runs)
    assert out["fraction_converged"] > 0  # the caterpillar's step count is enough here too


def test_learning_defaults_come_from_the_stored_description(tmp_path):
    """A database whose stored robot.toml says otherwise learns otherwise, whatever its robot is called."""
    from qlab.formats import reward_db
    from qlab.packaged import robots_dir

    src = reward_db.read(REPO / "databases" / "caterpillar-flat.h5")
    files = dict(src.robot_files)
    files["robot.toml"] = files["robot.toml"].replace(b"steps = 60000", b"steps = 7000")
    db = reward_db.RewardDatabase(**{**src.__dict__, "robot_files": files})
    assert db.learning.steps == 7000 and db.learning.gamma == 0.8
    assert load_robot(robots_dir() / "caterpillar").learning.steps == 60000
