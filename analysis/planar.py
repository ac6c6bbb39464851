"""Planar motion of the starfish and the weighting rule ([Hara] 5.1-5.2, Fig. 13-16).

[Hara] learned the starfish's +x and +y forms from the normalised rewards ``rx`` and ``ry``
(alpha 0.9, gamma 0.9, random action policy) and then steered it by learning on a mixed reward,
its eq. (4):

    r_new = w * rx + s * sgn(w) * (1 - |w|) * ry,   -1 <= w <= 1, s = +1 or -1

with w = +0.5 and -0.5 (s = +1) aimed at 45 and 225 degrees. Here the same is done off-line on
the shipped database and every learned form is replayed in PyBullet for 20 steps
(:func:`qlab.sim.replay.replay`); the direction reached is ``atan2(y, x)`` of the 20-step net
displacement of the centre. The general **heading form** ``cos(theta) * rx + sin(theta) * ry``
aims at any heading; eq. (4) is the special case theta = atan2(s sgn(w) (1 - |w|), w) up to a
positive factor. w = 0 is rejected: sgn(0) = 0 makes eq. (4) all zero (pure y is the heading
form with theta = 90).

Physics of the mix (why the scales matter): ``rx = mean dx / sx`` and ``ry = mean dy / sy`` are
normalised by *different* scales (each reward's max |mean|, in mm). So ``a rx + b ry`` is, per
transition, ``|v| * (u . d)`` with ``d = (mean dx, mean dy)`` and ``v = (a / sx, b / sy)``: the
learner maximises travel along ``u = v / |v|``, the **effective aim** ``atan2(b / sy, a / sx)``,
not along ``atan2(b, a)``. For the starfish sx and sy differ by ~0.15 % (the legs are identical),
so the shift is below 0.1 degree; for a robot whose sideways scale is tiny (the caterpillar's
sy is ~0.1 mm of noise) an "equal" mix would weight noise like travel. The stored reward's
``scale`` is ``1 / |v|`` mm, so ``reward * scale`` is exactly the mean travel along the
effective aim (what ``qlab learn`` then prints as mm/step).

Data functions (plain dicts / frozen dataclasses, finite numbers, JSON-able):

- ``weighting_rule(rx, ry, w, sign=1) -> np.ndarray``: eq. (4) on arrays.
- ``aimed_direction(w, sign=1) -> float``: atan2(s sgn(w) (1 - |w|), w) in degrees [0, 360).
- ``combine(db, w, sign=1) -> ExtraReward``: eq. (4) as a database reward with its provenance.
- ``heading_reward(db, theta_deg) -> ExtraReward``: the heading form (renormalised to [-1, 1]
  if ``|cos| + |sin| > 1`` pushes a value past 1; a positive factor does not change what is
  learned).
- ``with_reward(db, name, extra) -> RewardDatabase``: the database in memory with one more reward.
- ``write_database(db, out, rewards, *, force=False, provenance=None) -> Path``: a new database
  file with the same samples plus ``rewards``; never overwrites its input, refuses an existing
  ``out`` unless ``force``.
- ``planar_study(db_path, *, runs=3, seed=0, steps=None, replay_steps=20, weights=(0.5, -0.5),
  sign=1) -> dict``: keys ``robot``, ``terrain``, ``learning``, ``scales`` {rx, ry} (mm),
  ``cases`` (list of {name, reward, w, sign, aimed_deg, effective_aim_deg, motion_form,
  predicted_mm_per_step, mm_per_step (along the aim), speed_mm_per_step, travel_mm {x, y},
  direction_deg, predicted_direction_deg, error_deg, trajectory [[x, y], ...],
  predicted_trajectory}), ``y_form_is_rotated_x_form`` and ``paper``.
- ``heading_sweep(db_path, *, step_deg=15, runs=3, seed=0, steps=None, replay_steps=20)
  -> dict``: keys ``headings`` (list of {aimed_deg, effective_aim_deg, motion_form,
  direction_deg, error_deg, speed_mm_per_step, mm_per_step (along the aim),
  predicted_direction_deg}), ``summary`` {mean_abs_error_deg, max_abs_error_deg,
  rms_error_deg, within_15_deg, distinct_forms, mean_speed_mm_per_step,
  min_speed_mm_per_step}, ``learning``, ``scales``.

Plot functions (take an ``Axes``, never show):

- ``plot_trajectories(study, ax)``: the replayed 20-step trajectories (mm), dotted database
  predictions, dashed rays at the aimed directions (Fig. 15-16).
- ``plot_headings(sweep, ax)``: ``ax`` must be polar; for each aimed heading an open marker at
  the aim and a filled one at the direction reached, at radius = speed (mm/step), joined by an
  arc.
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Mapping, Sequence
from dataclasses import replace
from pathlib import Path

import numpy as np
from qlab.analysis.slopes import format_form, learn_form
from qlab.analysis.style import LABELS
from qlab.errors import QlabError
from qlab.units import bearing_deg, direction_deg, wrap_deg

__all__ = [
    "COMBINED",
    "weighting_rule",
    "aimed_direction",
    "check_weight",
    "check_sign",
    "combine",
    "heading_reward",
    "with_reward",
    "write_database",
    "planar_study",
    "heading_sweep",
    "plot_trajectories",
    "plot_headings",
]

COMBINED = "combined"  # default name of the weighting rule's reward
PAPER_AIMS = {0.5: 45.0, -0.5: 225.0}  # [Hara] 5.2 (s = +1)
PAPER_FIGURE_MARKS_DEG = (38.0, 58.0)  # [Hara] Fig. 16 marks these next to the two trajectories


# ----------------------------------------------------------------------------- the rule


def check_weight(w) -> float:
    """The weight of eq. (4) as a float, or a one-line QlabError (|w| > 1, NaN, 0)."""
    if isinstance(w, bool) or not isinstance(w, int | float | np.integer | np.floating):
        raise QlabError(f"w must be a number in [-1, 1], got {w!r}")
    w = float(w)
    if not math.isfinite(w):
        raise QlabError(f"w must be a finite number in [-1, 1], got {w}")
    if abs(w) > 1.0:
        raise QlabError(f"w must lie in [-1, 1] ([Hara] eq. (4)), got {w:g}")
    if w == 0.0:
        raise QlabError(
            "w = 0 makes the weighting rule all zero (sgn(0) = 0); for pure y use the heading form "
            "cos(theta)*rx + sin(theta)*ry with theta = 90 (qlab-analyze combine DB --heading 90)"
        )
    return w


def check_sign(sign) -> int:
    """The sign s of eq. (4): +1 or -1 (also accepts "+", "-", "+1", "-1")."""
    table = {"+": 1, "-": -1, "+1": 1, "-1": -1, "1": 1}
    if isinstance(sign, str):
        if sign.strip() not in table:
            raise QlabError(f"sign must be + or - (or +1 / -1), got {sign!r}")
        return table[sign.strip()]
    if isinstance(sign, bool) or sign not in (1, -1):
        raise QlabError(f"sign must be +1 or -1, got {sign!r}")
    return int(sign)


def _coefficients(w: float, sign: int) -> tuple[float, float]:
    """(a, b) of r = a rx + b ry for eq. (4)."""
    return w, sign * math.copysign(1.0, w) * (1.0 - abs(w))


def weighting_rule(rx: np.ndarray, ry: np.ndarray, w: float, sign: int = 1) -> np.ndarray:
    """[Hara] eq. (4): ``w * rx + s * sgn(w) * (1 - |w|) * ry`` (arrays of the same shape).

    Raises:
        QlabError: |w| > 1, NaN or 0 (see :func:`check_weight`), sign not +/-1.
    """
    a, b = _coefficients(check_weight(w), check_sign(sign))
    rx, ry = np.asarray(rx, dtype=np.float64), np.asarray(ry, dtype=np.float64)
    if rx.shape != ry.shape:
        raise QlabError(f"rx and ry must have the same shape, got {rx.shape} and {ry.shape}")
    return a * rx + b * ry


def aimed_direction(w: float, sign: int = 1) -> float:
    """The direction eq. (4) aims at, atan2(s sgn(w) (1 - |w|), w), in degrees in [0, 360)."""
    a, b = _coefficients(check_weight(w), check_sign(sign))
    return direction_deg(a, b)


def _effective(a: float, b: float, sx: float, sy: float) -> tuple[float, float]:
    """(effective aim in deg [0, 360), scale in mm) of a rx + b ry with scales sx, sy (mm)."""
    vx, vy = a / sx, b / sy
    return direction_deg(vx, vy), 1.0 / math.hypot(vx, vy)


def _read(db):
    from qlab.formats.reward_db import as_database

    return as_database(db)


def _check_xy(db) -> tuple[float, float]:
    for name in ("rx", "ry"):
        if name not in db.reward or db.reward_unit.get(name) != "mm":
            raise QlabError(f"the database has no travel reward {name!r} in mm")
    return float(db.scale["rx"]), float(db.scale["ry"])


def _extra(db, a: float, b: float, source: str, label: str):
    from qlab.formats.reward_db import ExtraReward

    sx, sy = _check_xy(db)
    values = a * np.asarray(db.reward["rx"], dtype=np.float64) + b * np.asarray(db.reward["ry"], dtype=np.float64)
    aim, scale = _effective(a, b, sx, sy)
    finite = values[np.isfinite(values)]
    peak = float(np.max(np.abs(finite))) if finite.size else 0.0
    if peak > 1.0:  # only possible for the heading form (|cos| + |sin| > 1)
        values = values / peak
        scale *= peak
        source += f", divided by {peak:.6g} to stay in [-1, 1]"
    description = (
        f"{label}: mean travel along the effective aim {aim:.3f} deg (rx, ry scales {sx:.4g}, {sy:.4g} mm) "
        f"is reward * {scale:.6g} mm"
    )
    return ExtraReward(values=values, scale=scale, unit="mm", source=source, description=description)


def combine(db, w: float, sign: int = 1):
    """The weighting rule ([Hara] eq. (4)) as an :class:`qlab.formats.reward_db.ExtraReward`.

    Args:
        db: a :class:`qlab.formats.reward_db.RewardDatabase` (or its path) with ``rx`` and ``ry``.
        w: weight in [-1, 1], not 0.
        sign: s, +1 or -1.

    Returns:
        The reward: values ``w*rx + s*sgn(w)*(1-|w|)*ry`` (in [-1, 1] since |a| + |b| = 1),
        ``scale`` such that ``values * scale`` is the mean travel along the effective aim (mm).
    """
    db = _read(db)
    w, s = check_weight(w), check_sign(sign)
    a, b = _coefficients(w, s)
    source = f"w*rx + s*sgn(w)*(1-|w|)*ry with w={w:g}, s={s:+d} ([Hara] eq. (4))"
    return _extra(db, a, b, source, f"weighting rule aimed at {aimed_direction(w, s):g} deg")


def heading_reward(db, theta_deg: float):
    """The heading form ``cos(theta)*rx + sin(theta)*ry`` as an :class:`qlab.formats.reward_db.ExtraReward`."""
    db = _read(db)
    if isinstance(theta_deg, bool) or not isinstance(theta_deg, int | float | np.integer | np.floating):
        raise QlabError(f"heading must be a number of degrees, got {theta_deg!r}")
    theta = float(theta_deg)
    if not math.isfinite(theta):
        raise QlabError(f"heading must be a finite number of degrees, got {theta}")
    t = math.radians(theta)
    a, b = math.cos(t), math.sin(t)
    # exact zeros at the axes, so 90 deg is pure ry rather than 6e-17 * rx + ry
    a, b = (0.0 if abs(a) < 1e-12 else a), (0.0 if abs(b) < 1e-12 else b)
    source = f"cos(theta)*rx + sin(theta)*ry with theta={theta:g} deg"
    return _extra(db, a, b, source, f"heading form aimed at {bearing_deg(theta):g} deg")


def with_reward(db, name: str, extra):
    """The database in memory with one more reward (nothing is written)."""
    db = _read(db)
    return replace(
        db,
        reward={**db.reward, name: np.asarray(extra.values, dtype=np.float64)},
        scale={**db.scale, name: float(extra.scale)},
        reward_unit={**db.reward_unit, name: str(extra.unit)},
        reward_info={**db.reward_info, name: {"source": extra.source, "description": extra.description}},
    )


def write_database(
    db,
    out: str | os.PathLike,
    rewards: Mapping,
    *,
    force: bool = False,
    provenance: Mapping | None = None,
) -> Path:
    """Write a new database: the same samples (hence the same statistics) plus ``rewards``.

    The writing is the format layer's (:func:`qlab.formats.reward_db.write_derived`): it carries
    over the robot files, terrain and provenance and never touches the schema's attributes.

    Args:
        db: the input :class:`qlab.formats.reward_db.RewardDatabase` or its path (never modified).
        out: the new file.
        rewards: name -> :class:`qlab.formats.reward_db.ExtraReward`; names must be new.
        force: replace an existing ``out`` (never the input itself).
        provenance: JSON-able description of how the rewards were made, stored as the root attr
            ``derived`` together with the input's name, build time and seed.

    Returns:
        The path written (atomically and durably).
    """
    from qlab.formats import reward_db

    return reward_db.write_derived(
        _read(db), out, rewards, force=force, provenance=provenance, tool="qlab-analyze combine"
    )


# ----------------------------------------------------------------------------- studies


def _rotated(db, form: Sequence[int]) -> tuple[int, ...] | None:
    """The form turned by +90 degrees (starfish symmetry), rotated to start at its smallest id."""
    from qlab.sim.replay import database_robot  # the robot stored in the database, user robots too

    robot, _ = database_robot(db)
    sym = next((s for s in robot.symmetries if s.displacement == ((0.0, -1.0), (1.0, 0.0))), None)
    if sym is None:
        return None
    mapped = [sym.state_map[s] for s in form]
    k = int(np.argmin(mapped))
    return tuple(mapped[k:] + mapped[:k])


class _Replayer:
    """Replays forms on one database, caching by (form, direction): the physics is deterministic."""

    def __init__(self, db, steps: int):
        self.db, self.steps, self.cache, self.seconds = db, steps, {}, 0.0

    def __call__(self, form: tuple[int, ...], along_deg: float):
        from qlab.sim.replay import replay

        key = (form, float(along_deg))
        if key not in self.cache:
            t0 = time.perf_counter()
            self.cache[key] = replay(self.db, form, steps=self.steps, along_deg=along_deg)
            self.seconds += time.perf_counter() - t0
        return self.cache[key]


def _case(name, reward, learned, res, aimed, effective, *, w=None, sign=None) -> dict:
    x, y = res.travel_mm
    k = max(res.completed_steps, 1)
    pdir = res.predicted_direction_deg
    return {
        "name": name,
        "reward": reward,
        "w": w,
        "sign": sign,
        "aimed_deg": aimed,
        "effective_aim_deg": effective,
        "motion_form": list(learned.motion_form),
        "agreeing_runs": learned.agreeing_runs,
        "predicted_mm_per_step": learned.mm_per_step,  # the learner's: mean travel along the effective aim
        "mm_per_step": res.mm_per_step,  # replayed, along the aim
        "replay_predicted_mm_per_step": res.predicted_mm_per_step,
        "speed_mm_per_step": math.hypot(x, y) / k,
        "travel_mm": {"x": x, "y": y},
        "direction_deg": res.direction_deg,
        "predicted_direction_deg": pdir,
        "error_deg": wrap_deg(res.direction_deg - aimed),
        "completed_steps": res.completed_steps,
        "failure": res.failure,
        "trajectory": [[float(p[0]), float(p[1])] for p in res.trajectory],
        "predicted_trajectory": [[float(p[0]), float(p[1])] for p in res.predicted],
    }


def _learning(learned) -> dict:
    return {
        "alpha": learned.alpha,
        "gamma": learned.gamma,
        "steps": learned.steps,
        "runs": learned.runs,
        "seed": learned.seed,
        "policy": learned.policy,
    }


def planar_study(
    db_path,
    *,
    runs: int = 3,
    seed: int = 0,
    steps: int | None = None,
    replay_steps: int = 20,
    weights: Sequence[float] = (0.5, -0.5),
    sign: int = 1,
) -> dict:
    """The starfish's +x and +y forms and the weighting rule's forms, learned and replayed.

    Args:
        db_path: the starfish database (path or :class:`qlab.formats.reward_db.RewardDatabase`).
        runs: learning runs per reward (the consensus form is replayed).
        seed: root seed (the same for every reward).
        steps: learning steps per run (default: the paper preset for the robot).
        replay_steps: transitions per replay ([Hara] Fig. 15-16: 20).
        weights: the w of eq. (4) to try ([Hara]: +0.5 and -0.5).
        sign: s of eq. (4).

    Returns:
        The study as a JSON-able dict (see the module docstring for its keys).
    """
    db = _read(db_path)
    sx, sy = _check_xy(db)
    s = check_sign(sign)
    ws = [check_weight(w) for w in weights]
    rep = _Replayer(db, replay_steps)
    cases = []
    learned_x = None
    for name, reward, aim in (("+x", "rx", 0.0), ("+y", "ry", 90.0)):
        learned = learn_form(db, reward, steps=steps, runs=runs, seed=seed)
        learned_x = learned_x or learned
        res = rep(learned.motion_form, aim)
        cases.append(_case(name, reward, learned, res, aim, aim))
    for w in ws:
        extra = combine(db, w, s)
        name = f"w={w:+g}"
        learned = learn_form(with_reward(db, COMBINED, extra), COMBINED, steps=steps, runs=runs, seed=seed)
        aim = aimed_direction(w, s)
        a, b = _coefficients(w, s)
        effective, _ = _effective(a, b, sx, sy)
        res = rep(learned.motion_form, aim)
        cases.append(_case(name, COMBINED, learned, res, aim, effective, w=w, sign=s))
    rotated = _rotated(db, learned_x.motion_form)
    y_form = tuple(cases[1]["motion_form"])
    return {
        "robot": db.robot,
        "terrain": db.terrain,
        "database": Path(db.path).name if db.path is not None else "",
        "replay_steps": int(replay_steps),
        "learning": _learning(learned_x),
        "scales": {"rx": sx, "ry": sy},
        "scale_effect_deg": {c["name"]: wrap_deg(c["effective_aim_deg"] - c["aimed_deg"]) for c in cases},
        "cases": cases,
        "y_form_is_rotated_x_form": bool(rotated is not None and rotated == y_form),
        "rotated_x_form": None if rotated is None else list(rotated),
        "replay_seconds": rep.seconds,
        "paper": {
            "aims_deg": {f"{w:+g}": a for w, a in PAPER_AIMS.items()},
            "figure_marks_deg": list(PAPER_FIGURE_MARKS_DEG),
            "note": "[Hara] Fig. 16 marks 38 deg and 58 deg next to the w=0.5 and w=-0.5 trajectories; "
            "the extracted text does not say which angle each measures",
        },
    }


def heading_sweep(
    db_path,
    *,
    step_deg: float = 15.0,
    runs: int = 3,
    seed: int = 0,
    steps: int | None = None,
    replay_steps: int = 20,
) -> dict:
    """Aim the heading form every ``step_deg`` degrees, learn, replay, and measure the direction.

    Args:
        db_path: the starfish database (path or :class:`qlab.formats.reward_db.RewardDatabase`).
        step_deg: spacing of the aimed headings (0, step, ... < 360), degrees.
        runs: learning runs per heading.
        seed: root seed.
        steps: learning steps per run (default: the paper preset).
        replay_steps: transitions per replay.

    Returns:
        The sweep as a JSON-able dict (see the module docstring for its keys).
    """
    db = _read(db_path)
    sx, sy = _check_xy(db)
    if isinstance(step_deg, bool) or not isinstance(step_deg, int | float) or not 0 < step_deg <= 180:
        raise QlabError(f"step_deg must be a number in (0, 180], got {step_deg!r}")
    rep = _Replayer(db, replay_steps)
    rows = []
    learned = None
    from tqdm import tqdm

    aims = np.arange(0.0, 360.0 - 1e-9, float(step_deg))
    for aim in tqdm(aims, desc="headings", unit="heading", disable=None, leave=False):  # on a terminal only
        aim = float(aim)
        extra = heading_reward(db, aim)
        learned = learn_form(with_reward(db, COMBINED, extra), COMBINED, steps=steps, runs=runs, seed=seed)
        t = math.radians(aim)
        effective, _ = _effective(math.cos(t), math.sin(t), sx, sy)
        res = rep(learned.motion_form, aim)
        x, y = res.travel_mm
        k = max(res.completed_steps, 1)
        rows.append(
            {
                "aimed_deg": aim,
                "effective_aim_deg": effective,
                "motion_form": list(learned.motion_form),
                "agreeing_runs": learned.agreeing_runs,
                "predicted_mm_per_step": learned.mm_per_step,
                "direction_deg": res.direction_deg,
                "predicted_direction_deg": res.predicted_direction_deg,
                "error_deg": wrap_deg(res.direction_deg - aim),
                "speed_mm_per_step": math.hypot(x, y) / k,
                "mm_per_step": res.mm_per_step,
                "travel_mm": {"x": x, "y": y},
                "completed_steps": res.completed_steps,
                "failure": res.failure,
            }
        )
    errors = np.array([r["error_deg"] for r in rows])
    speeds = np.array([r["speed_mm_per_step"] for r in rows])
    return {
        "robot": db.robot,
        "terrain": db.terrain,
        "database": Path(db.path).name if db.path is not None else "",
        "step_deg": float(step_deg),
        "replay_steps": int(replay_steps),
        "learning": _learning(learned),
        "scales": {"rx": sx, "ry": sy},
        "headings": rows,
        "summary": {
            "headings": len(rows),
            "mean_abs_error_deg": float(np.mean(np.abs(errors))),
            "max_abs_error_deg": float(np.max(np.abs(errors))),
            "rms_error_deg": float(np.sqrt(np.mean(errors**2))),
            "mean_error_deg": float(np.mean(errors)),
            "within_15_deg": int(np.sum(np.abs(errors) <= 15.0)),
            "distinct_forms": len({tuple(r["motion_form"]) for r in rows}),
            "mean_speed_mm_per_step": float(np.mean(speeds)),
            "min_speed_mm_per_step": float(np.min(speeds)),
        },
        "replay_seconds": rep.seconds,
    }


# ----------------------------------------------------------------------------- figures

_CASE_COLORS = ["#4c72b0", "#55a868", "#c44e52", "#8172b2", "#ccb974", "#64b5cd"]


def plot_trajectories(study: dict, ax) -> None:
    """The replayed trajectories of every case of a :func:`planar_study` (Fig. 15-16).

    Solid lines with a dot per step: PyBullet replay; dotted: the database's dead-reckoned
    prediction; dashed grey rays: the aimed directions.
    """
    cases = study["cases"]
    reach = max(max(math.hypot(*p) for p in c["trajectory"]) for c in cases)
    reach = max(reach, 1.0)
    for i, c in enumerate(cases):
        color = _CASE_COLORS[i % len(_CASE_COLORS)]
        t = math.radians(c["aimed_deg"])
        ax.plot([0, 1.1 * reach * math.cos(t)], [0, 1.1 * reach * math.sin(t)], "--", color="0.65", linewidth=0.8)
        pred = np.asarray(c["predicted_trajectory"])
        ax.plot(pred[:, 0], pred[:, 1], ":", color=color, linewidth=1.2)
        traj = np.asarray(c["trajectory"])
        label = (
            f"{c['name']} {format_form(c['motion_form'])}: aimed {c['aimed_deg']:.0f}, "
            f"reached {c['direction_deg']:.1f} deg"
        )
        ax.plot(traj[:, 0], traj[:, 1], "-o", color=color, markersize=2.5, linewidth=1.4, label=label)
    ax.plot([0], [0], "ko", markersize=4)
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel(LABELS["x"])
    ax.set_ylabel(LABELS["y"])
    ax.grid(alpha=0.3)
    ax.legend(fontsize=9, loc="best", title="solid: PyBullet, dotted: database", title_fontsize=9)
    ax.set_title(f"{study['robot']}: {study['replay_steps']}-step trajectories of the centre", fontsize=10)


def plot_headings(sweep: dict, ax) -> None:
    """Aimed vs reached direction of a :func:`heading_sweep` on a polar ``ax``.

    Open grey circle: the aim; filled dot: the direction reached; radius: net speed (mm/step);
    a thin arc joins the two, and an error over 10 degrees is written just outside its aim.
    """
    if getattr(ax, "name", "") != "polar":
        raise QlabError("plot_headings needs a polar Axes (subplot_kw={'projection': 'polar'})")
    rows = sweep["headings"]
    for r in rows:
        a0 = math.radians(r["aimed_deg"])
        err = math.radians(r["error_deg"])
        arc = np.linspace(a0, a0 + err, 20)
        ax.plot(arc, np.full_like(arc, r["speed_mm_per_step"]), color="#c44e52", linewidth=1.0)
    speeds = [r["speed_mm_per_step"] for r in rows]
    ax.plot(
        [math.radians(r["aimed_deg"]) for r in rows],
        speeds,
        "o",
        markerfacecolor="none",
        markeredgecolor="0.4",
        markersize=6,
        linestyle="none",
        label="aimed",
    )
    ax.plot(
        [math.radians(r["direction_deg"]) for r in rows],
        speeds,
        "o",
        color="#c44e52",
        markersize=4,
        linestyle="none",
        label="reached (PyBullet)",
    )
    rmax = 1.25 * max(max(speeds), 1e-6)
    ax.set_rlim(0, rmax)
    for r in rows:  # name every error the markers could hide (over 10 deg), outside its own aim: aims
        if abs(r["error_deg"]) > 10:  # are distinct where several reached dots coincide
            ax.text(
                math.radians(r["aimed_deg"]),
                r["speed_mm_per_step"] + 0.1 * rmax,
                f"{r['error_deg']:+.0f}\u00b0",
                ha="center",
                va="center",
                fontsize=7,
                color="#c44e52",
            )
    ax.set_thetagrids(range(0, 360, 45))
    ax.set_rlabel_position(100)
    ax.tick_params(labelsize=8)
    s = sweep["summary"]
    ax.set_title(
        f"aimed vs reached direction every {sweep['step_deg']:g} deg (radius: mm/step)\n"
        f"mean |error| {s['mean_abs_error_deg']:.1f} deg, max {s['max_abs_error_deg']:.1f} deg",
        fontsize=9,
    )
    ax.legend(fontsize=9, loc="lower left", bbox_to_anchor=(-0.12, -0.12))
