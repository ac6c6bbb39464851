"""Where a lamp tick happens: the PyBullet scene (on-line) or the lamp's reward database (off-line).

Both backends answer the same two calls, so one learning loop (:mod:`.learning`) and one
coordinator (:mod:`.behaviours`) run on either:

- ``begin(tick, start, light) -> Observation``: put the lamp at the centre of the start bins,
  the scene as ``tick`` says; observe.
- ``step(action, tick) -> Observation``: apply the action (servo target one bin up / down,
  light on / off, None: hold), let the scene be ``tick`` during the tick, observe at its end.

:class:`SceneBackend` simulates every tick in PyBullet, as the paper's simulation did.
:class:`DatabaseBackend` looks the outcome up in a :class:`LampDatabase`, built by
:func:`build_database` by executing every (posture, action) of the lamp in the scene and
reading the sensor at every posture in every scene configuration the scenarios visit, several
times with the sensor's noise: the reward-database method of [Hara], applied to the lamp. The
lookup side needs numpy only.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from qlab.errors import QlabError
from qlab.tasks.lamp.scenarios import Tick
from qlab.tasks.lamp.spaces import ANGLE_BINS, N_ACTIONS, angle_bin, apply_action, bin_centre_deg

__all__ = ["Observation", "SceneBackend", "DatabaseBackend", "LampDatabase", "build_database", "DB_FORMAT_VERSION"]

DB_FORMAT = "qlab-lamp-db"
DB_FORMAT_VERSION = 1
N_POSTURES = ANGLE_BINS * ANGLE_BINS


@dataclass(frozen=True)
class Observation:
    """What the lamp knows at the end of a tick.

    Attributes:
        shoulder_bin: measured shoulder angle's bin (0-9).
        head_bin: measured head angle's bin (0-9).
        distance_cm: ultrasonic reading (cm), None: no echo within 3 m.
        light: the light is on.
        angles_deg: measured (shoulder, head) angles (deg).
    """

    shoulder_bin: int
    head_bin: int
    distance_cm: float | None
    light: bool
    angles_deg: tuple[float, float]


class SceneBackend:
    """Ticks simulated in a :class:`qlab.sim.lamp.LampScene` (the on-line way).

    Args:
        scene: the scene (default: a new one with the shipped lamp, closed by :meth:`close`).
        noise_rng: the random stream of the sensor's noise.
    """

    method = "online"

    def __init__(self, scene=None, *, noise_rng: np.random.Generator, description=None):
        from qlab.sim.lamp import LampScene

        self._own = scene is None
        self.scene = scene if scene is not None else LampScene(description)
        self.rng = noise_rng
        self.targets = (0, 0)
        self.light = False

    def _set_tick(self, tick: Tick) -> None:
        s = self.scene
        if tick.person_cm != s.person_cm:
            s.place_person(tick.person_cm)
        if tick.object_xy_cm != s.object_xy_cm:
            s.place_object(tick.object_xy_cm)

    def _observe(self) -> Observation:
        sh, hd = self.scene.angles_deg()
        return Observation(angle_bin(sh), angle_bin(hd), self.scene.sensor_cm(self.rng), self.light, (sh, hd))

    def begin(self, tick: Tick, start: tuple[int, int], light: bool = False) -> Observation:
        """Lamp at the centre of the ``start`` bins, the scene as ``tick``; observe."""
        self.targets = (int(start[0]), int(start[1]))
        self.light = bool(light)
        self._set_tick(tick)
        self.scene.set_posture(bin_centre_deg(self.targets[0]), bin_centre_deg(self.targets[1]))
        self.scene.set_light(self.light)
        return self._observe()

    def step(self, action: int | None, tick: Tick) -> Observation:
        """Apply ``action``, simulate one tick with the scene as ``tick``; observe."""
        self.targets, light = apply_action(self.targets, self.light, action)
        if light != self.light:
            self.light = light
            self.scene.set_light(light)
        self.scene.command(bin_centre_deg(self.targets[0]), bin_centre_deg(self.targets[1]))
        self._set_tick(tick)
        self.scene.tick()
        return self._observe()

    def close(self) -> None:
        """Close the scene if this backend made it."""
        if self._own:
            self.scene.close()


@dataclass(frozen=True, eq=False)
class LampDatabase:
    """The lamp's reward database: every (posture, action) outcome and every sensor reading, measured.

    Postures are ``10 * shoulder_bin + head_bin``; configurations are scene configurations
    (person distance, object position) as in :class:`qlab.tasks.lamp.scenarios.Tick`.

    Attributes:
        next_posture: (100, 6, 2) int measured (shoulder, head) bins after executing the action
            from the posture's bin centres (light actions included: the servos hold).
        angles_after: (100, 6, 2) float measured angles after the action (deg).
        configs: (C, 3) float person cm, object x cm, object y cm (NaN: absent).
        readings: (C, 100, R) float ultrasonic readings with noise (cm; NaN: no echo).
        meta: provenance (lamp description hash, scene settings, seed, timings).
    """

    next_posture: np.ndarray
    angles_after: np.ndarray
    configs: np.ndarray
    readings: np.ndarray
    meta: dict = field(default_factory=dict)

    def __post_init__(self):
        if self.next_posture.shape != (N_POSTURES, N_ACTIONS, 2):
            raise QlabError(f"lamp database: next_posture has shape {self.next_posture.shape}")
        if self.readings.ndim != 3 or self.readings.shape[:2] != (len(self.configs), N_POSTURES):
            raise QlabError(f"lamp database: readings has shape {self.readings.shape}")
        index = {}
        for i, row in enumerate(self.configs):
            index[_config_key(row)] = i
        object.__setattr__(self, "_index", index)

    @property
    def repeats(self) -> int:
        """Noisy readings per (configuration, posture)."""
        return int(self.readings.shape[2])

    def config_index(self, tick: Tick) -> int:
        """Row of ``tick``'s scene configuration; QlabError if the database never measured it."""
        key = _tick_key(tick)
        i = self._index.get(key)
        if i is None:
            raise QlabError(
                f"the lamp database has no readings for person {tick.person_cm} cm, object {tick.object_xy_cm}; "
                "build it for the scenarios you run"
            )
        return i

    def save(self, path: str | os.PathLike) -> Path:
        """Write the database as one .npz file, published atomically by the formats layer."""
        from qlab.formats.h5io import write_npz_atomic

        arrays = {
            "format": np.array(DB_FORMAT),
            "format_version": np.array(DB_FORMAT_VERSION),
            "next_posture": self.next_posture,
            "angles_after": self.angles_after,
            "configs": self.configs,
            "readings": self.readings,
            "meta": np.array(json.dumps(self.meta)),
        }
        return write_npz_atomic(path, arrays)

    @classmethod
    def load(cls, path: str | os.PathLike) -> LampDatabase:
        """Read a database written by :meth:`save`; refuses other files and versions."""
        path = Path(path)
        if not path.is_file():
            raise QlabError(f"no lamp database at {path}")
        try:
            with np.load(path, allow_pickle=False) as z:
                if str(z["format"]) != DB_FORMAT:
                    raise QlabError(f"{path} is not a lamp database")
                if int(z["format_version"]) != DB_FORMAT_VERSION:
                    raise QlabError(
                        f"{path}: lamp database version {int(z['format_version'])}, this qlab reads {DB_FORMAT_VERSION}"
                    )
                return cls(
                    next_posture=z["next_posture"].astype(np.int64),
                    angles_after=z["angles_after"],
                    configs=z["configs"],
                    readings=z["readings"],
                    meta=json.loads(str(z["meta"])),
                )
        except (OSError, KeyError, ValueError) as exc:
            raise QlabError(f"{path} is not a readable lamp database ({exc})") from None


