"""One rule for every file a verb writes: never over an input, never over an existing file without
--force, and --force never replaces a folder, a device node, a FIFO or a link out of its folder.

Each case runs the real command on a file that must survive; its bytes are compared afterwards.
"""

from __future__ import annotations

import argparse
import hashlib
import os
import shutil
import subprocess
import sys

import pytest
from qlab.analysis.cli import build_parser as analyze_parser
from qlab.cli import args as A
from qlab.cli import build_parser
from qlab.formats.catalog import find_database

from tests.conftest import assert_one_line_error, run_cli


def _digest(path) -> str:
    return hashlib.sha256(open(path, "rb").read()).hexdigest()


@pytest.fixture
def precious(tmp_path):
    """A reward database standing where a careless --out would write."""
    p = tmp_path / "precious.h5"
    shutil.copy(find_database("caterpillar-flat"), p)
    return p


WRITERS = [
    ("balance", "--trials", "2", "--test-trials", "1", "--runs", "1", "--out"),
    ("lamp", "learn", "--behaviour", "person", "--scenarios", "2", "--out"),
    ("learn", "caterpillar-flat", "--steps", "1000", "--runs", "1", "--out"),
    ("export", "caterpillar-flat", "--to", "npz", "--out"),
]


@pytest.mark.parametrize("argv", WRITERS, ids=[w[0] for w in WRITERS])
def test_no_verb_replaces_an_existing_file_without_force(precious, argv):
    before = _digest(precious)
    proc = run_cli(*argv, precious, cwd=precious.parent)
    assert_one_line_error(proc)
    assert "--force" in proc.stderr
    assert _digest(precious) == before


def test_an_input_is_never_an_output_even_with_force(precious):
    before = _digest(precious)
    for argv in (
        ("export", precious, "--to", "npz", "--out", precious, "--force"),
        ("learn", precious, "--steps", "1000", "--runs", "1", "--out", precious, "--force"),
        ("qlab-analyze", "combine", precious, "--w", "0.5", "--sign", "+", "--out", precious, "--force"),
    ):
        if argv[0] == "qlab-analyze":
            proc = run_cli(*argv[1:], prog="qlab.analysis.cli")
        else:
            proc = run_cli(*argv)
        assert_one_line_error(proc)
        assert _digest(precious) == before


@pytest.mark.skipif(not os.path.exists("/dev/full"), reason="needs /dev/full")
def test_force_never_replaces_a_device_node():
    st = os.stat("/dev/full")
    proc = run_cli("export", "caterpillar-flat", "--to", "csv", "--out", "/dev/full", "--force")
    assert_one_line_error(proc)
    assert "not a regular file" in proc.stderr
    assert os.stat("/dev/full").st_rdev == st.st_rdev and os.path.exists("/dev/full")


def test_force_never_replaces_a_fifo_or_a_folder(tmp_path):
    fifo = tmp_path / "pipe"
    os.mkfifo(fifo)
    proc = run_cli("export", "caterpillar-flat", "--to", "npz", "--out", fifo, "--force")
    assert_one_line_error(proc)
    assert fifo.exists() and not fifo.is_file()
    folder = tmp_path / "folder"
    folder.mkdir()
    proc = run_cli("learn", "caterpillar-flat", "--steps", "1000", "--runs", "1", "--out", folder, "--force")
    assert_one_line_error(proc)
    assert folder.is_dir()


def test_force_never_writes_through_a_link_out_of_its_folder(tmp_path, precious):
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    link = elsewhere / "out.h5"
    link.symlink_to(precious)
    before = _digest(precious)
    proc = run_cli("learn", "caterpillar-flat", "--steps", "1000", "--runs", "1", "--out", link, "--force")
    assert_one_line_error(proc)
    assert _digest(precious) == before and link.is_symlink()


def test_no_output_creates_a_missing_folder(tmp_path):
    target = tmp_path / "no" / "such" / "folder" / "trial.gif"
    proc = run_cli("balance", "--trials", "2", "--test-trials", "1", "--runs", "1", "--gif", target)
    assert_one_line_error(proc)
    assert not (tmp_path / "no").exists()


def test_force_replaces_a_regular_file(tmp_path):
    out = tmp_path / "t.npz"
    out.write_bytes(b"old")
    proc = run_cli("export", "caterpillar-flat", "--to", "npz", "--out", out, "--force")
    assert proc.returncode == 0, proc.stderr
    assert out.read_bytes()[:2] == b"PK"  # an npz (zip) archive


def _walk(parser, path):
    yield path, parser
    for a in parser._actions:
        if isinstance(a, argparse._SubParsersAction):
            for name, sub in a.choices.items():
                yield from _walk(sub, f"{path} {name}")


def test_every_output_option_follows_the_rule():
    """Every option that writes a file is typed as one, and its parser has --force."""
    names = {"--out", "--gif", "--figure", "--trajectories", "--polar"}
    for path, p in list(_walk(build_parser(), "qlab")) + list(_walk(analyze_parser(), "qlab-analyze")):
        for a in p._actions:
            if a.type is A.output_file:
                assert any("--force" in b.option_strings for b in p._actions), path
            elif set(a.option_strings) & names and path.split()[-1] not in (
                "build",
                "forms",
                "studies",
                "reproduce",
                "study",
            ):  # folders
                pytest.fail(f"{path} {a.option_strings[0]} writes a file but is not an output_file")


