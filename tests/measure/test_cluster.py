"""A real Dask cluster, started from the command line as a cluster user starts it.

A ``dask scheduler`` and two ``dask worker`` processes (each in its own process group, like
processes on separate hosts), then ``qlab build --scheduler``: the database must be bit-identical
to a local build, also when a worker is SIGKILLed in the middle of the build (Dask reruns its
lost units on the surviving worker). Everything is torn down in the fixture, which fails the
test if any process of the cluster is left behind.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest
from distributed import Client
from qlab.formats import reward_db

from tests.conftest import run_cli

DASK = Path(sys.executable).parent / "dask"
FIELDS = ("dx", "dy", "dyaw", "steps")
START_SECONDS = 90.0  # s, bound on the scheduler file appearing and both workers connecting (loaded CI)
COMMON = ["--segment-length", "9", "--quiet", "--no-check-numerics"]


@dataclass
class Cluster:
    """A scheduler and workers started with the ``dask`` CLI; ``client`` is the test's own."""

    root: Path
    scheduler: subprocess.Popen = None
    workers: dict[str, subprocess.Popen] = field(default_factory=dict)  # name -> process (group leader)
    client: Client = None
    address: str = ""
    extra: list[subprocess.Popen] = field(default_factory=list)  # builds the test starts, killed with the cluster

    def log(self, name: str) -> str:
        """The tail of a process's log (for failure messages)."""
        p = self.root / f"{name}.log"
        return p.read_text(errors="replace")[-3000:] if p.exists() else ""

    def start(self, name: str, *args: str) -> subprocess.Popen:
        """Run ``dask ARGS`` in a new session (its own process group), output to ``<name>.log``."""
        with open(self.root / f"{name}.log", "wb") as log:
            return subprocess.Popen(
                [str(DASK), *args],
                stdout=log,
                stderr=subprocess.STDOUT,
                stdin=subprocess.DEVNULL,
                start_new_session=True,
            )

    def worker_address(self, name: str) -> str:
        """The address of the worker started as ``name``."""
        for addr, info in self.client.scheduler_info(n_workers=-1)["workers"].items():
            if str(info.get("name", "")).startswith(name):
                return addr
        raise AssertionError(f"worker {name} is not connected: {self.log(name)}")


