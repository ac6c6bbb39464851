"""The slopes study (seed 001, 4.3): forms per terrain replayed on every terrain."""

from __future__ import annotations

import json

import numpy as np
import pytest
from qlab.analysis.slopes import judge, learn_form, plot_slopes, slopes_study, slopes_table_rows
from qlab.analysis.style import new_figure, save_figure
from qlab.errors import QlabError

from tests.conftest import REPO, assert_one_line_error, run_cli

DATABASES = REPO / "databases"
TERRAINS = ("flat", "uphill", "downhill")


@pytest.fixture(scope="module")
def study():
    return slopes_study(DATABASES, runs=3, seed=0)


def test_study_is_complete_and_consistent(study):
    json.dumps(study, allow_nan=False)
    assert study["terrains"] == list(TERRAINS)
    lr = study["learning"]
    assert (lr["alpha"], lr["gamma"], lr["policy"], lr["runs"]) == (0.9, 0.8, "random", 3)
    for ft in TERRAINS:
        assert study["forms"][ft]["terrain"] == ft
        n_form = len(study["forms"][ft]["motion_form"])
        whole = -(-20 // n_form) * n_form  # at least 20 steps, rounded up to whole cycles
        for rt in TERRAINS:
            cell = study["table"][ft][rt]
            assert len(cell["cumulative_mm"]) == whole + 1 and cell["cumulative_mm"][0] == 0.0
            assert cell["travel_mm"] == pytest.approx(cell["cumulative_mm"][-1])
            assert cell["mm_per_step"] == pytest.approx(cell["travel_mm"] / whole)
            assert cell["completed_steps"] == whole
    assert study["verdicts"] == judge(study["table"], TERRAINS)
    assert study["all_own_best"] == all(v["own_form_best"] for v in study["verdicts"].values())


def test_replay_on_the_own_terrain_matches_its_database_roughly(study):
    # the database predicted the form's travel on its own terrain; PyBullet should agree within 25%
    # (a form that does not travel, such as standing still, must stand still in PyBullet too)
    for t in TERRAINS:
        cell = study["table"][t][t]
        if abs(cell["predicted_mm_per_step"]) < 1.0:
            assert abs(cell["mm_per_step"]) < 1.0, t
        else:
            assert cell["mm_per_step"] == pytest.approx(cell["predicted_mm_per_step"], rel=0.25), t


def test_forms_match_qlab_learn():
    proc = run_cli("learn", DATABASES / "caterpillar-uphill.h5", "--json")
    assert proc.returncode == 0, proc.stderr
    form = learn_form(DATABASES / "caterpillar-uphill.h5", runs=3, seed=0)
    assert list(form.motion_form) == json.loads(proc.stdout)["motion_form"]
    assert form.mm_per_step == pytest.approx(json.loads(proc.stdout)["mm_per_step"])


def test_judge_on_hand_made_tables():
    def table(speeds):
        return {
            ft: {rt: {"mm_per_step": speeds[i][j]} for j, rt in enumerate(TERRAINS)} for i, ft in enumerate(TERRAINS)
        }

    v = judge(table([[3, 2, 1], [2, 2, 1], [1, -1, 5]]), TERRAINS)  # rows: forms, columns: replay terrains
    assert v["flat"]["own_form_best"] and v["downhill"]["own_form_best"]
    assert v["uphill"]["own_form_best"]  # a tie with another form counts as best
    assert v["uphill"]["margin_mm_per_step"] == 0
    v = judge(table([[3, 4, 1], [2, 2, 1], [1, -1, 5]]), TERRAINS)
    assert not v["uphill"]["own_form_best"] and v["uphill"]["best_form_terrain"] == "flat"
    assert v["uphill"]["margin_mm_per_step"] == pytest.approx(-2)


def test_table_rows(study):
    rows = slopes_table_rows(study)
    assert [r["form_terrain"] for r in rows] == list(TERRAINS)
    assert rows[1]["type"] == "ascending"
    assert rows[2]["uphill_travel_mm"] == study["table"]["downhill"]["uphill"]["travel_mm"]


def test_plot(study, tmp_path):
    fig, axes = new_figure(12, 4, ncols=3, sharey=True)
    plot_slopes(study, axes)
    for ax in np.ravel(axes):
        assert len(ax.get_legend().get_texts()) == 3
    save_figure(fig, tmp_path / "slopes.png")
    assert (tmp_path / "slopes.png").stat().st_size > 1000
    fig, axes = new_figure(8, 4, ncols=2)
    with pytest.raises(QlabError):
        plot_slopes(study, axes)


def test_missing_database_folder_or_file_is_one_line(tmp_path):
    assert_one_line_error(run_cli("slopes", "--db-dir", tmp_path / "nope", prog="qlab.analysis.cli"))
    assert_one_line_error(run_cli("slopes", "--db-dir", tmp_path, prog="qlab.analysis.cli"))
    with pytest.raises(QlabError, match="caterpillar-flat.h5"):
        slopes_study(tmp_path)


def test_cli_smoke(tmp_path):
    png = tmp_path / "s.png"
    proc = run_cli(
        "slopes", "--db-dir", DATABASES, "--runs", "1", "--steps", "3000", "--transitions", "3",
        "--figure", png, "--json", prog="qlab.analysis.cli",
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    assert set(out["verdicts"]) == set(TERRAINS) and png.exists()
    n = len(out["forms"]["flat"]["motion_form"])
    assert len(out["table"]["flat"]["uphill"]["cumulative_mm"]) == -(-3 // n) * n + 1  # whole cycles, >= 3 steps
