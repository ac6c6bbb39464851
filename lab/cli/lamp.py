"""``qlab lamp build|learn|sweep|run``: the lamp robot of [Lamp robot], its behaviours and subsumption."""

from __future__ import annotations

import argparse
import json
import math
import sys

from qlab.cli import args as A
from qlab.cli.args import count
from qlab.errors import QlabError

EXAMPLE = """\
examples:
  qlab lamp learn --behaviour person --method both --scenarios 300
  qlab lamp learn --behaviour all --out lamp-q.npz
  qlab lamp sweep --seeds 20 --json
  qlab lamp run --q lamp-q.npz --gif lamp.gif
  qlab lamp build --out lamp-db.npz

The lamp of [Lamp robot]: a shoulder and a head servo (0-180 deg), an ultrasonic sensor
(3 cm - 3 m) and a light. State: each servo and the distance in 10 bins (1000 states);
actions: a servo up / down by one bin, light on / off; rewards: the paper's Table 2 in the
reading the lamp documentation gives. Learning: alpha 0.5, gamma 0.5, epsilon 0.1.
"""

LEARN_EXAMPLE = """\
examples:
  qlab lamp learn --behaviour person --method both --scenarios 300
  qlab lamp learn --behaviour all --method database --scenarios 1000 --out lamp-q.npz --json

--method online runs every tick in PyBullet, as the paper did; --method database builds the
lamp's reward database (every posture x action executed in the scene, the sonar read at every
posture) and learns off-line from it; --method both runs the two side by side with the same
seed and compares the learned behaviours in the scene.
"""

SWEEP_EXAMPLE = """\
examples:
  qlab lamp sweep --seeds 20
  qlab lamp sweep --behaviour light --alphas 0.25,0.5,0.75,1.0 --seeds 10 --max-scenarios 600 --json

Scenarios until the perturbation of the accumulated Q table stays under the threshold 20
scenarios in a row, per learning rate and seed ([Lamp robot] Fig. 10), learned on the
lamp's reward database.
"""

RUN_EXAMPLE = """\
examples:
  qlab lamp run --gif lamp.gif
  qlab lamp run --q lamp-q.npz --json

The scripted scene: nobody (Ready); a person walks in from 3 m (person approaching from 2 m),
stops at 50 cm; an object is set down 20 cm in front of the lamp (light on the desk); the stop
switch is pressed for 2 s; the object is taken away. One line per tick: the winning layer, its
action, the sonar reading (cm), the servo angles and the light. Without --q the two behaviours
are first learned on the lamp's reward database (2000 scenarios each, about 10 s).
"""

RUN_LEARNING_SCENARIOS = 2000  # enough for both greedy behaviours to reach their goal from every start (docs/lamp.md)

BUILD_EXAMPLE = """\
example:
  qlab lamp build --out lamp-db.npz --repeats 10

Executes every (posture, action) of the lamp in the PyBullet scene (600 ticks) and reads the
sonar at every posture in every scene configuration of the learning scenarios, --repeats
times with the sensor's noise; learn from it with 'qlab lamp learn --db lamp-db.npz'.
"""


def _parser(sub, name, help_, description, epilog):
    return sub.add_parser(
        name, help=help_, description=description, epilog=epilog, formatter_class=argparse.RawDescriptionHelpFormatter
    )


