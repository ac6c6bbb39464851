"""A self-describing database must agree with itself: forged root attributes are refused by every read.

The attribute fingerprint detects accidents; each case here forges an attribute and recomputes
the fingerprint, as a careless (or clever) edit would, and every reader must still refuse it.
"""

from __future__ import annotations

import json
import shutil

import h5py
import numpy as np
import pytest
from qlab.errors import QlabError
from qlab.formats import h5io, reward_db
from qlab.formats.catalog import find_database

from tests.conftest import assert_one_line_error, run_cli


def _forge(tmp_path, name, edit, *, digest=True):
    path = tmp_path / f"{name}.h5"
    shutil.copy(find_database("caterpillar-flat"), path)
    with h5py.File(path, "r+") as f:
        edit(f)
        if digest and h5io.DIGEST_ATTR in f.attrs:
            h5io.write_digest(f)
    return path


def _config(f, **changes):
    c = json.loads(f.attrs["config"])
    c.update(changes)
    f.attrs["config"] = json.dumps(c)


def _world(f, **changes):
    c = json.loads(f.attrs["config"])
    c["world"].update(changes)
    f.attrs["config"] = json.dumps(c)


def _v1_without_digest(f):
    f.attrs["format_version"] = np.int64(1)
    del f.attrs[h5io.DIGEST_ATTR]
    f.attrs["robot"] = "starfish"


FORGERIES = {
    "robot relabelled": (lambda f: f.attrs.__setitem__("robot", "starfish"), "describes 'caterpillar'"),
    "seed forged": (lambda f: f.attrs.__setitem__("seed", np.int64(7)), "seed"),
    "terrain relabelled": (lambda f: f.attrs.__setitem__("terrain", "uphill"), "terrain"),
    "urdf hash forged": (lambda f: f.attrs.__setitem__("urdf_sha256", "0" * 64), "urdf_sha256"),
    "gravity zero": (lambda f: _world(f, gravity=0.0), "gravity"),
    "config seed forged": (lambda f: _config(f, seed=3), "seed"),
    "v2 relabelled v1, no fingerprint": (_v1_without_digest, "version-2 contents"),
}


@pytest.mark.parametrize("case", list(FORGERIES))
def test_a_forged_attribute_is_refused_by_read_and_verify(tmp_path, case):
    edit, fragment = FORGERIES[case]
    path = _forge(tmp_path, "forged", edit)
    with pytest.raises(QlabError, match=fragment):
        reward_db.read(path)
    report = reward_db.verify(path)
    assert not report.ok and fragment in report.problems[0]


@pytest.mark.parametrize(
    "verb", [("show",), ("verify",), ("learn", "--steps", "1000", "--runs", "1"), ("export", "--to", "npz")]
)
def test_every_verb_refuses_a_relabelled_database(tmp_path, verb):
    path = _forge(tmp_path, "relabelled", FORGERIES["robot relabelled"][0])
    args = [verb[0], path, *verb[1:]]
    if verb[0] == "export":
        args += ["--out", tmp_path / "x.npz"]
    proc = run_cli(*args, cwd=tmp_path)
    assert_one_line_error(proc)
    assert "caterpillar" in proc.stderr


def test_verify_is_as_strict_as_replay(tmp_path):
    """A stored robot.toml that does not hash to urdf_sha256 is refused by verify, as replay refuses it."""

    def edit(f):
        data = f["robot_files/robot.toml"][()].tobytes() + b"\n# edited after the build\n"
        del f["robot_files/robot.toml"]
        h5io.create_dataset(f["robot_files"], "robot.toml", np.frombuffer(data, np.uint8))

    path = _forge(tmp_path, "edited-toml", edit)
    report = reward_db.verify(path)
    assert not report.ok and "urdf_sha256" in report.problems[0]


def test_the_shipped_databases_agree_with_themselves():
    from qlab.packaged import databases_dir

    for path in sorted(databases_dir().glob("*.h5")):
        assert reward_db.self_consistency(reward_db.read(path)) == [], path.name
