"""The grid world of [Park 2004] (section 2.2) as a :class:`qlab.offline.mdp.TabularMDP`.

[Park 2004] shows its 17 x 17 grid world only in a figure that the text lost, so this module fixes
one layout (:data:`LAYOUT`) and keeps it: the success state in the centre, the four start
states in the corners (trial i starts in corner i mod 4, "the start state is changed by the
index number"), and 16 fail states in a pinwheel of four 4-cell walls around the centre, each
leaving a gap, so every corner has a safe path but the short ones pass next to fail states::

    S . . . . . . . . . . . . . . . S      row 0
    . . . . . . . . . . . . . . . . .
    . . . . . . . . . . . . . . . . .
    . . . . . . . . . . . . . . . . .
    . . . . . . . . . . . . . . . . .
    . . . . . . F F F F . . . . . . .      row 5: cols 6-9
    . . . . . . . . . . . F . . . . .      col 11: rows 6-9
    . . . . . F . . . . . F . . . . .      col 5: rows 7-10
    . . . . . F . . G . . F . . . . .      G = (8, 8)
    . . . . . F . . . . . F . . . . .
    . . . . . F . . . . . . . . . . .
    . . . . . . . F F F F . . . . . .      row 11: cols 7-10
    . . . . . . . . . . . . . . . . .
    . . . . . . . . . . . . . . . . .
    . . . . . . . . . . . . . . . . .
    . . . . . . . . . . . . . . . . .
    S . . . . . . . . . . . . . . . S      row 16

State id = 17 * row + col. Actions: 0 north (row - 1), 1 south, 2 east (col + 1), 3 west; an
action that would leave the grid does not exist, so edge cells have 3 actions (corners 2).
Entering the success state gives +100, entering a fail state -100 (a failure), every other
step 0; success and fail states are terminal.

Two further layouts of the same kind (:data:`LAYOUTS`: "bars", "scatter") test whether a
finding depends on the drawing. The comparison of [Park 2004] Fig. 3 lives here too, once, for
the CLI, the studies and the report: :func:`compare` (one layout: convergence ratio per trial
count of Q-learning and two-mode Q-learning, with the spread over iterations, the trials cut by
the safeguard cap, and Q-learning at two-mode's update counts), :func:`study` (several layouts)
and :func:`better_learner` (the one rule for "which learner is better"). Every parameter the
paper leaves open has its default in :data:`GRID_DEFAULTS`.
"""

from __future__ import annotations

import numpy as np
from qlab.errors import QlabError
from qlab.offline.mdp import TabularMDP
from qlab.paper import PARK_GRID

__all__ = [
    "LAYOUT",
    "LAYOUTS",
    "ACTIONS",
    "SUCCESS_REWARD",
    "FAIL_REWARD",
    "GRID_DEFAULTS",
    "PAPER_GRID",
    "parse_layout",
    "gridworld",
    "better_learner",
    "compare",
    "study",
    "compare_learners",
    "check_params",
]

SUCCESS_REWARD = 100.0  # [Park 2004], 2.2
FAIL_REWARD = -100.0  # [Park 2004], 2.2
ACTIONS = ("north", "south", "east", "west")
_MOVES = ((-1, 0), (1, 0), (0, 1), (0, -1))

LAYOUT = """
S...............S
.................
.................
.................
.................
......FFFF.......
...........F.....
.....F.....F.....
.....F..G..F.....
.....F.....F.....
.....F...........
.......FFFF......
.................
.................
.................
.................
S...............S
"""


def parse_layout(layout: str) -> tuple[np.ndarray, list[int]]:
    """Parse a layout drawing into a cell-type grid and the ordered start states.

    Args:
        layout: rows of equal length; "." free, "S" start, "F" fail, "G" success. Start states
            are numbered in reading order, except that corners go clockwise from the top left
            (so the default layout's start rotates around the grid).

    Returns:
        (grid of characters, start state ids).
    """
    rows = [line.strip() for line in layout.strip().splitlines() if line.strip()]
    if not rows or len({len(r) for r in rows}) != 1:
        raise QlabError("a grid layout needs rows of equal length")
    grid = np.array([list(r) for r in rows])
    bad = set(np.unique(grid)) - set(".SFG")
    if bad:
        raise QlabError(f"unknown layout character(s) {sorted(bad)}; use . S F G")
    if (grid == "G").sum() < 1:
        raise QlabError("a grid layout needs a success state G")
    n_r, n_c = grid.shape
    starts = [int(r * n_c + c) for r, c in zip(*np.nonzero(grid == "S"), strict=True)]
    if not starts:
        raise QlabError("a grid layout needs at least one start state S")
    corners = [0, n_c - 1, n_r * n_c - 1, (n_r - 1) * n_c]  # clockwise from top left
    ordered = [s for s in corners if s in starts] + [s for s in starts if s not in corners]
    return grid, list(dict.fromkeys(ordered))


