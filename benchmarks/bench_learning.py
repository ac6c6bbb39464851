"""Off-line learning throughput: compiled loop vs a plain-Python loop of the same algorithm.

Starfish-sized problem (81 postures, 81 actions, T[s, a] = a), random-policy Q-learning
([Hara] eq. (1)), alpha 0.9, gamma 0.9, one core. Both loops draw the same random stream,
and the benchmark checks that they produce the same Q table bit for bit on a common prefix.
The compiled loop runs as built (ahead of time after ``python -m qlab.offline.compiled``, else
numba JIT); ``QLAB_KERNELS=jit`` forces the JIT path.

    python benchmarks/bench_learning.py [--steps 50000000] [--python-steps 300000]
"""

from __future__ import annotations

import argparse
import platform
import time

import numpy as np
from qlab.offline import compiled
from qlab.offline.learners import LearnerConfig, learn, q_learning_python
from qlab.offline.mdp import TabularMDP


def starfish_sized(seed: int = 0) -> TabularMDP:
    n = 81
    rng = np.random.default_rng(seed)
    r = rng.uniform(-1.0, 1.0, (n, n))
    return TabularMDP.target_posture(r, start=40, physical=r * 9.0, unit="mm", name="starfish-sized random")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=50_000_000, help="compiled-loop updates")
    ap.add_argument("--python-steps", type=int, default=300_000, help="plain-Python updates")
    ap.add_argument("--repeats", type=int, default=3, help="compiled repeats (best is kept)")
    args = ap.parse_args()

    mdp = starfish_sized()
    cfg = LearnerConfig(alpha=0.9, gamma=0.9, policy="random")
    learn(mdp, cfg, [0], steps=10, eval_every=5)  # compile / load the cache

    # same result check on a common prefix
    prefix = min(args.python_steps, 100_000)
    fast = learn(mdp, cfg, [1], steps=prefix, eval_every=0)[0].q
    slow = q_learning_python(mdp.next_state, mdp.reward, alpha=0.9, gamma=0.9, start=40, steps=prefix, seed=1)
    same = np.array_equal(fast, slow)

    best = {}
    for label, every in (("no evaluation", 0), ("evaluation every 100 steps", 100)):
        rates = []
        for rep in range(args.repeats):
            run = learn(mdp, cfg, [rep], steps=args.steps, eval_every=every)[0]
            rates.append(run.steps / run.seconds)
        best[label] = max(rates)

    t0 = time.perf_counter()
    q_learning_python(mdp.next_state, mdp.reward, alpha=0.9, gamma=0.9, start=40, steps=args.python_steps, seed=2)
    py_rate = args.python_steps / (time.perf_counter() - t0)

    print(f"machine: {platform.processor() or platform.machine()}, python {platform.python_version()}")
    print("problem: 81 x 81 (starfish-sized), random policy, alpha 0.9, gamma 0.9, one core")
    print(f"compiled kernels: {compiled.backend()}")
    print(f"bit-identical Q tables on a {prefix}-step prefix: {same}")
    for label, rate in best.items():
        print(f"compiled loop ({label}): {rate / 1e6:8.1f} M updates/s  ({args.steps} steps)")
    print(f"plain-Python loop:            {py_rate / 1e6:8.3f} M updates/s  ({args.python_steps} steps)")
    print(f"ratio (compiled, no evaluation / plain Python): {best['no evaluation'] / py_rate:,.0f}x")
    print(f"bar: >= 20 M updates/s -> {'PASS' if best['no evaluation'] >= 20e6 else 'FAIL'}")
    if not same:
        raise SystemExit("compiled and plain-Python loops disagree")


if __name__ == "__main__":
    main()
