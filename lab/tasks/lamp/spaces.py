"""Table 1 of [Lamp robot]: the lamp's states and actions.

State: the shoulder angle, the head angle and the ultrasonic distance, each in 10 equal bins
(180/10 = 18 deg; 300/10 = 30 cm), 10 x 10 x 10 = 1000 states. ``state = 100 * shoulder_bin +
10 * head_bin + distance_bin`` with 0-based bins; Table 2's scale ``s`` (1-10) is ``bin + 1``.
A reading with no echo (nothing within 3 m) falls in the last distance bin, as a reading of
300 cm would.

Actions (section 2-2: servo up / down, light on / off) for the two servos:
0 shoulder up, 1 shoulder down, 2 head up, 3 head down, 4 light on, 5 light off. A servo action
moves that servo's target by one bin (18 deg), clipped to 0-180 deg.
"""

from __future__ import annotations

import math

from qlab.errors import QlabError
from qlab.paper import LAMP_PARAMS

__all__ = [
    "ANGLE_BINS",
    "DISTANCE_BINS",
    "N_STATES",
    "ACTIONS",
    "N_ACTIONS",
    "BIN_DEG",
    "BIN_CM",
    "angle_bin",
    "distance_bin",
    "bin_centre_deg",
    "encode",
    "decode",
    "apply_action",
]

ANGLE_BINS = int(LAMP_PARAMS["angle_bins"])
DISTANCE_BINS = int(LAMP_PARAMS["distance_bins"])
N_STATES = ANGLE_BINS * ANGLE_BINS * DISTANCE_BINS
ANGLE_RANGE = LAMP_PARAMS["servo_range_deg"]
DISTANCE_RANGE = LAMP_PARAMS["distance_range_cm"]
BIN_DEG = (ANGLE_RANGE[1] - ANGLE_RANGE[0]) / ANGLE_BINS  # 18 deg
BIN_CM = DISTANCE_RANGE[1] / DISTANCE_BINS  # 30 cm (Table 1: 300/10)
ACTIONS = ("shoulder_up", "shoulder_down", "head_up", "head_down", "light_on", "light_off")
N_ACTIONS = len(ACTIONS)
assert N_STATES == LAMP_PARAMS["n_states"]


def angle_bin(deg: float) -> int:
    """Bin (0-9) of a servo angle in degrees; angles outside 0-180 fall in the end bins."""
    if not math.isfinite(deg):
        raise QlabError(f"servo angle must be finite, got {deg!r}")
    return min(ANGLE_BINS - 1, max(0, int((deg - ANGLE_RANGE[0]) // BIN_DEG)))


def distance_bin(cm: float | None) -> int:
    """Bin (0-9) of an ultrasonic reading in cm; None (no echo) is the last bin."""
    if cm is None:
        return DISTANCE_BINS - 1
    if math.isnan(cm):
        return DISTANCE_BINS - 1
    return min(DISTANCE_BINS - 1, max(0, int(cm // BIN_CM)))


def bin_centre_deg(b: int) -> float:
    """Centre angle (deg) of servo bin ``b``: 9, 27, ..., 171."""
    return ANGLE_RANGE[0] + (int(b) + 0.5) * BIN_DEG


def encode(shoulder_bin: int, head_bin: int, dist_bin: int) -> int:
    """State id (0-999) of the three bins."""
    for name, v, n in (
        ("shoulder", shoulder_bin, ANGLE_BINS),
        ("head", head_bin, ANGLE_BINS),
        ("distance", dist_bin, DISTANCE_BINS),
    ):
        if not 0 <= int(v) < n:
            raise QlabError(f"{name} bin must be in [0, {n}), got {v!r}")
    return (int(shoulder_bin) * ANGLE_BINS + int(head_bin)) * DISTANCE_BINS + int(dist_bin)


def decode(state: int) -> tuple[int, int, int]:
    """(shoulder bin, head bin, distance bin) of a state id."""
    if isinstance(state, bool) or not 0 <= int(state) < N_STATES:
        raise QlabError(f"state must be in [0, {N_STATES}), got {state!r}")
    s = int(state)
    return s // (ANGLE_BINS * DISTANCE_BINS), (s // DISTANCE_BINS) % ANGLE_BINS, s % DISTANCE_BINS


def apply_action(targets: tuple[int, int], light: bool, action: int | None) -> tuple[tuple[int, int], bool]:
    """The servo target bins and light after ``action`` (None: hold everything)."""
    sh, hd = targets
    if action is None:
        return (sh, hd), light
    if isinstance(action, bool) or not 0 <= int(action) < N_ACTIONS:
        raise QlabError(f"action must be in [0, {N_ACTIONS}) ({', '.join(ACTIONS)}), got {action!r}")
    a = int(action)
    top = ANGLE_BINS - 1
    if a == 0:
        sh = min(top, sh + 1)
    elif a == 1:
        sh = max(0, sh - 1)
    elif a == 2:
        hd = min(top, hd + 1)
    elif a == 3:
        hd = max(0, hd - 1)
    elif a == 4:
        light = True
    else:
        light = False
    return (sh, hd), light