def register(subparsers) -> None:
    """Add the ``lamp`` verb family."""
    from qlab.paper import LAMP_PARAMS

    p = _parser(
        subparsers,
        "lamp",
        "the lamp robot of [Lamp robot]: learn its behaviours, sweep the learning rate, run them under subsumption",
        "The lamp robot of [Lamp robot] in PyBullet: learn its two behaviours by Q-learning (on-line or from "
        "its reward database), sweep the learning rate (Fig. 10), run them under the subsumption coordinator.",
        EXAMPLE,
    )
    sub = p.add_subparsers(dest="lamp_verb", metavar="ACTION", parser_class=type(p))
    p.set_defaults(func=lambda args: _no_action(p))

    def lamp_option(q) -> None:
        q.add_argument(
            "--lamp", help="another lamp: its name (qlab list), folder or robot.toml (default: the shipped lamp)"
        )

    def common_learning(q) -> None:
        lamp_option(q)
        q.add_argument("--db", type=A.input_file, help="a lamp database from 'qlab lamp build' (default: build one)")
        A.add_seed(q)
        A.add_json(q)

    b = _parser(
        sub,
        "build",
        "build the lamp's reward database",
        "Build the lamp's reward database: every (posture, action) executed in the scene, the sonar read everywhere.",
        BUILD_EXAMPLE,
    )
    b.add_argument("--out", type=A.output_file, required=True, help="the .npz file to write")
    b.add_argument(
        "--repeats",
        type=count("--repeats", maximum=100_000),
        default=10,
        help="noisy sonar readings per posture (default 10)",
    )
    A.add_seed(b, "the sensor noise")
    b.add_argument("--force", action="store_true", help="overwrite an existing file")
    A.add_json(b)
    lamp_option(b)
    b.set_defaults(func=run_build)

    lrn = _parser(
        sub,
        "learn",
        "learn the lamp's behaviours",
        "Learn the lamp's behaviours by Q-learning ([Lamp robot] 3-1: alpha 0.5, gamma 0.5, epsilon 0.1) "
        "and judge them in the scene.",
        LEARN_EXAMPLE,
    )
    lrn.add_argument("--behaviour", default="person", help="person, light or all (default person)")
    lrn.add_argument("--method", default="database", help="online, database or both (default database)")
    lrn.add_argument(
        "--scenarios",
        type=count("--scenarios", maximum=10**7),
        default=int(LAMP_PARAMS["figure_scenarios"]),
        help="learning scenarios",
    )
    lrn.add_argument("--alpha", type=float, default=float(LAMP_PARAMS["alpha"]), help="learning rate in (0, 1]")
    lrn.add_argument("--out", type=A.output_file, help="write the learned Q tables (.npz) for 'qlab lamp run --q'")
    common_learning(lrn)
    lrn.set_defaults(func=run_learn)

    sw = _parser(
        sub,
        "sweep",
        "scenarios to converge per learning rate",
        "Scenarios to converge per learning rate, several seeds each, learned on the lamp's reward database "
        "([Lamp robot] Fig. 10).",
        SWEEP_EXAMPLE,
    )
    sw.add_argument("--behaviour", default="person", help="person or light (default person)")
    sw.add_argument(
        "--alphas",
        default=",".join(f"{a:g}" for a in LAMP_PARAMS["learning_rates"]),
        help="comma-separated learning rates in (0, 1] (default 0.25,0.5,0.75,1)",
    )
    sw.add_argument(
        "--seeds", type=count("--seeds", maximum=10_000), default=20, help="runs per learning rate (default 20)"
    )
    sw.add_argument(
        "--max-scenarios", type=count("--max-scenarios", maximum=10**7), default=1000, help="cap per run (default 1000)"
    )
    sw.add_argument("--threshold", type=float, default=None, help="perturbation threshold per Q entry (default 0.001)")
    common_learning(sw)
    sw.set_defaults(func=run_sweep)

    r = _parser(
        sub,
        "run",
        "run the learned behaviours under subsumption",
        "Run the learned behaviours under the subsumption coordinator in the scripted scene, tick by tick.",
        RUN_EXAMPLE,
    )
    r.add_argument("--q", type=A.input_file, help="Q tables from 'qlab lamp learn --behaviour all --out'")
    r.add_argument("--gif", type=A.output_file, help="write an animated GIF of the run (winning layer on every frame)")
    common_learning(r)
    r.set_defaults(func=run_run)


def _no_action(p) -> int:
    p.print_help(sys.stderr)
    return 2


def _check_common(args) -> None:
    from qlab.sim.lamp import load_lamp_description

    args.description = load_lamp_description(args.lamp) if args.lamp is not None else None


def _behaviours(text: str, allow_all: bool = True) -> list[str]:
    from qlab.tasks.lamp.rewards import LEARNED

    if allow_all and text == "all":
        return list(LEARNED)
    if text not in LEARNED:
        valid = ", ".join(LEARNED) + (", all" if allow_all else "")
        raise QlabError(f"unknown behaviour {text!r}; choose one of {valid}")
    return [text]


