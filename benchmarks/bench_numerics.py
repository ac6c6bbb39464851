"""Step-size / solver convergence harness for the carpet contact models.

Runs the database builder's own walk executor (:func:`qlab.measure.builder.run_walk`, i.e.
``_execute_walk``: settle, failure handling, rebase policy, rig perturbation of the session) on

- the first N transitions of repeat 0's Euler tour (the shipped database's repeat 0 walk), and
- cycles executed on their own (14-20, 2-14-20 and the ten best simple cycles of length <= 4 by
  the shipped database's mean dx), each repeated ``--reps`` times, the first cycle discarded,

for every requested (time step, solver iterations) setting and carpet model, and stores each run
as JSON (``--out``; a run already stored is not repeated). Then it prints, for every pair of
settings that differ by a refinement, the median over transitions of |dx - dx_ref| / sd (sd = the
shipped database's 16-repeat std/dx[from, to]), the fraction within 2 standard errors (2 sd / 4),
each cycle's % change, CPU seconds and mean steps per transition.

When the step is refined the rest check cadence (``check_every``) is scaled so the checks look at
the same simulated time; with ``--scale-gain`` (default) Bullet's position-motor gain, which is a
fraction of the error corrected *per step*, is scaled to the same correction per simulated time,
``1 - (1 - g)^(h' / h)``. Caps and durations are already in seconds.

Declared criterion (fixed before measuring): halving the step AND doubling the iterations,
(h, it) -> (h/2, 2 it), moves every one of the ten best cycles by at most 2.5 % and the median
transition by at most 0.25 sd (one standard error of the 16-repeat mean), for every such pair
down to 1/3840 s.

Examples:
    # harness self-check: today's settings must reproduce databases/caterpillar-flat.h5 repeat 0
    python benchmarks/bench_numerics.py --model point --settings 480x100 --no-cycles

    # today's pile over the whole grid (slow: ~20 min on one core)
    python benchmarks/bench_numerics.py --model point \\
        --settings 480x100,960x100,960x200,1920x100,1920x200,3840x200 --out bench-out

    # candidates, then print every table from what is stored
    python benchmarks/bench_numerics.py --model patch --settings 480x100,960x200 --out bench-out
    python benchmarks/bench_numerics.py --report --out bench-out
"""

from __future__ import annotations

import argparse
import itertools
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
DB = ROOT / "databases" / "caterpillar-flat.h5"
BASE_STEP = 1.0 / 480.0
BASE_CHECK = 6
BASE_GAIN = 0.3
NAMED_CYCLES = ((14, 20), (2, 14, 20))


def load_db():
    from qlab.formats import reward_db

    return reward_db.read(DB)


def simple_cycles(mean_dx: np.ndarray, max_len: int = 4):
    """Every simple cycle of length <= max_len (rotated to start at its smallest id) and its mean dx."""
    s = mean_dx.shape[0]
    out = []
    for n in range(1, max_len + 1):
        for first in range(s):
            for rest in itertools.permutations(range(first + 1, s), n - 1):
                cyc = (first, *rest)
                v = [mean_dx[cyc[i], cyc[(i + 1) % n]] for i in range(n)]
                if all(np.isfinite(v)):
                    out.append((float(np.mean(v)), cyc))
    out.sort(reverse=True)
    return out


def cycle_name(cyc) -> str:
    return "-".join(str(c) for c in cyc)


def best_cycles(db, top: int):
    """Top simple cycles of length <= 4 by the database's mean dx, plus the two named ones."""
    found = simple_cycles(db.mean["dx"])
    cycles = [c for _, c in found[:top]]
    for c in NAMED_CYCLES:
        if c not in cycles:
            cycles.append(c)
    return cycles, {cycle_name(c): v for v, c in found[: max(top, 50)]}


def parse_setting(text: str) -> tuple[int, int]:
    steps, it = text.lower().split("x")
    return int(steps), int(it)


def world_settings(rate: int, iterations: int, scale_gain: bool) -> dict:
    h = 1.0 / rate
    ratio = h / BASE_STEP
    every = BASE_CHECK / ratio
    if abs(every - round(every)) > 1e-9 or round(every) < 1:
        raise SystemExit(f"1/{rate} s: check_every {every:g} is not a whole number of steps")
    w = {"time_step": h, "solver_iterations": iterations, "check_every": int(round(every))}
    if scale_gain and rate != 480:
        w["position_gain"] = 1.0 - (1.0 - BASE_GAIN) ** ratio
    return w


