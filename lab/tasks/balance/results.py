"""The balance runs' results file (``qlab balance --out FILE``): learned tables and test counts.

Written through the project's HDF5 layer (:mod:`qlab.formats.h5io`, as the learning results):
composed in memory, published atomically, fletcher32 on every dataset, attributes fingerprint.
On top of that the root attr ``content_sha256`` fingerprints the content (every dataset's
bytes and the run attributes), so a shipped preset file can be checked by the report.

=================================  ===========================================================
path                               content
=================================  ===========================================================
``/`` attrs                        ``format = "qlab-balance-results"``, ``format_version``,
                                   ``created_utc``, ``qlab_version``, ``n_runs``, ``config``
                                   (JSON: the run settings but the learner), ``command`` (the
                                   command line that rebuilds the file), ``content_sha256``
``/runs/<i>`` attrs                ``learner``, ``seed``, ``successes``, ``longer_than_100``,
                                   ``seconds``, ``sim_seconds``, ``test_reasons`` (JSON)
``/runs/<i>/learning_failures``    (T,) int8, 1 where learning trial t failed
``/runs/<i>/learning_ticks``       (T,) int16, ticks each learning trial lasted
``/runs/<i>/test_ticks``           (N,) int16, ticks each test trial lasted (200: whole trial)
``/runs/<i>/test_failed``          (N,) int8
``/runs/<i>/q``                    (297, 3) float64 learned QN
``/runs/<i>/q_total``              (297, 3) float64 QT = QN + QF (the test's table)
``/runs/<i>/q_failure``            (297, 3) float64 QF (two-mode only)
``/runs/<i>/trace/<key>``          a recorded test trial (optional), attrs ``push`` (JSON),
                                   ``failed``, ``ticks``; keys as ``TrialResult.trace``
=================================  ===========================================================
"""

from __future__ import annotations

import hashlib
import json
import os
from datetime import UTC, datetime
from pathlib import Path

import numpy as np
from qlab import __version__
from qlab.errors import QlabError
from qlab.formats import h5io

__all__ = [
    "FORMAT",
    "FORMAT_VERSION",
    "write_balance_results",
    "read_balance_results",
    "merge_balance_results",
    "content_digest",
]

FORMAT = "qlab-balance-results"
FORMAT_VERSION = 1
LABEL = "qlab balance-results file"
_ARRAYS = ("learning_failures", "learning_ticks", "test_ticks", "test_failed", "q", "q_total", "q_failure")
_ATTRS = ("learner", "seed", "successes", "longer_than_100", "seconds", "sim_seconds")


def _trace_arrays(tr: dict) -> dict:
    return {k: v for k, v in sorted(tr.items()) if isinstance(v, np.ndarray) and v.ndim >= 1 and v.size}


def content_digest(runs: list[dict]) -> str:
    """SHA-256 of the runs' content (arrays' bytes, learner, seed, counts, traces; not the timings)."""
    h = hashlib.sha256()

    def add(k, v):
        a = np.ascontiguousarray(v)
        h.update(k.encode() + a.dtype.str.encode() + str(a.shape).encode() + a.tobytes())

    for r in runs:
        h.update(json.dumps([r["learner"], int(r["seed"]), int(r["successes"]), int(r["longer_than_100"])]).encode())
        for k in _ARRAYS:
            if r.get(k) is not None:
                add(k, r[k])
        tr = r.get("trace")
        if tr is not None:
            h.update(json.dumps([tr["push"], bool(tr["failed"]), int(tr["ticks"])], sort_keys=True).encode())
            for k, v in _trace_arrays(tr).items():
                add("trace/" + k, v)
    return h.hexdigest()


def write_balance_results(path: str | os.PathLike, runs: list[dict], config: dict, command: str) -> Path:
    """Write ``runs`` (from :func:`qlab.tasks.balance.learning.run_many`) to ``path`` atomically."""
    if not runs:
        raise QlabError("no runs to write")

    def compose(f):
        f.attrs["format"] = FORMAT
        f.attrs["format_version"] = FORMAT_VERSION
        f.attrs["created_utc"] = datetime.now(UTC).isoformat(timespec="seconds")
        f.attrs["qlab_version"] = __version__
        f.attrs["n_runs"] = len(runs)
        f.attrs["config"] = json.dumps(config, sort_keys=True)
        f.attrs["command"] = command
        f.attrs["content_sha256"] = content_digest(runs)
        g = f.create_group("runs")
        for i, r in enumerate(runs):
            rg = g.create_group(str(i))
            for k in _ATTRS:
                rg.attrs[k] = r[k]
            rg.attrs["test_reasons"] = json.dumps(list(r["test_reasons"]))
            for k in _ARRAYS:
                if r.get(k) is not None:
                    h5io.create_dataset(rg, k, np.asarray(r[k]))
            tr = r.get("trace")
            if tr is not None:
                tg = rg.create_group("trace")
                tg.attrs["push"] = json.dumps(tr["push"], sort_keys=True)
                tg.attrs["failed"] = bool(tr["failed"])
                tg.attrs["ticks"] = int(tr["ticks"])
                for k, v in _trace_arrays(tr).items():
                    h5io.create_dataset(tg, k, v)

    return h5io.atomic_write(path, compose)


