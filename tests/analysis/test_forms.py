"""Motion forms: extraction from Q tables, history, naming, frequency, effective action, CLI."""

from __future__ import annotations

import json

import numpy as np
import pytest
import qlab.analysis.cli
from qlab.analysis import forms as F
from qlab.analysis.style import new_figure, save_figure
from qlab.errors import QlabError
from qlab.formats import reward_db
from qlab.formats.results import write_results
from qlab.offline.evaluation import evaluate, form_mean, greedy_actions
from qlab.offline.exact import max_mean_cycle
from qlab.offline.learners import LearnerConfig, learn
from qlab.offline.mdp import TabularMDP
from qlab.seeding import spawn

from tests.conftest import assert_one_line_error, run_cli, write_synthetic

N = 6  # postures of the hand-made problem


def posture_mdp(start: int = 0) -> TabularMDP:
    """A database-like MDP: action = target posture, physical = 10 * from + to (mm)."""
    s = np.arange(N)
    return TabularMDP(
        next_state=np.broadcast_to(s, (N, N)).copy(),
        reward=np.zeros((N, N)),
        failure=np.zeros((N, N), bool),
        terminal=np.zeros(N, bool),
        start_states=np.array([start]),
        valid=np.ones((N, N), bool),
        physical=10.0 * s[:, None] + s[None, :],
        unit="mm",
    )


def q_from_edges(edges: dict[int, int], n: int = N) -> np.ndarray:
    """A Q table whose greedy action in state s is edges[s] (others: lowest-id tie at 0)."""
    q = np.zeros((n, n))
    for s, a in edges.items():
        q[s, a] = 1.0
    return q


@pytest.fixture(scope="module")
def db_path(tmp_path_factory):
    return write_synthetic(tmp_path_factory.mktemp("forms") / "caterpillar-flat.h5")


@pytest.fixture(scope="module")
def learned(db_path):
    db = reward_db.read(db_path)
    mdp = TabularMDP.from_database(db)
    runs = learn(mdp, LearnerConfig(alpha=0.9, gamma=0.8), spawn(3, 3), steps=3000, eval_every=100)
    return db, mdp, runs, [evaluate(mdp, r) for r in runs]


@pytest.fixture(scope="module")
def results_path(learned, tmp_path_factory):
    db, mdp, runs, evals = learned
    path = tmp_path_factory.mktemp("res") / "runs.h5"
    return write_results(
        path, mdp=mdp, runs=runs, evaluations=evals, config={"database": "caterpillar-flat.h5"}, optimum=None
    )


# ----------------------------------------------------------------------------- extraction


def test_fixed_point():
    mdp = posture_mdp()
    assert F.greedy_form(mdp, q_from_edges({0: 3, 3: 3})) == (3,)


def test_two_cycle():
    mdp = posture_mdp()
    assert F.greedy_form(mdp, q_from_edges({0: 4, 4: 2, 2: 4})) == (2, 4)


def test_long_cycle_rotated_to_smallest_id():
    mdp = posture_mdp()
    # 0 -> 5 -> 3 -> 1 -> 4 -> 2 -> 3: the transient 0, 5 is not part of the form
    q = q_from_edges({0: 5, 5: 3, 3: 1, 1: 4, 4: 2, 2: 3})
    assert F.greedy_form(mdp, q) == (1, 4, 2, 3)


def test_cycle_through_start_and_every_state():
    mdp = posture_mdp(start=2)
    q = q_from_edges({2: 5, 5: 0, 0: 4, 4: 1, 1: 3, 3: 2})
    assert F.greedy_form(mdp, q) == (0, 4, 1, 3, 2, 5)


def test_ties_go_to_lowest_id():
    mdp = posture_mdp()
    assert F.greedy_form(mdp, np.zeros((N, N))) == (0,)  # untrained table: every row ties
    q = np.zeros((N, N))
    q[0, [5, 2, 4]] = 0.7  # three-way tie from the start: posture 2 wins
    q[2, [1, 3]] = 0.5  # then 1 beats 3
    q[1, 0] = -1.0  # row 1: tie among the remaining zeros -> posture 1 itself
    assert F.greedy_form(mdp, q) == (1,)
    q[1, 2] = 0.1
    assert F.greedy_form(mdp, q) == (1, 2)


