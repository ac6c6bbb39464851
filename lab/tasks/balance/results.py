"""The balance runs' results file (``qlab balance --out FILE``): learned tables and test counts.

Written through the project's HDF5 layer (:mod:`lab.formats.h5io`, as the learning results):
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
``/trace/<key>``                   one recorded test trial (optional), attrs ``run``, ``push``
=================================  ===========================================================
"""

from __future__ import annotations

import hashlib
import json
import os
from datetime import UTC, datetime
from pathlib import Path

import numpy as np

from lab import __version__
from lab.errors import QlabError
from lab.formats import h5io

__all__ = ["FORMAT", "FORMAT_VERSION", "write_balance_results", "read_balance_results", "content_digest"]

FORMAT = "qlab-balance-results"
FORMAT_VERSION = 1
LABEL = "qlab balance-results file"
_ARRAYS = ("learning_failures", "learning_ticks", "test_ticks", "test_failed", "q", "q_total", "q_failure")
_ATTRS = ("learner", "seed", "successes", "longer_than_100", "seconds", "sim_seconds")


def content_digest(runs: list[dict]) -> str:
    """SHA-256 of the runs' content (arrays' bytes, learner, seed and counts; not the timings)."""
    h = hashlib.sha256()
    for r in runs:
        h.update(json.dumps([r["learner"], int(r["seed"]), int(r["successes"]), int(r["longer_than_100"])]).encode())
        for k in _ARRAYS:
            v = r.get(k)
            if v is not None:
                a = np.ascontiguousarray(v)
                h.update(k.encode() + a.dtype.str.encode() + str(a.shape).encode() + a.tobytes())
    return h.hexdigest()


def write_balance_results(path: str | os.PathLike, runs: list[dict], config: dict, command: str) -> Path:
    """Write ``runs`` (from :func:`lab.tasks.balance.learning.run_many`) to ``path`` atomically."""
    if not runs:
        raise QlabError("no runs to write")
    trace = next(((i, r["trace"]) for i, r in enumerate(runs) if r.get("trace") is not None), None)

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
        if trace is not None:
            i, tr = trace
            tg = f.create_group("trace")
            tg.attrs["run"] = i
            tg.attrs["push"] = json.dumps(tr["push"])
            tg.attrs["failed"] = bool(tr["failed"])
            tg.attrs["ticks"] = int(tr["ticks"])
            for k, v in tr.items():
                if isinstance(v, np.ndarray) and v.ndim >= 1 and v.size:
                    h5io.create_dataset(tg, k, v)

    return h5io.atomic_write(path, compose)


def read_balance_results(path: str | os.PathLike, *, verify: bool = True) -> dict:
    """Read a balance-results file: {"config", "command", "content_sha256", "runs", "trace"}.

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
            runs.append(r)
        trace = None
        if "trace" in f:
            tg = f["trace"]
            trace = {k: tg[k][()] for k in tg}
            trace |= {
                "push": json.loads(h5io.plain(tg.attrs["push"])),
                "run": int(tg.attrs["run"]),
                "failed": bool(tg.attrs["failed"]),
                "ticks": int(tg.attrs["ticks"]),
            }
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
