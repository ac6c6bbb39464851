"""Each small truth is defined once, and a second definition anywhere in the package fails here.

Held by an AST walk of ``lab/`` and ``analysis/``:

- the reward -> measure map and the measure -> unit map live in ``qlab.units`` (a dict literal
  repeating two or more of their pairs elsewhere is a second definition);
- angles are wrapped and turned into directions by ``qlab.units`` (``% 360`` elsewhere is a
  second convention), and no module defines its own ``wrap_deg``/``home_posture``;
- the papers' two-mode parameters (``c``, ``p_min``, ``eta``, ``p_cap``) are numbers only in
  ``qlab.paper``: a default given as a literal anywhere else is a second copy.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest
from qlab.units import REWARD_MEASURE, UNITS

from tests.conftest import REPO, planted_copy

HOME = {"lab/units.py"}  # where the maps and the angle conventions live
PAPER = {"lab/paper.py"}  # where the papers' numbers live
PAIRS = set(REWARD_MEASURE.items()) | set(UNITS.items())
PAPER_NAMES = {"c", "p_min", "eta", "p_cap"}
OWN_FUNCTIONS = {"wrap_deg", "_wrap_deg", "direction_deg", "bearing_deg", "home_posture", "_home_posture"}


def _sources(root: Path = REPO):
    for folder in ("lab", "analysis"):
        yield from sorted((root / folder).rglob("*.py"))


def second_definitions(paths, root: Path = REPO) -> list[str]:
    """Every place in ``paths`` that defines again what one module owns, as 'file:line what'."""
    bad = []
    for path in paths:
        rel = path.relative_to(root).as_posix()
        tree = ast.parse(path.read_text(), filename=rel)
        if rel not in HOME:  # a module-level function of the same name (methods and properties may share it)
            bad += [
                f"{rel}:{n.lineno} its own {n.name}"
                for n in tree.body
                if isinstance(n, ast.FunctionDef | ast.AsyncFunctionDef) and n.name in OWN_FUNCTIONS
            ]
        for node in ast.walk(tree):
            if isinstance(node, ast.Dict) and rel not in HOME:
                items = {
                    (k.value, v.value)
                    for k, v in zip(node.keys, node.values, strict=True)
                    if isinstance(k, ast.Constant) and isinstance(v, ast.Constant)
                }
                if len(items & PAIRS) >= 2:
                    bad.append(f"{rel}:{node.lineno} a unit or reward map")
            if isinstance(node, ast.BinOp) and isinstance(node.op, ast.Mod) and rel not in HOME:
                if isinstance(node.right, ast.Constant) and node.right.value in (360, 360.0):
                    bad.append(f"{rel}:{node.lineno} an angle convention (% 360)")
            if rel not in PAPER:
                if isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name):
                    if node.target.id in PAPER_NAMES and isinstance(node.value, ast.Constant):
                        bad.append(f"{rel}:{node.lineno} a paper number for {node.target.id}")
                if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
                    args = node.args
                    pos = args.posonlyargs + args.args
                    named = list(zip(pos[len(pos) - len(args.defaults) :], args.defaults, strict=True))
                    named += [(a, d) for a, d in zip(args.kwonlyargs, args.kw_defaults, strict=True) if d is not None]
                    for a, d in named:
                        if a.arg in PAPER_NAMES and isinstance(d, ast.Constant) and not isinstance(d.value, bool):
                            bad.append(f"{rel}:{node.lineno} a paper number for {a.arg}")
    return sorted(bad)


def test_every_truth_is_defined_once():
    assert second_definitions(_sources()) == []


@pytest.mark.parametrize(
    ("where", "plant"),
    [
        ("lab/formats/export.py", 'MINE = {"dx": "mm", "dyaw": "deg"}'),
        ("analysis/forms.py", 'REWARD_OF = {"rx": "dx", "ry": "dy"}'),
        ("lab/sim/replay.py", "def _norm(a):\n    return (a + 180.0) % 360.0 - 180.0"),
        ("analysis/planar.py", "def home_posture(p):\n    return 0"),
        ("lab/offline/agents.py", "def two_mode(eta: float = 0.9):\n    return eta"),
        ("lab/offline/learners.py", "class Other:\n    p_cap: float = 0.99"),
    ],
)
def test_a_planted_second_definition_is_found(tmp_path, where, plant):
    src, copy = planted_copy(tmp_path, REPO, where, plant)
    assert second_definitions([src]) == []
    assert second_definitions([copy], root=tmp_path), f"{plant!r} in {where} went unnoticed"


def test_the_one_definitions_agree_with_the_database_format():
    from qlab.formats import reward_db

    assert reward_db.REWARDS is REWARD_MEASURE and reward_db.UNITS is UNITS
