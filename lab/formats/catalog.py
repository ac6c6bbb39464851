"""Databases by name or by path, found the same way from any directory.

A database argument is a path (anything ending in ``.h5`` or containing a path separator, or an
existing file) or a name such as ``caterpillar-flat``. Names are looked up, in order, in

1. ``--db-dir`` (the ``db_dir`` argument), if given;
2. ``$QLAB_DB_DIR`` (a folder of the user's own databases), if set;
3. the databases that ship with qlab (package data, so a wheel install has them).
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass
from pathlib import Path

from qlab.errors import QlabError
from qlab.packaged import databases_dir

__all__ = [
    "shipped_dir",
    "user_dir",
    "find_database",
    "list_databases",
    "ShippedDatabase",
    "shipped",
    "presets",
    "report_roles",
]

ENV_VAR = "QLAB_DB_DIR"
CATALOGUE_FILE = "catalogue.toml"


@dataclass(frozen=True)
class ShippedDatabase:
    """One entry of the shipped databases' catalogue (``catalogue.toml`` beside them)."""

    robot: str
    terrain: str
    repeats: int
    presets: tuple[str, ...] = ()
    role: str = ""  # the reproduce report's name for it ("" if the report does not read it)
    refine: int = 0  # the physics refined this many times (qlab build --refine): its numerics need it

    @property
    def name(self) -> str:
        """The database's name (its file is ``<name>.h5``)."""
        return f"{self.robot}-{self.terrain}"

    @property
    def env_name(self) -> str:
        """CamelCase of robot and terrain, as in the Gymnasium id ``qlab/<env_name>-v0``."""
        return "".join(w.capitalize() for w in re.split(r"[-_]", self.name))


_ENTRY_KEYS = {"robot": str, "terrain": str, "repeats": int, "presets": list, "role": str, "refine": int}


def shipped(catalogue: str | os.PathLike | None = None) -> tuple[ShippedDatabase, ...]:
    """The catalogue of the shipped databases, in file order (validated; a problem is one line)."""
    import tomllib

    path = Path(catalogue) if catalogue is not None else shipped_dir() / CATALOGUE_FILE
    try:
        d = tomllib.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise QlabError(f"cannot read the database catalogue {path.name}: {exc}") from None
    entries = d.get("database", [])
    if set(d) - {"database"} or not isinstance(entries, list):
        raise QlabError(f"{path.name}: expected only [[database]] entries")
    out = []
    for k, e in enumerate(entries):
        where = f"{path.name} database[{k}]"
        if not isinstance(e, dict) or set(e) - set(_ENTRY_KEYS) or not {"robot", "terrain", "repeats"} <= set(e):
            raise QlabError(f"{where}: needs robot, terrain and repeats (and optionally presets, role)")
        for key, kind in _ENTRY_KEYS.items():
            if key in e and (not isinstance(e[key], kind) or isinstance(e[key], bool)):
                raise QlabError(f"{where}: {key} must be a {kind.__name__}")
        if e["repeats"] < 1 or not all(isinstance(p, str) for p in e.get("presets", [])) or e.get("refine", 0) < 0:
            raise QlabError(f"{where}: repeats must be >= 1, refine >= 0 and presets a list of names")
        presets_of = tuple(e.get("presets", []))
        out.append(
            ShippedDatabase(
                e["robot"], e["terrain"], e["repeats"], presets_of, e.get("role", ""), int(e.get("refine", 0))
            )
        )
    names = [s.name for s in out]
    roles = [s.role for s in out if s.role]
    if len(set(names)) != len(names) or len(set(roles)) != len(roles):
        raise QlabError(f"{path.name}: a database or a role is listed twice")
    return tuple(out)


def presets(catalogue: str | os.PathLike | None = None) -> dict[str, list[tuple[str, str, int, int]]]:
    """Build preset name -> [(robot, terrain, repeats, refine), ...], from the catalogue."""
    out: dict[str, list[tuple[str, str, int, int]]] = {}
    for e in shipped(catalogue):
        for p in e.presets:
            out.setdefault(p, []).append((e.robot, e.terrain, e.repeats, e.refine))
    return out


def report_roles(catalogue: str | os.PathLike | None = None) -> dict[str, str]:
    """The reproduce report's role -> shipped database name, from the catalogue."""
    return {e.role: e.name for e in shipped(catalogue) if e.role}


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
