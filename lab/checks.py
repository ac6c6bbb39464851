"""Checks of the numbers a user types, each written once: counts such as ``1e5``.

Light on purpose (no numpy at import) so that the command line can use them while it parses.
"""

from __future__ import annotations

import math

from qlab.errors import QlabError

__all__ = ["parse_count"]


def _integer_text(value, name: str) -> int:
    text = str(value).strip().replace("_", "")
    try:
        return int(text)
    except ValueError:
        pass
    try:
        f = float(text)
    except ValueError:
        raise QlabError(f"{name} must be an integer (e.g. 100000 or 1e5), got {value!r}") from None
    if not math.isfinite(f) or f != math.floor(f):
        raise QlabError(f"{name} must be a whole number, got {value!r}")
    return int(f)


def parse_count(value, name: str, *, minimum: int = 1, maximum: int | None = None) -> int:
    """An integer count from an int or a text such as ``"100000"``, ``"1e5"`` or ``"100_000"``.

    Args:
        value: the count (int, integral float, or text).
        name: how the message names it (e.g. ``"--steps"``).
        minimum: smallest allowed value.
        maximum: largest allowed value (None: unbounded).

    Raises:
        QlabError: not an integer, or outside [minimum, maximum], in one line.
    """
    if isinstance(value, bool):
        raise QlabError(f"{name} must be an integer, got {value!r}")
    if isinstance(value, int) or hasattr(value, "__index__"):
        n = int(value)
    else:
        n = _integer_text(value, name)
    if n < minimum:
        raise QlabError(f"{name} must be >= {minimum}, got {value!r}")
    if maximum is not None and n > maximum:
        raise QlabError(f"{name} must be at most {maximum:,}, got {value!r}")
    return n
