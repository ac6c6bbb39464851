"""A PyBullet world: one DIRECT client, one terrain, one robot, and the transition executor.

This is the only layer that touches PyBullet (with qlab.tasks). The builder asks a world to
settle the robot and execute transitions and gets small :class:`TransitionResult` records back
A world is built once and reused for many transitions.

Measurement (docs/postures.md): from a settled posture, every actuated joint is commanded to
the target posture with position control limited to the servo's stall torque and no-load speed;
the world steps until the joints are within tolerance and the body is at rest (or a time cap)
and reports, in the robot's heading frame at the start of the transition, the travel of the
robot's measured point (``robot.toml`` ``measured_point``: the centre of mass by default; dx
forward, dy left, mm), the heading change (deg, counter-clockwise), the largest body tilt seen
(deg) and the steps used. The heading is the direction of the heading link's forward (+x) axis
on the ground plane with the body's tilt taken out (:func:`_heading`), so a body that tilts
without turning has not turned.

Physics beyond Bullet's defaults (every number in ``robot.toml`` or ``terrains.toml``):

- the servo's dead band: a joint approaching its target stops ``dead_band_deg`` short of it;
- the servo's torque-speed curve: the position motor's force limit falls linearly from the stall
  torque at rest to zero at the no-load speed;
- the servo's finite stiffness (``proportional_band_deg``, K = stall torque / band), the inertia
  of its rotor reflected through the gears (``rotor_inertia_kgm2``, J) and its damping
  (``damping_nms``, D): a joint under a load torque tau yields by a deflection e with
  ``J e'' + D e' + K e = tau``, so it rests ``tau / K`` short of its command
  (:meth:`World._motor_update`);
- a compliant carpet pile: each robot-ground contact point carries a tangential spring-damper
  (``pile_stiffness``, ``pile_damping``) anchored where the contact began, whose force is capped
  by Coulomb friction (``lateral_friction`` times the normal force); beyond the cap the anchor
  slides (a bristle friction model). Bullet's own friction is off on that surface.

Plausibility checks flag physics faults (e.g. nearly massless links) as failed: a body or joint
faster than the servos can drive it, a joint beyond its limits, deep ground penetration.

Example:
    >>> from qlab.robots import load_robot
    >>> with World(load_robot("caterpillar"), "flat") as world:
    ...     world.settle(12)
    ...     rec = world.execute(2)
"""

from __future__ import annotations

import functools
import math
from dataclasses import asdict, dataclass, field, fields

import numpy as np
from qlab.errors import QlabError
from qlab.robots import RobotSpec, load_robot
from qlab.sim.client import _quiet_stdout, bullet_client, new_client, pybullet  # noqa: F401  (one client factory)
from qlab.terrains import Terrain, load_terrain
from qlab.units import wrap_deg

# Result flags (bit mask). FAILED flags mean the record holds no trustworthy numbers.
FLAG_TIMEOUT = 1  # the time cap was reached before the joints and body were at rest
FLAG_BLOWUP = 2  # non-finite or absurd state: the simulation diverged
FLAG_FLIPPED = 4  # body tilt beyond WorldConfig.flip_tilt_deg
FLAG_IMPLAUSIBLE = 8  # a physics fault: speed, joint range or penetration beyond what the robot can do
FAILED_FLAGS = FLAG_BLOWUP | FLAG_FLIPPED | FLAG_IMPLAUSIBLE
FLAG_NAMES = {FLAG_TIMEOUT: "timeout", FLAG_BLOWUP: "blowup", FLAG_FLIPPED: "flipped", FLAG_IMPLAUSIBLE: "implausible"}


@dataclass(frozen=True)
class Pose:
    """What a picture of the robot needs (:meth:`World.pose`).

    Base position (m) and quaternion, joint angles (rad, every joint of the body in index order),
    centre of mass (m), and whether it was taken at rest.
    """

    position: tuple
    orientation: tuple
    joints: tuple
    com: np.ndarray
    at_rest: bool = True


# marker kinds for World.add_marker: geometry, size (m: half extents or radius), colour
_MARKERS = {
    "tick": ("box", [0.003, 0.003, 0.0002], [0.3, 0.24, 0.2, 1]),
    "trail": ("sphere", 0.004, [0.95, 0.85, 0.1, 1]),
    "start": ("sphere", 0.007, [0.1, 0.7, 0.2, 1]),
}


PILE_MODELS = ("point", "patch", "patch-implicit", "patch-explicit", "off")


# Settings whose defaults changed when the converged numerics became the default: a stored table
# must name them (WorldConfig.from_dict); "pile_model" missing means the old default, "point".
CHANGED_DEFAULTS = ("time_step", "check_every", "position_gain")


