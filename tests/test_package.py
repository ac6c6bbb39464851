"""qlab installs as one package: one import name, no start-up hook, data found from anywhere.

The wheel holds ``qlab`` (the lab, ``qlab.analysis``, the robots and the databases as package
data) and its dist-info, nothing else; Python starts silently whatever is on ``PYTHONPATH``; the
tests themselves import this checkout, not another installed copy.
"""

from __future__ import annotations

import os
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest
import qlab
from qlab.packaged import databases_dir, presets_dir, robots_dir

from tests.conftest import REPO


def test_the_tests_import_this_checkout():
    assert Path(qlab.__file__).resolve().is_relative_to(REPO.resolve()), (
        f"qlab is imported from {qlab.__file__}, not from this checkout {REPO}: reinstall with pip install -e ."
    )


def test_package_data_is_found_through_the_package():
    assert (robots_dir() / "caterpillar" / "robot.toml").is_file()
    assert sorted(p.name for p in databases_dir().glob("*.h5")) == [
        "caterpillar-downhill.h5",
        "caterpillar-flat.h5",
        "caterpillar-uphill.h5",
        "starfish-flat.h5",
    ]
    assert (presets_dir() / "biped-balance.h5").is_file()


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("wheel")
    proc = subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w", str(out), str(REPO)],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert proc.returncode == 0, proc.stderr
    (whl,) = out.glob("qlab-*.whl")
    return whl


@pytest.mark.slow
def test_wheel_holds_qlab_and_nothing_else(wheel):
    names = zipfile.ZipFile(wheel).namelist()
    top = {n.split("/")[0] for n in names}
    assert top == {"qlab", f"qlab-{qlab.__version__}.dist-info"}, top
    assert not [n for n in names if n.endswith(".pth")]
    assert not [n for n in names if "__pycache__" in n]
    for member in (
        "qlab/__init__.py",
        "qlab/analysis/__init__.py",
        "qlab/urdf/caterpillar/robot.toml",
        "qlab/urdf/caterpillar/caterpillar.urdf",
        "qlab/urdf/extra/caterpillar6/robot.toml",
        "qlab/urdf/biped/robot.toml",
        "qlab/databases/caterpillar-flat.h5",
        "qlab/databases/catalogue.toml",
        "qlab/databases/presets/biped-balance.h5",
        "qlab/data/terrains.toml",
    ):
        assert member in names, member
    shipped = {f"qlab/databases/presets/{p.name}" for p in presets_dir().iterdir() if p.is_file()}
    assert shipped - set(names) == set()  # every results preset the report reads (studies' claims too)
    entry = zipfile.ZipFile(wheel).read(f"qlab-{qlab.__version__}.dist-info/entry_points.txt").decode()
    assert "gymnasium" not in entry  # no plugin entry point that Gymnasium 1.x ignores
    assert "qlab = qlab.cli:main" in entry and "qlab-analyze = qlab.analysis.cli:main" in entry


def test_python_starts_silently_with_a_broken_lab_on_the_path(tmp_path):
    """A folder called ``lab`` (or ``analysis``) of the user's is theirs: qlab neither imports nor shadows it."""
    for name in ("lab", "analysis", "databases", "urdf"):
        (tmp_path / name).mkdir()
        (tmp_path / name / "__init__.py").write_text(f"raise RuntimeError('the user\\'s own {name}')\n")
    env = {**os.environ, "PYTHONPATH": str(tmp_path)}
    proc = subprocess.run([sys.executable, "-c", "pass"], capture_output=True, text=True, env=env, timeout=60)
    assert proc.returncode == 0 and proc.stdout == "" and proc.stderr == ""
    code = "import qlab, qlab.analysis, gymnasium; print(qlab.__name__)"
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == "qlab"