def test_final_q_table_matches_recorded_form(learned):
    _, mdp, runs, evals = learned
    for r, e in zip(runs, evals, strict=True):
        assert F.greedy_form(mdp, r.q) == e.final_form


# ----------------------------------------------------------------------------- history


def test_history_sources_agree(learned, results_path):
    _, mdp, runs, evals = learned
    from_file = F.form_history(results_path)
    from_evals = F.form_history(evals)
    from_runs = F.form_history(runs, mdp=mdp)
    assert len(from_file) == 3
    for a, b, c in zip(from_file, from_evals, from_runs, strict=True):
        assert a.steps == b.steps == c.steps
        assert a.forms == b.forms == c.forms
        np.testing.assert_allclose(a.mean, b.mean)
    h = from_file[0]
    assert h.steps[0] == 100 and h.steps[-1] == 3000  # step 0 (the untrained table) skipped
    assert h.unit == "mm"
    json.dumps([x.to_dict() for x in from_file])


def test_history_filters(learned):
    evals = learned[3]
    h = F.form_history(evals, until=1000, every=200, skip_initial=False)[0]
    assert h.steps == (0, 200, 400, 600, 800, 1000)
    assert h.forms[0] == (0,)  # the untrained table's lowest-id walk
    with pytest.raises(QlabError, match="no evaluation point"):
        F.form_history(evals, until=50)  # only step 0, which is skipped
    with pytest.raises(QlabError, match="needs the mdp"):
        F.form_history(learned[2])
    with pytest.raises(QlabError):
        F.form_history([object()])
    with pytest.raises(QlabError, match="until"):
        F.form_history(evals, until=0)


def hist(run: int, steps, forms) -> F.RunForms:
    return F.RunForms(
        run=run,
        seed=str(run),
        steps=tuple(steps),
        forms=tuple(tuple(f) for f in forms),
        mean=tuple(float(sum(f)) for f in forms),
        unit="mm",
    )


HANDMADE = [
    hist(0, [100, 200, 300, 400], [(4, 15), (2, 14, 20), (4, 15), (2, 14, 20)]),
    hist(1, [100, 200, 300, 400], [(3,), (3,), (2, 14, 20), (2, 14, 20)]),
    hist(2, [100, 200, 300, 400], [(1, 7), (4, 15), (4, 15), (4, 15)]),
]


def test_type_names():
    assert [F.type_name(i) for i in (0, 1, 25, 26, 27, 51, 52, 701, 702)] == [
        "A",
        "B",
        "Z",
        "AA",
        "AB",
        "AZ",
        "BA",
        "ZZ",
        "AAA",
    ]
    with pytest.raises(QlabError):
        F.type_name(-1)


def test_naming_by_first_appearance():
    by_run = F.name_forms(HANDMADE)  # "D" is the paper's Type D alone: other forms skip it
    assert by_run == {(4, 15): "A", (2, 14, 20): "B", (3,): "C", (1, 7): "E"}
    assert list(by_run.values()) == ["A", "B", "C", "E"]
    by_step = F.name_forms(HANDMADE, order="step")  # step 100: runs 0, 1, 2; then step 200
    assert by_step == {(4, 15): "A", (3,): "B", (1, 7): "C", (2, 14, 20): "E"}
    caterpillar = F.name_forms(HANDMADE, reserved={(2, 14, 20): "D"})
    assert caterpillar == {(4, 15): "A", (2, 14, 20): "D", (3,): "B", (1, 7): "C"}
    with pytest.raises(QlabError):
        F.name_forms(HANDMADE, order="alphabet")


def test_frequency_counts():
    stats = F.form_frequency(HANDMADE)
    by = {s.form: s for s in stats}
    a, b = by[(4, 15)], by[(2, 14, 20)]
    assert (a.name, a.runs, a.points, a.first_step, a.final_runs) == ("A", 2, 5, 100, 1)
    assert (b.name, b.runs, b.points, b.first_step, b.final_runs) == ("B", 2, 4, 200, 2)
    assert (by[(3,)].points, by[(3,)].runs, by[(3,)].final_runs) == (2, 1, 0)
    assert by[(1, 7)].points == 1
    assert sum(s.points for s in stats) == 12
    assert sum(s.share for s in stats) == pytest.approx(1.0)
    assert [s.form for s in stats] == [(4, 15), (2, 14, 20), (3,), (1, 7)]  # most points first
    assert b.mean == pytest.approx(36.0)
    summary = F.history_summary(HANDMADE)
    assert summary["changes"] == [3, 1, 1]
    assert summary["timeline"][1]["names"] == ["C", "C", "B", "B"]
    assert [f["name"] for f in summary["final_forms"]] == ["B", "B", "A"]
    json.dumps(summary)
    with pytest.raises(QlabError, match="no name"):
        F.form_frequency(HANDMADE, {(4, 15): "A"})