@dataclass(frozen=True)
class WorldConfig:
    """Every physics and measurement setting of a world (part of a database's provenance)."""

    # The defaults are the converged numerics (docs/numerics.md): halving the step and doubling the
    # iterations moves the median transition by 0.13 repeat sd and no top-ten cycle by more than 2.2 %.
    time_step: float = 1.0 / 960.0  # s, fixed simulation step
    solver_iterations: int = 100  # Bullet's numSolverIterations
    deterministic_overlapping_pairs: bool = True
    gravity: float = 9.81  # m/s^2 magnitude; its direction comes from the terrain's slope
    joint_tolerance_deg: float = 1.0  # deg, joints count as arrived within this of the target
    rest_linear_speed: float = 0.002  # m/s, body at rest below this (centre speed)
    rest_angular_speed: float = 2.0  # deg/s, and below this
    rest_joint_speed: float = 5.0  # deg/s, and every joint slower than this
    rest_checks: int = 3  # consecutive at-rest checks that end a transition
    check_every: int = 12  # steps between rest checks (12.5 ms at 1/960 s)
    min_duration: float = 0.05  # s, a transition always lasts at least this long
    transition_cap: float = 2.0  # s, longest simulated time of one transition
    settle_cap: float = 3.0  # s, longest simulated time of a settle
    flip_tilt_deg: float = 75.0  # deg, a tilt beyond this counts as a flip
    position_gain: float = 1.0 - 0.7**0.5  # Bullet position-motor gain per step (0.3 per 1/480 s step, same per second)
    drop_height: float = 0.001  # m, gap above the ground when the robot is placed
    max_body_speed: float = 1.0  # m/s, a body faster than this is a physics fault (servos move it at ~0.1 m/s)
    joint_speed_margin: float = 4.0  # a joint faster than this times the servo's no-load speed is a fault
    joint_limit_margin_deg: float = 5.0  # deg, a joint this far beyond its URDF limit is a fault
    max_penetration: float = 0.005  # m, a contact deeper than this is a fault
    min_link_mass: float = 1e-4  # kg, a lighter link makes the solver's numbers meaningless: every transition fails
    max_mass_ratio: float = 1e4  # heaviest / lightest link beyond this is flagged the same way
    torque_floor: float = 0.02  # fraction of the stall torque the torque-speed curve never falls below
    # carpet contact model: "off" = Bullet's rigid Coulomb friction (the converged default; the
    # surface's pile parameters are unused); "point" = a bristle per contact point (:class:`_Pile`,
    # the model of databases built before the converged numerics; it does not converge as the step
    # shrinks, see docs/numerics.md); "patch" / "patch-implicit" / "patch-explicit" = one bristle per
    # link contact patch (:class:`_PatchPile`), studied and rejected for the same reason.
    pile_model: str = "off"

    def __post_init__(self):
        if self.pile_model not in PILE_MODELS:
            raise QlabError(f"world config pile_model must be one of {', '.join(PILE_MODELS)}, got {self.pile_model!r}")
        for f in fields(self):
            v = getattr(self, f.name)
            if isinstance(v, bool) or f.name == "pile_model":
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

    @classmethod
    def from_dict(cls, settings: dict) -> WorldConfig:
        """The settings stored by :meth:`to_dict` (in a database, a record, a checkpoint).

        Settings stored before the converged numerics left ``pile_model`` out when it was
        ``"point"``, so a stored table without it is read as ``"point"``. The settings whose
        defaults changed with the converged numerics (:data:`CHANGED_DEFAULTS`) must be present, so
        an old table is never silently read with today's defaults.
        """
        missing = [name for name in CHANGED_DEFAULTS if name not in settings]
        if missing:
            raise QlabError(f"world settings lack {', '.join(missing)}")
        return cls(**({"pile_model": "point"} | dict(settings)))


# The carpet contact models a build can choose (``qlab build --contact``): WorldConfig fields over
# the defaults. "rigid" is the converged default; "pile" is the bristle model the databases were
# built with before it, at the settings they used (it moves 0.8-1.1 repeat sd per halving of the
# step and does not settle: docs/numerics.md).
CONTACT_MODELS = {
    "rigid": {},
    "pile": {"pile_model": "point", "time_step": 1.0 / 480.0, "check_every": 6, "position_gain": 0.3},
}


@dataclass(frozen=True, slots=True)
class TransitionResult:
    """What one transition did to the robot, in its heading frame at the start of the transition."""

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


def _heading(quat) -> float:
    """Heading (rad) of a frame: its turn about the plane normal with the tilt taken out.

    The rotation is split into a twist about the plane normal (world z; the plane frame is level)
    and a swing about a horizontal axis; the heading is the twist angle, ``2 atan2(q_z, q_w)``.
    For a level body, or one tilted about its own forward or sideways axis, this is exactly the
    direction of the forward (+x) axis projected on the ground; unlike that projection (which is
    the Euler yaw) it does not move when the body tilts about any other horizontal axis, and it
    turns by exactly 90 degrees when the body frame is relabelled by a 90-degree turn, so a
    symmetric robot measures the same turn from every side.
    """
    x, y, z, w = quat
    return math.atan2(math.sin(2.0 * math.atan2(z, w)), math.cos(2.0 * math.atan2(z, w)))