def _database(args, progress: bool = True):
    from qlab.tasks.lamp.backends import LampDatabase, build_database
    from qlab.tasks.lamp.scenarios import database_configurations

    if getattr(args, "db", None) is not None:
        return LampDatabase.load(args.db)
    configs = database_configurations()
    return build_database(configs, seed=args.seed, description=args.description, progress=progress)


def run_build(args) -> int:
    """Build and write the lamp database."""
    from qlab.tasks.lamp.backends import build_database
    from qlab.tasks.lamp.scenarios import database_configurations

    _check_common(args)
    if args.out.exists() and not args.force:
        raise QlabError(f"{args.out} exists; pass --force to overwrite it")
    if not args.out.parent.is_dir():
        raise QlabError(f"no folder {args.out.parent} to write {args.out.name} into")
    configs = database_configurations()
    db = build_database(configs, repeats=args.repeats, seed=args.seed, description=args.description, progress=True)
    db.save(args.out)
    info = {"out": str(args.out), "configurations": len(configs), "repeats": args.repeats, **db.meta}
    if args.json:
        print(json.dumps(info))
    else:
        print(
            f"lamp database {args.out}: 600 (posture, action) ticks executed in {db.meta['execute_s']:.1f} s, "
            f"{len(configs)} scene configurations x 100 postures x {args.repeats} readings; "
            f"{db.meta['total_s']:.1f} s in all"
        )
    return 0


def run_learn(args) -> int:
    """Learn, compare, print."""
    from qlab.tasks.lamp.learning import check_alpha, save_q_tables
    from qlab.tasks.lamp.study import learn_behaviours

    _check_common(args)
    behaviours = _behaviours(args.behaviour)
    methods = {"online": ["online"], "database": ["database"], "both": ["online", "database"]}.get(args.method)
    if methods is None:
        raise QlabError(f"unknown method {args.method!r}; choose one of online, database, both")
    check_alpha(args.alpha)
    if args.out is not None and not args.out.parent.is_dir():
        raise QlabError(f"no folder {args.out.parent} to write {args.out.name} into")
    db = _database(args) if (args.db is not None and "database" in methods) else None
    out = learn_behaviours(
        behaviours,
        methods,
        scenarios=args.scenarios,
        alpha=args.alpha,
        seed=args.seed,
        db=db,
        description=args.description,
        progress=True,
    )
    q = out.pop("q")
    out["db"] = str(args.db) if args.db else None
    if args.out is not None:
        meta = {"method": methods[-1], "scenarios": args.scenarios, "alpha": args.alpha, "seed": args.seed}
        save_q_tables({b: q[b][methods[-1]] for b in behaviours}, args.out, meta)
        out["out"] = str(args.out)
    if args.json:
        print(json.dumps(_finite(out)))
        return 0
    if "database" in methods:
        where = f"read from {args.db}" if args.db else f"built in {out['database_s']:.1f} s"
        print(f"lamp database: {where}")
    for b, res in out["behaviours"].items():
        for m in methods:
            d = res[m]
            conv = f"converged at scenario {d['converged']}" if d["converged"] else "not converged"
            late = d["reward_per_10"][-5:] if d["reward_per_10"] else d["reward"][-1:]
            print(
                f"{b:6s} {m:8s}: {d['scenarios']} scenarios in {d['wall_s']:.1f} s, {conv} "
                f"(threshold {d['threshold']:g} per Q entry, {d['window']} in a row); reward per tick, last 50 "
                f"scenarios {sum(late) / len(late):.2f}; greedy ends at the goal from {d['goal_rate']:.0%} "
                f"of 25 starts in the scene (random actions: {d['random_goal_rate']:.0%})"
            )
        if "comparison" in res:
            c = res["comparison"]
            print(
                f"{b:6s} both    : greedy actions agree on {c['greedy_agreement']:.0%} of the "
                f"{c['states_both_visited']} states both visited; on-line took {c['online_over_database_wall']:.1f}x "
                "the database way's time (build included)"
            )
    if args.out is not None:
        print(f"Q tables written to {args.out}")
    return 0


