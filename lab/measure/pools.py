"""Worker pools that die with the command that started them.

Every process pool qlab starts (the builder, the calibration and its sensitivity table, the
biped's learning runs) is made here, so all of them get the same treatment: workers start by
forkserver (they never inherit a parent's PyBullet or thread state), ignore Ctrl-C (the command
stops them and prints one line, not a traceback per worker), and die with the command, by Linux's
parent-death signal and a watch thread, whether it exits, is killed by SIGTERM or by SIGKILL.
"""

from __future__ import annotations

import concurrent.futures as cf
import os

__all__ = ["worker_pool"]


class _Pool(cf.ProcessPoolExecutor):
    """A pool whose ``with`` block, left by an exception (Ctrl-C, SIGTERM, an error), stops its workers at once.

    The standard executor waits for the running tasks to finish first, which for a calibration or a
    balance run can be minutes after the user asked it to stop.
    """

    def __exit__(self, exc_type, exc, tb):
        if exc_type is None:
            return super().__exit__(exc_type, exc, tb)
        procs = list((getattr(self, "_processes", None) or {}).values())
        self.shutdown(wait=False, cancel_futures=True)
        for p in procs:
            try:
                p.kill()
            except (OSError, ValueError, AttributeError):
                pass
        for p in procs:
            try:
                p.join(timeout=5)
            except (OSError, ValueError, AssertionError):
                pass
        return False


def worker_pool(workers: int) -> cf.ProcessPoolExecutor:
    """A process pool of ``workers`` processes tied to this process's lifetime."""
    from qlab.measure.builder import _mp_context, _worker_init

    return _Pool(
        max_workers=max(1, int(workers)), mp_context=_mp_context(), initializer=_worker_init, initargs=(os.getpid(),)
    )
