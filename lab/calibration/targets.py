"""Targets files: the free parameters, the targets, the parameters held; checked before any work."""

from __future__ import annotations

import csv
import dataclasses
import math
import tomllib
from pathlib import Path

from qlab.calibration.model import PARAMETERS, with_parameters
from qlab.errors import QlabError
from qlab.robots import RobotSpec
from qlab.terrains import Terrain

TARGET_KINDS = ("cycle_speed", "cycle_is_best")


@dataclasses.dataclass(frozen=True)
class FreeParameter:
    """A parameter the search may move, within [low, high] (its unit is in :data:`PARAMETERS`)."""

    name: str
    low: float
    high: float

    def __post_init__(self):
        if self.name not in PARAMETERS:
            raise QlabError(f"free parameter {self.name!r} unknown; valid: {', '.join(PARAMETERS)}")
        if not (_num(self.low) and _num(self.high) and self.low < self.high):
            raise QlabError(f"free parameter {self.name}: need finite low < high, got {self.low!r}, {self.high!r}")


@dataclasses.dataclass(frozen=True)
class Target:
    """One measured quantity the model must reproduce."""

    kind: str  # "cycle_speed" (mm/step) or "cycle_is_best"
    cycle: tuple[int, ...]
    value: float = 0.0  # mm/step for cycle_speed; unused for cycle_is_best
    weight: float = 1.0
    source: str = ""

    def describe(self) -> str:
        """A short human label, e.g. 'cycle 2-14-20 travels 4.3 mm/step'."""
        form = "-".join(str(s) for s in self.cycle)
        if self.kind == "cycle_speed":
            return f"cycle {form} travels {self.value:g} mm/step"
        return f"cycle {form} is the best cycle"


@dataclasses.dataclass(frozen=True)
class Targets:
    """A targets file: robot, terrain, free parameters, targets (or measured transitions)."""

    robot: str
    terrain: str
    free: tuple[FreeParameter, ...]
    targets: tuple[Target, ...] = ()
    transitions: tuple[tuple[int, int, float, float, float], ...] = ()  # measured (from, to, dx, dy, dyaw)
    path: str = ""
    hold: tuple[tuple[str, float], ...] = ()  # parameters held at these values during the fit ([hold])

    @property
    def needs_table(self) -> bool:
        """True if a target asks which cycle is best (then every transition is executed)."""
        return any(t.kind == "cycle_is_best" for t in self.targets)


def _num(v) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)


# ----- reading targets -----------------------------------------------------------------------
def read_targets(path: str | Path, robot: str | None = None, free: list[FreeParameter] | None = None) -> Targets:
    """Read a targets TOML, or a CSV of measured transitions (then ``robot`` and ``free`` are needed).

    Raises:
        QlabError: unreadable file, unknown keys, wrong types, unknown parameter or target kind.
    """
    path = Path(path)
    if path.suffix.lower() == ".csv":
        return _read_csv(path, robot, free)
    try:
        d = tomllib.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise QlabError(f"cannot read targets file {path.name}: {exc}") from None
    allowed = {"robot", "terrain", "free", "target", "transitions_csv", "hold"}
    for k in d:
        if k not in allowed:
            raise QlabError(f"{path.name}: unknown key {k!r}; valid keys: {', '.join(sorted(allowed))}")
    if not isinstance(d.get("robot", robot or ""), str) or not isinstance(d.get("terrain", "flat"), str):
        raise QlabError(f"{path.name}: robot and terrain must be strings")
    free_list = [_free(f, path.name, i) for i, f in enumerate(_tables(d.get("free", []), path.name, "free"))]
    targets = [_target(t, path.name, i) for i, t in enumerate(_tables(d.get("target", []), path.name, "target"))]
    transitions: tuple = ()
    if "transitions_csv" in d:
        if not isinstance(d["transitions_csv"], str):
            raise QlabError(f"{path.name}: transitions_csv must be a path string")
        transitions = _read_csv(
            path.parent / d["transitions_csv"], "x", [FreeParameter("servo.dead_band_deg", 0, 1)]
        ).transitions
    if not free_list:
        raise QlabError(f"{path.name}: declare at least one [[free]] parameter with low and high")
    if not targets and not transitions:
        raise QlabError(f"{path.name}: give at least one [[target]] or a transitions_csv")
    names = [f.name for f in free_list]
    if len(set(names)) != len(names):
        raise QlabError(f"{path.name}: a free parameter is listed twice: {names}")
    hold = d.get("hold", {})
    if not isinstance(hold, dict):
        raise QlabError(f"{path.name}: [hold] must be a table of parameter = value")
    for name, v in hold.items():
        if name not in PARAMETERS:
            raise QlabError(f"{path.name}: [hold] parameter {name!r} unknown; valid: {', '.join(PARAMETERS)}")
        if name in names:
            raise QlabError(f"{path.name}: {name} is both free and held")
        if not _num(v) or v < 0:
            raise QlabError(f"{path.name}: [hold] {name} must be a finite number >= 0, got {v!r}")
    return Targets(
        hold=tuple((k, float(v)) for k, v in hold.items()),
        robot=d.get("robot", robot or ""),
        terrain=d.get("terrain", "flat"),
        free=tuple(free_list),
        targets=tuple(targets),
        transitions=transitions,
        path=path.name,
    )


