"""Robots as data: a URDF plus a ``robot.toml`` beside it, loaded into a validated spec.

The spec derives everything else from the description file (STYLE.md practice 2): the posture
table (id <-> joint angles, SPEC.md section 3), the held joints, the servo limits and the
symmetry maps. Adding a robot needs a folder with a URDF and a ``robot.toml``; no code.

Example:
    >>> spec = load_robot("caterpillar")
    >>> spec.n_postures, spec.posture_angles(12)
    (25, (0.0, 0.0))
"""

from __future__ import annotations

import hashlib
import math
import tomllib
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from functools import cached_property
from importlib import resources
from pathlib import Path

import numpy as np

from lab.errors import QlabError

DESCRIPTION_FILE = "robot.toml"


def _builtin_root() -> Path:
    return Path(str(resources.files("urdf")))


def builtin_robots() -> list[str]:
    """Names of the robots that ship with qlab (folders of ``urdf/`` with a robot.toml)."""
    root = _builtin_root()
    return sorted(p.parent.name for p in root.glob(f"*/{DESCRIPTION_FILE}"))


@dataclass(frozen=True)
class JointSpec:
    """One actuated joint: enabled joints take posture angles, held joints stay at ``hold_deg``."""

    name: str
    enabled: bool
    hold_deg: float = 0.0  # deg, only for held joints
    lower_deg: float = -180.0  # deg, from the URDF limit
    upper_deg: float = 180.0  # deg


@dataclass(frozen=True)
class Symmetry:
    """A relabelling of joints that maps postures to postures and displacements by a matrix.

    A transition s -> s' that moves the robot by (dx, dy) and turns it by dyaw corresponds to
    ``state_map[s] -> state_map[s']`` moving it by ``displacement @ (dx, dy)`` and turning it by
    ``yaw_sign * dyaw`` (exactly so for a perfectly symmetric robot and terrain).
    """

    name: str
    permutation: tuple[str, ...]  # destination joint k (in posture order) takes this joint's angle
    displacement: tuple[tuple[float, float], tuple[float, float]]
    yaw_sign: float
    state_map: tuple[int, ...] = ()  # filled in by RobotSpec

    @property
    def order(self) -> int:
        """Smallest k >= 1 with map^k = identity."""
        perm = np.asarray(self.state_map)
        cur = perm.copy()
        k = 1
        while not np.array_equal(cur, np.arange(perm.size)):
            cur = perm[cur]
            k += 1
        return k


@dataclass(frozen=True)
class ServoSpec:
    """Servo limits applied by the position controller."""

    stall_torque_nm: float  # N*m, the force limit of the position motor
    no_load_speed_dps: float  # deg/s, the joint velocity cap

    def __post_init__(self):
        for label, v in (
            ("stall_torque_nm", self.stall_torque_nm),
            ("no_load_speed_dps", self.no_load_speed_dps),
        ):
            if not (math.isfinite(v) and v > 0):
                raise QlabError(f"servo.{label} must be a positive number, got {v!r}")


