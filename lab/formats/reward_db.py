"""Reward-database file format (HDF5, schema in databases/README.md): the one module that reads and writes it.

A reward database holds every measured repeat of every posture-to-posture transition of one
robot on one terrain, the statistics over repeats and the normalised rewards the off-line
learner looks up ([Hara], section 2: execute every transition several times, average, and
normalise). Arrays are indexed ``[from_state, to_state]``; repeats are the first axis.

Public API: :func:`compute_statistics`, :func:`write`, :func:`read`, :func:`verify`,
:func:`summary`, and the :class:`RewardDatabase` / :class:`VerifyReport` /
:class:`ExtraReward` records.

Decisions beyond the schema contract (schema additions are marked "added"):

- ``samples/failed`` (added): (R, S, S) uint8, 1 where the sample was flagged failed (simulation
  blow-up, robot flipped). Failed samples are NaN in every ``samples/<measure>``; they are
  never stored as numbers. Stored as uint8, not HDF5's bool enum, so that any
  HDF5 reader sees plain 0/1; :func:`read` returns it as bool.
- A sample is either measured or not: the NaN pattern of dx, dy, dyaw and tilt is identical.
  In an incomplete database a NaN sample is "not executed yet" (or failed); in a ``complete``
  database every sample was executed, so a NaN sample must be flagged failed.
- ``std`` is the sample standard deviation (ddof=1) and is NaN where ``count < 2`` (one repeat
  carries no spread information; reporting 0 would claim a perfectly repeatable transition).
- ``mean`` is NaN where ``count == 0``; so are the rewards. A ``complete`` database has
  ``count >= 1`` everywhere, hence finite means and rewards.
- ``scale`` of a reward is ``max |mean|`` over finite means, in mm or degrees; if that is 0 (or
  there is no finite mean) the scale is 1.0 and the reward is 0 (NaN stays NaN).
- ``reward/*`` attrs (added beyond ``scale``): ``unit`` ("mm" / "deg"), ``source`` (the dataset
  normalised, e.g. "mean/dx") and ``description``. Extra rewards (e.g. the weighting rule's
  "combined", [Hara] section 5.2) carry the same attrs.
- Root attrs (added): ``qlab_version``, ``pybullet_version``, ``numpy_version``,
  ``h5py_version``, ``hdf5_version``; ``config`` is a JSON string with sorted keys.
- Every dataset is chunked, shuffled, gzip-compressed and fletcher32-checksummed; the writer
  never records object timestamps, so the same inputs (and ``created_utc``) give the same bytes.
- Format version 2 (added): the root attr ``attrs_sha256`` fingerprints every attribute and the
  dataset layout (:mod:`qlab.formats.h5io`), so an edited seed, robot or terrain name no longer
  passes; ``robot_files/<name>`` (uint8, optional) hold the robot's description files as built
  (``robot.toml`` and its URDF, byte for byte, so ``urdf_sha256`` can be recomputed from them)
  and the root attr ``terrain_spec`` (JSON, optional) the terrain's parameters: the database is
  self-contained. Version 1 files (no fingerprint, no robot files) are still read.
- :func:`read` verifies by default: what :func:`verify` rejects, no reader gets.
"""

from __future__ import annotations

import hashlib
import importlib.metadata
import itertools
import json
import math
import os
import re
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path

import h5py
import numpy as np
from qlab.errors import QlabError
from qlab.formats import h5io
from qlab.units import REWARD_MEASURE, UNITS

FORMAT = "qlab-reward-db"
FORMAT_VERSION = 3  # 3: may hold history-aware rewards (root attr second_order), checked on read
SUPPORTED_FORMAT_VERSIONS = (1, 2, 3)  # versions read() accepts
LABEL = "qlab reward database"  # what messages call a file of this format
ROBOT_FILES = "robot_files"  # group of the robot's description files (format version 2)
ROBOT_DESCRIPTION = "robot.toml"  # the file of robot_files that names the others
MAX_SEED = 2**63 - 1  # seeds are stored as int64
MEASURES = ("dx", "dy", "dyaw", "tilt")  # float64 sample datasets, (R, S, S)
MEAN_MEASURES = ("dx", "dy", "dyaw")  # averaged measures
REWARDS = REWARD_MEASURE  # reward name -> measure it normalises (qlab.units holds both maps)

# Root attrs every file carries (the schema contract plus the version attrs).
VERSION_ATTRS = ("qlab_version", "pybullet_version", "numpy_version", "h5py_version")
REQUIRED_ATTRS = (
    "format",
    "format_version",
    "robot",
    "terrain",
    "n_states",
    "n_repeats",
    "complete",
    "urdf_sha256",
    "config",
    "seed",
    "created_utc",
    *VERSION_ATTRS,
)
_RESERVED_ATTRS = (*REQUIRED_ATTRS, "hdf5_version", h5io.DIGEST_ATTR, "terrain_spec")

# Tolerance when comparing stored statistics with ones recomputed from the samples.
STAT_TOLERANCE = 1e-12

_REWARD_DESCRIPTIONS = {
    "rx": "forward travel per step (mean dx) / max |mean dx|",
    "ry": "leftward travel per step (mean dy) / max |mean dy|",
    "ryaw": "counter-clockwise turn per step (mean dyaw) / max |mean dyaw|",
}
_SHA256 = re.compile(r"^[0-9a-f]{64}$")
_NAME = re.compile(r"^[A-Za-z0-9_]+$")
_FILE_NAME = re.compile(r"^[A-Za-z0-9_.-]+$")


@dataclass(frozen=True)
class RewardDatabase:
    """A reward database held in memory. Arrays are indexed ``[from_state, to_state]``."""

    robot: str
    terrain: str
    postures: np.ndarray  # (S, J) float64, degrees
    # dx, dy, dyaw, tilt: (R, S, S) float64, mm / mm / deg / deg, NaN = not executed or failed;
    # steps: (R, S, S) int32; failed: (R, S, S) bool
    samples: dict[str, np.ndarray]
    mean: dict[str, np.ndarray]  # dx, dy, dyaw: (S, S) float64, mm / mm / deg
    std: dict[str, np.ndarray]  # same keys, sample std (ddof=1), NaN where count < 2
    count: np.ndarray  # (S, S) int32
    reward: dict[str, np.ndarray]  # rx, ry, ryaw (+ any extra, e.g. "combined"): (S, S) in [-1, 1]
    scale: dict[str, float]  # reward name -> physical units that 1.0 stands for
    reward_unit: dict[str, str]  # reward name -> "mm" / "deg"
    attrs: dict = field(default_factory=dict)  # root attrs; attrs["config"] parsed from JSON
    path: Path | None = None
    reward_info: dict[str, dict[str, str]] = field(default_factory=dict)  # name -> source, description
    robot_files: dict[str, bytes] = field(default_factory=dict, repr=False)  # file name -> bytes as built

    @property
    def n_states(self) -> int:
        """Number of postures S."""
        return int(self.postures.shape[0])

    @property
    def n_repeats(self) -> int:
        """Number of repeats R."""
        return int(self.samples["dx"].shape[0])

    @property
    def complete(self) -> bool:
        """Whether the build finished (every transition measured at least once)."""
        return bool(self.attrs.get("complete", False))

    @property
    def numerics(self):
        """The stored numerics check (:class:`qlab.formats.numerics.NumericsCheck`), or None if not checked."""
        from qlab.formats.numerics import ATTR, NumericsCheck

        return self._record(ATTR, NumericsCheck)

    def _record(self, attr: str, cls):
        """The record stored as the root attr ``attr`` (a JSON object), read by ``cls.from_dict``; or None."""
        stored = self.attrs.get(attr)
        return cls.from_dict(stored) if stored is not None else None

    @property
    def history(self):
        """The stored history check (:class:`qlab.formats.history.HistoryCheck`), or None if not checked."""
        from qlab.formats.history import ATTR, HistoryCheck

        return self._record(ATTR, HistoryCheck)

    @property
    def second_order(self):
        """The measured history-aware rewards (:class:`qlab.formats.second_order.SecondOrder`), or None."""
        from qlab.formats.second_order import ATTR, SecondOrder

        return self._record(ATTR, SecondOrder)

    @property
    def learning(self):
        """The robot's learning defaults (:class:`qlab.robots.LearningDefaults`), from its stored description.

        Its ``[learning]`` section; a file built before descriptions had one (or a version-1 file,
        which stores none) takes the section of the built-in robot of its name if that robot's
        URDF is byte for byte the stored one (or none is stored), else the generic defaults.
        """
        from qlab.robots import LearningDefaults, builtin_robots, learning_from_toml, load_robot

        toml = self.robot_files.get(ROBOT_DESCRIPTION)
        if toml is not None:
            found = learning_from_toml(toml, f"{self.robot}'s stored {ROBOT_DESCRIPTION}")
            if found != LearningDefaults():  # the description has a [learning] section
                return found
        if self.robot in builtin_robots():
            builtin = load_robot(self.robot)
            stored = self.robot_files.get(builtin.urdf_path.name)
            if toml is None or stored == builtin.urdf_path.read_bytes():
                return builtin.learning
        return LearningDefaults()