def _tables(v, where: str, key: str) -> list:
    if not isinstance(v, list) or not all(isinstance(x, dict) for x in v):
        raise QlabError(f"{where}: {key} must be an array of tables ([[{key}]])")
    return v


def _free(f: dict, where: str, i: int) -> FreeParameter:
    for k in f:
        if k not in ("name", "low", "high"):
            raise QlabError(f"{where}: unknown key free[{i}].{k}; valid keys: name, low, high")
    if not isinstance(f.get("name"), str) or not _num(f.get("low")) or not _num(f.get("high")):
        raise QlabError(f"{where}: free[{i}] needs name (string), low and high (numbers)")
    return FreeParameter(f["name"], float(f["low"]), float(f["high"]))


def _target(t: dict, where: str, i: int) -> Target:
    allowed = ("kind", "cycle", "value", "weight", "source")
    for k in t:
        if k not in allowed:
            raise QlabError(f"{where}: unknown key target[{i}].{k}; valid keys: {', '.join(allowed)}")
    kind = t.get("kind")
    if kind not in TARGET_KINDS:
        raise QlabError(f"{where}: target[{i}].kind must be one of {', '.join(TARGET_KINDS)}, got {kind!r}")
    cycle = t.get("cycle")
    if not (isinstance(cycle, list) and cycle and all(isinstance(s, int) and not isinstance(s, bool) for s in cycle)):
        raise QlabError(f"{where}: target[{i}].cycle must be a non-empty array of posture ids")
    value = t.get("value", 0.0)
    weight = t.get("weight", 1.0)
    if kind == "cycle_speed" and not (_num(value) and value != 0):
        raise QlabError(f"{where}: target[{i}].value must be a non-zero number of mm/step")
    if not (_num(weight) and weight > 0):
        raise QlabError(f"{where}: target[{i}].weight must be a positive number")
    if not isinstance(t.get("source", ""), str):
        raise QlabError(f"{where}: target[{i}].source must be a string")
    return Target(kind, tuple(cycle), float(value), float(weight), t.get("source", ""))


def _read_csv(path: Path, robot: str | None, free) -> Targets:
    if not robot or not free:
        raise QlabError("a CSV of measured transitions needs a robot and --free NAME=LOW:HIGH parameters")
    try:
        with open(path, newline="", encoding="utf-8") as fh:
            rows = list(csv.DictReader(fh))
    except (OSError, UnicodeDecodeError, csv.Error) as exc:
        raise QlabError(f"cannot read {path.name}: {exc}") from None
    cols = ("from", "to", "dx", "dy", "dyaw")
    out = []
    for n, row in enumerate(rows, start=2):
        try:
            s, t = int(row["from"]), int(row["to"])
            vals = tuple(float(row[c]) for c in cols[2:])
        except (KeyError, TypeError, ValueError):
            raise QlabError(f"{path.name} line {n}: need integer from, to and numbers dx, dy, dyaw") from None
        if not all(math.isfinite(v) for v in vals):
            raise QlabError(f"{path.name} line {n}: dx, dy, dyaw must be finite")
        out.append((s, t, *vals))
    if not out:
        raise QlabError(f"{path.name}: no transitions (columns {', '.join(cols)})")
    return Targets(robot=robot, terrain="flat", free=tuple(free), transitions=tuple(out), path=path.name)


# ----- the search -----------------------------------------------------------------------------
def check_targets(targets: Targets, robot: RobotSpec) -> None:
    """Refuse, before any work, targets that name posture ids ``robot`` does not have.

    Raises:
        QlabError: naming the first target (or measured transition) and the valid range.
    """
    n = robot.n_postures
    for i, t in enumerate(targets.targets):
        bad = [s for s in t.cycle if not 0 <= s < n]
        if bad:
            raise QlabError(
                f"target {i} ({t.describe()}) names posture {bad[0]}, but robot {robot.name!r} has postures 0..{n - 1}"
            )
    for s, e, *_ in targets.transitions:
        if not (0 <= s < n and 0 <= e < n):
            raise QlabError(f"measured transition {s} -> {e}: robot {robot.name!r} has postures 0..{n - 1}")


def check_ranges(targets: Targets, robot: RobotSpec, terrain: Terrain) -> None:
    """Refuse, before any work, a free range whose ends the robot's or terrain's model does not accept."""
    for f in targets.free:
        for end in (f.low, f.high):
            try:
                with_parameters(robot, terrain, {f.name: end})
            except (QlabError, ValueError, TypeError) as exc:
                raise QlabError(
                    f"free parameter {f.name} range {f.low:g}..{f.high:g}: {end:g} is refused ({exc})"
                ) from None


PILE_PARAMETERS = ("carpet.pile_stiffness", "carpet.pile_damping")


def check_contact(targets: Targets, world_config) -> None:
    """Refuse freeing the carpet pile's parameters when the world's contact has no pile."""
    if world_config.pile_model == "off":
        for f in targets.free:
            if f.name in PILE_PARAMETERS:
                raise QlabError(
                    f"free parameter {f.name} has no effect: the carpet contact is rigid Coulomb friction "
                    "(the converged default, pile_model 'off'); free carpet.lateral_friction or the servo's "
                    "parameters instead"
                )
