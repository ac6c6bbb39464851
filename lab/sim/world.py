"""A PyBullet world: one DIRECT client, one terrain, one robot, and the transition executor.

This is the only layer that touches PyBullet (SPEC.md section 2). The builder asks a world to
settle the robot and execute transitions and gets small :class:`TransitionResult` records back
(STYLE.md practice 4). A world is built once and reused for many transitions.

Measurement (SPEC.md section 5): from a settled posture, every actuated joint is commanded to
the target posture with position control limited to the servo's stall torque and no-load speed;
the world steps until the joints are within tolerance and the body is at rest (or a time cap)
and reports, in the robot's heading frame at the start of the transition, the travel of the
robot's centre of mass (dx forward, dy left, mm), the yaw change (deg, counter-clockwise), the
largest body tilt seen (deg) and the steps used.

Example:
    >>> from lab.robots import load_robot
    >>> with World(load_robot("caterpillar"), "flat") as world:
    ...     world.settle(12)
    ...     rec = world.execute(2)
"""

from __future__ import annotations

import functools
import math
from dataclasses import asdict, dataclass, field, fields

import numpy as np

from lab.errors import QlabError
from lab.robots import RobotSpec, load_robot
from lab.sim.client import _quiet_stdout, bullet_client, pybullet  # noqa: F401  (one client factory)
from lab.terrains import Terrain, load_terrain

# Result flags (bit mask). FAILED flags mean the record holds no trustworthy numbers.
FLAG_TIMEOUT = 1  # the time cap was reached before the joints and body were at rest
FLAG_BLOWUP = 2  # non-finite or absurd state: the simulation diverged
FLAG_FLIPPED = 4  # body tilt beyond WorldConfig.flip_tilt_deg
FAILED_FLAGS = FLAG_BLOWUP | FLAG_FLIPPED
FLAG_NAMES = {FLAG_TIMEOUT: "timeout", FLAG_BLOWUP: "blowup", FLAG_FLIPPED: "flipped"}


@dataclass(frozen=True)
class WorldConfig:
    """Every physics and measurement setting of a world (part of a database's provenance)."""

    time_step: float = 1.0 / 240.0  # s, fixed simulation step
    solver_iterations: int = 100  # Bullet's numSolverIterations (50 halves the cost, doubles the integrator error)
    deterministic_overlapping_pairs: bool = True
    gravity: float = 9.81  # m/s^2 magnitude; its direction comes from the terrain's slope
    joint_tolerance_deg: float = 1.0  # deg, joints count as arrived within this of the target
    rest_linear_speed: float = 0.002  # m/s, body at rest below this (centre speed)
    rest_angular_speed: float = 2.0  # deg/s, and below this
    rest_joint_speed: float = 5.0  # deg/s, and every joint slower than this
    rest_checks: int = 3  # consecutive at-rest checks that end a transition
    check_every: int = 6  # steps between rest checks
    min_duration: float = 0.05  # s, a transition always lasts at least this long
    transition_cap: float = 2.0  # s, longest simulated time of one transition
    settle_cap: float = 3.0  # s, longest simulated time of a settle
    flip_tilt_deg: float = 75.0  # deg, a tilt beyond this counts as a flip
    position_gain: float = 0.3  # Bullet position-motor gain (error fraction corrected per step)
    drop_height: float = 0.001  # m, gap above the ground when the robot is placed

    def __post_init__(self):
        for f in fields(self):
            v = getattr(self, f.name)
            if isinstance(v, bool):
                continue
            if not (isinstance(v, int | float) and math.isfinite(v) and v >= 0):
                raise QlabError(f"world config {f.name} must be a finite number >= 0, got {v!r}")
        if self.time_step <= 0 or self.time_step > 0.02:
            raise QlabError(f"world config time_step must be in (0, 0.02] s, got {self.time_step!r}")
        if self.solver_iterations < 1 or self.check_every < 1 or self.rest_checks < 1:
            raise QlabError("world config solver_iterations, check_every and rest_checks must be >= 1")

    def to_dict(self) -> dict:
        """Plain dict (JSON-able) of every setting."""
        return asdict(self)


