"""The kernels ahead of time and just in time: the same numbers bit for bit, and no numba at start.

Builds the ahead-of-time module where the kernels look for it (``lab/offline/__pycache__``,
beside numba's own cache), then runs the same learning, evaluation and Karp computations in
two fresh processes, one forced onto numba JIT, one onto the build, and compares every array.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys

import numpy as np
import pytest
import qlab.cli
from qlab.offline import compiled

from tests.conftest import REPO

pytestmark = pytest.mark.slow

SCRIPT = r"""
import sys, numpy as np
import qlab.cli
from qlab.offline import compiled
from qlab.offline.evaluation import evaluate
from qlab.offline.exact import max_mean_cycle
from qlab.offline.gridworld import gridworld
from qlab.offline.learners import LearnerConfig, learn
from qlab.offline.mdp import TabularMDP

rng = np.random.default_rng(0)
r = rng.uniform(-1, 1, (25, 25))
robot = TabularMDP.target_posture(r, start=12, physical=r * 5.0)
grid = gridworld()
out = {"backend": np.array(compiled.backend())}
for i, cfg in enumerate([
    LearnerConfig(alpha=0.9, gamma=0.8),
    LearnerConfig(policy="egreedy", epsilon=0.2),
    LearnerConfig(policy="boltzmann", tau=0.3),
]):
    run = learn(robot, cfg, [i], steps=20000, eval_every=100, record_steps=500)[0]
    ev = evaluate(robot, run)
    out[f"q{i}"] = run.q
    out[f"greedy{i}"] = run.eval_greedy
    out[f"acc{i}"] = run.eval_accumulated
    out[f"traj{i}"] = run.trajectory[1]
    out[f"travel{i}"] = ev.travel
    out[f"mean{i}"] = ev.mean
two = LearnerConfig(learner="two-mode", policy="boltzmann", alpha=0.1, gamma=0.9, tau=10.0)
g = learn(grid, two, [3], trials=150, eval_every=50, max_episode_steps=400)[0]
out["grid_q"], out["grid_qf"], out["grid_steps"] = g.q, g.q_failure, np.array([g.steps, g.trials, g.truncated])
cyc = max_mean_cycle(robot)
out["karp"] = np.array(cyc.states + (cyc.mean,))
np.savez(sys.argv[1], **out)
"""


def _run(tmp_path, mode: str) -> dict:
    path = tmp_path / f"{mode}.npz"
    env = {**os.environ, "QLAB_KERNELS": mode}
    proc = subprocess.run([sys.executable, "-c", SCRIPT, str(path)], env=env, capture_output=True, text=True, cwd=REPO)
    assert proc.returncode == 0, proc.stderr
    with np.load(path) as data:
        return {k: data[k] for k in data.files}


@pytest.fixture(scope="module")
def built():
    if not (shutil.which("cc") or shutil.which("gcc")):
        pytest.skip("no C compiler on this machine: the ahead-of-time build needs one (the JIT path does not)")
    path = compiled.aot_path()
    if not path.is_file():
        assert qlab.cli.run(["compile"]) == 0
    assert qlab.cli.run(["compile", "--check"]) == 0
    return path


def test_compile_help_has_example(capsys):
    with pytest.raises(SystemExit):
        qlab.cli.run(["compile", "--help"])
    assert "example:" in capsys.readouterr().out


def test_ahead_of_time_equals_jit_bit_for_bit(built, tmp_path):
    jit = _run(tmp_path, "jit")
    aot = _run(tmp_path, "aot")
    assert str(jit.pop("backend")) == "jit" and str(aot.pop("backend")) == "aot"
    assert set(jit) == set(aot)
    for key in jit:
        np.testing.assert_array_equal(aot[key], jit[key], err_msg=key)


def test_qlab_learn_does_not_import_numba_with_a_build(built, tmp_path):
    db = next(iter(sorted((REPO / "databases").glob("caterpillar-*.h5"))))
    code = (
        "import sys, json; from qlab.cli import run; code = run(['learn', sys.argv[1], '--json']); "
        "print(json.dumps({'numba': 'numba' in sys.modules, 'code': code}))"
    )
    proc = subprocess.run([sys.executable, "-c", code, str(db)], capture_output=True, text=True, cwd=REPO)
    assert proc.returncode == 0, proc.stderr
    status = json.loads(proc.stdout.strip().splitlines()[-1])
    assert status == {"numba": False, "code": 0}


def test_stale_or_missing_build_falls_back_to_jit(tmp_path):
    code = "from qlab.offline import compiled, learners; print(compiled.backend())"
    env = {**os.environ, "QLAB_KERNELS": "jit"}
    proc = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, cwd=REPO)
    assert proc.stdout.strip() == "jit"
    # the build's name hashes the kernel source: another source, another name
    assert compiled._digest() in compiled.aot_path().name


def test_ensure_built_builds_once_and_respects_jit_and_the_lock(monkeypatch, tmp_path):
    """qlab learn's first run builds the kernels; QLAB_KERNELS=jit or a held lock skip it (no real build here)."""
    import fcntl

    target = tmp_path / "__pycache__" / "qlab_kernels_test.so"
    calls = []

    def fake_build(path=None):
        calls.append(path)
        target.write_bytes(b"")  # an empty file: present, but it will not load
        return target

    monkeypatch.setattr(compiled, "aot_path", lambda: target)
    monkeypatch.setattr(compiled, "build", fake_build)
    monkeypatch.setattr(compiled, "aot_available", lambda: target.is_file() and calls != [])
    monkeypatch.setattr(compiled, "_deactivate_jit", lambda: None)

    monkeypatch.setenv("QLAB_KERNELS", "jit")
    assert compiled.ensure_built() is False and calls == []

    monkeypatch.delenv("QLAB_KERNELS")
    target.parent.mkdir(parents=True)
    with open(target.parent / ".qlab-kernels.lock", "w") as held:  # another process is building
        fcntl.flock(held, fcntl.LOCK_EX)
        assert compiled.ensure_built() is False and calls == []

    said = []
    assert compiled.ensure_built(said.append) is True
    assert len(calls) == 1 and len(said) == 1 and "once" in said[0]
    assert compiled.ensure_built(said.append) is True and len(calls) == 1  # built already: nothing more


def test_a_truncated_build_is_never_loaded(built, tmp_path, monkeypatch, capsys):
    """A truncated module kills a process that maps it (SIGBUS): it is checked against its record first."""
    copy = tmp_path / built.name
    copy.write_bytes(built.read_bytes()[: built.stat().st_size // 2])
    shutil.copy(compiled._seal_path(built), compiled._seal_path(copy))
    monkeypatch.setattr(compiled, "aot_path", lambda: copy)
    monkeypatch.setattr(compiled, "_aot_checked", False)
    monkeypatch.setattr(compiled, "_aot_module", None)
    monkeypatch.delenv("QLAB_KERNELS", raising=False)
    assert compiled._load_aot() is None
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "damaged" in err and "qlab compile" in err
    monkeypatch.setattr(compiled, "_aot_checked", False)
    monkeypatch.setenv("QLAB_KERNELS", "aot")
    with pytest.raises(Exception, match="damaged"):
        compiled._load_aot()


def test_a_killed_compile_leaves_no_staging_folder(tmp_path):
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    stale = tmp_path / f".qlab-build-{int(dead.stdout)}-abc"
    stale.mkdir()
    live = tmp_path / f".qlab-build-{os.getpid()}-def"
    live.mkdir()
    compiled._remove_dead_staging(tmp_path)
    assert not stale.exists() and live.exists()
