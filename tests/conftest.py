"""Shared fixtures: every output goes to tmp_path; tiny deterministic robots and worlds."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]


def run_cli(*args, prog: str = "qlab.cli", timeout: float = 300, cwd=None, env=None) -> subprocess.CompletedProcess:
    """Run ``python -m <prog> args...`` in a subprocess and capture its output (``env`` adds variables)."""
    return subprocess.run(
        [sys.executable, "-m", prog, *map(str, args)],
        capture_output=True,
        text=True,
        timeout=timeout,
        cwd=cwd,
        env=None if env is None else {**os.environ, **env},
    )


def assert_one_line_error(proc: subprocess.CompletedProcess) -> None:
    """A user error: non-zero exit, exactly one line on stderr, no traceback."""
    assert proc.returncode != 0, proc
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1, proc.stderr
    assert "Traceback" not in proc.stderr


TWO_JOINT_URDF = """<?xml version="1.0"?>
<robot name="inchworm">
  <link name="body">
    <inertial><mass value="0.1"/><inertia ixx="1e-5" ixy="0" ixz="0" iyy="4e-5" iyz="0" izz="4e-5"/></inertial>
    <collision><geometry><box size="0.08 0.03 0.03"/></geometry></collision>
    <visual><geometry><box size="0.08 0.03 0.03"/></geometry></visual>
  </link>
  <link name="paddle_a">
    <inertial><origin xyz="0.02 0 0"/><mass value="0.02"/><inertia ixx="2e-6" ixy="0" ixz="0" iyy="4e-6" iyz="0" izz="4e-6"/></inertial>
    <collision><origin xyz="0.02 0 0"/><geometry><box size="0.04 0.03 0.03"/></geometry></collision>
  </link>
  <link name="paddle_b">
    <inertial><origin xyz="-0.02 0 0"/><mass value="0.02"/><inertia ixx="2e-6" ixy="0" ixz="0" iyy="4e-6" iyz="0" izz="4e-6"/></inertial>
    <collision><origin xyz="-0.02 0 0"/><geometry><box size="0.04 0.03 0.03"/></geometry></collision>
  </link>
  <joint name="a" type="revolute"><parent link="body"/><child link="paddle_a"/><origin xyz="0.04 0 0"/>
    <axis xyz="0 -1 0"/><limit lower="-1.0" upper="1.0" effort="1" velocity="5"/></joint>
  <joint name="b" type="revolute"><parent link="body"/><child link="paddle_b"/><origin xyz="-0.04 0 0"/>
    <axis xyz="0 1 0"/><limit lower="-1.0" upper="1.0" effort="1" velocity="5"/></joint>
