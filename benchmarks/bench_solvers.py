"""Bullet's constraint solver types in the convergence study: does any meet the criterion?

For each of Bullet's three constraint solver types (``constraintSolverType`` of
``setPhysicsEngineParameter``: the sequential-impulse solver qlab uses, Bullet's default, and
the MLCP solvers "PGS" and "Dantzig"), the numerics check ``qlab build --check-numerics`` runs on
each requested shipped database, with that solver at both the database's settings and the
refined reference (half the step, twice the iterations). The check is the product's own
(``qlab.measure.numerics.check_numerics``, the same sample of 150 transitions of repeat 0's tour
and the database's ten best cycles, 20 times round each); only the solver type differs, set in
each world right after qlab configures it. The table gives, per solver and database:

- the median per-transition change in standard errors of the 16-repeat mean and the worst
  top-ten cycle change in per cent (the declared criterion: <= 1 SE and <= 2.5 %);
- CPU seconds of the whole check (both settings), summed over the workers, and the ratio to the
  sequential-impulse solver's.

With ``--level K`` the comparison is repeated K levels down (the database's settings refined K
times, against one more refinement), to see whether a change is a limit or a coincidence.

Note: the databases were built with the sequential-impulse solver, so under another solver the
"transition" column compares that solver's two settings but scales by the database's repeat
standard error (a property of the rig, not the solver).

    python benchmarks/bench_solvers.py                                   # flat and downhill, ~15 min
    python benchmarks/bench_solvers.py caterpillar-downhill --level 1 --workers 2
    python benchmarks/bench_solvers.py caterpillar-flat --solvers si,dantzig --json
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import platform
import sys
import time
from pathlib import Path

import pybullet

SOLVERS = {
    "si": pybullet.CONSTRAINT_SOLVER_LCP_SI,  # sequential impulse: Bullet's default, qlab's
    "pgs": pybullet.CONSTRAINT_SOLVER_LCP_PGS,
    "dantzig": pybullet.CONSTRAINT_SOLVER_LCP_DANTZIG,
}
ROOT = Path(__file__).resolve().parents[1]


class _quiet_fd1:
    """Send file descriptor 1 to /dev/null for the ``with`` block (C code's printf included)."""

    def __enter__(self):
        import os

        sys.stdout.flush()
        self.saved = os.dup(1)
        null = os.open(os.devnull, os.O_WRONLY)
        os.dup2(null, 1)
        os.close(null)

    def __exit__(self, *exc):
        import os

        os.dup2(self.saved, 1)
        os.close(self.saved)
        return False


def _run_with_solver(solver: int, config: dict, walk, session: int) -> dict:
    """The builder's walk executor with the worlds of this process on solver type ``solver``."""
    from qlab.measure.builder import run_walk
    from qlab.sim import world

    if not getattr(world.World, "_bench_solver_patch", False):
        build = world.World._build

        def _build(self):
            build(self)
            if world._bench_solver != pybullet.CONSTRAINT_SOLVER_LCP_SI:
                with _quiet_fd1():  # Bullet announces the switch on the C stdout
                    self._client.setPhysicsEngineParameter(constraintSolverType=world._bench_solver)

        world.World._build = _build
        world.World._bench_solver_patch = True
    world._bench_solver = solver
    t = time.process_time()
    out = run_walk(config, walk, session)
    out["_cpu"] = time.process_time() - t
    return out


class _SolverPool:
    """An executor whose runs of the walk executor use one solver type; CPU time is summed."""

    def __init__(self, ex, solver: int):
        self.ex, self.solver, self.cpu = ex, solver, 0.0

    def submit(self, fn, *args):
        fut = self.ex.submit(_run_with_solver, self.solver, *args)
        fut.add_done_callback(self._count)
        return fut

    def _count(self, fut):
        if fut.exception() is None:
            self.cpu += fut.result().pop("_cpu", 0.0)


def _finer_database(db, level: int):
    """The database with its stored world refined ``level`` times (for --level)."""
    from qlab.measure.numerics import refined
    from qlab.sim.replay import checked_world_config

    config = dict(db.attrs["config"])
    for _ in range(level):
        config["world"] = refined(checked_world_config(config["world"], stored=True))
    return dataclasses.replace(db, attrs={**db.attrs, "config": config})


def main(argv=None) -> int:
    from concurrent.futures import ProcessPoolExecutor

    from qlab.formats import reward_db
    from qlab.measure.numerics import check_numerics

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("databases", nargs="*", default=["caterpillar-flat", "caterpillar-downhill"])
    ap.add_argument("--solvers", default="si,pgs,dantzig", help="comma-separated: " + ", ".join(SOLVERS))
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--level", type=int, default=0, help="refine the database's settings this many times first")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    solvers = args.solvers.split(",")
    unknown = [s for s in solvers if s not in SOLVERS]
    if unknown:
        print(f"bench_solvers: unknown solver {unknown[0]!r} (known: {', '.join(SOLVERS)})", file=sys.stderr)
        return 2
    rows = []
    with ProcessPoolExecutor(args.workers) as ex:
        for name in args.databases:
            path = Path(name) if name.endswith(".h5") else ROOT / "databases" / f"{name}.h5"
            db = reward_db.read(path)
            if args.level:
                db = _finer_database(db, args.level)
            for s in solvers:
                pool = _SolverPool(ex, SOLVERS[s])
                t = time.perf_counter()
                chk = check_numerics(db, pool=pool)
                worst = max(chk.cycles, key=lambda r: abs(r["change_pct"]))
                rows.append(
                    {
                        "database": path.stem,
                        "solver": s,
                        "settings": f"1/{round(1 / chk.time_step)} s x {chk.solver_iterations}",
                        "reference": f"1/{round(1 / chk.reference_time_step)} s x {chk.reference_solver_iterations}",
                        "transition_error_se": chk.transition_error_se,
                        "cycle_error_pct": chk.cycle_error_pct,
                        "worst_cycle": worst["cycle"],
                        "meets": chk.transition_error_se <= 1.0 and chk.cycle_error_pct <= 2.5,
                        "cpu_s": pool.cpu,
                        "wall_s": time.perf_counter() - t,
                    }
                )
                line = f"{chk.transition_error_se:.2f} SE, {chk.cycle_error_pct:.2f} %"
                print(f"  {path.stem} {s}: {line}", file=sys.stderr)
    base = {r["database"]: r["cpu_s"] for r in rows if r["solver"] == "si"}
    for r in rows:
        r["cpu_vs_si"] = r["cpu_s"] / base[r["database"]] if r["database"] in base else None
    if args.json:
        print(json.dumps({"machine": platform.processor() or platform.machine(), "rows": rows}, indent=2))
        return 0
    print(
        f"{'database':22} {'solver':8} {'settings':16} {'reference':16} {'median SE':>9} {'worst %':>8} "
        f"{'cycle':>10}  meets  {'CPU s':>6} {'vs si':>6}"
    )
    for r in rows:
        vs = f"{r['cpu_vs_si']:.2f}" if r["cpu_vs_si"] is not None else "-"
        print(
            f"{r['database']:22} {r['solver']:8} {r['settings']:16} {r['reference']:16} "
            f"{r['transition_error_se']:9.2f} {r['cycle_error_pct']:8.2f} {r['worst_cycle']:>10}  "
            f"{'yes' if r['meets'] else 'no':5}  {r['cpu_s']:6.0f} {vs:>6}"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
