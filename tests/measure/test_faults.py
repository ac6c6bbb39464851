"""Fault injection: kills, concurrent builds, damaged checkpoints and files, full and read-only disks.

What a hostile user (or a power cut) does to a build and its files, and what qlab must answer:
resume bit-identically with nothing left over, refuse in one line, never replace or lose what
existed. Most builds here use ``fake_unit`` (deterministic numbers instead of PyBullet, the same
shapes and tour positions as a real unit) so the builder's logic is exercised in milliseconds;
the kill test and the concurrency test run the real ``qlab build`` in subprocesses.
"""

from __future__ import annotations

import argparse
import errno
import json
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import h5py
import numpy as np
import pytest
from qlab.errors import QlabError
from qlab.formats import h5io, reward_db
from qlab.formats.results import read_results
from qlab.measure.builder import BuildConfig, BuildLock, Checkpoint, build, make_plan, repeat_tour

from tests.conftest import REPO, TWO_JOINT_TOML, TWO_JOINT_URDF, flip_byte

CREATED = "2026-01-01T00:00:00Z"


# ----------------------------------------------------------------------------- helpers


def fake_unit(config_dict: dict, unit: int, limit: int | None = None) -> dict:
    """A unit's records without PyBullet: seeded numbers at the unit's real tour positions."""
    config = BuildConfig.from_dict(config_dict)
    plan = make_plan(config)
    r, a, b = plan.unit_range(unit)
    tour = repeat_tour(plan, r)
    n = b - a
    rng = np.random.default_rng([config.seed, unit])
    out = {k: rng.normal(0.0, 5.0, n) for k in ("dx", "dy", "dyaw")}
    out["tilt"] = rng.uniform(0.0, 5.0, n)
    out["start"] = tour[a:b].astype(np.int32)
    out["target"] = tour[a + 1 : b + 1].astype(np.int32)
    out["steps"] = rng.integers(50, 400, n).astype(np.int32)
    out["flags"] = np.zeros(n, dtype=np.int32)
    out["sim_steps"] = np.int64(out["steps"].sum())
    out["rebases"] = np.int64(0)
    out["unit"] = np.int64(unit)
    out["wall_seconds"] = np.float64(0.0)
    return out


def _robot(folder: Path, name: str = "inchworm") -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "inchworm.urdf").write_text(TWO_JOINT_URDF)
    (folder / "robot.toml").write_text(TWO_JOINT_TOML.replace('name = "inchworm"', f'name = "{name}"'))
    return folder / "robot.toml"


@pytest.fixture
def toml(tmp_path) -> Path:
    return _robot(tmp_path / "inchworm")


def fcfg(toml: Path, **kw) -> BuildConfig:
    kw.setdefault("repeats", 2)
    kw.setdefault("segment_length", 9)
    return BuildConfig(str(toml), "flat", **kw)


def fbuild(configs, out: Path, **kw):
    kw.setdefault("unit_fn", fake_unit)
    return build(configs, out, workers=1, progress=False, created_utc=CREATED, **kw)


def names(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir()) if folder.exists() else []


def content(path: Path) -> dict:
    """Every dataset and root attr of a database except the creation time and what covers it."""
    out = {}
    with h5py.File(path, "r") as f:
        f.visititems(lambda n, o: out.__setitem__(n, o[()]) if isinstance(o, h5py.Dataset) else None)
        for k, v in f.attrs.items():
            if k not in ("created_utc", h5io.DIGEST_ATTR):
                out[f"attr:{k}"] = v
    return out


def assert_same_content(a: Path, b: Path) -> None:
    ca, cb = content(a), content(b)
    assert sorted(ca) == sorted(cb)
    for k in ca:
        x, y = np.asarray(ca[k]), np.asarray(cb[k])
        same = np.array_equal(x, y, equal_nan=True) if x.dtype.kind == "f" else np.array_equal(x, y)
        assert same, k


def one_line_error(code: int, err: str, prog: str = "qlab") -> str:
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert code != 0
    assert len(lines) == 1, err
    # "qlab: error: ..." from a verb, "qlab VERB: error: ..." from argument parsing
    assert lines[0].startswith(prog) and ": error: " in lines[0] and "Traceback" not in err, err
    return lines[0]


def _cycle_flag(verb: str, analyze: bool = False) -> str:
    """A verb's option for a posture cycle (its name may change with the CLI vocabulary)."""
    import qlab.analysis.cli
    import qlab.cli

    parser = qlab.analysis.cli.build_parser() if analyze else qlab.cli.build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    flags = {f for a in sub.choices[verb]._actions for f in a.option_strings}
    return next(f for f in ("--cycle", "--motion-form", "--form") if f in flags)


FORM = _cycle_flag("replay")


def cli(capsys, *argv, analyze: bool = False) -> tuple[int, str, str]:
    import qlab.analysis.cli
    import qlab.cli

    capsys.readouterr()
    try:
        code = (qlab.analysis.cli.run if analyze else qlab.cli.run)([str(a) for a in argv])
    except SystemExit as exc:  # a usage error: argparse exits with one line
        code = exc.code
    out, err = capsys.readouterr()
    return code, out, err


