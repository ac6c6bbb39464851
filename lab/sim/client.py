"""PyBullet clients for every simulated world: one DIRECT client each, quiet on stdout.

Every world in ``qlab.sim`` (and every task that runs in one) gets its client from
:func:`new_client`, never from a module-level ``pybullet.connect``.
"""

from __future__ import annotations

import contextlib
import os
import sys

__all__ = ["new_client", "pybullet", "bullet_client"]


def _libc_fflush() -> None:
    try:
        import ctypes

        ctypes.CDLL(None).fflush(None)
    except (OSError, AttributeError):
        pass


@contextlib.contextmanager
def _quiet_stdout():
    """Silence C-level writes to fd 1 and 2 while PyBullet loads and connects.

    PyBullet prints its build time and ``argv[0]=`` on connect; ``qlab ... --json`` must print
    nothing but JSON on stdout, and errors must be one line on stderr.
    """
    try:
        for stream in (sys.stdout, sys.stderr):
            stream.flush()
        saved = (os.dup(1), os.dup(2))
    except (OSError, ValueError, AttributeError):
        yield
        return
    try:
        with open(os.devnull, "w") as devnull:
            os.dup2(devnull.fileno(), 1)
            os.dup2(devnull.fileno(), 2)
            yield
    finally:
        for stream in (sys.stdout, sys.stderr):
            with contextlib.suppress(OSError, ValueError, AttributeError):
                stream.flush()
        _libc_fflush()
        os.dup2(saved[0], 1)
        os.dup2(saved[1], 2)
        os.close(saved[0])
        os.close(saved[1])


with _quiet_stdout():
    import pybullet  # noqa: E402
    from pybullet_utils import bullet_client


class _Client(bullet_client.BulletClient):
    """PyBullet's client, safe to collect when an interrupt stopped its construction half way.

    ``BulletClient.__del__`` reads ``self._client``, which a Ctrl-C or SIGTERM landing inside
    ``__init__`` leaves unset; its attribute fallback then raises, and Python prints an
    "Exception ignored" traceback after the command's one-line "interrupted".
    """

    def __del__(self):
        if "_client" in self.__dict__:
            super().__del__()


def new_client():
    """A new DIRECT :class:`pybullet_utils.bullet_client.BulletClient`, connected quietly."""
    with _quiet_stdout():
        return _Client(connection_mode=pybullet.DIRECT)
