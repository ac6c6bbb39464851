"""Argument types and parent parsers shared by every verb, so one word means one thing everywhere.

Vocabulary (the same in ``qlab`` and ``qlab-analyze``):

- ``DB``: a reward database by name (``caterpillar-flat``, see ``qlab list``) or by path;
- ``--cycle 2,14,20``: a posture cycle (a motion form), executed round and round;
- ``--postures 12,2,14``: a posture sequence, executed once in order;
- ``--steps N``: learning steps (updates) per run; ``--transitions N``: transitions executed
  in PyBullet; ``--runs N``: independent runs; ``--seed S``: the root seed of everything random;
- counts accept ``100000``, ``1e5`` or ``100_000``.

Every type raises :class:`argparse.ArgumentTypeError`, which argparse prints as one line.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

__all__ = [
    "count",
    "seed",
    "database",
    "DatabaseName",
    "add_shared_options",
    "resolve_databases",
    "output_file",
    "input_file",
    "OutputPath",
    "InputPath",
    "check_output",
    "finite_or_null",
    "cycle",
    "sequence",
    "number",
    "add_seed",
    "add_json",
    "seed_parent",
    "json_parent",
]

SEED_MAX = 2**63


def _counted(text: str, what: str, minimum: int, maximum: int) -> int:
    from qlab.checks import parse_count
    from qlab.errors import QlabError

    try:
        return parse_count(text, what, minimum=minimum, maximum=maximum)
    except QlabError as exc:
        raise argparse.ArgumentTypeError(str(exc).removeprefix(f"{what} ")) from None  # argparse names it


def count(what: str, *, minimum: int = 1, maximum: int = 10**9):
    """An integer count in [minimum, maximum]; '1e5' reads as 100000 (:func:`qlab.checks.parse_count`)."""

    def parse(text: str) -> int:
        return _counted(text, what, minimum, maximum)

    parse.__name__ = what.lstrip("-")
    return parse


def seed(text: str) -> int:
    """A root seed in [0, 2**63)."""
    return _counted(text, "--seed", 0, SEED_MAX - 1)


def number(what: str, lo: float = -math.inf, hi: float = math.inf, *, lo_open: bool = False, hi_open: bool = False):
    """A finite float in the stated range (the message leaves ``what`` to argparse, which names the option)."""

    def parse(text: str) -> float:
        try:
            v = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be a number, got {text!r}") from None
        ok = math.isfinite(v) and (v > lo if lo_open else v >= lo) and (v < hi if hi_open else v <= hi)
        if not ok:
            lb, rb = "(" if lo_open else "[", ")" if hi_open else "]"
            raise argparse.ArgumentTypeError(f"must lie in {lb}{lo:g}, {hi:g}{rb}, got {text}")
        return v

    parse.__name__ = what.lstrip("-")
    return parse


class DatabaseName(str):
    """A database argument as typed (a name or a path), resolved after parsing by :func:`resolve_databases`."""


def database(text: str) -> DatabaseName:
    """A reward database by name or path; looked up in ``--db-dir``, ``$QLAB_DB_DIR``, then the shipped ones.

    The lookup needs ``--db-dir``, which may come later on the command line, so it happens once
    every argument is parsed (:func:`resolve_databases`); here only an empty argument is refused.
    """
    if not str(text).strip():
        raise argparse.ArgumentTypeError("empty database name; give a path or a name such as caterpillar-flat")
    return DatabaseName(text)


FORCE_HELP = "let an output replace an existing regular file (never an input, a folder or a device)"
DB_DIR_HELP = "a folder searched first for a database given by name (then $QLAB_DB_DIR, then the shipped ones)"


def add_shared_options(parser: argparse.ArgumentParser) -> None:
    """Give ``--db-dir`` to every parser that reads a database and ``--force`` to every one that writes a file.

    Called once on the whole command, so no verb that takes a :func:`database` or an
    :func:`output_file` argument can miss them.
    """
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for sub in dict.fromkeys(action.choices.values()):  # aliases share a parser
                add_shared_options(sub)
    reads = any(a.type is database for a in parser._actions)
    has = any("--db-dir" in a.option_strings for a in parser._actions)
    if reads and not has:
        parser.add_argument("--db-dir", type=Path, default=None, metavar="DIR", help=DB_DIR_HELP)
    writes = any(a.type is output_file for a in parser._actions)
    if writes and not any("--force" in a.option_strings for a in parser._actions):
        parser.add_argument("--force", action="store_true", help=FORCE_HELP)


def resolve_databases(args: argparse.Namespace) -> None:
    """Replace every :class:`DatabaseName` in ``args`` by the file it names (a one-line error if none)."""
    from qlab.errors import QlabError
    from qlab.formats.catalog import find_database

    if not hasattr(args, "__dict__"):
        return
    db_dir = getattr(args, "db_dir", None)
    if db_dir is not None and not Path(db_dir).is_dir():
        raise QlabError(f"--db-dir {db_dir} is not a folder")
    for key, value in vars(args).items():
        if isinstance(value, DatabaseName):
            setattr(args, key, find_database(str(value), db_dir=db_dir))
        elif isinstance(value, list | tuple) and any(isinstance(v, DatabaseName) for v in value):
            setattr(args, key, type(value)(find_database(str(v), db_dir=db_dir) for v in value))
    inputs = [v for v in vars(args).values() if isinstance(v, Path) and not isinstance(v, OutputPath)]
    force = bool(getattr(args, "force", False))
    for key, value in vars(args).items():
        if isinstance(value, OutputPath):
            check_output(value, force=force, inputs=inputs, option="--" + key.replace("_", "-"))


class OutputPath(type(Path())):
    """A file an option writes; checked once every argument is parsed (:func:`check_output`)."""


class InputPath(type(Path())):
    """A file an option reads; an output may never replace it."""


def output_file(text: str) -> OutputPath:
    """A file a verb writes: never over an input, never over an existing file without ``--force``.

    The rule is applied to every output after parsing (:func:`check_output`), and every parser with
    an output option gets ``--force`` (:func:`add_shared_options` adds it).
    """
    if not str(text).strip():
        raise argparse.ArgumentTypeError("empty file name")
    return OutputPath(text)


def input_file(text: str) -> InputPath:
    """A file a verb reads (an output may not replace it)."""
    if not str(text).strip():
        raise argparse.ArgumentTypeError("empty file name")
    return InputPath(text)


def _same(a: Path, b: Path) -> bool:
    try:
        return a.exists() and b.exists() and a.samefile(b)
    except OSError:
        return False


def check_output(target: Path, *, force: bool, inputs=(), option: str = "--out") -> None:
    """The one rule for a file a verb writes.

    Never over an input (whatever ``force`` says); never over an existing file without ``force``;
    never, even with ``force``, over a folder, a device node, a FIFO or a socket, or through a
    symbolic link that leads out of the output's folder; never into a folder that does not exist
    (it is not created).
    """
    import stat

    from qlab.errors import QlabError

    target = Path(target)
    for src in inputs:
        if _same(target, Path(src)) or target.resolve() == Path(src).resolve():
            raise QlabError(f"{option} {target} is an input of this command; choose another file")
    if not target.parent.is_dir():
        raise QlabError(f"{option} {target}: folder {target.parent} does not exist (it is not created)")
    if target.is_symlink() and target.resolve().parent != target.parent.resolve():
        raise QlabError(
            f"{option} {target} is a link to {target.resolve()}, outside its folder; give a plain file name"
        )
    if not target.exists():
        return
    mode = target.stat().st_mode
    if stat.S_ISDIR(mode):
        raise QlabError(f"{option} {target} is a folder; give a file name")
    if not stat.S_ISREG(mode):
        raise QlabError(f"{option} {target} is not a regular file (a device, FIFO or socket); it is never replaced")
    if not force:
        raise QlabError(f"{option} {target} exists; add --force to replace it")


def finite_or_null(obj):
    """``obj`` with every NaN or infinite float replaced by None, so that it prints as strict JSON (null)."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: finite_or_null(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [finite_or_null(v) for v in obj]
    return obj