</robot>
"""

TWO_JOINT_TOML = """name = "inchworm"
urdf = "inchworm.urdf"
heading_link = "body"
[servo]
stall_torque_nm = 0.5
no_load_speed_dps = 200.0
[[joints]]
name = "a"
[[joints]]
name = "b"
[postures]
order = ["a", "b"]
grid_deg = [-40.0, 0.0, 40.0]
home = 4
[[symmetries]]
name = "swap"
permutation = ["b", "a"]
displacement = [[-1.0, 0.0], [0.0, 1.0]]
yaw_sign = -1.0
"""


@pytest.fixture
def user_robot_dir(tmp_path) -> Path:
    """A tiny two-joint robot that exists only in the test: a URDF and a robot.toml, no code."""
    d = tmp_path / "inchworm"
    d.mkdir()
    (d / "inchworm.urdf").write_text(TWO_JOINT_URDF)
    (d / "robot.toml").write_text(TWO_JOINT_TOML)
    return d


TINY_DB_CREATED = "2026-01-01T00:00:00Z"  # fixed creation time: the tiny database's bytes are reproducible


@pytest.fixture(scope="session")
def tiny_db(tmp_path_factory) -> Path:
    """A real reward database built fast, once per session: the two-joint robot, 1 repeat, no noise.

    81 transitions in PyBullet, one worker (about 3 s). Shared by the session's tests: copy it
    before damaging it.
    """
    from qlab.measure.builder import BuildConfig, NoiseConfig, build

    root = tmp_path_factory.mktemp("tiny_db")
    robot = root / "inchworm"
    robot.mkdir()
    (robot / "inchworm.urdf").write_text(TWO_JOINT_URDF)
    (robot / "robot.toml").write_text(TWO_JOINT_TOML)
    config = BuildConfig(str(robot / "robot.toml"), "flat", repeats=1, segment_length=81, noise=NoiseConfig(False))
    (summary,) = build([config], root / "db", workers=1, progress=False, created_utc=TINY_DB_CREATED)
    return summary.path


@pytest.fixture(scope="session")
def six_repeat_db(tmp_path_factory) -> Path:
    """The two-joint robot built with 6 repeats (enough for the history check), once per session.

    486 transitions in PyBullet on two workers. Copy it before changing it.
    """
    from qlab.measure.builder import BuildConfig, build

    root = tmp_path_factory.mktemp("six_repeat_db")
    robot = root / "inchworm"
    robot.mkdir()
    (robot / "inchworm.urdf").write_text(TWO_JOINT_URDF)
    (robot / "robot.toml").write_text(TWO_JOINT_TOML)
    config = BuildConfig(str(robot / "robot.toml"), "flat", repeats=6, segment_length=40)
    (summary,) = build([config], root / "db", workers=2, progress=False)
    return summary.path


# ----------------------------------------------------------------------------- factories

GRID = (-52.0, -26.0, 0.0, 26.0, 52.0)


def synthetic_samples(n_grid=5, n_joints=2, repeats=2, seed=0, planted=(2, 14, 20), boost=5.0):
    """Samples of a caterpillar-shaped database with one planted fast cycle (mm, deg)."""
    rng = np.random.default_rng(seed)
    grid = np.linspace(-52.0, 52.0, n_grid)
    idx = np.stack(np.meshgrid(*[np.arange(n_grid)] * n_joints, indexing="ij"), -1)
    postures = grid[idx.reshape(-1, n_joints)]
    s = postures.shape[0]
    base = {k: rng.normal(0.0, 1.0, (s, s)) for k in ("dx", "dy", "dyaw")}
    for a, b in zip(planted, planted[1:] + planted[:1], strict=True):
        base["dx"][a, b] += boost
    samples = {k: base[k][None] + rng.normal(0.0, 0.05, (repeats, s, s)) for k in base}
    samples["tilt"] = np.abs(rng.normal(5.0, 1.0, (repeats, s, s)))
    samples["steps"] = np.full((repeats, s, s), 100, dtype=np.int32)
    return postures, samples


def write_samples(path, postures, samples, robot="caterpillar"):
    """Write given samples as a flat-terrain database with qlab.formats.reward_db.write; its path."""
    from qlab.formats import reward_db

    return reward_db.write(
        path,
        robot=robot,
        terrain="flat",
        postures=postures,
        samples=samples,
        config={"synthetic": True},
        seed=0,
        urdf_sha256="0" * 64,
    )


def write_synthetic(path, robot="caterpillar", **kwargs):
    """Write a small synthetic database (:func:`synthetic_samples`) and return its path."""
    return write_samples(path, *synthetic_samples(**kwargs), robot=robot)


def random_mdp(n_s=6, n_a=3, seed=0):
    """A strongly connected deterministic MDP: action 0 walks a ring, the others are random."""
    rng = np.random.default_rng(seed)
    nxt = rng.integers(0, n_s, (n_s, n_a))
    nxt[:, 0] = (np.arange(n_s) + 1) % n_s
    r = rng.uniform(-1, 1, (n_s, n_a))
    from qlab.offline.mdp import TabularMDP

    return TabularMDP(
        next_state=nxt,
        reward=r,
        failure=np.zeros((n_s, n_a), bool),
        terminal=np.zeros(n_s, bool),
        start_states=np.array([0]),
        valid=np.ones((n_s, n_a), bool),
        physical=r,
    )


def robot_mdp(n=25, seed=1):
    """A 25-posture target-posture MDP with random rewards (physical travel 5x the reward, mm)."""
    rng = np.random.default_rng(seed)
    from qlab.offline.mdp import TabularMDP

    r = rng.uniform(-1, 1, (n, n))
    return TabularMDP.target_posture(r, start=n // 2, physical=r * 5.0, unit="mm")


def planted_copy(tmp_path: Path, root: Path, where: str, plant: str) -> tuple[Path, Path]:
    """(the module ``root/where``, a copy of it under ``tmp_path`` with ``plant`` appended): for tests
    that show a source checker finds what was planted and nothing in the original."""
    src = root / where
    copy = tmp_path / where
    copy.parent.mkdir(parents=True, exist_ok=True)
    copy.write_text(src.read_text() + "\n\n" + plant + "\n")
    return src, copy


def flip_byte(src: Path, dst: Path, dataset: str = "mean/dx") -> Path:
    """Copy the HDF5 file src to dst with one byte flipped inside ``dataset``'s first stored chunk."""
    import h5py

    with h5py.File(src) as f:
        info = f[dataset].id.get_chunk_info(0)
        offset = info.byte_offset + info.size // 2
    data = bytearray(src.read_bytes())
    data[offset] ^= 0xFF
    dst.write_bytes(bytes(data))
    return dst