@dataclass(frozen=True)
class ExtraReward:
    """An additional normalised reward stored under ``reward/<name>`` (e.g. "combined").

    Attributes:
        values: (S, S) float64 in [-1, 1]; NaN where undefined.
        scale: the physical amount that 1.0 stands for (in ``unit``).
        unit: physical unit of ``scale`` ("mm", "deg", ...).
        source: what was normalised, e.g. "w*rx + s*sgn(w)*(1-|w|)*ry, w=0.5, s=+1".
        description: one human-readable line.
    """

    values: np.ndarray  # (S, S) float64, dimensionless in [-1, 1]
    scale: float  # units of `unit` per 1.0 of reward
    unit: str
    source: str
    description: str = ""


@dataclass(frozen=True)
class VerifyReport:
    """Result of :func:`verify`: ``ok`` only if no problem was found."""

    ok: bool
    problems: list[str]  # one line each
    checks: list[str]  # what was checked, one line each
    path: Path | None = None


# --------------------------------------------------------------------------- statistics


def compute_statistics(samples: Mapping[str, np.ndarray], failed: np.ndarray | None) -> dict:
    """Statistics over repeats of the sampled transitions.

    Sums run over repeats in index order in an explicit loop, so the result depends only on the
    sample values (not on memory layout or numpy's reduction strategy): the same samples give
    the same bytes, which is what lets a resumed build match an uninterrupted one.

    Args:
        samples: ``dx``, ``dy``, ``dyaw`` (mm, mm, degrees), each (R, S, S) float64 with NaN
            where the sample was not executed or failed. Other keys are ignored.
        failed: (R, S, S) bool, True where a sample was flagged failed, or None (none failed).
            Failed samples must be NaN.

    Returns:
        A dict with ``mean`` and ``std`` (measure -> (S, S) float64; mean NaN where count is 0,
        std with ddof=1 and NaN where count < 2), ``count`` ((S, S) int32, finite samples),
        ``reward`` (rx/ry/ryaw -> (S, S) float64, mean / scale, NaN where mean is NaN),
        ``scale`` (reward -> float, max |mean| in mm or degrees, 1.0 if that is 0) and
        ``reward_unit`` (reward -> "mm" / "deg").

    Raises:
        ValueError: missing measures, wrong shapes, infinite values, measures whose NaN
            patterns differ, or failed samples holding numbers.
    """
    arrays = {}
    for name in MEAN_MEASURES:
        if name not in samples:
            raise ValueError(f"samples lacks {name!r} (need {', '.join(MEAN_MEASURES)})")
        arr = np.ascontiguousarray(samples[name], dtype=np.float64)
        if arr.ndim != 3 or arr.shape[1] != arr.shape[2] or arr.shape[0] < 1:
            raise ValueError(f"samples[{name!r}] must be (R, S, S) with R >= 1, got {arr.shape}")
        if np.isinf(arr).any():
            raise ValueError(f"samples[{name!r}] holds infinite values; use NaN and flag failed")
        arrays[name] = arr
    shape = arrays["dx"].shape
    for name, arr in arrays.items():
        if arr.shape != shape:
            raise ValueError(f"samples[{name!r}] has shape {arr.shape}, samples['dx'] {shape}")
    valid = np.isfinite(arrays["dx"])
    for name in MEAN_MEASURES[1:]:
        if not np.array_equal(np.isfinite(arrays[name]), valid):
            raise ValueError(f"samples[{name!r}] is NaN at other places than samples['dx']")
    if failed is not None:
        failed = np.asarray(failed)
        if failed.shape != shape:
            raise ValueError(f"failed has shape {failed.shape}, samples {shape}")
        if (failed.astype(bool) & valid).any():
            raise ValueError("failed samples must be NaN in every measure")

    n_repeats = shape[0]
    count = np.zeros(shape[1:], dtype=np.int32)
    for r in range(n_repeats):
        count += valid[r]
    has_mean = count > 0
    has_std = count > 1

    mean: dict[str, np.ndarray] = {}
    std: dict[str, np.ndarray] = {}
    for name, arr in arrays.items():
        total = np.zeros(shape[1:], dtype=np.float64)
        for r in range(n_repeats):
            total += np.where(valid[r], arr[r], 0.0)
        m = np.full(shape[1:], np.nan)
        np.divide(total, count, out=m, where=has_mean)
        sq = np.zeros(shape[1:], dtype=np.float64)
        for r in range(n_repeats):
            dev = np.where(valid[r], arr[r] - np.where(has_mean, m, 0.0), 0.0)
            sq += dev * dev
        var = np.full(shape[1:], np.nan)
        np.divide(sq, count - 1, out=var, where=has_std)
        mean[name] = m
        std[name] = np.sqrt(var, out=var, where=has_std)

    reward: dict[str, np.ndarray] = {}
    scale: dict[str, float] = {}
    reward_unit: dict[str, str] = {}
    for rname, measure in REWARDS.items():
        m = mean[measure]
        peak = float(np.max(np.abs(m[has_mean]))) if has_mean.any() else 0.0
        s = peak if peak > 0.0 else 1.0
        reward[rname] = m / s  # NaN stays NaN
        scale[rname] = s
        reward_unit[rname] = UNITS[measure]
    return {
        "mean": mean,
        "std": std,
        "count": count,
        "reward": reward,
        "scale": scale,
        "reward_unit": reward_unit,
    }


# --------------------------------------------------------------------------- write


def _versions() -> dict[str, str]:
    """Versions of the packages that shaped the file (pybullet is never imported here)."""
    from qlab import __version__

    try:
        pybullet_version = importlib.metadata.version("pybullet")
    except importlib.metadata.PackageNotFoundError:
        pybullet_version = "not installed"
    return {
        "qlab_version": __version__,
        "pybullet_version": pybullet_version,
        "numpy_version": np.__version__,
        "h5py_version": h5py.__version__,
        "hdf5_version": h5py.version.hdf5_version,
    }


def _utc_now() -> str:
    return datetime.now(UTC).strftime("%Y-%m-%dT%H:%M:%SZ")