@dataclass(frozen=True)
class RobotSpec:
    """A validated robot: where its URDF is and how qlab drives it."""

    name: str
    urdf_path: Path
    summary: str
    heading_link: str
    joints: tuple[JointSpec, ...]  # every actuated joint qlab commands
    order: tuple[str, ...]  # enabled joints, most significant digit of the posture id first
    grids_deg: tuple[tuple[float, ...], ...]  # positions of each joint in ``order``, index order
    home: int
    servo: ServoSpec
    symmetries: tuple[Symmetry, ...] = field(default=())
    link_names: tuple[str, ...] = field(default=())

    # ----- posture ids (SPEC.md section 3) -------------------------------------------------
    @property
    def n_postures(self) -> int:
        """Number of postures S (product of the grid sizes)."""
        return int(np.prod([len(g) for g in self.grids_deg]))

    @property
    def n_transitions(self) -> int:
        """Number of ordered posture pairs, self-transitions included (S * S)."""
        return self.n_postures**2

    @property
    def radices(self) -> tuple[int, ...]:
        """Grid size of each joint in ``order``."""
        return tuple(len(g) for g in self.grids_deg)

    def posture_indices(self, posture_id: int) -> tuple[int, ...]:
        """Grid index of each enabled joint for ``posture_id`` (mixed radix, first most significant)."""
        self.check_posture(posture_id)
        out = []
        rest = int(posture_id)
        for radix in reversed(self.radices):
            out.append(rest % radix)
            rest //= radix
        return tuple(reversed(out))

    def posture_id(self, indices) -> int:
        """Inverse of :meth:`posture_indices`."""
        if len(indices) != len(self.radices):
            raise QlabError(f"{self.name}: a posture has {len(self.radices)} grid indices, got {len(indices)}")
        pid = 0
        for i, radix in zip(indices, self.radices, strict=True):
            if not 0 <= int(i) < radix:
                raise QlabError(f"{self.name}: grid index {i} outside 0..{radix - 1}")
            pid = pid * radix + int(i)
        return pid

    def posture_angles(self, posture_id: int) -> tuple[float, ...]:
        """Angles (deg) of the enabled joints, in ``order``, for ``posture_id``."""
        return tuple(g[i] for g, i in zip(self.grids_deg, self.posture_indices(posture_id), strict=True))

    def posture_id_from_angles(self, angles_deg) -> int:
        """The id whose enabled-joint angles equal ``angles_deg`` (in ``order``)."""
        idx = []
        for name, grid, a in zip(self.order, self.grids_deg, angles_deg, strict=True):
            hits = [k for k, g in enumerate(grid) if abs(g - float(a)) < 1e-9]
            if not hits:
                raise QlabError(f"{self.name}: {a} deg is not a grid position of joint {name!r}; valid: {list(grid)}")
            idx.append(hits[0])
        return self.posture_id(idx)

    @cached_property
    def posture_table(self) -> np.ndarray:
        """(S, J) float64: angles in degrees of every posture id (the ``postures`` dataset)."""
        return np.array([self.posture_angles(s) for s in range(self.n_postures)], dtype=np.float64)

    def check_posture(self, posture_id) -> int:
        """Return ``posture_id`` as int or raise a QlabError naming the valid range."""
        try:
            pid = int(posture_id)
            ok = pid == posture_id
        except (TypeError, ValueError):
            ok = False
        if not ok or not 0 <= pid < self.n_postures:
            raise QlabError(
                f"{self.name}: posture id {posture_id!r} out of range; valid ids are 0..{self.n_postures - 1}"
            )
        return pid

    def joint(self, name: str) -> JointSpec:
        """The actuated joint called ``name``."""
        for j in self.joints:
            if j.name == name:
                return j
        raise QlabError(f"{self.name}: no actuated joint {name!r}; actuated joints: {[j.name for j in self.joints]}")

    def target_angles(self, posture_id: int) -> dict[str, float]:
        """Commanded angle (deg) of every actuated joint for ``posture_id`` (held joints included)."""
        angles = dict(zip(self.order, self.posture_angles(posture_id), strict=True))
        return {j.name: angles[j.name] if j.enabled else j.hold_deg for j in self.joints}

    def symmetry(self, name: str) -> Symmetry:
        """The symmetry called ``name``."""
        for s in self.symmetries:
            if s.name == name:
                return s
        raise QlabError(f"{self.name}: no symmetry {name!r}; valid: {[s.name for s in self.symmetries]}")

    @cached_property
    def urdf_sha256(self) -> str:
        """sha256 of the URDF file and the description file (a change to either forces a rebuild)."""
        h = hashlib.sha256()
        h.update(self.urdf_path.read_bytes())
        desc = self.urdf_path.parent / DESCRIPTION_FILE
        if desc.exists():
            h.update(desc.read_bytes())
        return h.hexdigest()


# ----- loading -----------------------------------------------------------------------------
def _resolve(name_or_path: str | Path) -> Path:
    """Return the robot.toml for a built-in name, a folder, or a toml path."""
    p = Path(name_or_path)
    if p.suffix == ".toml" and p.is_file():
        return p
    if p.is_dir() and (p / DESCRIPTION_FILE).is_file():
        return p / DESCRIPTION_FILE
    builtin = _builtin_root() / str(name_or_path) / DESCRIPTION_FILE
    if "/" not in str(name_or_path) and builtin.is_file():
        return builtin
    if p.suffix == ".toml" or p.exists() or "/" in str(name_or_path):
        raise QlabError(f"no robot description at {name_or_path!s}: expected a robot.toml file or a folder holding one")
    raise QlabError(
        f"unknown robot {str(name_or_path)!r}; valid: {', '.join(builtin_robots())} (or a path to a robot.toml)"
    )