# ----------------------------------------------------------------------------- kills


def _cli_build(toml: Path, out: Path) -> list[str]:
    return [sys.executable, "-m", "qlab.cli", "build", str(toml), "--out", str(out), *KILL_ARGS]


KILL_ARGS = [
    "--repeats",
    "3",
    "--segment-length",
    "9",
    "--workers",
    "2",
    "--quiet",
    "--seed",
    "11",
    "--no-check-numerics",
]


@pytest.mark.slow
def test_kills_at_random_moments_then_a_bit_identical_resume(tmp_path, toml):
    ref_out = tmp_path / "ref"
    t0 = time.perf_counter()
    (ref,) = build([BuildConfig(str(toml), "flat", repeats=3, segment_length=9, seed=11)], ref_out, progress=False)
    t_ref = time.perf_counter() - t0
    out = tmp_path / "killed"
    ckpt = out / ".inchworm-flat.h5.ckpt"
    n_units = 27
    rng = np.random.default_rng(5)
    kills, resumed = [], 0

    def done() -> int:
        return len(list(ckpt.glob("unit-*.npz"))) if ckpt.exists() else 0

    # kills 1 and 3 wait for a random number of new units (so the resume path is always exercised),
    # kills 2 and 4 come at a random time (start-up, pool start, units or publish)
    for k, sig in enumerate((signal.SIGKILL, signal.SIGTERM, signal.SIGINT, signal.SIGKILL)):
        left_to_do, target = 1.0 - done() / n_units, done() + int(rng.integers(1, 5))
        proc = subprocess.Popen(
            _cli_build(toml, out), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True
        )
        if k % 2 == 0:
            deadline = time.monotonic() + 120
            while done() < target and proc.poll() is None and time.monotonic() < deadline:
                time.sleep(0.02)
        else:
            time.sleep(float(rng.uniform(0.3, 1.5)) + float(rng.uniform(0.1, 0.5)) * left_to_do * t_ref)
        if proc.poll() is not None:
            proc.communicate()
            break
        if sig == signal.SIGTERM:
            os.kill(proc.pid, sig)  # the build alone, as a service manager would: its workers must follow
        else:
            os.killpg(proc.pid, sig)  # Ctrl-C and power loss reach the whole group
        try:  # EOF on the pipes only once no worker holds them: an orphan would hang $(qlab build)
            _, err = proc.communicate(timeout=20)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            pytest.fail(f"after {sig.name} a worker kept the build's stdout open")
        if "inchworm-flat.h5" in names(out):
            # it had published before the signal (between the poll above and the kill, or while it shut down):
            # a race, not a fault. What it published is whole; a checkpoint left beside it goes at the next run.
            assert reward_db.verify(out / "inchworm-flat.h5").ok
            break
        kills.append(sig.name)
        if sig != signal.SIGKILL:
            assert proc.returncode == 130 and err.strip() == "qlab: interrupted", (sig.name, err)
        left = names(out)
        assert all(n.endswith((".ckpt", ".lock")) or ".tmp-" in n for n in left), left
        resumed = max(resumed, len(list(ckpt.glob("unit-*.npz"))) if ckpt.exists() else 0)
    assert len(kills) >= 2, f"the build finished before most kills ({kills}); lengthen it"
    assert resumed > 0, "no kill left finished units behind: the resume path was not exercised"
    proc = subprocess.run(_cli_build(toml, out), capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert names(out) == ["inchworm-flat.h5"]
    assert_same_content(out / "inchworm-flat.h5", ref.path)


PUBLISH_SCRIPT = """
import os, signal, sys
sys.path.insert(0, {repo!r})
from tests.measure.test_faults import CREATED, fake_unit
from qlab.measure.builder import BuildConfig, Checkpoint, build
from qlab.formats import h5io
mode = sys.argv[1]
if mode == "in-publish":  # the database's temp file is written and synced; die before the rename
    real = os.replace
    def replace(src, dst):
        if str(dst).endswith(".h5"):
            os.kill(os.getpid(), signal.SIGKILL)
        return real(src, dst)
    h5io.os.replace = replace
elif mode == "after-publish":  # renamed into place; die before the checkpoint is removed
    Checkpoint.remove = lambda self: os.kill(os.getpid(), signal.SIGKILL)
config = BuildConfig({toml!r}, "flat", repeats=2, segment_length=9)
(s,) = build([config], {out!r}, workers=1, progress=False, unit_fn=fake_unit, created_utc=CREATED)
print(s.line())
"""


def test_kill_inside_publish_and_just_after_it(tmp_path, toml):
    (ref,) = fbuild([fcfg(toml)], tmp_path / "ref")
    out = tmp_path / "out"
    script = tmp_path / "publish.py"
    script.write_text(PUBLISH_SCRIPT.format(repo=str(REPO), toml=str(toml), out=str(out)))

    def run(mode):
        return subprocess.run([sys.executable, str(script), mode], capture_output=True, text=True, timeout=120)

    p = run("in-publish")
    assert p.returncode == -signal.SIGKILL, p.stderr
    left = names(out)
    assert "inchworm-flat.h5" not in left and any(".inchworm-flat.h5.tmp-" in n for n in left), left
    p = run("after-publish")
    assert p.returncode == -signal.SIGKILL, p.stderr
    assert "inchworm-flat.h5" in names(out) and ".inchworm-flat.h5.ckpt" in names(out)
    assert not any(".tmp-" in n for n in names(out))  # the dead writer's temp file was removed
    p = run("normal")
    assert p.returncode == 0 and "up to date" in p.stdout, p.stderr
    assert names(out) == ["inchworm-flat.h5"]
    assert (out / "inchworm-flat.h5").read_bytes() == ref.path.read_bytes()


# ----------------------------------------------------------------------------- concurrency


def test_a_second_build_of_a_target_is_refused_and_names_the_holder(tmp_path, toml):
    out = tmp_path / "out"
    out.mkdir()
    lock = BuildLock(out / "inchworm-flat.h5").acquire()
    try:
        with pytest.raises(QlabError, match=f"another build of inchworm-flat.h5 is running \\(pid {os.getpid()} "):
            fbuild([fcfg(toml)], out)
        with pytest.raises(QlabError, match="another build"):
            fbuild([fcfg(toml, repeats=3)], out, restart=True)  # --restart with another config: still refused
        assert names(out) == [".inchworm-flat.h5.lock"]
    finally:
        lock.release()
    assert names(out) == []
    (s,) = fbuild([fcfg(toml)], out)
    assert names(out) == ["inchworm-flat.h5"]


@pytest.mark.slow
def test_two_concurrent_real_builds(tmp_path, toml):
    out = tmp_path / "out"
    first = subprocess.Popen(
        _cli_build(toml, out), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True
    )
    try:
        deadline = time.monotonic() + 30
        while not (out / ".inchworm-flat.h5.lock").exists() and time.monotonic() < deadline:
            time.sleep(0.05)
        second = subprocess.run(_cli_build(toml, out), capture_output=True, text=True, timeout=60)
        line = one_line_error(second.returncode, second.stderr)
        assert f"another build of inchworm-flat.h5 is running (pid {first.pid} " in line
    finally:
        first.send_signal(signal.SIGTERM)
        _, err = first.communicate(timeout=30)
    assert first.returncode == 130 and err.strip() == "qlab: interrupted"
    assert "inchworm-flat.h5" not in names(out)


# ----------------------------------------------------------------------------- checkpoint units


def _fail_last(config_dict, unit, limit=None):
    if unit == 17:
        raise RuntimeError("power cut")
    return fake_unit(config_dict, unit, limit)


def test_damaged_and_swapped_checkpoint_units_are_redone(tmp_path, toml):
    (ref,) = fbuild([fcfg(toml)], tmp_path / "ref")
    out = tmp_path / "out"
    with pytest.raises(QlabError, match="unit 17 .* power cut"):
        fbuild([fcfg(toml)], out, unit_fn=_fail_last)
    ckpt = out / ".inchworm-flat.h5.ckpt"
    unit = {u: ckpt / f"unit-{u:06d}.npz" for u in range(17)}
    assert all(p.exists() for p in unit.values())
    data = unit[0].read_bytes()
    unit[0].write_bytes(data[: len(data) // 2])  # truncated
    data = bytearray(unit[1].read_bytes())
    data[len(data) // 2] ^= 0xFF  # one flipped byte
    unit[1].write_bytes(bytes(data))
    unit[2].write_bytes(b"")  # zero bytes
    shutil.copy(unit[4], unit[3])  # a unit copied over another

    def rewrite(path, edit):
        with np.load(path) as z:
            d = {k: z[k] for k in z.files}
        edit(d)
        np.savez(path.with_suffix(""), **d)  # np.savez adds .npz

    rewrite(unit[5], lambda d: d.__setitem__("_fingerprint", np.str_("0" * 64)))  # from another build
    rewrite(unit[6], lambda d: d["dx"].__setitem__(0, d["dx"][0] + 1.0))  # numbers changed, checksum not
    rewrite(unit[7], lambda d: [d.pop(k) for k in ("_unit", "_fingerprint", "_sha256")])  # an older qlab's unit
    (s,) = fbuild([fcfg(toml)], out)
    assert s.redone_units == 7 and "7 damaged checkpoint unit(s) redone" in s.line()
    assert names(out) == ["inchworm-flat.h5"]
    assert s.path.read_bytes() == ref.path.read_bytes()


def _dying_unit(config_dict, unit, limit=None):
    if unit == 5:
        os._exit(3)  # a worker killed mid-unit (out of memory, kill -9 of one process)
    return fake_unit(config_dict, unit, limit)


def test_a_worker_that_dies_is_one_line_and_the_build_resumes(tmp_path, toml):
    out = tmp_path / "out"
    with pytest.raises(QlabError, match="a worker process of the inchworm-flat.h5 build died") as exc:
        build([fcfg(toml)], out, workers=2, progress=False, unit_fn=_dying_unit, created_utc=CREATED)
    assert "\n" not in str(exc.value) and "inchworm-flat.h5" not in names(out)
    (ref,) = fbuild([fcfg(toml)], tmp_path / "ref")
    (s,) = fbuild([fcfg(toml)], out)
    assert names(out) == ["inchworm-flat.h5"] and s.path.read_bytes() == ref.path.read_bytes()


def test_checkpoint_unit_of_the_wrong_tour_position_is_refused(tmp_path, toml):
    cfg = fcfg(toml)
    plan = make_plan(cfg)
    ck = Checkpoint(tmp_path / "x.h5", cfg.fingerprint(plan.robot.urdf_sha256), cfg.to_dict())
    ck.open(restart=False)
    good = fake_unit(cfg.to_dict(), 2)
    ck.save(2, good)
    assert np.array_equal(ck.load(2, plan)["dx"], good["dx"])
    bad = dict(good, start=good["start"][::-1].copy(), target=good["target"][::-1].copy())
    ck.save(2, bad)  # a consistent, checksummed unit whose transitions are not unit 2's
    with pytest.raises(ValueError, match="not this unit's part of the tour"):
        ck.load(2, plan)


# ----------------------------------------------------------------------------- replacing a database


def test_an_existing_database_of_another_config_is_never_replaced_without_force(tmp_path, toml, capsys):
    out = tmp_path / "db"
    (s,) = fbuild([fcfg(toml)], out)
    before = s.path.read_bytes()
    with pytest.raises(QlabError, match=r"holds a different build \(repeats 2 -> 3\); pass --force") as exc:
        fbuild([fcfg(toml, repeats=3)], out)
    assert "\n" not in str(exc.value)
    assert s.path.read_bytes() == before and names(out) == ["inchworm-flat.h5"]
    # the CLI, as run from the repository root with its --help example, refuses in one line
    code, _, err = cli(capsys, "build", toml, "--repeats", "4", "--segment-length", "9", "--out", out, "--quiet")
    assert "pass --force" in one_line_error(code, err)
    assert s.path.read_bytes() == before and names(out) == ["inchworm-flat.h5"]
    (same,) = fbuild([fcfg(toml)], out)
    assert same.skipped and s.path.read_bytes() == before
    code, stdout, _ = cli(
        capsys, "build", toml, "--repeats", "2", "--segment-length", "9", "--out", out, "--json", "--no-check-numerics"
    )
    assert code == 0 and json.loads(stdout)["databases"][0]["skipped"] is True
    # other robot files are another build too
    toml.write_text(toml.read_text() + "# edited\n")
    with pytest.raises(QlabError, match="robot_files_sha256 changed"):
        fbuild([fcfg(toml)], out)
    (forced,) = fbuild([fcfg(toml, repeats=3)], out, force=True)
    assert reward_db.read(forced.path).n_repeats == 3
    # a damaged file at the target is not replaced either
    forced.path.write_bytes(forced.path.read_bytes()[:1000])
    with pytest.raises(QlabError, match="exists but is not a sound reward database"):
        fbuild([fcfg(toml, repeats=3)], out)
    assert len(forced.path.read_bytes()) == 1000


# ----------------------------------------------------------------------------- full and read-only disks


def _fd_path(fd: int) -> str:
    try:
        return os.readlink(f"/proc/self/fd/{fd}")
    except OSError:
        return ""


def _failing_write(err: int, suffix: str):
    real = os.write

    def write(fd, data):
        if _fd_path(fd).endswith(suffix):
            raise OSError(err, os.strerror(err))
        return real(fd, data)

    return write


def _no_units(config_dict, unit, limit=None):
    raise AssertionError("units were executed again instead of being read from the checkpoint")


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="needs /proc/self/fd")
def test_full_disk_at_publish_keeps_the_old_database_and_the_checkpoint(tmp_path, toml, monkeypatch):
    out = tmp_path / "db"
    (old,) = fbuild([fcfg(toml)], out)
    before = old.path.read_bytes()
    monkeypatch.setattr(h5io.os, "write", _failing_write(errno.ENOSPC, ".h5"))
    with pytest.raises(QlabError, match="no space left on the device; the finished units stay checkpointed") as exc:
        fbuild([fcfg(toml, repeats=3)], out, force=True)
    assert "\n" not in str(exc.value)
    monkeypatch.undo()
    assert old.path.read_bytes() == before
    assert names(out) == [".inchworm-flat.h5.ckpt", "inchworm-flat.h5"]
    (new,) = fbuild([fcfg(toml, repeats=3)], out, force=True, unit_fn=_no_units)
    assert reward_db.read(new.path).n_repeats == 3 and names(out) == ["inchworm-flat.h5"]


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="needs /proc/self/fd")
def test_full_disk_while_checkpointing_and_read_only_folder(tmp_path, toml, monkeypatch):
    out = tmp_path / "db"
    monkeypatch.setattr(h5io.os, "write", _failing_write(errno.ENOSPC, ".npz"))
    with pytest.raises(QlabError, match="cannot save checkpoint unit 0: no space left on the device"):
        fbuild([fcfg(toml)], out)
    monkeypatch.undo()
    assert [p.name for p in (out / ".inchworm-flat.h5.ckpt").iterdir()] == ["manifest.json"]
    real_open = os.open

    def read_only(path, flags, *args):
        if str(path).endswith(".lock"):
            raise OSError(errno.EROFS, os.strerror(errno.EROFS))
        return real_open(path, flags, *args)

    monkeypatch.setattr(os, "open", read_only)
    with pytest.raises(QlabError, match="cannot build into .*: the file system is read-only"):
        fbuild([fcfg(toml)], tmp_path / "ro")
    monkeypatch.undo()


@pytest.fixture
def small_fs(tmp_path):
    """A real 1 MiB tmpfs (root only; skipped where mounting is not allowed)."""
    mnt = tmp_path / "mnt"
    mnt.mkdir()
    if os.geteuid() != 0 or shutil.which("mount") is None:
        pytest.skip("mounting a small file system needs root")
    p = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=1m", "tmpfs", str(mnt)], capture_output=True)
    if p.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {p.stderr.decode().strip()}")
    try:
        yield mnt
    finally:
        subprocess.run(["umount", "-l", str(mnt)], capture_output=True)


def _fill(fs: Path) -> Path:
    filler = fs / "filler"
    fd = os.open(filler, os.O_WRONLY | os.O_CREAT)
    try:  # fill the disk to the last block
        while True:
            os.write(fd, b"\0" * 4096)
    except OSError as exc:
        assert exc.errno == errno.ENOSPC
    finally:
        os.close(fd)
    return filler


def test_real_full_and_read_only_file_system(small_fs, tmp_path, toml, tiny_db, capsys):
    out = small_fs / "db"
    (old,) = fbuild([fcfg(toml)], out)
    before = old.path.read_bytes()
    filler = _fill(small_fs)
    with pytest.raises(QlabError, match="no space left on the device"):
        fbuild([fcfg(toml, repeats=3)], out, force=True)
    assert old.path.read_bytes() == before
    assert not any(".tmp-" in n for n in names(out))
    filler.unlink()
    (new,) = fbuild([fcfg(toml, repeats=3)], out, force=True)
    assert reward_db.verify(new.path).ok and names(out) == ["inchworm-flat.h5"]
    assert subprocess.run(["mount", "-o", "remount,ro", str(small_fs)], capture_output=True).returncode == 0
    with pytest.raises(QlabError, match="read-only"):
        fbuild([fcfg(toml, repeats=2)], out, force=True)
    assert reward_db.read(new.path).n_repeats == 3
    (same,) = fbuild([fcfg(toml, repeats=3)], out)  # finished databases on a read-only disk are up to date
    assert same.skipped
    code, _, err = cli(capsys, "replay", tiny_db, FORM, "0,4", "--gif", small_fs / "x.gif")
    assert "read-only" in one_line_error(code, err)
    code, _, err = cli(capsys, "learn", new.path, "--runs", "1", "--steps", "200", "--out", small_fs / "r.h5")
    one_line_error(code, err)
    code, _, err = cli(capsys, "forms", tiny_db, "--runs", "1", "--steps", "200", "--out", small_fs, analyze=True)
    assert "read-only" in one_line_error(code, err, "qlab-analyze")


def test_export_lamp_and_calibration_records_on_a_real_full_and_read_only_disk(small_fs, tiny_db, capsys):
    """Each writer on a full disk, then a read-only one: one line, the file that was there intact, no temp file."""
    from qlab.calibration import write_record

    csv_out, lamp_out, record = small_fs / "t.csv", small_fs / "q.npz", small_fs / "calibration.json"
    assert cli(capsys, "export", tiny_db, "--to", "csv", "--out", csv_out)[0] == 0
    lamp = ("lamp", "learn", "--behaviour", "person", "--method", "database", "--scenarios", "20")
    code, _, err = cli(capsys, *lamp, "--out", lamp_out)
    assert code == 0, err
    write_record({"format": "qlab-calibration-record", "fitted": {}}, record)
    before = {p.name: p.read_bytes() for p in (csv_out, lamp_out, record)}
    filler = _fill(small_fs)
    for fs_state, words in (("full", "no space left"), ("read-only", "read-only")):
        code, _, err = cli(capsys, "export", tiny_db, "--to", "csv", "--out", csv_out, "--force")
        assert words in one_line_error(code, err)
        code, _, err = cli(capsys, *lamp, "--out", lamp_out, "--force")
        bars = [ln for ln in err.splitlines() if ln.strip() and ": error: " not in ln]  # its progress bars (\r)
        assert all("%|" in ln or not ln.strip(" ") for ln in bars), err
        assert words in one_line_error(code, "\n".join(ln for ln in err.splitlines() if ": error: " in ln)), fs_state
        assert "Traceback" not in err
        with pytest.raises(QlabError, match=words):
            write_record({"format": "qlab-calibration-record", "fitted": {"x": 1.0}}, record)
        assert {p.name: p.read_bytes() for p in (csv_out, lamp_out, record)} == before, fs_state
        assert not [n for n in names(small_fs) if ".tmp" in n], fs_state
        if fs_state == "full":
            filler.unlink()
            assert subprocess.run(["mount", "-o", "remount,ro", str(small_fs)], capture_output=True).returncode == 0


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="needs /proc/self/fd")
@pytest.mark.parametrize("err", [errno.ENOSPC, errno.EROFS])
def test_figures_and_json_on_a_full_or_read_only_disk(err, tiny_db, tmp_path, capsys, monkeypatch):
    out = tmp_path / "figures"
    out.mkdir()
    (out / "forms.json").write_text("{}")  # what was there before stays
    for suffix in (".png", ".json"):
        monkeypatch.setattr(h5io.os, "write", _failing_write(err, suffix))
        code, _, e = cli(capsys, "forms", tiny_db, "--runs", "1", "--steps", "200", "--out", out, analyze=True)
        assert "cannot write" in one_line_error(code, e, "qlab-analyze"), suffix
        monkeypatch.undo()
        assert (out / "forms.json").read_text() == "{}" and not any(".tmp-" in n for n in names(out))


# ----------------------------------------------------------------------------- every reader, every damage


def _truncated(src, dst):
    dst.write_bytes(src.read_bytes()[: src.stat().st_size // 2])


def _flip_byte(dataset: str):
    """A damage that flips one byte in the middle of ``dataset``'s first chunk."""
    return lambda src, dst: flip_byte(src, dst, dataset)


def _zero(src, dst):
    dst.write_bytes(b"")


def _text(src, dst):
    dst.write_text("robot,terrain\ninchworm,flat\n")


def _other_format(src, dst):
    with h5py.File(dst, "w") as f:
        f.attrs["format"] = "qlab-learning-results"
        f.attrs["format_version"] = 2


def _edit(attr, value):
    def damage(src, dst):
        shutil.copy(src, dst)
        with h5py.File(dst, "r+") as f:
            f.attrs[attr] = value

    return damage


def _unsound(src, dst):
    shutil.copy(src, dst)
    with h5py.File(dst, "r+") as f:  # rewritten through HDF5: the checksum is valid, the numbers are not
        d = f["mean/dx"][()]
        d[1, 2] += 3.0
        f["mean/dx"][...] = d


def _missing(src, dst):
    pass


DAMAGE = {
    "truncated": (_truncated, "truncated"),
    "flipped byte": (_flip_byte("samples/dx"), "samples/dx' is corrupt"),
    "zero bytes": (_zero, "not an HDF5 file"),
    "not HDF5": (_text, "not an HDF5 file"),
    "another format": (_other_format, "is not a qlab reward database"),
    "edited seed": (_edit("seed", np.int64(99)), "attributes or layout were changed"),
    "edited robot": (_edit("robot", "caterpillar"), "attributes or layout were changed"),
    "unsound numbers": (_unsound, "mean/dx differs"),
    "newer version": (_edit("format_version", np.int64(reward_db.FORMAT_VERSION + 1)), "upgrade qlab"),
    "missing": (_missing, "no such|no database file"),
}

READERS = {
    "show": lambda db, tmp: ("show", db),
    "verify": lambda db, tmp: ("verify", db),
    "learn": lambda db, tmp: ("learn", db, "--runs", "1", "--steps", "100"),
    "replay": lambda db, tmp: ("replay", db, FORM, "0,4", "--transitions", "2"),
    "forms": lambda db, tmp: ("forms", db),
    "combine": lambda db, tmp: ("combine", db, "--w", "0.5", "--out", tmp / "combined.h5"),
    "headings": lambda db, tmp: ("headings", db, "--no-sweep", "--runs", "1"),
    "studies": lambda db, tmp: ("studies", "curves", "--db", db, "--quick"),
    "slopes": lambda db, tmp: ("slopes", "--db-dir", db.parent, "--robot", "inchworm"),
}
ANALYZE = {"forms", "combine", "headings", "studies", "slopes"}


@pytest.mark.parametrize("kind", sorted(DAMAGE))
def test_every_reader_refuses_every_damaged_file(kind, tiny_db, tmp_path, capsys):
    make, fragment = DAMAGE[kind]
    folder = tmp_path / "dbs"
    folder.mkdir()
    bad = folder / "inchworm-flat.h5"
    make(tiny_db, bad)
    for terrain in ("uphill", "downhill"):  # slopes reads a folder of three; the damaged one is read first
        shutil.copy(tiny_db, folder / f"inchworm-{terrain}.h5")
    with pytest.raises(QlabError, match=fragment) as exc:
        reward_db.read(bad)
    assert "\n" not in str(exc.value)
    with pytest.raises(QlabError, match=fragment):
        reward_db.as_database(bad)
    if kind == "missing":
        with pytest.raises(QlabError, match=fragment):
            reward_db.verify(bad)
    else:
        report = reward_db.verify(bad)
        assert not report.ok and any(re.search(fragment, p) for p in report.problems), report.problems
    before = bad.read_bytes() if bad.exists() else None
    for name, argv in READERS.items():
        prog = "qlab-analyze" if name in ANALYZE else "qlab"
        code, _, err = cli(capsys, *argv(bad, tmp_path), analyze=name in ANALYZE)
        line = one_line_error(code, err, prog)
        # forms and slopes first sniff the file themselves: any one-line refusal will do there
        assert name in ("slopes", "forms") or re.search(fragment, line), (name, line)
    assert not (tmp_path / "combined.h5").exists()
    assert (bad.read_bytes() if bad.exists() else None) == before


def test_results_file_is_checked_like_a_database(tiny_db, tmp_path, capsys):
    res = tmp_path / "runs.h5"
    code, _, err = cli(capsys, "learn", tiny_db, "--runs", "1", "--steps", "300", "--out", res)
    assert code == 0, err
    read_results(res)
    with h5py.File(res) as f:
        assert f.attrs["format_version"] == 2 and f["runs/000/q"].fletcher32
    cases = {}
    for kind in ("truncated", "not HDF5", "zero bytes"):
        cases[kind] = DAMAGE[kind]
    cases["edited attr"] = (_edit("n_runs", np.int64(2)), "attributes or layout were changed")
    cases["a database"] = (lambda s, d: shutil.copy(tiny_db, d), "is not a qlab learning-results file")

    def no_config(src, dst):
        shutil.copy(src, dst)
        with h5py.File(dst, "r+") as f:
            del f.attrs["config"]
            h5io.write_digest(f)

    cases["no config attr"] = (no_config, "lacks root attr(s) config")

    cases["flipped byte"] = (_flip_byte("runs/000/q"), "is corrupt")
    cases["newer version"] = (_edit("format_version", np.int64(3)), "upgrade qlab")
    old = tmp_path / "v1.h5"  # a version-1 file (no checksums required, no fingerprint) is still read
    shutil.copy(res, old)
    with h5py.File(old, "r+") as f:
        del f.attrs[h5io.DIGEST_ATTR]
        f.attrs["format_version"] = np.int64(1)
    assert read_results(old).runs[0].q.shape == read_results(res).runs[0].q.shape
    for kind, (make, fragment) in cases.items():
        bad = tmp_path / f"{kind.replace(' ', '_')}.h5"
        make(res, bad)
        with pytest.raises(QlabError, match=fragment.replace("(", r"\(").replace(")", r"\)")) as exc:
            read_results(bad)
        assert "\n" not in str(exc.value), kind
        if kind != "a database":  # forms learns from a database given as its source
            code, _, err = cli(capsys, "forms", bad, analyze=True)
            one_line_error(code, err, "qlab-analyze")


# ----------------------------------------------------------------------------- self-contained databases


def test_database_replays_the_robot_it_was_built_with(tmp_path, capsys):
    """A user robot named like a built-in one is replayed as itself, and survives its folder."""
    toml = _robot(tmp_path / "mine", name="caterpillar")  # 2 joints, 9 postures; the built-in has 25
    (s,) = fbuild([fcfg(toml, repeats=1, segment_length=81)], tmp_path / "db")
    shutil.rmtree(tmp_path / "mine")  # the database alone must be enough
    db = reward_db.read(s.path)
    assert set(db.robot_files) == {"robot.toml", "inchworm.urdf"} and db.attrs["terrain_spec"]["name"] == "flat"
    from qlab.sim.replay import replay

    res = replay(db, (0, 8), steps=2)
    assert res.robot == "caterpillar" and res.completed_steps == 2
    assert any("built-in robot 'caterpillar' differs" in w for w in res.warnings)
    code, out, err = cli(capsys, "replay", s.path, FORM, "0,8", "--transitions", "2")
    assert code == 0, err
    assert err.startswith("qlab: warning: the built-in robot 'caterpillar' differs") and "Traceback" not in err
    with pytest.raises(QlabError, match="posture 24 is not a posture id in 0..8"):
        replay(db, (0, 24), steps=2)  # the built-in's postures do not exist for this robot
    # a user robot no built-in shares a name with, its folder gone: still pictured (as itself)
    gone = _robot(tmp_path / "gone", name="inchworm")
    (g,) = fbuild([fcfg(gone, repeats=1, segment_length=81)], tmp_path / "db2")
    shutil.rmtree(tmp_path / "gone")
    pictures = tmp_path / "pictures"
    code, _, err = cli(capsys, "forms", g.path, "--runs", "1", "--steps", "2000", "--out", pictures, analyze=True)
    assert code == 0, err
    assert (pictures / "forms-strip.png").stat().st_size > 0


def test_replay_bounds_a_stored_absurd_time_step(tiny_db, tmp_path):
    from qlab.sim.replay import replay

    db = reward_db.read(tiny_db)
    for world, fragment in (
        ({"time_step": 1e-9}, "more than 100000"),
        ({"no_such_setting": 1}, "world settings do not fit this qlab"),
    ):
        config = json.loads(json.dumps(db.attrs["config"]))
        config["world"].update(world)
        path = tmp_path / "odd.h5"
        reward_db.write(
            path,
            robot=db.robot,
            terrain=db.terrain,
            postures=db.postures,
            samples=db.samples,
            config=config,
            seed=0,
            urdf_sha256=db.attrs["urdf_sha256"],
            complete=db.complete,
            robot_files=db.robot_files,
        )
        t0 = time.perf_counter()
        with pytest.raises(QlabError, match=fragment):
            replay(path, (0, 4), steps=2)
        assert time.perf_counter() - t0 < 10


# ----------------------------------------------------------------------------- absurd numbers


def test_absurd_numbers_are_refused_before_any_work(tiny_db, tmp_path, toml, capsys):
    out = tmp_path / "never"
    build_cases = {
        ("--seed", str(2**70)): "--seed: must be at most 9,223,372,036,854,775,807",
        ("--repeats", "0"): "repeats must be an integer in 1..10000",
        ("--repeats", "100000"): "repeats must be an integer in 1..10000",
        ("--segment-length", "0"): "segment_length must be an integer",
        ("--workers", "100000"): "--workers must be in 1..512",
        ("--terrain", ""): "--terrain is empty",
        ("--terrain", "flat,,uphill"): "empty name between its commas",
        ("--terrain", "moon"): "unknown terrain",
        ("--scheduler", "localhost"): "is not a scheduler address",
    }
    for args, fragment in build_cases.items():
        code, _, err = cli(capsys, "build", toml, "--out", out, "--quiet", *args)
        assert fragment in one_line_error(code, err), (args, err)
        assert not out.exists(), args
    replay_cases = {
        ("--along", "1e308"): "--along must be a number of degrees in -360..360",
        ("--transitions", "1000000"): "transitions must be an integer in 1..10000",
        ("--gif", tmp_path / "no" / "x.gif"): "does not exist",
        ("--gif", tmp_path): "is a folder",
        ("--gif", tmp_path / "x.gif", "--transitions", "10000", "--gif-size", "2048x2048"): "GiB of frames",
    }
    for args, fragment in replay_cases.items():
        code, _, err = cli(capsys, "replay", tiny_db, FORM, "0,4", *args)
        assert fragment in one_line_error(code, err), (args, err)
    assert not (tmp_path / "x.gif").exists()
    code, _, err = cli(capsys, "headings", tiny_db, "--step", "1e-9", analyze=True)
    assert "--step must be in 1..360" in one_line_error(code, err, "qlab-analyze")
    flag = _cycle_flag("forms", analyze=True)
    code, _, err = cli(capsys, "forms", tiny_db, flag, "", "--runs", "1", "--steps", "100", analyze=True)
    one_line_error(code, err, "qlab-analyze")  # an empty cycle is an error, not the default


def test_a_scheduler_that_never_speaks_is_bounded(tmp_path):
    from qlab.cli.build import connect_scheduler

    pytest.importorskip("dask.distributed")
    server = socket.socket()
    server.bind(("127.0.0.1", 0))
    server.listen(4)
    accepted = []
    stop = threading.Event()

    def accept():
        server.settimeout(0.2)
        while not stop.is_set():
            try:
                accepted.append(server.accept()[0])
            except OSError:
                pass

    t = threading.Thread(target=accept, daemon=True)
    t.start()
    try:
        t0 = time.perf_counter()
        with pytest.raises(QlabError, match="handshake within 1 s|cannot reach Dask scheduler") as exc:
            connect_scheduler(f"tcp://127.0.0.1:{server.getsockname()[1]}", timeout=1.0)
        assert time.perf_counter() - t0 < 8 and "\n" not in str(exc.value)
    finally:
        stop.set()
        t.join(2)
        for c in accepted:
            c.close()
        server.close()


def test_an_error_message_spanning_lines_is_printed_as_one(capsys):
    from qlab.cli import guarded

    def verb(args):
        raise QlabError("robot.toml: cannot parse\n  line 3: expected '='")

    assert guarded(verb, None, prog="qlab") == 1
    err = capsys.readouterr().err
    assert err == "qlab: error: robot.toml: cannot parse line 3: expected '='\n"
