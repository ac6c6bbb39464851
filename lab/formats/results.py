"""Results file of off-line learning runs (``qlab learn --out FILE``), read by the analysis tools.

One HDF5 file per invocation, written through :mod:`qlab.formats.h5io` like the reward databases:
composed in memory, published atomically and durably (temp file, fsync, rename, fsync of the
folder), fletcher32 on every dataset, the attributes fingerprint ``attrs_sha256`` at the root
(format version 2; version 1 files are still read). Layout:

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
from qlab import __version__
from qlab.errors import QlabError
from qlab.formats import h5io

__all__ = [
    "FORMAT",
    "FORMAT_VERSION",
    "SUPPORTED_FORMAT_VERSIONS",
    "RunRecord",
    "Results",
    "write_results",
    "read_results",
]

FORMAT = "qlab-learning-results"
FORMAT_VERSION = 2  # 2: fletcher32 on every dataset and the attributes fingerprint
SUPPORTED_FORMAT_VERSIONS = (1, 2)
LABEL = "qlab learning-results file"
_REQUIRED_ATTRS = ("format", "format_version", "mdp", "unit", "n_runs", "config", "optimum_form", "optimum_mean")
_RUN_ATTRS = (
    "seed",
    "learner_config",
    "motion_form",
    "mean",
    "converged_step",
    "stable_step",
    "steps",
    "trials",
    "seconds",
)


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
    """Write runs and their evaluations atomically and durably to ``path`` and return it.

    Published like a reward database (:func:`qlab.formats.h5io.atomic_write`: temp file in the
    target's folder, fsync, rename, fsync of the folder), with fletcher32 checksums on every
    dataset and the attributes fingerprint ``attrs_sha256``.

    Args:
        path: target file (conventionally ``*.h5``).
        mdp: the :class:`qlab.offline.mdp.TabularMDP` the runs learned.
        runs: :class:`qlab.offline.learners.LearningRun` list.
        evaluations: matching :class:`qlab.offline.evaluation.RunEvaluation` list.
        config: JSON-serialisable settings of the invocation.
        optimum: a :class:`qlab.offline.exact.Cycle` (the exact optimum) or None.

    Raises:
        QlabError: mismatched inputs, a folder or missing folder at ``path``, a config that is
            not JSON, or a file system that refused (full, read-only); an existing ``path`` is
            then left as it was.
    """
    path = Path(path)
    if len(runs) != len(evaluations):
        raise QlabError("write_results needs one evaluation per run")
    if path.is_dir():
        raise QlabError(f"cannot write {path}: it is a folder")
    if not path.parent.exists():
        raise QlabError(f"cannot write {path}: folder {path.parent} does not exist")
    try:
        config_json = json.dumps(config, sort_keys=True)
    except (TypeError, ValueError) as exc:
        raise QlabError(f"results config is not JSON-serialisable: {h5io.one_line(exc)}") from None

    def compose(f: h5py.File) -> None:
        a = f.attrs
        a["format"] = FORMAT
        a["format_version"] = np.int64(FORMAT_VERSION)
        a["created_utc"] = datetime.now(UTC).strftime("%Y-%m-%dT%H:%M:%SZ")
        a["qlab_version"] = __version__
        a["mdp"] = mdp.name
        a["unit"] = mdp.unit
        a["n_runs"] = np.int64(len(runs))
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
            unit = mdp.unit or "reward"
            h5io.create_dataset(g, "q", run.q)
            _doc(g["q"], "reward", "final Q table [state, action] (QN for two-mode)")
            if run.q_failure is not None:
                h5io.create_dataset(g, "q_failure", run.q_failure)
                _doc(g["q_failure"], "reward", "two-mode failure values QF = tau ln(1 - pF) [state, action]")
            c = g.create_group("curve")
            for key, values in (
                ("step", ev.steps),
                ("trial", ev.trials),
                ("mean", ev.mean),
                ("travel", ev.travel),
                ("accumulated", ev.accumulated),
                ("perturbation", ev.perturbation),
            ):
                h5io.create_dataset(c, key, values)
                _doc(c[key], *_CURVE_DOCS[key](unit))
            forms = np.full((len(ev.forms), mdp.n_states), -1, dtype=np.int32)
            for k, form in enumerate(ev.forms):
                forms[k, : len(form)] = form
            h5io.create_dataset(g, "forms", forms)
            _doc(g["forms"], "posture id", "motion form at each evaluation point, padded with -1")
            h5io.create_dataset(g, "greedy", run.eval_greedy.astype(np.int32))
            _doc(g["greedy"], "action", "greedy action of every state at each evaluation point (-1: terminal)")

    return h5io.atomic_write(path, compose)


_CURVE_DOCS = {
    "step": lambda u: ("learning steps", "learning step of each evaluation point"),
    "trial": lambda u: ("trials", "trials completed at each evaluation point"),
    "mean": lambda u: (f"{u} per step", "travel per step of the greedy motion form at each evaluation point"),
    "travel": lambda u: (u, "cumulative travel of the first greedy steps at each evaluation point"),
    "accumulated": lambda u: ("reward", "accumulated Q table (sum of every valid entry) at each evaluation point"),
    "perturbation": lambda u: ("reward per entry", "change of the accumulated Q table per entry since the last point"),
}


def _doc(dataset, units: str, description: str) -> None:
    dataset.attrs["units"] = units
    dataset.attrs["description"] = description


def read_results(path: str | os.PathLike) -> Results:
    """Read a results file written by :func:`write_results`.

    Version 2 files are checked like reward databases: every dataset's fletcher32 checksum and
    the attributes fingerprint; version 1 files (no checksums) are still read.

    Raises:
        QlabError: one line naming the path: missing or unreadable file, another format, an
            unsupported version, changed attributes, a missing attribute or dataset, or a
            checksum failure.
    """
    path = Path(path)
    f, version = h5io.open_checked(path, FORMAT, SUPPORTED_FORMAT_VERSIONS, LABEL)
    checksum = version >= 2
    try:
        with f:
            if checksum or h5io.DIGEST_ATTR in f.attrs:
                h5io.check_digest(f, path, LABEL)
            attrs = {k: h5io.plain(v) for k, v in f.attrs.items()}
            missing = [k for k in _REQUIRED_ATTRS if k not in attrs]
            if missing:
                raise QlabError(f"{path}: {LABEL} lacks root attr(s) {', '.join(missing)}")
            if "runs" not in f or not isinstance(f["runs"], h5py.Group):
                raise QlabError(f"{path}: {LABEL} lacks the group 'runs'")
            runs = []
            for name in sorted(f["runs"]):
                g = f["runs"][name]
                ga = g.attrs
                missing = [k for k in _RUN_ATTRS if k not in ga]
                if missing:
                    raise QlabError(f"{path}: run {name} lacks attr(s) {', '.join(missing)}")

                def ds(key, g=g):
                    return h5io.read_dataset(f, path, f"{g.name}/{key}", checksum=checksum)

                forms_arr = ds("forms")
                conv = int(ga["converged_step"])
                runs.append(
                    RunRecord(
                        seed=str(h5io.plain(ga["seed"])),
                        learner_config=json.loads(ga["learner_config"]),
                        motion_form=tuple(json.loads(ga["motion_form"])),
                        mean=float(ga["mean"]),
                        converged_step=None if conv < 0 else conv,
                        stable_step=int(ga["stable_step"]),
                        steps=int(ga["steps"]),
                        trials=int(ga["trials"]),
                        seconds=float(ga["seconds"]),
                        q=ds("q"),
                        q_failure=ds("q_failure") if "q_failure" in g else None,
                        curve={k: ds(f"curve/{k}") for k in g["curve"]},
                        forms=[tuple(int(x) for x in row[row >= 0]) for row in forms_arr],
                        greedy=ds("greedy"),
                    )
                )
            config = json.loads(attrs["config"])
            optimum_form = tuple(json.loads(attrs["optimum_form"]))
            optimum_mean = float(attrs["optimum_mean"])
    except QlabError:
        raise
    except (OSError, KeyError, ValueError, TypeError, RuntimeError) as exc:
        raise QlabError(f"{path}: damaged {LABEL}: {h5io.one_line(exc)}") from None
    if not isinstance(config, dict):
        raise QlabError(f"{path}: {LABEL} attr 'config' must be a JSON object")
    if len(runs) != attrs["n_runs"]:
        raise QlabError(f"{path}: {LABEL} holds {len(runs)} runs, its attr n_runs says {attrs['n_runs']}")
    return Results(
        attrs=attrs,
        config=config,
        optimum_form=optimum_form,
        optimum_mean=optimum_mean,
        runs=runs,
    )
