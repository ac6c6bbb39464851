"""A reward database as a flat table (CSV, NPZ, Parquet) and as Gymnasium's tabular ``P`` dictionary.

One row per transition ``from_posture -> to_posture``: the mean, standard deviation and count of
every measure and every normalised reward, for people who work in pandas, R or MATLAB. The files
hold the table and nothing else, so tools read them as they are (``pd.read_csv(path)``,
``pd.read_parquet(path)``, ``np.load(path)``). What the columns mean (units, the database they
came from) is beside the data:

- CSV: a sidecar ``<file>-metadata.json`` in the W3C "CSV on the Web" layout (``tableSchema``
  with one entry per column: name, datatype, unit, description), plus a ``qlab`` entry with the
  source database's robot, terrain, repeats and provenance;
- Parquet: the same, in the file's schema metadata (each field's unit and description in the
  field's metadata, the ``qlab`` entry under the key ``qlab``);
- NPZ: the arrays, and one more array ``units`` of (column, unit) pairs.
"""

from __future__ import annotations

import csv
import io
import json
import os
from pathlib import Path

import numpy as np
from qlab.errors import QlabError
from qlab.formats import h5io
from qlab.units import UNITS

__all__ = ["FORMATS", "table", "columns", "export", "sidecar_path", "outputs", "gym_p"]

FORMATS = ("csv", "npz", "parquet")
_UNIT = {m: UNITS[m] for m in ("dx", "dy", "dyaw")}  # the measures a database averages, with their units
_MEASURE = {
    "dx": "travel along the robot's heading at the start of the transition",
    "dy": "travel to the robot's left",
    "dyaw": "change of heading, counter-clockwise",
}
CSVW_CONTEXT = "http://www.w3.org/ns/csvw"


def table(db) -> dict[str, np.ndarray]:
    """Column name -> (S * S,) array, rows ordered by (from_posture, to_posture)."""
    n = db.n_states
    frm, to = np.divmod(np.arange(n * n), n)
    cols: dict[str, np.ndarray] = {"from_posture": frm.astype(np.int64), "to_posture": to.astype(np.int64)}
    for m, unit in _UNIT.items():
        cols[f"{m}_mean_{unit}"] = np.asarray(db.mean[m], dtype=np.float64).ravel()
        cols[f"{m}_std_{unit}"] = np.asarray(db.std[m], dtype=np.float64).ravel()
    cols["count"] = np.asarray(db.count, dtype=np.int64).ravel()
    for r in sorted(db.reward):
        cols[f"reward_{r}"] = np.asarray(db.reward[r], dtype=np.float64).ravel()
    return cols


def columns(db) -> list[dict]:
    """One entry per column of :func:`table`: name, datatype, unit and description (CSVW terms)."""
    out = [
        {"name": "from_posture", "datatype": "integer", "unit": "posture id", "dc:description": "posture before"},
        {"name": "to_posture", "datatype": "integer", "unit": "posture id", "dc:description": "posture after"},
    ]
    for m, unit in _UNIT.items():
        what = _MEASURE[m]
        out.append({"name": f"{m}_mean_{unit}", "datatype": "double", "unit": unit, "dc:description": f"mean {what}"})
        out.append(
            {"name": f"{m}_std_{unit}", "datatype": "double", "unit": unit, "dc:description": f"repeat sd of {what}"}
        )
    out.append({"name": "count", "datatype": "integer", "unit": "repeats", "dc:description": "executions averaged"})
    for r in sorted(db.reward):
        unit = f"1.0 = {float(db.scale[r]):.6g} {db.reward_unit.get(r, '')}".strip()
        out.append({"name": f"reward_{r}", "datatype": "double", "unit": unit, "dc:description": "normalised reward"})
    return out


def _about(db) -> dict:
    a = db.attrs
    keep = ("robot", "terrain", "n_states", "n_repeats", "seed", "created_utc", "qlab_version", "format_version")
    out = {k: (a[k].item() if hasattr(a.get(k), "item") else a[k]) for k in keep if k in a}
    for k in ("attrs_sha256", "urdf_sha256"):
        if k in a:
            out[k] = str(a[k])
    out["missing_values"] = "empty cell (CSV) or NaN: a transition with no successful execution"
    return out


def sidecar_path(path: str | os.PathLike) -> Path:
    """The metadata file beside a CSV export: ``<file>-metadata.json`` (the CSVW convention)."""
    p = Path(path)
    return p.with_name(f"{p.name}-metadata.json")


def outputs(path: str | os.PathLike, fmt: str) -> list[Path]:
    """Every file an export to ``path`` in ``fmt`` writes."""
    return [Path(path), sidecar_path(path)] if fmt == "csv" else [Path(path)]


def _metadata(db, path: Path) -> dict:
    return {
        "@context": CSVW_CONTEXT,
        "url": path.name,
        "dc:title": f"qlab reward database {db.robot}-{db.terrain}: one row per transition",
        "tableSchema": {"columns": columns(db), "primaryKey": ["from_posture", "to_posture"]},
        "qlab": _about(db),
    }


def _write_csv(fh, cols: dict[str, np.ndarray]) -> None:
    w = csv.writer(fh)
    w.writerow(list(cols))
    rows = zip(*[c.tolist() for c in cols.values()], strict=True)
    w.writerows(
        ["" if isinstance(v, float) and v != v else (f"{v:.17g}" if isinstance(v, float) else v) for v in row]
        for row in rows
    )


def export(db, path: str | os.PathLike, fmt: str) -> Path:
    """Write ``db`` as ``fmt`` ("csv", "npz" or "parquet") to ``path``, atomically; return the path.

    A CSV export also writes its metadata beside it (:func:`sidecar_path`).
    """
    if fmt not in FORMATS:
        raise QlabError(f"unknown export format {fmt!r}; choose one of {', '.join(FORMATS)}")
    path = Path(path)
    cols = table(db)
    meta = _metadata(db, path)
    # Each file is composed in memory and published through the formats layer's one atomic write
    # (temp file, fsync, rename, fsync of the folder; a dead writer's temp file is removed). A CSV's
    # metadata goes first, so a CSV never exists without it.
    files: list[tuple[Path, bytes]] = []
    if fmt == "csv":
        text = io.StringIO(newline="")
        _write_csv(text, cols)
        sidecar = json.dumps(meta, indent=2, allow_nan=False) + "\n"
        files = [(sidecar_path(path), sidecar.encode()), (path, text.getvalue().encode())]
    elif fmt == "npz":
        units = [(c["name"], c["unit"]) for c in meta["tableSchema"]["columns"]]
        buf = io.BytesIO()
        np.savez_compressed(buf, **cols, units=np.array(units, dtype=str))
        files = [(path, buf.getvalue())]
    else:
        try:
            import pyarrow as pa
            import pyarrow.parquet as pq
        except ImportError:
            msg = "Parquet export needs pyarrow: pip install 'qlab[export]' (or use --to csv / npz)"
            raise QlabError(msg) from None
        fields = [
            pa.field(c["name"], pa.array(cols[c["name"]]).type).with_metadata(
                {"unit": c["unit"], "description": c["dc:description"]}
            )
            for c in meta["tableSchema"]["columns"]
        ]
        schema = pa.schema(fields, metadata={"qlab": json.dumps(meta, allow_nan=False)})
        buf = pa.BufferOutputStream()
        pq.write_table(pa.table(cols, schema=schema), buf)
        files = [(path, buf.getvalue().to_pybytes())]
    for target, data in files:
        h5io.write_bytes_atomic(target, data, suffix=target.suffix)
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