def _nan(v) -> float:
    return float("nan") if v is None else float(v)


def _config_row(tick: Tick) -> tuple[float, float, float]:
    ox, oy = tick.object_xy_cm if tick.object_xy_cm is not None else (None, None)
    return (_nan(tick.person_cm), _nan(ox), _nan(oy))


def _config_key(row) -> tuple:
    return tuple(None if math.isnan(float(v)) else round(float(v), 6) for v in row)


def _tick_key(tick: Tick) -> tuple:
    return _config_key(_config_row(tick))


def build_database(
    configurations: list[Tick],
    *,
    repeats: int = 10,
    seed: int = 0,
    scene=None,
    description=None,
    progress: bool = False,
) -> LampDatabase:
    """Execute every (posture, action) of the lamp and read the sensor in every configuration.

    Args:
        configurations: the scene configurations to read the sensor in (see
            :func:`qlab.tasks.lamp.scenarios.learning_configurations`).
        repeats: noisy readings per (configuration, posture), >= 1.
        seed: seed of the sensor noise.
        scene: a :class:`qlab.sim.lamp.LampScene` to use (default: a new one).
        description: the lamp of a new scene (default: the shipped lamp).
        progress: show a progress bar on stderr.

    Returns:
        The database; 600 executed ticks plus C x 100 x ``repeats`` readings.
    """
    from qlab.seeding import make_rng
    from qlab.sim.lamp import LampScene
    from tqdm import tqdm

    if isinstance(repeats, bool) or not isinstance(repeats, int) or repeats < 1:
        raise QlabError(f"repeats must be an integer >= 1, got {repeats!r}")
    if not configurations:
        raise QlabError("build_database needs at least one scene configuration")
    t0, c0 = time.perf_counter(), time.process_time()
    own = scene is None
    scene = scene if scene is not None else LampScene(description)
    rng = make_rng(seed)
    bar = None
    try:
        nxt = np.zeros((N_POSTURES, N_ACTIONS, 2), dtype=np.int64)
        after = np.zeros((N_POSTURES, N_ACTIONS, 2))
        scene.place_person(None)
        scene.place_object(None)
        total = N_POSTURES * (N_ACTIONS + len(configurations))
        bar = tqdm(total=total, desc="lamp database", unit="tick", disable=not progress, leave=False)
        for p in range(N_POSTURES):
            sh, hd = divmod(p, ANGLE_BINS)
            for a in range(N_ACTIONS):
                scene.set_posture(bin_centre_deg(sh), bin_centre_deg(hd))
                targets, _ = apply_action((sh, hd), False, a)
                scene.command(bin_centre_deg(targets[0]), bin_centre_deg(targets[1]))
                scene.tick()
                ang = scene.angles_deg()
                after[p, a] = ang
                nxt[p, a] = (angle_bin(ang[0]), angle_bin(ang[1]))
                bar.update()
        t_exec = time.perf_counter() - t0
        rows = [_config_row(c) for c in configurations]
        readings = np.full((len(configurations), N_POSTURES, repeats), np.nan)
        for ci, c in enumerate(configurations):
            scene.place_person(c.person_cm)
            scene.place_object(c.object_xy_cm)
            for p in range(N_POSTURES):
                sh, hd = divmod(p, ANGLE_BINS)
                scene.set_posture(bin_centre_deg(sh), bin_centre_deg(hd))
                echo = scene.echo_m()
                for r in range(repeats):
                    v = scene.reading_from_echo(echo, rng)
                    readings[ci, p, r] = np.nan if v is None else v
                bar.update()
        bar.close()
        desc = scene.description
        meta = {
            "lamp_urdf_sha256": hashlib.sha256(Path(desc.urdf_path).read_bytes()).hexdigest(),
            "tick_s": scene.config.tick_s,
            "time_step": scene.config.time_step,
            "repeats": repeats,
            "seed": seed,
            "execute_s": t_exec,
            "total_s": time.perf_counter() - t0,
            "total_cpu_s": time.process_time() - c0,
        }
    finally:
        if bar is not None:
            bar.close()  # also on an interrupt: the message that follows starts on a clean line
        if own:
            scene.close()
    return LampDatabase(nxt, after, np.asarray(rows, dtype=np.float64), readings, meta)