def _create(group: h5py.Group, name: str, data: np.ndarray, chunks: tuple[int, ...]) -> None:
    """Create one checksummed, compressed dataset (no timestamps: byte-reproducible) with its units and meaning."""
    h5io.create_dataset(group, name, data, chunks)
    path = f"{group.name.rstrip('/')}/{name}".lstrip("/")
    units, description = DATASET_DOCS.get(path, DATASET_DOCS.get(path.split("/")[0] + "/*", ("", "")))
    group[name].attrs["units"] = units
    group[name].attrs["description"] = description


_FRAME = "in the robot's heading frame at the start of the transition"
# dataset path -> (units, one-line description); h5dump -H alone explains the file
DATASET_DOCS = {
    "postures": ("deg", "joint angles of each posture id, one column per joint (attr joints names them)"),
    "samples/dx": ("mm", f"forward travel of every repeat [repeat, from, to], {_FRAME}; NaN: not executed or failed"),
    "samples/dy": ("mm", f"leftward travel of every repeat [repeat, from, to], {_FRAME}; NaN: not executed or failed"),
    "samples/dyaw": ("deg", "heading change (counter-clockwise) of every repeat [repeat, from, to]; NaN: not executed"),
    "samples/tilt": ("deg", "largest body tilt during the transition, every repeat [repeat, from, to]"),
    "samples/steps": ("simulation steps", "simulation steps the transition used, every repeat [repeat, from, to]"),
    "samples/failed": ("1", "1 where the transition blew up or flipped the robot (its numbers are NaN)"),
    "mean/dx": ("mm", f"mean forward travel of each transition [from, to] over its repeats, {_FRAME}"),
    "mean/dy": ("mm", f"mean leftward travel of each transition [from, to] over its repeats, {_FRAME}"),
    "mean/dyaw": ("deg", "mean heading change (counter-clockwise) of each transition [from, to]"),
    "std/dx": ("mm", "sample standard deviation (ddof 1) of dx over the repeats; NaN where count < 2"),
    "std/dy": ("mm", "sample standard deviation (ddof 1) of dy over the repeats; NaN where count < 2"),
    "std/dyaw": ("deg", "sample standard deviation (ddof 1) of dyaw over the repeats; NaN where count < 2"),
    "count": ("repeats", "repeats of each transition [from, to] that contributed to its mean"),
    "reward/*": ("1", "normalised reward [from, to] in [-1, 1]: mean / max |mean| (attr scale: what 1.0 stands for)"),
    "robot_files/*": ("bytes", "one of the robot's description files as built, byte for byte"),
}


def _check_extra(name: str, extra: ExtraReward | Mapping, n_states: int) -> ExtraReward:
    if not isinstance(extra, ExtraReward):
        try:
            extra = ExtraReward(**dict(extra))
        except TypeError as exc:
            raise ValueError(f"extra reward {name!r}: {exc}") from None
    if name in REWARDS or not _NAME.match(name):
        raise ValueError(f"extra reward name {name!r} must be new (not rx/ry/ryaw) and [A-Za-z0-9_]")
    values = np.asarray(extra.values, dtype=np.float64)
    if values.shape != (n_states, n_states):
        raise ValueError(f"extra reward {name!r} must be ({n_states}, {n_states}), got {values.shape}")
    finite = values[~np.isnan(values)]
    if not np.isfinite(finite).all() or (np.abs(finite) > 1.0).any():
        raise ValueError(f"extra reward {name!r} must lie in [-1, 1] (NaN allowed)")
    scale = float(extra.scale)
    if not math.isfinite(scale) or scale <= 0.0:
        raise ValueError(f"extra reward {name!r}: scale must be a positive number, got {scale}")
    return ExtraReward(values, scale, str(extra.unit), str(extra.source), str(extra.description))


def _attr_value(value):
    """Convert an extra root attr to something HDF5 stores faithfully."""
    if isinstance(value, Mapping | list | tuple):
        return json.dumps(value, sort_keys=True)
    if isinstance(value, bool | int | float | str | np.generic):
        return value
    raise ValueError(f"extra attr of type {type(value).__name__} cannot be stored")


def _check_robot_files(robot_files: Mapping[str, bytes] | None) -> dict[str, bytes]:
    out = {}
    for name, data in (robot_files or {}).items():
        if not isinstance(name, str) or not _FILE_NAME.match(name) or name in (".", ".."):
            raise ValueError(f"robot file name {name!r} must be a plain file name")
        if isinstance(data, str):
            data = data.encode()
        if not isinstance(data, bytes | bytearray) or not data:
            raise ValueError(f"robot file {name!r} must be non-empty bytes")
        out[name] = bytes(data)
    if out and ROBOT_DESCRIPTION not in out:
        raise ValueError(f"robot files must include {ROBOT_DESCRIPTION!r}")
    return out


