"""Kills at random moments of the verbs that write one output file: export and the lamp's database.

Each run is stopped by SIGKILL, SIGTERM or SIGINT after a random delay (start-up, reading,
computing or writing). Afterwards the output is absent or complete (it reads back whole), an
interrupt is one line ("qlab: interrupted", exit 130) and never a traceback, only a SIGKILL can
leave a temporary file, and the next run removes it and publishes a complete output.
"""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

pytestmark = pytest.mark.slow

SIGNALS = (signal.SIGKILL, signal.SIGTERM, signal.SIGINT)


def _complete_csv(path) -> bool:
    with open(path, newline="", encoding="utf-8") as fh:
        rows = list(csv.reader(fh))
    meta = json.loads((path.parent / f"{path.name}-metadata.json").read_text())
    names = [c["name"] for c in meta["tableSchema"]["columns"]]
    return rows[0] == names and len(rows) == 1 + 81 * 81 and all(len(r) == len(names) for r in rows)


def _complete_lamp(path) -> bool:
    from qlab.tasks.lamp.backends import LampDatabase

    LampDatabase.load(path)  # raises on anything partial
    return True


CASES = {
    "export": (["export", "starfish-flat", "--to", "csv", "--out", "{out}"], "table.csv", _complete_csv),
    "lamp-build": (["lamp", "build", "--out", "{out}"], "lamp-db.npz", _complete_lamp),
}


def _temps(folder) -> list[str]:
    return sorted(p.name for p in folder.iterdir() if ".tmp" in p.name)


@pytest.mark.parametrize("verb", sorted(CASES))
def test_kills_at_random_moments_leave_the_output_absent_or_complete(tmp_path, verb):
    args, name, complete = CASES[verb]
    out = tmp_path / name
    argv = [sys.executable, "-m", "qlab.cli", *(a.format(out=out) for a in args), "--force"]
    # how long an undisturbed run takes here, so the kills spread over the whole of it (the fastest
    # undisturbed run so far: on a loaded machine one slow run would put the kills after the end)
    t0 = time.monotonic()
    done = subprocess.run(argv, cwd=tmp_path, capture_output=True, text=True, timeout=600)
    full = time.monotonic() - t0
    assert done.returncode == 0, done.stderr
    assert complete(out)
    rng = np.random.default_rng(7)
    killed = 0
    for k in range(8):
        for p in tmp_path.iterdir():
            p.unlink()
        sig = SIGNALS[k % 3]
        proc = subprocess.Popen(
            argv, cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE, start_new_session=True
        )
        time.sleep(float(rng.uniform(0.15, 0.9)) * full)  # not before Python has started qlab
        if proc.poll() is None:
            os.killpg(proc.pid, sig)
            killed += 1
        _, err = proc.communicate(timeout=120)
        err = err.decode()
        assert "Traceback" not in err, err
        if proc.returncode in (-signal.SIGTERM, -signal.SIGINT):  # before the verb ran, or at shutdown
            lines = [ln for ln in err.replace("\r", "\n").splitlines() if ln.strip()]
            assert all("%|" in ln for ln in lines), err  # nothing but its progress bars, if any
        elif proc.returncode not in (0, -signal.SIGKILL):
            assert proc.returncode == 130 and err.strip().splitlines()[-1] == "qlab: interrupted", err
        if out.exists():
            assert complete(out), f"{verb}: a partial output after {sig.name}"
        if sig != signal.SIGKILL:
            assert _temps(tmp_path) == [], f"{verb}: temp files after {sig.name}"
        # the next run cleans up after a killed one and publishes a complete output
        t0 = time.monotonic()
        again = subprocess.run(argv, cwd=tmp_path, capture_output=True, text=True, timeout=600)
        full = min(full, time.monotonic() - t0)
        assert again.returncode == 0, again.stderr
        assert complete(out) and _temps(tmp_path) == []
    assert killed >= 4, f"only {killed} of 8 runs were still running when killed; lengthen the runs"
