"""World and transition executor: loading, determinism, physics sanity."""

from __future__ import annotations

import json
import math
import subprocess
import sys

import numpy as np
import pybullet
import pytest
from qlab.errors import QlabError
from qlab.robots import builtin_robots, load_robot
from qlab.sim.world import CONTACT_MODELS, World, WorldConfig

from tests.conftest import assert_one_line_error, run_cli

ROBOTS = builtin_robots("crawl")  # the posture-grid robots, found by walking urdf/


@pytest.mark.parametrize("name", ROBOTS)
def test_loads_and_steps_one_second_quietly(name):
    # Run in a fresh interpreter so that anything PyBullet prints (warnings go to the C stdout)
    # is captured: the test fails on any output at all.
    code = (
        "import math, sys\n"
        "from qlab.sim.world import World\n"
        f"w = World({name!r}, 'flat')\n"
        "w.settle(w.robot.home)\n"
        "c = w.client\n"
        "w.step(int(1 / w.config.time_step))\n"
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
    "caterpillar": [12, 22, 10, 4, 22, 10, 4, 0, 24, 12],
    "starfish": [40, 67, 40, 13, 0, 80, 39, 41],
}


@pytest.mark.parametrize("name", ROBOTS)
def test_determinism_two_fresh_worlds(name):
    spec = load_robot(name)
    sequence = SEQUENCES.get(name, [spec.home, 0, spec.n_postures - 1, spec.home, 0])
    runs = []
    for _ in range(2):
        with World(name, "uphill") as w:
            runs.append(w.execute_sequence(sequence, rebase_every=3))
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
        com0 = w.center_of_mass()
        w.step(int(2.0 / w.config.time_step))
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
            w.step(int(0.6 / w.config.time_step))
            got = w.joint_angles_deg()
            assert abs(got[joint] - angle) < 1.0, (joint, angle, got)
            assert abs(got["front_inner"]) < 1.0 and abs(got["rear_inner"]) < 1.0


# Measured when the extras became robots by name: the six-joint caterpillar (rigid servo) re-commanded
# in its last posture (80, every tip pressed down) uphill slides back 19 mm and runs to the time cap.
# Robots known to slide when a held posture is commanded again (none since the converged contact:
# on the bristle pile caterpillar6's posture 80 slid 19 mm uphill).
SLIDES_IN_PLACE: dict[str, str] = {}


@pytest.mark.parametrize(
    "name",
    [
        pytest.param(n, marks=pytest.mark.xfail(strict=True, reason=SLIDES_IN_PLACE[n])) if n in SLIDES_IN_PLACE else n
        for n in ROBOTS
    ],
)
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


# ----- heading, measured point, servo and carpet models, plausibility ------------------------
def test_heading_is_the_forward_axis_on_the_ground_with_the_tilt_taken_out():
    from qlab.sim.world import _heading

    def turn_then_tilt(yaw, tilt_axis, tilt):
        q_yaw = pybullet.getQuaternionFromEuler([0, 0, math.radians(yaw)])
        q_tilt = _axis_angle(tilt_axis, math.radians(tilt))
        return pybullet.multiplyTransforms([0, 0, 0], q_tilt, [0, 0, 0], q_yaw)[1]

    for yaw in (0.0, 30.0, -120.0, 179.0):
        for axis in ((1, 0, 0), (0, 1, 0), (1, 1, 0), (1, -2, 0)):
            for tilt in (0.0, 17.0, -40.0):
                q = turn_then_tilt(yaw, axis, tilt)
                # pybullet computes in float32 inside
                assert _wrap(math.degrees(_heading(q)) - yaw) == pytest.approx(0.0, abs=1e-4), (yaw, axis, tilt)
    # tilted about its own forward or sideways axis, the heading is the forward axis' direction on the ground
    for yaw in (10.0, -75.0):
        for tilt_axis in ((1, 0, 0), (0, 1, 0)):
            q_yaw = pybullet.getQuaternionFromEuler([0, 0, math.radians(yaw)])
            q = pybullet.multiplyTransforms([0, 0, 0], q_yaw, [0, 0, 0], _axis_angle(tilt_axis, 0.4))[1]
            m = np.asarray(pybullet.getMatrixFromQuaternion(q)).reshape(3, 3)
            assert math.degrees(_heading(q)) == pytest.approx(math.degrees(math.atan2(m[1, 0], m[0, 0])), abs=1e-4)
    # the Euler yaw (= the plain projection of the tilted forward axis) moves when the body tilts about
    # a diagonal axis: the old, biased measure
    q = turn_then_tilt(30.0, (1, 1, 0), 17.0)
    assert abs(math.degrees(pybullet.getEulerFromQuaternion(q)[2]) - 30.0) > 0.5
    # relabelling the body frame by a 90-degree turn turns the heading by exactly 90 degrees, tilted or not
    q90 = pybullet.multiplyTransforms([0, 0, 0], q, [0, 0, 0], pybullet.getQuaternionFromEuler([0, 0, math.pi / 2]))[1]
    assert _wrap(math.degrees(_heading(q90) - _heading(q)) - 90.0) == pytest.approx(0.0, abs=1e-4)


