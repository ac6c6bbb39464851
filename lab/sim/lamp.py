"""The lamp robot's scene in PyBullet: the lamp on a desk, a walking person, a desk object, the light.

The lamp of [Lamp robot] (``urdf/lamp/``) stands on a desk and faces +x. A person (a box body
with a head, 1.69 m tall) walks along the x axis towards the lamp; a desk object (a 8 x 8 x 10
cm box) can be set down on the desk in front of it. The lamp senses with an SRF04-like
ultrasonic range finder on its shade, modelled by ray casts over the beam cone with the
sensor's noise (:meth:`LampScene.sensor_cm`), and turns its light on and off (the bulb's colour
in renders, :attr:`LampScene.light`).

Geometry (m, world frame): desk top at z = 0.75, front edge at x = 0.35; the lamp's base centre
at the origin of the desk top; the person's centre at (d, 0) where d is the distance from the
lamp in cm / 100; the object on the desk top. The lamp's links do not collide with anything
(the paper's 0-180 degree servo ranges are kept whole, as its state table is); they only carry
gravity, so the servos work against the arm's weight as the real ones do.

Time: one control **tick** is ``tick_s`` (0.25 s) of simulation at 240 Hz; a servo command moves
a joint's target by one state bin (18 degrees) and the servo, limited to its stall torque and
no-load speed, has the tick to get there.

Everything here is the scene: what the lamp should do lives in :mod:`qlab.tasks.lamp`.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from qlab.errors import QlabError
from qlab.sim.client import new_client, pybullet

__all__ = [
    "DESK_TOP_Z",
    "DESK_FRONT_X",
    "LampDescription",
    "LampSceneConfig",
    "LampScene",
    "default_lamp_dir",
    "load_lamp_description",
    "sensor_ray_directions",
]

DESK_TOP_Z = 0.75  # m, height of the desk top (a common office desk: 72-76 cm)
DESK_FRONT_X = 0.35  # m, the desk's front edge in front of the lamp
DESK_SIZE = (0.80, 1.20, 0.03)  # m, top x (depth) y (width) z (thickness)
DESK_CENTER_X = DESK_FRONT_X - DESK_SIZE[0] / 2  # the lamp sits 35 cm from the front edge
PERSON_BODY = (0.24, 0.40, 1.45)  # m, torso and legs: depth, width, height
PERSON_HEAD_R = 0.11  # m, head sphere (top of the head at 1.69 m)
OBJECT_SIZE = (0.08, 0.08, 0.10)  # m, a mug or a small box
CAMERA_EYE = (0.35, -1.6, 1.2)  # m, side view of the lamp, the desk's front and the person at the desk
CAMERA_TARGET = (0.35, 0.0, 1.05)
CAMERA_FOV_DEG = 55.0
PARKED = (-20.0, 0.0, -5.0)  # m, where absent bodies are kept (far below the floor, out of every beam)

_LIGHT_ON_RGBA = (1.0, 0.95, 0.45, 1.0)
_LIGHT_OFF_RGBA = (0.45, 0.45, 0.4, 1.0)

_SCHEMA = {
    "": {"name": str, "task": str, "summary": str, "urdf": str, "servo": dict, "sensor": dict, "light": dict},
    "servo": {
        "stall_torque_nm": float,
        "no_load_speed_dps": float,
        "position_gain": float,
        "shoulder_joint": str,
        "head_joint": str,
    },
    "sensor": {
        "link": str,
        "min_cm": float,
        "max_cm": float,
        "cone_half_angle_deg": float,
        "noise_sd_cm": float,
        "resolution_cm": float,
        "rings": int,
        "rays_per_ring": int,
    },
    "light": {"link": str},
}


def default_lamp_dir() -> Path:
    """The folder of the shipped lamp: the robots' catalogue's robot of task "lamp"."""
    from qlab.robots import resolve_description

    return resolve_description(None, "lamp").parent


@dataclass(frozen=True)
class LampDescription:
    """The lamp robot as data: the URDF and how qlab drives it (its ``robot.toml``, ``task = "lamp"``).

    Attributes:
        urdf_path: the lamp's URDF.
        stall_torque_nm: servo stall torque (N m), the motor force limit.
        no_load_speed_dps: servo no-load speed (deg / s), the motor velocity limit.
        position_gain: PyBullet position-control gain.
        shoulder_joint: URDF name of the shoulder servo joint.
        head_joint: URDF name of the head servo joint.
        sensor_link: link whose origin and +x axis are the ultrasonic sensor's face and beam axis.
        min_cm: nearest measurable distance (cm); nearer echoes read as this.
        max_cm: farthest echo (cm); nothing beyond it is seen.
        cone_half_angle_deg: half-angle of the beam cone (deg).
        noise_sd_cm: standard deviation of the reading's noise (cm).
        resolution_cm: readings are rounded to this (cm).
        rings: rings of rays around the beam axis.
        rays_per_ring: rays per ring.
        light_link: the link that shows the light.
    """

    urdf_path: Path
    stall_torque_nm: float
    no_load_speed_dps: float
    position_gain: float
    shoulder_joint: str
    head_joint: str
    sensor_link: str
    min_cm: float
    max_cm: float
    cone_half_angle_deg: float
    noise_sd_cm: float
    resolution_cm: float
    rings: int
    rays_per_ring: int
    light_link: str


LEGACY_FILE = "lamp.toml"  # the description's name before the one robot schema
OPTIONAL = {"task", "summary"}  # the one schema's common keys a lamp may leave out


def _check_table(data: dict, where: str, path: Path) -> None:
    schema = _SCHEMA[where]
    for key, value in data.items():
        if key not in schema:
            raise QlabError(f"{path}: unknown key {(where + '.' if where else '') + key!r}; valid: {', '.join(schema)}")
        want = schema[key]
        ok = isinstance(value, want) and not isinstance(value, bool)
        if want is float:
            ok = isinstance(value, int | float) and not isinstance(value, bool)
        if not ok:
            raise QlabError(f"{path}: {(where + '.' if where else '') + key} must be a {want.__name__}, got {value!r}")
    missing = [k for k in schema if k not in data and not (where == "" and k in OPTIONAL)]
    if missing:
        raise QlabError(f"{path}: missing {', '.join((where + '.' if where else '') + k for k in missing)}")
    for key, value in data.items():
        if isinstance(value, dict):
            _check_table(value, key, path)


def load_lamp_description(path: str | Path | None = None) -> LampDescription:
    """Read and validate a lamp description: a robot name, a folder holding its ``robot.toml`` or the toml.

    The description is the one robot schema (:mod:`qlab.robots`) with ``task = "lamp"``; a folder
    with the older ``lamp.toml`` is still read. The URDF it names is parsed too: it must have the
    two servo joints (revolute, 0-180 deg) and the sensor and light links. Any problem is a
    :class:`QlabError` naming it.
    """
    from qlab.robots import resolve_description

    p = resolve_description(path, "lamp", legacy=LEGACY_FILE)
    try:
        data = tomllib.loads(p.read_text())
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise QlabError(f"{p}: not valid TOML ({exc})") from None
    _check_table(data, "", p)
    s, n = data["servo"], data["sensor"]
    desc = LampDescription(
        urdf_path=(p.parent / data["urdf"]).resolve(),
        stall_torque_nm=float(s["stall_torque_nm"]),
        no_load_speed_dps=float(s["no_load_speed_dps"]),
        position_gain=float(s["position_gain"]),
        shoulder_joint=s["shoulder_joint"],
        head_joint=s["head_joint"],
        sensor_link=n["link"],
        min_cm=float(n["min_cm"]),
        max_cm=float(n["max_cm"]),
        cone_half_angle_deg=float(n["cone_half_angle_deg"]),
        noise_sd_cm=float(n["noise_sd_cm"]),
        resolution_cm=float(n["resolution_cm"]),
        rings=int(n["rings"]),
        rays_per_ring=int(n["rays_per_ring"]),
        light_link=data["light"]["link"],
    )
    positive = ("stall_torque_nm", "no_load_speed_dps", "position_gain", "min_cm", "max_cm", "resolution_cm")
    for name in positive:
        v = getattr(desc, name)
        if not (math.isfinite(v) and v > 0):
            raise QlabError(f"{p}: {name} must be a positive number, got {v!r}")
    if not desc.min_cm < desc.max_cm:
        raise QlabError(f"{p}: sensor min_cm ({desc.min_cm}) must be below max_cm ({desc.max_cm})")
    if not (0 <= desc.cone_half_angle_deg < 90) or not (desc.noise_sd_cm >= 0):
        raise QlabError(f"{p}: cone_half_angle_deg must be in [0, 90) and noise_sd_cm >= 0")
    if desc.rings < 0 or desc.rays_per_ring < 1:
        raise QlabError(f"{p}: rings must be >= 0 and rays_per_ring >= 1")
    _check_urdf(desc)
    return desc


def _check_urdf(desc: LampDescription) -> None:
    """The URDF parses and has the joints and links the description names (XML only, no simulator)."""
    import xml.etree.ElementTree as ET

    path = desc.urdf_path
    if not path.is_file():
        raise QlabError(f"lamp URDF not found: {path}")
    try:
        root = ET.parse(path).getroot()
    except ET.ParseError as exc:
        raise QlabError(f"lamp URDF {path.name} is broken: {exc}") from None
    if root.tag != "robot" or root.find("link") is None:
        raise QlabError(f"lamp URDF {path.name} is broken: no <robot> with links")
    joints = {j.get("name"): j for j in root.findall("joint")}
    links = {ln.get("name") for ln in root.findall("link")}
    for name in (desc.shoulder_joint, desc.head_joint):
        j = joints.get(name)
        if j is None:
            raise QlabError(f"lamp URDF {path.name} has no joint {name!r}; joints: {', '.join(joints) or 'none'}")
        limit = j.find("limit")
        if j.get("type") != "revolute" or limit is None:
            raise QlabError(f"lamp URDF {path.name}: joint {name!r} must be revolute with limits")
        try:
            lo, hi = math.degrees(float(limit.get("lower"))), math.degrees(float(limit.get("upper")))
        except (TypeError, ValueError):
            raise QlabError(f"lamp URDF {path.name}: joint {name!r} has no numeric lower / upper limit") from None
        if abs(lo) > 1e-6 or abs(hi - 180.0) > 1e-6:
            raise QlabError(f"lamp URDF {path.name}: joint {name!r} must span 0-180 deg, spans {lo:g}-{hi:g}")
    for name in (desc.sensor_link, desc.light_link):
        if name not in links:
            raise QlabError(f"lamp URDF {path.name} has no link {name!r}")


@dataclass(frozen=True)
class LampSceneConfig:
    """Simulation settings of the lamp scene.

    Attributes:
        time_step: physics step (s).
        tick_s: one control tick (s): a servo command and the time the servo has to execute it.
        solver_iterations: PyBullet solver iterations.
    """

    time_step: float = 1.0 / 240.0
    tick_s: float = 0.25
    solver_iterations: int = 50

    def __post_init__(self):
        for name in ("time_step", "tick_s"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
                raise QlabError(f"{name} must be a positive number of seconds, got {v!r}")
        if self.tick_s < self.time_step:
            raise QlabError("tick_s must be at least one time_step")
        if not (isinstance(self.solver_iterations, int) and self.solver_iterations >= 1):
            raise QlabError(f"solver_iterations must be an integer >= 1, got {self.solver_iterations!r}")

    @property
    def steps_per_tick(self) -> int:
        """Physics steps in one tick."""
        return max(1, round(self.tick_s / self.time_step))


def sensor_ray_directions(cone_half_angle_deg: float, rings: int, rays_per_ring: int) -> np.ndarray:
    """(R, 3) unit ray directions in the sensor frame (+x the beam axis) covering the cone.

    The axis, then ``rings`` rings at equal fractions of the half-angle, ``rays_per_ring`` each.
    """
    dirs = [(1.0, 0.0, 0.0)]
    for k in range(1, rings + 1):
        t = math.radians(cone_half_angle_deg) * k / rings
        for m in range(rays_per_ring):
            phi = 2 * math.pi * m / rays_per_ring
            dirs.append((math.cos(t), math.sin(t) * math.cos(phi), math.sin(t) * math.sin(phi)))
    return np.asarray(dirs, dtype=np.float64)


class LampScene:
    """The lamp on its desk, a person, a desk object; servo ticks, sonar readings, the light.

    Args:
        description: a :class:`LampDescription` (default: the shipped lamp).
        config: simulation settings.

    The scene owns its PyBullet client; call :meth:`close` (or use it as a context manager).
    """

    def __init__(self, description: LampDescription | None = None, config: LampSceneConfig | None = None):
        self.description = description if description is not None else load_lamp_description()
        self.config = config if config is not None else LampSceneConfig()
        self._c = new_client()
        c = self._c
        c.setGravity(0, 0, -9.81)
        c.setTimeStep(self.config.time_step)
        c.setPhysicsEngineParameter(numSolverIterations=self.config.solver_iterations, deterministicOverlappingPairs=1)
        self._desk = self._box(DESK_SIZE, (DESK_CENTER_X, 0.0, DESK_TOP_Z - DESK_SIZE[2] / 2), (0.55, 0.4, 0.25, 1))
        self._legs = [
            self._box(
                (0.04, 0.04, DESK_TOP_Z - DESK_SIZE[2]),
                (DESK_CENTER_X + sx * 0.36, sy * 0.56, (DESK_TOP_Z - DESK_SIZE[2]) / 2),
                (0.4, 0.3, 0.2, 1),
            )
            for sx in (-1, 1)
            for sy in (-1, 1)
        ]
        self._person = self._person_body()
        self._object = self._box(OBJECT_SIZE, PARKED, (0.2, 0.45, 0.8, 1))
        try:
            with_flags = pybullet.URDF_USE_INERTIA_FROM_FILE
            self._lamp = c.loadURDF(
                str(self.description.urdf_path), basePosition=(0, 0, DESK_TOP_Z), useFixedBase=True, flags=with_flags
            )
        except pybullet.error as exc:
            self.close()
            raise QlabError(f"PyBullet cannot load the lamp URDF {self.description.urdf_path.name}: {exc}") from None
        names = {}
        for j in range(c.getNumJoints(self._lamp)):
            info = c.getJointInfo(self._lamp, j)
            names[info[1].decode()] = j
            names["link:" + info[12].decode()] = j
        self._joints = (names[self.description.shoulder_joint], names[self.description.head_joint])
        self._sensor_link = names["link:" + self.description.sensor_link]
        self._light_link = names["link:" + self.description.light_link]
        for link in range(-1, c.getNumJoints(self._lamp)):
            c.setCollisionFilterGroupMask(self._lamp, link, 0, 0)
        self._rays = sensor_ray_directions(
            self.description.cone_half_angle_deg, self.description.rings, self.description.rays_per_ring
        )
        self._targets = [90.0, 90.0]
        self.light = False
        self.person_cm: float | None = None
        self.object_xy_cm: tuple[float, float] | None = None
        self.set_posture(90.0, 90.0)
        self.set_light(False)

    # ------------------------------------------------------------------ bodies
    def _box(self, size, pos, rgba) -> int:
        c = self._c
        half = [s / 2 for s in size]
        col = c.createCollisionShape(pybullet.GEOM_BOX, halfExtents=half)
        vis = c.createVisualShape(pybullet.GEOM_BOX, halfExtents=half, rgbaColor=rgba)
        return c.createMultiBody(0, col, vis, basePosition=pos)

    def _person_body(self) -> int:
        c = self._c
        half = [s / 2 for s in PERSON_BODY]
        col = c.createCollisionShape(pybullet.GEOM_BOX, halfExtents=half)
        vis = c.createVisualShape(pybullet.GEOM_BOX, halfExtents=half, rgbaColor=(0.3, 0.35, 0.5, 1))
        hcol = c.createCollisionShape(pybullet.GEOM_SPHERE, radius=PERSON_HEAD_R)
        hvis = c.createVisualShape(pybullet.GEOM_SPHERE, radius=PERSON_HEAD_R, rgbaColor=(0.9, 0.75, 0.6, 1))
        return c.createMultiBody(
            0,
            col,
            vis,
            basePosition=PARKED,
            linkMasses=[0],
            linkCollisionShapeIndices=[hcol],
            linkVisualShapeIndices=[hvis],
            linkPositions=[(0, 0, half[2] + PERSON_HEAD_R + 0.02)],
            linkOrientations=[(0, 0, 0, 1)],
            linkInertialFramePositions=[(0, 0, 0)],
            linkInertialFrameOrientations=[(0, 0, 0, 1)],
            linkParentIndices=[0],
            linkJointTypes=[pybullet.JOINT_FIXED],
            linkJointAxis=[(0, 0, 1)],
        )

    def place_person(self, distance_cm: float | None) -> None:
        """Stand the person ``distance_cm`` from the lamp on the +x axis (None: nobody there)."""
        if distance_cm is None:
            self._c.resetBasePositionAndOrientation(self._person, PARKED, (0, 0, 0, 1))
            self.person_cm = None
            return
        d = float(distance_cm)
        if not math.isfinite(d) or d * 0.01 - PERSON_BODY[0] / 2 < DESK_FRONT_X - 1e-9:
            raise QlabError(f"the person must stand in front of the desk (>= 47 cm from the lamp), got {distance_cm!r}")
        self._c.resetBasePositionAndOrientation(self._person, (d * 0.01, 0.0, PERSON_BODY[2] / 2), (0, 0, 0, 1))
        self.person_cm = d

    def place_object(self, xy_cm: tuple[float, float] | None) -> None:
        """Set the desk object down at (x, y) cm from the lamp's base centre (None: take it away)."""
        if xy_cm is None:
            self._c.resetBasePositionAndOrientation(self._object, PARKED, (0, 0, 0, 1))
            self.object_xy_cm = None
            return
        x, y = (float(v) for v in xy_cm)
        if not (DESK_CENTER_X - DESK_SIZE[0] / 2 <= x * 0.01 <= DESK_FRONT_X and abs(y * 0.01) <= DESK_SIZE[1] / 2):
            raise QlabError(f"the object must be on the desk, got ({x:g}, {y:g}) cm")
        if math.hypot(x, y) < 11.0:
            raise QlabError(f"the object would stand on the lamp's base, got ({x:g}, {y:g}) cm")
        self._c.resetBasePositionAndOrientation(
            self._object, (x * 0.01, y * 0.01, DESK_TOP_Z + OBJECT_SIZE[2] / 2), (0, 0, 0, 1)
        )
        self.object_xy_cm = (x, y)

    # ------------------------------------------------------------------ lamp
    def set_posture(self, shoulder_deg: float, head_deg: float) -> None:
        """Put the servos at these angles (deg), at rest, and hold them there."""
        for j, a in zip(self._joints, (shoulder_deg, head_deg), strict=True):
            self._c.resetJointState(self._lamp, j, math.radians(float(a)), 0.0)
        self._targets = [float(shoulder_deg), float(head_deg)]
        self._drive()

    def _drive(self) -> None:
        d = self.description
        for j, a in zip(self._joints, self._targets, strict=True):
            self._c.setJointMotorControl2(
                self._lamp,
                j,
                pybullet.POSITION_CONTROL,
                targetPosition=math.radians(a),
                force=d.stall_torque_nm,
                maxVelocity=math.radians(d.no_load_speed_dps),
                positionGain=d.position_gain,
            )

    def command(self, shoulder_deg: float, head_deg: float) -> None:
        """Set the servo targets (deg, clipped to 0-180); they act during the next :meth:`tick`."""
        self._targets = [min(180.0, max(0.0, float(shoulder_deg))), min(180.0, max(0.0, float(head_deg)))]
        self._drive()

    @property
    def targets(self) -> tuple[float, float]:
        """The servo targets (shoulder, head), deg."""
        return (self._targets[0], self._targets[1])

    def tick(self) -> None:
        """Simulate one control tick."""
        for _ in range(self.config.steps_per_tick):
            self._c.stepSimulation()

    def angles_deg(self) -> tuple[float, float]:
        """The measured servo angles (shoulder, head), deg."""
        return tuple(math.degrees(self._c.getJointState(self._lamp, j)[0]) for j in self._joints)

    def set_light(self, on: bool) -> None:
        """Switch the light on or off (the bulb glows in renders)."""
        self.light = bool(on)
        rgba = _LIGHT_ON_RGBA if self.light else _LIGHT_OFF_RGBA
        self._c.changeVisualShape(self._lamp, self._light_link, rgbaColor=rgba)

    def sensor_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """The sensor's face position (m) and its 3x3 orientation (columns: x = beam axis) in the world."""
        st = self._c.getLinkState(self._lamp, self._sensor_link, computeForwardKinematics=True)
        rot = np.asarray(self._c.getMatrixFromQuaternion(st[5]), dtype=np.float64).reshape(3, 3)
        return np.asarray(st[4], dtype=np.float64), rot

    def beam_elevation_deg(self) -> float:
        """Elevation of the beam axis above the horizontal (deg; -90 straight down)."""
        _, rot = self.sensor_pose()
        ax = rot[:, 0]
        return math.degrees(math.atan2(ax[2], math.hypot(ax[0], ax[1])))

    def echo_m(self) -> float | None:
        """Nearest surface along the beam cone (m), noise-free; None if nothing within range."""
        pos, rot = self.sensor_pose()
        d = self.description
        reach = d.max_cm / 100.0
        dirs = self._rays @ rot.T
        starts = np.repeat(pos[None, :], len(dirs), axis=0)
        ends = starts + dirs * reach
        hits = self._c.rayTestBatch(starts.tolist(), ends.tolist())
        best = None
        for h in hits:
            if h[0] < 0 or h[0] == self._lamp:
                continue
            dist = h[2] * reach
            if best is None or dist < best:
                best = dist
        return best

    def sensor_cm(self, rng: np.random.Generator | None = None) -> float | None:
        """One ultrasonic reading (cm): the first echo in the cone, with the sensor's noise.

        Readings are rounded to the resolution and clamped to [min_cm, max_cm]; with no echo
        within ``max_cm`` the reading is None (the SRF04 times out). ``rng`` draws the noise
        (None: noise-free).
        """
        echo = self.echo_m()
        return self.reading_from_echo(echo, rng)

    def reading_from_echo(self, echo_m: float | None, rng: np.random.Generator | None) -> float | None:
        """The sensor model: a noise-free echo distance (m, or None) to a reading (cm, or None)."""
        d = self.description
        if echo_m is None:
            return None
        cm = echo_m * 100.0
        if rng is not None and d.noise_sd_cm > 0:
            cm += float(rng.normal(0.0, d.noise_sd_cm))
        if cm > d.max_cm:
            return None
        cm = round(cm / d.resolution_cm) * d.resolution_cm
        return float(min(d.max_cm, max(d.min_cm, cm)))

    def person_distance_cm(self) -> float | None:
        """Horizontal distance from the lamp to the person (cm), None if nobody is there."""
        return self.person_cm

    def object_distance_cm(self) -> float | None:
        """Horizontal distance from the lamp's base centre to the desk object (cm), None if none."""
        if self.object_xy_cm is None:
            return None
        return float(math.hypot(*self.object_xy_cm))

    # ------------------------------------------------------------------ render
    def _camera(self, width: int, height: int) -> tuple:
        c = self._c
        view = c.computeViewMatrix(
            cameraEyePosition=CAMERA_EYE, cameraTargetPosition=CAMERA_TARGET, cameraUpVector=(0, 0, 1)
        )
        proj = c.computeProjectionMatrixFOV(fov=CAMERA_FOV_DEG, aspect=width / height, nearVal=0.1, farVal=10.0)
        return view, proj

    def render(self, width: int = 320, height: int = 240) -> np.ndarray:
        """(H, W, 3) uint8 RGB side view of the lamp and the desk (the person walks in from the right)."""
        view, proj = self._camera(width, height)
        img = self._c.getCameraImage(
            width, height, view, proj, renderer=pybullet.ER_TINY_RENDERER, lightDirection=(0.3, -1.0, 1.0)
        )
        rgb = np.reshape(np.asarray(img[2], dtype=np.uint8), (height, width, 4))[:, :, :3]
        return np.ascontiguousarray(rgb)

    def project(self, points, width: int = 320, height: int = 240) -> np.ndarray:
        """(N, 2) pixel coordinates (x right, y down) of world points (m) in :meth:`render`'s image."""
        view, proj = self._camera(width, height)
        v = np.asarray(view, dtype=np.float64).reshape(4, 4).T
        pr = np.asarray(proj, dtype=np.float64).reshape(4, 4).T
        pts = np.atleast_2d(np.asarray(points, dtype=np.float64))
        h = np.c_[pts, np.ones(len(pts))] @ (pr @ v).T
        ndc = h[:, :2] / h[:, 3:4]
        return np.c_[(ndc[:, 0] + 1) / 2 * width, (1 - ndc[:, 1]) / 2 * height]

    def beam_points(self, length_m: float) -> np.ndarray:
        """(3, 3) world points: the sensor, and the ends of the beam cone's upper and lower edge at ``length_m``."""
        pos, rot = self.sensor_pose()
        t = math.radians(self.description.cone_half_angle_deg)
        ax, up = rot[:, 0], rot[:, 2]
        return np.array(
            [
                pos,
                pos + length_m * (math.cos(t) * ax + math.sin(t) * up),
                pos + length_m * (math.cos(t) * ax - math.sin(t) * up),
            ]
        )

    def close(self) -> None:
        """Disconnect the scene's client."""
        if getattr(self, "_c", None) is not None:
            try:
                self._c.disconnect()
            except pybullet.error:
                pass
            self._c = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
