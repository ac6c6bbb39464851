"""Reward-database file format (HDF5), SPEC.md section 6: the one module that reads and writes it.

INTERFACE STUB: filled in by the database-format work. The names below are the contract.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

FORMAT = "qlab-reward-db"
FORMAT_VERSION = 1
MEASURES = ("dx", "dy", "dyaw", "tilt")  # float64 sample datasets, (R, S, S)
MEAN_MEASURES = ("dx", "dy", "dyaw")  # averaged measures
REWARDS = {"rx": "dx", "ry": "dy", "ryaw": "dyaw"}  # reward name -> measure it normalises
UNITS = {"dx": "mm", "dy": "mm", "dyaw": "deg", "tilt": "deg"}


@dataclass(frozen=True)
class RewardDatabase:
    """A reward database held in memory. Arrays are indexed ``[from_state, to_state]``."""

    robot: str
    terrain: str
    postures: np.ndarray  # (S, J) float64, degrees
    samples: dict[str, np.ndarray]  # dx, dy, dyaw, tilt: (R, S, S) float64 NaN = not executed/failed; steps: int32; failed: (R,S,S) bool
    mean: dict[str, np.ndarray]  # dx, dy, dyaw: (S, S) float64, mm / mm / deg
    std: dict[str, np.ndarray]  # same keys, sample std (ddof=1), NaN where count < 2
    count: np.ndarray  # (S, S) int32
    reward: dict[str, np.ndarray]  # rx, ry, ryaw (+ any extra, e.g. "combined"): (S, S) in [-1, 1]
    scale: dict[str, float]  # reward name -> physical units that 1.0 stands for
    reward_unit: dict[str, str]  # reward name -> "mm" / "deg"
    attrs: dict = field(default_factory=dict)  # root attrs; attrs["config"] parsed from JSON
    path: Path | None = None

    @property
    def n_states(self) -> int:
        """Number of postures S."""
        return int(self.postures.shape[0])

    @property
    def n_repeats(self) -> int:
        """Number of repeats R."""
        return int(self.samples["dx"].shape[0])