def _axis_angle(axis, angle):
    n = np.asarray(axis, dtype=float) / np.linalg.norm(axis)
    return (*(n * math.sin(angle / 2)), math.cos(angle / 2))


def _wrap(a):
    return (a + 180.0) % 360.0 - 180.0


NOSE = """  <link name="nose">
    <inertial><mass value="0.01"/><inertia ixx="1e-6" ixy="0" ixz="0" iyy="1e-6" iyz="0" izz="1e-6"/></inertial>
  </link>
  <joint name="nose_mount" type="fixed"><parent link="body"/><child link="nose"/><origin xyz="0 0 0.01" rpy="0 0 1.5708"/></joint>
</robot>"""


def test_heading_link_and_measured_point_are_used(user_robot_dir):
    urdf = user_robot_dir / "inchworm.urdf"
    urdf.write_text(urdf.read_text().replace("</robot>", NOSE))
    toml = user_robot_dir / "robot.toml"
    base = toml.read_text()
    with World(load_robot(user_robot_dir)) as w:
        w.settle(4)
        assert abs(w.heading_deg()) < 1.0
    toml.write_text(base.replace('heading_link = "body"', 'heading_link = "nose"\nmeasured_point = "paddle_a"'))
    spec = load_robot(user_robot_dir)
    with World(spec) as w:
        w.settle(4)
        assert w.heading_deg() == pytest.approx(90.0, abs=1.0)  # the nose points along +y
        com = w.center_of_mass()
        point = w.measured_point()
        assert point[0] - com[0] > 0.02  # the front paddle's centre, not the robot's centre of mass


def test_dead_band_stops_a_joint_short_of_its_target():
    import dataclasses

    spec = load_robot("caterpillar")
    spec = dataclasses.replace(spec, servo=dataclasses.replace(spec.servo, dead_band_deg=3.0))
    with World(spec) as w:
        w.settle(12)
        w.client.createConstraint(w.body, -1, -1, -1, pybullet.JOINT_FIXED, [0, 0, 0], [0, 0, 0], [0, 0, 0.3])
        w.step(int(1.0 / w.config.time_step))  # hang it in the air, then move the tips freely
        w.execute(2)  # front to +52 deg from 0: stops 3 deg short
        assert w.joint_angles_deg()["front"] == pytest.approx(49.0, abs=0.5)
        w.execute(12)  # and back: stops 3 deg short of 0 on the way down
        assert w.joint_angles_deg()["front"] == pytest.approx(3.0, abs=0.5)


def _hang_and_load_front(band_deg: float, damping: float | None = None) -> tuple[float, np.ndarray, float]:
    """Hang the caterpillar, lift its front tip (posture 2), then hang 3 N on the tip for 1 s.

    ``damping`` None keeps the shipped servo's. Returns the front angle before the load (deg), the
    angle after every step under it (deg) and the front motor's torque at the end (N m).
    """
    import dataclasses

    spec = load_robot("caterpillar")
    damping = spec.servo.damping_nms if damping is None else damping
    servo = dataclasses.replace(spec.servo, proportional_band_deg=band_deg, damping_nms=damping)
    with World(dataclasses.replace(spec, servo=servo)) as w:
        w.settle(12)
        w.client.createConstraint(w.body, -1, -1, -1, pybullet.JOINT_FIXED, [0, 0, 0], [0, 0, 0], [0, 0, 0.3])
        w.step(int(1.0 / w.config.time_step))
        assert not w.execute(2).flags
        before = w.joint_angles_deg()["front"]
        front = w.joint_index[[j.name for j in w.robot.joints].index("front")]
        angles = []
        for _ in range(int(1.0 / w.config.time_step)):
            w.client.applyExternalForce(w.body, front, [0, 0, -3.0], [0, 0, 0], pybullet.LINK_FRAME)
            w.step(1)
            angles.append(w.joint_angles_deg()["front"])
        return before, np.array(angles), w.client.getJointState(w.body, front)[3]


def test_a_compliant_servo_yields_under_load_by_torque_over_stiffness():
    _, rigid, tau = _hang_and_load_front(0.0)
    assert abs(tau) > 0.02  # the load is carried by the motor
    for band in (15.0, 30.0):
        _, angles, tau = _hang_and_load_front(band)
        expected = tau * band / load_robot("caterpillar").servo.stall_torque_nm  # deg: tau / K, K = stall / band
        assert abs(expected) > 0.5
        # it settles (no oscillation) where a spring would
        assert rigid[-1] - angles[-1] == pytest.approx(expected, rel=0.1)


