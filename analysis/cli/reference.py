"""The command reference (docs/cli.md), generated from the parsers.

Regenerate with ``python -m qlab.analysis.cli.reference > docs/cli.md``.
"""

from __future__ import annotations

import argparse
import os


def _helps(parser: argparse.ArgumentParser, prog: str) -> list[tuple[str, str]]:
    out = [(prog, parser.format_help())]
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                out.append((f"{prog} {name}", sub.format_help()))
    return out


def render() -> str:
    """The whole reference as Markdown (a fixed terminal width, so it does not depend on the terminal)."""
    from qlab.analysis.cli import build_parser as analyze_parser
    from qlab.cli import build_parser as lab_parser

    saved = os.environ.get("COLUMNS")
    os.environ["COLUMNS"] = "100"
    try:
        parts = [
            "# Command reference\n",
            "Generated from the parsers (`python -m qlab.analysis.cli.reference > docs/cli.md`).\n",
        ]
        for prog, parser in (("qlab", lab_parser()), ("qlab-analyze", analyze_parser())):
            for title, text in _helps(parser, prog):
                parts.append(f"\n## `{title}`\n\n```text\n{text.rstrip()}\n```\n")
        return "".join(parts)
    finally:
        if saved is None:
            os.environ.pop("COLUMNS", None)
        else:
            os.environ["COLUMNS"] = saved


if __name__ == "__main__":
    print(render(), end="")