def gridworld(layout: str = LAYOUT) -> TabularMDP:
    """The grid world of [Park 2004] section 2.2 (default: the fixed 17 x 17 :data:`LAYOUT`)."""
    grid, starts = parse_layout(layout)
    n_r, n_c = grid.shape
    n = n_r * n_c
    flat = grid.ravel()
    nxt = np.tile(np.arange(n, dtype=np.int64)[:, None], (1, 4))
    valid = np.zeros((n, 4), dtype=bool)
    for s in range(n):
        r, c = divmod(s, n_c)
        for a, (dr, dc) in enumerate(_MOVES):
            rr, cc = r + dr, c + dc
            if 0 <= rr < n_r and 0 <= cc < n_c:
                valid[s, a] = True
                nxt[s, a] = rr * n_c + cc
    terminal = (flat == "G") | (flat == "F")
    valid[terminal] = False
    kind = flat[nxt]
    reward = np.where(valid & (kind == "G"), SUCCESS_REWARD, 0.0)
    reward = np.where(valid & (kind == "F"), FAIL_REWARD, reward)
    failure = valid & (kind == "F")
    return TabularMDP(
        next_state=nxt,
        reward=reward,
        failure=failure,
        terminal=terminal,
        start_states=np.array(starts, dtype=np.int64),
        valid=valid,
        physical=reward.copy(),
        unit="points",
        name=f"gridworld-{n_r}x{n_c}",
    )


# Two further layouts of the same kind (4 corner starts, 16 fail states, the success state in
# the centre), because the paper's own figure is lost and a finding that holds on one layout
# only is a finding about that layout. "bars": two 8-cell walls across the grid, above and
# below the centre. "scatter": 16 isolated fail cells drawn once (numpy default_rng(2004) over
# the free cells at least two steps from the success state and the corners) and kept.
LAYOUTS = {
    "pinwheel": LAYOUT,
    "bars": """
S...............S
.................
.................
.................
....FFFFFFFF.....
.................
.................
.................
........G........
.................
.................
.................
.....FFFFFFFF....
.................
.................
.................
S...............S
""",
    "scatter": """
S.F.............S
..F..............
........F........
.................
.............F...
.................
.................
................F
........G........
...F.F........F..
......F........F.
......FF.........
.....F...........
...........F.....
.............F...
..........F......
S...............S
""",
}

# What [Park 2004] 2.2 fixes for the grid: c = 2, pNmin = 0.1, eta = 0.9, 1 - epsilon = 0.99,
# 300 / 1000 / 3000 trials, 20 iterations, Boltzmann selection for both learners.
PAPER_GRID = dict(PARK_GRID)  # qlab.paper holds the numbers
TRIALS = (300, 1000, 3000)
ITERATIONS = 20

# What it leaves open, with qlab's defaults: alpha and gamma are its robot experiment's
# (section 3.2: 0.1 and 0.9); tau = 10 is the Boltzmann scale of Q values up to 100 (a Q
# difference of 10 changes an action's weight e-fold); the table starts at 0; and the
# "next-trial" reading of pmax(k) = eta^(k - kf) (qlab.offline.learners.LearnerConfig).
# The paper states no trial cap: max_episode_steps is a safeguard far above any trial's length
# (the longest trial measured at the defaults, 20 iterations x 3000 trials of both learners on
# each layout, was 4103 steps), and every result reports how many trials it cut.
GRID_DEFAULTS = {
    "alpha": 0.1,
    "gamma": 0.9,
    "tau": 10.0,
    "q_init": 0.0,
    "failure_memory": "next-trial",
    "max_episode_steps": 1_000_000,
}
COMPARE_DEFAULTS = GRID_DEFAULTS  # the name the analysis code imported before the study existed

MAX_TRIALS = 1_000_000  # per trial count and run
MAX_ITERATIONS = 1000
MAX_EPISODE_STEPS = 1_000_000_000  # the largest safeguard cap one may set

# "Which learner is better", decided once for the CLI, the studies and the report: the
# difference of mean convergence ratios (two-mode minus Q) against its standard error
# sqrt(s_q^2 / n_q + s_t^2 / n_t) over the independent iterations; a learner is better when
# the difference exceeds BETTER_Z standard errors in its favour, otherwise "neither".
BETTER_Z = 2.0


