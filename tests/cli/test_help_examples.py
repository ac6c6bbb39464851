"""Every example in every verb's --help parses with today's parser; the quick ones also run.

Parsing catches a flag that was renamed or removed; running catches an example that no longer
works. The quick examples run one after the other in one empty directory outside the repository,
in the order ``--help`` lists them (an example may read what an earlier one wrote, as a user
following the help would); examples that take minutes (whole builds, calibrations, 800-trial
balance runs) are parsed, not run.
"""

from __future__ import annotations

import argparse
import shlex

import pytest
from qlab.analysis.cli import build_parser as analyze_parser
from qlab.cli import build_parser as lab_parser

from tests.conftest import run_cli


def _examples():
    out = []
    for prog, parser, module in (
        ("qlab", lab_parser(), "qlab.cli"),
        ("qlab-analyze", analyze_parser(), "qlab.analysis.cli"),
    ):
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
    "qlab list --db-dir .",
    "qlab execute caterpillar --terrain uphill --postures 12,2,14,20",
    "qlab execute caterpillar6 --postures 0,3,1",
    "qlab show caterpillar-flat",
    "qlab show starfish-flat --json",
    "qlab verify caterpillar-flat",
    "qlab export caterpillar-flat --to csv",
    "qlab export starfish-flat --to npz --out star.npz",
    "qlab export caterpillar-uphill --to parquet --out uphill.parquet",
    "qlab learn caterpillar-flat",
    "qlab learn starfish-flat --reward ry --runs 5 --json",
    "qlab learn caterpillar-uphill --steps 1e5 --out runs.h5",
    "qlab gridworld --trials 300 --iterations 5 --layouts pinwheel --json",
    "qlab replay caterpillar-flat --cycle 2,14,20",
    "qlab replay caterpillar-flat --cycle 2,14,20 --terrain uphill --json",
    "qlab-analyze forms runs.h5 --out figs/",
    "qlab-analyze combine starfish-flat --w 0.5 --sign + --out starfish-45.h5",
    "qlab-analyze combine starfish-flat --heading 90 --out starfish-90.h5 --name heading90",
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


def test_the_quick_examples_name_real_examples():
    assert RUN <= {c for *_, c in EXAMPLES}, RUN - {c for *_, c in EXAMPLES}


@pytest.mark.slow
def test_quick_examples_run_in_order_from_an_empty_directory(tmp_path_factory):
    here = tmp_path_factory.mktemp("user")  # outside the repository, empty
    for cmd in [c for *_, c in EXAMPLES if c in RUN]:
        argv = shlex.split(cmd)
        prog = "qlab.cli" if argv[0] == "qlab" else "qlab.analysis.cli"
        proc = run_cli(*argv[1:], prog=prog, cwd=here, timeout=300)
        assert proc.returncode == 0, f"{cmd}: {proc.stderr}"


def _parsers():
    for prog, parser in (("qlab", lab_parser()), ("qlab-analyze", analyze_parser())):
        stack = [(prog, parser)]
        while stack:
            path, p = stack.pop()
            yield path, p
            for a in p._actions:
                if isinstance(a, argparse._SubParsersAction):
                    stack += [(f"{path} {name}", sub) for name, sub in a.choices.items()]


def test_seed_and_json_mean_one_thing_everywhere():
    """Every --seed and --json comes from the shared declaration: one type, one default, one help."""
    from qlab.cli import args as A

    seen = {"--seed": 0, "--json": 0}
    for path, p in _parsers():
        for a in p._actions:
            if "--seed" in a.option_strings:
                seen["--seed"] += 1
                assert a.type is A.seed and a.default == 0 and a.help.startswith(A.SEED_HELP), path
            if "--json" in a.option_strings:
                seen["--json"] += 1
                assert a.const is True and a.help.startswith(A.JSON_HELP), path
    assert seen["--seed"] >= 12 and seen["--json"] >= 16, seen


def test_no_verb_declares_seed_or_json_itself():
    """The strings "--seed" and "--json" are declared in the shared arguments module only."""
    import ast

    from tests.conftest import REPO

    offenders = []
    for folder in (REPO / "lab" / "cli", REPO / "analysis" / "cli"):
        for path in folder.glob("*.py"):
            if path.name == "args.py":
                continue
            for node in ast.walk(ast.parse(path.read_text())):
                if isinstance(node, ast.Call) and getattr(node.func, "attr", "") == "add_argument":
                    flags = [a.value for a in node.args if isinstance(a, ast.Constant)]
                    if {"--seed", "--json"} & set(flags):
                        offenders.append(f"{path.name}:{node.lineno}")
    assert offenders == []
