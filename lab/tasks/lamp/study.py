"""Learn the lamp's behaviours by one or both methods and judge the result in the scene.

One function behind ``qlab lamp learn`` and the analysis: for each behaviour and method
(``online``: every tick in PyBullet; ``database``: the lamp's reward database), learn with the
same seed, then run the learned Q table greedily in the PyBullet scene from 25 starts over the
posture grid (and a random policy from the same starts) and count how often the scenario ends
in the behaviour's goal posture. With both methods the two learned tables are compared.
"""

from __future__ import annotations

import time
from collections.abc import Sequence

from qlab.errors import QlabError
from qlab.seeding import make_rng
from qlab.tasks.lamp.learning import DEFAULTS, GOAL_STARTS, compare_policies, goal_rate, learn
from qlab.tasks.lamp.rewards import LEARNED

__all__ = ["GOAL_STARTS", "METHODS", "learn_behaviours"]

METHODS = ("online", "database")


def learn_behaviours(
    behaviours: Sequence[str] = LEARNED,
    methods: Sequence[str] = ("database",),
    *,
    scenarios: int = 300,
    alpha: float = DEFAULTS["alpha"],
    seed: int = 0,
    db=None,
    description=None,
    progress: bool = False,
) -> dict:
    """Learn ``behaviours`` by ``methods``, judge them in the scene, compare the methods.

    Args:
        behaviours: "person" and / or "light".
        methods: "online" and / or "database".
        scenarios: learning scenarios per run.
        alpha: learning rate in (0, 1].
        seed: seed of every run (the same for both methods).
        db: a lamp database (default: built here when the database method runs).
        description: the lamp (default: the shipped lamp).
        progress: progress bars on stderr.

    Returns:
        {"database_s", "database_cpu_s": build wall and CPU time (s, 0 if given or unused),
        "behaviours": {b: {method: the run's ``to_dict()`` plus "goal_rate" and
        "random_goal_rate" (fractions of 25 starts in the scene), "comparison" (both methods):
        compare_policies plus
        "online_over_database_wall" and "_cpu" (build included)}}, "q": {b: {method: (1000, 6) Q}}}.
    """
    from qlab.tasks.lamp.backends import DatabaseBackend, SceneBackend, build_database
    from qlab.tasks.lamp.scenarios import database_configurations

    for b in behaviours:
        if b not in LEARNED:
            raise QlabError(f"unknown behaviour {b!r}; learned behaviours: {', '.join(LEARNED)}")
    for m in methods:
        if m not in METHODS:
            raise QlabError(f"unknown method {m!r}; choose one of {', '.join(METHODS)}")
    db_s = db_cpu = 0.0
    if "database" in methods and db is None:
        t0, c0 = time.perf_counter(), time.process_time()
        db = build_database(database_configurations(), seed=seed, description=description, progress=progress)
        db_s, db_cpu = time.perf_counter() - t0, time.process_time() - c0
    out = {"database_s": db_s, "database_cpu_s": db_cpu, "behaviours": {}, "q": {}}
    judge = SceneBackend(noise_rng=make_rng(seed + 7), description=description)
    try:
        for b in behaviours:
            res, qs = {}, {}
            for m in methods:
                noise = make_rng(seed + 1)
                if m == "online":
                    backend = SceneBackend(noise_rng=noise, description=description)
                else:
                    backend = DatabaseBackend(db, noise_rng=noise)
                try:
                    r = learn(backend, b, scenarios=scenarios, alpha=alpha, seed=seed, progress=progress)
                finally:
                    backend.close()
                d = r.to_dict()
                d["goal_rate"] = goal_rate(judge, b, r.q, GOAL_STARTS, seed=seed)
                d["random_goal_rate"] = goal_rate(judge, b, None, GOAL_STARTS, seed=seed)
                res[m], qs[m] = d, r.q
            if len(methods) == 2:
                res["comparison"] = {
                    **compare_policies(qs["online"], qs["database"]),
                    "online_over_database_wall": res["online"]["wall_s"] / max(1e-9, res["database"]["wall_s"] + db_s),
                    "online_over_database_cpu": res["online"]["cpu_s"] / max(1e-9, res["database"]["cpu_s"] + db_cpu),
                }
            out["behaviours"][b] = res
            out["q"][b] = qs
    finally:
        judge.close()
    return out