def better_learner(q_ratios, two_mode_ratios, *, z: float = BETTER_Z) -> dict:
    """Which learner reached the higher convergence ratio, beyond the spread over iterations.

    Args:
        q_ratios: convergence ratios of the Q-learning runs (one per iteration).
        two_mode_ratios: those of the two-mode runs.
        z: how many standard errors the difference of means must exceed.

    Returns:
        ``{"better": "two-mode" | "q" | "neither", "difference": mean two-mode - mean Q,
        "relative": difference / mean Q, "se": its standard error, "z": difference / se,
        "two_mode_ahead": share of iterations i where two-mode's ratio beats Q's}``. With fewer
        than 2 iterations on either side the spread is unknown: ``better`` is "neither" and
        ``se`` and ``z`` are None (as is any value that is not finite).
    """
    a = np.asarray(q_ratios, dtype=np.float64)
    b = np.asarray(two_mode_ratios, dtype=np.float64)
    if a.size < 1 or b.size < 1:
        raise QlabError("better_learner needs at least one ratio per learner")
    diff = float(b.mean() - a.mean())
    if a.size < 2 or b.size < 2:
        se = float("nan")
    else:
        se = float(np.sqrt(a.var(ddof=1) / a.size + b.var(ddof=1) / b.size))
    if not np.isfinite(se):
        better, zval = "neither", float("nan")
    elif se == 0.0:
        zval = 0.0 if diff == 0 else float(np.sign(diff) * np.inf)
        better = "neither" if diff == 0 else ("two-mode" if diff > 0 else "q")
    else:
        zval = diff / se
        better = "two-mode" if zval > z else ("q" if zval < -z else "neither")
    n = min(a.size, b.size)

    def finite(x: float) -> float | None:  # JSON has no NaN or infinity: unknown is null
        return float(x) if np.isfinite(x) else None

    return {
        "better": better,
        "difference": diff,
        "relative": finite(diff / float(a.mean())) if a.mean() != 0 else None,
        "se": finite(se),
        "z": finite(zval),
        "two_mode_ahead": float(np.mean(b[:n] > a[:n])),
    }


def _check_count(name: str, value, maximum: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int | np.integer):
        raise QlabError(f"{name} must be an integer, got {value!r}")
    if not 1 <= value <= maximum:
        raise QlabError(f"{name} must lie in [1, {maximum:,}], got {value!r}")
    return int(value)


def _layout_text(layout: str) -> tuple[str, str]:
    if layout in LAYOUTS:
        return layout, LAYOUTS[layout]
    if "\n" in layout.strip():
        return "custom", layout
    raise QlabError(f"unknown layout {layout!r}; choose one of {', '.join(LAYOUTS)} or give a drawing")


def _check_reachable(mdp: TabularMDP, name: str) -> None:
    """Every start must reach the success state without a failure (else trials never succeed)."""
    reach = np.zeros(mdp.n_states, dtype=bool)
    success = mdp.valid & (mdp.reward > 0)
    reach[np.unique(np.nonzero(success)[0])] = True
    for _ in range(mdp.n_states):
        nxt = mdp.valid & ~mdp.done & reach[mdp.next_state]
        new = reach | nxt.any(axis=1)
        if (new == reach).all():
            break
        reach = new
    if not reach[mdp.start_states].all():
        raise QlabError(f"layout {name!r}: a start state cannot reach the success state without failing")


def check_params(layouts, **params) -> None:
    """Raise :class:`QlabError` for a bad layout or learner parameter before any run starts.

    Args:
        layouts: layout names or drawings.
        **params: :func:`compare`'s keyword arguments (alpha, gamma, tau, q_init,
            failure_memory, max_episode_steps, equal_updates).
    """
    from qlab.offline.learners import LearnerConfig

    known = {"alpha", "gamma", "tau", "q_init", "failure_memory", "max_episode_steps", "equal_updates"}
    unknown = set(params) - known
    if unknown:
        raise QlabError(f"unknown grid-world parameter(s) {sorted(unknown)}; known: {sorted(known)}")
    layouts = list(layouts)
    if not layouts:
        raise QlabError("give at least one layout")
    for lay in layouts:
        name, text = _layout_text(lay)
        _check_reachable(gridworld(text), name)
    cfg = {k: params[k] for k in ("alpha", "gamma", "tau", "q_init", "failure_memory") if k in params}
    LearnerConfig(learner="two-mode", policy="boltzmann", **cfg, **PAPER_GRID)
    if "max_episode_steps" in params:
        _check_count("max_episode_steps", params["max_episode_steps"], MAX_EPISODE_STEPS)


