"""SIGTERM handled like Ctrl-C, in one place: the builder and every verb of the command use it."""

from __future__ import annotations

import contextlib
import signal
import threading

__all__ = [
    "Terminated",
    "sigterm_as_interrupt",
    "quiet_start",
    "started_as_command",
    "verb_signals",
    "interrupted",
    "caused_by_interrupt",
]

COMMANDS = ("qlab", "qlab-analyze")
COMMAND_MODULES = ("qlab.cli", "qlab.analysis.cli")
RESEND_AFTER_S = 0.02  # an interrupt that was ignored inside a callback is sent again this much later


class Terminated(KeyboardInterrupt):
    """SIGTERM, stopped like Ctrl-C: workers stopped, checkpoints kept, nothing half-published."""


@contextlib.contextmanager
def sigterm_as_interrupt():
    """While the block runs (in the main thread), SIGTERM raises :class:`Terminated`."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    previous = signal.signal(signal.SIGTERM, _raise_terminated)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def _raise_terminated(signum, frame):
    raise Terminated()


def started_as_command() -> bool:
    """Whether this process is the ``qlab`` or ``qlab-analyze`` command (not a program importing qlab)."""
    import os
    import sys

    # a worker of the command (it has the command's argv); a worker has multiprocessing imported
    # already, and the command asks before importing it (a Ctrl-C that early is still one line)
    mp = sys.modules.get("multiprocessing")
    if mp is not None and mp.parent_process() is not None:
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
    """Python's own Ctrl-C (KeyboardInterrupt) and SIGTERM as :class:`Terminated`, as the verbs expect.

    Only in the command (what :func:`quiet_start` changed); a program that calls the command's
    ``run`` keeps its own handlers. SIGTERM raises from here on, not only while the verb runs: a
    default SIGTERM between start-up and the verb would end the command silently, and one that
    arrived while the start-up handler was being replaced would be lost (the command would go on).
    """
    if started_as_command() and threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGINT, signal.default_int_handler)
        signal.signal(signal.SIGTERM, _raise_terminated)
        _keep_interrupts_raised_in_callbacks()


def _keep_interrupts_raised_in_callbacks() -> None:
    """An interrupt raised inside a weakref callback or ``__del__`` is not lost: it is sent again.

    Python reports such an exception as "Exception ignored in ..." and goes on, so the command
    would print a traceback and run to its end. The hook sends the signal once more instead; its
    handler raises at the next ordinary line, where the verb stops as on any interrupt.
    """
    import _thread
    import sys

    previous = sys.unraisablehook
    if getattr(previous, "_qlab", False):
        return

    def hook(unraisable):
        exc = unraisable.exc_value
        if isinstance(exc, KeyboardInterrupt):
            # sent again from another thread a moment later, not raised here (a handler run inside
            # this hook would be ignored in turn): the main thread's handler raises at its next line
            signum = signal.SIGTERM if isinstance(exc, Terminated) else signal.SIGINT
            timer = threading.Timer(RESEND_AFTER_S, _thread.interrupt_main, (signum,))
            timer.daemon = True
            timer.start()
            return
        previous(unraisable)

    hook._qlab = True
    sys.unraisablehook = hook


def caused_by_interrupt(exc: BaseException) -> bool:
    """Whether ``exc`` is an interrupt or was raised because one arrived where it is wrapped.

    h5py turns a Ctrl-C that lands in one of its iteration callbacks into a ``SystemError``
    ("returned a result with an exception set"), and a class being created turns one that lands
    in a ``__set_name__`` into a ``RuntimeError``; either has the KeyboardInterrupt as its cause.
    """
    seen = set()
    while exc is not None and id(exc) not in seen:
        if isinstance(exc, KeyboardInterrupt):
            return True
        seen.add(id(exc))
        exc = exc.__cause__ or exc.__context__
    return False


def interrupted(prog: str) -> int:
    """Report an interrupt the command caught, in one line; return its exit code, 130.

    CPython (3.11) marks the interpreter as ended by Ctrl-C when a KeyboardInterrupt passes out
    of an ``exec`` of source text (dataclasses build their methods so, at import time), even if
    the command then catches it; the interpreter would end by SIGINT, not with the code the
    command returns. The mark is cleared here, where the interrupt has been handled.
    """
    import sys

    print(f"{prog}: interrupted", file=sys.stderr)
    try:
        import ctypes

        ctypes.c_int.in_dll(ctypes.pythonapi, "_Py_UnhandledKeyboardInterrupt").value = 0
    except (AttributeError, OSError, ValueError):  # another interpreter keeps it elsewhere, or not at all
        pass
    return 130
