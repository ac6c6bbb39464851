"""World and transition executor: loading, determinism, physics sanity."""

from __future__ import annotations

import json
import math
import subprocess
import sys

import numpy as np
import pybullet
import pytest

from lab.errors import QlabError
from lab.robots import builtin_robots, load_robot
from lab.sim.world import World, WorldConfig

from .conftest import assert_one_line_error, run_cli

ROBOTS = builtin_robots()


@pytest.mark.parametrize("name", ROBOTS)
def test_loads_and_steps_one_second_quietly(name):
    # Run in a fresh interpreter so that anything PyBullet prints (warnings go to the C stdout)
    # is captured: the test fails on any output at all.
    code = (
        "import math, sys\n"
        "from lab.sim.world import World\n"
        f"w = World({name!r}, 'flat')\n"
        "w.settle(w.robot.home)\n"
        "c = w.client\n"
        "for _ in range(int(1 / w.config.time_step)):\n"
        "    c.stepSimulation()\n"
        "pos, q = c.getBasePositionAndOrientation(w.body)\n"
        "states = c.getJointStates(w.body, w.joint_index)\n"
        "vals = [*pos, *q] + [v for s in states for v in s[:2]]\n"
        "assert all(math.isfinite(v) for v in vals), vals\n"
        "assert len(w.joint_index) == len(w.robot.joints)\n"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout == "" and proc.stderr == "", (proc.stdout, proc.stderr)


@pytest.mark.parametrize("name", ROBOTS)
def test_pybullet_joints_match_spec(name):
    with World(name) as w:
        c = w.client
        for spec_joint, j in zip(w.robot.joints, w.joint_index, strict=True):
            info = c.getJointInfo(w.body, j)
            assert info[1].decode() == spec_joint.name
            assert info[2] == pybullet.JOINT_REVOLUTE
            assert info[8] < info[9]  # finite limits
        for i in range(-1, c.getNumJoints(w.body)):
            dyn = c.getDynamicsInfo(w.body, i)
            assert dyn[0] > 0 and all(v > 0 for v in dyn[2])


SEQUENCES = {
    "caterpillar": [12, 2, 14, 20, 2, 14, 20, 24, 0, 12],
    "starfish": [40, 13, 40, 67, 80, 0, 41, 39],
}


@pytest.mark.parametrize("name", ROBOTS)
def test_determinism_two_fresh_worlds(name):
    runs = []
    for _ in range(2):
        with World(name, "uphill") as w:
            runs.append(w.execute_sequence(SEQUENCES[name], rebase_every=3))
    assert runs[0] == runs[1]
    assert any(abs(r.dx) > 0.1 for r in runs[0])  # something actually moved


def _contact_penetration_mm(w: World) -> float:
    pts = w.client.getContactPoints(w.body, w.plane)
    assert pts, "robot is not touching the ground"
    return -min(p[8] for p in pts) * 1000.0


@pytest.mark.parametrize("name", ROBOTS)
@pytest.mark.parametrize("terrain", ["uphill", "downhill"])
def test_resting_robot_does_not_slide_or_sink(name, terrain):
    with World(name, terrain) as w:
        rec = w.settle(w.robot.home)
        assert not rec.flags, rec
        c = w.client
        com0 = w.center_of_mass()
        for _ in range(int(2.0 / w.config.time_step)):
            c.stepSimulation()
        com1 = w.center_of_mass()
        slide_mm = np.linalg.norm((com1 - com0)[:2]) * 1000
        assert slide_mm < 0.5, slide_mm
        assert _contact_penetration_mm(w) < 3.0


@pytest.mark.parametrize("joint", ["front", "rear"])
def test_caterpillar_tips_reach_every_angle_when_lifted(joint):
    with World("caterpillar") as w:
        w.settle(12)
        c = w.client
        c.createConstraint(w.body, -1, -1, -1, pybullet.JOINT_FIXED, [0, 0, 0], [0, 0, 0], [0, 0, 0.3])
        spec = w.robot
        k = spec.order.index(joint)
        for angle in spec.grids_deg[k]:
            idx = list(spec.posture_indices(12))
            idx[k] = spec.grids_deg[k].index(angle)
            w._command(w._targets(spec.posture_id(idx)))
            for _ in range(int(0.6 / w.config.time_step)):
                c.stepSimulation()
            got = w.joint_angles_deg()
            assert abs(got[joint] - angle) < 1.0, (joint, angle, got)
            assert abs(got["front_inner"]) < 1.0 and abs(got["rear_inner"]) < 1.0


@pytest.mark.parametrize("name", ROBOTS)
def test_same_posture_transition_does_not_move(name):
    spec = load_robot(name)
    with World(spec, "uphill") as w:
        for pid in (spec.home, 0, spec.n_postures - 1):
            w.settle(pid)
            rec = w.execute(pid)
            assert math.hypot(rec.dx, rec.dy) < 0.5, rec
            assert not rec.flags


def test_rebase_returns_to_origin_same_posture():
    with World("caterpillar", "flat") as w:
        w.settle(12)
        for p in (2, 14, 20, 2, 14, 20):
            w.execute(p)
        w.rebase()
        com = w.center_of_mass()
        assert abs(w.heading_deg()) < 1.0
        assert np.linalg.norm(com[:2]) < 0.02
        assert w.posture == 20


def test_user_robot_executes(user_robot_dir):
    with World(load_robot(user_robot_dir)) as w:
        recs = w.execute_sequence([4, 0, 8, 4])
    assert len(recs) == 3 and not any(r.failed for r in recs)


def test_world_config_validation():
    with pytest.raises(QlabError, match="time_step"):
        WorldConfig(time_step=float("nan"))
    with pytest.raises(QlabError, match="solver_iterations"):
        WorldConfig(solver_iterations=0)


def test_execute_before_settle():
    with World("caterpillar") as w, pytest.raises(QlabError, match="settle"):
        w.execute(3)


def test_cli_execute_json():
    proc = run_cli("execute", "caterpillar", "--terrain", "uphill", "--postures", "12,2,14,20", "--json")
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    assert [t["target"] for t in out["transitions"]] == [2, 14, 20]
    assert set(out["transitions"][0]) >= {"dx", "dy", "dyaw", "tilt", "steps", "flags"}


@pytest.mark.parametrize(
    "args",
    [
        ["execute", "snake", "--postures", "1,2"],
        ["execute", "caterpillar", "--terrain", "moon", "--postures", "1,2"],
        ["execute", "caterpillar", "--postures", "1,25"],
        ["execute", "caterpillar", "--postures", "1,nan"],
        ["execute", "no/such/robot.toml", "--postures", "1,2"],
    ],
)
def test_cli_bad_input(args):
    assert_one_line_error(run_cli(*args))


def test_cli_malformed_urdf(user_robot_dir):
    (user_robot_dir / "inchworm.urdf").write_text("<robot><link name='x'>")
    assert_one_line_error(run_cli("execute", user_robot_dir / "robot.toml", "--postures", "1,2"))
