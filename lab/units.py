"""Small truths used everywhere, defined once: reward -> measure -> unit, angles, the home posture.

No module keeps its own copy of these; a test checks that nothing redefines them.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["REWARD_MEASURE", "UNITS", "wrap_deg", "bearing_deg", "direction_deg", "home_posture"]

REWARD_MEASURE = {"rx": "dx", "ry": "dy", "ryaw": "dyaw"}  # reward name -> the measure it normalises
UNITS = {"dx": "mm", "dy": "mm", "dyaw": "deg", "tilt": "deg"}  # measure -> unit


def wrap_deg(a: float) -> float:
    """An angle difference in degrees wrapped into (-180, 180]."""
    d = (float(a) + 180.0) % 360.0 - 180.0
    return 180.0 if d == -180.0 else d


def bearing_deg(a: float) -> float:
    """An absolute angle in degrees brought into [0, 360)."""
    d = float(a) % 360.0
    return 0.0 if d == 360.0 else d


def direction_deg(x: float, y: float) -> float:
    """The direction of the vector (x, y) in degrees counter-clockwise from +x, in [0, 360)."""
    return bearing_deg(math.degrees(math.atan2(float(y), float(x))))


def home_posture(postures) -> int:
    """The posture closest to all joints at 0 degrees (the straight caterpillar, the level starfish)."""
    return int(np.argmin(np.abs(np.asarray(postures, dtype=np.float64)).sum(axis=1)))