def test_servo_damping_stops_the_deflection_ringing_but_not_where_it_rests():
    (b0, light, _), (b1, heavy, _) = _hang_and_load_front(30.0, 0.02), _hang_and_load_front(30.0, 0.2)
    light, heavy = b0 - light, b1 - heavy  # the tip's sag under the load, step by step
    assert heavy[-1] > 1.0  # the tip sags a degree or more under the load
    assert light.max() - light[-1] > 0.3 * light[-1]  # lightly damped: the rotor's inertia overshoots
    assert heavy.max() - heavy[-1] < 0.05 * heavy[-1]  # near critical damping: no overshoot
    assert heavy[-96:].std() < 0.01  # and at rest
    assert light[-1] == pytest.approx(heavy[-1], abs=0.2)  # both rest at tau / K


def test_pile_carries_the_friction_on_carpet():
    with World("caterpillar", "flat", WorldConfig(**CONTACT_MODELS["pile"])) as w:
        assert w.terrain.surface.pile_stiffness > 0 and w._pile is not None
        w.settle(12)
        assert w.client.getDynamicsInfo(w.plane, -1)[1] == 0.0  # Bullet's own friction is off
        rec = w.execute(2)
        assert not rec.flags and w._pile.anchors  # contacts hold anchored bristles


def test_default_carpet_contact_is_rigid_coulomb_friction():
    with World("caterpillar", "flat") as w:
        assert w.config.pile_model == "off" and w._pile is None
        assert w.client.getDynamicsInfo(w.plane, -1)[1] == pytest.approx(w.terrain.surface.lateral_friction)


def _light_caterpillar(tmp_path, mass: str):
    import re
    import shutil

    d = tmp_path / "light"
    shutil.copytree(load_robot("caterpillar").urdf_path.parent, d)
    u = d / "caterpillar.urdf"
    u.write_text(re.sub(r'<mass value="[0-9.e-]+"/>', f'<mass value="{mass}"/>', u.read_text(), count=1))
    return load_robot(d)


def test_nearly_massless_links_are_flagged_as_failed(tmp_path):
    with World(_light_caterpillar(tmp_path, "1e-9")) as w:
        assert "weighs" in w.fault
        recs = w.execute_sequence([12, 2, 14, 20])
    assert all(r.failed and "implausible" in r.flag_names for r in recs)
    assert all(math.isnan(r.dx) for r in recs)


def test_plausibility_checks_can_fire():
    # the same transition, with a speed bound no real motion meets: flagged, never stored as a number
    with World("caterpillar", "flat", WorldConfig(max_body_speed=1e-4)) as w:
        w.settle(12)
        rec = w.execute(20)
    assert rec.failed and "implausible" in rec.flag_names
    with World("caterpillar", "flat") as w:
        w.settle(12)
        assert not w.execute(20).flags


def _motors_one_call_per_joint(self, positions, forces):
    """The servo command as it was before the array call: one setJointMotorControl2 per joint."""
    for j, q, f in zip(self.joint_index, positions, forces, strict=True):
        pybullet.setJointMotorControl2(
            self.body,
            j,
            pybullet.POSITION_CONTROL,
            targetPosition=q,
            force=f,
            maxVelocity=self._speed,
            positionGain=self.config.position_gain,
            physicsClientId=self._client._client,
        )


@pytest.mark.parametrize("name", ["caterpillar", "starfish"])
def test_one_array_motor_call_is_bit_identical_to_one_call_per_joint(name, monkeypatch):
    """The hot path sets every servo in one call; the numbers are exactly those of a call per joint."""
    spec = load_robot(name)
    walk = [3, 20, 14, 20, 2, spec.n_postures - 1, 0]

    def run():
        out = []
        with World(spec, "uphill") as w:
            w.settle(walk[0])
            for p in walk[1:]:
                r = w.execute(p)
                out.append((r.dx, r.dy, r.dyaw, r.tilt, r.steps, r.flags))
        return out

    array = run()
    monkeypatch.setattr(World, "_set_motors", _motors_one_call_per_joint)
    per_joint = run()
    assert array == per_joint
    assert any(abs(r[0]) > 0.1 for r in array)  # the walk moves: the comparison is not of zeros


def test_a_client_interrupted_in_its_construction_is_collected_quietly():
    """A Ctrl-C inside PyBullet's client constructor leaves it without ``_client``: collecting it says nothing."""
    import gc
    import warnings

    from qlab.sim.client import _Client

    half = _Client.__new__(_Client)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        half.__del__()  # BulletClient's own __del__ raises AttributeError here
    del half
    gc.collect()
