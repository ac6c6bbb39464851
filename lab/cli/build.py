"""``qlab build``: build reward databases (every transition, several repeats) in parallel."""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import json
import math
import os
import sys
import threading
import time
from pathlib import Path

from qlab.cli import args as A
from qlab.errors import QlabError
from qlab.formats.catalog import presets

EXAMPLE = """\
examples:
  qlab build caterpillar --terrain flat --repeats 4
  qlab build caterpillar --terrain flat,uphill,downhill --repeats 16 --workers 2
  qlab build --preset paper            # the databases the reproduce report uses
  qlab build caterpillar --repeats 4 --out my_databases --quiet --json
  qlab build caterpillar --adaptive --tolerance 0.1 --out my_certified   # certified best gait, few executions
  qlab build caterpillar --repeats 4 --out my_databases --check-numerics --json   # the numerics check again, in full
  qlab build caterpillar --repeats 4 --contact pile --out pile_databases   # the earlier carpet model
  qlab build caterpillar --terrain uphill --repeats 16 --history   # + each candidate gait's steps in context
  qlab build caterpillar --terrain downhill --repeats 16 --refine 2   # 1/3840 s: where the check asks for it

After a build, each database of 2 or more repeats is checked: the first 150 transitions of its
first tour and its ten best cycles are run again at half the time step and twice the solver
iterations, and how far they move (in standard errors of the database's means, and in per cent
of the cycles' speeds) is stored in the file; qlab show prints it.

On a Dask cluster, add --scheduler tcp://HOST:8786 (the scheduler's address; extra [cluster]).
A killed build resumes from its checkpoint when rerun with the same options; --restart
discards the checkpoint (and rebuilds databases that are already up to date). An existing
database made with other options (or another robot) is never replaced without --force, and
only one build at a time may write a database (a second one says which process holds it).
"""

MAX_WORKERS = 512
HANDSHAKE_SECONDS = 10.0  # s, bound on connecting to a Dask scheduler