def _group_members(pgids: set[int]) -> list[str]:
    """Live (non-zombie) processes whose process group is one of ``pgids``: 'pid cmdline'."""
    out = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / "stat").read_bytes().rsplit(b")", 1)[-1].split()
            state, pgrp = stat[0], int(stat[2])
            cmd = (entry / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
        except (OSError, IndexError, ValueError):
            continue
        if pgrp in pgids and state not in (b"Z", b"X"):
            out.append(f"{entry.name} {cmd}")
    return out


def _kill_group(proc: subprocess.Popen) -> None:
    with contextlib.suppress(ProcessLookupError, PermissionError):
        os.killpg(proc.pid, signal.SIGKILL)
    with contextlib.suppress(subprocess.TimeoutExpired):
        proc.wait(timeout=10)


@pytest.fixture
def cluster(tmp_path):
    """``dask scheduler`` + 2 x ``dask worker --nworkers 1 --nthreads 1``, connected; no orphans after."""
    root = tmp_path / "cluster"
    root.mkdir()
    sched_file = root / "sched.json"
    c = Cluster(root)
    try:
        c.scheduler = c.start(
            "scheduler",
            "scheduler",
            "--scheduler-file", str(sched_file),
            "--host", "127.0.0.1",
            "--port", "0",
            "--no-dashboard",
            "--idle-timeout", "600s",  # a scheduler orphaned by a killed test run ends by itself
        )  # fmt: skip
        deadline = time.monotonic() + START_SECONDS
        while not (sched_file.exists() and sched_file.stat().st_size > 0):
            assert c.scheduler.poll() is None, f"dask scheduler exited: {c.log('scheduler')}"
            assert time.monotonic() < deadline, f"no scheduler file after {START_SECONDS:g} s: {c.log('scheduler')}"
            time.sleep(0.2)
        for name in ("w0", "w1"):
            c.workers[name] = c.start(
                name,
                "worker",
                "--scheduler-file", str(sched_file),
                "--nworkers", "1",
                "--nthreads", "1",
                "--name", name,
                "--host", "127.0.0.1",
                "--no-dashboard",
                "--local-directory", str(root / f"{name}-scratch"),
                "--death-timeout", "60s",  # a worker orphaned by a killed test run ends with its scheduler
            )  # fmt: skip
        c.client = Client(scheduler_file=str(sched_file), timeout=START_SECONDS)
        c.address = json.loads(sched_file.read_text())["address"]
        try:
            c.client.wait_for_workers(2, timeout=max(1.0, deadline - time.monotonic()))
        except TimeoutError:
            pytest.fail(f"2 workers did not connect within {START_SECONDS:g} s: {c.log('w0')} {c.log('w1')}")
        c.client.get_task_stream()  # starts the scheduler's record of finished tasks (which worker ran what)
        yield c
    finally:
        if c.client is not None:
            with contextlib.suppress(Exception):
                c.client.close(timeout=10)
        procs = [*c.extra, *c.workers.values(), *([c.scheduler] if c.scheduler else [])]
        for p in procs:
            _kill_group(p)
        pgids = {p.pid for p in procs}
        deadline = time.monotonic() + 15
        while (left := _group_members(pgids)) and time.monotonic() < deadline:
            time.sleep(0.2)
        named = subprocess.run(
            ["pgrep", "-af", f"dask worker --scheduler-file {sched_file}"], capture_output=True, text=True
        )
        assert not left, f"cluster processes left behind: {left}"
        assert not named.stdout.strip(), f"dask workers left behind: {named.stdout}"


def _samples(path: Path) -> dict[str, np.ndarray]:
    db = reward_db.read(path)
    return {k: db.samples[k] for k in FIELDS}


def _assert_identical(got: Path, ref: Path) -> None:
    a, b = _samples(got), _samples(ref)
    for k in FIELDS:
        assert a[k].dtype == b[k].dtype, k
        np.testing.assert_array_equal(a[k], b[k], err_msg=f"samples[{k!r}] differ from the local build")


def _local_build(robot, out: Path, *args) -> Path:
    proc = run_cli("build", robot, *args, *COMMON, "--workers", "1", "--out", out, timeout=300)
    assert proc.returncode == 0, proc.stderr
    (h5,) = out.glob("*.h5")
    return h5


@pytest.mark.slow
def test_cluster_build_is_bit_identical_to_local(cluster, user_robot_dir, tmp_path):
    toml = user_robot_dir / "robot.toml"
    proc = run_cli(
        "build", toml, "--repeats", "2", *COMMON, "--scheduler", cluster.address, "--out", tmp_path / "A", timeout=300
    )
    assert proc.returncode == 0, f"{proc.stderr}\n{cluster.log('w0')}\n{cluster.log('w1')}"
    ref = _local_build(toml, tmp_path / "B", "--repeats", "2")
    _assert_identical(tmp_path / "A" / "inchworm-flat.h5", ref)
    # both workers ran units (so "identical" is not one worker doing everything)
    ran = {rec["worker"] for rec in cluster.client.get_task_stream() if "run_unit" in str(rec["key"])}
    assert ran == {cluster.worker_address("w0"), cluster.worker_address("w1")}, ran


KILL_REPEATS = "6"  # 6 x 81 transitions in 54 units of 9: long enough to kill a worker in the middle


@pytest.mark.slow
def test_worker_killed_mid_build_units_rerun_identical(cluster, user_robot_dir, tmp_path):
    toml = user_robot_dir / "robot.toml"
    out = tmp_path / "killed"
    ckpt = out / ".inchworm-flat.h5.ckpt"
    n_units = int(KILL_REPEATS) * 9
    with open(tmp_path / "build.log", "wb") as log:
        build = subprocess.Popen(
            [sys.executable, "-m", "qlab.cli", "build", str(toml), "--repeats", KILL_REPEATS, *COMMON]
            + ["--scheduler", cluster.address, "--out", str(out)],
            stdout=log,
            stderr=subprocess.STDOUT,
            start_new_session=True,
        )
    cluster.extra.append(build)
    deadline = time.monotonic() + 150
    addr = {name: cluster.worker_address(name) for name in cluster.workers}
    victim = None
    while victim is None:  # a quarter of the units checkpointed, then the first worker seen busy
        assert build.poll() is None, (
            "the build ended before a worker was killed: " + (tmp_path / "build.log").read_text()
        )
        assert time.monotonic() < deadline, "the build made no progress"
        done = len(list(ckpt.glob("unit-*.npz"))) if ckpt.is_dir() else 0
        if done >= n_units // 4:
            busy = cluster.client.processing()
            victim = next((name for name in addr if busy.get(addr[name])), None)
        if victim is None:
            time.sleep(0.1)
    os.killpg(cluster.workers[victim].pid, signal.SIGKILL)  # the worker's host is gone: nanny and worker
    in_flight = {str(k) for k in busy[addr[victim]]}
    published_at_kill = (out / "inchworm-flat.h5").exists()
    cluster.workers[victim].wait(timeout=10)
    assert not published_at_kill, "the build was already complete when the worker was killed"
    try:
        rc = build.wait(timeout=240)
    except subprocess.TimeoutExpired:
        pytest.fail("the build did not finish after a worker was killed: " + (tmp_path / "build.log").read_text())
    text = (tmp_path / "build.log").read_text()
    assert rc == 0, f"the build failed after worker {victim} was killed (in flight: {sorted(in_flight)}):\n{text}"
    assert sorted(p.name for p in out.iterdir()) == ["inchworm-flat.h5"]  # published, checkpoint removed
    (survivor,) = (a for name, a in addr.items() if name != victim)
    assert list(cluster.client.scheduler_info(n_workers=-1)["workers"]) == [survivor]  # the killed one stayed gone
    # the units the victim held when it died: each finished (by the victim just before, or by the
    # survivor), and at least one (the unit it was executing) was run again by the survivor
    ran_by = {}
    for rec in cluster.client.get_task_stream():
        ran_by.setdefault(str(rec["key"]), set()).add(rec["worker"])
    assert all(ran_by.get(k) for k in in_flight), (sorted(in_flight), ran_by)
    assert any(survivor in ran_by[k] for k in in_flight), f"no unit of the killed worker was rerun: {ran_by}"
    ref = _local_build(toml, tmp_path / "local", "--repeats", KILL_REPEATS)
    _assert_identical(out / "inchworm-flat.h5", ref)


@pytest.mark.slow
def test_biped_runs_on_the_cluster_give_the_local_results(cluster, tmp_path):
    """qlab balance --scheduler and the biped study's readings: the same runs as on one local process."""
    from qlab.studies.robustness import _biped_point

    args = ["balance", "--trials", "4", "--test-trials", "2", "--runs", "2", "--seed", "3", "--json"]
    proc = run_cli(*args, "--scheduler", cluster.address, timeout=300)
    assert proc.returncode == 0, f"{proc.stderr}\n{cluster.log('w0')}\n{cluster.log('w1')}"
    local = run_cli(*args, "--workers", "1", timeout=300)
    assert local.returncode == 0, local.stderr
    timing = ("seconds_mean", "sim_per_wall_second")

    def runs(out: str) -> dict:
        return {lr: {k: v for k, v in d.items() if k not in timing} for lr, d in json.loads(out)["learners"].items()}

    assert (
        runs(proc.stdout) == runs(local.stdout)
        and json.loads(proc.stdout)["command"] == json.loads(local.stdout)["command"]
    )
    ran = {rec["worker"] for rec in cluster.client.get_task_stream() if "_worker" in str(rec["key"])}
    assert ran == {cluster.worker_address("w0"), cluster.worker_address("w1")}, ran
    on_cluster = _biped_point(None, seed=5, trials=3, executor=cluster.client.get_executor())
    assert on_cluster["evidence"] == _biped_point(None, seed=5, trials=3, workers=1)["evidence"]


@pytest.mark.slow
def test_a_study_s_table_on_the_cluster_is_the_local_one(cluster, user_robot_dir):
    """qlab study robustness --scheduler: a point's one-repeat table is the one measured in this process."""
    from qlab.robots import load_robot
    from qlab.sim.replay import checked_world_config
    from qlab.studies.robustness import measure
    from qlab.terrains import load_terrain

    robot, terrain, world = load_robot(user_robot_dir / "robot.toml"), load_terrain("flat"), checked_world_config({})
    got = measure(robot, terrain, world, seed=4, segment_length=9, executor=cluster.client.get_executor())
    ref = measure(robot, terrain, world, seed=4, segment_length=9)
    for k in ("dx", "dy", "dyaw", "failed"):
        np.testing.assert_array_equal(got[k], ref[k], err_msg=k)
    assert np.count_nonzero(ref["dx"]) > 0.5 * ref["dx"].size  # a table, not zeros
    ran = {rec["worker"] for rec in cluster.client.get_task_stream() if "_run_walk" in str(rec["key"])}
    assert ran == {cluster.worker_address("w0"), cluster.worker_address("w1")}, ran
