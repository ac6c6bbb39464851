"""Database builder: Euler coverage, determinism across workers, Dask, crash safety, failures."""

from __future__ import annotations

import concurrent.futures as cf
import os
import re
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from qlab.errors import QlabError
from qlab.formats import reward_db
from qlab.measure.builder import BuildConfig, Checkpoint, build, make_plan, repeat_tour, run_unit
from qlab.measure.tours import random_euler_tour, tour_pairs

from tests.conftest import assert_one_line_error, run_cli


@pytest.mark.parametrize("n", [1, 2, 5, 25, 81])
@pytest.mark.parametrize("seed", [0, 1, 7])
def test_euler_tour_covers_every_pair_once(n, seed):
    tour = random_euler_tour(n, seed, start=n // 2)
    assert tour[0] == tour[-1] == n // 2
    pairs = tour_pairs(tour)
    assert len(pairs) == n * n
    counts = np.zeros((n, n), dtype=int)
    np.add.at(counts, (pairs[:, 0], pairs[:, 1]), 1)
    assert np.all(counts == 1)


def test_repeats_use_different_tours():
    plan = make_plan(BuildConfig("caterpillar", "flat", repeats=3))
    tours = [repeat_tour(plan, r) for r in range(3)]
    assert not np.array_equal(tours[0], tours[1]) and not np.array_equal(tours[1], tours[2])
    assert np.array_equal(tours[0], repeat_tour(plan, 0))  # seeded


def _cfg(robot_dir, **kw):
    kw.setdefault("repeats", 2)
    kw.setdefault("segment_length", 20)
    return BuildConfig(robot=str(robot_dir / "robot.toml"), terrain="flat", **kw)


def _means(path):
    db = reward_db.read(path)
    return {k: db.mean[k] for k in ("dx", "dy", "dyaw")} | {"count": db.count}


def test_same_seed_one_and_two_workers_identical(user_robot_dir, tmp_path):
    cfg = _cfg(user_robot_dir)
    (s1,) = build([cfg], tmp_path / "w1", workers=1, progress=False)
    (s2,) = build([cfg], tmp_path / "w2", workers=2, progress=False)
    m1, m2 = _means(s1.path), _means(s2.path)
    for k in m1:
        assert np.array_equal(m1[k], m2[k], equal_nan=True), k
    assert reward_db.verify(s1.path).ok
    # and a different seed gives different numbers (the test can fail)
    (s3,) = build([_cfg(user_robot_dir, seed=5)], tmp_path / "w3", workers=1, progress=False)
    assert not np.array_equal(_means(s3.path)["dx"], m1["dx"])


def test_build_on_local_dask_cluster(user_robot_dir, tmp_path):
    distributed = pytest.importorskip("dask.distributed")
    cfg = _cfg(user_robot_dir, repeats=1)
    with (
        distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cluster,
        distributed.Client(cluster) as client,
    ):
        (s,) = build([cfg], tmp_path / "dask", executor=client.get_executor(), progress=False)
    (ref,) = build([cfg], tmp_path / "local", workers=1, progress=False)
    assert np.array_equal(_means(s.path)["dx"], _means(ref.path)["dx"], equal_nan=True)


def _failing_unit(config_dict, unit, limit=None):
    if unit == 3:
        raise RuntimeError("servo 2 caught fire")
    return run_unit(config_dict, unit, limit)


def test_worker_that_raises_names_the_unit_and_publishes_nothing(user_robot_dir, tmp_path):
    cfg = _cfg(user_robot_dir)
    out = tmp_path / "fail"
    with pytest.raises(QlabError, match=r"unit 3 of inchworm-flat.h5 .*servo 2 caught fire") as info:
        build([cfg], out, workers=2, progress=False, unit_fn=_failing_unit)
    assert "\n" not in str(info.value)
    assert not (out / "inchworm-flat.h5").exists()
    # the resumed build (without the fault) completes and matches a clean build
    (s,) = build([cfg], out, workers=2, progress=False)
    (ref,) = build([cfg], tmp_path / "ref", workers=1, progress=False)
    assert np.array_equal(_means(s.path)["dx"], _means(ref.path)["dx"], equal_nan=True)
    assert sorted(p.name for p in out.iterdir()) == ["inchworm-flat.h5"]


def _unit_from_other_files(config_dict, unit, limit=None):
    res = run_unit(config_dict, unit, limit)
    if unit == 2:  # a worker that loaded another robot.toml at the same path
        res["_worker"] = res["_worker"].replace("robot ", "robot 0000", 1)
    return res


def test_a_unit_computed_from_other_robot_files_is_refused(user_robot_dir, tmp_path):
    out = tmp_path / "other"
    with pytest.raises(QlabError, match=r"unit 2 of inchworm-flat.h5 was computed by a worker with other robot files"):
        build([_cfg(user_robot_dir)], out, workers=1, progress=False, unit_fn=_unit_from_other_files)
    assert not (out / "inchworm-flat.h5").exists()
    assert not any(p.name == "unit-000002.npz" for p in out.rglob("*.npz"))  # never checkpointed


def test_foreign_checkpoint_is_refused_unless_restart(user_robot_dir, tmp_path):
    out = tmp_path / "ck"
    cfg = _cfg(user_robot_dir)
    plan = make_plan(cfg)
    target = out / "inchworm-flat.h5"
    out.mkdir()
    Checkpoint(target, "someone-else", {}).open(restart=False)
    with pytest.raises(QlabError, match="--restart"):
        build([cfg], out, workers=1, progress=False)
    (s,) = build([cfg], out, workers=1, progress=False, restart=True)
    assert reward_db.verify(s.path).ok and plan.n_units > 1


def test_up_to_date_database_is_not_rebuilt(user_robot_dir, tmp_path):
    cfg = _cfg(user_robot_dir, repeats=1)
    (s,) = build([cfg], tmp_path, workers=1, progress=False)
    before = s.path.read_bytes()
    (again,) = build([cfg], tmp_path, workers=1, progress=False)
    assert again.skipped and s.path.read_bytes() == before


# the build alone: the numerics check that follows a build is not what these kills test
BUILD_ARGS = [
    "--repeats",
    "6",
    "--segment-length",
    "9",
    "--workers",
    "2",
    "--quiet",
    "--seed",
    "11",
    "--no-check-numerics",
]


def _build_cmd(robot_toml, out):
    return [sys.executable, "-m", "qlab.cli", "build", str(robot_toml), "--out", str(out), *BUILD_ARGS]


@pytest.mark.slow
def test_sigkill_and_resume_gives_identical_means(user_robot_dir, tmp_path):
    toml = user_robot_dir / "robot.toml"
    ref_out = tmp_path / "ref"
    t0 = time.perf_counter()
    assert subprocess.run(_build_cmd(toml, ref_out), capture_output=True, timeout=300).returncode == 0
    t_ref = time.perf_counter() - t0  # kill moments are fractions of an uninterrupted build
    ref = _means(ref_out / "inchworm-flat.h5")
    out = tmp_path / "killed"
    rng = np.random.default_rng(3)
    kills = 0
    resumed_units = 0
    for _ in range(4):
        proc = subprocess.Popen(
            _build_cmd(toml, out), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True
        )
        time.sleep(float(rng.uniform(0.3, 0.7)) * t_ref)
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)  # the builder and its workers, like a power loss
            proc.wait()
            kills += 1
            leftovers = [p.name for p in out.iterdir()] if out.exists() else []
            if "inchworm-flat.h5" in leftovers:
                # a resumed build is shorter than the reference: the kill came after it had published the
                # database (its checkpoint may still be there; the next run removes it). What it published
                # must be whole and final.
                others = [n for n in leftovers if n != "inchworm-flat.h5"]
                assert all(".ckpt" in n or n.endswith(".lock") for n in others), leftovers
                assert run_cli("verify", out / "inchworm-flat.h5").returncode == 0
                break
            # nothing but checkpoint / temp files before the resume
            assert all(".ckpt" in n or ".tmp" in n or n.endswith(".lock") for n in leftovers), leftovers
            ckpt = out / ".inchworm-flat.h5.ckpt"
            resumed_units = max(resumed_units, len(list(ckpt.glob("unit-*.npz"))) if ckpt.exists() else 0)
        else:
            break
    assert kills >= 1, "the build finished before any kill; lengthen it"
    assert resumed_units > 0, "no kill left finished units behind: the resume path was not exercised"
    proc = subprocess.run(_build_cmd(toml, out), capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert sorted(p.name for p in out.iterdir()) == ["inchworm-flat.h5"]
    assert run_cli("verify", out / "inchworm-flat.h5").returncode == 0
    got = _means(out / "inchworm-flat.h5")
    for k in ref:
        assert np.array_equal(got[k], ref[k], equal_nan=True), k


def test_cli_build_bad_input(tmp_path):
    assert_one_line_error(run_cli("build", "snake", "--out", tmp_path))
    assert_one_line_error(run_cli("build", "caterpillar", "--terrain", "moon", "--out", tmp_path))
    assert_one_line_error(run_cli("build", "caterpillar", "--repeats", "0", "--out", tmp_path))
    assert_one_line_error(run_cli("build", "--out", tmp_path))
    (tmp_path / "file").write_text("x")
    assert_one_line_error(run_cli("build", "caterpillar", "--out", tmp_path / "file"))
    assert not any(p.suffix == ".h5" for p in tmp_path.iterdir())


def test_cli_build_one_line_summary(user_robot_dir, tmp_path):
    proc = run_cli(
        "build", user_robot_dir / "robot.toml", "--repeats", "1", "--out", tmp_path, "--quiet", "--workers", "1"
    )
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.count("\n") == 1
    assert re.match(r"inchworm-flat.h5: 81 transitions x 1 repeats, \d+ failed", proc.stdout), proc.stdout


def test_run_unit_prefix_reproduces_samples(user_robot_dir):
    cfg = _cfg(user_robot_dir)
    full = run_unit(cfg.to_dict(), 2)
    part = run_unit(cfg.to_dict(), 2, limit=5)
    assert np.array_equal(full["dx"][:5], part["dx"])


def test_executor_is_pluggable(user_robot_dir, tmp_path):
    cfg = _cfg(user_robot_dir, repeats=1)
    with cf.ThreadPoolExecutor(max_workers=2) as ex:
        (s,) = build([cfg], tmp_path / "t", executor=ex, progress=False)
    (ref,) = build([cfg], tmp_path / "p", workers=1, progress=False)
    assert np.array_equal(_means(s.path)["dx"], _means(ref.path)["dx"], equal_nan=True)


def test_cli_build_with_scheduler_address(user_robot_dir, tmp_path):
    distributed = pytest.importorskip("dask.distributed")
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cluster:
        proc = run_cli(
            "build",
            user_robot_dir / "robot.toml",
            "--repeats",
            "1",
            "--segment-length",
            "20",
            "--out",
            tmp_path / "d",
            "--scheduler",
            cluster.scheduler_address,
            "--quiet",
        )
    assert proc.returncode == 0, proc.stderr
    (ref,) = build([_cfg(user_robot_dir, repeats=1)], tmp_path / "local", workers=1, progress=False)
    assert np.array_equal(_means(tmp_path / "d" / "inchworm-flat.h5")["dx"], _means(ref.path)["dx"], equal_nan=True)


def test_cli_build_unreachable_scheduler(tmp_path):
    assert_one_line_error(run_cli("build", "caterpillar", "--scheduler", "tcp://127.0.0.1:9", "--out", tmp_path))


@pytest.mark.parametrize("workers", [1, 2])
def test_progress_bar_moves_per_transition_not_per_unit(user_robot_dir, tmp_path, capfd, workers):
    """81 transitions in units of 40 (and a last of 1): the bar must show counts inside a unit."""
    import re

    from qlab.measure.builder import BuildConfig, NoiseConfig, build

    config = BuildConfig(
        str(user_robot_dir / "robot.toml"), "flat", repeats=1, segment_length=40, noise=NoiseConfig(False)
    )
    build([config], tmp_path / "db", workers=workers, progress=True)
    err = capfd.readouterr().err
    shown = {int(m) for m in re.findall(r"(\d+)/81", err)}
    assert 81 in shown, err
    assert shown - {0, 40, 80, 81}, f"the bar only moved per unit: {sorted(shown)}"
