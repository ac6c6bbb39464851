"""Slopes: does each terrain's own learned form move best there? ([Hara] 4.3, Fig. 10-11).

[Hara] learned the caterpillar on a flat carpet and on +/-5 degree carpeted slopes (the
"normal", "ascending" and "descending" motion forms, Fig. 10) with the parameters of its
section 4.1 (alpha 0.9, gamma 0.8, random action policy, 3 runs), then ran each form on each
slope for 20 steps and compared the cumulative travel (Fig. 11): the ascending form was best
uphill (the descending form even slipped back), the descending form best downhill.

Here every form is learned off-line from the shipped database of its terrain (the consensus
form of the runs, as ``qlab learn`` reports it) and replayed in PyBullet on every terrain with
:func:`qlab.sim.replay.replay` (20 steps from a settled start in the form's first posture, each
terrain's database's world settings, no rig noise). Travel is the net displacement of the
centre along +x, i.e. along the slope: up it on "uphill", down it on "downhill". A terrain's own
form "is the best there" when no other form's replayed travel on that terrain is larger (ties,
e.g. two terrains learning the same form, count as best).

Data functions (plain dicts and frozen dataclasses, finite numbers, JSON-able):

- ``learn_form(db, reward="rx", *, alpha=None, gamma=None, steps=None, runs=3, seed=0)
  -> LearnedForm``: the consensus motion form of ``runs`` Q-learning runs (random action
  policy; None means the database's robot's own default, its ``[learning]`` section)
  with the database's predicted travel per step and the exact optimum (maximum mean cycle).
  Run i uses child i of ``seed`` (``qlab.seeding.spawn``), exactly as ``qlab learn --seed``.
- ``slopes_study(db_dir, *, runs=3, seed=0, steps=None, replay_steps=20, robot="caterpillar",
  terrains=("flat", "uphill", "downhill")) -> dict`` with keys ``robot``, ``terrains``,
  ``learning`` (alpha, gamma, steps, runs, seed, policy), ``forms`` (terrain -> LearnedForm
  dict plus ``type``: normal / ascending / descending), ``table`` (form terrain -> replay
  terrain -> {mm_per_step, travel_mm (after ``replay_steps``), predicted_mm_per_step (from the
  replay terrain's database), cumulative_mm [replay_steps + 1], y_mm, completed_steps,
  failure}), ``verdicts`` (terrain -> {own_form_best, best_form_terrain, own_mm_per_step,
  best_mm_per_step, margin_mm_per_step}), ``all_own_best`` and ``replay_seconds``.
- ``judge(table, terrains) -> dict``: the verdicts from a table (used by ``slopes_study``).
- ``slopes_table_rows(study) -> list[dict]``: the 3 x 3 table as rows for printing or HTML.

Plot function (takes axes, never shows):

- ``plot_slopes(study, axes)``: one panel per replay terrain (``axes``: a sequence with one
  ``Axes`` per terrain), cumulative travel (mm) vs step, one line per learned form, coloured by
  the terrain it was learned on (``qlab.analysis.style.TERRAIN_COLORS``); the best form's line is
  thicker.
"""

from __future__ import annotations

import os
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
from qlab.analysis.style import LABELS, TERRAIN_COLORS
from qlab.errors import QlabError
from qlab.offline.evaluation import format_form

__all__ = [
    "FORM_TYPES",
    "LearnedForm",
    "learn_form",
    "slopes_study",
    "judge",
    "slopes_table_rows",
    "plot_slopes",
    "format_form",
]

# [Hara] 4.3: the names of the forms learned on each terrain
FORM_TYPES = {"flat": "normal", "uphill": "ascending", "downhill": "descending"}
TERRAINS = ("flat", "uphill", "downhill")
TIE_MM = 1e-9  # mm/step: replayed travels closer than this count as equal