def run_setting(model: str, rate: int, iterations: int, n: int, cycles, reps: int, scale_gain: bool, session: int):
    from qlab.measure.builder import BuildConfig, make_plan, repeat_tour, run_walk

    world = world_settings(rate, iterations, scale_gain)
    if model != "point":
        world["pile_model"] = model
    cfg = BuildConfig("caterpillar", "flat", repeats=16, seed=0, world=world)
    cd = cfg.to_dict()
    plan = make_plan(cfg)
    tour = repeat_tour(plan, 0)
    res = {"model": model, "rate": rate, "iterations": iterations, "world": world, "session": session}
    t0 = time.process_time()
    out = run_walk(cd, tour[: n + 1], session)
    res["walk"] = {
        "start": out["start"].tolist(),
        "target": out["target"].tolist(),
        "dx": out["dx"].tolist(),
        "steps": out["steps"].tolist(),
        "flags": out["flags"].tolist(),
        "cpu": time.process_time() - t0,
    }
    res["cycles"] = {}
    for cyc in cycles:
        walk = list(cyc) * reps + [cyc[0]]
        t0 = time.process_time()
        o = run_walk(cd, walk, session)
        dx = o["dx"][len(cyc) :]
        res["cycles"][cycle_name(cyc)] = {
            "mean_dx": float(np.nanmean(dx)) if np.isfinite(dx).any() else math.nan,
            "failed": int((~np.isfinite(dx)).sum()),
            "steps": float(o["steps"].mean()),
            "n": int(dx.size),
            "cpu": time.process_time() - t0,
        }
    return res


def key(model, rate, it, gain=True):
    return f"{model}@{rate}x{it}" + ("" if gain else "-nogain")


def compare(a: dict, b: dict, sd: np.ndarray) -> dict:
    """Metrics of run b against reference a."""
    fa, ta = np.array(a["walk"]["start"]), np.array(a["walk"]["target"])
    da, db_ = np.array(a["walk"]["dx"], dtype=float), np.array(b["walk"]["dx"], dtype=float)
    s = sd[fa, ta]
    z = np.abs(db_ - da) / s
    ok = np.isfinite(z)
    cyc = {}
    for name, ca in a["cycles"].items():
        cb = b["cycles"].get(name)
        if cb is not None:
            cyc[name] = 100.0 * (cb["mean_dx"] - ca["mean_dx"]) / abs(ca["mean_dx"])
    return {
        "median_sd": float(np.median(z[ok])) if ok.any() else math.nan,
        "w2se": float(np.mean(z[ok] <= 0.5)) if ok.any() else math.nan,
        "failed": int((~ok).sum()),
        "cycles": cyc,
    }


def fmt_cycles(c: dict, names) -> str:
    return " ".join(f"{c.get(n, math.nan):+6.1f}" for n in names)


def report(store: Path, db, top_names, only_model=None):
    runs = {}
    for p in sorted(store.glob("*.json")):
        r = json.loads(p.read_text())
        runs[p.stem] = r
    sd = db.std["dx"]
    models = sorted(
        {r["model"] for r in runs.values()},
        key=lambda m: ["point", "off", "patch"].index(m) if m in ["point", "off", "patch"] else 9,
    )
    if only_model:
        models = [m for m in models if m in only_model]
    for model in models:
        mine = {k: r for k, r in runs.items() if r["model"] == model and not k.endswith("-nogain")}
        if not mine:
            continue
        names = [n for n in top_names if all(n in r["cycles"] for r in mine.values())]
        print(f"\n=== model {model}: absolute values (session 0) ===")
        print("cycles: " + ", ".join(f"c{i}={n}" for i, n in enumerate(names)))
        print(
            f"{'setting':>10} {'cpu/tr ms':>9} {'steps/tr':>8} {'walk fails':>10} "
            + " ".join(f"{f'c{i}':>6}" for i in range(len(names)))
        )
        order = sorted(mine.values(), key=lambda r: (r["rate"], r["iterations"]))
        for r in order:
            w = r["walk"]
            cpu = 1000 * w["cpu"] / len(w["dx"])
            fails = int(sum(1 for f, x in zip(w["flags"], w["dx"], strict=False) if not math.isfinite(x)))
            print(
                f"{r['rate']:>5}x{r['iterations']:<4} {cpu:9.1f} {np.mean(w['steps']):8.1f} {fails:10d} "
                + " ".join(f"{r['cycles'][n]['mean_dx']:6.2f}" for n in names)
            )
        print(f"--- model {model}: refinements (b vs a) ---")
        print(
            f"{'a':>10} -> {'b':<10} {'med|d|/sd':>9} {'w2se':>5} {'max|cyc|%':>9}  "
            + " ".join(f"{f'c{i}':>6}" for i in range(len(names)))
        )
        pairs = []
        byset = {(r["rate"], r["iterations"]): r for r in order}
        for (ra, ia), a in byset.items():
            for (rb, ib), b in byset.items():
                kind = None
                if rb == 2 * ra and ib == 2 * ia:
                    kind = "h/2,2it*"
                elif rb == 2 * ra and ib == ia:
                    kind = "h/2"
                elif rb == ra and ib == 2 * ia:
                    kind = "2it"
                if kind:
                    pairs.append((kind, a, b))
        finest = max(byset)
        for _rf, _itf in [finest]:
            for s, a in byset.items():
                if s != finest and not any(p[1] is a and p[2] is byset[finest] for p in pairs):
                    pairs.append(("vs finest", a, byset[finest]))
        for kind, a, b in sorted(pairs, key=lambda p: (p[0] != "h/2,2it*", p[1]["rate"], p[1]["iterations"])):
            m = compare(a, b, sd)
            mx = max((abs(v) for v in m["cycles"].values() if math.isfinite(v)), default=math.nan)
            ok = ""
            if kind == "h/2,2it*":
                top = [n for n in names[: len(top_names) - 0] if n in TOP_ONLY]
                mxt = max(abs(m["cycles"][n]) for n in top) if top else math.nan
                verdict = "PASS" if m["median_sd"] <= 0.25 and mxt <= 2.5 else "fail"
                ok = f"  criterion {verdict} (top-10 max {mxt:.1f} %)"
            print(
                f"{a['rate']:>5}x{a['iterations']:<4} -> {b['rate']:>5}x{b['iterations']:<4} "
                f"{m['median_sd']:9.2f} {m['w2se']:5.2f} {mx:9.1f}  "
                + fmt_cycles(m["cycles"], names)
                + f"  [{kind}]{ok}"
            )


