"""A reward database as a flat table (CSV, NPZ, Parquet) and as Gymnasium's tabular ``P`` dictionary.

One row per transition ``from -> to``: the mean, standard deviation and count of every measure and
every normalised reward, for people who work in pandas, R or MATLAB. Units are in the column names
(``dx_mm``) and in a header comment (CSV) or the archive's ``units`` entry (NPZ).
"""

from __future__ import annotations

import csv
import os
from pathlib import Path

import numpy as np

from lab.errors import QlabError

__all__ = ["FORMATS", "table", "export", "gym_p"]

FORMATS = ("csv", "npz", "parquet")
_UNIT = {"dx": "mm", "dy": "mm", "dyaw": "deg"}


def table(db) -> dict[str, np.ndarray]:
    """Column name -> (S * S,) array, rows ordered by (from, to)."""
    n = db.n_states
    frm, to = np.divmod(np.arange(n * n), n)
    cols: dict[str, np.ndarray] = {"from": frm.astype(np.int64), "to": to.astype(np.int64)}
    for m, unit in _UNIT.items():
        cols[f"{m}_mean_{unit}"] = np.asarray(db.mean[m], dtype=np.float64).ravel()
        cols[f"{m}_std_{unit}"] = np.asarray(db.std[m], dtype=np.float64).ravel()
    cols["count"] = np.asarray(db.count, dtype=np.int64).ravel()
    for r in sorted(db.reward):
        cols[f"reward_{r}"] = np.asarray(db.reward[r], dtype=np.float64).ravel()
    return cols


def _units(db) -> dict[str, str]:
    u = {"from": "posture id", "to": "posture id", "count": "repeats"}
    for m, unit in _UNIT.items():
        u[f"{m}_mean_{unit}"] = unit
        u[f"{m}_std_{unit}"] = unit
    for r in db.reward:
        u[f"reward_{r}"] = f"1.0 = {float(db.scale[r]):.6g} {db.reward_unit.get(r, '')}".strip()
    return u


def export(db, path: str | os.PathLike, fmt: str) -> Path:
    """Write ``db`` as ``fmt`` ("csv", "npz" or "parquet") to ``path``, atomically; return the path."""
    if fmt not in FORMATS:
        raise QlabError(f"unknown export format {fmt!r}; choose one of {', '.join(FORMATS)}")
    path = Path(path)
    cols = table(db)
    units = _units(db)
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    try:
        if fmt == "csv":
            with open(tmp, "w", newline="") as fh:
                fh.write(f"# qlab reward database {db.robot}-{db.terrain}, {db.n_repeats} repeats; units: ")
                fh.write("; ".join(f"{k} [{v}]" for k, v in units.items()) + "\n")
                w = csv.writer(fh)
                w.writerow(list(cols))
                rows = zip(*[c.tolist() for c in cols.values()], strict=True)
                w.writerows(
                    [
                        "" if isinstance(v, float) and v != v else (f"{v:.9g}" if isinstance(v, float) else v)
                        for v in row
                    ]
                    for row in rows
                )
        elif fmt == "npz":
            with open(tmp, "wb") as fh:
                np.savez_compressed(fh, **cols, units=np.array(list(units.items()), dtype=str))
        else:
            try:
                import pyarrow as pa
                import pyarrow.parquet as pq
            except ImportError:
                raise QlabError("Parquet export needs pyarrow: pip install pyarrow (or use --to csv / npz)") from None
            schema_meta = {k.encode(): v.encode() for k, v in units.items()}
            tab = pa.table(cols).replace_schema_metadata(schema_meta)
            pq.write_table(tab, tmp)
        os.replace(tmp, path)
    except OSError as exc:
        tmp.unlink(missing_ok=True)
        raise QlabError(f"cannot write {path}: {exc.strerror or exc}") from None
    return path


def gym_p(mdp) -> dict[int, dict[int, list[tuple[float, int, float, bool]]]]:
    """Gymnasium's tabular model ``P[s][a] = [(probability, next_state, reward, terminated)]``.

    The form of Gymnasium's toy-text environments, which tabular-RL libraries (MushroomRL's
    FiniteMDP via its arrays, pymdptoolbox via :meth:`TabularMDP.to_arrays`) read. Only valid
    actions are listed.
    """
    done = mdp.done
    p: dict[int, dict[int, list]] = {}
    for s in range(mdp.n_states):
        p[s] = {}
        for a in range(mdp.n_actions):
            if mdp.valid[s, a]:
                p[s][a] = [(1.0, int(mdp.next_state[s, a]), float(mdp.reward[s, a]), bool(done[s, a]))]
    return p
