"""``qlab-analyze forms SOURCE``: motion forms during learning ([Hara] 4.2-4.3, Fig. 7-8)."""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

from qlab.cli import args as A
from qlab.errors import QlabError

EXAMPLE = """\
example:
  qlab learn caterpillar-flat --out runs.h5
  qlab-analyze forms runs.h5 --out figs/
  qlab-analyze forms caterpillar-flat --runs 20 --until 5000 --json

SOURCE is a results file of 'qlab learn --out' or a reward database. Given a database, the
runs are learned here first with the paper's parameters for its robot (random action policy;
caterpillar alpha 0.9, gamma 0.8, 10000 steps), evaluated every 100 steps; run i uses child i
of --seed, exactly as 'qlab learn' does, so both give the same runs.

The greedy motion form (cycle of the greedy policy from the start posture) is read at every
evaluation point (step 0, the untrained table, is skipped); forms are named Type A, B, ... by
first appearance (--order run: run 0 first, then run 1, ...; --order step: earliest step in any
run). Reported: each run's changes and final form, every form's frequency (runs and evaluation
points where it was greedy), and the effective action of the learned form (--cycle to choose
another): each step's mean travel from the database and its share of the travel per cycle.
The effective action needs the database: given as SOURCE, with --db, or found by the results
file's database name beside the results file or in ./databases/ (used only if the recorded
final forms have the recorded travel in it, so a rebuilt database is not mistaken for it).

--out DIR writes forms-timeline.png (run --run, Fig. 8), forms-runs.png (every run stacked),
forms-frequency.png, forms-strip.png (pictures of the form's postures, Fig. 7) and forms.json.
--json prints the same JSON object: source, mdp, unit, runs, points, names, frequency,
final_forms, changes, timeline, form, effective (null without a database), figures.
"""


