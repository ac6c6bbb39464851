"""The ``qlab`` command: one entry point, one verb per module in this package.

Each verb module defines ``register(subparsers)`` which adds its parser and sets
``func`` (a callable taking the parsed ``argparse.Namespace`` and returning an exit code).
Errors the user can fix are raised as :class:`qlab.errors.QlabError` and printed as one line.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from qlab import __version__
from qlab.errors import QlabError
from qlab.interrupts import caused_by_interrupt, interrupted, sigterm_as_interrupt, verb_signals

# Verb modules, in the order they appear in ``qlab --help``.
VERB_MODULES = [
    "catalog",
    "execute",
    "build",
    "db",
    "export",
    "learn",
    "compile",
    "gridworld",
    "replay",
    "lamp",
    "calibrate",
    "balance",
    "study",
]


class _Parser(argparse.ArgumentParser):
    """ArgumentParser whose usage errors are one line (no usage dump), exit code 2."""

    def error(self, message: str) -> None:  # noqa: D102
        self.exit(2, f"{self.prog}: error: {message}\n")


def build_parser() -> argparse.ArgumentParser:
    """Return the full ``qlab`` parser with every available verb registered."""
    parser = _Parser(
        prog="qlab",
        description="qlab robot lab: execute transitions, build reward databases, learn off-line.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="Run 'qlab VERB --help' for a verb's options and an example.",
    )
    parser.add_argument("--version", action="version", version=f"qlab {__version__}")
    register_verbs(parser, "qlab.cli", VERB_MODULES)
    return parser


def register_verbs(parser: argparse.ArgumentParser, package: str, names: list[str]) -> None:
    """Add a sub-command per verb module ``<package>.<name>`` (each defines ``register(sub)``).

    Every verb that reads a database gets ``--db-dir`` here, so all of them look names up alike.
    """
    from qlab.cli.args import add_shared_options

    sub = parser.add_subparsers(dest="verb", metavar="VERB", parser_class=_Parser)
    for name in names:
        importlib.import_module(f"{package}.{name}").register(sub)
    add_shared_options(parser)


def run(argv: list[str] | None = None, *, prog_errors: str = "qlab") -> int:
    """Parse ``argv`` and run the verb; return the exit code (never raises for user errors)."""
    return run_parser(build_parser, argv, prog=prog_errors)


def run_parser(make_parser, argv: list[str] | None, *, prog: str) -> int:
    """Build the parser, parse ``argv`` and run the verb: the one way both commands start a verb."""
    verb_signals()  # from here on, Ctrl-C is a KeyboardInterrupt the verb (or this) turns into one line
    try:
        parser = make_parser()
        args = parser.parse_args(argv)
        if not getattr(args, "func", None):
            parser.print_help(sys.stderr)
            return 2
        return guarded(args.func, args, prog=prog)
    except KeyboardInterrupt:  # while parsing, in the verb (guarded leaves interrupts to this), or after
        return interrupted(prog)
    except Exception as exc:  # an interrupt wrapped where it landed (a C callback, a class body)
        if not caused_by_interrupt(exc):
            raise
        return interrupted(prog)


def guarded(func, args, *, prog: str) -> int:
    """Resolve the database arguments and call ``func(args)``; user errors become one line on stderr.

    An interrupt passes out to :func:`run_parser`, which reports every interrupt in one place.
    """
    from qlab.cli.args import resolve_databases

    try:
        resolve_databases(args)
    except QlabError as exc:  # a database argument that names nothing: a usage error, as argparse's are
        print(f"{prog}: error: {' '.join(str(exc).split())}", file=sys.stderr)
        return 2
    try:
        with sigterm_as_interrupt():
            return int(func(args) or 0)
    except QlabError as exc:
        print(f"{prog}: error: {' '.join(str(exc).split())}", file=sys.stderr)  # always one line
        return 1
    except BrokenPipeError:
        return 0


def main(argv: list[str] | None = None) -> None:
    """Console-script entry point."""
    sys.exit(run(argv))
