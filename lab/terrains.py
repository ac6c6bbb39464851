"""Terrains as data (``lab/data/terrains.toml``): a slope and a carpet surface.

Example:
    >>> t = load_terrain("uphill")
    >>> t.slope_deg, t.surface.lateral_friction
    (5.0, 0.7)
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

from qlab.errors import QlabError

SURFACE_KEYS = (
    "lateral_friction",
    "spinning_friction",
    "rolling_friction",
    "contact_stiffness",
    "contact_damping",
    "restitution",
    "pile_stiffness",
    "pile_damping",
)
TERRAIN_KEYS = ("slope_deg", "surface", "summary")


@dataclass(frozen=True)
class Surface:
    """Contact parameters of a ground surface (Bullet units)."""

    name: str
    lateral_friction: float  # Coulomb coefficient (dimensionless)
    spinning_friction: float  # m (Bullet's torsional friction)
    rolling_friction: float  # m
    contact_stiffness: float  # N/m; 0 = rigid contact
    contact_damping: float  # N*s/m
    restitution: float = 0.0
    pile_stiffness: float = 0.0  # N/m per contact point, tangential (bristle) spring; 0 = Bullet's rigid friction
    pile_damping: float = 0.0  # N*s/m per contact point, tangential damper of the pile

    def __post_init__(self):
        for key in SURFACE_KEYS:
            v = getattr(self, key)
            if not (isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v) and v >= 0):
                raise QlabError(f"surface {self.name!r}: {key} must be a finite number >= 0, got {v!r}")


@dataclass(frozen=True)
class Terrain:
    """One large plane of a surface, inclined by ``slope_deg`` about the y axis (+x climbs)."""

    name: str
    slope_deg: float  # deg, positive: the robot's +x heading climbs
    surface: Surface
    summary: str = ""

    def __post_init__(self):
        if not (math.isfinite(self.slope_deg) and -45.0 < self.slope_deg < 45.0):
            raise QlabError(f"terrain {self.name!r}: slope_deg must be in (-45, 45), got {self.slope_deg!r}")

    def gravity(self, g: float = 9.81) -> tuple[float, float, float]:
        """Gravity (m/s^2) in the plane's frame: the plane stays level, gravity tilts by the slope."""
        a = math.radians(self.slope_deg)
        return (-g * math.sin(a), 0.0, -g * math.cos(a))


def _load_table(path: Path | None = None) -> dict:
    if path is None:
        with resources.files("qlab").joinpath("data/terrains.toml").open("rb") as fh:
            return tomllib.load(fh)
    try:
        with open(path, "rb") as fh:
            return tomllib.load(fh)
    except (OSError, tomllib.TOMLDecodeError) as exc:
        raise QlabError(f"cannot read terrain file {path}: {exc}") from None


def terrain_names(path: Path | None = None) -> list[str]:
    """Names of the terrains defined in the table (built-in by default)."""
    return list(_load_table(path).get("terrains", {}))


def load_terrain(name: str | Terrain, path: Path | None = None) -> Terrain:
    """Load terrain ``name`` from the built-in table (or from ``path``, same layout).

    Raises:
        QlabError: unknown name (the message lists the valid ones) or bad parameters.
    """
    if isinstance(name, Terrain):
        return name
    table = _load_table(path)
    terrains = table.get("terrains", {})
    if name not in terrains:
        raise QlabError(f"unknown terrain {name!r}; valid: {', '.join(terrains)}")
    t = terrains[name]
    if not isinstance(t, dict):
        raise QlabError(f"terrain {name!r} must be a table")
    unknown = [k for k in t if k not in TERRAIN_KEYS]
    if unknown:
        raise QlabError(f"terrain {name!r}: unknown key {unknown[0]!r}; valid keys: {', '.join(TERRAIN_KEYS)}")
    sname = t.get("surface", "")
    surfaces = table.get("surfaces", {})
    if not isinstance(sname, str) or sname not in surfaces:
        raise QlabError(f"terrain {name!r}: unknown surface {sname!r}; valid: {', '.join(surfaces)}")
    s = surfaces[sname]
    unknown = [k for k in s if k not in SURFACE_KEYS]
    if unknown:
        raise QlabError(f"surface {sname!r}: unknown key {unknown[0]!r}; valid keys: {', '.join(SURFACE_KEYS)}")
    missing = [k for k in SURFACE_KEYS[:5] if k not in s]
    if missing:
        raise QlabError(f"surface {sname!r}: missing key {missing[0]!r}")
    slope = t.get("slope_deg", 0.0)
    if isinstance(slope, bool) or not isinstance(slope, int | float):
        raise QlabError(f"terrain {name!r}: slope_deg must be a number of degrees, got {slope!r}")
    return Terrain(
        name=name,
        slope_deg=float(slope),
        surface=Surface(name=sname, **s),
        summary=str(t.get("summary", "")),
    )
