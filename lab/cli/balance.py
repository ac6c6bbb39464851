"""``qlab balance``: the biped keeps its ZMP inside its feet under a push ([Park 2004] section 3)."""

from __future__ import annotations

import argparse
import json
import shlex
import sys

from qlab.cli import args as A
from qlab.cli.args import count
from qlab.errors import QlabError

EXAMPLE = """\
example:
  qlab balance --trials 40 --test-trials 10 --runs 2 --json
  qlab balance --learner two-mode --trials 800 --test-trials 80 --runs 5 --workers 2 --out balance.h5
  qlab balance --learner q --trials 100 --test-trials 5 --gif trial.gif
  qlab balance --trials 800 --test-trials 80 --runs 40 --scheduler tcp://host:8786 --out balance.h5
  qlab balance --runs 8 --workers 2 --step-length m/c --tau 30 --angle-limit 14 --zmp-limit 95 --push-decay 30

Each run learns for --trials trials (800 in [Park 2004]) with alpha 0.1, gamma 0.9 and
Boltzmann selection (two-mode: pNmin 0.1, eta 0.9, c 4), then counts the successes (the whole
4 s trial within the angle and ZMP constraints) and the trials longer than 100 ticks in
--test-trials test trials (80) with the learned table. Run i uses seed S + i for both learners,
so they meet the same pushes. One 800 + 80 trial run costs about 2-3 CPU-minutes (seeds 0-9: 124
CPU-s on average; runs that learn to balance last longer).

The paper gives neither the push nor the failure limits as numbers: --push-n, --push-decay,
--angle-limit and --zmp-limit set qlab's readings of them (the last example is the reading of the
robustness study where both of the paper's claims hold: limits one bin beyond Fig. 6's edges, the
push resisted for 30 ticks).
"""

MAX_TRIALS = 100_000