@dataclass(frozen=True)
class LearnedForm:
    """The motion form learned off-line from one database reward.

    Attributes:
        database: file name of the database ("" if it was given in memory without a path).
        robot: robot name.
        terrain: the database's terrain.
        reward: reward name learned on ("rx", "ry", "combined", ...).
        unit: physical unit of the reward ("mm" for travel).
        motion_form: the consensus final form of the runs (posture ids, smallest first).
        mm_per_step: the database's prediction for that form: mean physical reward per step.
        agreeing_runs: runs that ended in ``motion_form``.
        run_forms: each run's final form.
        optimum_form: the exact best cycle of the database (maximum mean cycle, Karp).
        optimum_mm_per_step: its mean physical reward per step.
        alpha: learning rate.
        gamma: discount rate.
        steps: learning steps per run.
        runs: number of runs.
        seed: root seed.
        policy: behaviour policy ("random", [Hara]).
    """

    database: str
    robot: str
    terrain: str
    reward: str
    unit: str
    motion_form: tuple[int, ...]
    mm_per_step: float
    agreeing_runs: int
    run_forms: tuple[tuple[int, ...], ...]
    optimum_form: tuple[int, ...]
    optimum_mm_per_step: float
    alpha: float
    gamma: float
    steps: int
    runs: int
    seed: int
    policy: str = "random"

    def to_dict(self) -> dict:
        """JSON-able dict (forms as lists)."""
        d = asdict(self)
        d["motion_form"] = list(self.motion_form)
        d["run_forms"] = [list(f) for f in self.run_forms]
        d["optimum_form"] = list(self.optimum_form)
        return d


def _read(db):
    from qlab.formats.reward_db import as_database

    return as_database(db)


def _positive_int(name: str, value, *, allow_none: bool = False) -> int | None:
    if value is None and allow_none:
        return None
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < 1:
        raise QlabError(f"{name} must be a positive integer, got {value!r}")
    return int(value)


def learn_form(
    db,
    reward: str = "rx",
    *,
    alpha: float | None = None,
    gamma: float | None = None,
    steps: int | None = None,
    runs: int = 3,
    seed: int = 0,
) -> LearnedForm:
    """Learn ``runs`` times off-line (random action policy) and return the consensus form.

    Args:
        db: a :class:`qlab.formats.reward_db.RewardDatabase` or its path.
        reward: the reward to learn on.
        alpha: learning rate (default: the paper's for the robot, 0.9).
        gamma: discount rate (default: the paper's, 0.8 caterpillar / 0.9 starfish).
        steps: learning steps per run (default: the robot's, its ``[learning]`` section).
        runs: independent runs (run i uses child i of ``seed``).
        seed: root seed (>= 0).

    Returns:
        A :class:`LearnedForm`.
    """
    from qlab.offline.session import LearningSession

    db = _read(db)
    runs = _positive_int("runs", runs)
    steps = _positive_int("steps", steps, allow_none=True)
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
        raise QlabError(f"seed must be a non-negative integer, got {seed!r}")
    session = LearningSession(db, reward, alpha=alpha, gamma=gamma, steps=steps, runs=runs, seed=int(seed))
    session.eval_every = session.steps  # only the final form matters here
    res = session.run()
    mdp, cfg, evals, optimum = res.mdp, res.config, res.evaluations, res.optimum
    form, mean, agree = res.consensus_form, res.consensus_mean, res.agreeing_runs
    steps = res.steps
    return LearnedForm(
        database=Path(db.path).name if db.path is not None else "",
        robot=db.robot,
        terrain=db.terrain,
        reward=reward,
        unit=mdp.unit,
        motion_form=tuple(int(s) for s in form),
        mm_per_step=float(mean),
        agreeing_runs=int(agree),
        run_forms=tuple(tuple(int(s) for s in e.final_form) for e in evals),
        optimum_form=tuple(int(s) for s in optimum.states),
        optimum_mm_per_step=float(optimum.mean),
        alpha=float(cfg.alpha),
        gamma=float(cfg.gamma),
        steps=int(steps),
        runs=runs,
        seed=int(seed),
    )


