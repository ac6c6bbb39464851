"""On-line vs off-line learning: the same Q-learning on PyBullet and on the reward database.

Seed 001, 3.3 argues that learning on a reward database beats learning with a robotic
simulator because the simulator must compute every interaction at every learning step. This
benchmark runs the same random-policy Q-learning (alpha, gamma of the paper for the robot,
the same random stream) for N steps three ways in one process: against the on-line PyBullet
environment (every step executes the transition), against the database environment through
the same Python loop, and in the compiled off-line loop. It reports the wall-time ratios and
the break-even number of learning runs against the cost of building the database, estimated as
S^2 x repeats x the measured on-line time per transition (the builder executes each transition
once per repeat; settling and checkpoints are not counted, so the estimate is a lower bound).

    python benchmarks/bench_online_vs_offline.py [--db databases/caterpillar-flat.h5] [--steps 10000]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
from qlab.formats import reward_db
from qlab.offline.envs import DatabaseEnv, q_learning_env
from qlab.offline.evaluation import form_mean, greedy_actions, motion_form
from qlab.offline.learners import LearnerConfig, learn
from qlab.sim.envs import OnlineEnv


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--db", default="databases/caterpillar-flat.h5", help="reward database")
    ap.add_argument("--steps", type=int, default=10_000, help="learning steps")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()

    db = reward_db.read(args.db)
    d = db.learning.as_dict()
    cfg = LearnerConfig(alpha=d["alpha"], gamma=d["gamma"], policy="random")
    denv = DatabaseEnv(db, "rx")
    mdp = denv.mdp
    learn(mdp, cfg, [0], steps=10, eval_every=0)  # compile / load the cache

    t0 = time.perf_counter()
    run = learn(mdp, cfg, [args.seed], steps=args.steps, eval_every=0)[0]
    t_compiled = time.perf_counter() - t0
    q_db, t_db_env = q_learning_env(denv, cfg, steps=args.steps, seed=args.seed)
    same = np.array_equal(q_db, run.q)

    oenv = OnlineEnv(db.robot, db.terrain, db=db, reward="rx")
    try:
        q_on, t_online = q_learning_env(oenv, cfg, steps=args.steps, seed=args.seed)
    finally:
        oenv.close()

    s, r = db.n_states, db.n_repeats
    per_transition = t_online / args.steps
    t_build = s * s * r * per_transition
    g_off, g_on = greedy_actions(mdp, run.q), greedy_actions(mdp, q_on)
    print(f"database: {Path(args.db).name} ({db.robot}, {db.terrain}), {s} postures, {r} repeats")
    print(f"learning: random policy, alpha {cfg.alpha}, gamma {cfg.gamma}, {args.steps} steps")
    print(f"on-line PyBullet env (Python loop): {t_online:10.3f} s  ({per_transition * 1e3:.2f} ms/step)")
    print(f"database env (same Python loop):    {t_db_env:10.3f} s  (Q identical to compiled: {same})")
    print(f"compiled off-line loop:             {t_compiled:10.6f} s")
    print(f"ratio on-line / database env:       {t_online / t_db_env:10.1f}x")
    print(f"ratio on-line / compiled off-line:  {t_online / t_compiled:10.0f}x")
    print(f"database build estimate: {s}^2 x {r} repeats x {per_transition * 1e3:.2f} ms = {t_build:.0f} s")
    print(f"break-even learning runs (build / (on-line - compiled per run)): {t_build / (t_online - t_compiled):.1f}")
    print(f"result off-line: form {motion_form(mdp, g_off)} {form_mean(mdp, g_off):.3f} mm/step (db)")
    print(f"result on-line:  form {motion_form(mdp, g_on)} {form_mean(mdp, g_on):.3f} mm/step (db)")


if __name__ == "__main__":
    main()
