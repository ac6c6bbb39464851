"""Replay against prediction, with the history check beside it: does the averaged table predict the cycles?

For every shipped database, its optimum (Karp's maximum mean cycle of mean dx; for the starfish
also of mean dy), the form Q-learning learns (the consensus of 3 runs at the robot's learning
defaults, seed 0), the history-aware optimum where the database holds measured triples, and for
the uphill caterpillar the cycles 9-14-20 and 4-14-20 are replayed in
PyBullet (``qlab replay``: the database's robot, terrain and physics) over whole cycles of at
least 21 and at least 60 steps. Printed per row: the prediction qlab prints (the database's
means along the cycle), the replayed travel per step, their relative difference, how many of the
cycle's transitions the database's history check flags (predecessor-dependent or two regimes)
and the executions spent (the replay's transitions).

    python benchmarks/bench_history_replay.py            # about 2 minutes on one core
    python benchmarks/bench_history_replay.py --json
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
EXTRA = {"caterpillar-uphill": [(9, 14, 20), (4, 14, 20)]}


def whole(n: int, length: int) -> int:
    """The smallest whole number of cycles of ``length`` steps that is at least ``n`` steps."""
    return -(-n // length) * length


def main(argv=None) -> int:
    from qlab.analysis.report.evidence import best_cycle, learn_forms, tables_of
    from qlab.formats import reward_db
    from qlab.formats.catalog import shipped
    from qlab.sim.replay import replay

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    rows = []
    for entry in shipped():
        db = reward_db.read(ROOT / "databases" / f"{entry.name}.h5")
        t = tables_of(db)
        hist = db.history
        measures = ("dx", "dy") if entry.robot == "starfish" else ("dx",)
        forms = []
        for m in measures:
            forms.append((f"optimum of {m}", m, best_cycle(t, m)[0]))
            learned = learn_forms(t, m, runs=3, seed=0, steps=None)
            forms.append((f"learned on r{m[1]}", m, learned.consensus))
        forms += [("named cycle", "dx", f) for f in EXTRA.get(entry.name, [])]
        if db.second_order is not None:  # the best cycle once the measured triples count
            from qlab.measure.second_order import history_aware_optimum

            form, _, used = history_aware_optimum(db, "dx")
            if used:
                forms.append(("history-aware optimum", "dx", form))
        labels: dict = {}  # one replay per (measure, form); a form that is both says both
        for what, m, form in forms:
            labels.setdefault((m, tuple(form)), []).append(what)
        for (m, form), whats in labels.items():
            what = " = ".join(whats)
            steps = list(zip(form, form[1:] + form[:1], strict=True))
            flagged = set(hist.flagged_transitions(m)) if hist is not None else set()
            for n in (21, 60):
                k = whole(n, len(form))
                res = replay(db, tuple(form), steps=k, along_deg=0.0 if m == "dx" else 90.0)
                got, want = float(res.mm_per_step), float(res.predicted_mm_per_step)
                rows.append(
                    {
                        "database": entry.name,
                        "what": what,
                        "form": "-".join(map(str, form)),
                        "steps": k,
                        "predicted_mm_per_step": want,
                        "replayed_mm_per_step": got,
                        "relative_error": (got - want) / abs(want) if want else math.nan,
                        "flagged_steps": sum(s in flagged for s in steps),
                        "cycle_steps": len(steps),
                        "executions": int(res.completed_steps),
                    }
                )
                print(
                    f"  {entry.name} {what} {rows[-1]['form']} x{k}: {100 * rows[-1]['relative_error']:+.1f} %",
                    file=sys.stderr,
                )
    if args.json:
        print(json.dumps(rows, indent=1))
        return 0
    print(
        "| database | form | steps | predicted mm/step | replayed | difference | flagged steps of the cycle "
        "| executions |"
    )
    print("|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(
            f"| {r['database']} | {r['what']} {r['form']} | {r['steps']} | {r['predicted_mm_per_step']:.2f} | "
            f"{r['replayed_mm_per_step']:.2f} | {100 * r['relative_error']:+.1f} % | {r['flagged_steps']} of "
            f"{r['cycle_steps']} | {r['executions']} |"
        )
    worst = max(abs(r["relative_error"]) for r in rows)
    print(
        f"\nworst |difference|: {100 * worst:.1f} % over {len(rows)} replays "
        f"({sum(r['executions'] for r in rows)} executions)"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