TOP_ONLY: set[str] = set()


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument(
        "--model", default="point", help="WorldConfig.pile_model: point (today), patch, patch-explicit, off (rigid)"
    )
    ap.add_argument("--settings", default="480x100", help="comma list of RATExITERATIONS, e.g. 480x100,960x200")
    ap.add_argument("--transitions", type=int, default=250, help="transitions of repeat 0's tour (default 250)")
    ap.add_argument("--reps", type=int, default=20, help="repetitions of each cycle (the first is discarded)")
    ap.add_argument(
        "--top", type=int, default=10, help="best simple cycles of the database to execute (plus 14-20, 2-14-20)"
    )
    ap.add_argument("--no-cycles", action="store_true", help="only the tour walk")
    ap.add_argument("--session", type=int, default=0, help="rig session (repeat index for the perturbation)")
    ap.add_argument("--no-scale-gain", dest="scale_gain", action="store_false", help="keep position_gain per step")
    ap.add_argument(
        "--out", type=Path, default=None, help="folder for the stored runs (JSON); runs stored there are reused"
    )
    ap.add_argument("--report", action="store_true", help="print the tables of every run stored in --out")
    ap.add_argument("--force", action="store_true", help="run again even if stored")
    args = ap.parse_args(argv)

    import qlab

    if not Path(qlab.__file__).resolve().is_relative_to(ROOT):
        print(f"warning: qlab imported from {qlab.__file__}, not from {ROOT}", file=sys.stderr)
    db = load_db()
    cycles, db_means = best_cycles(db, args.top)
    TOP_ONLY.update(cycle_name(c) for c in cycles[: args.top])
    names = [cycle_name(c) for c in cycles]
    if args.report:
        if args.out is None:
            ap.error("--report needs --out")
        print(
            "database 16-session mean dx of the cycles: "
            + ", ".join(f"{n}={db_means.get(n, math.nan):.2f}" for n in names)
        )
        report(args.out, db, names)
        return 0
    if args.out:
        args.out.mkdir(parents=True, exist_ok=True)
    for text in args.settings.split(","):
        rate, it = parse_setting(text)
        name = key(args.model, rate, it, args.scale_gain)
        path = args.out / f"{name}.json" if args.out else None
        if path is not None and path.exists() and not args.force:
            print(f"{name}: stored, skipped")
            continue
        t = time.time()
        res = run_setting(
            args.model,
            rate,
            it,
            args.transitions,
            [] if args.no_cycles else cycles,
            args.reps,
            args.scale_gain,
            args.session,
        )
        w = res["walk"]
        line = f"{name}: {len(w['dx'])} transitions, {np.mean(w['steps']):.1f} steps/tr, cpu {w['cpu']:.1f} s"
        if rate == 480 and it == 100 and args.session == 0:
            ref = db.samples["dx"][0, w["start"], w["target"]]
            err = np.abs(np.array(w["dx"]) - ref)
            line += f"; vs shipped repeat 0: max |d| {np.nanmax(err):.3g} mm"
        for n, c in res["cycles"].items():
            line += f"\n   cycle {n}: {c['mean_dx']:.3f} mm/tr ({c['failed']} failed, {c['steps']:.0f} steps/tr)"
        print(line + f"\n   wall {time.time() - t:.0f} s", flush=True)
        if path is not None:
            path.write_text(json.dumps(res))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