# ----------------------------------------------------------------------------- effective action


def test_effective_actions(learned):
    db, mdp, _, evals = learned
    form = evals[0].final_form
    eff = F.effective_actions(db, form)
    assert sum(t.share for t in eff.transitions) == pytest.approx(1.0)
    assert len(eff.transitions) == len(form)
    for i, t in enumerate(eff.transitions):
        assert (t.source, t.target) == (form[i], form[(i + 1) % len(form)])
        assert t.travel == pytest.approx(db.mean["dx"][t.source, t.target])
    assert eff.mean == pytest.approx(evals[0].final_mean)
    assert eff.effective_transition.share == max(t.share for t in eff.transitions)
    assert F.form_travels(db, form) == tuple(t.travel for t in eff.transitions)
    json.dumps(eff.to_dict())


def test_effective_action_of_the_planted_optimum(db_path):
    db = reward_db.read(db_path)
    best = max_mean_cycle(TabularMDP.from_database(db))
    eff = F.effective_actions(db_path, best.states)
    assert eff.mean == pytest.approx(best.mean)
    travels = [db.mean["dx"][s, best.states[(i + 1) % len(best.states)]] for i, s in enumerate(best.states)]
    assert eff.effective == int(np.argmax(travels))


def test_effective_action_errors(learned):
    db = learned[0]
    with pytest.raises(QlabError, match="not in this"):
        F.effective_actions(db, (2, 99))
    with pytest.raises(QlabError, match="unknown measure"):
        F.effective_actions(db, (2, 14), measure="dz")
    with pytest.raises(QlabError, match="at least one"):
        F.effective_actions(db, ())


def test_effective_action_zero_travel_is_refused(tmp_path):
    from tests.conftest import synthetic_samples, write_samples

    postures, samples = synthetic_samples()
    for key in ("dx", "dy", "dyaw"):
        samples[key][:, 12, 12] = 0.0
    path = write_samples(tmp_path / "zero.h5", postures, samples)
    with pytest.raises(QlabError, match="travels nothing"):
        F.effective_actions(path, (12,))


def test_greedy_mean_matches_lab(learned):
    _, mdp, runs, evals = learned
    g = greedy_actions(mdp, runs[1].q)
    assert form_mean(mdp, g) == pytest.approx(evals[1].final_mean)


# ----------------------------------------------------------------------------- plots and CLI


def test_plots_render(tmp_path):
    names = F.name_forms(HANDMADE)
    fig, ax = new_figure()
    F.plot_timeline(HANDMADE[0], names, ax)
    assert [t.get_text() for t in ax.get_yticklabels()][0].startswith("Type A")
    assert len(ax.get_yticklabels()) == 2  # run 0 visits two forms
    p1 = save_figure(fig, tmp_path / "t.png")
    fig, ax = new_figure()
    F.plot_timeline_runs(HANDMADE, names, ax, top=2)
    assert len(ax.get_legend().get_texts()) == 3  # 2 coloured forms + "2 other forms"
    p2 = save_figure(fig, tmp_path / "r.png")
    fig, ax = new_figure()
    F.plot_form_frequency(F.form_frequency(HANDMADE, names), ax)
    p3 = save_figure(fig, tmp_path / "f.png")
    for p in (p1, p2, p3):
        assert p.stat().st_size > 5000


def test_cli_results_file(results_path, db_path, tmp_path, capsys):
    out_dir = tmp_path / "figs"
    code = qlab.analysis.cli.run(["forms", str(results_path), "--db", str(db_path), "--out", str(out_dir), "--json"])
    captured = capsys.readouterr()
    assert code == 0, captured.err
    out = json.loads(captured.out)
    assert out["runs"] == 3 and out["unit"] == "mm"
    assert out["effective"] is not None
    assert sum(t["share"] for t in out["effective"]["transitions"]) == pytest.approx(1.0)
    assert sum(s["points"] for s in out["frequency"]) == out["points"]
    names = {tuple(n["form"]): n["name"] for n in out["names"]}
    assert out["form_name"] == names[tuple(out["form"])]
    for name in ("forms-timeline.png", "forms-runs.png", "forms-frequency.png", "forms-strip.png", "forms.json"):
        assert (out_dir / name).stat().st_size > 0
    assert json.loads((out_dir / "forms.json").read_text()) == out


