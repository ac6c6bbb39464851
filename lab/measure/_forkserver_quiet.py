"""Preloaded only by the build's fork server: workers that die while starting stay quiet.

When a build is interrupted (Ctrl-C, SIGTERM) while its pool is still starting, a worker that
is being set up finds its parent's semaphores gone and fails before qlab's worker initializer
runs; the fork server would print that worker's traceback into the user's terminal. The build
itself already reported the interruption (or, if a worker really cannot start, reports a broken
pool in one line), so the fork server's children print nothing.
"""

from __future__ import annotations

import sys


def _quiet(exc_type, exc, tb) -> None:
    """Drop the traceback of a worker that failed to start (the build reports in one line)."""


sys.excepthook = _quiet