def test_json_output_is_strict_json():
    """NaN and infinities print as null: every --json output parses with a strict reader."""
    import json

    assert A.finite_or_null({"a": [1.0, float("nan")], "b": float("inf"), "c": "x"}) == {
        "a": [1.0, None],
        "b": None,
        "c": "x",
    }
    proc = run_cli("execute", "caterpillar", "--postures", "12,2,14", "--json")
    assert proc.returncode == 0, proc.stderr

    def refuse(token):
        raise ValueError(f"not JSON: {token}")

    json.loads(proc.stdout, parse_constant=refuse)


def test_list_survives_a_database_with_a_damaged_attribute(tmp_path):
    import h5py

    bad = tmp_path / "bad.h5"
    shutil.copy(find_database("caterpillar-flat"), bad)
    with h5py.File(bad, "a") as f:
        f.attrs["n_states"] = "twenty-five"
    proc = run_cli("list", "--db-dir", tmp_path)
    assert proc.returncode == 0 and "Traceback" not in proc.stderr, proc.stderr
    assert "bad" in proc.stdout and "damaged" in proc.stdout


def test_absurd_heading_is_refused(tmp_path):
    proc = run_cli(
        "combine", "starfish-flat", "--heading", "1e308", "--out", tmp_path / "x.h5", prog="qlab.analysis.cli"
    )
    assert_one_line_error(proc)
    assert not (tmp_path / "x.h5").exists()


def test_a_dead_writers_temp_file_goes_with_the_next_write(tmp_path):
    from qlab.formats import h5io

    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    target = tmp_path / "runs.h5"
    stale = h5io.temp_path(target).with_name(f".runs.h5{h5io._TEMP_MARK}{int(dead.stdout)}.h5")
    stale.write_bytes(b"half a file")
    proc = run_cli("learn", "caterpillar-flat", "--steps", "1000", "--runs", "1", "--out", target)
    assert proc.returncode == 0, proc.stderr
    assert target.is_file() and not stale.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["runs.h5"]


def test_known_names_are_files_only(tmp_path):
    os.mkfifo(tmp_path / "pipe.h5")
    (tmp_path / "folder.h5").mkdir()
    for proc in (
        run_cli("show", "nothing", "--db-dir", tmp_path),
        run_cli("show", "pipe", env={"QLAB_DB_DIR": str(tmp_path)}),  # old main listed both here
    ):
        assert_one_line_error(proc)
        assert "known:" in proc.stderr and "pipe," not in proc.stderr and "folder" not in proc.stderr, proc.stderr


def test_list_does_not_hang_on_a_fifo_named_like_a_database(tmp_path, tiny_db):
    import shutil

    os.mkfifo(tmp_path / "pipe.h5")  # opening it for reading would wait for a writer forever
    shutil.copy(tiny_db, tmp_path / "real.h5")
    proc = run_cli("list", "--db-dir", tmp_path, timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert "real" in proc.stdout


def test_ctrl_c_while_the_command_starts_is_one_line():
    """A Ctrl-C after qlab is imported but before the verb runs: one line, exit 130, no import traceback."""
    import subprocess
    import sys

    code = (
        "import sys, os, signal, time\n"
        "sys.argv = ['qlab', 'list']\n"
        "import qlab\n"  # the command's start: then the verb modules, the parser, ...
        "os.kill(os.getpid(), signal.SIGINT)\n"
        "time.sleep(5)\n"
        "print('not stopped')\n"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 130 and proc.stdout == "", proc
    assert proc.stderr == "qlab: interrupted\n", proc.stderr


def test_importing_qlab_in_a_program_leaves_its_signal_handlers_alone():
    import subprocess
    import sys

    code = (
        "import signal\n"
        "before = (signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM))\n"
        "import qlab, qlab.cli\n"
        "qlab.cli.run(['list'])\n"
        "assert (signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)) == before\n"
        "print('ok')\n"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0 and proc.stdout.strip().endswith("ok"), proc.stderr


def test_execute_json_of_failed_transitions_is_strict_json(tmp_path):
    """Transitions that fail have no travel: --json prints null for them, never a bare NaN."""
    import json
    import re
    import shutil

    from qlab.robots import load_robot

    d = tmp_path / "light"
    shutil.copytree(load_robot("caterpillar").urdf_path.parent, d)
    u = d / "caterpillar.urdf"
    u.write_text(re.sub(r'<mass value="[0-9.e-]+"/>', '<mass value="1e-9"/>', u.read_text(), count=1))
    proc = run_cli("execute", d / "robot.toml", "--postures", "12,2,14", "--json")
    assert proc.returncode == 0, proc.stderr

    def refuse(token):
        raise ValueError(f"not JSON: {token}")

    out = json.loads(proc.stdout, parse_constant=refuse)
    assert "null" in proc.stdout and "NaN" not in proc.stdout, out


def test_export_onto_a_folder_is_one_line_even_with_force(tmp_path):
    proc = run_cli("export", "caterpillar-flat", "--to", "csv", "--out", ".", "--force", cwd=tmp_path)
    assert_one_line_error(proc)
    assert "folder" in proc.stderr and list(tmp_path.iterdir()) == []


def test_every_reader_names_a_truncated_file_alike(tmp_path, tiny_db):
    """forms said "not an HDF5 file" where every other reader says "damaged or truncated"."""
    cut = tmp_path / "cut.h5"
    cut.write_bytes(tiny_db.read_bytes()[:4000])
    for prog, argv in (("qlab.cli", ("show", cut)), ("qlab.analysis.cli", ("forms", cut, "--runs", "1"))):
        proc = run_cli(*argv, prog=prog)
        assert_one_line_error(proc)
        assert "damaged or truncated" in proc.stderr, (prog, proc.stderr)
