"""Every pool qlab starts dies with the command: kill calibrate or balance mid-run, no worker survives.

The workers inherit the command's stdout; the pipe reaches end-of-file only when every process
holding it has exited, so reading it to the end within a bound proves there are no orphans.
"""

from __future__ import annotations

import os
import random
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


COMMANDS["adaptive"] = ["build", "caterpillar", "--adaptive", "--tolerance", "0.1", "--workers", "2", "--quiet"]
CASES = [
    ("calibrate", signal.SIGKILL),
    ("calibrate", signal.SIGTERM),
    ("balance", signal.SIGTERM),
    ("balance", signal.SIGKILL),
    ("adaptive", signal.SIGTERM),
    ("adaptive", signal.SIGKILL),
]


def _outputs_absent_or_complete(verb: str, tmp_path, sig) -> None:
    """What a killed command leaves: its output absent or whole; no temp file unless SIGKILLed."""
    import json

    from qlab.formats import reward_db

    if verb == "calibrate":
        rec = tmp_path / "c.json"
        if rec.exists():
            assert json.loads(rec.read_text())["format"] == "qlab-calibration-record"
        if sig != signal.SIGKILL:
            assert [p.name for p in tmp_path.iterdir() if ".tmp" in p.name] == []
    elif verb == "adaptive":
        out = tmp_path / "out"
        for db in out.glob("*.h5"):
            assert reward_db.verify(db).ok
        if sig != signal.SIGKILL:
            assert [p.name for p in out.iterdir() if ".tmp-" in p.name and "ckpt" not in p.name] == []


def _wait_for_pool(proc: subprocess.Popen, verb: str) -> None:
    """Wait until the command runs two workers (a pool), at most two minutes."""
    deadline = time.monotonic() + 120
    workers: set[int] = set()
    while time.monotonic() < deadline and len(workers) < 2 and proc.poll() is None:
        workers = _descendants(proc.pid)
        time.sleep(0.2)
    assert proc.poll() is None and len(workers) >= 2, f"{verb} started no pool ({workers})"


def _ended_leaving_no_worker(proc, workers, what: str, *, eof_s: float) -> str:
    """Wait for the command to end after a signal; no worker of ``workers`` may outlive it. Its stderr."""
    assert _eof_within(proc, eof_s), f"{what}: a process still holds its stdout"
    proc.wait(timeout=20)
    err = proc.stderr.read().decode()
    time.sleep(0.5)
    alive = [w for w in workers if os.path.exists(f"/proc/{w}") and b"Z" not in _state(w)]
    assert alive == [], f"{what}: workers {alive} outlived the command"
    return err


@pytest.mark.parametrize(("verb", "sig"), CASES, ids=[f"{v}-{s.name}" for v, s in CASES])
def test_killing_the_command_leaves_no_worker(tmp_path, verb, sig):
    """SIGKILL or SIGTERM mid-run: no worker survives; SIGTERM is an interrupt ('qlab: interrupted', 130)."""
    argv = [sys.executable, "-m", "qlab.cli", *COMMANDS[verb]]
    argv += ["--out", str(tmp_path / ("c.json" if verb == "calibrate" else "out"))] if verb != "balance" else []
    if verb == "adaptive":
        (tmp_path / "out").mkdir()
    proc = subprocess.Popen(argv, cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=os.environ)
    try:
        _wait_for_pool(proc, verb)
        # a random moment once the workers run (seeded by the case: the same moments every run)
        rng = random.Random(f"{verb}-{sig.name}")
        time.sleep(rng.uniform(0.2, 4.0))
        workers = _descendants(proc.pid)
        os.kill(proc.pid, sig)
        err = _ended_leaving_no_worker(proc, workers, f"{verb}: {sig.name}", eof_s=20)
        if sig == signal.SIGTERM:
            assert proc.returncode == 130, err
            assert "Traceback" not in err and err.strip().splitlines()[-1] == "qlab: interrupted"
        _outputs_absent_or_complete(verb, tmp_path, sig)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


@pytest.mark.parametrize("verb", ["calibrate", "balance"])
def test_ctrl_c_of_the_terminal_is_one_line_and_leaves_no_worker(tmp_path, verb):
    """Ctrl-C reaches the whole process group, workers included: no worker prints a traceback."""
    argv = [sys.executable, "-m", "qlab.cli", *COMMANDS[verb]]
    argv += ["--out", str(tmp_path / "c.json")] if verb == "calibrate" else []
    proc = subprocess.Popen(
        argv, cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=os.environ, start_new_session=True
    )
    try:
        _wait_for_pool(proc, verb)
        time.sleep(1.5)  # the workers are busy
        workers = _descendants(proc.pid)
        os.killpg(proc.pid, signal.SIGINT)
        err = _ended_leaving_no_worker(proc, workers, f"{verb}: Ctrl-C", eof_s=30)
        assert proc.returncode == 130, err
        assert "Traceback" not in err and "KeyboardInterrupt" not in err, err
        assert err.strip().splitlines()[-1] == "qlab: interrupted", err
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()


def _state(pid: int) -> bytes:
    try:
        with open(f"/proc/{pid}/stat", "rb") as fh:
            return fh.read().rsplit(b")", 1)[-1].split()[0]
    except (OSError, IndexError):
        return b"X"


assert REPO  # the tests run the checkout's qlab
