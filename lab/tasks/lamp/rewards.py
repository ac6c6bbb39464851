"""Table 2 of [Lamp robot]: the reward of each learned behaviour, in the reading qlab adopts.

Table 2 gives, per behaviour, a shoulder and a head term in the scale ``s`` (1-10) of the
servo's state bin; its formulas are garbled in the paper's text. The reading (docs/lamp.md has
the argument):

============================  ============================  ==========================
Table 2 as printed            read as                        best scale
============================  ============================  ==========================
Human Coming (Shoulder)       ((10/2) - abs(s - 10/2)) - 10/2 = -|s - 5|   s = 5
  ``((s/2) - abs(s)) - s/2``
Human Coming (Head)           s/2 - s/4 = s/4 (as printed)    s = 10
Light On (Shoulder)           as Human Coming (Shoulder)      s = 5
Light On (Head)               ((10/2) - s)/2 (as printed)      s = 1
============================  ============================  ==========================

The light has no term in Table 2; the paper's light behaviour "turns on the lamp light on the
desk" (Fig. 5), so qlab adds -1 in the light behaviour while the head faces the desk (head scale
1, Table 2's best) with the light off, and nothing elsewhere or in the person behaviour. (A
penalty for the light being off everywhere would make the reward depend on something Table 1's
state does not hold, the light, in every state; tied to the goal posture it only decides the
choice the goal posture offers: light on or not.) The reward of a tick is that of the posture (and light) the
tick ends in. Its best value is 2.0 for the light behaviour (the value the paper's Fig. 8 rises
to) and 2.5 for the person behaviour.
"""

from __future__ import annotations

import dataclasses

from qlab.errors import QlabError
from qlab.tasks.lamp.spaces import ANGLE_BINS

__all__ = [
    "LEARNED",
    "Reading",
    "QLAB_READING",
    "SHOULDER_READINGS",
    "LIGHT_READINGS",
    "reward",
    "goal_posture",
    "best_reward",
    "shoulder_term",
    "head_term",
    "light_term",
]

# The readings of Table 2 a robustness study varies, each with what the paper prints (docs/lamp.md).
SHOULDER_READINGS = {
    "centred": "Table 2 prints the shoulder term as '((s/2) - abs(s)) - s/2'; read with s/2 as the middle of the "
    "1-10 scale inside abs: ((10/2) - abs(s - 10/2)) - 10/2 = -|s - 5|, best with the shoulder upright (qlab's)",
    "as printed": "the shoulder term exactly as Table 2 prints it, ((s/2) - abs(s)) - s/2 = -s for s >= 1, best at "
    "s = 1 (the shoulder at the end of its range)",
}
LIGHT_READINGS = {
    "at the desk": "Table 2 has no light term; the light behaviour 'turns on the lamp light on the desk' (Fig. 5): "
    "-1 with the head at the desk (scale 1) and the light off (qlab's)",
    "whenever off": "the same sentence read as 'a lit lamp is better': -1 in the light behaviour whenever the light "
    "is off",
    "none": "Table 2 as printed: no light term (the light is then not part of the light behaviour's goal)",
}


@dataclasses.dataclass(frozen=True)
class Reading:
    """How Table 2 is read: the shoulder term and the light term (see the two tables above)."""

    shoulder: str = "centred"
    light: str = "at the desk"

    def __post_init__(self):
        if self.shoulder not in SHOULDER_READINGS:
            raise QlabError(f"unknown shoulder reading {self.shoulder!r}; choose {', '.join(SHOULDER_READINGS)}")
        if self.light not in LIGHT_READINGS:
            raise QlabError(f"unknown light reading {self.light!r}; choose {', '.join(LIGHT_READINGS)}")


QLAB_READING = Reading()

LEARNED = ("person", "light")  # the learned behaviours, each with its own Q table
_HALF = ANGLE_BINS / 2  # 10/2 in Table 2


def _check(behaviour: str) -> None:
    if behaviour not in LEARNED:
        raise QlabError(f"unknown learned behaviour {behaviour!r}; choose one of {', '.join(LEARNED)}")


def shoulder_term(behaviour: str, s: int, reading: Reading = QLAB_READING) -> float:
    """Table 2's shoulder term at scale ``s`` (1-10): -|s - 5| for both behaviours (as printed: -s)."""
    _check(behaviour)
    if reading.shoulder == "as printed":
        return (s / 2 - abs(s)) - s / 2
    return (_HALF - abs(s - _HALF)) - _HALF


def head_term(behaviour: str, s: int) -> float:
    """Table 2's head term at scale ``s`` (1-10): s/4 (person), (5 - s)/2 (light)."""
    _check(behaviour)
    if behaviour == "person":
        return s / 2 - s / 4
    return (_HALF - s) / 2


def light_term(behaviour: str, light: bool, head_s: int, reading: Reading = QLAB_READING) -> float:
    """The light term (qlab's): -1 in the light behaviour with the head at scale 1 and the light off."""
    _check(behaviour)
    if behaviour != "light" or light or reading.light == "none":
        return 0.0
    return -1.0 if (reading.light == "whenever off" or head_s == 1) else 0.0


def reward(behaviour: str, shoulder_bin: int, head_bin: int, light: bool, reading: Reading = QLAB_READING) -> float:
    """Reward of ending a tick in these servo bins (0-9) with the light on / off."""
    return (
        shoulder_term(behaviour, shoulder_bin + 1, reading)
        + head_term(behaviour, head_bin + 1)
        + light_term(behaviour, light, head_bin + 1, reading)
    )


def goal_posture(behaviour: str, reading: Reading = QLAB_READING) -> tuple[int, int, bool | None]:
    """(shoulder bin, head bin, light) where ``reward`` is largest (light None: either)."""
    _check(behaviour)
    bins = range(ANGLE_BINS)
    sh = max(bins, key=lambda b: (shoulder_term(behaviour, b + 1, reading), -b))
    hd = max(bins, key=lambda b: (head_term(behaviour, b + 1), -b))
    return sh, hd, (True if behaviour == "light" and reading.light != "none" else None)


def best_reward(behaviour: str, reading: Reading = QLAB_READING) -> float:
    """The largest reward of a tick in ``behaviour``."""
    sh, hd, light = goal_posture(behaviour, reading)
    return reward(behaviour, sh, hd, bool(light), reading)