class DatabaseBackend:
    """Ticks looked up in a :class:`LampDatabase` (the off-line way; numpy only).

    Args:
        db: the database.
        noise_rng: picks one of the stored noisy readings per observation.
    """

    method = "database"

    def __init__(self, db: LampDatabase, *, noise_rng: np.random.Generator):
        self.db = db
        self.rng = noise_rng
        self.posture = (0, 0)
        self.targets = (0, 0)
        self.light = False

    def _observe(self, tick: Tick) -> Observation:
        c = self.db.config_index(tick)
        p = self.posture[0] * ANGLE_BINS + self.posture[1]
        v = float(self.db.readings[c, p, int(self.rng.integers(self.db.repeats))])
        ang = (bin_centre_deg(self.posture[0]), bin_centre_deg(self.posture[1]))
        return Observation(self.posture[0], self.posture[1], None if math.isnan(v) else v, self.light, ang)

    def begin(self, tick: Tick, start: tuple[int, int], light: bool = False) -> Observation:
        """Lamp at the ``start`` bins, the scene as ``tick``; observe."""
        self.posture = self.targets = (int(start[0]), int(start[1]))
        self.light = bool(light)
        return self._observe(tick)

    def step(self, action: int | None, tick: Tick) -> Observation:
        """Look up the posture after ``action`` and a reading there with the scene as ``tick``."""
        self.targets, self.light = apply_action(self.targets, self.light, action)
        if action is not None:
            p = self.posture[0] * ANGLE_BINS + self.posture[1]
            self.posture = tuple(int(x) for x in self.db.next_posture[p, int(action)])
        return self._observe(tick)

    def close(self) -> None:
        """Nothing to close."""