def register(sub) -> None:
    """Add the ``build`` verb."""
    p = sub.add_parser(
        "build",
        help="execute every transition several times and write HDF5 reward databases",
        description="Execute all posture-to-posture transitions of ROBOT on each terrain, --repeats times "
        "(each repeat a different random Euler tour), and write DIR/<robot>-<terrain>.h5.",
        epilog=EXAMPLE,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("robot", nargs="?", help="robot name or path to a robot.toml (omit with --preset)")
    p.add_argument(
        "--preset",
        choices=sorted(presets()),
        help="build a named set of databases (the shipped databases' catalogue names them: paper = all four)",
    )
    p.add_argument("--terrain", default="flat", help="comma-separated terrains (default: flat)")
    p.add_argument("--repeats", type=int, default=4, help="repeats per transition (default: 4)")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--workers", type=int, default=None, help="local worker processes (default: CPU count)")
    g.add_argument("--scheduler", metavar="ADDR", help="Dask scheduler address, e.g. tcp://host:8786 (extra [cluster])")
    A.add_seed(p, "the tours and the rig perturbations")
    p.add_argument("--out", type=Path, default=Path("databases"), help="output folder (default: databases/)")
    p.add_argument("--no-noise", action="store_true", help="no servo angle error or friction variation")
    p.add_argument(
        "--contact",
        choices=("rigid", "pile"),
        default="rigid",
        help="carpet contact model: rigid Coulomb friction at 1/960 s (default; converges as the step "
        "shrinks) or the earlier bristle pile at 1/480 s (does not converge; docs/numerics.md)",
    )
    p.add_argument(
        "--refine",
        type=A.count("--refine", minimum=0, maximum=4),
        default=0,
        metavar="N",
        help="refine the physics N times: half the step and twice the solver iterations each time (for a "
        "terrain whose numerics check fails; the shipped downhill database is built with 2)",
    )
    p.add_argument("--restart", action="store_true", help="discard checkpoints and rebuild")
    p.add_argument(
        "--force", action="store_true", help="replace an existing database made with other options or robot files"
    )
    p.add_argument(
        "--segment-length",
        type=int,
        default=625,
        metavar="N",
        help="transitions per work unit (part of the config; default: 625)",
    )
    a = p.add_argument_group("adaptive build (measure only what can change the best gait)")
    a.add_argument(
        "--adaptive",
        action="store_true",
        help="execute transitions in batches until the best cycle is certified (see --tolerance, --confidence)",
    )
    a.add_argument(
        "--tolerance", type=float, default=0.02, help="relative tolerance of the certificate, 0.01..0.5 (default: 0.02)"
    )
    a.add_argument(
        "--confidence", type=float, default=0.95, help="simultaneous confidence of the bounds (default: 0.95)"
    )
    a.add_argument("--budget", type=int, default=None, metavar="N", help="at most N transition executions")
    a.add_argument(
        "--max-repeats", type=int, default=1024, metavar="N", help="executions per transition at most (1024)"
    )
    h = p.add_argument_group("history (docs/history.md)")
    h.add_argument(
        "--history",
        action="store_true",
        help="also measure, on the cycles that could be optimal once history counts, each step in the context "
        "of its cycle (the second-order rewards r(previous, current, next)) and store them in the database",
    )
    c = p.add_argument_group("numerics check (how far the numbers move when the physics is refined)")
    c.add_argument(
        "--check-numerics",
        action="store_true",
        help="run the check again on every database, also on up-to-date ones, and print it in full",
    )
    c.add_argument(
        "--no-check-numerics",
        action="store_true",
        help="do not run it (by default a database without a stored check is checked after its build)",
    )
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    A.add_json(p, "{databases: [...], seconds}")
    p.set_defaults(func=run)


def run(args) -> int:
    """Run the verb."""
    from qlab.measure.builder import BuildConfig, NoiseConfig, build

    if args.preset:
        if args.robot:
            raise QlabError("give a ROBOT or --preset, not both")
        specs = presets()[args.preset]
    else:
        if not args.robot:
            raise QlabError("give a ROBOT (caterpillar, starfish, or a robot.toml path) or --preset paper")
        terrains = [t.strip() for t in args.terrain.split(",")]
        if not any(terrains):
            raise QlabError("--terrain is empty; give one or more terrain names, e.g. --terrain flat,uphill")
        if not all(terrains):
            raise QlabError(f"--terrain {args.terrain!r} has an empty name between its commas")
        specs = [(args.robot, t, args.repeats, args.refine) for t in terrains]
    if args.workers is not None and not 1 <= args.workers <= MAX_WORKERS:
        raise QlabError(f"--workers must be in 1..{MAX_WORKERS}, got {args.workers}")
    noise = NoiseConfig(enabled=not args.no_noise)
    if not args.adaptive:
        given = [f for f, v in (("--budget", args.budget), ("--max-repeats", args.max_repeats != 1024)) if v]
        if args.tolerance != 0.02 or args.confidence != 0.95:
            given.append("--tolerance/--confidence")
        if given:
            raise QlabError(f"{', '.join(given)} belong to an adaptive build: add --adaptive, or leave them out")
    if args.adaptive:
        return run_adaptive(args, specs, noise)
    from qlab.sim.world import CONTACT_MODELS

    configs = [
        BuildConfig(
            robot=r,
            terrain=t,
            repeats=n,
            seed=args.seed,
            segment_length=args.segment_length,
            noise=noise,
            world=refined_world(CONTACT_MODELS[args.contact], k),
        )
        for r, t, n, k in specs
    ]
    t0 = time.perf_counter()
    if args.check_numerics and args.no_check_numerics:
        raise QlabError("give --check-numerics or --no-check-numerics, not both")
    with scheduler_executor(args.scheduler) as executor:
        summaries = build(
            configs,
            args.out,
            executor=executor,
            workers=args.workers or os.cpu_count(),
            restart=args.restart,
            force=args.force,
            progress=not args.quiet,
        )
        checks = check_all([s.path for s in summaries], args, executor)
        history = {s.path: history_of_path(s.path) for s in summaries}
        second = {s.path: second_order_of(s.path, args, executor) for s in summaries} if args.history else {}
    if args.json:
        rows = [
            {
                **dataclasses.asdict(s),
                "path": str(s.path),
                "numerics": checks.get(s.path),
                "history": history[s.path],
                "second_order": second.get(s.path),
            }
            for s in summaries
        ]
        print(json.dumps({"databases": rows, "seconds": time.perf_counter() - t0}))
        return 0
    for s in summaries:
        print(s.line())
        c = checks.get(s.path)
        if isinstance(c, dict) and "format" in c:
            from qlab.formats.numerics import NumericsCheck

            lines = NumericsCheck.from_dict(c).lines()
            print(*(lines if args.check_numerics else lines[:1]), sep="\n  ")
        elif isinstance(c, dict) and args.check_numerics:
            print(f"  numerics: not checked ({c['not_checked']})")
        h = history.get(s.path)
        if h is not None:
            from qlab.formats.history import HistoryCheck

            check = HistoryCheck.from_dict(h)
            if any(m.tested for m in check.measures):  # a build of fewer than 6 repeats has nothing to say
                for line in check.summary_lines(worst=0):
                    print("  history: " + line)
        so = second.get(s.path)
        if so is not None:
            from qlab.formats.second_order import SecondOrder

            print("  history-aware: " + SecondOrder.from_dict(so).summary_line())
    built = [s for s in summaries if not s.skipped]
    if len(built) > 1:
        n = sum(s.transitions for s in built)
        dt = time.perf_counter() - t0
        print(f"total: {len(built)} databases, {n} transitions in {dt:.1f} s ({n / dt:.0f} transitions/s)")
    return 0


def refined_world(overrides: dict, times: int) -> dict:
    """World settings: ``overrides`` over the defaults, refined ``times`` times.

    Each refinement halves the step and doubles the solver iterations, keeping the rest checks and
    the servo's correction per simulated second (:func:`qlab.measure.numerics.refined`).
    """
    from qlab.measure.numerics import refined
    from qlab.sim.replay import checked_world_config

    world = checked_world_config(dict(overrides))
    for _ in range(times):
        world = checked_world_config(refined(world))
    return world.to_dict()


def second_order_of(path, args, executor) -> dict | None:
    """``--history``: measure the candidate cycles' (previous, current, next) triples and store them."""
    from qlab.formats import reward_db
    from qlab.measure.second_order import candidate_cycles, measure_second_order

    db = reward_db.read(path)
    if db.attrs.get("certificate") is not None:
        print(f"qlab build: {Path(path).name} is an adaptive build; --history needs an exhaustive one", file=sys.stderr)
        return None
    if db.second_order is not None:  # measured already (delete nothing: the record says what was run)
        return db.second_order.to_dict()
    cycles = candidate_cycles(db)
    if not cycles:
        return None
    bar = None
    if not args.quiet:
        from tqdm import tqdm

        bar = tqdm(total=None, desc=f"history-aware runs of {Path(path).name}", unit="run", leave=False)

    def progress(done, total):
        if bar is not None:
            bar.total = total
            bar.n = done
            bar.refresh()

    try:
        record = measure_second_order(
            path, cycles=cycles, pool=executor, workers=args.workers or os.cpu_count(), progress=progress
        )
    finally:
        if bar is not None:
            bar.close()
    return record.to_dict()


def history_of_path(path) -> dict | None:
    """The database's history check: stored, else computed from its samples and tours now and stored.

    A build stores it when it publishes; a database built before the check existed gets it here
    (it takes seconds and runs nothing in PyBullet). None for an adaptive build (no tours).
    """
    from qlab.formats import reward_db
    from qlab.measure.history import history_of

    db = reward_db.read(path)
    if db.history is not None:
        return db.history.to_dict()
    check = history_of(db)
    if check is None:
        return None
    return _stored(reward_db.store_history_check, path, check, "history check")


def check_all(paths, args, executor) -> dict:
    """The numerics check of every database in ``paths`` (unless --no-check-numerics), by path."""
    if args.no_check_numerics:
        return {}
    workers = args.workers or os.cpu_count()
    return {p: numerics_of(p, executor, workers, args.check_numerics, args.quiet) for p in paths}


def numerics_of(path, executor, workers: int, again: bool, quiet: bool) -> dict:
    """The database's numerics check: stored (unless ``again``), else run now and stored in the file."""
    from qlab.formats import reward_db
    from qlab.measure.numerics import check_numerics

    db = reward_db.read(path)
    if db.n_repeats < 2 and "certificate" not in db.attrs:
        return {"not_checked": "it needs a database of 2 or more repeats"}
    if db.numerics is not None and not again:
        return db.numerics.to_dict()
    bar = None
    if not quiet:
        from tqdm import tqdm

        bar = tqdm(total=None, desc=f"numerics check of {path.name}", unit="run", leave=False)

    def progress(done: int, total: int) -> None:
        bar.total = total
        bar.update(done - bar.n)

    try:
        check = check_numerics(db, pool=executor, workers=workers, progress=progress if bar is not None else None)
    finally:
        if bar is not None:
            bar.close()
    return _stored(reward_db.store_numerics_check, path, check, "numerics check")


def _stored(store, path, record, what: str) -> dict:
    """``store(path, record)``; a failure is one line on stderr (the record is still printed)."""
    try:
        store(path, record)
    except QlabError as exc:
        print(f"qlab build: the {what} of {Path(path).name} was not stored: {exc}", file=sys.stderr)
    return record.to_dict()


def run_adaptive(args, specs, noise) -> int:
    """``--adaptive``: one certified adaptive build per terrain (same workers, Dask, checkpoints, locks)."""
    from qlab.measure.adaptive import TOLERANCE_RANGE, AdaptiveConfig, adaptive_build
    from qlab.measure.builder import BuildConfig
    from qlab.sim.world import CONTACT_MODELS

    if args.preset:
        raise QlabError("--adaptive builds one ROBOT; it does not take --preset")
    lo, hi = TOLERANCE_RANGE
    if not (math.isfinite(args.tolerance) and lo <= args.tolerance <= hi):
        raise QlabError(
            f"--tolerance must lie in {lo:g}..{hi:g} (a relative tolerance; below {lo:g} a build can run to its "
            f"repeat cap for hours), got {args.tolerance:g}"
        )
    acfg = AdaptiveConfig(
        tolerance=args.tolerance, confidence=args.confidence, budget=args.budget, max_repeats=args.max_repeats
    )
    configs = [
        BuildConfig(
            robot=r,
            terrain=t,
            repeats=1,
            seed=args.seed,
            segment_length=args.segment_length,
            noise=noise,
            world=refined_world(CONTACT_MODELS[args.contact], k),
        )
        for r, t, _, k in specs
    ]
    t0 = time.perf_counter()
    results = []
    with scheduler_executor(args.scheduler) as executor:
        for config in configs:
            results.append(
                adaptive_build(
                    config,
                    args.out,
                    acfg,
                    executor=executor,
                    workers=args.workers or os.cpu_count(),
                    restart=args.restart,
                    force=args.force,
                    progress=not args.quiet,
                )
            )
        checks = check_all([r.path for r in results if r.path and r.certificate.incumbent is not None], args, executor)
    rows = []
    for r in results:
        row = r.record()
        c = checks.get(r.path)
        row["numerics"] = c
        row["certified_with_numerics"] = None
        if isinstance(c, dict) and "format" in c:
            from qlab.formats.numerics import NumericsCheck

            row["certified_with_numerics"] = NumericsCheck.from_dict(c).certificate_holds(row["certificate"])
        rows.append(row)
    if args.json:
        print(json.dumps({"databases": rows, "seconds": time.perf_counter() - t0}))
        return 0
    for r, row in zip(results, rows, strict=True):
        print(r.line())
        c = row["numerics"]
        if isinstance(c, dict) and "format" in c:
            holds = "still holds" if row["certified_with_numerics"] else "does NOT hold"
            print(
                f"  numerics: the certificate's cycles move {c['cycle_error_pct']:.2f} % at half the step and twice "
                f"the iterations; with that error on every cycle the certificate {holds}"
            )
    return 0


@contextlib.contextmanager
def scheduler_executor(address: str | None):
    """The Dask executor of ``--scheduler`` for the length of a build (None: the local workers)."""
    if not address:
        yield None
        return
    client = connect_scheduler(address)
    try:
        yield client.get_executor()
    finally:
        with contextlib.suppress(Exception):
            client.close(timeout=HANDSHAKE_SECONDS)


def connect_scheduler(address: str, timeout: float = HANDSHAKE_SECONDS):
    """A ``dask.distributed.Client`` of ``address``, or a one-line error within ``timeout`` seconds.

    Dask's own connect timeout does not bound a peer that accepts the connection but never
    speaks the protocol, so the handshake runs in a daemon thread that is abandoned at the
    deadline.
    """
    if not isinstance(address, str) or "://" not in address or not address.split("://", 1)[1]:
        raise QlabError(f"--scheduler {address!r} is not a scheduler address; expected e.g. tcp://host:8786")
    try:
        import dask
        from dask.distributed import Client
    except ImportError:
        raise QlabError("--scheduler needs dask.distributed: pip install 'qlab[cluster]'") from None
    box: dict = {}

    def connect() -> None:
        try:
            with dask.config.set({"distributed.comm.timeouts.connect": f"{timeout}s"}):
                box["client"] = Client(address, timeout=timeout)
        except BaseException as exc:  # noqa: BLE001 - reported on the calling thread
            box["error"] = exc

    thread = threading.Thread(target=connect, name="qlab-dask-handshake", daemon=True)
    thread.start()
    thread.join(timeout + 2.0)
    if thread.is_alive():
        raise QlabError(f"Dask scheduler {address} did not complete the handshake within {timeout:g} s")
    if "error" in box:
        exc = box["error"]
        text = " ".join(str(exc).split()) or type(exc).__name__
        raise QlabError(f"cannot reach Dask scheduler {address}: {text}")
    return box["client"]
