"""Calibration records: where a robot's record lives, writing it, reading it with its companions."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
from qlab.errors import QlabError
from qlab.robots import RobotSpec, load_robot

RECORD_FORMAT = "qlab-calibration-record"
RECORD_VERSION = 1
RECORD_FILE = "calibration.json"


SENSITIVITY_FILE = "sensitivity.json"


# ----- records --------------------------------------------------------------------------------
def record_path(robot: str | RobotSpec) -> Path:
    """Where ``robot``'s calibration record lives (its ``robot.toml`` ``calibration`` key, or beside it)."""
    spec = robot if isinstance(robot, RobotSpec) else load_robot(robot)
    return spec.calibration if spec.calibration is not None else spec.urdf_path.parent / RECORD_FILE


def _jsonable(v):
    """``v`` with every non-finite float (a failed evaluation's model value) as None."""
    if isinstance(v, dict):
        return {k: _jsonable(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [_jsonable(x) for x in v]
    if isinstance(v, float | np.floating):
        return float(v) if math.isfinite(v) else None
    if isinstance(v, np.integer):
        return int(v)
    return v


def write_record(record: dict, path: str | Path) -> Path:
    """Write a record as JSON, published atomically by the formats layer; NaN is written as null.

    A full or read-only disk is a one-line error and leaves no temporary file.
    """
    from qlab.formats.h5io import write_json_atomic

    return write_json_atomic(Path(path), _jsonable(record))


HELD_OUT_FILE = "held_out.json"
# the held-out claims as measured on the databases of the bristle pile, before the converged numerics
HELD_OUT_BEFORE_FILE = "held_out-pile.json"


def _companion(record: Path, name: str, key: str):
    """``key`` of the JSON file ``name`` beside a record, or None if there is no such file."""
    path = record.with_name(name)
    if not path.is_file():
        return None
    try:
        return json.loads(path.read_text())[key]
    except (ValueError, KeyError, TypeError) as exc:
        raise QlabError(f"{path.name} is malformed: {exc}") from None


def load_record(robot: str | RobotSpec) -> dict:
    """The calibration record of ``robot`` as a dict, with the held-out predictions if measured.

    Keys: ``robot``, ``terrain``, ``targets``, ``free`` (name, low, high, unit), ``fitted``
    (name -> value), ``residuals`` (per target: label, model, want, residual), ``sensitivity``
    (per parameter: the values tried and the optimum at each), ``history`` (every evaluation),
    ``search_seconds``, ``at_range_edge``; and ``held_out`` (list of claims: claim, paper, ours,
    unit, holds) when ``held_out.json`` exists beside the record, and ``held_out_before`` (claim
    -> the same, measured on the bristle pile before the converged numerics) when
    ``held_out-pile.json`` does. A sensitivity table computed
    after the fit (``sensitivity.json`` beside the record) fills ``sensitivity``. A fit made in
    stages keeps its earlier records beside the last as ``<record>-stage1.json``, ...: they are
    in ``earlier_stages`` (each with its ``file``), the last record's ``fixed`` holding their values.

    Raises:
        QlabError: the robot has no record, or the file is not a calibration record.
    """
    path = record_path(robot)
    try:
        rec = json.loads(path.read_text())
    except OSError:
        raise QlabError(f"no calibration record at {path.name} for this robot; run `qlab calibrate`") from None
    except ValueError as exc:
        raise QlabError(f"{path.name} is not valid JSON: {exc}") from None
    if rec.get("format") != RECORD_FORMAT or rec.get("format_version") != RECORD_VERSION:
        raise QlabError(f"{path.name} is not a version-{RECORD_VERSION} calibration record")
    rec["earlier_stages"] = []
    for stage in sorted(path.parent.glob(f"{path.stem}-stage*.json")):  # a fit in stages: the earlier records
        try:
            st = json.loads(stage.read_text())
        except (OSError, ValueError) as exc:
            raise QlabError(f"{stage.name} is not valid JSON: {exc}") from None
        if st.get("format") != RECORD_FORMAT:
            raise QlabError(f"{stage.name} is not a calibration record")
        rec["earlier_stages"].append(st | {"file": stage.name})
    if not rec.get("sensitivity"):
        rows = _companion(path, SENSITIVITY_FILE, "rows")
        if rows is not None:
            rec["sensitivity"] = rows
    held = _companion(path, HELD_OUT_FILE, "claims")
    if held is not None:
        rec["held_out"] = held
    before = _companion(path, HELD_OUT_BEFORE_FILE, "claims")
    if before is not None:
        try:
            rec["held_out_before"] = {c["claim"]: c for c in before}
        except (KeyError, TypeError) as exc:
            raise QlabError(f"{HELD_OUT_BEFORE_FILE} is malformed: {exc}") from None
    return rec