def write(
    path: str | os.PathLike,
    *,
    robot: str,
    terrain: str,
    postures: np.ndarray,
    samples: Mapping[str, np.ndarray],
    config: dict,
    seed: int,
    urdf_sha256: str,
    complete: bool = True,
    extra_rewards: Mapping[str, ExtraReward | Mapping] | None = None,
    extra_attrs: Mapping | None = None,
    created_utc: str | None = None,
    robot_files: Mapping[str, bytes] | None = None,
    terrain_spec: Mapping | None = None,
) -> Path:
    """Write a reward database atomically and durably and return its path.

    Statistics and rewards are computed here from the samples (:func:`compute_statistics`), so
    a file can never hold means that disagree with its samples. The file is published through
    :func:`qlab.formats.h5io.atomic_write` (temp file in the target's folder, fsync, rename,
    fsync of the folder): a crash leaves either the old file or the new one, never a
    half-written one; on any error an existing ``path`` is left untouched.

    Args:
        path: target file, conventionally ``databases/<robot>-<terrain>.h5``.
        robot: robot name, e.g. "caterpillar".
        terrain: terrain name, e.g. "flat".
        postures: (S, J) joint angles in degrees of each posture id.
        samples: ``dx``, ``dy``, ``dyaw``, ``tilt`` ((R, S, S) float64; mm, mm, deg, deg; NaN
            where not executed or failed), ``steps`` ((R, S, S) int, simulation steps) and
            optionally ``failed`` ((R, S, S) bool; default none failed).
        config: everything needed to rebuild; stored as JSON (must be JSON-serialisable).
        seed: root seed of the build (int in 0..2**63-1).
        urdf_sha256: SHA-256 hex digest of the robot's URDF.
        complete: True once every transition was measured; then ``count >= 1`` must hold
            everywhere.
        extra_rewards: more normalised rewards, name -> :class:`ExtraReward` (or a mapping
            with its fields).
        extra_attrs: more root attrs (str / number / bool; dicts and lists are stored as
            JSON); may not replace the schema's attrs.
        created_utc: ISO 8601 creation time; default now. Fix it to get reproducible bytes.
        robot_files: the robot's description files as built (file name -> bytes; must
            include ``robot.toml``), stored under ``robot_files/`` so the database is
            self-contained (replay rebuilds the robot from them).
        terrain_spec: the terrain's parameters (JSON-able dict), stored as the root attr
            ``terrain_spec``.

    Returns:
        The path written.

    Raises:
        ValueError: inconsistent or invalid inputs (nothing is written).
        QlabError: the file system refused (full, read-only, missing folder); nothing is left
            behind.
    """
    path = Path(path)
    postures = np.ascontiguousarray(postures, dtype=np.float64)
    if postures.ndim != 2 or postures.shape[0] < 1 or not np.isfinite(postures).all():
        raise ValueError(f"postures must be a finite (S, J) array, got shape {postures.shape}")
    n_states = postures.shape[0]
    missing = [k for k in (*MEASURES, "steps") if k not in samples]
    if missing:
        raise ValueError(f"samples lacks {', '.join(missing)}")
    arrays = {k: np.ascontiguousarray(samples[k], dtype=np.float64) for k in MEASURES}
    shape = arrays["dx"].shape
    if len(shape) != 3 or shape[1:] != (n_states, n_states):
        raise ValueError(f"samples must be (R, {n_states}, {n_states}), got {shape}")
    for k, arr in arrays.items():
        if arr.shape != shape:
            raise ValueError(f"samples[{k!r}] has shape {arr.shape}, samples['dx'] {shape}")
    if not np.array_equal(np.isfinite(arrays["tilt"]), np.isfinite(arrays["dx"])):
        raise ValueError("samples['tilt'] is NaN at other places than samples['dx']")
    steps_in = np.asarray(samples["steps"])
    if steps_in.shape != shape or not np.issubdtype(steps_in.dtype, np.integer):
        raise ValueError(f"samples['steps'] must be integer {shape}, got {steps_in.dtype} {steps_in.shape}")
    if (steps_in < 0).any() or (steps_in > np.iinfo(np.int32).max).any():
        raise ValueError("samples['steps'] must lie in [0, 2**31)")
    steps = np.ascontiguousarray(steps_in, dtype=np.int32)
    failed = samples.get("failed")
    failed = np.zeros(shape, dtype=bool) if failed is None else np.asarray(failed)
    if failed.shape != shape or failed.dtype.kind not in "bui":
        raise ValueError(f"samples['failed'] must be bool {shape}, got {failed.dtype} {failed.shape}")
    if not np.isin(failed, (0, 1)).all():
        raise ValueError("samples['failed'] must hold only 0/1 (False/True)")
    failed = failed.astype(bool)
    stats = compute_statistics(arrays, failed)  # validates NaN patterns and failed samples
    if complete and (stats["count"] < 1).any():
        n = int((stats["count"] < 1).sum())
        raise ValueError(f"complete=True but {n} transition(s) have no finite sample")
    if complete and (np.isnan(arrays["dx"]) & ~failed).any():
        raise ValueError("complete=True but some samples are NaN without being flagged failed")
    if not isinstance(urdf_sha256, str) or not _SHA256.match(urdf_sha256):
        raise ValueError("urdf_sha256 must be a 64-digit lowercase hex SHA-256 digest")
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or not 0 <= seed <= MAX_SEED:
        raise ValueError(f"seed must be an integer in 0..2**63-1, got {seed!r}")
    for label, value in (("robot", robot), ("terrain", terrain)):
        if not isinstance(value, str) or not value:
            raise ValueError(f"{label} must be a non-empty string")
    if not isinstance(config, dict):
        raise ValueError("config must be a dict")
    try:
        config_json = json.dumps(config, sort_keys=True, allow_nan=False)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"config is not JSON-serialisable: {exc}") from None
    extras = {name: _check_extra(name, extra, n_states) for name, extra in (extra_rewards or {}).items()}
    more_attrs = {}
    for key, value in (extra_attrs or {}).items():
        if key in _RESERVED_ATTRS:
            raise ValueError(f"extra attr {key!r} would replace a schema attr")
        more_attrs[str(key)] = _attr_value(value)
    files = _check_robot_files(robot_files)
    joint_names = None
    if files and ROBOT_DESCRIPTION in files:
        import tomllib

        try:
            joint_names = list(tomllib.loads(files[ROBOT_DESCRIPTION].decode())["postures"]["order"])
        except (KeyError, TypeError, ValueError, UnicodeDecodeError):
            joint_names = None
    if terrain_spec is not None:
        try:
            more_attrs["terrain_spec"] = json.dumps(dict(terrain_spec), sort_keys=True, allow_nan=False)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"terrain_spec is not JSON-serialisable: {exc}") from None

    attrs = {
        "format": FORMAT,
        "format_version": np.int64(FORMAT_VERSION),
        "robot": robot,
        "terrain": terrain,
        "n_states": np.int64(n_states),
        "n_repeats": np.int64(shape[0]),
        "complete": np.bool_(complete),
        "urdf_sha256": urdf_sha256,
        "config": config_json,
        "seed": np.int64(seed),
        "created_utc": created_utc if created_utc is not None else _utc_now(),
        **_versions(),
    }
    cube_chunks = (1, n_states, n_states)  # one chunk per repeat
    square = (n_states, n_states)

    def compose(f: h5py.File) -> None:
        for key, value in attrs.items():
            f.attrs[key] = value
        for key, value in more_attrs.items():
            f.attrs[key] = value
        _create(f, "postures", postures, postures.shape)
        if joint_names:
            f["postures"].attrs["joints"] = json.dumps(list(joint_names))
        g = f.create_group("samples")
        for k in MEASURES:
            _create(g, k, arrays[k], cube_chunks)
        _create(g, "steps", steps, cube_chunks)
        _create(g, "failed", failed.astype(np.uint8), cube_chunks)
        for group_name in ("mean", "std"):
            g = f.create_group(group_name)
            for k in MEAN_MEASURES:
                _create(g, k, stats[group_name][k], square)
        _create(f, "count", stats["count"], square)
        g = f.create_group("reward")
        for rname, measure in REWARDS.items():
            _create(g, rname, stats["reward"][rname], square)
            d = g[rname]
            d.attrs["scale"] = np.float64(stats["scale"][rname])
            d.attrs["unit"] = stats["reward_unit"][rname]
            d.attrs["source"] = f"mean/{measure}"
            d.attrs["description"] = _REWARD_DESCRIPTIONS[rname]
            d.attrs["units"] = f"1 = {stats['scale'][rname]:.6g} {stats['reward_unit'][rname]}"
        for name, extra in extras.items():
            _create(g, name, extra.values, square)
            d = g[name]
            d.attrs["scale"] = np.float64(extra.scale)
            d.attrs["unit"] = extra.unit
            d.attrs["source"] = extra.source
            d.attrs["description"] = extra.description
            d.attrs["units"] = f"1 = {extra.scale:.6g} {extra.unit}"
        if files:
            g = f.create_group(ROBOT_FILES)
            for name, data in sorted(files.items()):
                _create(g, name, np.frombuffer(data, dtype=np.uint8), (len(data),))

    if not path.parent.is_dir():
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise QlabError(f"cannot write {path}: {h5io.os_error_text(exc)}") from None
    return h5io.atomic_write(path, compose)


def _extra_rewards(db: RewardDatabase) -> dict[str, ExtraReward]:
    """The rewards of ``db`` beyond rx, ry and ryaw, as they are stored (values, scale, unit, source, description)."""
    out = {}
    for name, values in db.reward.items():
        if name in REWARDS:
            continue
        info = db.reward_info.get(name, {})
        out[name] = ExtraReward(
            values, db.scale[name], db.reward_unit[name], info.get("source", ""), info.get("description", "")
        )
    return out


def _rewrite(db: RewardDatabase, out: Path, **kwargs) -> Path:
    """Write ``db``'s samples, config, provenance, robot files and terrain again to ``out`` (``kwargs`` add to them)."""
    terrain_spec = db.attrs.get("terrain_spec")
    return write(
        out,
        robot=db.robot,
        terrain=db.terrain,
        postures=db.postures,
        samples=db.samples,
        config=db.attrs["config"],
        seed=int(db.attrs["seed"]),
        urdf_sha256=str(db.attrs["urdf_sha256"]),
        complete=db.complete,
        robot_files=db.robot_files or None,
        terrain_spec=terrain_spec if isinstance(terrain_spec, dict) else None,
        **kwargs,
    )


