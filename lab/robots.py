"""Robots as data: a URDF plus a ``robot.toml`` beside it, loaded into a validated spec.

Every robot of qlab, crawling or not, is a folder with a URDF and one ``robot.toml``; the
catalogue (:func:`catalogue`) finds them by walking the folders under ``urdf/``, so a new folder
needs no edit anywhere. The top-level key ``task`` says what the robot does (:data:`TASKS`):

- ``"crawl"`` (the default): a posture-grid robot whose transitions a reward database measures
  (``qlab build``, ``learn``, ``replay``); its sections are ``[servo]``, ``[[joints]]``,
  ``[postures]``, ``[[symmetries]]`` and ``[learning]``, loaded by :func:`load_robot`;
- ``"balance"``: a biped that keeps its balance under a push (``qlab balance``); sections
  ``[servo]``, ``[standing_deg]`` and ``[pads]`` (feet pads), loaded by
  :func:`qlab.sim.biped.load_biped`;
- ``"lamp"``: the desk lamp (``qlab lamp``); sections ``[servo]``, ``[sensor]`` and ``[light]``,
  loaded by :func:`qlab.sim.lamp.load_lamp_description`.

Every task shares ``name``, ``urdf``, ``summary`` and ``task``. The crawl spec derives everything
else from the description file: the posture table (id <-> joint angles, docs/postures.md), the
held joints, the servo limits and the symmetry maps.

Example:
    >>> spec = load_robot("caterpillar")
    >>> spec.n_postures, spec.posture_angles(12)
    (25, (0.0, 0.0))
"""

from __future__ import annotations

import hashlib
import math
import re
import tomllib
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path

import numpy as np
from qlab.errors import QlabError
from qlab.packaged import robots_dir

DESCRIPTION_FILE = "robot.toml"
NAME_PATTERN = re.compile(r"[a-z0-9_-]+")  # robot names are identifiers (file names, database names)
TORQUE_SPEED_CURVES = ("linear", "flat")
MEASURED_POINT_COM = "com"


def _is_number(v) -> bool:
    """True for a finite int or float that is not a bool."""
    return isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)


def _builtin_root() -> Path:
    return robots_dir()


def _builtin_folders() -> dict[str, Path]:
    """Robot name (its folder's name) -> folder, for every folder under ``urdf/`` with a robot.toml."""
    out: dict[str, Path] = {}
    for p in sorted(_builtin_root().rglob(DESCRIPTION_FILE)):
        out.setdefault(p.parent.name, p.parent)
    return out


# What a robot does (robot.toml ``task``) -> the verbs that drive it. "crawl" is the default.
TASKS = {
    "crawl": "qlab build / learn / replay: a reward database of posture-to-posture transitions",
    "balance": "qlab balance: keeping its balance under a push",
    "lamp": "qlab lamp: the desk lamp's learned behaviours under subsumption",
}
DEFAULT_TASK = "crawl"
COMMON_KEYS = ("name", "urdf", "summary", "task")  # every task's top-level keys


@dataclass(frozen=True)
class RobotEntry:
    """One robot of the catalogue: what :func:`catalogue` reads of its robot.toml without loading it."""

    name: str
    task: str
    folder: Path
    summary: str = ""
    error: str = ""  # the description could not be read: why (the robot is still listed)


