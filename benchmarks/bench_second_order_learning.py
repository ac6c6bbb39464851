"""Learning on the history-aware MDP against the papers' first-order MDP, on every shipped database.

For each shipped database (reward rx; the starfish also ry), ``qlab learn``'s session runs at the
robot's learning defaults on the first-order MDP (state = posture) and on the history-aware MDP
(state = previous and current posture, rewarded by the database's measured triples where it has
them; ``qlab learn --history``) with S times the steps (S times the states). Printed: the
learned consensus form and its travel per step (the MDP's own physical reward), the exact optimum
of each MDP, the step at which all runs converged, and whether the two learned forms agree.

    python benchmarks/bench_second_order_learning.py          # about a minute
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def main(argv=None) -> int:
    from qlab.formats import reward_db
    from qlab.formats.catalog import shipped
    from qlab.offline.evaluation import format_form
    from qlab.offline.mdp import TabularMDP
    from qlab.offline.session import LearningSession

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    rows = []
    for entry in shipped():
        db = reward_db.read(ROOT / "databases" / f"{entry.name}.h5")
        for reward in ("rx", "ry") if entry.robot == "starfish" else ("rx",):
            first = LearningSession(db, reward).run()
            mdp2 = TabularMDP.second_order(db, reward)
            second = LearningSession(mdp2, reward, steps=first.steps * db.n_states, eval_every=100 * db.n_states).run()
            so = db.second_order
            rows.append(
                {
                    "database": entry.name,
                    "reward": reward,
                    "triples": 0 if so is None else len(so.lookup),
                    "first_form": format_form(first.consensus_form),
                    "first_mm": first.consensus_mean,
                    "first_optimum": format_form(first.optimum.states),
                    "first_steps": first.steps,
                    "first_converged": first.converged_step,
                    "second_form": format_form(second.consensus_form),
                    "second_mm": second.consensus_mean,
                    "second_optimum": format_form(second.optimum.states),
                    "second_optimum_mm": second.optimum.mean,
                    "second_steps": second.steps,
                    "second_converged": second.converged_step,
                }
            )
            r = rows[-1]
            r["same_form"] = r["first_form"] == r["second_form"]
            print(f"  {entry.name} {reward}: {r['first_form']} / {r['second_form']}", file=sys.stderr)
    if args.json:
        print(json.dumps(rows, indent=1))
        return 0
    print(
        "| database | reward | measured triples | first-order learned (mm/step) | history-aware learned (mm/step) "
        "| history-aware optimum | same form | converged (first / history-aware, steps) |"
    )
    print("|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(
            f"| {r['database']} | {r['reward']} | {r['triples']} | {r['first_form']} ({r['first_mm']:.2f}) | "
            f"{r['second_form']} ({r['second_mm']:.2f}) | {r['second_optimum']} ({r['second_optimum_mm']:.2f}) | "
            f"{'yes' if r['same_form'] else 'no'} | {r['first_converged']} of {r['first_steps']:,} / "
            f"{r['second_converged']} of {r['second_steps']:,} |"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
