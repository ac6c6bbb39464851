"""The one HDF5 file layer under every qlab file format: durable atomic writes and checked reads.

Both formats (reward databases, :mod:`qlab.formats.reward_db`; learning results,
:mod:`qlab.formats.results`) are written and opened through here, so they share one level of
durability and one set of checks:

- **Atomic, durable publish.** A file is composed in memory (h5py on a ``BytesIO``), then its
  bytes go to a temporary ``.<name>.tmp-<pid>.h5`` in the target's folder with plain
  ``os.write``; the temp file is fsynced, renamed onto the target and the folder is fsynced.
  HDF5 itself never writes to the disk, so a full or read-only disk is an ordinary ``OSError``
  (turned into a one-line :class:`QlabError`), never a crash inside the HDF5 library. A crash
  at any moment leaves the old file or the new one, plus at most a temp file that
  :func:`clean_stale_temps` removes (its pattern is the one :func:`temp_path` makes).
- **Checksums.** Every dataset is chunked with a fletcher32 checksum (:func:`create_dataset`),
  and :func:`read_dataset` refuses one without.
- **Attributes fingerprint.** Attributes have no checksum in HDF5, so :func:`write_digest` stores
  ``attrs_sha256``: the SHA-256 of every attribute of every object plus the names, shapes and
  dtypes of all datasets. An edited seed, robot name or reward scale, or a renamed dataset,
  fails :func:`check_digest`.
- **Format and version checks** (:func:`open_checked`) with one-line messages that say what the
  file is not ("x.h5 is not a qlab reward database (no 'format' attribute)"), checked before
  anything else, so a file of another kind never gets a confusing low-level message.
"""

from __future__ import annotations

import errno
import hashlib
import io
import json
import math
import os
from collections.abc import Callable, Iterable
from pathlib import Path

import h5py
import numpy as np
from qlab.errors import QlabError

__all__ = [
    "DIGEST_ATTR",
    "atomic_write",
    "check_digest",
    "clean_stale_temps",
    "create_dataset",
    "digest",
    "fsync_dir",
    "one_line",
    "open_checked",
    "os_error_text",
    "plain",
    "read_dataset",
    "temp_path",
    "write_bytes_atomic",
    "write_digest",
]

DIGEST_ATTR = "attrs_sha256"  # root attr: fingerprint of every attribute and the dataset layout
_TEMP_MARK = ".tmp-"


# --------------------------------------------------------------------------- small helpers


def one_line(exc: BaseException | str) -> str:
    """An exception (or text) as one line: whitespace runs collapsed, never empty."""
    text = exc if isinstance(exc, str) else str(exc)
    return " ".join(text.split()) or (type(exc).__name__ if not isinstance(exc, str) else "")


def os_error_text(exc: OSError) -> str:
    """What an ``OSError`` means for the user, in a few words."""
    known = {
        errno.ENOSPC: "no space left on the device",
        errno.EROFS: "the file system is read-only",
        errno.EACCES: "permission denied",
        errno.EPERM: "operation not permitted",
        errno.EDQUOT: "disk quota exceeded",
        errno.ENOENT: "no such file or folder",
        errno.EISDIR: "it is a folder",
        errno.ENOTDIR: "a parent is not a folder",
    }
    return known.get(exc.errno, one_line(exc.strerror or exc))


def plain(value):
    """HDF5 attr value -> plain Python (str, int, float, bool, list)."""
    if isinstance(value, bytes):
        return value.decode("utf-8", "replace")
    if isinstance(value, np.bool_):
        return bool(value)
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, np.floating):
        return float(value)
    if isinstance(value, np.ndarray):
        return value.tolist()
    return value