def _tilt_deg(quat) -> float:
    # angle between the body's z axis and the plane normal (world z)
    x, y, z, w = quat
    zz = 1.0 - 2.0 * (x * x + y * y)
    return math.degrees(math.acos(max(-1.0, min(1.0, zz))))


class _Pile:
    """Tangential spring-damper (bristle) friction at each robot-ground contact point.

    A contact point that appears anchors a bristle where it touches; while it persists the
    bristle pulls it back with ``-k d - c v`` (d: tangential offset from the anchor, v: the
    point's tangential velocity), capped at ``mu * N``; a bristle stretched beyond the cap lets
    its anchor slide along (slip). Forces are applied for the next step (explicit), which the
    Coulomb cap keeps bounded.
    """

    MATCH_RADIUS = 0.004  # m, a contact point within this of last step's point of the same link is the same

    def __init__(self, client, body: int, plane: int, k: float, c: float, mu: float, dt: float):
        self.cid = client._client
        self.body, self.plane = body, plane
        self.k, self.c, self.mu, self.dt = k, c, mu, dt
        self.anchors: dict[int, list[list[float]]] = {}  # link -> [[ax, ay, px, py], ...]
        self.max_depth = 0.0  # m, deepest penetration seen since the last reset

    def reset(self) -> None:
        """Forget every anchor (the robot was moved by hand)."""
        self.anchors = {}

    def apply(self) -> None:
        """Read this step's contacts and apply the pile forces for the next step."""
        pts = pybullet.getContactPoints(self.body, self.plane, physicsClientId=self.cid)
        k, c, mu, dt = self.k, self.c, self.mu, self.dt
        r2 = self.MATCH_RADIUS**2
        old = self.anchors
        new: dict[int, list[list[float]]] = {}
        apply_force = pybullet.applyExternalForce
        for p in pts:
            link = p[3]
            px, py, pz = p[5]
            n = p[9]
            if -p[8] > self.max_depth:
                self.max_depth = -p[8]
            prev = None
            best = r2
            for a in old.get(link, ()):
                d2 = (a[2] - px) ** 2 + (a[3] - py) ** 2
                if d2 < best:
                    best, prev = d2, a
            if prev is None or n <= 0.0:
                new.setdefault(link, []).append([px, py, px, py])
                continue
            ax, ay = prev[0], prev[1]
            vx, vy = (px - prev[2]) / dt, (py - prev[3]) / dt
            dx, dy = px - ax, py - ay
            cap = mu * n
            spring = k * math.hypot(dx, dy)
            if spring > cap:  # slip: the anchor follows so the bristle holds exactly the cap
                f = cap / spring
                dx, dy = dx * f, dy * f
                ax, ay = px - dx, py - dy
            fx, fy = -k * dx - c * vx, -k * dy - c * vy
            mag = math.hypot(fx, fy)
            if mag > cap:
                fx, fy = fx * cap / mag, fy * cap / mag
            apply_force(self.body, link, (fx, fy, 0.0), (px, py, pz), pybullet.WORLD_FRAME, physicsClientId=self.cid)
            new.setdefault(link, []).append([ax, ay, px, py])
        self.anchors = new


