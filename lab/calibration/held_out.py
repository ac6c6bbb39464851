"""What the calibration did not fit: held-out claims on the rebuilt databases, how sure an optimum is."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
from qlab.calibration.model import best_cycle, cycle_speed
from qlab.errors import QlabError
from qlab.robots import load_robot
from qlab.units import direction_deg, wrap_deg


# ----- how sure is an optimum ------------------------------------------------------------------
def optimum_stability(samples: np.ndarray, *, n_boot: int = 200, seed: int = 0) -> dict:
    """The best cycle of a table of repeated measurements, and how often it stays the best.

    The repeats (first axis) are resampled with replacement ``n_boot`` times; for each resample the
    mean table's best cycle (Karp) is compared with the full table's.

    Args:
        samples: (R, S, S) measured travel (e.g. a database's ``samples/dx``), NaN where missing.
        n_boot: bootstrap resamples.
        seed: seeds the resampling.

    Returns:
        dict: ``cycle`` (postures), ``mm_per_step``, ``fraction`` (share of resamples in which
        the same cycle is the best), ``runner_up`` (the cycle most often best otherwise, or None)
        and ``n_boot``.
    """
    from qlab.seeding import make_rng

    x = np.asarray(samples, dtype=float)
    if x.ndim != 3 or x.shape[1] != x.shape[2] or x.shape[0] < 1:
        raise QlabError(f"samples must be (repeats, S, S), got shape {x.shape}")
    if isinstance(n_boot, bool) or not isinstance(n_boot, int) or n_boot < 1:
        raise QlabError(f"n_boot must be a positive integer, got {n_boot!r}")
    full = _nanmean(x)
    best, mm = best_cycle(full)
    rng = make_rng(seed)
    wins = 0
    others: dict[tuple[int, ...], int] = {}
    for _ in range(n_boot):
        idx = rng.integers(0, x.shape[0], x.shape[0])
        cyc, _ = best_cycle(_nanmean(x[idx]))
        if cyc == best:
            wins += 1
        else:
            others[cyc] = others.get(cyc, 0) + 1
    runner = max(others, key=others.get) if others else None
    return {
        "cycle": list(best),
        "mm_per_step": mm,
        "fraction": wins / n_boot,
        "runner_up": list(runner) if runner else None,
        "n_boot": n_boot,
    }


def _nanmean(x: np.ndarray) -> np.ndarray:
    """Mean over the first axis ignoring NaN (all-NaN cells stay NaN, silently)."""
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        return np.nanmean(x, axis=0)


# ----- held-out predictions ---------------------------------------------------------------------
def _rotation_correlations(db, symmetry: str) -> dict[str, float]:
    """Correlation of each transition's mean (dx, dy, dyaw) with its image's under a symmetry."""
    spec = load_robot(db.robot)
    sym = spec.symmetry(symmetry)
    m = np.asarray(sym.displacement)
    sm = np.asarray(sym.state_map)
    dx, dy, dyaw = (np.asarray(db.mean[k]) for k in ("dx", "dy", "dyaw"))
    # the image of s -> s' is sm[s] -> sm[s']: its displacement is m @ (dx, dy), its turn yaw_sign * dyaw
    img = lambda a: a[np.ix_(sm, sm)]  # noqa: E731  (image table: [s, s'] -> value at [sm[s], sm[s']])
    want_x = m[0, 0] * dx + m[0, 1] * dy
    want_y = m[1, 0] * dx + m[1, 1] * dy
    ok = np.isfinite(dx) & np.isfinite(img(dx))
    corr = lambda a, b: float(np.corrcoef(a[ok], b[ok])[0, 1])  # noqa: E731
    return {
        "dx": corr(want_x, img(dx)),
        "dy": corr(want_y, img(dy)),
        "dyaw": corr(sym.yaw_sign * dyaw, img(dyaw)),
    }


def held_out_claims(databases: str | Path, *, n_boot: int = 200, seed: int = 0) -> dict:
    """Every claim of [Hara] the calibration did not fit, measured on the databases in a folder.

    Compares the paper's number with ours; nothing here feeds back into the fit. Needs
    ``caterpillar-{flat,uphill,downhill}.h5`` and ``starfish-flat.h5``.

    Returns:
        dict with ``claims`` (claim, paper, ours, unit, holds), ``optima`` (per database: best
        cycle, mm/step, bootstrap fraction it stays best, runner-up) and ``forms_by_terrain``
        (the 3 x 3 table: the optimum of each terrain, mm/step on every terrain).
    """
    from qlab.formats import reward_db
    from qlab.paper import HARA_RESULTS

    folder = Path(databases)
    dbs = {}
    for name in ("caterpillar-flat", "caterpillar-uphill", "caterpillar-downhill", "starfish-flat"):
        dbs[name] = reward_db.read(folder / f"{name}.h5")
    optima = {name: optimum_stability(db.samples["dx"], n_boot=n_boot, seed=seed) for name, db in dbs.items()}
    claims = []
    # the fitted targets, reported beside the held-out ones for reference (marked fitted)
    flat = dbs["caterpillar-flat"].mean["dx"]
    type_d = tuple(HARA_RESULTS["type_d_form"])
    claims.append(
        {
            "claim": "Type D (2-14-20) travel on flat carpet (fitted)",
            "paper": HARA_RESULTS["caterpillar_mm_per_step"],
            "ours": cycle_speed(flat, type_d),
            "unit": "mm/step",
            "fitted": True,
        }
    )
    claims.append(
        {
            "claim": "Type D is the best cycle on flat carpet (fitted)",
            "paper": "-".join(map(str, type_d)),
            "ours": "-".join(map(str, optima["caterpillar-flat"]["cycle"])),
            "unit": "cycle",
            "fitted": True,
            "holds": _same_cycle(optima["caterpillar-flat"]["cycle"], type_d),
        }
    )
    # slopes, Fig. 11: the form of each terrain, 20 steps on every terrain (per step here)
    terrains = ("flat", "uphill", "downhill")
    forms = {t: optima[f"caterpillar-{t}"]["cycle"] for t in terrains}
    table = {f: {t: cycle_speed(dbs[f"caterpillar-{t}"].mean["dx"], forms[f]) for t in terrains} for f in terrains}
    for terrain, form_name in (("uphill", "ascending"), ("downhill", "descending")):
        best_on = max(terrains, key=lambda f, t=terrain: table[f][t])
        claims.append(
            {
                "claim": f"the {form_name} form is the best of the three forms {terrain} (Fig. 11)",
                "paper": form_name,
                "ours": {"flat": "normal", "uphill": "ascending", "downhill": "descending"}[best_on],
                "unit": "form",
                "holds": best_on == terrain,
                "detail": {f: table[f][terrain] for f in terrains},
            }
        )
    star = optima["starfish-flat"]
    cat_best = optima["caterpillar-flat"]["mm_per_step"]
    claims.append(
        {
            "claim": "starfish travel per step, best +x cycle (5.1)",
            "paper": HARA_RESULTS["starfish_mm_per_step"],
            "ours": star["mm_per_step"],
            "unit": "mm/step",
        }
    )
    claims.append(
        {
            "claim": "starfish / caterpillar travel per step (5.1: 'twice')",
            "paper": HARA_RESULTS["starfish_over_caterpillar"],
            "ours": star["mm_per_step"] / cat_best,
            "unit": "ratio",
        }
    )
    heading = _cycle_heading(dbs["starfish-flat"], star["cycle"])
    claims.append(
        {
            "claim": "the starfish's best +x cycle moves along +x (5.1, Fig. 15)",
            "paper": 0.0,
            "ours": heading,
            "unit": "deg",
            "holds": abs(wrap_deg(heading)) <= 22.5,
        }
    )
    corr = _rotation_correlations(dbs["starfish-flat"], "rotate_90")
    claims.append(
        {
            "claim": "starfish +x / +y symmetry: transitions and their 90-degree images agree (5.1)",
            "paper": "symmetric robot",
            "ours": corr,
            "unit": "correlation",
            "holds": corr["dx"] >= 0.99 and corr["dy"] >= 0.99 and corr["dyaw"] >= 0.95,
        }
    )
    for w, s, aim in ((0.5, 1, 45.0), (-0.5, 1, 225.0)):
        heading = _weighting_rule_heading(dbs["starfish-flat"], w, s)
        err = wrap_deg(heading - aim)
        claims.append(
            {
                "claim": f"weighting rule w = {w:+g}, s = {s:+d} heads towards {aim:g} deg (5.2)",
                "paper": aim,
                "ours": heading,
                "unit": "deg",
                "holds": abs(err) <= 22.5,
            }
        )
    return {
        "claims": claims,
        "optima": optima,
        "forms_by_terrain": {"forms": forms, "mm_per_step": table},
        "n_boot": n_boot,
        "databases": {name: db.attrs.get("created_utc", "") for name, db in dbs.items()},
    }


def _same_cycle(a, b) -> bool:
    a, b = list(a), list(b)
    return len(a) == len(b) and any(a[i:] + a[:i] == b for i in range(len(a)))


def _weighting_rule_heading(db, w: float, s: int) -> float:
    """Direction (deg) of the best cycle under [Hara] 5.2's rule r = w rx + s sgn(w) (1 - |w|) ry."""
    rx, ry = np.asarray(db.reward["rx"]), np.asarray(db.reward["ry"])
    r = w * rx + s * math.copysign(1.0, w) * (1.0 - abs(w)) * ry
    cyc, _ = best_cycle(r)
    return _cycle_heading(db, cyc)


def _cycle_heading(db, cycle) -> float:
    """Direction (deg, counter-clockwise from +x) of the summed mean travel of a cycle's steps."""
    c = list(cycle)
    steps = list(zip(c, c[1:] + c[:1], strict=True))
    dx = sum(db.mean["dx"][a, b] for a, b in steps)
    dy = sum(db.mean["dy"][a, b] for a, b in steps)
    return direction_deg(dx, dy)