def fsync_dir(directory: Path) -> None:
    """Make a rename in ``directory`` durable (best effort where folders cannot be opened)."""
    try:
        fd = os.open(directory, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


# --------------------------------------------------------------------------- temp files


def temp_path(path: Path, suffix: str = ".h5") -> Path:
    """The temporary file a write of ``path`` goes through: ``.<name>.tmp-<pid><suffix>``."""
    return path.with_name(f".{path.name}{_TEMP_MARK}{os.getpid()}{suffix}")


def pid_alive(pid: int) -> bool:
    """Whether process ``pid`` runs (this process counts; one we may not signal counts too).

    A zombie (killed, not yet reaped by its parent) counts as gone: it writes nothing any more.
    """
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    try:
        with open(f"/proc/{pid}/stat", "rb") as fh:
            state = fh.read().rsplit(b")", 1)[-1].split()[0]
        return state not in (b"Z", b"X")
    except (OSError, IndexError):
        return True


def clean_stale_temps(path: Path) -> list[Path]:
    """Remove temp files of ``path`` left by writers that no longer run; return them.

    Matches exactly what :func:`temp_path` makes (``.<name>.tmp-<pid>*``); a temp file whose
    process is alive (a concurrent writer) is left alone.
    """
    path = Path(path)
    removed = []
    for p in path.parent.glob(f".{path.name}{_TEMP_MARK}*"):
        rest = p.name[len(f".{path.name}{_TEMP_MARK}") :]
        digits = "".join(c for c in rest[: len(rest) - len(rest.lstrip("0123456789"))])
        if digits and pid_alive(int(digits)):
            continue
        try:
            p.unlink()
            removed.append(p)
        except FileNotFoundError:
            pass
        except OSError:
            pass  # a read-only folder: nothing we can do, and nothing is lost
    return removed


def write_bytes_atomic(path: str | os.PathLike, data: bytes, *, suffix: str = ".h5") -> Path:
    """Publish ``data`` at ``path``: temp file, fsync, rename, fsync of the folder.

    Raises:
        QlabError: the target is a folder, its folder is missing, or the file system refused
            (full, read-only, no permission); the temp file is removed and an existing
            ``path`` is left as it was.
    """
    path = Path(path)
    if path.is_dir():
        raise QlabError(f"cannot write {path}: it is a folder")
    if not path.parent.is_dir():
        raise QlabError(f"cannot write {path}: folder {path.parent} does not exist")
    clean_stale_temps(path)  # a writer of this target that died left its temp file: it goes now
    tmp = temp_path(path, suffix)
    try:
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
        try:
            view = memoryview(data)
            while view:
                n = os.write(fd, view)
                view = view[n:]
            os.fsync(fd)
        finally:
            os.close(fd)
        os.replace(tmp, path)
    except OSError as exc:
        try:
            tmp.unlink()
        except OSError:
            pass
        raise QlabError(f"cannot write {path}: {os_error_text(exc)}") from None
    except BaseException:
        try:
            tmp.unlink()
        except OSError:
            pass
        raise
    fsync_dir(path.parent)
    return path


def write_json_atomic(path: str | os.PathLike, obj) -> Path:
    """Publish ``obj`` as indented JSON (NaN refused) at ``path``, the way every qlab file is published."""
    import json

    return write_bytes_atomic(path, (json.dumps(obj, indent=1, allow_nan=False) + "\n").encode(), suffix=".json")


def write_npz_atomic(path: str | os.PathLike, arrays: dict) -> Path:
    """Publish a compressed ``.npz`` of ``arrays`` at ``path`` the way every qlab file is published.

    Composed in memory, then :func:`write_bytes_atomic` (temp file, fsync, rename, fsync of the
    folder); a full or read-only disk is a one-line :class:`QlabError`.
    """
    import numpy as np

    buf = io.BytesIO()
    np.savez_compressed(buf, **arrays)
    return write_bytes_atomic(path, buf.getvalue(), suffix=".npz")


def atomic_write(path: str | os.PathLike, compose: Callable[[h5py.File], None]) -> Path:
    """Compose an HDF5 file in memory with ``compose(f)`` and publish it atomically at ``path``.

    ``compose`` adds attributes and datasets; the attributes fingerprint is added last
    (:func:`write_digest`). No object timestamps are recorded by :func:`create_dataset`, so the
    same content gives the same bytes.

    Raises:
        QlabError: the file system refused (see :func:`write_bytes_atomic`).
        ValueError, TypeError: from ``compose``; nothing is written then.
    """
    buf = io.BytesIO()
    with h5py.File(buf, "w", track_order=False) as f:
        compose(f)
        write_digest(f)
    return write_bytes_atomic(path, buf.getvalue())


def create_dataset(group: h5py.Group, name: str, data, chunks=True, *, compress: bool = True) -> h5py.Dataset:
    """Create one checksummed (fletcher32) dataset, gzip-compressed, without timestamps."""
    data = np.asarray(data)
    if data.ndim == 0:
        raise ValueError(f"dataset {name!r}: a scalar cannot carry a checksum; store it as an attribute")
    kw = {"compression": "gzip", "compression_opts": 6, "shuffle": True} if compress else {}
    return group.create_dataset(name, data=data, chunks=chunks, fletcher32=True, track_times=False, **kw)


# --------------------------------------------------------------------------- fingerprint


def _canonical(value):
    value = plain(value)
    if isinstance(value, float) and not math.isfinite(value):
        return repr(value)
    if isinstance(value, list):
        return [_canonical(v) for v in value]
    return value


def digest(f: h5py.File) -> str:
    """SHA-256 of every object's attributes (but the digest itself) and every dataset's layout."""
    items: dict[str, dict] = {}

    def visit(name: str, obj) -> None:
        entry = {"attrs": {k: _canonical(v) for k, v in sorted(obj.attrs.items())}}
        if isinstance(obj, h5py.Dataset):
            entry["shape"] = list(obj.shape)
            entry["dtype"] = obj.dtype.str
        items[name] = entry

    items["/"] = {"attrs": {k: _canonical(v) for k, v in sorted(f.attrs.items()) if k != DIGEST_ATTR}}
    f.visititems(visit)
    blob = json.dumps(items, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(blob.encode()).hexdigest()


def write_digest(f: h5py.File) -> None:
    """Store :func:`digest` as the root attr ``attrs_sha256`` (call after everything else)."""
    f.attrs[DIGEST_ATTR] = digest(f)


def check_digest(f: h5py.File, path: Path, label: str) -> None:
    """Raise unless the stored ``attrs_sha256`` matches the file's attributes and layout."""
    stored = plain(f.attrs.get(DIGEST_ATTR))
    if stored is None:
        raise QlabError(f"{path}: {label} has no '{DIGEST_ATTR}' attribute (its attributes cannot be trusted)")
    if stored != digest(f):
        raise QlabError(
            f"{path}: {label} attributes or layout were changed after writing ('{DIGEST_ATTR}' does not match)"
        )


# --------------------------------------------------------------------------- reading


def check_file(path: Path, label: str) -> None:
    """Raise a one-line error unless ``path`` is an existing regular file."""
    if not path.exists():
        raise QlabError(f"{path}: no such file")
    if not path.is_file():
        raise QlabError(f"{path}: not a file (expected a {label})")


def open_hdf5(path: str | os.PathLike, label: str) -> h5py.File:
    """Open any HDF5 file read-only, or a one-line error in the words every reader uses.

    Raises:
        QlabError: missing, not a file, unreadable, not HDF5, damaged or truncated.
    """
    path = Path(path)
    check_file(path, label)
    try:
        is_hdf5 = h5py.is_hdf5(path)
    except OSError as exc:
        raise QlabError(f"{path}: cannot be read: {os_error_text(exc)}") from None
    if not is_hdf5:
        raise QlabError(f"{path}: not an HDF5 file, so not a {label}")
    try:
        return h5py.File(path, "r")
    except OSError as exc:
        raise QlabError(f"{path}: damaged or truncated HDF5 file: {one_line(exc)}") from None


def open_checked(path: str | os.PathLike, fmt: str, versions: Iterable[int], label: str) -> tuple[h5py.File, int]:
    """Open ``path`` read-only after checking it is an HDF5 file of format ``fmt`` in ``versions``.

    Args:
        path: the file.
        fmt: the expected root ``format`` attr, e.g. "qlab-reward-db".
        versions: the ``format_version`` values this qlab reads.
        label: what the file should be, for messages ("qlab reward database").

    Returns:
        The open file (the caller closes it) and its format version.

    Raises:
        QlabError: one line naming the path: missing, not a file, not HDF5, damaged, another
            format, or an unsupported version (newer: upgrade qlab; older: rebuild).
    """
    path = Path(path)
    f = open_hdf5(path, label)
    try:
        try:
            fmt_attr = plain(f.attrs.get("format"))
            version = plain(f.attrs.get("format_version"))
        except (OSError, RuntimeError, KeyError) as exc:
            raise QlabError(f"{path}: damaged HDF5 file (attributes unreadable): {one_line(exc)}") from None
        if fmt_attr is None:
            raise QlabError(f"{path}: is not a {label} (no 'format' attribute)")
        if fmt_attr != fmt:
            raise QlabError(f"{path}: is not a {label} (format is {fmt_attr!r}, expected {fmt!r})")
        supported = tuple(versions)
        listed = ", ".join(str(v) for v in supported)
        if isinstance(version, bool) or not isinstance(version, int):
            raise QlabError(f"{path}: format_version {version!r} is not an integer")
        if version not in supported:
            hint = "newer than this qlab reads; upgrade qlab" if version > max(supported) else "too old; rebuild it"
            raise QlabError(f"{path}: format_version {version} is {hint} (supported versions: {listed})")
    except BaseException:
        f.close()
        raise
    return f, version


def read_dataset(
    f: h5py.File,
    path: Path,
    name: str,
    *,
    shape: tuple[int, ...] | None = None,
    dtypes: tuple | None = None,
    checksum: bool = True,
) -> np.ndarray:
    """Read one dataset in full, checking shape, dtype and (unless ``checksum`` is False) fletcher32."""
    obj = f.get(name)
    if obj is None:
        raise QlabError(f"{path}: missing dataset '{name}'")
    if not isinstance(obj, h5py.Dataset):
        raise QlabError(f"{path}: '{name}' is not a dataset")
    if shape is not None and obj.shape != shape:
        raise QlabError(f"{path}: dataset '{name}' has shape {obj.shape}, expected {shape}")
    if dtypes is not None and obj.dtype not in dtypes:
        expected = " or ".join(str(np.dtype(d)) for d in dtypes)
        raise QlabError(f"{path}: dataset '{name}' has dtype {obj.dtype}, expected {expected}")
    if checksum and not obj.fletcher32:
        raise QlabError(f"{path}: dataset '{name}' carries no checksum (not written by qlab)")
    try:
        return obj[()]
    except OSError as exc:
        raise QlabError(
            f"{path}: dataset '{name}' is corrupt (checksum or decompression failed): {one_line(exc)}"
        ) from None
