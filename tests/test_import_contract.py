"""The wings of ``qlab`` by what they may import, checked on the source (an AST walk).

- ``qlab.offline`` and ``qlab.formats`` never import pybullet, ``qlab.sim``, ``qlab.tasks`` or
  ``qlab.measure`` (the off-line side runs without a simulator);
- only ``qlab.sim`` and ``qlab.tasks`` import pybullet;
- the lab (``lab/``) never imports ``qlab.analysis``; nothing imports ``benchmarks``;
- ``qlab.calibration`` is a wing above ``qlab.sim`` and ``qlab.measure``: only the command line
  (``qlab.cli``), the studies (``qlab.studies``, which set a robot's parameters the calibration's
  way) and the analysis import it;
- ``qlab.studies`` is the wing above the calibration: only the command line and the analysis
  import it.

Every import counts, including ones inside functions: a lazy import is still a dependency.
Source folders map to module names as the package installs them: ``lab/`` is ``qlab``,
``analysis/`` is ``qlab.analysis``.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

from tests.conftest import planted_copy

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("lab", "analysis")
FOLDER_MODULE = {"lab": "qlab", "analysis": "qlab.analysis"}


def imported_modules(path: Path, root: Path = ROOT) -> list[str]:
    """Every module an import statement in ``path`` names (absolute and resolved relative)."""
    tree = ast.parse(path.read_text(), filename=str(path))
    package = ".".join(_module(path, root).split(".")[:-1])
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out += [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            out.append(mod)
            out += [f"{mod}.{alias.name}" for alias in node.names]
    return out


def _module(path: Path, root: Path = ROOT) -> str:
    parts = list(path.relative_to(root).with_suffix("").parts)
    if parts and parts[0] in FOLDER_MODULE:
        parts[0] = FOLDER_MODULE[parts[0]]
    return ".".join(parts)


def _sources():
    for pkg in PACKAGES:
        yield from sorted((ROOT / pkg).rglob("*.py"))


def _starts(name: str, prefix: str) -> bool:
    return name == prefix or name.startswith(prefix + ".")


RULES = [
    # (modules the rule applies to, forbidden import prefixes)
    (
        ("qlab.offline", "qlab.formats"),
        ("pybullet", "pybullet_utils", "qlab.sim", "qlab.tasks", "qlab.measure", "qlab.analysis"),
    ),
    (("qlab.analysis",), ("benchmarks",)),
]
PYBULLET_ALLOWED = ("qlab.sim", "qlab.tasks")
CALIBRATION_USERS = ("qlab.calibration", "qlab.studies", "qlab.cli", "qlab.analysis")  # above sim and measure
STUDIES_USERS = ("qlab.studies", "qlab.cli", "qlab.analysis")  # the wing above the calibration


def violations(sources, root: Path = ROOT) -> list[str]:
    """Every import in ``sources`` that breaks a rule, as 'module imports name'."""
    bad = []
    for path in sources:
        mod = _module(path, root)
        names = imported_modules(path, root)
        if not _starts(mod, "qlab.analysis") and any(
            _starts(n, "qlab.analysis") or _starts(n, "benchmarks") for n in names
        ):
            bad += [f"{mod} imports {n}" for n in names if _starts(n, "qlab.analysis") or _starts(n, "benchmarks")]
        for scopes, forbidden in RULES:
            if any(_starts(mod, s) for s in scopes):
                bad += [f"{mod} imports {n}" for n in names if any(_starts(n, f) for f in forbidden)]
        if not any(_starts(mod, s) for s in PYBULLET_ALLOWED):
            bad += [f"{mod} imports {n}" for n in names if _starts(n, "pybullet") or _starts(n, "pybullet_utils")]
        if not any(_starts(mod, s) for s in CALIBRATION_USERS):
            bad += [f"{mod} imports {n}" for n in names if _starts(n, "qlab.calibration")]
        if not any(_starts(mod, s) for s in STUDIES_USERS):
            bad += [f"{mod} imports {n}" for n in names if _starts(n, "qlab.studies")]
    return sorted(set(bad))


def test_wings_keep_their_import_rights():
    assert violations(_sources()) == []


@pytest.mark.parametrize(
    ("where", "line"),
    [
        ("lab/offline/mdp.py", "import pybullet"),
        ("lab/formats/reward_db.py", "from qlab.sim.world import World"),
        ("lab/offline/learners.py", "def f():\n    import pybullet_utils.bullet_client\n"),
        ("lab/robots.py", "import qlab.analysis.forms"),
        ("analysis/forms.py", "import benchmarks.bench_learning"),
        ("lab/measure/builder.py", "from qlab.calibration import load_record"),
        ("lab/sim/world.py", "def f():\n    from qlab import calibration\n"),
        ("lab/robots.py", "import qlab.calibration.records"),
        ("lab/calibration/fit.py", "from qlab.studies import robustness"),
        ("lab/studies/robustness.py", "import qlab.analysis.robustness"),
    ],
)
def test_contract_catches_a_forbidden_import(tmp_path, where, line):
    """Add a forbidden import to a copy of one module: the checker must report it."""
    src, copy = planted_copy(tmp_path, ROOT, where, line)
    assert violations([src]) == []
    assert violations([copy], root=tmp_path), f"{line!r} in {where} went unnoticed"


def test_nothing_imports_benchmarks_from_tests():
    hits = [
        p.name for p in (ROOT / "tests").rglob("*.py") if any(_starts(n, "benchmarks") for n in imported_modules(p))
    ]
    assert hits == []