def write_derived(
    db: RewardDatabase,
    out: str | os.PathLike,
    rewards: Mapping[str, ExtraReward | Mapping],
    *,
    provenance: Mapping | None = None,
    force: bool = False,
    tool: str = "qlab",
) -> Path:
    """Write a derived database: ``db``'s samples (hence statistics) plus more rewards.

    The one place that copies a database: the schema's attrs are recomputed by :func:`write`,
    the other root attrs, the robot files and the terrain are carried over, and the root attr
    ``derived`` records where the new rewards came from (chained onto an earlier ``derived``).

    Args:
        db: the input database (from :func:`read`, hence verified).
        out: the new file; never ``db``'s own file.
        rewards: name -> :class:`ExtraReward`; names must be new.
        provenance: JSON-able description of how the rewards were made.
        force: replace an existing ``out``.
        tool: what made the rewards (stored in ``derived``).

    Returns:
        The path written.

    Raises:
        QlabError: ``out`` is the input, exists without ``force``, is a folder, a reward name is
            taken, or the new content or the file system is refused.
    """
    out = Path(out)
    if db.path is not None and _same_file(out, Path(db.path)):
        raise QlabError(f"{out} is the input database; write the derived database to a new file")
    if out.is_dir():
        raise QlabError(f"{out} is a folder")
    if out.exists() and not force:
        raise QlabError(f"{out} exists; pass --force to replace it")
    rewards = {n: r if isinstance(r, ExtraReward) else ExtraReward(**dict(r)) for n, r in rewards.items()}
    for name in rewards:
        if name in db.reward:
            raise QlabError(f"the database already has a reward {name!r}; choose another name")
    kept = _extra_rewards(db)
    attrs = {k: v for k, v in db.attrs.items() if k not in _RESERVED_ATTRS}
    previous = attrs.pop("derived", None)
    derived = {
        "from_database": Path(db.path).name if db.path is not None else "",
        "from_created_utc": db.attrs.get("created_utc", ""),
        "tool": tool,
        "rewards": {
            name: {"source": str(r.source), "scale": float(r.scale), "unit": str(r.unit)} for name, r in rewards.items()
        },
        **dict(provenance or {}),
    }
    if previous is not None:
        derived["previous"] = previous
    attrs["derived"] = derived
    try:
        return _rewrite(db, out, extra_rewards={**kept, **rewards}, extra_attrs=attrs)
    except (ValueError, TypeError) as exc:
        raise QlabError(f"cannot write {out}: {h5io.one_line(exc)}") from None


def _same_file(a: Path, b: Path) -> bool:
    try:
        if a.exists() and b.exists():
            return os.path.samefile(a, b)
    except OSError:
        pass
    return a.resolve() == b.resolve()


# --------------------------------------------------------------------------- read


def _one_line(exc: BaseException) -> str:
    return h5io.one_line(exc)


_plain = h5io.plain


def as_database(db_or_path: RewardDatabase | str | os.PathLike) -> RewardDatabase:
    """``db_or_path`` itself if it is a loaded database, else the verified :func:`read` of it."""
    return db_or_path if isinstance(db_or_path, RewardDatabase) else read(db_or_path)


def read(path: str | os.PathLike, *, verify: bool = True) -> RewardDatabase:
    """Read a reward database, refusing anything :func:`verify` would reject.

    Every dataset is read in full (fletcher32 checksums), the format version and the
    attributes fingerprint are checked, and (``verify=True``, the default) the statistics are
    recomputed from the samples, so no reader ever works on a file that does not verify. This
    costs about as much as reading the file (tens of ms for the shipped databases).

    Args:
        path: a file written by :func:`write`.
        verify: also check that the numbers add up (what :func:`verify` reports). Only
            :func:`verify` itself turns this off, to list every problem.

    Returns:
        The database; ``attrs["config"]`` (and ``attrs["terrain_spec"]`` when stored) parsed.

    Raises:
        QlabError: with a one-line message naming the path, for a missing path, a non-file, a
            non-HDF5 or truncated file, another format or an unsupported ``format_version``,
            changed attributes, missing attrs or datasets, wrong shapes or dtypes, checksum
            failures, and (``verify``) numbers that do not add up.
    """
    path = Path(path)
    f, version = h5io.open_checked(path, FORMAT, SUPPORTED_FORMAT_VERSIONS, LABEL)
    try:
        with f:
            if version < 2 and (ROBOT_FILES in f or "terrain_spec" in f.attrs):
                raise QlabError(
                    f"{path}: labelled format version {version} but holds version-2 contents (stored robot files "
                    "or terrain); refused: a file is read by the rules of what it holds"
                )
            if version < 3 and "second_order" in f.attrs:
                raise QlabError(
                    f"{path}: labelled format version {version} but holds version-3 contents (history-aware rewards); "
                    "refused: a file is read by the rules of what it holds"
                )
            if version >= 2 or h5io.DIGEST_ATTR in f.attrs:  # a v2 file relabelled v1 keeps its digest
                h5io.check_digest(f, path, LABEL)
            db = _read_open(f, path)
            if version >= 3:
                _check_records(db, path)
    except QlabError:
        raise
    except (OSError, KeyError, ValueError, TypeError, RuntimeError) as exc:
        # Damaged metadata surfaces from h5py as assorted exceptions; none is the user's bug.
        raise QlabError(f"{path}: damaged reward database: {_one_line(exc)}") from None
    contradictions = self_consistency(db)
    if contradictions:
        more = f" (and {len(contradictions) - 1} more; see qlab verify)" if len(contradictions) > 1 else ""
        raise QlabError(f"{path}: contradicts itself: {contradictions[0]}{more}")
    if verify:
        problems = _check_consistency(db, [])
        if problems:
            more = f" (and {len(problems) - 1} more; see qlab verify)" if len(problems) > 1 else ""
            raise QlabError(f"{path}: not sound: {problems[0]}{more}")
    return db


def _check_records(db: RewardDatabase, path: Path) -> None:
    """Version 3: the history check and the history-aware rewards are part of the schema, read on open."""
    for name, prop in (("history_check", "history"), ("second_order", "second_order")):
        try:
            rec = getattr(db, prop)
        except QlabError as exc:
            raise QlabError(f"{path}: root attr {name!r}: {_strip_path(str(exc), path)}") from None
        if name == "second_order" and rec is not None and rec.triples.size and int(rec.triples.max()) >= db.n_states:
            raise QlabError(f"{path}: root attr 'second_order' names a posture beyond the {db.n_states} postures")