def _urdf_joints(urdf_path: Path) -> tuple[dict[str, tuple[str, float, float]], list[str]]:
    """Map joint name -> (type, lower, upper) in degrees, and the link names, from a URDF."""
    try:
        root = ET.parse(urdf_path).getroot()
    except (ET.ParseError, OSError) as exc:
        raise QlabError(f"cannot parse URDF {urdf_path.name}: {exc}") from None
    if root.tag != "robot":
        raise QlabError(f"{urdf_path.name} is not a URDF (root element <{root.tag}>, expected <robot>)")
    joints = {}
    for j in root.findall("joint"):
        lim = j.find("limit")
        lo = math.degrees(float(lim.get("lower", "-inf"))) if lim is not None else -math.inf
        hi = math.degrees(float(lim.get("upper", "inf"))) if lim is not None else math.inf
        joints[j.get("name")] = (j.get("type"), lo, hi)
    links = [link.get("name") for link in root.findall("link")]
    return joints, links


def load_robot(name_or_path: str | Path) -> RobotSpec:
    """Load and validate a robot by built-in name (``caterpillar``, ``starfish``) or path.

    Raises:
        QlabError: unknown name, missing or malformed files, joints missing from the URDF,
            grid positions outside the joint limits; the message lists what is valid.
    """
    desc_path = _resolve(name_or_path)
    try:
        with open(desc_path, "rb") as fh:
            d = tomllib.load(fh)
    except (tomllib.TOMLDecodeError, OSError) as exc:
        raise QlabError(f"cannot read {desc_path.name}: {exc}") from None
    where = f"{desc_path.parent.name}/{desc_path.name}"
    try:
        name = str(d["name"])
        urdf_path = desc_path.parent / d["urdf"]
        servo_d = d["servo"]
        joints_d = d["joints"]
        post_d = d["postures"]
    except KeyError as exc:
        raise QlabError(f"{where}: missing key {exc.args[0]!r} (needs name, urdf, servo, joints, postures)") from None
    if not urdf_path.is_file():
        raise QlabError(f"{where}: URDF {d['urdf']!r} not found beside it")
    urdf_joints, links = _urdf_joints(urdf_path)
    movable = {n: v for n, v in urdf_joints.items() if v[0] in ("revolute", "continuous", "prismatic")}

    joints = []
    for jd in joints_d:
        jname = jd.get("name")
        if jname not in movable:
            raise QlabError(
                f"{where}: joint {jname!r} is not a movable joint of {urdf_path.name}; "
                f"movable joints: {sorted(movable)}"
            )
        _, lo, hi = movable[jname]
        joints.append(JointSpec(jname, bool(jd.get("enabled", True)), float(jd.get("hold_deg", 0.0)), lo, hi))
    names = [j.name for j in joints]
    if len(set(names)) != len(names):
        raise QlabError(f"{where}: a joint is listed twice: {names}")

    order = tuple(post_d.get("order", [j.name for j in joints if j.enabled]))
    enabled = [j.name for j in joints if j.enabled]
    if sorted(order) != sorted(enabled):
        raise QlabError(f"{where}: postures.order {list(order)} must list exactly the enabled joints {enabled}")
    grids = []
    per_joint = post_d.get("grids_deg", {})
    for jname in order:
        grid = tuple(float(v) for v in per_joint.get(jname, post_d.get("grid_deg", [])))
        if not grid:
            raise QlabError(
                f"{where}: no grid positions for joint {jname!r} (postures.grid_deg or postures.grids_deg.{jname})"
            )
        if any(not math.isfinite(v) for v in grid) or len(set(grid)) != len(grid):
            raise QlabError(f"{where}: grid of joint {jname!r} must be distinct finite angles, got {list(grid)}")
        js = next(j for j in joints if j.name == jname)
        bad = [v for v in grid if not js.lower_deg - 1e-9 <= v <= js.upper_deg + 1e-9]
        if bad:
            raise QlabError(
                f"{where}: grid positions {bad} of joint {jname!r} are outside its URDF limits "
                f"[{js.lower_deg:.1f}, {js.upper_deg:.1f}] deg"
            )
        grids.append(grid)
    for j in joints:
        if not j.enabled and not j.lower_deg <= j.hold_deg <= j.upper_deg:
            raise QlabError(
                f"{where}: hold_deg {j.hold_deg} of joint {j.name!r} outside [{j.lower_deg:.1f}, {j.upper_deg:.1f}]"
            )
    heading = d.get("heading_link", links[0] if links else "")
    if heading not in links:
        raise QlabError(f"{where}: heading_link {heading!r} is not a link of {urdf_path.name}; links: {links}")

    spec = RobotSpec(
        name=name,
        urdf_path=urdf_path.resolve(),
        summary=str(d.get("summary", "")),
        heading_link=heading,
        joints=tuple(joints),
        order=order,
        grids_deg=tuple(grids),
        home=0,
        servo=ServoSpec(
            float(servo_d.get("stall_torque_nm", math.nan)),
            float(servo_d.get("no_load_speed_dps", math.nan)),
        ),
        link_names=tuple(links),
    )
    home = spec.check_posture(post_d.get("home", 0))
    syms = tuple(_symmetry(spec, sd, where) for sd in d.get("symmetries", []))
    object.__setattr__(spec, "home", home)
    object.__setattr__(spec, "symmetries", syms)
    return spec


