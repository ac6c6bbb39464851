"""The tutorial's code runs; the command reference is up to date with the parsers."""

from __future__ import annotations

import re
from pathlib import Path

from tests.conftest import REPO


def _blocks(md: str) -> list[str]:
    return re.findall(r"```python\n(.*?)```", md, flags=re.S)


def test_tutorial_code_runs(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    blocks = _blocks((REPO / "docs" / "tutorial.md").read_text())
    assert len(blocks) >= 4
    namespace: dict = {}
    for code in blocks:
        exec(compile(code, "tutorial.md", "exec"), namespace)  # noqa: S102 - the docs' own code
    assert Path("learning_curve.png").stat().st_size > 1000
    assert Path("caterpillar-flat.csv").is_file()
    out = capsys.readouterr().out
    assert "learned form" in out


def test_readme_python_runs(tmp_path, monkeypatch, capsys):
    """The README's Python, block by block in one namespace, from an empty directory."""
    monkeypatch.chdir(tmp_path)
    blocks = _blocks((REPO / "README.md").read_text())
    assert len(blocks) >= 2
    namespace: dict = {}
    for code in blocks:
        exec(compile(code, "README.md", "exec"), namespace)  # noqa: S102 - the docs' own code
    assert namespace["frame"].ndim == 3 and namespace["frame"].dtype.name == "uint8"
    assert namespace["df"].shape[0] == 625


def test_cli_reference_is_generated_from_the_parsers():
    from qlab.analysis.cli.reference import render

    assert (REPO / "docs" / "cli.md").read_text() == render(), (
        "run: python -m qlab.analysis.cli.reference > docs/cli.md"
    )
