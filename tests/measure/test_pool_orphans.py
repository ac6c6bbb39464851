"""Every pool qlab starts dies with the command: kill calibrate or balance mid-run, no worker survives.

The workers inherit the command's stdout; the pipe reaches end-of-file only when every process
holding it has exited, so reading it to the end within a bound proves there are no orphans.
"""

from __future__ import annotations

import os
import select
import signal
import subprocess
import sys
import time

import pytest

from tests.conftest import REPO

pytestmark = [pytest.mark.slow, pytest.mark.skipif(not sys.platform.startswith("linux"), reason="needs /proc")]


def _children(pid: int) -> set[int]:
    out = set()
    for d in os.listdir("/proc"):
        if d.isdigit():
            try:
                with open(f"/proc/{d}/stat", "rb") as fh:
                    fields = fh.read().rsplit(b")", 1)[-1].split()
                if int(fields[1]) == pid:
                    out.add(int(d))
            except (OSError, IndexError, ValueError):
                pass
    return out


def _descendants(pid: int) -> set[int]:
    seen, todo = set(), [pid]
    while todo:
        for c in _children(todo.pop()):
            if c not in seen:
                seen.add(c)
                todo.append(c)
    return seen


def _eof_within(proc: subprocess.Popen, seconds: float) -> bool:
    end = time.monotonic() + seconds
    fd = proc.stdout.fileno()
    while time.monotonic() < end:
        ready, _, _ = select.select([fd], [], [], 0.2)
        if ready and not os.read(fd, 65536):
            return True
    return False


COMMANDS = {
    "calibrate": ["calibrate", "caterpillar", "--budget", "8", "--workers", "2", "--no-sensitivity"],
    "balance": ["balance", "--trials", "400", "--test-trials", "40", "--runs", "2", "--workers", "2"],
}


@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGTERM])
@pytest.mark.parametrize("verb", list(COMMANDS))
def test_killing_the_command_leaves_no_worker(tmp_path, verb, sig):
    argv = [sys.executable, "-m", "qlab.cli", *COMMANDS[verb]]
    if verb == "calibrate":
        argv += ["--out", str(tmp_path / "c.json")]
    proc = subprocess.Popen(argv, cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, env=os.environ)
    try:
        deadline = time.monotonic() + 120
        workers: set[int] = set()
        while time.monotonic() < deadline and len(workers) < 2 and proc.poll() is None:
            workers = _descendants(proc.pid)
            time.sleep(0.2)
        assert proc.poll() is None and len(workers) >= 2, f"{verb} started no pool ({workers})"
        time.sleep(1.0)  # the workers are busy
        workers = _descendants(proc.pid)
        os.kill(proc.pid, sig)
        assert _eof_within(proc, 15), f"{verb}: a process still holds its stdout after {sig.name}"
        proc.wait(timeout=10)
        time.sleep(0.5)
        alive = [w for w in workers if os.path.exists(f"/proc/{w}") and b"Z" not in _state(w)]
        assert alive == [], f"{verb}: workers {alive} outlived the command"
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def _state(pid: int) -> bytes:
    try:
        with open(f"/proc/{pid}/stat", "rb") as fh:
            return fh.read().rsplit(b")", 1)[-1].split()[0]
    except (OSError, IndexError):
        return b"X"


assert REPO  # the tests run the checkout's qlab


@pytest.mark.parametrize("verb", ["adaptive", "calibrate"])
def test_sigterm_is_an_interrupt_with_one_line(tmp_path, verb):
    """SIGTERM stops any verb as Ctrl-C does: 'qlab: interrupted', exit status 130, no traceback."""
    args = (
        [
            "build",
            "caterpillar",
            "--adaptive",
            "--tolerance",
            "0.1",
            "--workers",
            "2",
            "--out",
            str(tmp_path),
            "--quiet",
        ]
        if verb == "adaptive"
        else [*COMMANDS["calibrate"], "--out", str(tmp_path / "c.json")]
    )
    proc = subprocess.Popen(
        [sys.executable, "-m", "qlab.cli", *args], cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE
    )
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and len(_descendants(proc.pid)) < 2 and proc.poll() is None:
            time.sleep(0.2)
        time.sleep(1.0)
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    text = err.decode()
    assert proc.returncode == 130, text
    assert "Traceback" not in text and text.strip().splitlines()[-1] == "qlab: interrupted"