def _read_open(f: h5py.File, path: Path) -> RewardDatabase:
    raw_attrs = dict(f.attrs)
    missing = [a for a in REQUIRED_ATTRS if a not in raw_attrs]
    if missing:
        raise QlabError(f"{path}: missing root attr(s) {', '.join(missing)}")
    attrs = {k: _plain(v) for k, v in raw_attrs.items()}
    for key in ("n_states", "n_repeats", "seed"):
        if isinstance(attrs[key], bool) or not isinstance(attrs[key], int) or attrs[key] < 0:
            raise QlabError(f"{path}: root attr {key!r} must be a non-negative integer")
    if not isinstance(attrs["complete"], bool):
        raise QlabError(f"{path}: root attr 'complete' must be a bool")
    for key in ("config", "terrain_spec", "numerics_check", "history_check", "second_order"):
        if key not in attrs:
            continue
        try:
            attrs[key] = json.loads(attrs[key])
        except (TypeError, ValueError) as exc:
            raise QlabError(f"{path}: root attr {key!r} is not valid JSON: {_one_line(exc)}") from None
        if not isinstance(attrs[key], dict):
            raise QlabError(f"{path}: root attr {key!r} must be a JSON object")
    n, r = attrs["n_states"], attrs["n_repeats"]
    if n < 1 or r < 1:
        raise QlabError(f"{path}: n_states and n_repeats must be >= 1, got {n} and {r}")

    f64 = (np.dtype(np.float64),)
    postures = f.get("postures")
    if not isinstance(postures, h5py.Dataset) or postures.ndim != 2:
        raise QlabError(f"{path}: missing or malformed dataset 'postures' (need (S, J) float64)")
    postures = _dataset(f, path, "postures", (n, postures.shape[1]), f64)
    cube, square = (r, n, n), (n, n)
    samples = {k: _dataset(f, path, f"samples/{k}", cube, f64) for k in MEASURES}
    samples["steps"] = _dataset(f, path, "samples/steps", cube, (np.dtype(np.int32),))
    failed_types = (np.dtype(np.uint8), np.dtype(bool))
    samples["failed"] = _dataset(f, path, "samples/failed", cube, failed_types).astype(bool)
    mean = {k: _dataset(f, path, f"mean/{k}", square, f64) for k in MEAN_MEASURES}
    std = {k: _dataset(f, path, f"std/{k}", square, f64) for k in MEAN_MEASURES}
    count = _dataset(f, path, "count", square, (np.dtype(np.int32),))

    group = f.get("reward")
    if not isinstance(group, h5py.Group):
        raise QlabError(f"{path}: missing group 'reward'")
    names = list(REWARDS) + sorted(k for k in group if k not in REWARDS)
    reward, scale, unit, info = {}, {}, {}, {}
    for name in names:
        reward[name] = _dataset(f, path, f"reward/{name}", square, f64)
        d_attrs = group[name].attrs
        for key in ("scale", "unit", "source"):
            if key not in d_attrs:
                raise QlabError(f"{path}: dataset 'reward/{name}' lacks attr {key!r}")
        s = _plain(d_attrs["scale"])
        if isinstance(s, bool) or not isinstance(s, int | float) or not s > 0 or s == math.inf:
            raise QlabError(f"{path}: reward/{name} scale must be a positive number, got {s!r}")
        scale[name] = float(s)
        unit[name] = str(_plain(d_attrs["unit"]))
        info[name] = {
            "source": str(_plain(d_attrs["source"])),
            "description": str(_plain(d_attrs.get("description", ""))),
        }
    robot_files = {}
    files = f.get(ROBOT_FILES)
    if files is not None:
        if not isinstance(files, h5py.Group):
            raise QlabError(f"{path}: '{ROBOT_FILES}' is not a group")
        for name in sorted(files):
            data = _dataset(f, path, f"{ROBOT_FILES}/{name}", None, (np.dtype(np.uint8),))
            robot_files[name] = data.tobytes()
        if ROBOT_DESCRIPTION not in robot_files:
            raise QlabError(f"{path}: '{ROBOT_FILES}' lacks {ROBOT_DESCRIPTION}")
    return RewardDatabase(
        robot=str(attrs["robot"]),
        terrain=str(attrs["terrain"]),
        postures=postures,
        samples=samples,
        mean=mean,
        std=std,
        count=count,
        reward=reward,
        scale=scale,
        reward_unit=unit,
        attrs=attrs,
        path=path,
        reward_info=info,
        robot_files=robot_files,
    )


def _stored_sha256(files: dict[str, bytes], toml: dict) -> str | None:
    """``urdf_sha256`` recomputed from the stored files, as :attr:`qlab.robots.RobotSpec.urdf_sha256` hashes them."""
    urdf = files.get(Path(str(toml.get("urdf", ""))).name)
    if urdf is None:
        return None
    h = hashlib.sha256(urdf)
    h.update(files[ROBOT_DESCRIPTION])
    if "calibration" in toml:
        cal = files.get(Path(str(toml["calibration"])).name)
        if cal is not None:
            h.update(cal)
    return h.hexdigest()


def _posture_table(toml: dict) -> np.ndarray | None:
    """The (S, J) posture table a stored robot.toml defines (mixed radix over ``order``), or None."""
    post = toml.get("postures")
    if not isinstance(post, dict) or not isinstance(post.get("order"), list):
        return None
    order = post["order"]
    grids = post.get("grids_deg")
    if isinstance(grids, dict):
        grid_list = [grids.get(j) for j in order]
    else:
        grid_list = [post.get("grid_deg")] * len(order)
    if not all(isinstance(g, list) and g for g in grid_list):
        return None
    return np.array(list(itertools.product(*grid_list)), dtype=np.float64).reshape(-1, len(order))


def self_consistency(db: RewardDatabase) -> list[str]:
    """Where the root attributes contradict what the file stores: its robot files, config and terrain.

    The attribute fingerprint only detects accidents: a file can be relabelled and its fingerprint
    recomputed. A self-describing database must also agree with itself, so every read checks
    that the robot name, posture count and posture table match the stored robot description, that
    ``urdf_sha256`` is the hash of the stored files, and that the seed, terrain and world
    parameters of the config agree with the root attributes and the stored terrain.
    """
    out: list[str] = []
    a = db.attrs
    config = a.get("config") if isinstance(a.get("config"), dict) else {}
    if db.robot_files:
        try:
            toml = tomllib.loads(db.robot_files[ROBOT_DESCRIPTION].decode())
        except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
            return [f"the stored {ROBOT_DESCRIPTION} does not parse ({_one_line(exc)})"]
        if toml.get("name") != db.robot:
            out.append(
                f"root attr robot is {db.robot!r} but the stored {ROBOT_DESCRIPTION} describes {toml.get('name')!r}"
            )
        sha = _stored_sha256(db.robot_files, toml)
        if sha is None:
            out.append(f"the stored {ROBOT_DESCRIPTION} names a URDF that is not stored")
        elif sha != str(a.get("urdf_sha256")):
            out.append("urdf_sha256 is not the hash of the stored robot files")
        table = _posture_table(toml)
        if table is not None and table.shape[0] != db.n_states:
            out.append(f"n_states is {db.n_states} but the stored robot has {table.shape[0]} postures")
        elif table is not None and (table.shape != db.postures.shape or not np.array_equal(table, db.postures)):
            out.append("the postures dataset is not the stored robot's posture table")
    if "seed" in config and config["seed"] != a.get("seed"):
        out.append(f"root attr seed {a.get('seed')!r} differs from the config's {config['seed']!r}")
    if "terrain" in config and config["terrain"] != db.terrain:
        out.append(f"root attr terrain {db.terrain!r} differs from the config's {config['terrain']!r}")
    spec = a.get("terrain_spec")
    if isinstance(spec, dict) and spec.get("name") != db.terrain:
        out.append(f"root attr terrain {db.terrain!r} differs from the stored terrain {spec.get('name')!r}")
    world = config.get("world")
    if isinstance(world, dict):
        g, dt = world.get("gravity"), world.get("time_step")
        if g is not None and not (isinstance(g, int | float) and math.isfinite(g) and 0 < g <= 100):
            out.append(f"the config's gravity {g!r} is not a positive number of m/s^2")
        if dt is not None and not (isinstance(dt, int | float) and math.isfinite(dt) and 0 < dt <= 0.1):
            out.append(f"the config's time step {dt!r} is not in (0, 0.1] s")
    return out


