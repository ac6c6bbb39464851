"""What happens around the lamp, tick by tick: the learning scenarios and scripted timelines.

A :class:`Timeline` is a sequence of :class:`Tick` s: where the person stands (cm from the lamp,
None: nobody within sight), where the desk object stands (x, y cm from the lamp's base centre,
None: no object) and whether the stop switch is pressed. Entry ``t`` is the scene during tick
``t``; a timeline of T ticks has T + 1 entries (the scene before the first tick, then after
each one).

Learning scenarios ([Lamp robot] 3-1: "a learning scenario repeated"), qlab's choice since the
paper gives no script (docs/lamp.md):

- ``person``: a person walks towards the lamp from 2 m (where the behaviour's trigger starts to
  hold) at 0.4 m/s (10 cm per 0.25 s tick) and stops at 50 cm, then stands; 40 ticks (10 s).
- ``light``: the person stands at the desk (50 cm) and an object stands on the desk within 30 cm
  of the lamp, at one of :data:`OBJECT_PLACEMENTS` drawn per scenario; 40 ticks.

Each scenario starts from a posture drawn uniformly from the 100 servo postures, light off.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from qlab.errors import QlabError
from qlab.paper import LAMP_PARAMS
from qlab.tasks.lamp.rewards import LEARNED
from qlab.tasks.lamp.spaces import ANGLE_BINS

__all__ = [
    "Tick",
    "Timeline",
    "LEARNING_TICKS",
    "WALK_CM_PER_TICK",
    "OBJECT_PLACEMENTS",
    "learning_timeline",
    "learning_configurations",
    "database_configurations",
    "draw_start",
    "demo_timeline",
]

LEARNING_TICKS = 40  # ticks per learning scenario (10 s at 0.25 s per tick)
WALK_CM_PER_TICK = 10.0  # 0.4 m/s at 0.25 s per tick
PERSON_FROM_CM = float(LAMP_PARAMS["person_trigger_cm"])  # 200 cm
PERSON_TO_CM = float(LAMP_PARAMS["person_stop_cm"])  # 50 cm
OBJECT_PLACEMENTS = ((15.0, 0.0), (20.0, -5.0), (25.0, 5.0), (28.0, 0.0))  # cm, all within 30 cm of the lamp


@dataclass(frozen=True)
class Tick:
    """The scene during one tick.

    Attributes:
        person_cm: the person's distance from the lamp (cm), None if nobody is there.
        object_xy_cm: the desk object's (x, y) from the lamp's base centre (cm), None if none.
        stop: the stop switch is pressed.
    """

    person_cm: float | None = None
    object_xy_cm: tuple[float, float] | None = None
    stop: bool = False

    def key(self) -> tuple:
        """Hashable identity of the scene configuration (person, object), without the switch."""
        return (self.person_cm, self.object_xy_cm)


@dataclass(frozen=True)
class Timeline:
    """A named sequence of ticks (``len(ticks) - 1`` control ticks)."""

    name: str
    ticks: tuple[Tick, ...]

    @property
    def n_ticks(self) -> int:
        """Control ticks in the timeline."""
        return len(self.ticks) - 1


def _walk(t: int, start_cm: float = PERSON_FROM_CM) -> float:
    return max(PERSON_TO_CM, start_cm - WALK_CM_PER_TICK * t)


def learning_timeline(behaviour: str, placement: int = 0, ticks: int = LEARNING_TICKS) -> Timeline:
    """The learning scenario of ``behaviour`` ("person" or "light") with object placement index."""
    if behaviour not in LEARNED:
        raise QlabError(f"unknown learned behaviour {behaviour!r}; choose one of {', '.join(LEARNED)}")
    if behaviour == "person":
        return Timeline("person", tuple(Tick(person_cm=_walk(t)) for t in range(ticks + 1)))
    if not 0 <= placement < len(OBJECT_PLACEMENTS):
        raise QlabError(f"placement must be in [0, {len(OBJECT_PLACEMENTS)}), got {placement!r}")
    obj = OBJECT_PLACEMENTS[placement]
    return Timeline("light", tuple(Tick(person_cm=PERSON_TO_CM, object_xy_cm=obj) for _ in range(ticks + 1)))


def learning_configurations(behaviour: str) -> list[Tick]:
    """Every distinct scene configuration the learning scenarios of ``behaviour`` visit."""
    n = len(OBJECT_PLACEMENTS) if behaviour == "light" else 1
    seen: dict[tuple, Tick] = {}
    for k in range(n):
        for tick in learning_timeline(behaviour, k).ticks:
            seen.setdefault(tick.key(), Tick(tick.person_cm, tick.object_xy_cm))
    return list(seen.values())


def database_configurations() -> list[Tick]:
    """The scene configurations a lamp database is built for: both learning scenarios, and nobody there."""
    return learning_configurations("person") + learning_configurations("light") + [Tick()]


def draw_start(rng: np.random.Generator, behaviour: str) -> tuple[tuple[int, int], int]:
    """A scenario's random start: ((shoulder bin, head bin), object placement index)."""
    sh = int(rng.integers(ANGLE_BINS))
    hd = int(rng.integers(ANGLE_BINS))
    placement = int(rng.integers(len(OBJECT_PLACEMENTS))) if behaviour == "light" else 0
    return (sh, hd), placement


def demo_timeline() -> Timeline:
    """The scripted scene of ``qlab lamp run`` (96 ticks, 24 s).

    Nobody for 8 ticks (Ready); a person enters 3 m away and walks in at 0.4 m/s, within 2 m at
    tick 18 (person approaching), stops at 50 cm at tick 33; an object is set down 20 cm in
    front of the lamp at tick 52 (light on the desk); the stop switch is pressed at tick 80 and
    released at tick 88, when the object is taken away (person approaching again).
    """
    ticks = []
    for t in range(97):
        person = None if t < 8 else _walk(t - 8, 300.0)
        obj = (20.0, 0.0) if 52 <= t < 88 else None
        ticks.append(Tick(person_cm=person, object_xy_cm=obj, stop=80 <= t < 88))
    return Timeline("demo", tuple(ticks))
