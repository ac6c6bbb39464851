"""Figure conventions shared by every analysis figure.

Plot functions take data and a matplotlib ``Axes`` (or return a ``Figure``) and never call
``plt.show()``; the CLI saves files with :func:`save_figure`. Units in labels: mm, mm/step,
learning step, degrees.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only, no display
import matplotlib.pyplot as plt  # noqa: E402

LABELS = {
    "step": "learning step",
    "mm_per_step": "travel per step (mm/step)",
    "travel": "cumulative travel (mm)",
    "x": "x (mm)",
    "y": "y (mm)",
    "deg": "degrees",
}
TERRAIN_COLORS = {"flat": "#4c72b0", "uphill": "#c44e52", "downhill": "#55a868"}


def new_figure(width: float = 6.4, height: float = 4.0, **kw):
    """A figure and axes with the project's defaults."""
    fig, ax = plt.subplots(figsize=(width, height), **kw)
    return fig, ax


def save_figure(fig, path: str | Path, dpi: int = 120) -> Path:
    """Save ``fig`` as PNG (parents created) and close it."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
    return path
