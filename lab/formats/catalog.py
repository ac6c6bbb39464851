"""Databases by name or by path, found the same way from any directory.

A database argument is a path (anything ending in ``.h5`` or containing a path separator, or an
existing file) or a name such as ``caterpillar-flat``. Names are looked up, in order, in

1. ``--db-dir`` (the ``db_dir`` argument), if given;
2. ``$QLAB_DB_DIR`` (a folder of the user's own databases), if set;
3. the databases that ship with qlab (package data, so a wheel install has them).
"""

from __future__ import annotations

import os
from pathlib import Path

from qlab.errors import QlabError
from qlab.packaged import databases_dir

__all__ = ["shipped_dir", "user_dir", "find_database", "list_databases"]

ENV_VAR = "QLAB_DB_DIR"


def shipped_dir() -> Path:
    """The folder of the shipped databases (inside the installed package, or the source tree)."""
    return databases_dir()


def user_dir() -> Path | None:
    """``$QLAB_DB_DIR`` if set."""
    v = os.environ.get(ENV_VAR, "").strip()
    return Path(v).expanduser() if v else None


def _looks_like_path(arg: str) -> bool:
    return arg.endswith(".h5") or os.sep in arg or (os.altsep is not None and os.altsep in arg)


def find_database(arg: str | os.PathLike, *, db_dir: str | os.PathLike | None = None) -> Path:
    """Resolve a database name or path to an existing file, or a one-line error listing the names."""
    s = os.fspath(arg)
    if not s:
        raise QlabError("empty database name; give a path or a name such as caterpillar-flat (see qlab list)")
    p = Path(s).expanduser()
    if _looks_like_path(s) or p.is_file():
        if not p.is_file():
            raise QlabError(f"{s}: no such file")
        return p
    folders = [Path(db_dir)] if db_dir is not None else []
    if user_dir() is not None:
        folders.append(user_dir())
    folders.append(shipped_dir())
    for folder in folders:
        cand = folder / f"{s}.h5"
        if cand.is_file():
            return cand
    names = sorted({n for _, n in list_databases(db_dir=db_dir)})
    raise QlabError(f"no database named {s!r}; known: {', '.join(names) or 'none'} (qlab list shows them)")


def list_databases(*, db_dir: str | os.PathLike | None = None) -> list[tuple[str, str]]:
    """(where, name) of every database found: "dir", "user" or "shipped", in lookup order."""
    out = []
    for where, folder in (
        ("dir", Path(db_dir) if db_dir is not None else None),
        ("user", user_dir()),
        ("shipped", shipped_dir()),
    ):
        if folder is not None and folder.is_dir():
            out += [(where, p.stem) for p in sorted(folder.glob("*.h5")) if p.is_file()]  # no FIFOs or folders
    return out


def describe(path: str | os.PathLike) -> dict:
    """One line's worth of a database from its root attributes (no full read): robot, terrain, repeats, provenance.

    An unreadable file is described, not raised: ``{"error": "..."}``.
    """
    import h5py

    p = Path(path)
    try:
        with h5py.File(p, "r") as f:
            a = f.attrs

            def get(k, default=None):
                v = a.get(k, default)
                return v.decode() if isinstance(v, bytes) else (v.item() if hasattr(v, "item") else v)

            if get("format") != "qlab-reward-db":
                return {"error": "not a qlab reward database"}
            return {
                "robot": get("robot"),
                "terrain": get("terrain"),
                "n_states": int(get("n_states", 0)),
                "n_repeats": int(get("n_repeats", 0)),
                "complete": bool(get("complete", False)),
                "created_utc": get("created_utc"),
                "qlab_version": get("qlab_version"),
                "format_version": int(get("format_version", 0)),
            }
    except OSError as exc:
        return {"error": f"unreadable ({str(exc).splitlines()[0][:80]})"}
    except (ValueError, TypeError):
        return {"error": "damaged root attributes (qlab verify says which)"}