@dataclass(frozen=True, slots=True)
class TransitionResult:
    """What one transition did to the robot (SPEC.md section 5), heading frame at its start."""

    start: int  # posture id before
    target: int  # posture id commanded
    dx: float  # mm, forward
    dy: float  # mm, left
    dyaw: float  # deg, counter-clockwise
    tilt: float  # deg, largest body tilt during the transition
    steps: int  # simulation steps used
    flags: int = 0  # FLAG_* bits

    @property
    def failed(self) -> bool:
        """True if the numbers must not be used (blow-up or flip)."""
        return bool(self.flags & FAILED_FLAGS)

    @property
    def flag_names(self) -> list[str]:
        """Names of the set flags."""
        return [name for bit, name in FLAG_NAMES.items() if self.flags & bit]

    def to_dict(self) -> dict:
        """JSON-able dict including the flag names."""
        d = {f: getattr(self, f) for f in self.__slots__}
        d["flag_names"] = self.flag_names
        return d


@dataclass(frozen=True)
class Perturbation:
    """Rig imperfections applied to a world (the builder draws one per repeat)."""

    joint_offsets_deg: dict[str, float] = field(default_factory=dict)  # servo angle error per joint
    friction_scale: float = 1.0  # multiplies the surface's lateral friction


def _yaw(quat) -> float:
    x, y, z, w = quat
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def _tilt_deg(quat) -> float:
    # angle between the body's z axis and the plane normal (world z)
    x, y, z, w = quat
    zz = 1.0 - 2.0 * (x * x + y * y)
    return math.degrees(math.acos(max(-1.0, min(1.0, zz))))


def _wrap_deg(a: float) -> float:
    return (a + 180.0) % 360.0 - 180.0


