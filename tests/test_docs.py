"""The tutorial's code runs; the command reference is up to date with the parsers."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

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


@pytest.mark.slow
def test_own_robot_tutorial_runs(tmp_path, monkeypatch, capsys):
    """The snake tutorial, as a user follows it: write its files, run its commands, run its Python."""
    import shlex

    from tests.conftest import run_cli

    monkeypatch.chdir(tmp_path)
    md = (REPO / "docs" / "own-robot.md").read_text()
    blocks = re.findall(r"```(\w+)( [^\n]+)?\n(.*?)```", md, flags=re.S)
    files = [(name.strip(), body) for lang, name, body in blocks if lang in ("xml", "toml") and name]
    assert [n for n, _ in files] == ["my-snake/snake.urdf", "my-snake/robot.toml"]
    for name, body in files:
        Path(name).parent.mkdir(parents=True, exist_ok=True)
        Path(name).write_text(body)
    namespace: dict = {}
    ran = 0
    for lang, _, body in blocks:
        if lang == "bash":
            for line in body.strip().splitlines():
                argv = shlex.split(line)
                assert argv[0] == "qlab", line
                proc = run_cli(*argv[1:], cwd=tmp_path, timeout=600)
                assert proc.returncode == 0, f"{line}: {proc.stderr}"
                ran += 1
        elif lang == "python":
            exec(compile(body, "own-robot.md", "exec"), namespace)  # noqa: S102 - the docs' own code
    assert ran >= 4
    assert Path("my_dbs/snake-flat.h5").is_file()
    assert Path("snake.gif").stat().st_size > 10_000 and Path("snake-form.png").stat().st_size > 5_000
    res, rep = namespace["result"], namespace["rep"]
    assert res.consensus_mean > 0  # it learned a form that advances by the table
    # replay compares with the same table (it dead-reckons the table's turns too, so not to the last digit)
    assert rep.predicted_mm_per_step == pytest.approx(res.consensus_mean, rel=1e-3)


def test_cli_reference_is_generated_from_the_parsers():
    from qlab.analysis.cli.reference import render

    assert (REPO / "docs" / "cli.md").read_text() == render(), (
        "run: python -m qlab.analysis.cli.reference > docs/cli.md"
    )
