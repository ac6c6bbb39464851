"""Every example in every verb's --help parses with today's parser; the quick ones also run.

Parsing catches a flag that was renamed or removed; running catches an example that no longer
works. Examples that take minutes (whole builds, 800-trial balance runs) are parsed, not run.
"""

from __future__ import annotations

import argparse
import shlex

import pytest

from analysis.cli import build_parser as analyze_parser
from lab.cli import build_parser as lab_parser
from tests.conftest import run_cli


def _examples():
    out = []
    for prog, parser, module in (("qlab", lab_parser(), "lab.cli"), ("qlab-analyze", analyze_parser(), "analysis.cli")):
        for action in parser._actions:
            if not isinstance(action, argparse._SubParsersAction):
                continue
            for verb, sub in action.choices.items():
                for line in (sub.epilog or "").splitlines():
                    text = line.strip()
                    if text.startswith(prog + " ") and not text.startswith(prog + "-"):
                        cmd = text.split("  #")[0].split(" # ")[0].strip()
                        out.append((prog, module, verb, cmd))
    return out


EXAMPLES = _examples()
# Examples that finish in seconds on the shipped databases: these are also executed.
RUN = {
    "qlab list",
    "qlab learn caterpillar-flat",
    "qlab learn caterpillar-flat --json",
    "qlab show caterpillar-flat",
    "qlab verify caterpillar-flat",
    "qlab export caterpillar-flat --to csv",
}


def test_every_verb_has_an_example():
    verbs = {(p, v) for p, _, v, _ in EXAMPLES}
    for prog, parser in (("qlab", lab_parser()), ("qlab-analyze", analyze_parser())):
        for action in parser._actions:
            if isinstance(action, argparse._SubParsersAction):
                for verb in action.choices:
                    assert (prog, verb) in verbs, f"{prog} {verb} --help has no example"


@pytest.mark.parametrize(("prog", "module", "verb", "cmd"), EXAMPLES, ids=[e[3] for e in EXAMPLES])
def test_example_parses(prog, module, verb, cmd):
    parser = lab_parser() if prog == "qlab" else analyze_parser()
    argv = shlex.split(cmd)[1:]
    try:
        parser.parse_args(argv)
    except SystemExit as exc:  # argparse reports a bad example by exiting
        pytest.fail(f"example does not parse ({exc.code}): {cmd}")


@pytest.mark.parametrize("cmd", sorted(c for *_, c in EXAMPLES if c in RUN))
def test_quick_example_runs(cmd, tmp_path):
    argv = shlex.split(cmd)
    proc = run_cli(*argv[1:], prog="lab.cli" if argv[0] == "qlab" else "analysis.cli", cwd=tmp_path, timeout=300)
    assert proc.returncode == 0, proc.stderr
