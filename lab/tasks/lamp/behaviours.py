"""The lamp's behaviours and their subsumption coordinator ([Lamp robot] 2-1, Figs. 1-2).

Four layers, lowest to highest priority: **ready** (waiting), **person** (a person is
approaching: from 2 m, until about 50 cm), **light** (an object within about 30 cm: light the
desk), **stop**. A layer whose trigger holds subsumes every layer below it; Ready always holds.
The two middle layers are learned, each with its own Q table; Ready and Stop are fixed:

- ready: back to the rest posture (shoulder and head at bin 4, 72-90 deg), one servo bin per
  tick, light off first.
- stop: hold the servos where they are, light off.

Triggers are read from the scene (:class:`Percept`): the person's distance from the lamp, the
object's distance from the lamp's base, the stop switch. The paper judges them from the distance
sensor; one sonar that the behaviours themselves turn cannot tell a person from an object, so
qlab takes them from the scene (docs/lamp.md) and keeps the sonar for the learned state.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass

import numpy as np
from qlab.errors import QlabError
from qlab.paper import LAMP_PARAMS
from qlab.tasks.lamp.rewards import LEARNED
from qlab.tasks.lamp.scenarios import Tick, Timeline
from qlab.tasks.lamp.spaces import ACTIONS, N_ACTIONS, N_STATES, distance_bin, encode

__all__ = ["Percept", "Behaviour", "BEHAVIOURS", "REST_POSTURE", "Coordinator", "TickRecord", "run_timeline"]

REST_POSTURE = (4, 4)  # shoulder, head bins of Ready
PERSON_CM = float(LAMP_PARAMS["person_trigger_cm"])
OBJECT_CM = float(LAMP_PARAMS["object_trigger_cm"])


@dataclass(frozen=True)
class Percept:
    """What the coordinator sees at a tick.

    Attributes:
        tick: the scene (person, object, stop switch).
        shoulder_bin, head_bin: measured servo bins.
        distance_cm: the sonar reading (cm), None: no echo.
        light: the light is on.
    """

    tick: Tick
    shoulder_bin: int
    head_bin: int
    distance_cm: float | None
    light: bool

    @property
    def state(self) -> int:
        """Table 1 state id."""
        return encode(self.shoulder_bin, self.head_bin, distance_bin(self.distance_cm))


def _person(p: Percept) -> bool:
    return p.tick.person_cm is not None and p.tick.person_cm <= PERSON_CM


def _object(p: Percept) -> bool:
    o = p.tick.object_xy_cm
    return o is not None and float(np.hypot(*o)) <= OBJECT_CM


def _ready_action(p: Percept) -> int | None:
    if p.light:
        return ACTIONS.index("light_off")
    if p.shoulder_bin != REST_POSTURE[0]:
        return ACTIONS.index("shoulder_up" if p.shoulder_bin < REST_POSTURE[0] else "shoulder_down")
    if p.head_bin != REST_POSTURE[1]:
        return ACTIONS.index("head_up" if p.head_bin < REST_POSTURE[1] else "head_down")
    return None


def _stop_action(p: Percept) -> int | None:
    return ACTIONS.index("light_off") if p.light else None


@dataclass(frozen=True)
class Behaviour:
    """One layer.

    Attributes:
        name: "ready", "person", "light" or "stop".
        level: priority (0 lowest).
        trigger: does the layer want control at this percept.
        learned: acts greedily on its own Q table (else ``fixed``).
        fixed: the action of a fixed layer (None: hold).
        description: one line for the help and the docs.
    """

    name: str
    level: int
    trigger: Callable[[Percept], bool]
    learned: bool
    fixed: Callable[[Percept], int | None] | None
    description: str


BEHAVIOURS: Mapping[str, Behaviour] = {
    b.name: b
    for b in (
        Behaviour("ready", 0, lambda p: True, False, _ready_action, "waiting: rest posture, light off"),
        Behaviour("person", 1, _person, True, None, "a person within 2 m: turn towards the person"),
        Behaviour("light", 2, _object, True, None, "an object within 30 cm: face the desk, light on"),
        Behaviour("stop", 3, lambda p: p.tick.stop, False, _stop_action, "stop switch: hold, light off"),
    )
}
assert tuple(BEHAVIOURS) == tuple(LAMP_PARAMS["behaviours"])


class Coordinator:
    """Subsumption: the highest layer whose trigger holds acts; each learned layer has its Q table.

    Args:
        q_tables: {"person": (1000, 6), "light": (1000, 6)} Q tables.
    """

    def __init__(self, q_tables: Mapping[str, np.ndarray]):
        missing = [b for b in LEARNED if b not in q_tables]
        if missing:
            raise QlabError(f"the coordinator needs a Q table for {', '.join(missing)}")
        unknown = [k for k in q_tables if k not in LEARNED]
        if unknown:
            raise QlabError(f"unknown behaviour {unknown[0]!r}; learned behaviours: {', '.join(LEARNED)}")
        self.q = {}
        for k in LEARNED:
            q = np.asarray(q_tables[k], dtype=np.float64)
            if q.shape != (N_STATES, N_ACTIONS):
                raise QlabError(f"Q table of {k!r} has shape {q.shape}, expected {(N_STATES, N_ACTIONS)}")
            self.q[k] = q
        self.layers = sorted(BEHAVIOURS.values(), key=lambda b: -b.level)

    def winner(self, p: Percept) -> Behaviour:
        """The highest layer whose trigger holds."""
        for b in self.layers:
            if b.trigger(p):
                return b
        raise AssertionError("ready always holds")

    def decide(self, p: Percept) -> tuple[str, int | None]:
        """(winning layer, its action id or None for hold)."""
        b = self.winner(p)
        if b.learned:
            return b.name, int(np.argmax(self.q[b.name][p.state]))
        return b.name, b.fixed(p)


@dataclass(frozen=True)
class TickRecord:
    """One tick of a coordinated run: who won, what it did, what the lamp sensed."""

    tick: int
    winner: str
    action: str
    person_cm: float | None
    object_cm: float | None
    stop: bool
    distance_cm: float | None
    shoulder_deg: float
    head_deg: float
    light: bool

    def to_dict(self) -> dict:
        """JSON-able dict."""
        return dict(self.__dict__)


def run_timeline(
    backend, coordinator: Coordinator, timeline: Timeline, *, start=REST_POSTURE, observer=None
) -> list[TickRecord]:
    """Run a scripted timeline under the coordinator; one record per tick (the decision and its outcome).

    Args:
        backend: scene or database backend.
        coordinator: the subsumption coordinator.
        timeline: the scene tick by tick.
        start: start posture bins.
        observer: called as ``observer(record)`` after every tick (e.g. to render a frame).
    """
    obs = backend.begin(timeline.ticks[0], start)
    out = []
    for t in range(timeline.n_ticks):
        tick = timeline.ticks[t]
        p = Percept(tick, obs.shoulder_bin, obs.head_bin, obs.distance_cm, obs.light)
        name, a = coordinator.decide(p)
        obs = backend.step(a, timeline.ticks[t + 1])
        o = tick.object_xy_cm
        rec = TickRecord(
            tick=t,
            winner=name,
            action="hold" if a is None else ACTIONS[a],
            person_cm=tick.person_cm,
            object_cm=None if o is None else float(np.hypot(*o)),
            stop=tick.stop,
            distance_cm=p.distance_cm,
            shoulder_deg=float(obs.angles_deg[0]),
            head_deg=float(obs.angles_deg[1]),
            light=obs.light,
        )
        out.append(rec)
        if observer is not None:
            observer(rec)
    return out