def compare(
    trials=TRIALS,
    iterations: int = ITERATIONS,
    *,
    layout: str = "pinwheel",
    seed: int = 0,
    alpha: float = GRID_DEFAULTS["alpha"],
    gamma: float = GRID_DEFAULTS["gamma"],
    tau: float = GRID_DEFAULTS["tau"],
    q_init: float = GRID_DEFAULTS["q_init"],
    failure_memory: str = GRID_DEFAULTS["failure_memory"],
    max_episode_steps: int = GRID_DEFAULTS["max_episode_steps"],
    equal_updates: bool = True,
    progress=None,
) -> dict:
    """[Park 2004] Fig. 3 on one layout: convergence ratio of Q-learning vs two-mode Q-learning.

    For every trial count, ``iterations`` independent runs of each learner (both Boltzmann,
    iteration i of both learners seeded by child i of ``seed``, the same child for every trial
    count) learn from scratch for that many trials; each final table's convergence ratio
    Q / Q* (:func:`qlab.offline.exact.convergence_ratio`) is recorded. Two-mode Q-learning
    avoids fail states, so its trials are longer and it makes more updates per trial: with
    ``equal_updates`` a third set of Q-learning runs gets exactly as many updates as the
    two-mode run of the same iteration made (the per-update comparison).

    Args:
        trials: trial counts (each in [1, :data:`MAX_TRIALS`]).
        iterations: runs per learner and trial count (in [1, :data:`MAX_ITERATIONS`]).
        layout: a name in :data:`LAYOUTS` or a drawing (see :func:`parse_layout`).
        seed: root seed (int >= 0).
        alpha: learning rate.
        gamma: discount rate.
        tau: Boltzmann temperature (reward points).
        q_init: initial Q value of every entry.
        failure_memory: the two-mode reading of pmax (see ``LearnerConfig``).
        max_episode_steps: the safeguard cap on a trial's length; cut trials are counted.
        equal_updates: also run Q-learning at two-mode's update counts.
        progress: optional callable called with the number of runs finished so far.

    Returns:
        ``{"layout", "trials", "iterations", "seed", "params", "q", "two_mode",
        "q_equal_updates", "per_trial", "per_update"}``. Each learner entry holds, per trial
        count, ``mean`` / ``std`` of the ratio over iterations, ``ratios`` (every iteration's),
        ``updates`` (mean updates per run), ``trial_length`` (mean updates per trial) and
        ``cut`` (trials cut by the cap, summed over iterations). ``per_trial`` and
        ``per_update`` hold one :func:`better_learner` verdict per trial count (two-mode vs Q
        at equal trials, and vs Q at equal updates).
    """
    from qlab.offline.exact import convergence_ratio, value_iteration
    from qlab.offline.learners import LearnerConfig, learn
    from qlab.seeding import spawn

    trial_list = [_check_count("trials", t, MAX_TRIALS) for t in (trials if not isinstance(trials, int) else [trials])]
    if not trial_list:
        raise QlabError("give at least one trial count")
    iterations = _check_count("iterations", iterations, MAX_ITERATIONS)
    max_episode_steps = _check_count("max_episode_steps", max_episode_steps, MAX_EPISODE_STEPS)
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
        raise QlabError(f"seed must be an integer >= 0, got {seed!r}")
    name, text = _layout_text(layout)
    mdp = gridworld(text)
    _check_reachable(mdp, name)
    q_star = value_iteration(mdp, gamma)
    seeds = spawn(int(seed), iterations)
    common = {"policy": "boltzmann", "alpha": alpha, "gamma": gamma, "tau": tau, "q_init": q_init, **PAPER_GRID}
    configs = {
        "q": LearnerConfig(learner="q", failure_memory=failure_memory, **common),
        "two_mode": LearnerConfig(learner="two-mode", failure_memory=failure_memory, **common),
    }
    done_runs = 0

    def tick(n: int) -> None:
        nonlocal done_runs
        done_runs += n
        if progress is not None:
            progress(done_runs)

    def summarise(runs) -> dict:
        ratios = [convergence_ratio(mdp, r.q, q_star) for r in runs]
        steps = [r.steps for r in runs]
        n_trials = [max(r.trials, 1) for r in runs]
        return {
            "ratios": ratios,
            "mean": float(np.mean(ratios)),
            "std": float(np.std(ratios, ddof=1)) if len(ratios) > 1 else 0.0,
            "updates": float(np.mean(steps)),
            "trial_length": float(np.mean(np.divide(steps, n_trials))),
            "cut": int(sum(r.truncated for r in runs)),
        }

    per: dict[str, list[dict]] = {"q": [], "two_mode": [], "q_equal_updates": []}
    for n_trials in trial_list:
        by_learner = {}
        for key, cfg in configs.items():
            runs = []
            for sd in seeds:
                runs.extend(learn(mdp, cfg, [sd], trials=n_trials, eval_every=0, max_episode_steps=max_episode_steps))
                tick(1)
            by_learner[key] = runs
            per[key].append(summarise(runs))
        if equal_updates:
            runs = []
            for sd, tm in zip(seeds, by_learner["two_mode"], strict=True):
                runs.extend(learn(mdp, configs["q"], [sd], steps=max(tm.steps, 1), eval_every=0))
                tick(1)
            per["q_equal_updates"].append(summarise(runs))

    def columns(items: list[dict]) -> dict:
        return {k: [it[k] for it in items] for k in ("mean", "std", "ratios", "updates", "trial_length", "cut")}

    out = {
        "layout": name,
        "trials": trial_list,
        "iterations": iterations,
        "seed": int(seed),
        "params": {
            "alpha": float(alpha),
            "gamma": float(gamma),
            "tau": float(tau),
            "q_init": float(q_init),
            "failure_memory": failure_memory,
            "max_episode_steps": int(max_episode_steps),
            **PAPER_GRID,
        },
        "q": columns(per["q"]),
        "two_mode": columns(per["two_mode"]),
        "per_trial": [better_learner(q["ratios"], t["ratios"]) for q, t in zip(per["q"], per["two_mode"], strict=True)],
    }
    if equal_updates:
        out["q_equal_updates"] = columns(per["q_equal_updates"])
        out["per_update"] = [
            better_learner(q["ratios"], t["ratios"])
            for q, t in zip(per["q_equal_updates"], per["two_mode"], strict=True)
        ]
    return out


