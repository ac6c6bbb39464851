"""The ``qlab-analyze`` command: one verb per module in this package.

Each verb module defines ``register(subparsers)`` (adds its parser, sets ``func``); user errors
are :class:`qlab.errors.QlabError` and become one line on stderr, exactly as for ``qlab``.
"""

from __future__ import annotations

import argparse
import sys

from qlab import __version__
from qlab.cli import _Parser, register_verbs, run_parser

VERB_MODULES = ["forms", "combine", "headings", "slopes", "studies", "robustness", "reproduce"]


def build_parser() -> argparse.ArgumentParser:
    """Return the ``qlab-analyze`` parser with every available verb registered."""
    parser = _Parser(
        prog="qlab-analyze",
        description="Analyse reward databases and learning results: motion forms, slopes, planar motion, "
        "learning studies, and the one-command reproduce report.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="Run 'qlab-analyze VERB --help' for a verb's options and an example.\n"
        "The main job: qlab-analyze reproduce --out report/",
    )
    parser.add_argument("--version", action="version", version=f"qlab-analyze {__version__}")
    register_verbs(parser, "qlab.analysis.cli", VERB_MODULES)
    return parser


def run(argv: list[str] | None = None) -> int:
    """Parse ``argv`` and run the verb; return the exit code."""
    return run_parser(build_parser, argv, prog="qlab-analyze")


def main(argv: list[str] | None = None) -> None:
    """Console-script entry point."""
    sys.exit(run(argv))
