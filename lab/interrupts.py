"""SIGTERM handled like Ctrl-C, in one place: the builder and every verb of the command use it."""

from __future__ import annotations

import contextlib
import signal
import threading

__all__ = ["Terminated", "sigterm_as_interrupt", "quiet_start", "started_as_command", "verb_signals"]

COMMANDS = ("qlab", "qlab-analyze")
COMMAND_MODULES = ("qlab.cli", "qlab.analysis.cli")


class Terminated(KeyboardInterrupt):
    """SIGTERM, stopped like Ctrl-C: workers stopped, checkpoints kept, nothing half-published."""


@contextlib.contextmanager
def sigterm_as_interrupt():
    """While the block runs (in the main thread), SIGTERM raises :class:`Terminated`."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum, frame):
        raise Terminated()

    previous = signal.signal(signal.SIGTERM, handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def started_as_command() -> bool:
    """Whether this process is the ``qlab`` or ``qlab-analyze`` command (not a program importing qlab)."""
    import multiprocessing
    import os
    import sys

    if multiprocessing.parent_process() is not None:  # a worker of the command (it has the command's argv)
        return False
    if sys.argv and os.path.basename(sys.argv[0]) in COMMANDS:
        return True
    orig = list(getattr(sys, "orig_argv", []))
    return "-m" in orig and orig.index("-m") + 1 < len(orig) and orig[orig.index("-m") + 1] in COMMAND_MODULES


def quiet_start() -> None:
    """Until the verb runs, Ctrl-C or SIGTERM ends the command with one line, not an import traceback.

    Installed by ``import qlab`` only when the process is the command (:func:`started_as_command`):
    nothing is written before the verb runs, so exiting at once loses nothing. The command puts
    the usual handling back before it parses its arguments (:func:`verb_signals`).
    """
    import os

    def stop(signum, frame):
        os.write(2, b"qlab: interrupted\n")
        os._exit(130)

    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGINT, stop)
        signal.signal(signal.SIGTERM, stop)


def verb_signals() -> None:
    """Python's own Ctrl-C (KeyboardInterrupt) and the default SIGTERM, as the verbs expect them.

    Only in the command (what :func:`quiet_start` changed); a program that calls the command's
    ``run`` keeps its own handlers.
    """
    if started_as_command() and threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGINT, signal.default_int_handler)
        signal.signal(signal.SIGTERM, signal.SIG_DFL)