class World:
    """One PyBullet DIRECT client holding a terrain and a robot.

    Args:
        robot: a :class:`RobotSpec` or the name/path of one.
        terrain: a :class:`Terrain` or its name.
        config: physics and measurement settings.
        perturbation: servo angle errors and friction scale (default: none).
    """

    def __init__(
        self,
        robot: RobotSpec | str,
        terrain: Terrain | str = "flat",
        config: WorldConfig | None = None,
        perturbation: Perturbation | None = None,
    ):
        self.robot = robot if isinstance(robot, RobotSpec) else load_robot(robot)
        self.terrain = load_terrain(terrain)
        self.config = config or WorldConfig()
        self.perturbation = perturbation or Perturbation()
        with _quiet_stdout():
            self._client = bullet_client.BulletClient(connection_mode=pybullet.DIRECT)  # see new_client
        self.posture: int | None = None
        self.total_steps = 0  # every stepSimulation call this world made
        try:
            self._build()
        except Exception:
            self.close()
            raise

    # ----- construction ----------------------------------------------------------------------
    def _build(self) -> None:
        c, cfg = self._client, self.config
        c.resetSimulation()
        c.setPhysicsEngineParameter(
            fixedTimeStep=cfg.time_step,
            numSolverIterations=int(cfg.solver_iterations),
            numSubSteps=0,
            deterministicOverlappingPairs=int(cfg.deterministic_overlapping_pairs),
        )
        c.setGravity(*self.terrain.gravity(cfg.gravity))
        plane_shape = c.createCollisionShape(pybullet.GEOM_PLANE)
        plane_visual = c.createVisualShape(
            pybullet.GEOM_BOX,
            halfExtents=[5, 5, 0.0005],
            visualFramePosition=[0, 0, -0.0005],
            rgbaColor=[0.55, 0.45, 0.38, 1],
        )
        self.plane = c.createMultiBody(0, plane_shape, plane_visual)
        self._apply_surface()
        flags = pybullet.URDF_USE_INERTIA_FROM_FILE
        try:
            self.body = c.loadURDF(str(self.robot.urdf_path), [0, 0, 0.1], flags=flags)
        except pybullet.error as exc:
            raise QlabError(f"PyBullet cannot load {self.robot.urdf_path.name}: {exc}") from None
        names = {}
        for j in range(c.getNumJoints(self.body)):
            info = c.getJointInfo(self.body, j)
            names[info[1].decode()] = j
            # joints are driven only by the position motors below: no default velocity motors
            c.setJointMotorControl2(self.body, j, pybullet.VELOCITY_CONTROL, force=0)
        missing = [j.name for j in self.robot.joints if j.name not in names]
        if missing:
            raise QlabError(f"{self.robot.name}: joints {missing} not in the URDF; URDF joints: {sorted(names)}")
        self.joint_index = [names[j.name] for j in self.robot.joints]
        self._offsets = np.radians([self.perturbation.joint_offsets_deg.get(j.name, 0.0) for j in self.robot.joints])
        self.link_masses = np.array([c.getDynamicsInfo(self.body, i)[0] for i in range(-1, c.getNumJoints(self.body))])
        self.total_mass = float(self.link_masses.sum())
        for i in range(-1, c.getNumJoints(self.body)):
            c.changeDynamics(
                self.body,
                i,
                lateralFriction=1.0,
                spinningFriction=0.0,
                rollingFriction=0.0,
                restitution=0.0,
                linearDamping=0.0,
                angularDamping=0.0,
            )
        self._link_ids = list(range(c.getNumJoints(self.body)))
        self._torque = self.robot.servo.stall_torque_nm
        self._speed = math.radians(self.robot.servo.no_load_speed_dps)

    def _apply_surface(self) -> None:
        s = self.terrain.surface
        kw = {}
        if s.contact_stiffness > 0:
            kw = {"contactStiffness": s.contact_stiffness, "contactDamping": s.contact_damping}
        self._client.changeDynamics(
            self.plane,
            -1,
            lateralFriction=s.lateral_friction * self.perturbation.friction_scale,
            spinningFriction=s.spinning_friction,
            rollingFriction=s.rolling_friction,
            restitution=s.restitution,
            **kw,
        )

    def close(self) -> None:
        """Disconnect the client (idempotent)."""
        c = getattr(self, "_client", None)
        if c is not None:
            try:
                c.disconnect()
            except pybullet.error:
                pass
            self._client = None

    def __enter__(self) -> World:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __del__(self):
        self.close()

    @property
    def client(self):
        """The BulletClient (for rendering and tests; the executor API is the methods below)."""
        return self._client

    # ----- state -----------------------------------------------------------------------------
    def _targets(self, posture_id: int) -> np.ndarray:
        t = self.robot.target_angles(posture_id)
        return np.radians([t[j.name] for j in self.robot.joints]) + self._offsets

    def _command(self, targets: np.ndarray) -> None:
        c = self._client
        for j, q in zip(self.joint_index, targets, strict=True):
            c.setJointMotorControl2(
                self.body,
                j,
                pybullet.POSITION_CONTROL,
                targetPosition=float(q),
                force=self._torque,
                maxVelocity=self._speed,
                positionGain=self.config.position_gain,
            )

    def center_of_mass(self) -> np.ndarray:
        """Robot centre of mass (m, plane frame)."""
        c = self._client
        pos = [c.getBasePositionAndOrientation(self.body)[0]]
        pos += [s[0] for s in c.getLinkStates(self.body, self._link_ids)]
        return self.link_masses @ np.asarray(pos) / self.total_mass

    def heading_deg(self) -> float:
        """Yaw of the heading link (deg, counter-clockwise from +x)."""
        return math.degrees(_yaw(self._client.getBasePositionAndOrientation(self.body)[1]))

    def joint_angles_deg(self) -> dict[str, float]:
        """Current angle of every actuated joint (deg)."""
        states = self._client.getJointStates(self.body, self.joint_index)
        return {j.name: math.degrees(s[0]) for j, s in zip(self.robot.joints, states, strict=True)}

    def tilt_deg(self) -> float:
        """Current tilt of the heading link from the plane normal (deg)."""
        return _tilt_deg(self._client.getBasePositionAndOrientation(self.body)[1])

    def _place(self, posture_id: int, yaw: float = 0.0, xy=(0.0, 0.0), orientation=None) -> None:
        c = self._client
        quat = orientation if orientation is not None else c.getQuaternionFromEuler([0, 0, yaw])
        c.resetBasePositionAndOrientation(self.body, [xy[0], xy[1], 0.5], quat)
        c.resetBaseVelocity(self.body, [0, 0, 0], [0, 0, 0])
        targets = self._targets(posture_id)
        for j, q in zip(self.joint_index, targets, strict=True):
            c.resetJointState(self.body, j, float(q), 0.0)
        self._command(targets)
        lowest = min(c.getAABB(self.body, i)[0][2] for i in range(-1, c.getNumJoints(self.body)))
        pos, _ = c.getBasePositionAndOrientation(self.body)
        c.resetBasePositionAndOrientation(self.body, [pos[0], pos[1], pos[2] - lowest + self.config.drop_height], quat)

    # ----- stepping --------------------------------------------------------------------------
    def _run(self, targets: np.ndarray, cap_s: float, observer=None) -> tuple[int, float, int]:
        """Step until at rest near ``targets`` or the cap; return (steps, max tilt, flags).

        ``observer(steps)``, if given, is called at every rest check (read-only use: rendering).
        """
        cfg, body = self.config, self.body
        cid = self._client._client  # raw pybullet calls: this loop is the builder's hot path
        step = functools.partial(pybullet.stepSimulation, physicsClientId=cid)
        get_pose = functools.partial(pybullet.getBasePositionAndOrientation, body, physicsClientId=cid)
        get_vel = functools.partial(pybullet.getBaseVelocity, body, physicsClientId=cid)
        get_joints = functools.partial(pybullet.getJointStates, body, self.joint_index, physicsClientId=cid)
        isfinite = math.isfinite
        tol = math.radians(cfg.joint_tolerance_deg)
        vlin2 = cfg.rest_linear_speed**2
        vang2 = math.radians(cfg.rest_angular_speed) ** 2
        vj = math.radians(cfg.rest_joint_speed)
        cap = max(1, int(round(cap_s / cfg.time_step)))
        min_steps = int(round(cfg.min_duration / cfg.time_step))
        every = cfg.check_every
        flip = cfg.flip_tilt_deg
        targets = [float(q) for q in targets]
        steps = 0
        calm = 0
        max_tilt = _tilt_deg(get_pose()[1])
        flags = 0
        while steps < cap:
            n = min(every, cap - steps)
            for _ in range(n):
                step()
            steps += n
            pos, quat = get_pose()
            lin, ang = get_vel()
            if not isfinite(sum(pos) + sum(quat) + sum(lin) + sum(ang)) or abs(pos[2]) > 10 or abs(lin[2]) > 50:
                flags |= FLAG_BLOWUP
                break
            if observer is not None:
                observer(steps)
            tilt = _tilt_deg(quat)
            if tilt > max_tilt:
                max_tilt = tilt
            if tilt > flip:
                flags |= FLAG_FLIPPED
                break
            if steps < min_steps:
                continue
            at_rest = (
                lin[0] * lin[0] + lin[1] * lin[1] + lin[2] * lin[2] < vlin2
                and ang[0] * ang[0] + ang[1] * ang[1] + ang[2] * ang[2] < vang2
            )
            if at_rest:
                for st, q in zip(get_joints(), targets, strict=True):
                    if abs(st[0] - q) > tol or abs(st[1]) > vj:
                        at_rest = False
                        break
            calm = calm + 1 if at_rest else 0
            if calm >= cfg.rest_checks:
                break
        else:
            flags |= FLAG_TIMEOUT
        self.total_steps += steps
        return steps, max_tilt, flags

    def settle(self, posture_id: int) -> TransitionResult:
        """Place the robot at the origin, heading +x, in ``posture_id``, and let it come to rest."""
        pid = self.robot.check_posture(posture_id)
        self._place(pid)
        steps, tilt, flags = self._run(self._targets(pid), self.config.settle_cap)
        self.posture = pid
        return TransitionResult(pid, pid, 0.0, 0.0, 0.0, tilt, steps, flags)

    def rebase(self) -> TransitionResult:
        """Put the robot back at the origin heading +x, same posture and tilt, and let it settle.

        Long sequences call this so the robot never walks off the plane or turns away from the
        slope direction; the current posture is kept.
        """
        if self.posture is None:
            raise QlabError("rebase needs a settled robot: call settle() first")
        c = self._client
        pos, quat = c.getBasePositionAndOrientation(self.body)
        roll, pitch, _ = c.getEulerFromQuaternion(quat)
        q0 = c.getQuaternionFromEuler([roll, pitch, 0.0])
        c.resetBasePositionAndOrientation(self.body, [0.0, 0.0, pos[2]], q0)
        c.resetBaseVelocity(self.body, [0, 0, 0], [0, 0, 0])
        for j in self.joint_index:
            q = c.getJointState(self.body, j)[0]
            c.resetJointState(self.body, j, q, 0.0)
        steps, tilt, flags = self._run(self._targets(self.posture), self.config.settle_cap)
        return TransitionResult(self.posture, self.posture, 0.0, 0.0, 0.0, tilt, steps, flags)

    def execute(self, target: int, *, observer=None) -> TransitionResult:
        """Command posture ``target`` from the current settled posture and measure the transition.

        Args:
            target: posture id to command.
            observer: optional ``observer(steps)`` called every ``check_every`` steps during the
                transition; it must only read the state (replay uses it to record frames).
        """
        if self.posture is None:
            raise QlabError("execute needs a settled robot: call settle() first")
        tid = self.robot.check_posture(target)
        c = self._client
        _, quat0 = c.getBasePositionAndOrientation(self.body)
        yaw0 = _yaw(quat0)
        com0 = self.center_of_mass()
        targets = self._targets(tid)
        self._command(targets)
        steps, tilt, flags = self._run(targets, self.config.transition_cap, observer)
        start = self.posture
        self.posture = tid
        if flags & FAILED_FLAGS:
            nan = math.nan
            return TransitionResult(start, tid, nan, nan, nan, tilt, steps, flags)
        com1 = self.center_of_mass()
        _, quat1 = c.getBasePositionAndOrientation(self.body)
        d = com1 - com0
        cy, sy = math.cos(yaw0), math.sin(yaw0)
        dx = (cy * d[0] + sy * d[1]) * 1000.0
        dy = (-sy * d[0] + cy * d[1]) * 1000.0
        dyaw = _wrap_deg(math.degrees(_yaw(quat1) - yaw0))
        if not all(math.isfinite(v) for v in (dx, dy, dyaw)):
            return TransitionResult(start, tid, math.nan, math.nan, math.nan, tilt, steps, flags | FLAG_BLOWUP)
        return TransitionResult(start, tid, dx, dy, dyaw, tilt, steps, flags)

    def execute_sequence(self, postures, *, rebase_every: int = 0) -> list[TransitionResult]:
        """Settle in ``postures[0]`` and execute the rest in order (rebasing every N if > 0)."""
        postures = [self.robot.check_posture(p) for p in postures]
        if not postures:
            raise QlabError("a sequence needs at least one posture")
        self.settle(postures[0])
        out = []
        for k, p in enumerate(postures[1:], start=1):
            out.append(self.execute(p))
            if rebase_every and k % rebase_every == 0:
                self.rebase()
        return out
