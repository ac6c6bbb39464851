"""Learning studies: small runs return finite, JSON-able numbers; plots render; CLI."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import qlab.analysis.cli
from qlab.analysis import studies as S
from qlab.analysis.style import new_figure, save_figure
from qlab.errors import QlabError

from tests.conftest import assert_one_line_error, run_cli, write_synthetic


@pytest.fixture(scope="module")
def db_path(tmp_path_factory):
    return write_synthetic(tmp_path_factory.mktemp("studies") / "caterpillar-flat.h5")


def all_finite(obj) -> bool:
    if isinstance(obj, bool) or obj is None:
        return obj is not None
    if isinstance(obj, int | float):
        return math.isfinite(obj)
    if isinstance(obj, str):
        return True
    if isinstance(obj, dict):
        return all(all_finite(v) for v in obj.values())
    if isinstance(obj, list | tuple):
        return all(all_finite(v) for v in obj)
    return False  # numpy scalars and arrays are not JSON-able


@pytest.fixture(scope="module")
def alpha(db_path):
    return S.alpha_study(db_path, alphas=(0.25, 1.0), runs=4, seed=1, steps=60000)


def test_alpha_study_numbers(alpha):
    assert all_finite(alpha)
    json.dumps(alpha)
    assert alpha["alphas"] == [0.25, 1.0] and alpha["runs"] == 4
    assert alpha["threshold"] == S.STUDY_THRESHOLD and alpha["policy"] == "random"
    for row in alpha["per_alpha"]:
        steps = row["converged_steps"]
        assert len(steps) == 4 and len(row["stable_steps"]) == 4
        assert all(0 < s <= alpha["steps"] for s in steps)
        # the earliest a run can converge is after `window` evaluation points
        assert min(steps) >= alpha["window"] * alpha["eval_every"]
        assert row["min"] <= row["q1"] <= row["median"] <= row["q3"] <= row["max"]
        assert row["median"] == pytest.approx(float(np.median(steps)))
        assert 0 <= row["q_star_runs"] <= 4
    slow, fast = alpha["per_alpha"]
    # deterministic rewards: the full step (alpha = 1) settles the table faster than alpha = 0.25
    assert fast["median"] < slow["median"]


def test_alpha_study_censoring(db_path):
    out = S.alpha_study(db_path, alphas=(0.5,), runs=2, steps=2500, threshold=1e-9)
    row = out["per_alpha"][0]
    assert row["censored"] == 2 and row["converged_steps"] == [2500, 2500] and row["median"] == 2500


def test_alpha_study_same_seeds_same_result(db_path):
    a = S.alpha_study(db_path, alphas=(0.5,), runs=2, seed=3, steps=5000)
    b = S.alpha_study(db_path, alphas=(0.5,), runs=2, seed=3, steps=5000)
    c = S.alpha_study(db_path, alphas=(0.5,), runs=2, seed=4, steps=5000)
    assert a == b
    assert a["per_alpha"][0]["stable_steps"] != c["per_alpha"][0]["stable_steps"]


def test_alpha_study_quick_and_errors(db_path):
    assert S.alpha_study(db_path, alphas=(1.0,), steps=3000, quick=True)["runs"] == S.QUICK_RUNS
    with pytest.raises(QlabError, match="runs"):
        S.alpha_study(db_path, runs=0)
    with pytest.raises(QlabError, match="alpha"):
        S.alpha_study(db_path, alphas=(1.5,), runs=1, steps=1000)
    with pytest.raises(QlabError, match="threshold"):
        S.alpha_study(db_path, runs=1, threshold=float("nan"))
    with pytest.raises(QlabError, match="policy"):
        S.alpha_study(db_path, runs=1, policy="boltzmann")
    with pytest.raises(QlabError, match="at least one"):
        S.alpha_study(db_path, alphas=(), runs=1)


def test_learning_curves(db_path):
    out = S.learning_curves(db_path, runs=2, seed=0, steps=3000)
    assert all_finite(out)
    json.dumps(out)
    assert out["steps"][0] == 0 and out["steps"][-1] == 3000 and len(out["steps"]) == 31
    assert (out["alpha"], out["gamma"]) == (0.9, 0.8)  # seed 001, 4.1
    for r in out["runs"]:
        assert len(r["mean"]) == len(out["steps"])
        # no periodic motion beats the maximum mean cycle
        assert max(r["mean"]) <= out["optimum"]["mean"] + 1e-9
    assert out["q_star"]["mean"] <= out["optimum"]["mean"] + 1e-9
    assert len(S.learning_curves(db_path, steps=1000, quick=True)["runs"]) == S.QUICK_CURVE_RUNS


def test_plots_render(alpha, db_path, tmp_path):
    fig, ax = new_figure()
    S.plot_alpha_box(alpha, ax)
    assert len(ax.patches) == 2 * 2  # two boxes per alpha
    assert [t.get_text() for t in ax.get_xticklabels()] == ["0.25", "1"]
    p1 = save_figure(fig, tmp_path / "alpha.png")
    curves = S.learning_curves(db_path, runs=3, steps=2000)
    fig, ax = new_figure()
    S.plot_learning_curves(curves, ax)
    labels = ax.get_legend_handles_labels()[1]
    assert sum(lab.startswith("run ") for lab in labels) == 3 and any("optimum" in lab for lab in labels)
    p3 = save_figure(fig, tmp_path / "lc.png")
    for p in (p1, p3):
        assert p.stat().st_size > 5000


def test_cli_quick_json_and_files(db_path, tmp_path, capsys):
    out_dir = tmp_path / "studies"
    code = qlab.analysis.cli.run(
        ["studies", "--db", str(db_path), "--quick", "--steps", "5000", "--out", str(out_dir), "--json"]
    )
    captured = capsys.readouterr()
    assert code == 0, captured.err
    out = json.loads(captured.out)
    assert set(out) == {"alpha", "curves"} and all_finite(out)
    for name in ("studies-alpha.png", "studies-curves.png"):
        assert (out_dir / name).stat().st_size > 5000
    assert json.loads((out_dir / "studies.json").read_text()) == out


def test_cli_one_study_human_output(db_path, capsys):
    code = qlab.analysis.cli.run(["studies", "alpha", "--db", str(db_path), "--runs", "2", "--steps", "4000"])
    captured = capsys.readouterr()
    assert code == 0, captured.err
    assert captured.out.count("alpha 0") == 3 and "alpha 1 " in captured.out
    assert "two-mode" not in captured.out


def test_cli_bad_input_is_one_line(db_path, tmp_path):
    assert_one_line_error(run_cli("studies", "--runs", "0", prog="qlab.analysis.cli"))
    assert_one_line_error(run_cli("studies", "curves", "--db", tmp_path / "none.h5", prog="qlab.analysis.cli"))
    assert_one_line_error(run_cli("studies", "alpha", "--db", db_path, "--threshold", "-1", prog="qlab.analysis.cli"))
