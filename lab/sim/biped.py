"""The biped's PyBullet world: loading, the sole pads' forces, the ZMP, the push, stepping.

The robot is the lower body of ``urdf/biped`` (after the HSR-IV of [Park 2004] section 3.1): 12
position-controlled RC-servo joints and four force-sensing pads at the corners of each sole. The
pads stand for the paper's FSRs: a pad's force is the sum of the normal forces PyBullet reports
for its contacts with the ground (N), and the ZMP is eq. (6) of [Park 2004],
``x_ZMP = sum f_i x_i / sum f_i`` (y likewise), from the pads' forces and their centres.

Coordinates: the world frame has x forward, y left, z up; the robot stands with the midpoint
between its feet at the origin, so the ZMP's y is the lateral ZMP of the paper's Fig. 5.
Lengths are metres inside this module; the ``*_mm`` / ``*_deg`` accessors convert.

Example:
    >>> with BipedWorld() as w:
    ...     w.reset()
    ...     w.tick(ankle_velocity_deg=0.5, push_n=1.0)
    ...     print(w.zmp_mm())
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from qlab.errors import QlabError
from qlab.sim.client import _quiet_stdout, new_client, pybullet

__all__ = [
    "BipedConfig",
    "BipedDescription",
    "BipedWorld",
    "load_biped",
    "default_biped_dir",
    "zmp_from_pads",
    "convex_hull",
]

_DESCRIPTION_KEYS = {
    "name": str,
    "urdf": str,
    "base_link": str,
    "joints": list,
    "ankle_roll": list,
    "hip_roll": list,
    "pad_radius_m": float,
    "servo": dict,
    "standing_deg": dict,
    "pads": dict,
}
LEGACY_FILE = "biped.toml"  # the description's name before the one robot schema
_SERVO_KEYS = {"stall_torque_nm": float, "no_load_speed_rad_s": float, "limit_deg": float}


def default_biped_dir() -> Path:
    """The folder of the shipped biped: the robots' catalogue's robot of task "balance"."""
    from qlab.robots import resolve_description

    return resolve_description(None, "balance").parent


@dataclass(frozen=True)
class BipedDescription:
    """How qlab drives a biped: read from its ``robot.toml`` (``task = "balance"``; strict: unknown keys are refused).

    Attributes:
        folder: the robot's folder.
        urdf_path: its URDF.
        joints: the 12 servo joints.
        ankle_roll: (left, right) ankle roll joints, the one actuator that reacts.
        hip_roll: (left, right) hip roll joints, mirroring the ankle roll.
        standing_deg: standing posture, deg per joint.
        pads: pad link names, left foot then right foot.
        stall_torque_nm: servo stall torque, N*m.
        no_load_speed_rad_s: servo no-load speed, rad/s.
        pad_radius_m: radius of a pad, m.
    """

    folder: Path
    urdf_path: Path
    joints: tuple[str, ...]
    ankle_roll: tuple[str, str]
    hip_roll: tuple[str, str]
    standing_deg: dict
    pads: tuple[str, ...]
    stall_torque_nm: float
    no_load_speed_rad_s: float
    pad_radius_m: float


def _typed(where: str, table: dict, spec: dict) -> None:
    unknown = sorted(set(table) - set(spec))
    if unknown:
        raise QlabError(f"{where}: unknown key(s) {', '.join(unknown)}; valid: {', '.join(sorted(spec))}")
    missing = sorted(set(spec) - set(table))
    if missing:
        raise QlabError(f"{where}: missing key(s) {', '.join(missing)}")
    for k, t in spec.items():
        v = table[k]
        ok = isinstance(v, int | float) and not isinstance(v, bool) if t is float else isinstance(v, t)
        if not ok:
            raise QlabError(f"{where}: {k} must be a {t.__name__}, got {type(v).__name__}")


def load_biped(path: str | Path | None = None) -> BipedDescription:
    """Read a biped's description: a robot name, a folder holding its ``robot.toml`` or the toml itself.

    The description is the one robot schema (:mod:`qlab.robots`) with ``task = "balance"``; a
    folder with the older ``biped.toml`` is still read.

    Raises:
        QlabError: missing file, TOML syntax error, unknown or missing keys, wrong types, a robot
            of another task.
    """
    from qlab.robots import resolve_description

    toml = resolve_description(path, "balance", legacy=LEGACY_FILE)
    try:
        data = tomllib.loads(toml.read_text())
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise QlabError(f"{toml.name}: not valid TOML ({exc})") from None
    data = dict(data)
    for key in ("summary", "task"):  # the one schema's common keys
        if key in data and not isinstance(data.pop(key), str):
            raise QlabError(f"{toml.name}: {key} must be a str")
    _typed(toml.name, data, _DESCRIPTION_KEYS)
    _typed(f"{toml.name} [servo]", data["servo"], _SERVO_KEYS)
    joints = tuple(data["joints"])
    if len(joints) != 12 or len(set(joints)) != 12:
        raise QlabError(f"{toml.name}: joints must name 12 distinct servo joints, got {len(joints)}")
    for key in ("ankle_roll", "hip_roll"):
        if len(data[key]) != 2 or not set(data[key]) <= set(joints):
            raise QlabError(f"{toml.name}: {key} must name two of the joints (left, right)")
    standing = data["standing_deg"]
    if set(standing) != set(joints) or not all(isinstance(v, int | float) for v in standing.values()):
        raise QlabError(f"{toml.name}: [standing_deg] must give a number (deg) for every joint")
    pads = data["pads"]
    if set(pads) != {"left", "right"} or any(len(pads[k]) != 4 for k in pads):
        raise QlabError(f"{toml.name}: [pads] must list four pad links for 'left' and for 'right'")
    urdf = toml.parent / data["urdf"]
    if not urdf.is_file():
        raise QlabError(f"{toml.name}: URDF {data['urdf']} not found next to it")
    return BipedDescription(
        folder=toml.parent,
        urdf_path=urdf,
        joints=joints,
        ankle_roll=tuple(data["ankle_roll"]),
        hip_roll=tuple(data["hip_roll"]),
        standing_deg={k: float(v) for k, v in standing.items()},
        pads=tuple(pads["left"]) + tuple(pads["right"]),
        stall_torque_nm=float(data["servo"]["stall_torque_nm"]),
        no_load_speed_rad_s=float(data["servo"]["no_load_speed_rad_s"]),
        pad_radius_m=float(data["pad_radius_m"]),
    )


@dataclass(frozen=True)
class BipedConfig:
    """Physics of the biped's world.

    Attributes:
        time_step: simulation step, s (5 steps per 20 ms control tick at the default).
        control_period: control tick, s ([Park 2004] 3.1: 20 ms).
        solver_iterations: constraint solver iterations per step.
        position_gain: servo position-loop gain (PyBullet's positionGain).
        lateral_friction: foot-ground friction coefficient.
        settle_s: time the standing robot settles before its state is saved, s.
        servo_lag_s: time constant of the ankle servo's speed response, s (0: instant).
    """

    time_step: float = 1.0 / 250.0
    control_period: float = 0.020
    solver_iterations: int = 50
    position_gain: float = 0.3
    lateral_friction: float = 0.8
    settle_s: float = 1.0
    servo_lag_s: float = 0.06

    def __post_init__(self):
        if not isinstance(self.servo_lag_s, int | float) or not math.isfinite(self.servo_lag_s) or self.servo_lag_s < 0:
            raise QlabError(f"servo_lag_s must be a finite number >= 0, got {self.servo_lag_s!r}")
        for name in ("time_step", "control_period", "position_gain", "lateral_friction", "settle_s"):
            v = getattr(self, name)
            if not isinstance(v, int | float) or not math.isfinite(v) or v <= 0:
                raise QlabError(f"{name} must be a positive finite number, got {v!r}")
        ratio = self.control_period / self.time_step
        if abs(ratio - round(ratio)) > 1e-6 or round(ratio) < 1:
            raise QlabError("control_period must be a whole number of time steps")
        if not isinstance(self.solver_iterations, int) or self.solver_iterations < 1:
            raise QlabError(f"solver_iterations must be an integer >= 1, got {self.solver_iterations!r}")

    @property
    def substeps(self) -> int:
        """Simulation steps per control tick."""
        return round(self.control_period / self.time_step)


class BipedWorld:
    """One DIRECT PyBullet client with a ground plane and the biped standing on it.

    Args:
        config: physics settings.
        robot: a :class:`BipedDescription`, a folder / toml path, or None for the built-in biped.

    Raises:
        QlabError: the description or its URDF cannot be loaded, or the URDF lacks a joint or pad.
    """

    def __init__(self, config: BipedConfig | None = None, robot=None, *, markers: bool = False):
        self.config = config or BipedConfig()
        self._markers = None
        self.robot = robot if isinstance(robot, BipedDescription) else load_biped(robot)
        self._c = new_client()
        c = self._c
        try:
            c.setGravity(0, 0, -9.81)
            c.setTimeStep(self.config.time_step)
            c.setPhysicsEngineParameter(
                numSolverIterations=self.config.solver_iterations, deterministicOverlappingPairs=1
            )
            plane = c.createCollisionShape(pybullet.GEOM_PLANE)
            self.ground = c.createMultiBody(0, plane)
            c.changeDynamics(self.ground, -1, lateralFriction=self.config.lateral_friction)
            try:
                with _quiet_stdout():  # Bullet prints its own parse errors on fd 2: the user gets one line
                    self.body = c.loadURDF(str(self.robot.urdf_path), [0, 0, 0.5], useFixedBase=False)
            except pybullet.error:
                raise QlabError(
                    f"cannot load the biped URDF {self.robot.urdf_path.name} (broken or not a URDF)"
                ) from None
            names = {}
            links = {c.getBodyInfo(self.body)[0].decode(): -1}
            for j in range(c.getNumJoints(self.body)):
                info = c.getJointInfo(self.body, j)
                names[info[1].decode()] = j
                links[info[12].decode()] = j
            missing = [n for n in self.robot.joints if n not in names]
            if missing:
                raise QlabError(f"the biped URDF lacks joint(s) {', '.join(missing)}")
            missing = [n for n in self.robot.pads if n not in links]
            if missing:
                raise QlabError(f"the biped URDF lacks pad link(s) {', '.join(missing)}")
            self._joint = {n: names[n] for n in self.robot.joints}
            self._joint_ids = [self._joint[n] for n in self.robot.joints]
            self._pad_ids = [links[n] for n in self.robot.pads]
            self._pad_index = {lk: i for i, lk in enumerate(self._pad_ids)}
            self._ankle = [self._joint[n] for n in self.robot.ankle_roll]
            self._hip = [self._joint[n] for n in self.robot.hip_roll]
            for lk in range(-1, c.getNumJoints(self.body)):
                c.changeDynamics(self.body, lk, lateralFriction=self.config.lateral_friction)
            self.mass = sum(c.getDynamicsInfo(self.body, lk)[0] for lk in range(-1, c.getNumJoints(self.body)))
            if markers:  # visual-only bodies for pictures, made before the standing state is saved
                zmp = c.createVisualShape(
                    pybullet.GEOM_CYLINDER, radius=0.006, length=0.002, rgbaColor=[0.9, 0.1, 0.1, 1]
                )
                arrow = c.createVisualShape(
                    pybullet.GEOM_BOX, halfExtents=[0.004, 0.05, 0.004], rgbaColor=[1, 0.6, 0, 1]
                )
                far = [0, 0, -10]
                self._markers = (
                    c.createMultiBody(0, -1, zmp, basePosition=far),
                    c.createMultiBody(0, -1, arrow, basePosition=far),
                )
            self._standing = self._stand_up()
        except BaseException:
            c.disconnect()
            raise
        self.push_n = 0.0
        self.ankle_target_deg = 0.0
        self.servo_velocity_deg_s = 0.0

    # ------------------------------------------------------------------ set-up
    def _sole_height(self) -> float:
        """Height of the pads' bottoms below the pelvis in the standing posture, m (from kinematics)."""
        c = self._c
        lowest = min(c.getLinkState(self.body, lk, computeForwardKinematics=1)[0][2] for lk in self._pad_ids)
        base = c.getBasePositionAndOrientation(self.body)[0][2]
        return base - lowest + self.robot.pad_radius_m

    def _stand_up(self) -> int:
        c = self._c
        for n, j in self._joint.items():
            c.resetJointState(self.body, j, math.radians(self.robot.standing_deg[n]), 0.0)
        c.resetBasePositionAndOrientation(self.body, [0, 0, 0.5], [0, 0, 0, 1])
        h = self._sole_height()
        # put the feet's midpoint at the origin
        mid = np.mean([c.getLinkState(self.body, lk, computeForwardKinematics=1)[0] for lk in self._pad_ids], axis=0)
        c.resetBasePositionAndOrientation(self.body, [-mid[0], -mid[1], h + 1e-4], [0, 0, 0, 1])
        self._hold({n: self.robot.standing_deg[n] for n in self.robot.joints})
        for _ in range(round(self.config.settle_s / self.config.time_step)):
            c.stepSimulation()
        return c.saveState()

    def _hold(self, targets_deg: dict) -> None:
        """Position-control the named joints to their targets (deg), limited to the servo's torque and speed."""
        c = self._c
        for name, deg in targets_deg.items():
            c.setJointMotorControl2(
                self.body,
                self._joint[name],
                pybullet.POSITION_CONTROL,
                targetPosition=math.radians(deg),
                force=self.robot.stall_torque_nm,
                positionGain=self.config.position_gain,
                maxVelocity=self.robot.no_load_speed_rad_s,
            )

    def reset(self) -> None:
        """Back to the settled standing posture (the saved state), push off, targets at standing."""
        self._c.restoreState(self._standing)
        self.push_n = 0.0
        self.servo_velocity_deg_s = 0.0
        self.set_ankle_roll(0.0)

    # ------------------------------------------------------------------ acting
    def set_ankle_roll(self, deg: float) -> None:
        """Command both ankle rolls to ``deg`` from standing and both hip rolls to ``-deg``.

        Legs stay parallel and the pelvis level ([Park 2004] 3.2); a positive angle moves the
        pelvis towards +y (left).
        """
        self.ankle_target_deg = float(deg)
        targets = {}
        for n in self.robot.ankle_roll:
            targets[n] = self.robot.standing_deg[n] + deg
        for n in self.robot.hip_roll:
            targets[n] = self.robot.standing_deg[n] - deg
        self._hold(targets)

    def step(self, push_n: float = 0.0) -> None:
        """One simulation step with a lateral force ``push_n`` (N, +y: to the left) on the pelvis."""
        c = self._c
        self.push_n = float(push_n)
        if push_n:
            pos = c.getBasePositionAndOrientation(self.body)[0]
            c.applyExternalForce(self.body, -1, [0.0, self.push_n, 0.0], pos, pybullet.WORLD_FRAME)
        c.stepSimulation()

    def tick(self, ankle_velocity_deg: float = 0.0, push_n: float = 0.0) -> None:
        """One control tick: command the ankle roll velocity (deg per tick), step under the push (N).

        The servo follows the commanded velocity with a first-order lag (time constant
        ``servo_lag_s``): its set-point moves at the lagged speed every simulation step. A
        servo that jumps to a new speed instantly would kick the ZMP by tens of mm at every
        change of action (the ankle torque that accelerates the body shifts the centre of
        pressure by torque / weight).
        """
        cfg = self.config
        dt = cfg.time_step
        v_cmd = float(ankle_velocity_deg) / cfg.control_period  # deg/s
        k = dt / (cfg.servo_lag_s + dt) if cfg.servo_lag_s > 0 else 1.0
        for _ in range(cfg.substeps):
            self.servo_velocity_deg_s += (v_cmd - self.servo_velocity_deg_s) * k
            if self.servo_velocity_deg_s != 0.0:
                self.set_ankle_roll(self.ankle_target_deg + self.servo_velocity_deg_s * dt)
            self.step(push_n)

    # ------------------------------------------------------------------ sensing
    def pad_forces(self) -> np.ndarray:
        """(8,) normal force on each pad, N (left foot's four, then the right foot's)."""
        f = np.zeros(len(self._pad_ids))
        for cp in self._c.getContactPoints(bodyA=self.body, bodyB=self.ground):
            i = self._pad_index.get(cp[3])
            if i is not None:
                f[i] += cp[9]
        return f

    def link_forces(self) -> float:
        """Total normal force on links that are not pads (the soles or legs touching), N."""
        return float(
            sum(
                cp[9]
                for cp in self._c.getContactPoints(bodyA=self.body, bodyB=self.ground)
                if cp[3] not in self._pad_index
            )
        )

    def pad_positions(self) -> np.ndarray:
        """(8, 3) world positions of the pads' centres, m."""
        return np.array([self._c.getLinkState(self.body, lk)[0] for lk in self._pad_ids])

    def zmp(self, forces: np.ndarray | None = None) -> np.ndarray | None:
        """(x, y) ZMP by eq. (6) of [Park 2004], m; None when no pad carries force."""
        f = self.pad_forces() if forces is None else forces
        return zmp_from_pads(f, self.pad_positions()[:, :2])

    def zmp_mm(self) -> np.ndarray | None:
        """(x, y) ZMP in mm (None without pad contact)."""
        z = self.zmp()
        return None if z is None else z * 1000.0

    def support_polygon(self, forces: np.ndarray | None = None, threshold_n: float = 1e-3) -> np.ndarray:
        """(K, 2) convex hull (counter-clockwise) of the pads carrying more than ``threshold_n``, m."""
        f = self.pad_forces() if forces is None else forces
        pts = self.pad_positions()[f > threshold_n, :2]
        return convex_hull(pts)

    def com(self) -> np.ndarray:
        """(3,) the robot's centre of mass, m (mass-weighted link COMs)."""
        c = self._c
        total = np.zeros(3)
        m_sum = 0.0
        for lk in range(-1, c.getNumJoints(self.body)):
            m = c.getDynamicsInfo(self.body, lk)[0]
            pos = c.getBasePositionAndOrientation(self.body)[0] if lk < 0 else c.getLinkState(self.body, lk)[0]
            total += m * np.asarray(pos)
            m_sum += m
        return total / m_sum

    def ankle_roll_deg(self) -> float:
        """Measured ankle roll from standing, deg (mean of both legs)."""
        c = self._c
        vals = [
            math.degrees(c.getJointState(self.body, j)[0]) - self.robot.standing_deg[n]
            for n, j in zip(self.robot.ankle_roll, self._ankle, strict=True)
        ]
        return float(np.mean(vals))

    def pelvis_roll_deg(self) -> float:
        """Roll of the pelvis about x, deg (positive: left side up)."""
        q = self._c.getBasePositionAndOrientation(self.body)[1]
        return math.degrees(self._c.getEulerFromQuaternion(q)[0])

    def pelvis_position(self) -> np.ndarray:
        """(3,) pelvis position, m."""
        return np.asarray(self._c.getBasePositionAndOrientation(self.body)[0])

    def joint_positions_deg(self) -> np.ndarray:
        """(12,) joint angles, deg, in the description's order."""
        return np.array([math.degrees(self._c.getJointState(self.body, j)[0]) for j in self._joint_ids])

    def finite(self) -> bool:
        """Whether the simulated state is finite (no blow-up)."""
        return bool(np.isfinite(self.pelvis_position()).all() and np.isfinite(self.joint_positions_deg()).all())

    def render(self, width: int = 320, height: int = 240, *, push_n: float = 0.0) -> np.ndarray:
        """(H, W, 3) uint8 image from behind the robot (the frontal plane of the push).

        With ``markers`` the ZMP is a red disc on the ground and an active push an orange bar
        at the pelvis on the side the force comes from.
        """
        c = self._c
        if self._markers is not None:
            z = self.zmp()
            far = [0, 0, -10]
            c.resetBasePositionAndOrientation(self._markers[0], far if z is None else [z[0], z[1], 0.001], [0, 0, 0, 1])
            if push_n:  # the bar's inner end touches the pelvis on the side the push comes from
                p = self.pelvis_position()
                y = p[1] - np.sign(push_n) * (0.065 + 0.05)
                c.resetBasePositionAndOrientation(self._markers[1], [p[0], y, p[2]], [0, 0, 0, 1])
            else:
                c.resetBasePositionAndOrientation(self._markers[1], far, [0, 0, 0, 1])
        target = [0.0, 0.0, 0.15]
        view = c.computeViewMatrixFromYawPitchRoll(target, 0.7, -90.0, -10.0, 0.0, 2)
        proj = c.computeProjectionMatrixFOV(45.0, width / height, 0.01, 5.0)
        img = c.getCameraImage(width, height, view, proj, renderer=pybullet.ER_TINY_RENDERER)
        rgba = np.reshape(np.asarray(img[2], dtype=np.uint8), (height, width, 4))
        return rgba[:, :, :3].copy()

    # ------------------------------------------------------------------ lifetime
    def close(self) -> None:
        """Disconnect the client (idempotent)."""
        if self._c is not None:
            try:
                self._c.disconnect()
            except pybullet.error:
                pass
            self._c = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def zmp_from_pads(forces: np.ndarray, positions: np.ndarray) -> np.ndarray | None:
    """Eq. (6) of [Park 2004]: x_ZMP = sum f_i x_i / sum f_i, y likewise.

    Args:
        forces: (N,) normal force of each pad, N (>= 0).
        positions: (N, 2) pad centres (x, y), any length unit.

    Returns:
        (x, y) in the unit of ``positions``, or None when the pads carry no force.
    """
    f = np.asarray(forces, dtype=np.float64)
    p = np.asarray(positions, dtype=np.float64).reshape(-1, 2)
    total = float(f.sum())
    if total <= 1e-9:
        return None
    return (f[:, None] * p).sum(axis=0) / total


def convex_hull(points: np.ndarray) -> np.ndarray:
    """(K, 2) convex hull of 2-D points, counter-clockwise (Andrew's monotone chain)."""
    pts = sorted({(float(x), float(y)) for x, y in np.asarray(points).reshape(-1, 2)})
    if len(pts) <= 2:
        return np.array(pts).reshape(-1, 2)

    def cross(o, a, b):
        return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])

    lower, upper = [], []
    for p in pts:
        while len(lower) >= 2 and cross(lower[-2], lower[-1], p) <= 0:
            lower.pop()
        lower.append(p)
    for p in reversed(pts):
        while len(upper) >= 2 and cross(upper[-2], upper[-1], p) <= 0:
            upper.pop()
        upper.append(p)
    return np.array(lower[:-1] + upper[:-1])
