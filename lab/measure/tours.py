"""Random Euler tours of the complete posture graph ([Hara], section 3.3: execute every transition).

The transitions of a robot with S postures form the complete directed graph with self-loops:
every node has in-degree = out-degree = S, so it is Eulerian. One closed walk of S*S transitions
visits every (s, s') exactly once, and the end posture of one transition is the start of the
next, so the robot never needs a reset. Each repeat of a build uses a different random tour, so
the history before each transition varies between repeats and averages out.
"""

from __future__ import annotations

import numpy as np
from qlab.seeding import make_rng


def random_euler_tour(n_states: int, seed, start: int = 0) -> np.ndarray:
    """A random closed walk over every ordered pair (self-loops included) exactly once.

    Hierholzer's algorithm on randomly ordered out-edge lists (iterative, O(S^2)).

    Args:
        n_states: number of postures S (>= 1).
        seed: int or SeedSequence for the edge order.
        start: posture the tour starts and ends at.

    Returns:
        int64 array of S*S + 1 postures; ``tour[0] == tour[-1] == start`` and the pairs
        ``(tour[k], tour[k+1])`` are all S*S transitions, each once.
    """
    if n_states < 1:
        raise ValueError("n_states must be >= 1")
    if not 0 <= start < n_states:
        raise ValueError(f"start {start} outside 0..{n_states - 1}")
    rng = make_rng(seed)
    # out-edges of every node in random order; pop from the end
    succ = [list(rng.permutation(n_states)) for _ in range(n_states)]
    stack = [start]
    path: list[int] = []
    while stack:
        v = stack[-1]
        if succ[v]:
            stack.append(int(succ[v].pop()))
        else:
            path.append(stack.pop())
    path.reverse()
    return np.asarray(path, dtype=np.int64)


def tour_pairs(tour: np.ndarray) -> np.ndarray:
    """(len-1, 2) array of the (from, to) transitions of a walk."""
    tour = np.asarray(tour)
    return np.stack([tour[:-1], tour[1:]], axis=1)


def cycle_walk(cycle, n_cycles: int) -> list[int]:
    """A walk that settles in ``cycle[0]`` and goes round the cycle ``n_cycles`` times."""
    c = [int(p) for p in cycle]
    return [c[0]] + (c[1:] + c[:1]) * n_cycles
