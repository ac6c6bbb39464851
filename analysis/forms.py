"""Motion forms during learning: history, names, frequency, effective action ([Hara] 4.2-4.3).

The greedy policy of a Q table, walked from the start posture, falls into a cycle: the
**motion form** ([Hara] 4.2; extraction and its conventions live in :mod:`qlab.offline.evaluation`:
ties go to the lowest posture id, a form is rotated to start at its smallest id). [Hara]
watched the form every 100 learning steps up to 5000 steps, named the representative ones
Type A-D (Fig. 7) and drew which one was greedy when (Fig. 8). Section 4.3 then asks which
step of a form does the work (the rear part "pushes" from 14 to 20): the **effective action**.

Data functions (plain frozen dataclasses with ``to_dict()``: finite numbers, JSON-able):

- ``greedy_form(mdp, q) -> tuple[int, ...]``: the motion form of one Q table.
- ``form_history(source, *, mdp=None, until=None, every=None, skip_initial=True)
  -> list[RunForms]``: per run, the evaluation steps and the form greedy at each. ``source``
  is a results file path (``qlab learn --out``), a :class:`qlab.formats.results.Results`, a sequence
  of :class:`qlab.offline.evaluation.RunEvaluation`, or a sequence of :class:`qlab.offline.learners.LearningRun`
  (then ``mdp`` is required).
- ``name_forms(histories, *, order="run") -> dict[tuple, str]``: "A", "B", ... by first
  appearance ("AA" follows "Z").
- ``form_frequency(histories, names=None) -> list[FormStat]``: runs and evaluation points at
  which each form was greedy, most frequent first.
- ``form_travels(db, form, measure="dx") -> tuple[float, ...]``: mm of each step of a form.
- ``effective_actions(db, form, measure="dx") -> EffectiveActions``: each transition's mean
  travel and its share of the cycle's travel; the effective action is the largest share.
- ``history_summary(histories, names=None) -> dict``: everything above as one JSON-able dict.
- ``learn_histories(db_path, runs=3, seed=0, *, steps=None, until=None, every=None)
  -> (db, mdp, list[RunForms])``: learn with the paper's parameters (as ``qlab learn``) and
  take the histories, in memory.
- ``forms_study(db_path, runs=20, seed=0, *, steps=None, until=None, every=None, quick=False)
  -> dict``: one call for the report: :func:`history_summary` of learned runs plus the
  effective action of the final form most runs reach (``quick``: 3 runs).

Plot functions (take an ``Axes``, never show):

- ``plot_timeline(history, names, ax, max_rows=24)``: one run, Fig. 8 (``timeline_rows``
  tells which forms get a row of their own).
- ``plot_timeline_runs(histories, names, ax, top=8)``: every run stacked.
- ``plot_form_frequency(stats, ax, top=15)``.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
from qlab.errors import QlabError
from qlab.formats.results import Results, read_results
from qlab.offline.evaluation import RunEvaluation, evaluate, format_form, greedy_actions, motion_form
from qlab.offline.learners import LearningRun
from qlab.offline.mdp import TabularMDP
from qlab.units import UNITS

__all__ = [
    "PAPER_EVERY",
    "PAPER_UNTIL",
    "RunForms",
    "FormStat",
    "Transition",
    "EffectiveActions",
    "greedy_form",
    "form_history",
    "type_name",
    "name_forms",
    "form_frequency",
    "form_travels",
    "effective_actions",
    "history_summary",
    "learn_histories",
    "forms_study",
    "format_form",
    "timeline_rows",
    "plot_timeline",
    "plot_timeline_runs",
    "plot_form_frequency",
]

PAPER_EVERY = 100  # [Hara] 4.2: forms extracted every 100 learning steps
PAPER_UNTIL = 5000  # ... until 5000 steps
_MEASURE_UNITS = {m: UNITS[m] for m in ("dx", "dy", "dyaw")}


# ----------------------------------------------------------------------------- data


@dataclass(frozen=True)
class RunForms:
    """Motion-form history of one learning run.

    Attributes:
        run: index of the run in its source.
        seed: the run's seed, as text.
        steps: learning steps of the evaluation points.
        forms: the motion form greedy at each point.
        mean: physical reward per step of that form (``unit`` per step, e.g. mm/step).
        unit: physical unit of ``mean``.
    """

    run: int
    seed: str
    steps: tuple[int, ...]
    forms: tuple[tuple[int, ...], ...]
    mean: tuple[float, ...]
    unit: str

    @property
    def final_form(self) -> tuple[int, ...]:
        """The form at the last kept evaluation point."""
        return self.forms[-1]

    def to_dict(self) -> dict:
        """JSON-able dict (forms as lists)."""
        return {
            "run": self.run,
            "seed": self.seed,
            "steps": list(self.steps),
            "forms": [list(f) for f in self.forms],
            "mean": list(self.mean),
            "unit": self.unit,
        }


@dataclass(frozen=True)
class FormStat:
    """How often one motion form was the greedy cycle.

    Attributes:
        name: its type name ("A", "B", ...; first appearance).
        form: posture ids of the cycle.
        runs: runs in which it was greedy at one evaluation point or more.
        points: evaluation points (summed over runs) at which it was greedy.
        share: ``points`` over all evaluation points of all runs, in [0, 1].
        first_step: earliest learning step at which it was greedy (any run).
        final_runs: runs whose last evaluation point had it.
        mean: its physical reward per step (``unit`` per step).
        unit: physical unit.
    """

    name: str
    form: tuple[int, ...]
    runs: int
    points: int
    share: float
    first_step: int
    final_runs: int
    mean: float
    unit: str

    def to_dict(self) -> dict:
        """JSON-able dict."""
        return {
            "name": self.name,
            "form": list(self.form),
            "runs": self.runs,
            "points": self.points,
            "share": self.share,
            "first_step": self.first_step,
            "final_runs": self.final_runs,
            "mean": self.mean,
            "unit": self.unit,
        }


@dataclass(frozen=True)
class Transition:
    """One step of a motion form.

    Attributes:
        source: posture id before the step.
        target: posture id after it.
        travel: mean measured travel of the step (``unit``; database ``mean/<measure>``).
        std: its sample standard deviation over the repeats (0 if unknown).
        share: ``travel`` over the form's travel per cycle (shares sum to 1; a step that moves
            the robot backwards has a negative share).
    """

    source: int
    target: int
    travel: float
    std: float
    share: float

    def to_dict(self) -> dict:
        """JSON-able dict."""
        return {"from": self.source, "to": self.target, "travel": self.travel, "std": self.std, "share": self.share}


@dataclass(frozen=True)
class EffectiveActions:
    """Which transitions of a motion form carry its travel ([Hara] 4.3's "pushing" step).

    Attributes:
        form: posture ids of the cycle.
        measure: database measure used ("dx", "dy" or "dyaw").
        unit: its unit ("mm" or "deg").
        transitions: every step of the cycle, in order (the last one closes the cycle).
        total: travel per cycle (``unit``).
        mean: travel per step (``unit`` per step).
        effective: index into ``transitions`` of the largest share (ties: the first).
    """

    form: tuple[int, ...]
    measure: str
    unit: str
    transitions: tuple[Transition, ...]
    total: float
    mean: float
    effective: int

    @property
    def effective_transition(self) -> Transition:
        """The step with the largest share of the travel."""
        return self.transitions[self.effective]

    def to_dict(self) -> dict:
        """JSON-able dict."""
        eff = self.effective_transition
        return {
            "form": list(self.form),
            "measure": self.measure,
            "unit": self.unit,
            "total": self.total,
            "mean": self.mean,
            "effective": {"from": eff.source, "to": eff.target, "travel": eff.travel, "share": eff.share},
            "transitions": [t.to_dict() for t in self.transitions],
        }


# ----------------------------------------------------------------------------- extraction


def greedy_form(mdp: TabularMDP, q: np.ndarray) -> tuple[int, ...]:
    """The motion form of Q table ``q``: the greedy cycle from the start state ([Hara] 4.2).

    Args:
        mdp: the problem.
        q: (S, A) Q table.

    Returns:
        The cycle's states in visiting order, rotated to start at the smallest id; greedy ties
        go to the lowest action id (:mod:`qlab.offline.evaluation`'s conventions).
    """
    return motion_form(mdp, greedy_actions(mdp, q))


def _keep(steps: np.ndarray, until: int | None, every: int | None, skip_initial: bool) -> np.ndarray:
    keep = np.ones(steps.size, dtype=bool)
    if skip_initial:
        keep &= steps > 0
    if until is not None:
        keep &= steps <= until
    if every is not None:
        keep &= steps % every == 0
    return keep


def _check_count(name: str, value, minimum: int) -> int | None:
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < minimum:
        raise QlabError(f"{name} must be an integer >= {minimum}, got {value!r}")
    return int(value)


def form_history(
    source,
    *,
    mdp: TabularMDP | None = None,
    until: int | None = None,
    every: int | None = None,
    skip_initial: bool = True,
) -> list[RunForms]:
    """History of the greedy motion form of every run ([Hara] 4.2 and Fig. 8).

    Args:
        source: a results file path, a :class:`qlab.formats.results.Results`, a sequence of
            :class:`qlab.offline.evaluation.RunEvaluation`, or a sequence of
            :class:`qlab.offline.learners.LearningRun` (evaluated on ``mdp``).
        mdp: the problem the runs learned (needed for ``LearningRun`` sources only).
        until: keep evaluation points up to this learning step ([Hara]: 5000); None keeps all.
        every: keep only points whose step is a multiple of this ([Hara]: 100); None keeps
            every recorded point.
        skip_initial: drop step 0, the untrained all-zero table (whose greedy walk is the
            lowest-id tie-break, posture 0, not anything learned).

    Returns:
        One :class:`RunForms` per run, in the source's order.

    Raises:
        QlabError: an unreadable source, or no evaluation point left after filtering.
    """
    until = _check_count("until", until, 1)
    every = _check_count("every", every, 1)
    if isinstance(source, str | os.PathLike):
        source = read_results(source)
    rows: list[tuple[str, np.ndarray, list, np.ndarray, str]] = []
    if isinstance(source, Results):
        unit = str(source.attrs.get("unit", ""))
        for rec in source.runs:
            rows.append((rec.seed, np.asarray(rec.curve["step"]), rec.forms, np.asarray(rec.curve["mean"]), unit))
    else:
        items = list(source)
        if not items:
            raise QlabError("no runs to take a motion-form history from")
        for item in items:
            if isinstance(item, LearningRun):
                if mdp is None:
                    raise QlabError("form_history needs the mdp to evaluate LearningRun objects")
                seed = str(item.seed)
                item = evaluate(mdp, item)
            elif isinstance(item, RunEvaluation):
                seed = ""
            else:
                raise QlabError(
                    f"cannot take a motion-form history from {type(item).__name__}; "
                    "give a results file, Results, RunEvaluation or LearningRun objects"
                )
            rows.append((seed, np.asarray(item.steps), item.forms, np.asarray(item.mean), item.unit))
    if not rows:
        raise QlabError("the source holds no runs")
    out = []
    for i, (seed, steps, forms, mean, unit) in enumerate(rows):
        keep = _keep(steps, until, every, skip_initial)
        if not keep.any():
            raise QlabError(
                f"run {i} has no evaluation point left (until={until}, every={every}); "
                f"its points are at steps {steps[:3].tolist()}..."
            )
        idx = np.flatnonzero(keep)
        out.append(
            RunForms(
                run=i,
                seed=seed,
                steps=tuple(int(steps[k]) for k in idx),
                forms=tuple(tuple(int(s) for s in forms[k]) for k in idx),
                mean=tuple(float(mean[k]) for k in idx),
                unit=unit,
            )
        )
    return out


# ----------------------------------------------------------------------------- naming, counting


def type_name(index: int) -> str:
    """Spreadsheet-style type name: 0 -> "A", 25 -> "Z", 26 -> "AA", 27 -> "AB"."""
    if index < 0:
        raise QlabError(f"type index must be >= 0, got {index}")
    name = ""
    n = index + 1
    while n:
        n, r = divmod(n - 1, 26)
        name = chr(ord("A") + r) + name
    return name


PAPER_LETTER = "D"  # [Hara]'s Type D: the one letter of the paper qlab can tie to posture ids


def name_forms(
    histories: Sequence[RunForms], *, order: str = "run", reserved: dict | None = None
) -> dict[tuple[int, ...], str]:
    """Name every form seen "Type A", "B", ... by first appearance ([Hara] Fig. 7-8).

    The paper's forms are named by its letters; only its Type D is given by posture ids
    (2-14-20 of the caterpillar), so "D" is never given to another form: ``reserved`` maps the
    caterpillar's Type D to "D" (the caller passes it for the caterpillar), and the letters of
    the other forms skip D.

    Args:
        histories: from :func:`form_history`.
        order: "run": read run 0 from start to end, then run 1, ... (so the first run reads
            A, B, C in time, like Fig. 8's representative run); "step": by the earliest
            learning step in any run (ties: lower run index first).
        reserved: form -> name for forms that carry a name of their own (e.g. the paper's Type D).

    Returns:
        Form -> name, in naming order.
    """
    if order not in ("run", "step"):
        raise QlabError(f"order must be 'run' or 'step', got {order!r}")
    seen: dict[tuple[int, ...], tuple] = {}
    for h in histories:
        for k, (step, form) in enumerate(zip(h.steps, h.forms, strict=True)):
            key = (h.run, k) if order == "run" else (step, h.run, k)
            if form not in seen or key < seen[form]:
                seen[form] = key
    ranked = sorted(seen, key=seen.__getitem__)
    reserved = dict(reserved or {})
    taken = set(reserved.values()) | {PAPER_LETTER}
    out, k = {}, 0
    for form in ranked:
        if form in reserved:
            out[form] = reserved[form]
            continue
        while type_name(k) in taken:
            k += 1
        out[form] = type_name(k)
        k += 1
    return out


def form_frequency(histories: Sequence[RunForms], names: dict | None = None) -> list[FormStat]:
    """How many runs and evaluation points each form was the greedy cycle.

    Args:
        histories: from :func:`form_history`.
        names: from :func:`name_forms` (default: computed with ``order="run"``).

    Returns:
        One :class:`FormStat` per form, most evaluation points first (ties: naming order).
    """
    if not histories:
        raise QlabError("no runs to count motion forms in")
    names = name_forms(histories) if names is None else names
    rank = {f: i for i, f in enumerate(names)}
    total = sum(len(h.forms) for h in histories)
    points: dict[tuple, int] = {}
    runs: dict[tuple, int] = {}
    first: dict[tuple, int] = {}
    final: dict[tuple, int] = {}
    mean: dict[tuple, float] = {}
    unit = histories[0].unit
    for h in histories:
        for step, form, m in zip(h.steps, h.forms, h.mean, strict=True):
            points[form] = points.get(form, 0) + 1
            first[form] = min(first.get(form, step), step)
            mean[form] = m
        for form in set(h.forms):
            runs[form] = runs.get(form, 0) + 1
        final[h.final_form] = final.get(h.final_form, 0) + 1
    missing = [f for f in points if f not in names]
    if missing:
        raise QlabError(f"form {format_form(missing[0])} has no name; build names from the same histories")
    stats = [
        FormStat(
            name=names[f],
            form=f,
            runs=runs[f],
            points=points[f],
            share=points[f] / total,
            first_step=int(first[f]),
            final_runs=final.get(f, 0),
            mean=float(mean[f]),
            unit=unit,
        )
        for f in points
    ]
    stats.sort(key=lambda s: (-s.points, rank[s.form]))
    return stats


# ----------------------------------------------------------------------------- effective action


def _db(db):
    from qlab.formats.reward_db import as_database

    return as_database(db)


def _check_form(db, form) -> tuple[int, ...]:
    try:
        form = tuple(int(s) for s in form)
    except (TypeError, ValueError):
        raise QlabError(f"a motion form is a sequence of posture ids, got {form!r}") from None
    if not form:
        raise QlabError("a motion form needs at least one posture")
    n = db.n_states
    bad = [s for s in form if not 0 <= s < n]
    if bad:
        raise QlabError(f"posture id {bad[0]} is not in this {db.robot} database (ids 0..{n - 1})")
    return form


def form_travels(db, form: Sequence[int], measure: str = "dx", *, history: bool = True) -> tuple[float, ...]:
    """Mean travel of each step of a motion form, read from the database ([Hara] Fig. 7, 10).

    Where the database holds history-aware rewards (measured (previous, current, next) triples)
    and ``history`` is true, a step entered from the form's previous posture takes its triple's
    mean instead of the averaged table's: the travel the step makes when the form runs round.

    Args:
        db: a :class:`qlab.formats.reward_db.RewardDatabase` or a path to one.
        form: posture ids of the cycle; step i goes from ``form[i]`` to ``form[i + 1]`` (the
            last step closes the cycle back to ``form[0]``).
        measure: "dx" (mm, forward), "dy" (mm, left) or "dyaw" (deg).
        history: use the history-aware rewards where the database has them.

    Returns:
        One value per step, in the measure's unit.
    """
    db = _db(db)
    if measure not in _MEASURE_UNITS:
        raise QlabError(f"unknown measure {measure!r}; choose one of {', '.join(_MEASURE_UNITS)}")
    form = _check_form(db, form)
    m = np.asarray(db.mean[measure], dtype=np.float64)
    so = getattr(db, "second_order", None) if history else None
    look = so.lookup if so is not None else {}
    k = ("dx", "dy", "dyaw").index(measure)
    n = len(form)
    vals = []
    for i, s in enumerate(form):
        key = (form[i - 1], s, form[(i + 1) % n])
        vals.append(float(look[key][k]) if key in look else float(m[s, form[(i + 1) % n]]))
    if not np.isfinite(vals).all():
        raise QlabError(f"the database has no measured {measure} for a step of {format_form(form)}")
    return tuple(vals)


def effective_actions(db, form: Sequence[int], measure: str = "dx") -> EffectiveActions:
    """Per-transition travel of a motion form and each one's share of the cycle's travel.

    [Hara] 4.3 reads the learned forms step by step (the rear part pushes the robot from 14
    to the next state); this makes that reading a number: share_i = travel_i / sum(travel).

    Args:
        db: a :class:`qlab.formats.reward_db.RewardDatabase` or a path to one.
        form: posture ids of the cycle.
        measure: "dx", "dy" or "dyaw".

    Raises:
        QlabError: the form travels (almost) nothing per cycle (below 1e-9 of the unit), so
            shares are undefined; unknown postures or measure.
    """
    db = _db(db)
    travels = form_travels(db, form, measure)
    form = _check_form(db, form)
    total = float(np.sum(travels))
    if abs(total) < 1e-9:
        raise QlabError(f"motion form {format_form(form)} travels nothing per cycle; no shares to compute")
    std_table = db.std.get(measure) if hasattr(db, "std") else None
    trans = []
    for i, (s, t) in enumerate(zip(form, travels, strict=True)):
        nxt = form[(i + 1) % len(form)]
        sd = float(std_table[s, nxt]) if std_table is not None else 0.0
        trans.append(Transition(s, nxt, t, sd if np.isfinite(sd) else 0.0, t / total))
    eff = int(np.argmax([t.share for t in trans]))
    return EffectiveActions(
        form=form,
        measure=measure,
        unit=_MEASURE_UNITS[measure],
        transitions=tuple(trans),
        total=total,
        mean=total / len(form),
        effective=eff,
    )


def history_summary(histories: Sequence[RunForms], names: dict | None = None) -> dict:
    """The history, names and frequencies as one JSON-able dict (for the report).

    Returns:
        ``{"runs", "points", "unit", "names": [{"name", "form"}], "frequency": [FormStat dicts],
        "final_forms": [{"run", "name", "form", "mean"}], "changes": [per run, number of form
        changes], "timeline": [{"run", "steps", "names"}]}``.
    """
    names = name_forms(histories) if names is None else names
    stats = form_frequency(histories, names)
    return {
        "runs": len(histories),
        "points": sum(len(h.forms) for h in histories),
        "unit": histories[0].unit,
        "names": [{"name": n, "form": list(f)} for f, n in names.items()],
        "frequency": [s.to_dict() for s in stats],
        "final_forms": [
            {"run": h.run, "name": names[h.final_form], "form": list(h.final_form), "mean": h.mean[-1]}
            for h in histories
        ],
        "changes": [sum(a != b for a, b in zip(h.forms, h.forms[1:], strict=False)) for h in histories],
        "timeline": [{"run": h.run, "steps": list(h.steps), "names": [names[f] for f in h.forms]} for h in histories],
    }


def learn_histories(
    db_path,
    runs: int = 3,
    seed: int = 0,
    *,
    steps: int | None = None,
    until: int | None = None,
    every: int | None = None,
):
    """Learn runs on a database with the paper's parameters and take their form histories.

    Run i uses child i of ``seed`` with the learning defaults of the database's
    robot (random action policy; caterpillar alpha 0.9, gamma 0.8, 10000 steps), evaluated
    every :data:`PAPER_EVERY` steps: the same runs as ``qlab learn DB --runs N --seed S``.

    Args:
        db_path: reward database path (or a loaded :class:`qlab.formats.reward_db.RewardDatabase`).
        runs: number of runs.
        seed: root seed.
        steps: learning steps per run (default: the paper's).
        until: as for :func:`form_history`.
        every: as for :func:`form_history`.

    Returns:
        (database, :class:`qlab.offline.mdp.TabularMDP`, list of :class:`RunForms`).
    """
    from qlab.offline.session import LearningSession

    runs = _check_count("runs", runs, 1)
    seed = _check_count("seed", seed, 0)
    db = _db(db_path)
    steps = None if steps is None else _check_count("steps", steps, 1)
    res = LearningSession(db, steps=steps, runs=runs, seed=seed, eval_every=PAPER_EVERY).run()
    mdp, learned, evals = res.mdp, res.runs, res.evaluations
    histories = form_history(evals, until=until, every=every)
    return db, mdp, [replace(h, seed=str(r.seed)) for h, r in zip(histories, learned, strict=True)]


def forms_study(
    db_path,
    runs: int = 20,
    seed: int = 0,
    *,
    steps: int | None = None,
    until: int | None = None,
    every: int | None = None,
    quick: bool = False,
) -> dict:
    """Motion forms of learned runs, named, counted, and the learned form's effective action.

    [Hara] 4.2-4.3 in one call (see :func:`learn_histories` for the runs).

    Args:
        db_path: reward database path (or a loaded database).
        runs: number of runs (``quick``: 3).
        seed: root seed.
        steps: learning steps per run (default: the paper's).
        until: last learning step read ([Hara]: 5000; default: all).
        every: read every this many steps (default: every 100).
        quick: 3 runs.

    Returns:
        :func:`history_summary`'s dict plus ``database``, ``robot``, ``terrain``, ``seed``,
        ``steps`` (per run), ``first_step`` / ``last_step`` (evaluation steps read), ``form``
        and ``form_name`` (the final form most runs reach; ties: the faster), ``effective``
        (:meth:`EffectiveActions.to_dict` of that form, measure dx) and ``optimum`` (``form``,
        ``mean``: the maximum mean cycle, Karp).
    """
    from qlab.offline.exact import max_mean_cycle

    runs = 3 if quick else runs
    db, mdp, histories = learn_histories(db_path, runs, seed, steps=steps, until=until, every=every)
    names = name_forms(histories)
    summary = history_summary(histories, names)
    stats = form_frequency(histories, names)
    form = max(stats, key=lambda s: (s.final_runs, s.mean)).form
    opt = max_mean_cycle(mdp, "physical")
    name = Path(db_path).name if isinstance(db_path, str | os.PathLike) else f"{db.robot}-{db.terrain}.h5"
    return {
        "database": name,
        "robot": str(db.robot),
        "terrain": str(db.terrain),
        "seed": int(seed),
        "steps": int(db.learning.steps if steps is None else steps),
        "first_step": min(h.steps[0] for h in histories),
        "last_step": max(h.steps[-1] for h in histories),
        **summary,
        "form": list(form),
        "form_name": names[form],
        "effective": effective_actions(db, form).to_dict(),
        "optimum": {"form": list(opt.states), "mean": float(opt.mean)},
    }


# ----------------------------------------------------------------------------- plots


def _label(name: str, form: tuple[int, ...], mean: float, unit: str, width: int = 22) -> str:
    ids = format_form(form)
    if len(ids) > width:
        ids = ids[: width - 3] + "..."
    return f"Type {name}: {ids} ({mean:.1f} {unit}/step)" if unit else f"Type {name}: {ids}"


def timeline_rows(history: RunForms, names: dict, max_rows: int = 24) -> tuple[list[tuple[int, ...]], int]:
    """The forms :func:`plot_timeline` gives a row of their own, and how many share the "other" row.

    A run that visits more than ``max_rows`` forms keeps the ``max_rows - 1`` it held longest
    (ties: naming order) plus its final form; the rest share one "other forms" row.

    Returns:
        (forms with a row, in naming order; number of forms in the "other" row).
    """
    if max_rows < 2:
        raise QlabError(f"max_rows must be >= 2, got {max_rows}")
    rank = {f: i for i, f in enumerate(names)}
    present = sorted(set(history.forms), key=rank.__getitem__)
    if len(present) <= max_rows:
        return present, 0
    count = {f: history.forms.count(f) for f in present}
    final = history.final_form
    by_time = sorted((f for f in present if f != final), key=lambda f: (-count[f], rank[f]))
    kept = {final, *by_time[: max_rows - 1]}
    return [f for f in present if f in kept], len(present) - len(kept)


def plot_timeline(history: RunForms, names: dict, ax, *, color: str = "#4c72b0", max_rows: int = 24) -> None:
    """Fig. 8 of [Hara]: which motion form is greedy at each evaluation step of one run.

    The y axis lists the forms this run visited, in naming order (first appearance at the
    bottom), labelled with their posture ids and travel per step; the line steps between them.
    Beyond ``max_rows`` forms, the briefly held ones share an "other forms" row at the bottom
    (:func:`timeline_rows`).

    Args:
        history: one run's :class:`RunForms`.
        names: from :func:`name_forms` over the same (or more) histories.
        ax: matplotlib Axes to draw on.
        color: line colour.
        max_rows: most rows on the y axis.
    """
    shown, n_other = timeline_rows(history, names, max_rows)
    base = 1 if n_other else 0
    row = {f: base + i for i, f in enumerate(shown)}
    mean = dict(zip(history.forms, history.mean, strict=True))
    y = [row.get(f, 0) for f in history.forms]
    ax.step(history.steps, y, where="post", color=color, lw=1.2)
    ax.plot(history.steps, y, "o", ms=2.5, color=color)
    labels = [f"{n_other} other forms"] if n_other else []
    labels += [_label(names[f], f, mean[f], history.unit) for f in shown]
    ax.set_yticks(range(len(labels)))
    ax.set_yticklabels(labels, fontsize=8)
    ax.set_ylim(-0.6, len(labels) - 0.4)
    ax.set_xlim(0, max(history.steps) * 1.01)
    ax.set_xlabel("learning step")
    ax.set_ylabel("greedy motion form")
    ax.grid(axis="x", alpha=0.3)
    final = history.final_form
    ax.set_title(f"run {history.run + 1}: motion form during learning (final: Type {names[final]})", fontsize=9)


def plot_timeline_runs(histories: Sequence[RunForms], names: dict, ax, *, top: int = 8) -> None:
    """Every run as a horizontal band coloured by the greedy form at each evaluation step.

    The ``top`` most frequent forms get their own colour (legend); the others are grey.

    Args:
        histories: from :func:`form_history`.
        names: from :func:`name_forms`.
        ax: matplotlib Axes.
        top: number of forms with their own colour.
    """
    import matplotlib

    stats = form_frequency(histories, names)
    cmap = matplotlib.colormaps["tab10" if top <= 10 else "tab20"]
    colored = {s.form: cmap(i % cmap.N) for i, s in enumerate(stats[:top])}
    other = (0.82, 0.82, 0.82, 1.0)
    for i, h in enumerate(histories):
        steps = list(h.steps)
        width = steps[1] - steps[0] if len(steps) > 1 else 1
        ends = steps[1:] + [steps[-1] + width]
        k = 0
        while k < len(steps):  # merge runs of the same form into one bar
            j = k
            while j + 1 < len(steps) and h.forms[j + 1] == h.forms[k]:
                j += 1
            ax.broken_barh(
                [(steps[k], ends[j] - steps[k])],
                (i - 0.4, 0.8),
                facecolors=colored.get(h.forms[k], other),
                edgecolor="white",
                linewidth=0.3,
            )
            k = j + 1
    from matplotlib.patches import Patch

    handles = [
        Patch(color=colored[s.form], label=_label(s.name, s.form, s.mean, s.unit, width=18)) for s in stats[:top]
    ]
    if len(stats) > top:
        handles.append(Patch(color=other, label=f"{len(stats) - top} other forms"))
    ax.legend(handles=handles, fontsize=9, loc="upper left", bbox_to_anchor=(1.01, 1.0), frameon=False)
    ax.set_yticks(range(len(histories)))
    ax.set_yticklabels([f"run {h.run + 1}" for h in histories], fontsize=8)
    ax.set_ylim(len(histories) - 0.5, -0.5)
    last = max(h.steps[-1] for h in histories)
    ax.set_xlim(0, last * 1.01)
    ax.set_xlabel("learning step")
    ax.set_title(f"greedy motion form of {len(histories)} runs", fontsize=9)


def plot_form_frequency(stats: Sequence[FormStat], ax, *, top: int = 15) -> None:
    """Horizontal bars: share of evaluation points at which each form was greedy.

    Each bar is annotated with the number of runs that saw the form and that ended in it.

    Args:
        stats: from :func:`form_frequency` (most frequent first).
        ax: matplotlib Axes.
        top: number of forms shown.
    """
    shown = list(stats[:top])
    if not shown:
        raise QlabError("no motion forms to plot")
    y = np.arange(len(shown))
    ax.barh(y, [100 * s.share for s in shown], color="#4c72b0")
    for k, s in enumerate(shown):
        runs = f"{s.runs} run{'s' if s.runs != 1 else ''}"
        ax.text(100 * s.share, k, f"  {runs}, final in {s.final_runs}", va="center", fontsize=8)
    ax.set_yticks(y)
    ax.set_yticklabels([_label(s.name, s.form, s.mean, s.unit) for s in shown], fontsize=8)
    ax.set_ylim(len(shown) - 0.5, -0.5)
    ax.set_xlim(0, 100 * max(s.share for s in shown) * 1.45)
    ax.set_xlabel("evaluation points with this greedy form (%)")
    ax.set_title(f"motion-form frequency (top {len(shown)} of {len(stats)} forms)", fontsize=9)