def register(subparsers) -> None:
    """Add the ``balance`` verb."""
    p = subparsers.add_parser(
        "balance",
        help="learn to keep the biped's ZMP inside its feet under a push (Q / two-mode Q-learning)",
        description=(
            "The biped of [Park 2004] standing under a lateral push: its ankle roll (hip roll "
            "mirrored, legs parallel) is learned by Q-learning and two-mode Q-learning on the "
            "297 states and 3 actions of the paper, then tested; prints the success table beside "
            "the paper's Table 1."
        ),
        epilog=EXAMPLE,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--learner", default="q,two-mode", help="q, two-mode, or both comma-separated (default: q,two-mode)")
    p.add_argument(
        "--trials",
        type=count("--trials", maximum=MAX_TRIALS),
        default=800,
        help="learning trials per run (default 800)",
    )
    p.add_argument(
        "--test-trials",
        type=count("--test-trials", maximum=MAX_TRIALS),
        default=80,
        help="test trials per run (default 80)",
    )
    A.add_seed(p, "run i uses seed S + i")
    p.add_argument(
        "--runs", type=count("--runs", maximum=1000), default=1, help="runs per learner, seeds S, S+1, ... (default 1)"
    )
    p.add_argument("--workers", type=count("--workers", maximum=64), default=1, help="processes (default 1)")
    p.add_argument(
        "--scheduler",
        metavar="ADDR",
        help="run the runs on a Dask cluster, e.g. tcp://host:8786 (extra [cluster]); the results are the same",
    )
    p.add_argument("--tau", type=float, default=None, help="Boltzmann temperature in reward units (default 10)")
    p.add_argument(
        "--step-length",
        choices=("c", "m/c"),
        default="c",
        help="how two-mode's step length l(c) is read: c (default) or the failed trial's length over c",
    )
    _add_task_options(p)
    p.add_argument(
        "--robot", help="another biped: its name (qlab list), folder or robot.toml; default: the shipped biped"
    )
    A.add_json(p)
    p.add_argument("--out", type=A.output_file, help="write every run (learned tables included) to this HDF5 file")
    p.add_argument(
        "--gif", type=A.output_file, help="render the first test trial of the last learner's first run as a GIF"
    )
    p.set_defaults(func=run)


def _push_range(text: str) -> tuple[float, float]:
    """``LO,HI``: two finite sizes in newtons, 0 <= LO <= HI."""
    parts = text.split(",")
    if len(parts) != 2:
        raise argparse.ArgumentTypeError(f"must be LO,HI in newtons (e.g. 3.5,6.5), got {text!r}")
    size = A.number("--push-n", 0, 1000)
    try:
        lo, hi = size(parts[0].strip()), size(parts[1].strip())
    except argparse.ArgumentTypeError as exc:
        raise argparse.ArgumentTypeError(f"each size {exc}") from None
    if hi < lo:
        raise argparse.ArgumentTypeError(f"LO must not exceed HI, got {text!r}")
    return lo, hi


# the task's options: argparse name -> (BalanceConfig field(s), type, metavar, help); the help's
# default is read from BalanceConfig, the one place it is set
TASK_OPTIONS = {
    "push_n": (
        ("push_min_n", "push_max_n"), _push_range, "LO,HI",
        "the push's size, drawn per trial uniformly in [LO, HI] newtons (default {})",
    ),
    "push_decay": (
        ("push_decay_ticks",), count("--push-decay", maximum=10_000), "TICKS",
        "resisted ticks that remove a whole push (default {})",
    ),
    "angle_limit": (
        ("angle_limit_deg",), A.number("--angle-limit", 0, 90, lo_open=True), "DEG",
        "the angle constraint: a trial fails beyond it, degrees (default {}, Fig. 6's outermost edge)",
    ),
    "zmp_limit": (
        ("zmp_limit_mm",), A.number("--zmp-limit", 0, 1000, lo_open=True), "MM",
        "the ZMP constraint: a trial fails beyond it, mm (default {}, Fig. 6's outermost edge)",
    ),
}  # fmt: skip


def _task_values(task, fields) -> str:
    """The fields' values as the option is written: ``3.5,6.5``."""
    return ",".join(f"{getattr(task, f):g}" for f in fields)


def _add_task_options(p) -> None:
    """The task's options, each defaulting (None) to the default task's value."""
    from qlab.tasks.balance.task import BalanceConfig

    default = BalanceConfig()
    for option, (fields, kind, metavar, text) in TASK_OPTIONS.items():
        p.add_argument(
            "--" + option.replace("_", "-"), type=kind, metavar=metavar, default=None,
            help=text.format(_task_values(default, fields)),
        )  # fmt: skip


def _learners(text: str) -> list[str]:
    from qlab.tasks.balance.learning import LEARNERS

    out = []
    for name in text.split(","):
        name = name.strip()
        if name not in LEARNERS:
            raise QlabError(f"unknown learner {name!r}; choose q, two-mode or q,two-mode")
        if name not in out:
            out.append(name)
    return out


def task_flags(task) -> list[str]:
    """The options that give ``task`` where it differs from the default task (for the stored command)."""
    from qlab.tasks.balance.task import BalanceConfig

    default, flags = BalanceConfig(), []
    for option, (fields, *_) in TASK_OPTIONS.items():
        if [getattr(task, f) for f in fields] != [getattr(default, f) for f in fields]:
            flags += ["--" + option.replace("_", "-"), _task_values(task, fields)]
    return flags


def run_config(args):
    """The run configuration (learner aside) the parsed options give."""
    from dataclasses import replace

    from qlab.tasks.balance.learning import RunConfig
    from qlab.tasks.balance.task import BalanceConfig

    task_kw = {}
    for option, (fields, *_) in TASK_OPTIONS.items():
        value = getattr(args, option)
        if value is not None:
            task_kw.update(zip(fields, value if len(fields) > 1 else (value,), strict=True))
    base = RunConfig(trials=args.trials, test_trials=args.test_trials, task=BalanceConfig(robot=args.robot, **task_kw))
    if args.tau is not None:
        base = replace(base, tau=args.tau)
    if args.step_length != "c":
        base = replace(base, step_length=args.step_length)
    return base


def run(args) -> int:
    """Run the learners, print the table (or JSON), write the results and the GIF."""
    from dataclasses import replace

    from qlab.cli.build import scheduler_executor
    from qlab.paper import PARK_BIPED_RESULTS, cite
    from qlab.sim.biped import BipedWorld
    from qlab.tasks.balance.learning import run_many, summarize
    from qlab.tasks.balance.results import write_balance_results
    from tqdm import tqdm

    learners = _learners(args.learner)
    base = run_config(args)
    task = base.task
    if args.robot is not None:
        BipedWorld(task.physics, args.robot).close()  # a broken robot fails here, before any work
    configs, seeds = [], []
    for learner in learners:
        for i in range(args.runs):
            configs.append(replace(base, learner=learner))
            seeds.append(args.seed + i)
    total = sum(c.trials + c.test_trials for c in configs)
    with (
        scheduler_executor(args.scheduler) as dask,
        tqdm(total=total, unit="trial", file=sys.stderr, desc="balance", disable=None) as bar,
    ):
        runs = run_many(configs, seeds, workers=args.workers, progress=bar.update, record_test=0, executor=dask)
    summary = summarize(runs)
    config = base.to_dict()
    config.pop("learner")
    command = "qlab balance " + " ".join(
        shlex.quote(a)
        for a in (
            "--learner", ",".join(learners), "--trials", str(args.trials), "--test-trials", str(args.test_trials),
            "--seed", str(args.seed), "--runs", str(args.runs), "--tau", str(base.tau),
            *(("--step-length", base.step_length) if base.step_length != "c" else ()),
            *task_flags(task),
        )
    )  # fmt: skip
    out = {
        "command": command,
        "config": config,
        "learners": summary,
        "paper": {k: dict(v) for k, v in PARK_BIPED_RESULTS.items()},
    }
    if args.out:
        path = write_balance_results(args.out, runs, config, command)
        out["out"] = str(path)
    if args.gif:
        from qlab.tasks.balance.gif import trial_gif
        from qlab.tasks.balance.task import Push

        r = runs[-args.runs]
        push = Push(**r["trace"]["push"])
        path, info = trial_gif(r["q_total"], push, args.gif, config=base.task)
        out["gif"] = {"path": str(path), "learner": r["learner"], "seed": r["seed"], **info}
    if args.json:
        print(json.dumps(out))
        return 0
    print(
        f"biped balance: {args.runs} run(s) per learner, seeds {args.seed}..{args.seed + args.runs - 1}; "
        f"{args.trials} learning + {args.test_trials} test trials; alpha {base.alpha}, gamma {base.gamma}, "
        f"tau {base.tau}; two-mode pNmin {base.p_min}, eta {base.eta}, c {base.c}"
    )
    print(f"{'learner':>9}  {'successes':>22}  {'longer than 100 ticks':>22}  {'paper ' + cite('park'):>24}")
    for learner, s in summary.items():
        paper = PARK_BIPED_RESULTS[learner]
        n = s["test_trials"]
        print(
            f"{learner:>9}  {s['successes_mean']:>7.1f} +- {s['successes_std']:<4.1f} of {n:<4}  "
            f"{s['longer_than_100_mean']:>7.1f} +- {s['longer_than_100_std']:<4.1f} of {n:<4}  "
            f"{paper['successes']:>5} and {paper['longer_than_100']:>2} of 80"
        )
    for learner, s in summary.items():
        curve = " ".join(f"{x:.0f}" for x in s["learning_curve_mean"])
        print(f"{learner:>9}  failures per {s['curve_block']} learning trials: {curve}")
    if args.out:
        print(f"wrote {out['out']}")
    if args.gif:
        g = out["gif"]
        print(
            f"wrote {g['path']} ({g['learner']}, seed {g['seed']}: {g['ticks']} ticks, "
            f"{'failed' if g['failed'] else 'success'})"
        )
    return 0
