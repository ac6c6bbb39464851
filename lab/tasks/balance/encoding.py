"""States, actions and rewards of the biped's balance task, [Park 2004] section 3.2 and Fig. 6.

297 states = 9 (variation of the ankle roll) x 3 (its angular velocity) x 11 (variation of the
ZMP's y). A value on a bin edge falls in the upper bin. The state id is
``(i_angle * 3 + i_velocity) * 11 + i_zmp``.

- Variation of the ankle roll, deg from the standing posture; edges -10, -6, -3, -1, 1, 3, 6, 10.
- Angular velocity of the ankle roll, deg per 20 ms tick; Fig. 6 labels the three bins -0.5, 0,
  +0.5 (the three action speeds), so the edges are the midpoints -0.25 and +0.25.
- Variation of the ZMP's y, mm from the standing ZMP; edges -70, -45, -25, -12, -4, 4, 12, 25,
  45, 70.

Actions: ankle roll velocity +0.5, 0, -0.5 deg per 20 ms (ids 0, 1, 2). Rewards: +100 for an
action opposite to the external force, -100 when the angle or ZMP constraint is exceeded (a
failure), otherwise 50 / (10 + |ZMP_y|) (ZMP_y in mm).
"""

from __future__ import annotations

import math

import numpy as np
from qlab.errors import QlabError
from qlab.paper import PARK_BIPED

__all__ = [
    "ANGLE_EDGES_DEG",
    "VELOCITY_EDGES_DEG",
    "ZMP_EDGES_MM",
    "ACTIONS_DEG",
    "N_STATES",
    "N_ACTIONS",
    "encode",
    "decode",
    "bin_labels",
    "reward",
    "resists",
]

ANGLE_EDGES_DEG = np.array(PARK_BIPED["ankle_roll_edges_deg"])
_V = PARK_BIPED["ankle_velocity_values_deg"]
VELOCITY_EDGES_DEG = np.array([(_V[0] + _V[1]) / 2, (_V[1] + _V[2]) / 2])
ZMP_EDGES_MM = np.array(PARK_BIPED["zmp_y_edges_mm"])
ACTIONS_DEG = tuple(PARK_BIPED["actions_deg_per_tick"])
N_ANGLE, N_VEL, N_ZMP = len(ANGLE_EDGES_DEG) + 1, len(VELOCITY_EDGES_DEG) + 1, len(ZMP_EDGES_MM) + 1
N_STATES = N_ANGLE * N_VEL * N_ZMP
N_ACTIONS = len(ACTIONS_DEG)
assert N_STATES == PARK_BIPED["n_states"]


def _finite(name: str, v) -> float:
    v = float(v)
    if not math.isfinite(v):
        raise QlabError(f"{name} must be finite, got {v!r}")
    return v


def encode(angle_deg: float, velocity_deg: float, zmp_y_mm: float) -> int:
    """The state id of an ankle roll variation (deg), its velocity (deg / tick) and ZMP_y variation (mm)."""
    i = int(np.searchsorted(ANGLE_EDGES_DEG, _finite("angle", angle_deg), side="right"))
    j = int(np.searchsorted(VELOCITY_EDGES_DEG, _finite("velocity", velocity_deg), side="right"))
    k = int(np.searchsorted(ZMP_EDGES_MM, _finite("zmp_y", zmp_y_mm), side="right"))
    return (i * N_VEL + j) * N_ZMP + k


def decode(state: int) -> tuple[int, int, int]:
    """(angle bin, velocity bin, ZMP bin) of a state id."""
    if isinstance(state, bool) or not isinstance(state, int | np.integer) or not 0 <= state < N_STATES:
        raise QlabError(f"state must be an integer in [0, {N_STATES}), got {state!r}")
    state = int(state)
    return state // (N_VEL * N_ZMP), (state // N_ZMP) % N_VEL, state % N_ZMP


def _interval(edges: np.ndarray, i: int) -> tuple[float, float]:
    lo = -math.inf if i == 0 else float(edges[i - 1])
    hi = math.inf if i == len(edges) else float(edges[i])
    return lo, hi


def bin_labels(state: int) -> dict:
    """The three intervals [lo, hi) of a state, in deg, deg / tick and mm."""
    i, j, k = decode(state)
    return {
        "angle_deg": _interval(ANGLE_EDGES_DEG, i),
        "velocity_deg": _interval(VELOCITY_EDGES_DEG, j),
        "zmp_y_mm": _interval(ZMP_EDGES_MM, k),
    }


def resists(action: int, push_n: float) -> bool:
    """Whether ``action`` moves the pelvis against a push of ``push_n`` N (+: towards +y).

    A positive ankle roll moves the pelvis towards +y, so a push towards +y is resisted by a
    negative ankle roll velocity, and vice versa; no push, or a zero velocity, resists nothing.
    """
    v = ACTIONS_DEG[action]
    return push_n != 0.0 and v != 0.0 and (v > 0) != (push_n > 0)


def reward(action: int, push_n: float, zmp_y_mm: float, failed: bool) -> float:
    """The reward of [Park 2004] 3.2 for one control tick.

    Args:
        action: the action id taken.
        push_n: the external force during the tick, N (+: towards +y; 0: none).
        zmp_y_mm: the ZMP's y variation after the tick, mm.
        failed: the angle or ZMP constraint was exceeded.
    """
    if failed:
        return float(PARK_BIPED["reward_failure"])
    if resists(action, push_n):
        return float(PARK_BIPED["reward_resist"])
    return PARK_BIPED["reward_instant_numerator"] / (PARK_BIPED["reward_instant_offset_mm"] + abs(zmp_y_mm))