def _db_path(db_dir: Path, robot: str, terrain: str) -> Path:
    path = db_dir / f"{robot}-{terrain}.h5"
    if not path.is_file():
        raise QlabError(f"no database {path.name} in {db_dir} (need {robot}-<terrain>.h5 for every terrain)")
    return path


def slopes_study(
    db_dir: str | os.PathLike | None = None,
    *,
    runs: int = 3,
    seed: int = 0,
    steps: int | None = None,
    replay_steps: int = 20,
    robot: str = "caterpillar",
    terrains: Sequence[str] = TERRAINS,
) -> dict:
    """Learn a form per terrain, replay every form on every terrain, and judge ([Hara] 4.3).

    Args:
        db_dir: folder holding ``<robot>-<terrain>.h5`` for every terrain (default: the shipped
            databases).
        runs: learning runs per terrain (the consensus form is replayed).
        seed: root seed of the learning runs (the same for every terrain, as ``qlab learn``).
        steps: learning steps per run (default: the paper's preset).
        replay_steps: transitions per replay ([Hara] Fig. 11: 20).
        robot: robot name in the database file names.
        terrains: the terrains, each with its own database.

    Returns:
        The study as a JSON-able dict (see the module docstring for its keys).
    """
    from qlab.formats import reward_db
    from qlab.formats.catalog import shipped_dir
    from qlab.sim.replay import replay

    db_dir = Path(db_dir) if db_dir is not None else shipped_dir()
    if not db_dir.is_dir():
        raise QlabError(f"database folder {db_dir} does not exist")
    terrains = tuple(terrains)
    if len(terrains) < 2 or len(set(terrains)) != len(terrains):
        raise QlabError(f"need at least two distinct terrains, got {terrains!r}")
    replay_steps = _positive_int("replay_steps", replay_steps)
    dbs = {t: reward_db.read(_db_path(db_dir, robot, t)) for t in terrains}
    for t, db in dbs.items():
        if db.terrain != t or db.robot != robot:
            raise QlabError(f"{db.path.name} holds {db.robot} on {db.terrain}, expected {robot} on {t}")
    learned = {t: learn_form(dbs[t], "rx", steps=steps, runs=runs, seed=seed) for t in terrains}

    t0 = time.perf_counter()
    table: dict[str, dict[str, dict]] = {}
    for ft in terrains:
        form = learned[ft].motion_form
        table[ft] = {}
        whole = -(-replay_steps // len(form)) * len(form)  # rounded up to whole cycles: like with like
        for rt in terrains:
            res = replay(dbs[rt], form, steps=whole)
            cum = res.cumulative_travel()
            table[ft][rt] = {
                "mm_per_step": res.mm_per_step,
                "travel_mm": float(cum[-1]),
                "predicted_mm_per_step": res.predicted_mm_per_step,
                "cumulative_mm": [float(v) for v in cum],
                "y_mm": res.travel_mm[1],
                "completed_steps": res.completed_steps,
                "failure": res.failure,
            }
    replay_seconds = time.perf_counter() - t0

    verdicts = judge(table, terrains)
    first = learned[terrains[0]]
    return {
        "robot": robot,
        "terrains": list(terrains),
        "replay_steps": replay_steps,
        "learning": {
            "alpha": first.alpha,
            "gamma": first.gamma,
            "steps": first.steps,
            "runs": first.runs,
            "seed": first.seed,
            "policy": first.policy,
            "reward": "rx",
        },
        "forms": {t: {**learned[t].to_dict(), "type": FORM_TYPES.get(t, t)} for t in terrains},
        "table": table,
        "verdicts": verdicts,
        "all_own_best": all(v["own_form_best"] for v in verdicts.values()),
        "replay_seconds": replay_seconds,
    }


def judge(table: dict, terrains: Sequence[str]) -> dict:
    """Per replay terrain: is the form learned there the best there? (ties count as best).

    Args:
        table: form terrain -> replay terrain -> {"mm_per_step": float, ...}.
        terrains: the terrains (each is both a form's origin and a replay terrain).

    Returns:
        terrain -> {own_form_best, best_form_terrain, own_mm_per_step, best_mm_per_step,
        margin_mm_per_step (own minus the best other form; > 0: the own form wins by this)}.
    """
    verdicts = {}
    for rt in terrains:
        speeds = {ft: float(table[ft][rt]["mm_per_step"]) for ft in terrains}
        best = max(terrains, key=lambda ft: (speeds[ft], ft == rt))  # a tie goes to the own form
        own = speeds[rt]
        best_other = max(speeds[ft] for ft in terrains if ft != rt)
        verdicts[rt] = {
            "own_form_best": bool(own >= best_other - TIE_MM),
            "best_form_terrain": best,
            "own_mm_per_step": own,
            "best_mm_per_step": speeds[best],
            "margin_mm_per_step": own - best_other,
        }
    return verdicts


def slopes_table_rows(study: dict) -> list[dict]:
    """One row per learned form: its name, form and replayed mm/step and travel on each terrain."""
    rows = []
    for ft in study["terrains"]:
        f = study["forms"][ft]
        row = {"form_terrain": ft, "type": f["type"], "motion_form": format_form(f["motion_form"])}
        for rt in study["terrains"]:
            cell = study["table"][ft][rt]
            row[f"{rt}_mm_per_step"] = cell["mm_per_step"]
            row[f"{rt}_travel_mm"] = cell["travel_mm"]
        rows.append(row)
    return rows


def plot_slopes(study: dict, axes) -> None:
    """Cumulative travel vs step on each terrain, one line per learned form ([Hara] Fig. 11).

    Args:
        study: a :func:`slopes_study` result.
        axes: one matplotlib ``Axes`` per terrain of the study, in its order.
    """
    terrains = study["terrains"]
    axes = list(np.ravel(axes))
    if len(axes) != len(terrains):
        raise QlabError(f"plot_slopes needs {len(terrains)} axes, got {len(axes)}")
    lo = min(min(c["cumulative_mm"]) for row in study["table"].values() for c in row.values())
    hi = max(max(c["cumulative_mm"]) for row in study["table"].values() for c in row.values())
    pad = 0.05 * max(hi - lo, 1.0)
    for ax, rt in zip(axes, terrains, strict=True):
        best = study["verdicts"][rt]["best_form_terrain"]
        for ft in terrains:
            cell = study["table"][ft][rt]
            f = study["forms"][ft]
            steps = np.arange(len(cell["cumulative_mm"]))
            label = f"{f['type']} ({ft}) {format_form(f['motion_form'])}: {cell['mm_per_step']:.1f} mm/step"
            ax.plot(
                steps,
                cell["cumulative_mm"],
                marker="o",
                markersize=3,
                linewidth=2.6 if ft == best else 1.3,
                color=TERRAIN_COLORS.get(ft),
                label=label,
            )
        ax.axhline(0.0, color="0.6", linewidth=0.8)
        own = "own form best" if study["verdicts"][rt]["own_form_best"] else f"best: {best} form"
        ax.set_title(f"on {rt} ({own})", fontsize=10)
        ax.set_xlabel("replayed step")
        ax.set_ylim(lo - pad, hi + pad)
        n = study["replay_steps"]
        ax.set_xlim(-0.5, n + 0.5)
        ax.set_xticks(range(0, n + 1, max(1, n // 4)))
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8.5, loc="upper center", bbox_to_anchor=(0.5, -0.2), frameon=False)  # under the axes
    axes[0].set_ylabel(LABELS["travel"] + " along the slope")
