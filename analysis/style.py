"""Figure conventions shared by every analysis figure.

Plot functions take data and a matplotlib ``Axes`` (or return a ``Figure``) and never call
``plt.show()``; the CLI saves files with :func:`save_figure`. Figures are made without pyplot
(:class:`matplotlib.figure.Figure`), so importing the analysis never switches a notebook's
backend and saving works on a machine without a display. Units in labels: mm, mm/step,
learning step, degrees.
"""

from __future__ import annotations

from pathlib import Path

from matplotlib.figure import Figure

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
    subplot_kw = kw.pop("subplot_kw", None)
    fig = Figure(figsize=(width, height))
    ax = fig.subplots(subplot_kw=subplot_kw, **kw)
    return fig, ax


def save_figure(fig, path: str | Path, dpi: int = 120) -> Path:
    """Save ``fig`` to ``path`` (parents created; the format from the suffix), atomically and durably.

    Raises:
        QlabError: the folder cannot be created or written (read-only, full); an existing file
            at ``path`` is left as it was.
    """
    import io

    from qlab.errors import QlabError
    from qlab.formats import h5io

    path = Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise QlabError(f"cannot write {path}: {h5io.os_error_text(exc)}") from None
    if fig.get_layout_engine() is None:  # a figure with its own layout (constrained) keeps it
        fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, dpi=dpi, format=path.suffix.lstrip(".").lower() or "png")
    return h5io.write_bytes_atomic(path, buf.getvalue(), suffix=path.suffix)