def _finite(obj):
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    if isinstance(obj, dict):
        return {k: _finite(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_finite(v) for v in obj]
    return obj


def _alphas(text: str) -> list[float]:
    from qlab.tasks.lamp.learning import check_alpha

    out = []
    for item in text.split(","):
        try:
            v = float(item)
        except ValueError:
            raise QlabError(f"--alphas: {item!r} is not a number (expected e.g. 0.25,0.5,0.75,1.0)") from None
        out.append(check_alpha(v))
    return out


def run_sweep(args) -> int:
    """Sweep the learning rate and print scenarios to converge."""
    from qlab.tasks.lamp.learning import THRESHOLD, sweep

    _check_common(args)
    behaviour = _behaviours(args.behaviour, allow_all=False)[0]
    alphas = _alphas(args.alphas)
    if args.max_scenarios < 21:
        raise QlabError(f"--max-scenarios must be >= 21 (the criterion needs 20 in a row), got {args.max_scenarios}")
    threshold = THRESHOLD if args.threshold is None else args.threshold
    if not (math.isfinite(threshold) and threshold > 0):
        raise QlabError(f"--threshold must be a positive number, got {args.threshold}")
    db = _database(args)
    res = sweep(
        db,
        behaviour,
        alphas=alphas,
        seeds=args.seeds,
        max_scenarios=args.max_scenarios,
        threshold=threshold,
        seed=args.seed,
        progress=True,
    )
    if args.json:
        print(json.dumps(res))
        return 0
    print(
        f"lamp {behaviour}: scenarios to converge (perturbation < {res['threshold']:g} per Q entry, "
        f"{res['window']} in a row), {args.seeds} seeds, cap {args.max_scenarios}; {res['wall_s']:.1f} s"
    )
    print("alpha  median     q1     q3    min    max  censored  goal rate at convergence")
    for p in res["per_alpha"]:
        print(
            f"{p['alpha']:5g} {p['median']:7.0f} {p['q1']:6.0f} {p['q3']:6.0f} {p['min']:6.0f} {p['max']:6.0f} "
            f"{p['censored']:9d}  {p['goal_rate_mean']:.0%}"
        )
    best = min(res["per_alpha"], key=lambda p: p["median"])
    print(f"fastest median: alpha {best['alpha']:g} (the paper's Fig. 10: 0.5)")
    return 0


def run_run(args) -> int:
    """Run the scripted scene under subsumption."""
    from qlab.seeding import make_rng
    from qlab.tasks.lamp.backends import DatabaseBackend
    from qlab.tasks.lamp.demo import run_demo
    from qlab.tasks.lamp.learning import learn, load_q_tables
    from qlab.tasks.lamp.rewards import LEARNED

    _check_common(args)
    if args.gif is not None and not args.gif.parent.is_dir():
        raise QlabError(f"no folder {args.gif.parent} to write {args.gif.name} into")
    if args.q is not None:
        q = load_q_tables(args.q)
        missing = [b for b in LEARNED if b not in q]
        if missing:
            raise QlabError(f"{args.q} has no Q table for {', '.join(missing)} (learn with --behaviour all)")
    else:
        db = _database(args)
        q = {
            b: learn(
                DatabaseBackend(db, noise_rng=make_rng(args.seed + 1)),
                b,
                scenarios=RUN_LEARNING_SCENARIOS,
                seed=args.seed,
                progress=True,
            ).q
            for b in LEARNED
        }
    records, frames = run_demo(
        q, seed=args.seed, render=args.gif is not None, progress=True, description=args.description
    )
    if args.gif is not None:
        from qlab.sim.replay import write_gif

        write_gif(frames, args.gif, fps=4)
    if args.json:
        print(json.dumps({"ticks": [r.to_dict() for r in records], "gif": str(args.gif) if args.gif else None}))
        return 0
    print(" tick  time s  layer   action        person cm  object cm  sonar cm  shoulder deg  head deg  light")
    for r in records:
        person = "-" if r.person_cm is None else f"{r.person_cm:.0f}"
        obj = "-" if r.object_cm is None else f"{r.object_cm:.0f}"
        sonar = "none" if r.distance_cm is None else f"{r.distance_cm:.0f}"
        print(
            f"{r.tick:5d} {r.tick * 0.25:7.2f}  {r.winner:7s} {r.action:13s} {person:>9s} {obj:>10s} {sonar:>9s} "
            f"{r.shoulder_deg:13.1f} {r.head_deg:9.1f}  {'on' if r.light else 'off'}"
        )
    if args.gif is not None:
        print(f"GIF written to {args.gif} ({len(frames)} frames, 4 per second)")
    return 0