def _dataset(f: h5py.File, path: Path, name: str, shape: tuple[int, ...] | None, dtypes: tuple) -> np.ndarray:
    """Read one dataset in full, checking shape, dtype and the fletcher32 checksum."""
    return h5io.read_dataset(f, path, name, shape=shape, dtypes=dtypes)


# --------------------------------------------------------------------------- verify


def _scan_checksums(path: Path) -> tuple[list[str], int, int]:
    """Read every dataset in the file; return (problems, datasets read, format version)."""
    problems: list[str] = []
    names: list[str] = []
    f, version = h5io.open_checked(path, FORMAT, SUPPORTED_FORMAT_VERSIONS, LABEL)
    try:
        with f:
            f.visititems(lambda name, obj: names.append(name) if isinstance(obj, h5py.Dataset) else None)
            for name in names:
                dset = f[name]
                if not dset.fletcher32:
                    problems.append(f"dataset '{name}' carries no checksum (not written by qlab)")
                    continue
                try:
                    dset[()]
                except OSError as exc:
                    problems.append(f"dataset '{name}' is corrupt (checksum or decompression failed): {_one_line(exc)}")
    except (OSError, KeyError, ValueError, TypeError, RuntimeError) as exc:
        problems.append(f"damaged HDF5 structure: {_one_line(exc)}")
    return problems, len(names), version


def _same(a: np.ndarray, b: np.ndarray) -> tuple[bool, bool]:
    """(exactly equal incl. NaN positions, equal within STAT_TOLERANCE incl. NaN positions)."""
    nan_a, nan_b = np.isnan(a), np.isnan(b)
    if not np.array_equal(nan_a, nan_b):
        return False, False
    fa, fb = a[~nan_a], b[~nan_b]
    if np.array_equal(fa, fb):
        return True, True
    tol = STAT_TOLERANCE * np.maximum(1.0, np.abs(fb))
    return False, bool((np.abs(fa - fb) <= tol).all())


def verify(path: str | os.PathLike) -> VerifyReport:
    """Check a reward database in full: checksums, schema, attributes, and that its numbers add up.

    Checks the format and version, that every dataset reads (fletcher32), that the attributes
    fingerprint matches (format version 2; version 1 files carry none, which the report says),
    the schema of :func:`read`, that samples are NaN only where failed or not executed (and in a
    ``complete`` database only where failed), that ``count`` equals the finite samples, that
    ``mean`` / ``std`` recomputed from the samples equal the stored ones (exactly, or within
    1e-12 relative), that rewards equal mean / scale with the scale equal to max |mean|, and
    that every |reward| <= 1.

    Args:
        path: the database file.

    Returns:
        A report; an unreadable or damaged file is a problem entry, not an exception.

    Raises:
        QlabError: ``path`` does not exist or is not a file.
    """
    path = Path(path)
    h5io.check_file(path, LABEL)
    checks: list[str] = []
    try:
        problems, n_datasets, version = _scan_checksums(path)
    except QlabError as exc:
        return VerifyReport(False, [_strip_path(str(exc), path)], checks, path)
    if problems:
        return VerifyReport(False, problems, checks, path)
    checks.append(f"all {n_datasets} datasets read with valid fletcher32 checksums")
    try:
        db = read(path, verify=False)
    except QlabError as exc:
        return VerifyReport(False, [_strip_path(str(exc), path)], checks, path)
    if version >= 2:
        checks.append(f"attributes and layout match their fingerprint ({h5io.DIGEST_ATTR})")
    else:
        checks.append(f"format version {version}: attributes carry no fingerprint (rebuild to protect them)")
    checks.append(
        f"schema: format {FORMAT} v{db.attrs['format_version']}, required attrs and datasets, "
        f"shapes match n_states={db.n_states} and n_repeats={db.n_repeats}, dtypes"
    )
    if db.robot_files:
        checks.append(f"robot files stored: {', '.join(sorted(db.robot_files))}")
    checks.append(
        "root attributes agree with the stored robot description, config and terrain (robot name, urdf_sha256, "
        "posture count and table, seed, terrain, world parameters)"
    )
    problems = _check_consistency(db, checks)
    return VerifyReport(not problems, problems, checks, path)


def _strip_path(message: str, path: Path) -> str:
    prefix = f"{path}: "
    return message[len(prefix) :] if message.startswith(prefix) else message


def _check_consistency(db: RewardDatabase, checks: list[str]) -> list[str]:
    problems: list[str] = []
    failed = db.samples["failed"]
    complete = db.complete

    if not np.isfinite(db.postures).all():
        problems.append("postures hold non-finite angles")
    checks.append("postures are finite")

    valid = np.isfinite(db.samples["dx"])
    for k in MEASURES:
        arr = db.samples[k]
        if np.isinf(arr).any():
            problems.append(f"samples/{k} holds infinite values")
        if not np.array_equal(np.isfinite(arr), valid):
            problems.append(f"samples/{k} is NaN at other places than samples/dx")
    if (failed & valid).any():
        n = int((failed & valid).sum())
        problems.append(f"{n} failed sample(s) hold numbers (failed samples must be NaN)")
    if complete and (~valid & ~failed).any():
        n = int((~valid & ~failed).sum())
        problems.append(f"complete database has {n} NaN sample(s) not flagged failed")
    if (db.samples["steps"] < 0).any():
        problems.append("samples/steps holds negative step counts")
    checks.append(
        "samples: same NaN pattern in every measure, failed samples are NaN"
        + (", NaN only where failed (complete)" if complete else "")
        + ", steps >= 0"
    )

    count = valid.sum(axis=0, dtype=np.int32)
    if not np.array_equal(count, db.count):
        n = int((count != db.count).sum())
        problems.append(f"count differs from the number of finite samples at {n} transition(s)")
    checks.append("count equals the number of finite samples")
    if complete:
        if (db.count < 1).any():
            problems.append(f"complete database has {int((db.count < 1).sum())} unmeasured transition(s)")
        for k in MEAN_MEASURES:
            if not np.isfinite(db.mean[k]).all():
                problems.append(f"complete database has non-finite mean/{k}")
        checks.append("complete: count >= 1 everywhere and finite means")

    if problems:  # statistics cannot be recomputed meaningfully from inconsistent samples
        return problems
    stats = compute_statistics(db.samples, failed)
    exact = True
    for group in ("mean", "std"):
        for k in MEAN_MEASURES:
            same, close = _same(getattr(db, group)[k], stats[group][k])
            exact &= same
            if not close:
                problems.append(f"{group}/{k} differs from the value recomputed from the samples")
    word = "exactly" if exact and not problems else f"within {STAT_TOLERANCE:g}"
    checks.append(f"mean and std recomputed from samples match the stored ones ({word})")

    for rname, measure in REWARDS.items():
        if rname not in db.reward:
            continue
        s_expected = stats["scale"][rname]
        s_stored = db.scale[rname]
        if abs(s_stored - s_expected) > STAT_TOLERANCE * max(1.0, s_expected):
            problems.append(f"reward/{rname} scale {s_stored!r} is not max |mean/{measure}| = {s_expected!r}")
        _, close = _same(db.reward[rname], db.mean[measure] / s_stored)
        if not close:
            problems.append(f"reward/{rname} differs from mean/{measure} / scale")
        if db.reward_unit[rname] != UNITS[measure]:
            problems.append(f"reward/{rname} unit {db.reward_unit[rname]!r}, expected {UNITS[measure]!r}")
    checks.append("rx/ry/ryaw equal mean / scale with scale = max |mean|")

    for name, values in db.reward.items():
        finite = values[~np.isnan(values)]
        if not np.isfinite(finite).all() or (np.abs(finite) > 1.0).any():
            problems.append(f"reward/{name} leaves [-1, 1]")
        if complete and np.isnan(values).any():
            problems.append(f"complete database has NaN in reward/{name}")
    checks.append(f"|reward| <= 1 for {', '.join(db.reward)}")
    return problems