def test_cli_database_source_learns_like_qlab_learn(db_path, results_path, capsys):
    code = qlab.analysis.cli.run(["forms", str(db_path), "--runs", "3", "--steps", "3000", "--seed", "3", "--json"])
    captured = capsys.readouterr()
    assert code == 0, captured.err
    out = json.loads(captured.out)
    hist = F.form_history(results_path)  # the caterpillar's: its Type D is named D
    from_file = F.history_summary(hist, F.name_forms(hist, reserved={(2, 14, 20): "D"}))
    assert out["timeline"] == from_file["timeline"]  # same seeds, same runs


def test_cli_human_output_and_missing_db(results_path, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)  # no ./databases/ here
    lonely = tmp_path / "elsewhere.h5"
    lonely.write_bytes(results_path.read_bytes())
    code = qlab.analysis.cli.run(["forms", str(lonely), "--until", "2000"])
    captured = capsys.readouterr()
    assert code == 0, captured.err
    assert "frequency" in captured.out and "Type A" in captured.out
    assert "no database" in captured.out


def test_cli_refuses_a_different_database(results_path, tmp_path, capsys):
    other = write_synthetic(tmp_path / "other.h5", seed=1)
    code = qlab.analysis.cli.run(["forms", str(results_path), "--db", str(other)])
    assert code == 1
    assert "not the database" in capsys.readouterr().err


def test_cli_bad_input_is_one_line(results_path, tmp_path):
    junk = tmp_path / "junk.h5"
    junk.write_text("not hdf5")
    assert_one_line_error(run_cli("forms", junk, prog="qlab.analysis.cli"))
    assert_one_line_error(run_cli("forms", results_path, "--run", "7", prog="qlab.analysis.cli"))
    assert_one_line_error(run_cli("forms", results_path, "--cycle", "2,x", prog="qlab.analysis.cli"))
    assert_one_line_error(run_cli("forms", tmp_path / "missing.h5", prog="qlab.analysis.cli"))


def test_learn_histories_are_qlab_learns_runs(db_path, results_path):
    _, mdp, histories = F.learn_histories(db_path, 3, 3, steps=3000)
    assert [h.forms for h in histories] == [h.forms for h in F.form_history(results_path)]
    assert mdp.name == "caterpillar-flat:rx"


def test_forms_study_one_call(db_path):
    out = F.forms_study(db_path, runs=4, seed=1, steps=3000, until=2000)
    json.dumps(out)
    assert out["runs"] == 4 and out["last_step"] == 2000 and out["first_step"] == 100
    assert out["form_name"] == {tuple(n["form"]): n["name"] for n in out["names"]}[tuple(out["form"])]
    finals = [tuple(f["form"]) for f in out["final_forms"]]
    assert finals.count(tuple(out["form"])) == max(finals.count(f) for f in finals)
    assert sum(t["share"] for t in out["effective"]["transitions"]) == pytest.approx(1.0)
    assert out["effective"]["mean"] <= out["optimum"]["mean"] + 1e-9
    assert F.forms_study(db_path, steps=1000, quick=True)["runs"] == 3


def test_timeline_rows_cap_keeps_the_final_form():
    forms = [(k,) for k in range(10)] * 2 + [(3,)] * 5 + [(7,)] * 3 + [(9,)]
    h = hist(0, range(100, 100 * (len(forms) + 1), 100), forms)
    names = F.name_forms([h])
    shown, other = F.timeline_rows(h, names, max_rows=3)
    assert shown == [(3,), (7,), (9,)] and other == 7  # two longest held + the final one
    assert F.timeline_rows(h, names, max_rows=50) == (sorted(set(forms), key=list(names).index), 0)
    fig, ax = new_figure()
    F.plot_timeline(h, names, ax, max_rows=3)
    assert [t.get_text() for t in ax.get_yticklabels()][0] == "7 other forms"
    assert len(ax.get_yticklabels()) == 4
