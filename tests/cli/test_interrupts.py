"""Interrupts the command catches end as one line and exit 130, wherever they land.

Each case is one Python quirk a Ctrl-C or SIGTERM at a random moment can meet, made to happen
on purpose: an interrupt that passes out of ``exec`` of source text (dataclasses build their
methods so), one raised inside a weakref callback (Python reports it and goes on), and one
wrapped by the code it landed in (a class's ``__set_name__``, h5py's callbacks).
"""

from __future__ import annotations

import subprocess
import sys
import textwrap

from qlab.interrupts import Terminated, caused_by_interrupt


def _run(code: str, folder) -> subprocess.CompletedProcess:
    """Run ``code`` as ``python -m``, the way the command runs (the interpreter's exit differs for -c)."""
    (folder / "case.py").write_text(textwrap.dedent(code))
    return subprocess.run([sys.executable, "-m", "case"], cwd=folder, capture_output=True, text=True, timeout=60)


def test_a_caught_interrupt_from_exec_of_source_ends_with_130_not_by_sigint(tmp_path):
    code = """
        import sys
        from qlab.interrupts import interrupted
        try:
            exec("raise KeyboardInterrupt")  # as if Ctrl-C landed while a dataclass was built
        except KeyboardInterrupt:
            sys.exit(interrupted("qlab"))
    """
    proc = _run(code, tmp_path)
    assert proc.returncode == 130, (proc.returncode, proc.stderr)
    assert proc.stderr == "qlab: interrupted\n"
    # without the command's handling the interpreter ends by SIGINT: the case is real
    bare = _run(code.replace('sys.exit(interrupted("qlab"))', "sys.exit(130)"), tmp_path)
    assert bare.returncode == -2, bare.returncode


def test_an_interrupt_raised_in_a_weakref_callback_is_sent_again_not_lost(tmp_path):
    proc = _run(
        """
        import time, weakref
        from qlab.interrupts import _keep_interrupts_raised_in_callbacks
        _keep_interrupts_raised_in_callbacks()

        class Thing:
            pass

        def callback(ref):
            raise KeyboardInterrupt  # as if Ctrl-C landed while the callback ran

        t = Thing()
        ref = weakref.ref(t, callback)
        try:
            del t  # the callback runs here; Python would print "Exception ignored" and go on
            for _ in range(200):
                time.sleep(0.01)
            print("ran on")
        except KeyboardInterrupt:
            print("interrupted")
        """,
        tmp_path,
    )
    assert proc.stdout.strip() == "interrupted", (proc.stdout, proc.stderr)
    assert proc.stderr == "", proc.stderr  # no "Exception ignored", no traceback


def test_an_interrupt_wrapped_by_the_code_it_landed_in_is_recognised():
    try:
        try:
            raise Terminated()
        except KeyboardInterrupt as exc:
            raise RuntimeError("Error calling __set_name__") from exc
    except RuntimeError as exc:
        wrapped = exc
    assert caused_by_interrupt(wrapped)
    assert caused_by_interrupt(KeyboardInterrupt())
    try:
        try:
            raise ValueError("a real error")
        except ValueError as exc:
            raise SystemError("returned a result with an exception set") from exc
    except SystemError as exc:
        assert not caused_by_interrupt(exc)