# --------------------------------------------------------------------------- summary


def _num(x) -> float | None:
    """Plain float, None for NaN (strict JSON has no NaN)."""
    x = float(x)
    return x if math.isfinite(x) else None


def _range(arr: np.ndarray) -> dict:
    finite = arr[np.isfinite(arr)]
    if finite.size == 0:
        return {"min": None, "max": None}
    return {"min": _num(finite.min()), "max": _num(finite.max())}


def _config_summary(config: Mapping, prefix: str = "") -> dict:
    """Flatten a config to dotted keys; long lists are summarised by their length."""
    out: dict = {}
    for key in sorted(config):
        value = config[key]
        name = f"{prefix}{key}"
        if isinstance(value, Mapping):
            out.update(_config_summary(value, f"{name}."))
        elif isinstance(value, list | tuple):
            scalar = all(isinstance(v, str | int | float | bool) or v is None for v in value)
            out[name] = list(value) if scalar and len(value) <= 8 else f"[{len(value)} items]"
        else:
            out[name] = value
    return out


def summary(db: RewardDatabase) -> dict:
    """A JSON-serialisable overview of a database (what ``qlab show`` prints).

    Args:
        db: a database from :func:`read`.

    Returns:
        Plain dict: robot, terrain, sizes, completeness, ranges of means (physical units) and
        rewards, the largest per-transition std of each measure and where it occurs, failures
        and provenance. Undefined numbers (e.g. the range of an all-NaN array) are None.
    """
    n = db.n_states
    measured = int((db.count >= 1).sum())
    failed = db.samples["failed"]
    largest = {}
    for k in MEAN_MEASURES:
        s = db.std[k]
        if np.isfinite(s).any():
            i, j = np.unravel_index(int(np.nanargmax(s)), s.shape)
            largest[k] = {"value": _num(s[i, j]), "unit": UNITS[k], "from": int(i), "to": int(j)}
        else:
            largest[k] = {"value": None, "unit": UNITS[k], "from": None, "to": None}
    attrs = db.attrs
    return {
        "path": str(db.path) if db.path is not None else None,
        "robot": db.robot,
        "terrain": db.terrain,
        "n_states": n,
        "n_repeats": db.n_repeats,
        "n_joints": int(db.postures.shape[1]),
        "completeness": {
            "complete": db.complete,
            "transitions": n * n,
            "measured": measured,
            "fraction": measured / (n * n),
            "min_count": int(db.count.min()),
            "max_count": int(db.count.max()),
        },
        "mean": {k: {**_range(db.mean[k]), "unit": UNITS[k]} for k in MEAN_MEASURES},
        "reward": {
            name: {
                **_range(values),
                "scale": db.scale[name],
                "unit": db.reward_unit[name],
                "source": db.reward_info.get(name, {}).get("source", ""),
            }
            for name, values in db.reward.items()
        },
        "largest_std": largest,
        "failures": {
            "samples": int(failed.sum()),
            "transitions": int(failed.any(axis=0).sum()),
        },
        "provenance": {
            "format_version": attrs.get("format_version"),
            "seed": attrs.get("seed"),
            "urdf_sha256": attrs.get("urdf_sha256"),
            "created_utc": attrs.get("created_utc"),
            "versions": {k.removesuffix("_version"): attrs[k] for k in (*VERSION_ATTRS, "hdf5_version") if k in attrs},
            "config": _config_summary(attrs.get("config", {})),
        },
        "numerics": attrs.get("numerics_check"),  # the stored numerics check, None if not checked
        "history": attrs.get("history_check"),  # the stored history check, None if not checked
        "second_order": attrs.get("second_order"),  # measured history-aware rewards, None if none
    }


def upgrade(path: str | os.PathLike) -> Path:
    """Re-publish a database with this qlab's writer: the same samples, config and provenance.

    For format upgrades that add metadata (units and descriptions on every dataset): the file is
    read and verified, then written again atomically through :func:`write` with every root
    attribute carried over (the fingerprint is recomputed). Its measurements do not change.
    """
    return _republish(Path(path))


def _republish(path: Path, **more_attrs) -> Path:
    """Write the database at ``path`` again in place (atomically), every root attr kept, ``more_attrs`` set."""
    db = read(path)
    extra = {k: v for k, v in db.attrs.items() if k not in _RESERVED_ATTRS} | more_attrs
    return _rewrite(
        db,
        path,
        extra_rewards=_extra_rewards(db) or None,
        extra_attrs=extra,
        created_utc=str(db.attrs["created_utc"]),
    )


def store_numerics_check(path: str | os.PathLike, check) -> Path:
    """Re-publish the database at ``path`` with its numerics check as the root attr ``numerics_check``.

    ``check`` is a :class:`qlab.formats.numerics.NumericsCheck` (or its dict). The samples,
    config and provenance are carried over (the creation time too) and the file is replaced
    atomically, so a crash leaves the database as it was.
    """
    from qlab.formats.numerics import ATTR, NumericsCheck

    return _store_record(path, ATTR, NumericsCheck, check)


def _store_record(path, attr: str, cls, record) -> Path:
    """Re-publish the database with ``record`` (a ``cls`` or its dict) as the root attr ``attr``."""
    d = record.to_dict() if isinstance(record, cls) else dict(record)
    cls.from_dict(d)  # refuse what could not be read back
    return _republish(Path(path), **{attr: d})


def store_history_check(path: str | os.PathLike, check) -> Path:
    """Re-publish the database at ``path`` with its history check as the root attr ``history_check``.

    ``check`` is a :class:`qlab.formats.history.HistoryCheck` (or its dict); everything else is
    carried over and the file is replaced atomically, like :func:`store_numerics_check`.
    """
    from qlab.formats.history import ATTR, HistoryCheck

    return _store_record(path, ATTR, HistoryCheck, check)


def store_second_order(path: str | os.PathLike, record) -> Path:
    """Re-publish the database at ``path`` with its history-aware rewards as the root attr ``second_order``.

    ``record`` is a :class:`qlab.formats.second_order.SecondOrder` (or its dict); everything else
    is carried over and the file is replaced atomically, like :func:`store_numerics_check`.
    """
    from qlab.formats.second_order import ATTR, SecondOrder

    return _store_record(path, ATTR, SecondOrder, record)


def noise_warning(db: RewardDatabase, reward: str) -> str | None:
    """A one-line warning when a reward's whole range is below what a rig resolves, else None.

    The scale (what 1.0 of the reward stands for) is the largest mean of the measure; when even
    that is below :data:`RESOLUTION` (about what a camera tracking an LED on the robot tells
    apart), the reward is measurement noise and its "optimum" says nothing about the robot (the
    caterpillar's ``ry``: 0.11 mm).
    """
    measure = REWARDS.get(reward)
    if measure is None:
        return None
    scale = float(db.scale[reward])
    unit = UNITS[measure]
    floor = RESOLUTION[unit]
    if scale >= floor:
        return None
    return (
        f"warning: reward {reward}: 1.0 stands for {scale:.3g} {unit}, below what a rig resolves ({floor:g} {unit}); "
        "what is learned on it is noise"
    )


# The smallest travel or turn per transition a real rig tells apart (a camera tracking an LED on
# the robot, as in [Hara]): rewards whose whole range is below it carry no information.
RESOLUTION = {"mm": 1.0, "deg": 1.0}
