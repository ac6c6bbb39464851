"""The calibrated model: a robot and terrain with parameter values set, and its measured tables."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
from qlab.errors import QlabError
from qlab.measure.pools import worker_pool
from qlab.measure.tours import cycle_walk  # noqa: F401  (re-exported: calibration walks cycles)
from qlab.robots import RobotSpec
from qlab.terrains import Terrain

# Every parameter a calibration may free: name -> (where it lives, field, unit).
PARAMETERS = {
    "servo.dead_band_deg": ("servo", "dead_band_deg", "deg"),
    "servo.stall_torque_nm": ("servo", "stall_torque_nm", "N*m"),
    "servo.no_load_speed_dps": ("servo", "no_load_speed_dps", "deg/s"),
    "servo.proportional_band_deg": ("servo", "proportional_band_deg", "deg"),
    "servo.damping_nms": ("servo", "damping_nms", "N*m*s/rad"),
    "servo.rotor_inertia_kgm2": ("servo", "rotor_inertia_kgm2", "kg*m^2"),
    "carpet.pile_stiffness": ("surface", "pile_stiffness", "N/m"),
    "carpet.pile_damping": ("surface", "pile_damping", "N*s/m"),
    "carpet.lateral_friction": ("surface", "lateral_friction", "1"),
    "carpet.contact_stiffness": ("surface", "contact_stiffness", "N/m"),
    "carpet.contact_damping": ("surface", "contact_damping", "N*s/m"),
}


# ----- the model with parameters set --------------------------------------------------------
def with_parameters(robot: RobotSpec, terrain: Terrain, values: dict[str, float]) -> tuple[RobotSpec, Terrain]:
    """The robot and terrain with ``values`` (parameter name -> value) replacing their numbers."""
    servo, surface = {}, {}
    for name, v in values.items():
        if name not in PARAMETERS:
            raise QlabError(f"unknown parameter {name!r}; valid: {', '.join(PARAMETERS)}")
        where, field, _ = PARAMETERS[name]
        (servo if where == "servo" else surface)[field] = float(v)
    new_robot = dataclasses.replace(robot, servo=dataclasses.replace(robot.servo, **servo)) if servo else robot
    new_terrain = terrain
    if surface:
        new_terrain = dataclasses.replace(terrain, surface=dataclasses.replace(terrain.surface, **surface))
    return new_robot, new_terrain


def current_values(robot: RobotSpec, terrain: Terrain, names) -> dict[str, float]:
    """The values the robot and terrain files give the parameters ``names``."""
    out = {}
    for name in names:
        where, field, _ = PARAMETERS[name]
        out[name] = float(getattr(robot.servo if where == "servo" else terrain.surface, field))
    return out


def _run_walk(args) -> list[tuple[int, int, float, float, float, int]]:
    """Worker: settle in walk[0] and execute the rest; (from, to, dx, dy, dyaw, flags) each."""
    robot, terrain, world_config, walk = args
    from qlab.sim.world import World

    out = []
    with World(robot, terrain, world_config) as w:
        w.settle(int(walk[0]))
        for k in range(1, len(walk)):
            rec = w.execute(int(walk[k]))
            out.append((rec.start, rec.target, rec.dx, rec.dy, rec.dyaw, rec.flags))
            if rec.failed:
                w.settle(rec.target)
            elif abs(w.heading_deg()) > 10 or float(np.hypot(*w.center_of_mass()[:2])) > 0.25:
                w.rebase()
    return out


def measure_table(
    robot: RobotSpec,
    terrain: Terrain,
    *,
    world_config=None,
    repeats: int = 1,
    seed: int = 0,
    workers: int = 1,
    pool=None,
) -> dict[str, np.ndarray]:
    """Execute every transition ``repeats`` times (random Euler tours) and return mean dx, dy, dyaw.

    Returns:
        dict of (S, S) arrays "dx", "dy" (mm), "dyaw" (deg) (NaN where every repeat failed),
        "failed" (count of failed repeats) and "steps" of simulation.
    """
    from qlab.measure.tours import random_euler_tour
    from qlab.seeding import spawn

    S = robot.n_postures
    walks = []
    for ss in spawn(seed, repeats):
        tour = random_euler_tour(S, ss, start=robot.home)
        cuts = np.linspace(0, len(tour) - 1, workers + 1).astype(int)
        walks += [tour[a : b + 1] for a, b in zip(cuts[:-1], cuts[1:], strict=True) if b > a]
    jobs = [(robot, terrain, world_config, w) for w in walks]
    results = _map(jobs, workers, pool)
    acc = {k: np.zeros((S, S)) for k in ("dx", "dy", "dyaw")}
    count = np.zeros((S, S))
    failed = np.zeros((S, S), dtype=int)
    for res in results:
        for s, t, dx, dy, dyaw, _flags in res:
            if math.isfinite(dx):
                acc["dx"][s, t] += dx
                acc["dy"][s, t] += dy
                acc["dyaw"][s, t] += dyaw
                count[s, t] += 1
            else:
                failed[s, t] += 1
    with np.errstate(invalid="ignore", divide="ignore"):
        out = {k: np.where(count > 0, v / np.maximum(count, 1), np.nan) for k, v in acc.items()}
    out["failed"] = failed
    return out


def _map(jobs, workers: int, pool=None):
    if pool is not None:
        return list(pool.map(_run_walk, jobs))
    if workers <= 1 or len(jobs) <= 1:
        return [_run_walk(j) for j in jobs]
    with worker_pool(workers) as ex:
        return list(ex.map(_run_walk, jobs))


def cycle_speed(dx: np.ndarray, cycle) -> float:
    """Mean travel per step (mm/step) of a cycle of postures in a (S, S) dx table."""
    c = list(cycle)
    return float(np.mean([dx[a, b] for a, b in zip(c, c[1:] + c[:1], strict=True)]))


def best_cycle(dx: np.ndarray) -> tuple[tuple[int, ...], float]:
    """The maximum mean cycle of a dx table (Karp): its postures and mm/step."""
    from qlab.offline.exact import karp

    S = dx.shape[0]
    ok = np.isfinite(dx)
    cyc = karp(np.tile(np.arange(S), (S, 1)), np.where(ok, dx, 0.0), ok)
    return cyc.states, cyc.mean
