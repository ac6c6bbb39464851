"""One seeding helper: every random thing in qlab derives from a root seed through here."""

from __future__ import annotations

import numpy as np


def seed_sequence(seed: int | np.random.SeedSequence) -> np.random.SeedSequence:
    """Return a SeedSequence for ``seed`` (an int >= 0 or an existing SeedSequence)."""
    if isinstance(seed, np.random.SeedSequence):
        return seed
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
        raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
    return np.random.SeedSequence(int(seed))


def make_rng(seed: int | np.random.SeedSequence) -> np.random.Generator:
    """Return a PCG64 generator for ``seed``."""
    return np.random.default_rng(seed_sequence(seed))


def spawn(seed: int | np.random.SeedSequence, n: int) -> list[np.random.SeedSequence]:
    """Return ``n`` independent child sequences of ``seed``.

    Child ``i`` depends only on the root seed and ``i``, so work split over any number of
    workers gets the same streams.
    """
    return np.random.SeedSequence(seed_sequence(seed).entropy, spawn_key=seed_sequence(seed).spawn_key).spawn(n)
