"""Results file of off-line learning runs (``qlab learn --out FILE``), read by the analysis tools.

One HDF5 file per invocation, written atomically (a temporary file beside the target, then a
rename), so a crash never leaves a half-written file at the final path. Layout:

=================================  ===========================================================
path                               content
=================================  ===========================================================
``/`` attrs                        ``format = "qlab-learning-results"``, ``format_version``,
                                   ``created_utc``, ``qlab_version``, ``mdp`` (name), ``unit``,
                                   ``n_runs``, ``config`` (JSON: the invocation's settings),
                                   ``optimum_form`` (JSON list), ``optimum_mean``
``/runs/<i>`` attrs                ``seed`` (text), ``learner_config`` (JSON),
                                   ``motion_form`` (JSON list), ``mean`` (final form's
                                   physical reward per step), ``converged_step`` (-1: never),
                                   ``stable_step``, ``steps``, ``trials``, ``seconds``
``/runs/<i>/q``                    (S, A) float64 final Q table (QN for two-mode)
``/runs/<i>/q_failure``            (S, A) float64 final QF (two-mode only)
``/runs/<i>/curve/step``           (E,) int64 learning step of each evaluation point
``/runs/<i>/curve/trial``          (E,) int64 trials completed there
``/runs/<i>/curve/mean``           (E,) float64 motion form's physical reward per step
``/runs/<i>/curve/travel``         (E,) float64 cumulative physical reward over 20 steps
``/runs/<i>/curve/accumulated``    (E,) float64 accumulated Q table
``/runs/<i>/curve/perturbation``   (E,) float64 perturbation per entry (NaN at point 0)
``/runs/<i>/forms``                (E, S) int32 motion-form history, each row padded with -1
``/runs/<i>/greedy``               (E, S) int32 greedy action of every state at each point
=================================  ===========================================================
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path

import h5py
import numpy as np

from lab import __version__
from lab.errors import QlabError

__all__ = ["FORMAT", "FORMAT_VERSION", "RunRecord", "Results", "write_results", "read_results"]

FORMAT = "qlab-learning-results"
FORMAT_VERSION = 1


@dataclass(frozen=True, eq=False)
class RunRecord:
    """One run as stored: attrs plus arrays (see the module docstring for units)."""

    seed: str
    learner_config: dict
    motion_form: tuple[int, ...]
    mean: float
    converged_step: int | None
    stable_step: int
    steps: int
    trials: int
    seconds: float
    q: np.ndarray
    q_failure: np.ndarray | None
    curve: dict[str, np.ndarray]
    forms: list[tuple[int, ...]]
    greedy: np.ndarray


@dataclass(frozen=True, eq=False)
class Results:
    """A results file in memory."""

    attrs: dict
    config: dict
    optimum_form: tuple[int, ...]
    optimum_mean: float
    runs: list[RunRecord]


def write_results(
    path: str | os.PathLike,
    *,
    mdp,
    runs,
    evaluations,
    config: dict,
    optimum=None,
) -> Path:
    """Write runs and their evaluations atomically to ``path`` and return it.

    Args:
        path: target file (conventionally ``*.h5``).
        mdp: the :class:`lab.offline.mdp.TabularMDP` the runs learned.
        runs: :class:`lab.offline.learners.LearningRun` list.
        evaluations: matching :class:`lab.offline.evaluation.RunEvaluation` list.
        config: JSON-serialisable settings of the invocation.
        optimum: a :class:`lab.offline.exact.Cycle` (the exact optimum) or None.
    """
    path = Path(path)
    if len(runs) != len(evaluations):
        raise QlabError("write_results needs one evaluation per run")
    if path.exists() and path.is_dir():
        raise QlabError(f"{path} is a directory")
    if not path.parent.exists():
        raise QlabError(f"cannot write {path}: folder {path.parent} does not exist")
    try:
        config_json = json.dumps(config, sort_keys=True)
    except TypeError as exc:
        raise QlabError(f"results config is not JSON-serialisable: {exc}") from None
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    try:
        with h5py.File(tmp, "w") as f:
            a = f.attrs
            a["format"] = FORMAT
            a["format_version"] = FORMAT_VERSION
            a["created_utc"] = datetime.now(UTC).strftime("%Y-%m-%dT%H:%M:%SZ")
            a["qlab_version"] = __version__
            a["mdp"] = mdp.name
            a["unit"] = mdp.unit
            a["n_runs"] = len(runs)
            a["config"] = config_json
            a["optimum_form"] = json.dumps(list(optimum.states) if optimum else [])
            a["optimum_mean"] = float(optimum.mean) if optimum else float("nan")
            g_runs = f.create_group("runs")
            for i, (run, ev) in enumerate(zip(runs, evaluations, strict=True)):
                g = g_runs.create_group(f"{i:03d}")
                g.attrs["seed"] = str(run.seed)
                g.attrs["learner_config"] = json.dumps(run.config.to_dict(), sort_keys=True)
                g.attrs["motion_form"] = json.dumps(list(ev.final_form))
                g.attrs["mean"] = ev.final_mean
                g.attrs["converged_step"] = -1 if ev.converged_step is None else ev.converged_step
                g.attrs["stable_step"] = ev.stable_step
                g.attrs["steps"] = run.steps
                g.attrs["trials"] = run.trials
                g.attrs["seconds"] = run.seconds
                g.create_dataset("q", data=run.q)
                if run.q_failure is not None:
                    g.create_dataset("q_failure", data=run.q_failure)
                c = g.create_group("curve")
                c.create_dataset("step", data=ev.steps)
                c.create_dataset("trial", data=ev.trials)
                c.create_dataset("mean", data=ev.mean)
                c.create_dataset("travel", data=ev.travel)
                c.create_dataset("accumulated", data=ev.accumulated)
                c.create_dataset("perturbation", data=ev.perturbation)
                forms = np.full((len(ev.forms), mdp.n_states), -1, dtype=np.int32)
                for k, form in enumerate(ev.forms):
                    forms[k, : len(form)] = form
                g.create_dataset("forms", data=forms, compression="gzip")
                g.create_dataset("greedy", data=run.eval_greedy.astype(np.int32), compression="gzip")
            f.flush()
        os.replace(tmp, path)
    except OSError as exc:
        raise QlabError(f"cannot write {path}: {exc}") from None
    finally:
        if tmp.exists():
            tmp.unlink()
    return path


def read_results(path: str | os.PathLike) -> Results:
    """Read a results file written by :func:`write_results`.

    Raises:
        QlabError: missing or unreadable file, wrong format or unsupported version.
    """
    path = Path(path)
    if not path.is_file():
        raise QlabError(f"{path}: no such results file")
    try:
        with h5py.File(path, "r") as f:
            attrs = {k: (v.item() if hasattr(v, "item") else v) for k, v in f.attrs.items()}
            if attrs.get("format") != FORMAT:
                raise QlabError(f"{path}: not a qlab results file (format {attrs.get('format')!r})")
            if attrs.get("format_version") != FORMAT_VERSION:
                raise QlabError(
                    f"{path}: results format_version {attrs.get('format_version')!r} is not "
                    f"supported (this qlab reads {FORMAT_VERSION})"
                )
            runs = []
            for name in sorted(f["runs"]):
                g = f["runs"][name]
                ga = g.attrs
                forms_arr = g["forms"][()]
                conv = int(ga["converged_step"])
                runs.append(
                    RunRecord(
                        seed=str(ga["seed"]),
                        learner_config=json.loads(ga["learner_config"]),
                        motion_form=tuple(json.loads(ga["motion_form"])),
                        mean=float(ga["mean"]),
                        converged_step=None if conv < 0 else conv,
                        stable_step=int(ga["stable_step"]),
                        steps=int(ga["steps"]),
                        trials=int(ga["trials"]),
                        seconds=float(ga["seconds"]),
                        q=g["q"][()],
                        q_failure=g["q_failure"][()] if "q_failure" in g else None,
                        curve={k: g["curve"][k][()] for k in g["curve"]},
                        forms=[tuple(int(x) for x in row[row >= 0]) for row in forms_arr],
                        greedy=g["greedy"][()],
                    )
                )
    except QlabError:
        raise
    except (OSError, KeyError, ValueError) as exc:
        raise QlabError(f"{path}: damaged results file: {exc}") from None
    return Results(
        attrs=attrs,
        config=json.loads(attrs["config"]),
        optimum_form=tuple(json.loads(attrs["optimum_form"])),
        optimum_mean=float(attrs["optimum_mean"]),
        runs=runs,
    )