class _PatchPile:
    """One tangential bristle per link contact patch (``WorldConfig.pile_model = "patch"``).

    Candidate for a step-independent carpet (docs: "Numbers that do not depend on the step size").
    Per link in contact, instead of per contact point:

    - the normal load is the link's total solver normal force ``N`` (the per-point split of
      coplanar contacts is statically indeterminate and flickers with the solver; the total is not),
      and the force acts at the N-weighted centre of the patch, capped at ``mu N``;
    - the bristle deflection ``d`` is a state integrated from the link's own velocity at that centre
      (``d += h v``), so it moves only when link material moves, not when the load shifts inside
      the patch; beyond ``mu N / k`` it is held at the cap (slip);
    - spring and damper are ``PATCH_POINTS`` times the per-point values (a box flat on the carpet
      has four manifold points, so a link resting flat keeps today's stiffness);
    - the bristle is forgotten only after the link has been unloaded for ``OFF_TIME`` seconds of
      simulated time, so the rate of anchor resets does not scale with 1 / h;
    - damper ``"predict"``: spring and damper by backward Euler for the link's own mass with a
      predicted free velocity ``u = v_n + (v_n - v_(n-1) - h F_(n-1) / m)`` (the other forces' share
      of the last velocity change carried forward, so a steady slide balances at ``c v = F_other``);
      ``"implicit"``: the same with ``u = v_n``; ``"explicit"``: ``-k d - c v``.
    """

    PATCH_POINTS = 4.0
    OFF_TIME = 0.008  # s

    def __init__(self, client, body, plane, k, c, mu, dt, *, masses, damper="predict"):
        self.cid = client._client
        self.body, self.plane = body, plane
        self.k, self.c = k * self.PATCH_POINTS, c * self.PATCH_POINTS
        self.mu, self.dt = mu, dt
        self.masses = [float(m) for m in masses]  # index link + 1
        self.implicit = damper != "explicit"
        self.predict = damper == "predict"
        self.state: dict[int, list[float]] = {}  # link -> [dx, dy, off_s, vx, vy, fx, fy, fresh]
        self.max_depth = 0.0

    def reset(self) -> None:
        """Forget every bristle (the robot was moved by hand)."""
        self.state = {}

    def apply(self) -> None:
        """Read this step's contacts and apply one bristle force per loaded link for the next step."""
        cid, body = self.cid, self.body
        pts = pybullet.getContactPoints(body, self.plane, physicsClientId=cid)
        k, c, mu, h = self.k, self.c, self.mu, self.dt
        patches: dict[int, list[float]] = {}
        for p in pts:
            if -p[8] > self.max_depth:
                self.max_depth = -p[8]
            n = p[9]
            if n <= 0.0:
                continue
            x, y, z = p[5]
            acc = patches.get(p[3])
            if acc is None:
                patches[p[3]] = [n, n * x, n * y, n * z]
            else:
                acc[0] += n
                acc[1] += n * x
                acc[2] += n * y
                acc[3] += n * z
        state = self.state
        for link in list(state):
            if link not in patches:
                st = state[link]
                st[2] += h
                st[7] = 1.0  # no velocity history across an unloaded step
                if st[2] >= self.OFF_TIME - 1e-12:
                    del state[link]
        if not patches:
            return
        links = [i for i in patches if i >= 0]
        ls = pybullet.getLinkStates(body, links, computeLinkVelocity=1, physicsClientId=cid) if links else ()
        kin = {i: (s[0], s[6], s[7]) for i, s in zip(links, ls, strict=True)}
        if -1 in patches:
            pos = pybullet.getBasePositionAndOrientation(body, physicsClientId=cid)[0]
            lin, ang = pybullet.getBaseVelocity(body, physicsClientId=cid)
            kin[-1] = (pos, lin, ang)
        apply_force = pybullet.applyExternalForce
        for link, (n, sx, sy, sz) in patches.items():
            px, py, pz = sx / n, sy / n, sz / n
            com, lin, ang = kin[link]
            rx, ry, rz = px - com[0], py - com[1], pz - com[2]
            vx = lin[0] + ang[1] * rz - ang[2] * ry
            vy = lin[1] + ang[2] * rx - ang[0] * rz
            st = state.get(link)
            if st is None:
                st = state[link] = [0.0, 0.0, 0.0, vx, vy, 0.0, 0.0, 1.0]
            dx, dy = st[0] + h * vx, st[1] + h * vy
            cap = mu * n
            spring = k * math.hypot(dx, dy)
            if spring > cap:  # slip: the bristle holds exactly the cap
                f = cap / spring
                dx, dy = dx * f, dy * f
            if self.implicit:
                m = self.masses[link + 1]
                if st[7] or not self.predict:
                    ux, uy = vx, vy
                else:
                    ux = 2.0 * vx - st[3] - h * st[5] / m
                    uy = 2.0 * vy - st[4] - h * st[6] / m
                ch = c + k * h
                den = 1.0 + h * ch / m
                fx, fy = -(k * dx + ch * ux) / den, -(k * dy + ch * uy) / den
            else:
                fx, fy = -k * dx - c * vx, -k * dy - c * vy
            mag = math.hypot(fx, fy)
            if mag > cap:
                fx, fy = fx * cap / mag, fy * cap / mag
            apply_force(body, link, (fx, fy, 0.0), (px, py, pz), pybullet.WORLD_FRAME, physicsClientId=cid)
            st[:] = [dx, dy, 0.0, vx, vy, fx, fy, 0.0]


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
        self._client = new_client()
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
        self._marker_shapes: dict[str, int] = {}  # visual shapes of World.add_marker, by kind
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
        flags = pybullet.URDF_USE_INERTIA_FROM_FILE
        try:
            self.body = c.loadURDF(str(self.robot.urdf_path), [0, 0, 0.1], flags=flags)
        except pybullet.error as exc:
            raise QlabError(f"PyBullet cannot load {self.robot.urdf_path.name}: {exc}") from None
        names = {}
        self.link_index = {c.getBodyInfo(self.body)[0].decode(): -1}
        for j in range(c.getNumJoints(self.body)):
            info = c.getJointInfo(self.body, j)
            names[info[1].decode()] = j
            self.link_index[info[12].decode()] = j
            # joints are driven only by the position motors below: no default velocity motors
            c.setJointMotorControl2(self.body, j, pybullet.VELOCITY_CONTROL, force=0)
        missing = [j.name for j in self.robot.joints if j.name not in names]
        if missing:
            raise QlabError(f"{self.robot.name}: joints {missing} not in the URDF; URDF joints: {sorted(names)}")
        for what, link in (("heading_link", self.robot.heading_link), ("measured_point", self.robot.measured_point)):
            if link != "com" and link not in self.link_index:
                raise QlabError(f"{self.robot.name}: {what} {link!r} is not a link PyBullet loaded")
        self._heading_link = self.link_index[self.robot.heading_link]
        self._point_link = None if self.robot.measured_point == "com" else self.link_index[self.robot.measured_point]
        self.joint_index = [names[j.name] for j in self.robot.joints]
        self._limits = [
            (
                math.radians(j.lower_deg - cfg.joint_limit_margin_deg),
                math.radians(j.upper_deg + cfg.joint_limit_margin_deg),
            )
            for j in self.robot.joints
        ]
        self._offsets = np.radians([self.perturbation.joint_offsets_deg.get(j.name, 0.0) for j in self.robot.joints])
        self.link_masses = np.array([c.getDynamicsInfo(self.body, i)[0] for i in range(-1, c.getNumJoints(self.body))])
        self.total_mass = float(self.link_masses.sum())
        self.fault = self._mass_fault()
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
        servo = self.robot.servo
        self._torque = servo.stall_torque_nm
        self._speed = math.radians(servo.no_load_speed_dps)
        self._dead_band = math.radians(servo.dead_band_deg)
        self._torque_speed = servo.torque_speed == "linear"
        band = math.radians(servo.proportional_band_deg)
        self._compliance = band / servo.stall_torque_nm if band > 0 else 0.0  # rad per N*m, 1 / K
        self._servo_damping = servo.damping_nms
        self._motor_targets = [0.0] * len(self.joint_index)
        self._deflection = [0.0] * len(self.joint_index)  # rad, how far each joint rests short of its command
        self._deflection_rate = [0.0] * len(self.joint_index)  # rad/s
        self._rotor_inertia = servo.rotor_inertia_kgm2
        self._pile = None
        self._apply_surface()

    def _mass_fault(self) -> str:
        """Why this robot's masses make every transition implausible ("" when they do not)."""
        cfg = self.config
        lightest = int(np.argmin(self.link_masses))
        m_min, m_max = float(self.link_masses[lightest]), float(self.link_masses.max())
        name = next(n for n, i in self.link_index.items() if i == lightest - 1)
        if m_min < cfg.min_link_mass:
            return f"link {name!r} weighs {m_min:.3g} kg (< {cfg.min_link_mass:g} kg)"
        if m_max / m_min > cfg.max_mass_ratio:
            return f"link masses span {m_max / m_min:.3g}x (> {cfg.max_mass_ratio:g}x; lightest {name!r})"
        return ""

    def _apply_surface(self) -> None:
        s = self.terrain.surface
        mu = s.lateral_friction * self.perturbation.friction_scale
        kw = {}
        if s.contact_stiffness > 0:
            kw = {"contactStiffness": s.contact_stiffness, "contactDamping": s.contact_damping}
        model = self.config.pile_model
        if s.pile_stiffness > 0 and model != "off":
            # the pile carries the tangential force; Bullet's own (rigid) friction is off
            args = (self._client, self.body, self.plane, s.pile_stiffness, s.pile_damping, mu, self.config.time_step)
            if model == "point":
                self._pile = _Pile(*args)
            else:
                damper = {"patch": "predict", "patch-implicit": "implicit", "patch-explicit": "explicit"}[model]
                self._pile = _PatchPile(*args, masses=self.link_masses, damper=damper)
        self._client.changeDynamics(
            self.plane,
            -1,
            lateralFriction=0.0 if self._pile is not None else mu,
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
        """The BulletClient (for tests and the tasks; everything else goes through the methods below)."""
        return self._client

    # ----- poses and pictures ------------------------------------------------------------------
    def pose(self, at_rest: bool = True) -> Pose:
        """The robot's whole state for a picture: base pose, every joint angle, centre of mass."""
        c = self._client
        pos, quat = c.getBasePositionAndOrientation(self.body)
        joints = tuple(s[0] for s in c.getJointStates(self.body, list(range(c.getNumJoints(self.body)))))
        return Pose(tuple(pos), tuple(quat), joints, self.center_of_mass().copy(), at_rest)

    def set_pose(self, pose: Pose) -> None:
        """Put the robot into ``pose`` at rest, without a physics step (for rendering only)."""
        c = self._client
        c.resetBasePositionAndOrientation(self.body, pose.position, pose.orientation)
        for j, q in enumerate(pose.joints):
            c.resetJointState(self.body, j, q, 0.0)

    def add_marker(self, kind: str, position) -> None:
        """A fixed visual marker (no collision): ``"tick"`` (ground mark), ``"trail"`` or ``"start"`` (spheres)."""
        if kind not in _MARKERS:
            raise QlabError(f"unknown marker {kind!r}; one of {', '.join(_MARKERS)}")
        shapes = self._marker_shapes
        if kind not in shapes:
            geom, size, rgba = _MARKERS[kind]
            key = "halfExtents" if geom == "box" else "radius"
            shapes[kind] = self._client.createVisualShape(
                pybullet.GEOM_BOX if geom == "box" else pybullet.GEOM_SPHERE, rgbaColor=rgba, **{key: size}
            )
        where = [float(v) for v in position]
        self._client.createMultiBody(baseMass=0, baseVisualShapeIndex=shapes[kind], basePosition=where)

    def reach_mm(self, joints: list[str]) -> np.ndarray:
        """For each named joint, the largest distance (mm) from its axis to any link's bounding-box corner.

        Over every posture of the robot, with the joints set directly (no physics step); the
        world is left in the last posture, so settle it again before executing transitions.
        """
        c, body = self._client, self.body
        names = [j.name for j in self.robot.joints]
        idx = {n: self.joint_index[names.index(n)] for n in names}
        n_links = c.getNumJoints(body)
        reach = np.zeros(len(joints))
        for pid in range(self.robot.n_postures):
            target = self.robot.target_angles(pid)
            for n in names:
                c.resetJointState(body, idx[n], math.radians(target[n]), 0.0)
            corners = []
            for link in range(-1, n_links):
                lo, hi = (np.asarray(v) for v in c.getAABB(body, link))
                box = (lo, hi)
                corners += [[box[a][0], box[b][1], box[d][2]] for a in (0, 1) for b in (0, 1) for d in (0, 1)]
            pts = np.asarray(corners)
            for k, n in enumerate(joints):
                axis = np.asarray(c.getLinkState(body, idx[n])[4])  # the joint's frame = its child link's frame
                reach[k] = max(reach[k], float(np.linalg.norm(pts - axis, axis=1).max()))
        return reach * 1000.0

    def render(self, width: int, height: int, *, eye, target, up, fov_deg: float = 40.0) -> np.ndarray:
        """An RGB picture (height, width, 3, uint8) from a camera at ``eye`` looking at ``target`` (m).

        Bullet's software (tiny) renderer with shadows, so it runs without a screen or GPU.
        """
        c = self._client
        view = c.computeViewMatrix(
            cameraEyePosition=[float(v) for v in eye],
            cameraTargetPosition=[float(v) for v in target],
            cameraUpVector=[float(v) for v in up],
        )
        proj = c.computeProjectionMatrixFOV(fov=fov_deg, aspect=width / height, nearVal=0.01, farVal=20.0)
        img = c.getCameraImage(
            width,
            height,
            viewMatrix=view,
            projectionMatrix=proj,
            renderer=pybullet.ER_TINY_RENDERER,
            shadow=1,
            lightDirection=[0.4, -0.6, 1.0],
        )
        rgba = np.reshape(np.asarray(img[2], dtype=np.uint8), (height, width, 4))
        return rgba[:, :, :3].copy()

    # ----- state -----------------------------------------------------------------------------
    def _targets(self, posture_id: int) -> np.ndarray:
        t = self.robot.target_angles(posture_id)
        return np.radians([t[j.name] for j in self.robot.joints]) + self._offsets

    def _servo_targets(self, targets: np.ndarray) -> np.ndarray:
        """Where the servos stop: ``dead_band`` short of each target on the side they approach from.

        The side is judged from where the servo's output would be without load (the joint angle
        plus its elastic deflection), so re-commanding the posture a loaded servo holds moves nothing.
        """
        if self._dead_band <= 0:
            return np.asarray(targets, dtype=float)
        q = np.array([s[0] for s in self._client.getJointStates(self.body, self.joint_index)])
        q = q + np.asarray(self._deflection)
        err = np.asarray(targets) - q
        stop = np.where(np.abs(err) > self._dead_band, np.asarray(targets) - np.sign(err) * self._dead_band, q)
        return stop

    def _command(self, targets, forces=None) -> None:
        """Command the servos to ``targets`` (one call per joint: the maximum velocity is set here)."""
        c = self._client
        self._motor_targets = [float(q) for q in targets]
        for k, (j, q) in enumerate(zip(self.joint_index, self._motor_targets, strict=True)):
            c.setJointMotorControl2(
                self.body,
                j,
                pybullet.POSITION_CONTROL,
                targetPosition=q - self._deflection[k],
                force=self._torque if forces is None else forces[k],
                maxVelocity=self._speed,
                positionGain=self.config.position_gain,
            )

    def _set_motors(self, positions, forces) -> None:
        """Every servo's position motor in one call per simulation step (not one per joint).

        ``setJointMotorControlMultiDofArray`` passes no maximum velocity in PyBullet 3.2.7; Bullet
        keeps the one :meth:`_command` set at the start of the transition, so the result is bit
        for bit that of one ``setJointMotorControl2`` per joint (a test holds them equal).
        """
        n = len(self.joint_index)
        pybullet.setJointMotorControlMultiDofArray(
            self.body,
            self.joint_index,
            pybullet.POSITION_CONTROL,
            targetPositions=[[q] for q in positions],
            forces=[[f] for f in forces],
            positionGains=[self.config.position_gain] * n,
            physicsClientId=self._client._client,
        )

    def center_of_mass(self) -> np.ndarray:
        """Robot centre of mass (m, plane frame)."""
        c = self._client
        pos = [c.getBasePositionAndOrientation(self.body)[0]]
        pos += [s[0] for s in c.getLinkStates(self.body, self._link_ids)]
        return self.link_masses @ np.asarray(pos) / self.total_mass

    def measured_point(self) -> np.ndarray:
        """The point whose travel is measured (m, plane frame): ``robot.toml`` ``measured_point``."""
        if self._point_link is None:
            return self.center_of_mass()
        return np.asarray(self._link_pose(self._point_link)[0])

    def _link_pose(self, link: int):
        if link < 0:
            return self._client.getBasePositionAndOrientation(self.body)
        st = self._client.getLinkState(self.body, link)
        return st[0], st[1]

    def heading_deg(self) -> float:
        """Heading (deg, counter-clockwise from +x) of the heading link, tilt taken out (:func:`_heading`)."""
        return math.degrees(_heading(self._link_pose(self._heading_link)[1]))

    def joint_angles_deg(self) -> dict[str, float]:
        """Current angle of every actuated joint (deg)."""
        states = self._client.getJointStates(self.body, self.joint_index)
        return {j.name: math.degrees(s[0]) for j, s in zip(self.robot.joints, states, strict=True)}

    def tilt_deg(self) -> float:
        """Current tilt of the heading link from the plane normal (deg)."""
        return _tilt_deg(self._link_pose(self._heading_link)[1])

    def _place(self, posture_id: int, yaw: float = 0.0, xy=(0.0, 0.0), orientation=None) -> None:
        c = self._client
        quat = orientation if orientation is not None else c.getQuaternionFromEuler([0, 0, yaw])
        c.resetBasePositionAndOrientation(self.body, [xy[0], xy[1], 0.5], quat)
        c.resetBaseVelocity(self.body, [0, 0, 0], [0, 0, 0])
        targets = self._targets(posture_id)
        for j, q in zip(self.joint_index, targets, strict=True):
            c.resetJointState(self.body, j, float(q), 0.0)
        self._deflection[:] = [0.0] * len(self._deflection)
        self._deflection_rate[:] = [0.0] * len(self._deflection)
        self._command(targets)
        lowest = min(c.getAABB(self.body, i)[0][2] for i in range(-1, c.getNumJoints(self.body)))
        pos, _ = c.getBasePositionAndOrientation(self.body)
        c.resetBasePositionAndOrientation(self.body, [pos[0], pos[1], pos[2] - lowest + self.config.drop_height], quat)
        if self._pile is not None:
            self._pile.reset()

    # ----- stepping --------------------------------------------------------------------------
    def _run(self, targets, cap_s: float, observer=None) -> tuple[int, float, int]:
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
        vmax2 = cfg.max_body_speed**2
        vjmax = cfg.joint_speed_margin * self._speed
        limits = self._limits
        cap = max(1, int(round(cap_s / cfg.time_step)))
        min_steps = int(round(cfg.min_duration / cfg.time_step))
        every = cfg.check_every
        flip = cfg.flip_tilt_deg
        targets = [float(q) for q in targets]
        pile = self._pile.apply if self._pile is not None else None
        if self._pile is not None:
            self._pile.max_depth = 0.0
        motor = self._motor_update if self._torque_speed or self._compliance else None
        deflection = self._deflection  # updated in place by the compliant servo
        steps = 0
        calm = 0
        max_tilt = _tilt_deg(get_pose()[1])
        flags = 0
        while steps < cap:
            n = min(every, cap - steps)
            if pile is None and motor is None:
                for _ in range(n):
                    step()
            else:
                for _ in range(n):
                    if motor is not None:
                        motor()
                    step()
                    if pile is not None:
                        pile()
            steps += n
            pos, quat = get_pose()
            lin, ang = get_vel()
            if not isfinite(sum(pos) + sum(quat) + sum(lin) + sum(ang)) or abs(pos[2]) > 10 or abs(lin[2]) > 50:
                flags |= FLAG_BLOWUP
                break
            joints = get_joints()
            if lin[0] * lin[0] + lin[1] * lin[1] + lin[2] * lin[2] > vmax2 or any(
                abs(st[1]) > vjmax or not lo <= st[0] <= hi for st, (lo, hi) in zip(joints, limits, strict=True)
            ):
                flags |= FLAG_IMPLAUSIBLE
                break
            if self._pile is not None and self._pile.max_depth > cfg.max_penetration:
                flags |= FLAG_IMPLAUSIBLE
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
                for st, q, d in zip(joints, targets, deflection, strict=True):
                    if abs(st[0] - q + d) > tol or abs(st[1]) > vj:
                        at_rest = False
                        break
            calm = calm + 1 if at_rest else 0
            if calm >= cfg.rest_checks:
                break
        else:
            flags |= FLAG_TIMEOUT
        if self.fault:
            flags |= FLAG_IMPLAUSIBLE
        if not flags & FAILED_FLAGS and self._pile is None:
            pts = self._client.getContactPoints(self.body, self.plane)
            if pts and -min(p[8] for p in pts) > cfg.max_penetration:
                flags |= FLAG_IMPLAUSIBLE
        self.total_steps += steps
        return steps, max_tilt, flags

    def step(self, n: int = 1) -> None:
        """Advance the simulation ``n`` steps with the servo and carpet models applied.

        Anything that steps a world outside a transition (tests, renderers) must use this, not the
        raw client: the pile forces and the torque-speed curve are applied step by step here.
        """
        for _ in range(int(n)):
            if self._torque_speed or self._compliance:
                self._motor_update()
            self._client.stepSimulation()
            if self._pile is not None:
                self._pile.apply()
        self.total_steps += int(n)

    def _motor_update(self) -> None:
        """The servo for the next step: its torque-speed curve and its finite stiffness.

        Torque-speed: each motor's force limit from its joint speed. Stiffness: a servo whose
        controller gives its stall torque at a position error of one proportional band has stiffness
        ``K = stall / band``; its rotor, reflected through the gears, adds inertia J, and its
        damping D resists changes of the deflection. The deflection e (how far the joint is held
        short of its command) follows ``J e'' + D e' + K e = tau`` under the torque tau the motor
        applied on the last step, integrated semi-implicitly; Bullet's stiff position motor is
        driven to the command minus e. At rest e = tau / K. (A spring of this stiffness acting on
        links of a few grams directly would need a far shorter step; with J of 3e-4 kg m^2 or
        less the set point and Bullet's motor sustain an oscillation at 1/480 s.)
        """
        cid = self._client._client
        states = pybullet.getJointStates(self.body, self.joint_index, physicsClientId=cid)
        floor = self.config.torque_floor
        comp, damp = self._compliance, self._servo_damping
        h = self.config.time_step
        stiff, h_over_j = (1.0 / comp if comp else 0.0), h / self._rotor_inertia
        defl, rate = self._deflection, self._deflection_rate
        positions, forces = [], []
        for k, (q, st) in enumerate(zip(self._motor_targets, states, strict=True)):
            # a DC motor driving towards its target at speed w has tau_s (1 - w / w0) left; one that
            # is back-driven (moving away from the target) brakes with up to the stall torque
            if self._torque_speed:
                w = st[1] if q >= st[0] else -st[1]
                frac = 1.0 - w / self._speed if w > 0 else 1.0
                force = self._torque * (frac if frac > floor else floor)
            else:
                force = self._torque
            if comp:
                rate[k] += h_over_j * (st[3] - damp * rate[k] - stiff * defl[k])
                defl[k] += h * rate[k]
            positions.append(q - defl[k])
            forces.append(force)
        self._set_motors(positions, forces)

    def settle(self, posture_id: int) -> TransitionResult:
        """Place the robot at the origin, heading +x, in ``posture_id``, and let it come to rest."""
        pid = self.robot.check_posture(posture_id)
        self._place(pid)
        targets = self._targets(pid)
        steps, tilt, flags = self._run(targets, self.config.settle_cap)
        self.posture = pid
        return TransitionResult(pid, pid, 0.0, 0.0, 0.0, tilt, steps, flags)

    def rebase(self) -> TransitionResult:
        """Put the robot back at the origin heading +x, same posture and tilt, and let it settle.

        Long sequences call this so the robot never walks off the plane or turns away from the
        slope direction; the current posture and joint angles are kept. The body is turned about
        the plane normal by minus its heading, so its tilt is unchanged.
        """
        if self.posture is None:
            raise QlabError("rebase needs a settled robot: call settle() first")
        c = self._client
        pos, quat = c.getBasePositionAndOrientation(self.body)
        turn = c.getQuaternionFromEuler([0.0, 0.0, -math.radians(self.heading_deg())])
        _, q0 = c.multiplyTransforms([0, 0, 0], turn, [0, 0, 0], quat)
        c.resetBasePositionAndOrientation(self.body, [0.0, 0.0, pos[2]], q0)
        c.resetBaseVelocity(self.body, [0, 0, 0], [0, 0, 0])
        for j in self.joint_index:
            q = c.getJointState(self.body, j)[0]
            c.resetJointState(self.body, j, q, 0.0)
        if self._pile is not None:
            self._pile.reset()
        steps, tilt, flags = self._run(self._motor_targets, self.config.settle_cap)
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
        heading0 = math.radians(self.heading_deg())
        p0 = self.measured_point()
        targets = self._servo_targets(self._targets(tid))
        self._command(targets)
        steps, tilt, flags = self._run(targets, self.config.transition_cap, observer)
        start = self.posture
        self.posture = tid
        if flags & FAILED_FLAGS:
            nan = math.nan
            return TransitionResult(start, tid, nan, nan, nan, tilt, steps, flags)
        d = self.measured_point() - p0
        cy, sy = math.cos(heading0), math.sin(heading0)
        dx = float(cy * d[0] + sy * d[1]) * 1000.0
        dy = float(-sy * d[0] + cy * d[1]) * 1000.0
        dyaw = wrap_deg(self.heading_deg() - math.degrees(heading0))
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