def study(
    trials=TRIALS,
    iterations: int = ITERATIONS,
    *,
    layouts=tuple(LAYOUTS),
    seed: int = 0,
    progress=None,
    **params,
) -> dict:
    """:func:`compare` on several layouts with the same seeds and parameters.

    Args:
        trials: trial counts.
        iterations: runs per learner, trial count and layout.
        layouts: layout names (or drawings); default all of :data:`LAYOUTS`.
        seed: root seed, the same for every layout.
        progress: optional callable called with the number of runs finished over all layouts.
        **params: further :func:`compare` arguments (alpha, gamma, tau, q_init,
            failure_memory, max_episode_steps, equal_updates).

    Returns:
        ``{"trials", "iterations", "seed", "params", "runs", "layouts": {name: compare(...)},
        "summary": {"per_trial": [...], "per_update": [...]}}`` where each summary entry counts,
        per trial count, the layouts on which two-mode, Q or neither was better.
    """
    layouts = list(layouts)
    if not layouts:
        raise QlabError("give at least one layout")
    offset = 0
    results = {}
    for lay in layouts:

        def hook(n, base=offset):
            if progress is not None:
                progress(base + n)

        res = compare(trials, iterations, layout=lay, seed=seed, progress=hook, **params)
        offset += len(res["trials"]) * res["iterations"] * (3 if "q_equal_updates" in res else 2)
        key = res["layout"] if res["layout"] not in results else f"{res['layout']}-{len(results)}"
        results[key] = res
    first = next(iter(results.values()))
    summary = {}
    for kind in ("per_trial", "per_update"):
        if kind not in first:
            continue
        rows = []
        for i in range(len(first["trials"])):
            verdicts = [r[kind][i]["better"] for r in results.values()]
            rows.append({v: verdicts.count(v) for v in ("two-mode", "q", "neither")})
        summary[kind] = rows
    return {
        "trials": first["trials"],
        "iterations": first["iterations"],
        "seed": first["seed"],
        "params": first["params"],
        "runs": offset,
        "layouts": results,
        "summary": summary,
    }


def runs_needed(n_trials: int, iterations: int, n_layouts: int, *, equal_updates: bool = True) -> int:
    """How many learning runs :func:`study` makes (for a progress bar)."""
    return n_trials * iterations * n_layouts * (3 if equal_updates else 2)


def compare_learners(trials=TRIALS, iterations: int = ITERATIONS, *, seed: int = 0, **params) -> dict:
    """:func:`compare` on the default layout (the name the analysis code called first)."""
    return compare(trials, iterations, seed=seed, **params)