def _ids(text: str, what: str) -> tuple[int, ...]:
    parts = [p.strip() for p in str(text).replace(" ", ",").split(",") if p.strip()]
    if not parts:
        raise argparse.ArgumentTypeError(f"{what} needs at least one posture id, e.g. 2,14,20")
    try:
        ids = tuple(int(p) for p in parts)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{what} takes posture ids separated by commas, got {text!r}") from None
    if any(i < 0 for i in ids):
        raise argparse.ArgumentTypeError(f"{what}: posture ids are >= 0, got {text!r}")
    return ids


def cycle(text: str) -> tuple[int, ...]:
    """A posture cycle '2,14,20' (ids are checked against the robot where it is known)."""
    return _ids(text, "--cycle")


def sequence(text: str) -> tuple[int, ...]:
    """A posture sequence '12,2,14,20'."""
    return _ids(text, "--postures")


SEED_HELP = "root seed of everything random (default 0)"
JSON_HELP = "print one JSON object on stdout (nothing else goes to stdout)"


def add_seed(parser: argparse.ArgumentParser, note: str = "") -> argparse.Action:
    """Give ``parser`` the one ``--seed``: a root seed in [0, 2**63), default 0; ``note`` says what it seeds here."""
    return parser.add_argument(
        "--seed", type=seed, default=0, metavar="S", help=SEED_HELP + (f"; {note}" if note else "")
    )


def add_json(parser: argparse.ArgumentParser, what: str = "") -> argparse.Action:
    """Give ``parser`` the one ``--json``; ``what`` says what the object holds here."""
    return parser.add_argument("--json", action="store_true", help=JSON_HELP + (f": {what}" if what else ""))


def seed_parent() -> argparse.ArgumentParser:
    """``--seed`` with its one meaning, as a parent parser."""
    p = argparse.ArgumentParser(add_help=False)
    add_seed(p)
    return p


def json_parent() -> argparse.ArgumentParser:
    """``--json``: print one JSON object on stdout (nothing else goes to stdout), as a parent parser."""
    p = argparse.ArgumentParser(add_help=False)
    add_json(p)
    return p