def register(subparsers) -> None:
    """Add the ``forms`` verb."""
    p = subparsers.add_parser(
        "forms",
        help="motion forms during learning: history, Type A/B/... names, frequency, effective action",
        description=(
            "Watch the greedy motion form during learning ([Hara] 4.2): which forms appear and "
            "disappear, how often each is greedy across runs, and which step of the learned form "
            "carries its travel."
        ),
        epilog=EXAMPLE,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument(
        "source", metavar="SOURCE", help="results file (qlab learn --out), or a reward database by name or path"
    )
    p.add_argument(
        "--db", type=A.database, help="reward database of a results file (for effective actions and pictures)"
    )
    p.add_argument("--until", type=int, help="last learning step to read ([Hara]: 5000; default: all)")
    p.add_argument("--every", type=int, help="read every this many steps (default: every recorded point)")
    p.add_argument("--order", choices=("run", "step"), default="run", help="naming order (default run)")
    p.add_argument("--run", type=int, default=0, help="run drawn in forms-timeline.png (default 0)")
    p.add_argument(
        "--cycle", dest="form", help="motion form to analyse, e.g. 2,14,20 (default: the final form most runs reach)"
    )
    p.add_argument("--top", type=int, default=10, help="forms listed in the frequency table (default 10)")
    p.add_argument("--runs", type=int, help="database SOURCE: runs to learn (default 3)")
    p.add_argument("--steps", type=int, help="database SOURCE: learning steps per run (default: paper's)")
    A.add_seed(p, "learning on a database SOURCE")
    p.add_argument("--out", help="folder for the figures and forms.json")
    A.add_json(p)
    p.set_defaults(func=run)


def _file_format(path: Path) -> str:
    from qlab.formats import h5io

    with h5io.open_hdf5(path, "reward database or learning results") as f:
        return str(f.attrs.get("format", ""))


def _parse_form(text: str) -> tuple[int, ...]:
    try:
        form = tuple(int(x) for x in text.replace("-", ",").split(",") if x.strip())
    except ValueError:
        raise QlabError(f"--cycle must be posture ids separated by commas, e.g. 2,14,20; got {text!r}") from None
    if not form:
        raise QlabError("--cycle needs at least one posture id")
    return form


def _find_db(results_path: Path, name: str) -> Path | None:
    if not name:
        return None
    for folder in (results_path.parent, Path("databases")):
        cand = folder / Path(name).name
        if cand.is_file():
            return cand
    return None


def run(args) -> int:
    """Read or learn the runs, analyse their motion forms, print and save."""
    from qlab.analysis import forms as F
    from qlab.formats import reward_db
    from qlab.formats.results import FORMAT as RESULTS_FORMAT
    from qlab.formats.results import read_results

    for name in ("until", "every", "runs", "steps", "top"):
        v = getattr(args, name)
        if v is not None and v <= 0:
            raise QlabError(f"--{name} must be > 0, got {v}")
    if args.seed < 0:
        raise QlabError(f"--seed must be >= 0, got {args.seed}")
    if args.run < 0:
        raise QlabError(f"--run must be >= 0, got {args.run}")
    src = Path(args.source)
    if not src.is_file():
        from qlab.formats.catalog import find_database

        src = find_database(args.source, db_dir=args.db_dir)  # a database by name
    fmt = _file_format(src)
    db = None
    if fmt == reward_db.FORMAT:
        db, mdp, histories = F.learn_histories(
            src, 3 if args.runs is None else args.runs, args.seed, steps=args.steps, until=args.until, every=args.every
        )
        mdp_name = mdp.name
    elif fmt == RESULTS_FORMAT:
        res = read_results(src)
        histories = F.form_history(res, until=args.until, every=args.every)
        mdp_name = str(res.attrs.get("mdp", ""))
        measure = _measure(mdp_name)
        if args.db:
            db = reward_db.read(args.db)
            if not _matches(db, res, measure):
                raise QlabError(f"{args.db} is not the database these runs learned on (their forms' travel differs)")
        else:
            found = _find_db(src, str(res.config.get("database", "")))
            db = reward_db.read(found) if found is not None else None
            if db is not None and not _matches(db, res, measure):
                db = None  # same name, other contents: do not report its numbers
    else:
        raise QlabError(f"{src}: neither a results file nor a reward database (format {fmt!r})")
    if args.run >= len(histories):
        raise QlabError(f"--run {args.run} is out of range: the source has {len(histories)} runs")

    from qlab.analysis.report.evidence import canon
    from qlab.paper import HARA_RESULTS

    robot = db.robot if db is not None else mdp_name.split(":")[0].rsplit("-", 1)[0]  # "<robot>-<terrain>:<reward>"
    reserved = {canon(HARA_RESULTS["type_d_form"]): F.PAPER_LETTER} if robot == "caterpillar" else None
    names = F.name_forms(histories, order=args.order, reserved=reserved)
    summary = F.history_summary(histories, names)
    stats = F.form_frequency(histories, names)
    if args.form is not None:  # an empty --cycle is an error, not the default
        form = _parse_form(args.form)
    else:
        form = max(stats, key=lambda s: (s.final_runs, s.mean)).form
    effective = F.effective_actions(db, form, measure=_measure(mdp_name)) if db is not None else None

    figures = []
    if args.out:
        figures = _figures(Path(args.out), histories, names, stats, args.run, db, form, effective)
    unit = summary["unit"]
    out = {
        "source": src.name,
        "mdp": mdp_name,
        "until": args.until,
        "every": args.every,
        "order": args.order,
        **summary,
        "form": list(form),
        "form_name": names.get(form),
        "effective": effective.to_dict() if effective else None,
        "figures": [p.name for p in figures],
    }
    _check_finite(out)
    if args.out:
        path = Path(args.out) / "forms.json"
        from qlab.formats.h5io import write_bytes_atomic  # one-line error on a read-only or full disk

        write_bytes_atomic(path, json.dumps(out, indent=1).encode(), suffix=".json")
        figures.append(path)
    if args.json:
        print(json.dumps(out))
        return 0
    _print(src, mdp_name, unit, histories, names, stats, args, form, effective, figures)
    return 0


def _matches(db, res, measure: str) -> bool:
    """Whether every run's final form has, in ``db``, the travel per step the results file recorded."""
    from qlab.analysis.forms import form_travels

    try:
        for rec in res.runs:
            mean = sum(form_travels(db, rec.motion_form, measure)) / len(rec.motion_form)
            if abs(mean - rec.mean) > 1e-9 * max(1.0, abs(rec.mean)):
                return False
    except QlabError:
        return False
    return True


def _measure(mdp_name: str) -> str:
    reward = mdp_name.rsplit(":", 1)[-1] if ":" in mdp_name else "rx"
    from qlab.units import REWARD_MEASURE

    return REWARD_MEASURE.get(reward, "dx")


def _check_finite(obj) -> None:
    if isinstance(obj, float) and not math.isfinite(obj):
        raise QlabError("a motion-form summary number is not finite")
    if isinstance(obj, dict):
        for v in obj.values():
            _check_finite(v)
    elif isinstance(obj, list | tuple):
        for v in obj:
            _check_finite(v)


def _figures(out: Path, histories, names, stats, run_index, db, form, effective) -> list[Path]:
    from qlab.analysis import forms as F
    from qlab.analysis.style import new_figure, save_figure

    if out.exists() and not out.is_dir():
        raise QlabError(f"--out {out} is a file, not a folder")
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    h = histories[run_index]
    shown, n_other = F.timeline_rows(h, names)
    fig, ax = new_figure(8.0, 1.2 + 0.26 * (len(shown) + (1 if n_other else 0)))
    F.plot_timeline(h, names, ax)
    paths.append(save_figure(fig, out / "forms-timeline.png"))
    fig, ax = new_figure(9.5, 1.3 + 0.35 * max(len(histories), 5))
    F.plot_timeline_runs(histories, names, ax)
    paths.append(save_figure(fig, out / "forms-runs.png"))
    top = min(15, len(stats))
    fig, ax = new_figure(8.0, 1.2 + 0.28 * top)
    F.plot_form_frequency(stats, ax, top=top)
    paths.append(save_figure(fig, out / "forms-frequency.png"))
    if db is not None and effective is not None:
        from qlab.analysis.pictures import form_strip_figure

        travels = [t.travel for t in effective.transitions]
        eff = effective.effective_transition
        name = names.get(form)
        label = f"Type {name}: " if name else ""
        title = (
            f"{db.robot} {db.terrain}, {label}{F.format_form(form)} ({effective.mean:.1f} {effective.unit}/step); "
            f"effective action {eff.source}\u2192{eff.target} ({100 * eff.share:.0f}%)"
        )
        from qlab.sim.replay import database_robot  # the robot stored in the database, user robots too

        fig = form_strip_figure(database_robot(db)[0], form, travels, unit=effective.unit, title=title)
        paths.append(save_figure(fig, out / "forms-strip.png"))
    return paths


def _print(src, mdp_name, unit, histories, names, stats, args, form, effective, figures) -> None:
    from qlab.analysis.forms import format_form

    first, last = histories[0].steps[0], max(h.steps[-1] for h in histories)
    n_pts = sum(len(h.steps) for h in histories)
    print(f"source     {src} ({mdp_name}, {len(histories)} runs, {n_pts} evaluation points, steps {first}..{last})")
    print(f"forms      {len(names)} distinct greedy forms, named by first appearance ({args.order} order)")
    for h in histories:
        changes = sum(a != b for a, b in zip(h.forms, h.forms[1:], strict=False))
        seq = []
        for k, f in enumerate(h.forms):
            if k == 0 or f != h.forms[k - 1]:
                seq.append(names[f])
        shown = " ".join(seq) if len(seq) <= 24 else " ".join(seq[:22]) + " ... " + seq[-1]
        fin = h.final_form
        print(
            f"run {h.run:<6d} {changes} changes: {shown}; final Type {names[fin]} {format_form(fin)} "
            f"({h.mean[-1]:.3f} {unit}/step)"
        )
    print(f"frequency  top {min(args.top, len(stats))} of {len(stats)} forms")
    for s in stats[: args.top]:
        print(
            f"  Type {s.name:<3s} {format_form(s.form):<22s} {s.mean:7.3f} {unit}/step  {s.runs:3d} runs "
            f"{s.points:5d} points ({100 * s.share:5.1f}%)  first at {s.first_step:6d}  final in {s.final_runs}"
        )
    if effective is None:
        print(f"effective  skipped for {format_form(form)}: no database (pass --db)")
    else:
        e = effective.effective_transition
        print(
            f"effective  {format_form(form)}: {e.source}->{e.target} carries {100 * e.share:.1f}% "
            f"({e.travel:+.2f} of {effective.total:.2f} {effective.unit} per cycle, {effective.mean:.3f} per step)"
        )
        for t in effective.transitions:
            step = f"{t.source:>3d} -> {t.target:<3d} {t.travel:+8.2f} {effective.unit} (std {t.std:.2f})"
            print(f"  {step}  {100 * t.share:6.1f}%")
    for p in figures:
        print(f"wrote      {p}")