def _entry(folder: Path) -> RobotEntry:
    where = f"{folder.name}/{DESCRIPTION_FILE}"
    try:
        d = tomllib.loads((folder / DESCRIPTION_FILE).read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        return RobotEntry(folder.name, "?", folder, error=f"cannot read {where}: {exc}")
    task = d.get("task", DEFAULT_TASK)
    if task not in TASKS:
        error = f"{where}: unknown task {task!r}; valid: {', '.join(TASKS)}"
        return RobotEntry(folder.name, str(task), folder, error=error)
    return RobotEntry(folder.name, task, folder, str(d.get("summary", "")))


def catalogue(task: str | None = None) -> list[RobotEntry]:
    """Every robot that ships with qlab (every folder under ``urdf/`` with a robot.toml), by name.

    Args:
        task: only the robots of this task (:data:`TASKS`); None: all.
    """
    if task is not None and task not in TASKS:
        raise QlabError(f"unknown task {task!r}; valid: {', '.join(TASKS)}")
    out = [_entry(f) for _, f in sorted(_builtin_folders().items())]
    return [e for e in out if task is None or e.task == task]


def builtin_robots(task: str | None = None) -> list[str]:
    """Names of the shipped robots (of one task, or all): every folder under ``urdf/`` holding a robot.toml."""
    return [e.name for e in catalogue(task)]


def task_of(name_or_path: str | Path) -> str:
    """The task of a robot (by name, folder or robot.toml), from its robot.toml's ``task`` key."""
    path = _resolve(name_or_path)
    try:
        d = tomllib.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise QlabError(f"cannot read {path.parent.name}/{path.name}: {exc}") from None
    return str(d.get("task", DEFAULT_TASK))


def resolve_description(name_or_path: str | Path | None, task: str, legacy: str | None = None) -> Path:
    """The robot.toml of a robot of ``task``: by name, folder or file; None: the shipped robot of that task.

    ``legacy`` is the file name the task's description had before the one schema (read when a
    folder has no robot.toml).

    Raises:
        QlabError: no such robot, or a robot of another task (naming its verbs).
    """
    if name_or_path is None:
        names = builtin_robots(task)
        if not names:
            raise QlabError(f"no shipped robot of task {task!r}")
        name_or_path = names[0]
    p = Path(name_or_path)
    if legacy is not None:
        if p.is_dir() and not (p / DESCRIPTION_FILE).is_file() and (p / legacy).is_file():
            return p / legacy
        if p.name == legacy and p.is_file():
            return p
    path = _resolve(name_or_path, task)
    try:
        d = tomllib.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise QlabError(f"cannot read {path.parent.name}/{path.name}: {exc}") from None
    got = d.get("task", DEFAULT_TASK) if isinstance(d, dict) else DEFAULT_TASK
    if got != task:
        name = d.get("name", path.parent.name) if isinstance(d, dict) else path.parent.name
        raise QlabError(
            f"robot {name!r} is a {got!r} robot, not a {task!r} one ({TASKS.get(got, 'unknown task')}); "
            f"{task} robots: {', '.join(builtin_robots(task)) or 'none'}"
        )
    return path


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
    """The servo model applied by the position controller (every number in ``robot.toml [servo]``).

    Attributes:
        stall_torque_nm: N*m, torque at zero speed (the position motor's force limit).
        no_load_speed_dps: deg/s, speed at zero torque (the joint velocity cap).
        dead_band_deg: deg, half-width of the band around the target inside which the servo stops
            driving: a joint approaching its target stops this far short of it.
        torque_speed: ``"linear"`` (available torque falls linearly from the stall torque at rest to
            zero at the no-load speed, as for a DC motor) or ``"flat"`` (full torque up to the cap).
        proportional_band_deg: deg, the servo's finite stiffness under position control: the
            position error at which its controller gives the stall torque, so a joint under load
            tau rests ``tau / K`` short of its command, ``K = stall_torque / band``; 0 is rigid.
        rotor_inertia_kgm2: kg*m^2, the motor's rotor inertia reflected through the gears (rotor
            inertia times the gear ratio squared): the inertia of the servo's elastic deflection
            (used only with a proportional band).
        damping_nms: N*m*s/rad, the damping of the servo's elastic deflection: it resists the rate
            at which a loaded joint yields or recovers (used only with a proportional band).
    """

    stall_torque_nm: float
    no_load_speed_dps: float
    dead_band_deg: float = 0.0
    torque_speed: str = "linear"
    proportional_band_deg: float = 0.0
    damping_nms: float = 0.0
    rotor_inertia_kgm2: float = 3e-3

    def __post_init__(self):
        for label, v in (
            ("stall_torque_nm", self.stall_torque_nm),
            ("no_load_speed_dps", self.no_load_speed_dps),
        ):
            if not (_is_number(v) and v > 0):
                raise QlabError(f"servo.{label} must be a positive number, got {v!r}")
        if not (_is_number(self.dead_band_deg) and 0 <= self.dead_band_deg < 20):
            raise QlabError(f"servo.dead_band_deg must be a number in [0, 20) deg, got {self.dead_band_deg!r}")
        if self.torque_speed not in TORQUE_SPEED_CURVES:
            raise QlabError(f"servo.torque_speed must be one of {list(TORQUE_SPEED_CURVES)}, got {self.torque_speed!r}")
        if not (_is_number(self.proportional_band_deg) and 0 <= self.proportional_band_deg <= 30):
            raise QlabError(
                f"servo.proportional_band_deg must be a number in [0, 30] deg, got {self.proportional_band_deg!r}"
            )
        if not (_is_number(self.damping_nms) and 0 <= self.damping_nms <= 1):
            raise QlabError(f"servo.damping_nms must be a number in [0, 1] N*m*s/rad, got {self.damping_nms!r}")
        if not (_is_number(self.rotor_inertia_kgm2) and 1e-4 <= self.rotor_inertia_kgm2 <= 0.1):
            raise QlabError(
                f"servo.rotor_inertia_kgm2 must be a number in [1e-4, 0.1] kg*m^2, got {self.rotor_inertia_kgm2!r}"
            )


@dataclass(frozen=True)
class LearningDefaults:
    """How a robot learns by default: the ``[learning]`` section of its ``robot.toml``.

    Every database built from the robot stores its description, so the defaults travel with it
    and a renamed copy of a robot learns like the original. A description without the section
    gets these generic values.

    Attributes:
        alpha: learning rate in (0, 1].
        gamma: discount rate in [0, 1).
        steps: learning steps (updates) per run.
        runs: independent runs.
        source: where the numbers come from (a paper's section, or a measurement), for the record.
    """

    alpha: float = 0.9
    gamma: float = 0.9
    steps: int = 10_000
    runs: int = 3
    source: str = "qlab's generic defaults (the robot's description has no [learning] section)"

    def __post_init__(self):
        if not (_is_number(self.alpha) and 0 < self.alpha <= 1):
            raise QlabError(f"learning.alpha must lie in (0, 1], got {self.alpha!r}")
        if not (_is_number(self.gamma) and 0 <= self.gamma < 1):
            raise QlabError(f"learning.gamma must lie in [0, 1), got {self.gamma!r}")
        for key, hi in (("steps", MAX_LEARNING_STEPS), ("runs", MAX_LEARNING_RUNS)):
            v = getattr(self, key)
            if not (isinstance(v, int) and not isinstance(v, bool) and 1 <= v <= hi):
                raise QlabError(f"learning.{key} must be an integer in [1, {hi:,}], got {v!r}")

    def as_dict(self) -> dict:
        """alpha, gamma, steps and runs."""
        return {"alpha": self.alpha, "gamma": self.gamma, "steps": self.steps, "runs": self.runs}


MAX_LEARNING_STEPS = 100_000_000  # the learning session's limits
MAX_LEARNING_RUNS = 10_000


def learning_from_toml(text: str | bytes, where: str = DESCRIPTION_FILE) -> LearningDefaults:
    """The :class:`LearningDefaults` of a robot.toml's text (generic values without a ``[learning]`` section)."""
    try:
        d = tomllib.loads(text.decode() if isinstance(text, bytes) else text)
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise QlabError(f"{where}: not valid TOML: {exc}") from None
    return _learning(d.get("learning"), where)


def _learning(section, where: str) -> LearningDefaults:
    if section is None:
        return LearningDefaults()
    _checked(section, _LEARNING_KEYS, where, "learning")
    return LearningDefaults(**{k: (float(v) if k in ("alpha", "gamma") else v) for k, v in section.items()})


@dataclass(frozen=True)
class RobotSpec:
    """A validated robot: where its URDF is and how qlab drives it."""

    name: str
    urdf_path: Path
    summary: str
    heading_link: str  # its +x axis, projected on the ground plane, is the robot's heading
    joints: tuple[JointSpec, ...]  # every actuated joint qlab commands
    order: tuple[str, ...]  # enabled joints, most significant digit of the posture id first
    grids_deg: tuple[tuple[float, ...], ...]  # positions of each joint in ``order``, index order
    home: int
    servo: ServoSpec
    symmetries: tuple[Symmetry, ...] = field(default=())
    link_names: tuple[str, ...] = field(default=())
    measured_point: str = MEASURED_POINT_COM  # "com" (centre of mass) or a link whose origin is tracked
    calibration: Path | None = None  # the calibration record the servo numbers come from, if any
    learning: LearningDefaults = field(default_factory=LearningDefaults)  # the [learning] section

    # ----- posture ids (docs/postures.md) --------------------------------------------------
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
        if self.calibration is not None and self.calibration.is_file():
            h.update(self.calibration.read_bytes())
        return h.hexdigest()


# ----- loading -----------------------------------------------------------------------------
def _resolve(name_or_path: str | Path, task: str | None = None) -> Path:
    """Return the robot.toml for a built-in name, a folder, or a toml path (an unknown name lists ``task``'s robots)."""
    p = Path(name_or_path)
    if p.suffix == ".toml" and p.is_file():
        return p
    if p.is_dir() and (p / DESCRIPTION_FILE).is_file():
        return p / DESCRIPTION_FILE
    text = str(name_or_path)
    if NAME_PATTERN.fullmatch(text):
        folder = _builtin_folders().get(text)
        if folder is not None:
            return folder / DESCRIPTION_FILE
    if p.suffix == ".toml" or p.exists() or "/" in text:
        raise QlabError(f"no robot description at {text}: expected a robot.toml file or a folder holding one")
    raise QlabError(f"unknown robot {text!r}; valid: {', '.join(builtin_robots(task))} (or a path to a robot.toml)")


# The schema of robot.toml: key -> (kind, required). Kinds: "str", "num", "int", "bool", "list", "table".
_TOP_KEYS = {
    "name": ("str", True),
    "urdf": ("str", True),
    "summary": ("str", False),
    "task": ("str", False),
    "heading_link": ("str", False),
    "measured_point": ("str", False),
    "calibration": ("str", False),
    "servo": ("table", True),
    "joints": ("list", True),
    "postures": ("table", True),
    "symmetries": ("list", False),
    "learning": ("table", False),
}
_LEARNING_KEYS = {
    "alpha": ("num", True),
    "gamma": ("num", True),
    "steps": ("int", True),
    "runs": ("int", False),
    "source": ("str", False),
}
_SERVO_KEYS = {
    "stall_torque_nm": ("num", True),
    "no_load_speed_dps": ("num", True),
    "dead_band_deg": ("num", False),
    "torque_speed": ("str", False),
    "proportional_band_deg": ("num", False),
    "damping_nms": ("num", False),
    "rotor_inertia_kgm2": ("num", False),
}
_JOINT_KEYS = {"name": ("str", True), "enabled": ("bool", False), "hold_deg": ("num", False)}
_POSTURE_KEYS = {
    "order": ("list", False),
    "grid_deg": ("list", False),
    "grids_deg": ("table", False),
    "home": ("int", False),
}
_SYMMETRY_KEYS = {
    "name": ("str", True),
    "permutation": ("list", True),
    "displacement": ("list", False),
    "yaw_sign": ("num", False),
}
_KIND_TEXT = {
    "str": "a string",
    "num": "a finite number",
    "int": "an integer",
    "bool": "true or false (unquoted)",
    "list": "an array",
    "table": "a table",
}


def _kind_ok(kind: str, v) -> bool:
    if kind == "str":
        return isinstance(v, str)
    if kind == "num":
        return _is_number(v)
    if kind == "int":
        return isinstance(v, int) and not isinstance(v, bool)
    if kind == "bool":
        return isinstance(v, bool)
    if kind == "list":
        return isinstance(v, list)
    return isinstance(v, dict)


def _checked(d, schema: dict, where: str, section: str) -> dict:
    """Refuse unknown keys, missing required keys and wrong types, naming the key."""
    label = f"{section}." if section else ""
    if not isinstance(d, dict):
        raise QlabError(f"{where}: {section or 'the file'} must be a table")
    for key in d:
        if key not in schema:
            raise QlabError(f"{where}: unknown key {label}{key!r}; valid keys: {', '.join(schema)}")
    for key, (kind, required) in schema.items():
        if key not in d:
            if required:
                raise QlabError(f"{where}: missing key {label}{key!r}")
            continue
        if not _kind_ok(kind, d[key]):
            raise QlabError(f"{where}: {label}{key} must be {_KIND_TEXT[kind]}, got {d[key]!r}")
    return d


def _list_of(kind: str, v: list, where: str, key: str) -> list:
    bad = [x for x in v if not _kind_ok(kind, x)]
    if bad:
        raise QlabError(f"{where}: {key} must hold only {_KIND_TEXT[kind]} items, got {bad[0]!r}")
    return v


def _urdf_float(el, attr: str, default: str, where: str) -> float:
    raw = el.get(attr, default)
    try:
        v = float(raw)
    except (TypeError, ValueError):
        raise QlabError(f"{where}: <{el.tag} {attr}={raw!r}> is not a number") from None
    if math.isnan(v):
        raise QlabError(f"{where}: <{el.tag} {attr}> is NaN")
    return v


def _urdf_joints(urdf_path: Path) -> tuple[dict[str, tuple[str, float, float]], list[str]]:
    """Map joint name -> (type, lower, upper) in degrees, and the link names, from a URDF.

    Every number qlab or PyBullet reads (limits, masses, inertias, origins, axes, box sizes) is
    checked here, so a malformed URDF is a one-line error naming the element, not a crash later.
    """
    try:
        root = ET.parse(urdf_path).getroot()
    except (ET.ParseError, OSError) as exc:
        raise QlabError(f"cannot parse URDF {urdf_path.name}: {exc}") from None
    if root.tag != "robot":
        raise QlabError(f"{urdf_path.name} is not a URDF (root element <{root.tag}>, expected <robot>)")
    links = []
    for link in root.findall("link"):
        lname = link.get("name")
        if not lname:
            raise QlabError(f"{urdf_path.name}: a <link> has no name")
        where = f"{urdf_path.name} link {lname!r}"
        inertial = link.find("inertial")
        if inertial is not None:
            mass = inertial.find("mass")
            if mass is not None:
                m = _urdf_float(mass, "value", "nan", where)
                if not (math.isfinite(m) and m > 0):
                    raise QlabError(f"{where}: mass must be a positive finite number of kg, got {m!r}")
            inertia = inertial.find("inertia")
            if inertia is not None:
                for a in ("ixx", "ixy", "ixz", "iyy", "iyz", "izz"):
                    if not math.isfinite(_urdf_float(inertia, a, "0", where)):
                        raise QlabError(f"{where}: inertia {a} must be finite")
        for el in link.iter():
            for a in ("xyz", "rpy", "size"):
                if el.get(a) is not None:
                    _urdf_vector(el, a, where)
        links.append(lname)
    joints = {}
    for j in root.findall("joint"):
        jname = j.get("name")
        where = f"{urdf_path.name} joint {jname!r}"
        lim = j.find("limit")
        lo = math.degrees(_urdf_float(lim, "lower", "-inf", where)) if lim is not None else -math.inf
        hi = math.degrees(_urdf_float(lim, "upper", "inf", where)) if lim is not None else math.inf
        if lim is not None:
            for a in ("effort", "velocity"):
                if lim.get(a) is not None and not _urdf_float(lim, a, "0", where) >= 0:
                    raise QlabError(f"{where}: limit {a} must be >= 0")
        if lo > hi:
            raise QlabError(f"{where}: limit lower {lo:.1f} deg is above upper {hi:.1f} deg")
        for el in j.iter():
            for a in ("xyz", "rpy"):
                if el.get(a) is not None:
                    _urdf_vector(el, a, where)
        joints[jname] = (j.get("type"), lo, hi)
    return joints, links


def _urdf_vector(el, attr: str, where: str) -> tuple[float, ...]:
    raw = el.get(attr)
    try:
        v = tuple(float(x) for x in raw.split())
    except ValueError:
        raise QlabError(f"{where}: <{el.tag} {attr}={raw!r}> is not a list of numbers") from None
    if len(v) != 3 or not all(math.isfinite(x) for x in v):
        raise QlabError(f"{where}: <{el.tag} {attr}={raw!r}> must be three finite numbers")
    return v


def load_robot(name_or_path: str | Path) -> RobotSpec:
    """Load and validate a robot by built-in name (``caterpillar``, ``starfish``) or path.

    Raises:
        QlabError: unknown name, missing or malformed files, an unknown key or a value of the
            wrong type in robot.toml, joints missing from the URDF, grid positions outside the
            joint limits; the message names the key and lists what is valid.
    """
    desc_path = resolve_description(name_or_path, DEFAULT_TASK)
    try:
        text = desc_path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise QlabError(f"cannot read {desc_path.name}: {exc}") from None
    return _spec_from_text(text, desc_path.parent, f"{desc_path.parent.name}/{desc_path.name}")


def _spec_from_text(text: str, folder: Path, where: str) -> RobotSpec:
    """Parse robot.toml ``text`` whose relative paths resolve in ``folder``."""
    try:
        d = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise QlabError(f"cannot read {where}: {exc}") from None
    return _spec_from_dict(d, folder, where)


def _spec_from_dict(d: dict, folder: Path, where: str) -> RobotSpec:
    """Validate a parsed robot.toml strictly and build the spec."""
    _checked(d, _TOP_KEYS, where, "")
    if d.get("task", DEFAULT_TASK) != DEFAULT_TASK:
        raise QlabError(f"{where}: task {d['task']!r} is not a crawling robot ({TASKS.get(d['task'], 'unknown task')})")
    name = d["name"]
    if not NAME_PATTERN.fullmatch(name):
        raise QlabError(f"{where}: name {name!r} must be an identifier of a-z, 0-9, '_' and '-'")
    urdf_path = folder / d["urdf"]
    if not d["urdf"] or not urdf_path.is_file():
        raise QlabError(f"{where}: URDF {d['urdf']!r} not found beside it")
    servo_d = _checked(d["servo"], _SERVO_KEYS, where, "servo")
    post_d = _checked(d["postures"], _POSTURE_KEYS, where, "postures")
    urdf_joints, links = _urdf_joints(urdf_path)
    movable = {n: v for n, v in urdf_joints.items() if v[0] in ("revolute", "continuous", "prismatic")}

    joints = []
    for k, jd in enumerate(d["joints"]):
        _checked(jd, _JOINT_KEYS, where, f"joints[{k}]")
        jname = jd["name"]
        if jname not in movable:
            raise QlabError(
                f"{where}: joint {jname!r} is not a movable joint of {urdf_path.name}; "
                f"movable joints: {sorted(movable)}"
            )
        _, lo, hi = movable[jname]
        joints.append(JointSpec(jname, jd.get("enabled", True), float(jd.get("hold_deg", 0.0)), lo, hi))
    if not joints:
        raise QlabError(f"{where}: joints must list at least one actuated joint")
    names = [j.name for j in joints]
    if len(set(names)) != len(names):
        raise QlabError(f"{where}: a joint is listed twice: {names}")

    enabled = [j.name for j in joints if j.enabled]
    order = tuple(_list_of("str", post_d.get("order", enabled), where, "postures.order"))
    if sorted(order) != sorted(enabled) or not enabled:
        raise QlabError(f"{where}: postures.order {list(order)} must list exactly the enabled joints {enabled}")
    grids = []
    per_joint = post_d.get("grids_deg", {})
    for key, v in per_joint.items():
        if key not in order:
            raise QlabError(f"{where}: postures.grids_deg.{key}: not an enabled joint; enabled: {list(order)}")
        if not isinstance(v, list):
            raise QlabError(f"{where}: postures.grids_deg.{key} must be an array of numbers, got {v!r}")
    for jname in order:
        label = f"postures.grids_deg.{jname}" if jname in per_joint else "postures.grid_deg"
        raw = _list_of("num", per_joint.get(jname, post_d.get("grid_deg", [])), where, label)
        grid = tuple(float(v) for v in raw)
        if not grid:
            raise QlabError(f"{where}: no grid positions for joint {jname!r} (postures.grid_deg or postures.grids_deg)")
        if len(set(grid)) != len(grid):
            raise QlabError(f"{where}: grid of joint {jname!r} must be distinct angles, got {list(grid)}")
        js = next(j for j in joints if j.name == jname)
        bad = [v for v in grid if not js.lower_deg - 1e-9 <= v <= js.upper_deg + 1e-9]
        if bad:
            raise QlabError(
                f"{where}: grid positions {bad} of joint {jname!r} are outside its URDF limits "
                f"[{js.lower_deg:.1f}, {js.upper_deg:.1f}] deg"
            )
        grids.append(grid)
    if math.prod(len(g) for g in grids) > 100_000:
        raise QlabError(f"{where}: more than 100000 postures; use fewer grid positions")
    for j in joints:
        if not j.enabled and not j.lower_deg <= j.hold_deg <= j.upper_deg:
            raise QlabError(
                f"{where}: hold_deg {j.hold_deg} of joint {j.name!r} outside [{j.lower_deg:.1f}, {j.upper_deg:.1f}]"
            )
    heading = d.get("heading_link", links[0] if links else "")
    if heading not in links:
        raise QlabError(f"{where}: heading_link {heading!r} is not a link of {urdf_path.name}; links: {links}")
    point = d.get("measured_point", MEASURED_POINT_COM)
    if point != MEASURED_POINT_COM and point not in links:
        raise QlabError(
            f"{where}: measured_point {point!r} must be {MEASURED_POINT_COM!r} or a link of {urdf_path.name}; "
            f"links: {links}"
        )
    calibration = None
    if "calibration" in d:
        calibration = (folder / d["calibration"]).resolve()
        flat = folder / Path(d["calibration"]).name  # a database's robot_files hold every file side by side
        if d["calibration"] and not calibration.is_file() and flat.is_file():
            calibration = flat.resolve()
        if not d["calibration"] or not calibration.is_file():
            raise QlabError(f"{where}: calibration record {d['calibration']!r} not found beside it")

    spec = RobotSpec(
        name=name,
        urdf_path=urdf_path.resolve(),
        summary=d.get("summary", ""),
        heading_link=heading,
        joints=tuple(joints),
        order=order,
        grids_deg=tuple(grids),
        home=0,
        servo=ServoSpec(
            float(servo_d["stall_torque_nm"]),
            float(servo_d["no_load_speed_dps"]),
            float(servo_d.get("dead_band_deg", 0.0)),
            servo_d.get("torque_speed", "linear"),
            float(servo_d.get("proportional_band_deg", 0.0)),
            float(servo_d.get("damping_nms", 0.0)),
            float(servo_d.get("rotor_inertia_kgm2", ServoSpec.rotor_inertia_kgm2)),
        ),
        link_names=tuple(links),
        measured_point=point,
        calibration=calibration,
        learning=_learning(d.get("learning"), where),
    )
    home = spec.check_posture(post_d.get("home", 0))
    syms = tuple(_symmetry(spec, sd, where, k) for k, sd in enumerate(d.get("symmetries", [])))
    object.__setattr__(spec, "home", home)
    object.__setattr__(spec, "symmetries", syms)
    return spec


def _symmetry(spec: RobotSpec, sd, where: str, k: int) -> Symmetry:
    _checked(sd, _SYMMETRY_KEYS, where, f"symmetries[{k}]")
    perm = tuple(_list_of("str", sd["permutation"], where, f"symmetries[{k}].permutation"))
    if sorted(perm) != sorted(spec.order):
        raise QlabError(f"{where}: symmetry {sd['name']!r}: permutation {list(perm)} must reorder {list(spec.order)}")
    src = [spec.order.index(j) for j in perm]
    if any(spec.grids_deg[i] != spec.grids_deg[s] for i, s in enumerate(src)):
        raise QlabError(f"{where}: symmetry {sd['name']!r} maps joints with different grids")
    state_map = []
    for s in range(spec.n_postures):
        idx = spec.posture_indices(s)
        state_map.append(spec.posture_id([idx[i] for i in src]))
    m = sd.get("displacement", [[1.0, 0.0], [0.0, 1.0]])
    if not (len(m) == 2 and all(isinstance(r, list) and len(r) == 2 and all(_is_number(v) for v in r) for r in m)):
        raise QlabError(f"{where}: symmetries[{k}].displacement must be a 2 x 2 array of numbers, got {m!r}")
    disp = ((float(m[0][0]), float(m[0][1])), (float(m[1][0]), float(m[1][1])))
    if not np.allclose(np.asarray(disp) @ np.asarray(disp).T, np.eye(2), atol=1e-9):
        raise QlabError(f"{where}: symmetries[{k}].displacement must be orthogonal (a rotation or reflection)")
    yaw_sign = float(sd.get("yaw_sign", 1.0))
    if yaw_sign not in (1.0, -1.0):
        raise QlabError(f"{where}: symmetries[{k}].yaw_sign must be 1 or -1, got {yaw_sign!r}")
    return Symmetry(sd["name"], perm, disp, yaw_sign, tuple(state_map))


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