def _symmetry(spec: RobotSpec, sd: dict, where: str) -> Symmetry:
    perm = tuple(sd.get("permutation", ()))
    if sorted(perm) != sorted(spec.order):
        raise QlabError(
            f"{where}: symmetry {sd.get('name')!r}: permutation {list(perm)} must reorder {list(spec.order)}"
        )
    src = [spec.order.index(j) for j in perm]
    if any(spec.grids_deg[k] != spec.grids_deg[s] for k, s in enumerate(src)):
        raise QlabError(f"{where}: symmetry {sd.get('name')!r} maps joints with different grids")
    state_map = []
    for s in range(spec.n_postures):
        idx = spec.posture_indices(s)
        state_map.append(spec.posture_id([idx[k] for k in src]))
    m = sd.get("displacement", [[1.0, 0.0], [0.0, 1.0]])
    disp = ((float(m[0][0]), float(m[0][1])), (float(m[1][0]), float(m[1][1])))
    return Symmetry(str(sd.get("name")), perm, disp, float(sd.get("yaw_sign", 1.0)), tuple(state_map))


def load_robot_from_text(toml_text: str, files: dict[str, bytes]) -> RobotSpec:
    """Load a robot from the text of its robot.toml and the files it names, e.g. as a database stores them.

    The files are written to a private folder that lives as long as this process (PyBullet loads
    the URDF from a path), then the robot loads exactly like :func:`load_robot` of that folder,
    so its ``urdf_sha256`` is that of the stored bytes.

    Args:
        toml_text: the robot.toml.
        files: file name -> bytes of every file robot.toml names (the URDF, a calibration
            record); plain file names beside robot.toml.

    Raises:
        QlabError: a file name that is not a plain file name, or what :func:`load_robot` raises.
    """
    import atexit
    import shutil
    import tempfile

    folder = Path(tempfile.mkdtemp(prefix="qlab-robot-"))
    atexit.register(shutil.rmtree, folder, True)
    for fname, data in files.items():
        if fname in (DESCRIPTION_FILE, ".", "..") or Path(fname).name != fname or not fname:
            raise QlabError(f"stored robot file name {fname!r} is not a plain file name beside {DESCRIPTION_FILE}")
        (folder / fname).write_bytes(data.encode() if isinstance(data, str) else bytes(data))
    (folder / DESCRIPTION_FILE).write_bytes(toml_text.encode() if isinstance(toml_text, str) else bytes(toml_text))
    return load_robot(folder)