def read_balance_results(path: str | os.PathLike, *, verify: bool = True) -> dict:
    """Read a balance-results file: {"config", "command", "content_sha256", "runs", "trace"}.

    ``trace`` is the first run's recorded test trial (each run's own is ``runs[i]["trace"]``).

    Args:
        path: the file.
        verify: recompute ``content_sha256`` from the content and refuse a mismatch.

    Raises:
        QlabError: not such a file, another format or version, damaged, or (``verify``) its
            content does not match its fingerprint.
    """
    f, _ = h5io.open_checked(path, FORMAT, (FORMAT_VERSION,), LABEL)
    try:
        h5io.check_digest(f, Path(path), LABEL)
        runs = []
        for i in range(int(f.attrs["n_runs"])):
            rg = f["runs"][str(i)]
            r = {k: h5io.plain(rg.attrs[k]) for k in _ATTRS}
            r["test_reasons"] = json.loads(h5io.plain(rg.attrs["test_reasons"]))
            for k in _ARRAYS:
                r[k] = rg[k][()] if k in rg else None
            r["trace"] = None
            if "trace" in rg:
                tg = rg["trace"]
                r["trace"] = {k: tg[k][()] for k in tg} | {
                    "push": json.loads(h5io.plain(tg.attrs["push"])),
                    "failed": bool(tg.attrs["failed"]),
                    "ticks": int(tg.attrs["ticks"]),
                }
            runs.append(r)
        trace = next((r["trace"] for r in runs if r["trace"] is not None), None)
        out = {
            "config": json.loads(h5io.plain(f.attrs["config"])),
            "command": h5io.plain(f.attrs["command"]),
            "content_sha256": h5io.plain(f.attrs["content_sha256"]),
            "created_utc": h5io.plain(f.attrs["created_utc"]),
            "runs": runs,
            "trace": trace,
        }
    except (KeyError, OSError, ValueError) as exc:
        raise QlabError(f"{path}: damaged {LABEL} ({h5io.one_line(exc)})") from None
    finally:
        f.close()
    if verify and content_digest(runs) != out["content_sha256"]:
        raise QlabError(f"{path}: {LABEL} content does not match its fingerprint (content_sha256)")
    return out


def with_defaults(config: dict) -> dict:
    """``config`` with every run setting it does not record at its default (a file older than the setting).

    A setting added to the runs later (the two-mode step length's reading) had, in every older
    file, the value its default still is; filling it in lets old and new files of the same runs merge.
    """
    from qlab.tasks.balance.learning import RunConfig

    defaults = RunConfig().to_dict()
    defaults.pop("learner", None)
    defaults.pop("task", None)
    return {**{k: v for k, v in defaults.items() if k not in config}, **config}


def merge_balance_results(paths: list[str | os.PathLike], out: str | os.PathLike, command: str) -> Path:
    """Merge results files of the same settings into one, runs in the order ``qlab balance`` makes.

    The order is learner (q, then two-mode) then seed, as one ``qlab balance --runs N`` call
    writes them; since a run depends only on its settings and seed, the merged content (and so
    its ``content_sha256``) is that of the single call.

    Raises:
        QlabError: no files, files with different settings, or a (learner, seed) run twice.
    """
    if not paths:
        raise QlabError("nothing to merge")
    parts = [read_balance_results(p) for p in paths]
    for part in parts:
        part["config"] = with_defaults(part["config"])
    config = parts[0]["config"]
    for p, part in zip(paths, parts, strict=True):
        if part["config"] != config:
            raise QlabError(f"{p}: other settings than {paths[0]}; only runs of the same settings merge")
    runs = [r for part in parts for r in part["runs"]]
    order = {"q": 0, "two-mode": 1}
    runs.sort(key=lambda r: (order.get(r["learner"], 9), int(r["seed"])))
    keys = [(r["learner"], int(r["seed"])) for r in runs]
    if len(set(keys)) != len(keys):
        raise QlabError("a (learner, seed) run appears twice in the files to merge")
    return write_balance_results(out, runs, config, command)
