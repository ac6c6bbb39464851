"""The grid world of seed 000 (section 2.2) as a :class:`lab.offline.mdp.TabularMDP`.

Seed 000 shows its 17 x 17 grid world only in a figure that the text lost, so this module fixes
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
"""

from __future__ import annotations

import numpy as np

from lab.errors import QlabError
from lab.offline.mdp import TabularMDP

__all__ = ["LAYOUT", "ACTIONS", "SUCCESS_REWARD", "FAIL_REWARD", "parse_layout", "gridworld"]

SUCCESS_REWARD = 100.0  # seed 000, 2.2
FAIL_REWARD = -100.0  # seed 000, 2.2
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
    """The grid world of seed 000 section 2.2 (default: the fixed 17 x 17 :data:`LAYOUT`)."""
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


# Learning parameters of the comparison. Seed 000 gives c, pNmin, eta and 1 - epsilon for the
# grid (section 2.2) but not alpha, gamma or tau: alpha and gamma are its robot experiment's
# (section 3.2); tau is this project's choice (the Boltzmann scale of Q values up to 100).
COMPARE_DEFAULTS = {"alpha": 0.1, "gamma": 0.9, "tau": 10.0, "max_episode_steps": 1000}


def compare_learners(
    trials=(300, 1000, 3000),
    iterations: int = 20,
    *,
    seed: int = 0,
    alpha: float = COMPARE_DEFAULTS["alpha"],
    gamma: float = COMPARE_DEFAULTS["gamma"],
    tau: float = COMPARE_DEFAULTS["tau"],
    max_episode_steps: int = COMPARE_DEFAULTS["max_episode_steps"],
    layout: str = LAYOUT,
) -> dict:
    """Seed 000 Fig. 3: convergence ratio of Q-learning vs two-mode Q-learning on the grid.

    For every trial count, ``iterations`` independent runs of each learner (both with Boltzmann
    selection, the same seeds for both) learn from scratch; the convergence ratio Q / Q* of
    each final table is averaged.

    Returns:
        ``{"trials": [...], "iterations": n, "params": {...}, "q": {"mean": [...], "std":
        [...]}, "two_mode": {...}}`` with one entry per trial count.
    """
    from lab.offline.exact import convergence_ratio, value_iteration
    from lab.offline.learners import LearnerConfig, learn
    from lab.seeding import spawn

    trial_list = [int(t) for t in trials]
    if not trial_list or min(trial_list) < 1:
        raise QlabError("trials must be positive integers")
    if isinstance(iterations, bool) or not isinstance(iterations, int) or iterations < 1:
        raise QlabError(f"iterations must be an integer >= 1, got {iterations!r}")
    mdp = gridworld(layout)
    q_star = value_iteration(mdp, gamma)
    seeds = spawn(seed, iterations)
    out = {
        "trials": trial_list,
        "iterations": iterations,
        "seed": seed,
        "params": {
            "alpha": alpha,
            "gamma": gamma,
            "tau": tau,
            "max_episode_steps": max_episode_steps,
            "c": 2,
            "p_min": 0.1,
            "eta": 0.9,
            "p_cap": 0.99,
        },
    }
    for key, learner in (("q", "q"), ("two_mode", "two-mode")):
        cfg = LearnerConfig(learner=learner, policy="boltzmann", alpha=alpha, gamma=gamma, tau=tau)
        means, stds, steps = [], [], []
        for n_trials in trial_list:
            runs = learn(
                mdp,
                cfg,
                seeds,
                trials=n_trials,
                eval_every=0,
                max_episode_steps=max_episode_steps,
            )
            ratios = [convergence_ratio(mdp, r.q, q_star) for r in runs]
            means.append(float(np.mean(ratios)))
            stds.append(float(np.std(ratios)))
            steps.append(float(np.mean([r.steps for r in runs])))
        out[key] = {"mean": means, "std": stds, "steps": steps}
    return out
