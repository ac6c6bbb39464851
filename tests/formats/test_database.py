"""Tests for qlab.formats.reward_db (the reward-database file format) and `qlab show` / `qlab verify`."""

from __future__ import annotations

import errno
import hashlib
import json
import os
import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np
import pytest
from qlab.errors import QlabError
from qlab.formats import h5io, reward_db

from tests.conftest import flip_byte

S, R, J = 25, 2, 2  # tiny caterpillar-sized database
SHA = hashlib.sha256(b"tiny urdf").hexdigest()
CREATED = "2024-01-01T00:00:00Z"
CONFIG = {"robot": "caterpillar", "terrain": "flat", "repeats": R, "world": {"dt": 0.004}}


def make_samples(seed: int = 7, *, n_failed: int = 5, n_missing: int = 0) -> dict:
    """Random (R, S, S) samples with some failed samples (never a whole transition)."""
    rng = np.random.default_rng(seed)
    samples = {
        "dx": rng.normal(2.0, 3.0, (R, S, S)),
        "dy": rng.normal(0.0, 1.0, (R, S, S)),
        "dyaw": rng.normal(0.0, 5.0, (R, S, S)),
        "tilt": rng.uniform(0.0, 10.0, (R, S, S)),
        "steps": rng.integers(50, 500, (R, S, S)).astype(np.int32),
        "failed": np.zeros((R, S, S), dtype=bool),
    }
    flat = rng.choice(S * S, size=n_failed + n_missing, replace=False)
    for k, idx in enumerate(flat):
        i, j = divmod(int(idx), S)
        if k < n_failed:  # repeat 0 fails, repeat 1 survives
            samples["failed"][0, i, j] = True
            for m in reward_db.MEASURES:
                samples[m][0, i, j] = np.nan
        else:  # not executed at all
            for m in reward_db.MEASURES:
                samples[m][:, i, j] = np.nan
            samples["steps"][:, i, j] = 0
    return samples


def postures() -> np.ndarray:
    angles = np.array([-52.0, -26.0, 0.0, 26.0, 52.0])
    return np.array([[angles[i // 5], angles[i % 5]] for i in range(S)])


def consistent_files(toml: bytes, urdf: bytes, name: str = "x.urdf") -> tuple[dict, str]:
    """Robot files and the urdf_sha256 that a database built from them stores (as the robot loader hashes them)."""
    import hashlib

    return {"robot.toml": toml, name: urdf}, hashlib.sha256(urdf + toml).hexdigest()


def write_db(path: Path, samples: dict | None = None, **kw) -> Path:
    args = dict(
        robot="caterpillar",
        terrain="flat",
        postures=postures(),
        samples=make_samples() if samples is None else samples,
        config=CONFIG,
        seed=3,
        urdf_sha256=SHA,
        created_utc=CREATED,
    )
    args.update(kw)
    return reward_db.write(path, **args)


@pytest.fixture
def db_path(tmp_path: Path) -> Path:
    return write_db(tmp_path / "caterpillar-flat.h5")


def run_cli(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "qlab.cli", *args],
        capture_output=True,
        text=True,
        cwd=cwd,
        timeout=60,
    )


# ----------------------------------------------------------------------------- statistics


def test_statistics_by_hand():
    nan = np.nan
    # R=3, S=2: transition (0,0) has 3 samples, (0,1) one, (1,0) none, (1,1) two.
    dx = np.array(
        [
            [[1.0, 4.0], [nan, 2.0]],
            [[2.0, nan], [nan, 4.0]],
            [[6.0, nan], [nan, nan]],
        ]
    )
    failed = np.isnan(dx)
    samples = {"dx": dx, "dy": -2 * dx, "dyaw": 0.5 * dx}
    st = reward_db.compute_statistics(samples, failed)
    np.testing.assert_array_equal(st["count"], [[3, 1], [0, 2]])
    assert st["count"].dtype == np.int32
    np.testing.assert_array_equal(st["mean"]["dx"], [[3.0, 4.0], [nan, 3.0]])
    # sample std (ddof=1): (1,2,6) -> sqrt(((-2)^2 + (-1)^2 + 3^2) / 2) = sqrt(7); (2,4) -> sqrt(2)
    np.testing.assert_allclose(st["std"]["dx"], [[np.sqrt(7.0), nan], [nan, np.sqrt(2.0)]])
    np.testing.assert_allclose(st["std"]["dy"], 2 * st["std"]["dx"])
    assert st["scale"] == {"rx": 4.0, "ry": 8.0, "ryaw": 2.0}
    np.testing.assert_array_equal(st["reward"]["rx"], [[0.75, 1.0], [nan, 0.75]])
    np.testing.assert_array_equal(st["reward"]["ry"], [[-0.75, -1.0], [nan, -0.75]])
    assert st["reward_unit"] == {"rx": "mm", "ry": "mm", "ryaw": "deg"}


def test_statistics_all_zero_scale_one():
    zeros = np.zeros((2, 3, 3))
    st = reward_db.compute_statistics({"dx": zeros, "dy": zeros, "dyaw": zeros}, None)
    assert st["scale"]["rx"] == 1.0
    np.testing.assert_array_equal(st["reward"]["rx"], 0.0)
    np.testing.assert_array_equal(st["std"]["dx"], 0.0)


def test_statistics_deterministic_and_layout_independent():
    s = make_samples(n_missing=4)
    a = reward_db.compute_statistics(s, s["failed"])
    fortran = {k: np.asfortranarray(v) for k, v in s.items()}
    b = reward_db.compute_statistics(fortran, s["failed"])
    for group in ("mean", "std", "reward"):
        for k in a[group]:
            assert a[group][k].tobytes() == b[group][k].tobytes()
    assert a["count"].tobytes() == b["count"].tobytes()


def test_statistics_rejects_inconsistent_samples():
    s = make_samples()
    bad = dict(s, dy=s["dy"].copy())
    bad["dy"][1, 0, 0] = np.nan
    with pytest.raises(ValueError, match="NaN at other places"):
        reward_db.compute_statistics(bad, None)
    failed = s["failed"].copy()
    failed[1, 0, 0] = True  # a failed sample that holds a number
    with pytest.raises(ValueError, match="failed samples must be NaN"):
        reward_db.compute_statistics(s, failed)


# ----------------------------------------------------------------------------- write / read


def test_round_trip(db_path: Path):
    s = make_samples()
    db = reward_db.read(db_path)
    assert (db.robot, db.terrain, db.n_states, db.n_repeats) == ("caterpillar", "flat", S, R)
    np.testing.assert_array_equal(db.postures, postures())
    for k in reward_db.MEASURES:
        np.testing.assert_array_equal(db.samples[k], s[k])
        assert db.samples[k].dtype == np.float64
    np.testing.assert_array_equal(db.samples["steps"], s["steps"])
    assert db.samples["steps"].dtype == np.int32
    np.testing.assert_array_equal(db.samples["failed"], s["failed"])
    assert db.samples["failed"].dtype == bool
    st = reward_db.compute_statistics(s, s["failed"])
    for k in reward_db.MEAN_MEASURES:
        assert db.mean[k].tobytes() == st["mean"][k].tobytes()
        assert db.std[k].tobytes() == st["std"][k].tobytes()
    for k in reward_db.REWARDS:
        assert db.reward[k].tobytes() == st["reward"][k].tobytes()
    assert db.scale == st["scale"]
    assert db.reward_unit == {"rx": "mm", "ry": "mm", "ryaw": "deg"}
    assert db.reward_info["rx"]["source"] == "mean/dx"
    np.testing.assert_array_equal(db.count, st["count"])
    assert db.attrs["config"] == CONFIG
    assert db.attrs["seed"] == 3 and db.attrs["complete"] is True and db.complete
    assert db.attrs["urdf_sha256"] == SHA
    assert db.attrs["created_utc"] == CREATED
    assert db.attrs["format_version"] == reward_db.FORMAT_VERSION
    assert db.attrs["pybullet_version"]
    with h5py.File(db_path) as f:
        for name in ("samples/dx", "mean/dx", "count", "reward/rx", "postures"):
            assert f[name].fletcher32


def test_database_module_never_imports_pybullet(db_path: Path, tmp_path: Path):
    code = (
        "import sys; from qlab.formats import reward_db; reward_db.write; "
        f"reward_db.verify({str(db_path)!r}); assert 'pybullet' not in sys.modules"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=tmp_path)
    assert out.returncode == 0, out.stderr


def test_write_is_byte_reproducible(tmp_path: Path):
    a = write_db(tmp_path / "a.h5").read_bytes()
    b = write_db(tmp_path / "b.h5").read_bytes()
    assert a == b


def test_extra_rewards_and_attrs_round_trip(tmp_path: Path):
    s = make_samples()
    st = reward_db.compute_statistics(s, s["failed"])
    combined = 0.5 * st["reward"]["rx"] + 0.5 * st["reward"]["ry"]
    extra = reward_db.ExtraReward(combined, 7.5, "mm", "0.5*rx + 0.5*ry", "diagonal, w=0.5")
    path = write_db(
        tmp_path / "x.h5",
        s,
        extra_rewards={"combined": extra},
        extra_attrs={"build_note": "tiny", "weights": [0.5, 1]},
    )
    db = reward_db.read(path)
    np.testing.assert_array_equal(db.reward["combined"], combined)
    assert db.scale["combined"] == 7.5 and db.reward_unit["combined"] == "mm"
    assert db.reward_info["combined"] == {
        "source": "0.5*rx + 0.5*ry",
        "description": "diagonal, w=0.5",
    }
    assert db.attrs["build_note"] == "tiny"
    assert reward_db.verify(path).ok
    with pytest.raises(ValueError, match="schema attr"):
        write_db(tmp_path / "y.h5", s, extra_attrs={"seed": 1})
    with pytest.raises(ValueError, match=r"\[-1, 1\]"):
        write_db(
            tmp_path / "y.h5",
            s,
            extra_rewards={"big": dict(extra.__dict__, values=2 * combined + 3)},
        )
    assert not (tmp_path / "y.h5").exists()


def test_write_rejects_bad_input(tmp_path: Path):
    target = tmp_path / "bad.h5"
    incomplete = make_samples(n_missing=3)
    with pytest.raises(ValueError, match="complete=True"):
        write_db(target, incomplete)
    finite_failed = make_samples()
    finite_failed["failed"][1, 0, 0] = True
    with pytest.raises(ValueError, match="failed samples must be NaN"):
        write_db(target, finite_failed)
    with pytest.raises(ValueError, match="urdf_sha256"):
        write_db(target, urdf_sha256="abc")
    with pytest.raises(ValueError, match="JSON"):
        write_db(target, config={"x": object()})
    assert list(tmp_path.iterdir()) == []


def test_incomplete_database(tmp_path: Path):
    path = write_db(tmp_path / "partial.h5", make_samples(n_missing=3), complete=False)
    db = reward_db.read(path)
    assert not db.complete
    assert int((db.count == 0).sum()) == 3
    assert np.isnan(db.mean["dx"][db.count == 0]).all()
    assert np.isnan(db.reward["rx"][db.count == 0]).all()
    report = reward_db.verify(path)
    assert report.ok, report.problems
    s = reward_db.summary(db)
    assert s["completeness"]["measured"] == S * S - 3
    assert s["completeness"]["complete"] is False


def test_failed_write_leaves_target_untouched(tmp_path: Path, monkeypatch):
    target = write_db(tmp_path / "db.h5")
    before = target.read_bytes()
    real = h5py.Group.create_dataset

    def explode(self, name, *args, **kwargs):
        if name == "dx" and self.name == "/mean":
            raise OSError("disk full (simulated)")
        return real(self, name, *args, **kwargs)

    monkeypatch.setattr(h5py.Group, "create_dataset", explode)
    with pytest.raises(OSError, match="simulated"):
        write_db(target, make_samples(seed=99))
    assert target.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["db.h5"]
    with pytest.raises(OSError, match="simulated"):
        write_db(tmp_path / "new.h5")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["db.h5"]


# ----------------------------------------------------------------------------- damaged files


def truncate(src: Path, dst: Path) -> Path:
    data = src.read_bytes()
    dst.write_bytes(data[: len(data) // 2])
    return dst


def with_version(src: Path, dst: Path, version: int) -> Path:
    dst.write_bytes(src.read_bytes())
    with h5py.File(dst, "r+") as f:
        f.attrs["format_version"] = np.int64(version)
    return dst


def not_hdf5(src: Path, dst: Path) -> Path:
    dst.write_text("robot,terrain\ncaterpillar,flat\n")
    return dst


def missing(src: Path, dst: Path) -> Path:
    return dst


DAMAGE = {
    "truncated": (truncate, "truncated"),
    "flipped": (flip_byte, "mean/dx"),
    "newer": (lambda s, d: with_version(s, d, reward_db.FORMAT_VERSION + 1), "newer"),
    "older": (lambda s, d: with_version(s, d, 0), "supported versions: 1, 2"),
    "not_hdf5": (not_hdf5, "not an HDF5 file"),
    "missing": (missing, "no such file"),
}


@pytest.mark.parametrize("kind", sorted(DAMAGE))
def test_read_refuses_damaged(db_path: Path, tmp_path: Path, kind: str):
    make, fragment = DAMAGE[kind]
    bad = make(db_path, tmp_path / f"{kind}.h5")
    with pytest.raises(QlabError, match=fragment) as exc:
        reward_db.read(bad)
    assert "\n" not in str(exc.value)
    if kind == "missing":
        with pytest.raises(QlabError, match="no such file"):
            reward_db.verify(bad)
    else:
        report = reward_db.verify(bad)
        assert not report.ok and len(report.problems) == 1
        assert fragment in report.problems[0]


def test_read_refuses_wrong_format_and_shapes(db_path: Path, tmp_path: Path):
    wrong = tmp_path / "wrong.h5"
    wrong.write_bytes(db_path.read_bytes())
    with h5py.File(wrong, "r+") as f:
        f.attrs["format"] = "something-else"
    with pytest.raises(QlabError, match="format is 'something-else'"):
        reward_db.read(wrong)
    with h5py.File(wrong, "r+") as f:
        del f.attrs["format"]
    with pytest.raises(QlabError, match="no 'format' attr"):
        reward_db.read(wrong)

    shaped = tmp_path / "shaped.h5"
    shaped.write_bytes(db_path.read_bytes())
    with h5py.File(shaped, "r+") as f:
        f.attrs["n_repeats"] = np.int64(3)
    with pytest.raises(QlabError, match="attributes or layout were changed"):
        reward_db.read(shaped)
    with h5py.File(shaped, "r+") as f:  # a consistent fingerprint: the shape check still holds
        h5io.write_digest(f)
    with pytest.raises(QlabError, match=r"samples/dx' has shape \(2, 25, 25\), expected \(3, 25, 25\)"):
        reward_db.read(shaped)

    gone = tmp_path / "gone.h5"
    gone.write_bytes(db_path.read_bytes())
    with h5py.File(gone, "r+") as f:
        del f["std/dyaw"]
    with pytest.raises(QlabError, match="attributes or layout were changed"):
        reward_db.read(gone)
    with h5py.File(gone, "r+") as f:
        h5io.write_digest(f)
    with pytest.raises(QlabError, match="missing dataset 'std/dyaw'"):
        reward_db.read(gone)
    with pytest.raises(QlabError, match="not a file"):
        reward_db.read(tmp_path)


# ----------------------------------------------------------------------------- verify


def test_verify_good_file(db_path: Path):
    report = reward_db.verify(db_path)
    assert report.ok, report.problems
    assert report.problems == []
    assert any("fletcher32" in c for c in report.checks)
    assert any("exactly" in c for c in report.checks)


def tamper(src: Path, dst: Path, name: str, edit) -> Path:
    """Rewrite a dataset through HDF5 (checksums stay valid: only consistency can catch it)."""
    dst.write_bytes(src.read_bytes())
    with h5py.File(dst, "r+") as f:
        data = f[name][()]
        edit(data)
        f[name][...] = data
    return dst


def test_verify_catches_inconsistent_numbers(db_path: Path, tmp_path: Path):
    def bump(a):
        a[3, 4] += 1e-6

    def recount(a):
        a[0, 0] += 1

    def overflow(a):
        a[1, 1] = 1.5

    def numbered_failure(a):
        a[...] = 0  # clears the failed flags while the samples stay NaN

    cases = {
        "mean/dx": (bump, "mean/dx differs"),
        "std/dyaw": (bump, "std/dyaw differs"),
        "count": (recount, "count differs"),
        "reward/ry": (overflow, "reward/ry"),
        "samples/failed": (numbered_failure, "not flagged failed"),
    }
    for name, (edit, fragment) in cases.items():
        bad = tamper(db_path, tmp_path / f"{name.replace('/', '_')}.h5", name, edit)
        report = reward_db.verify(bad)
        assert not report.ok, name
        assert any(fragment in p for p in report.problems), (name, report.problems)


# ----------------------------------------------------------------------------- summary


def test_summary(db_path: Path):
    db = reward_db.read(db_path)
    s = reward_db.summary(db)
    json.dumps(s, allow_nan=False)  # plain, strict JSON
    assert (s["robot"], s["terrain"], s["n_states"], s["n_repeats"]) == (
        "caterpillar",
        "flat",
        S,
        R,
    )
    assert s["completeness"] == {
        "complete": True,
        "transitions": S * S,
        "measured": S * S,
        "fraction": 1.0,
        "min_count": 1,
        "max_count": 2,
    }
    assert s["mean"]["dx"]["min"] == float(np.nanmin(db.mean["dx"]))
    assert s["reward"]["rx"]["max"] <= 1.0 and s["reward"]["rx"]["scale"] == db.scale["rx"]
    big = s["largest_std"]["dyaw"]
    assert big["value"] == float(np.nanmax(db.std["dyaw"])) and big["unit"] == "deg"
    assert db.std["dyaw"][big["from"], big["to"]] == big["value"]
    assert s["failures"] == {"samples": 5, "transitions": 5}
    p = s["provenance"]
    assert p["seed"] == 3 and p["urdf_sha256"] == SHA and p["created_utc"] == CREATED
    assert set(p["versions"]) >= {"qlab", "pybullet", "numpy", "h5py"}
    assert p["config"]["world.dt"] == 0.004


# ----------------------------------------------------------------------------- CLI


def test_cli_show_and_verify_good(db_path: Path, tmp_path: Path):
    out = run_cli("show", str(db_path), cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    assert "caterpillar on flat" in out.stdout and "max std dyaw" in out.stdout
    out = run_cli("show", str(db_path), "--json", cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    assert json.loads(out.stdout)["n_states"] == S
    out = run_cli("verify", str(db_path), cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    assert "sound" in out.stdout and out.stderr == ""
    out = run_cli("verify", str(db_path), "--json", cwd=tmp_path)
    assert out.returncode == 0 and json.loads(out.stdout)["ok"] is True
    out = run_cli("verify", "--help", cwd=tmp_path)
    assert out.returncode == 0 and "qlab verify caterpillar-flat" in out.stdout


@pytest.mark.parametrize("kind", ["truncated", "flipped", "newer", "not_hdf5", "missing"])
@pytest.mark.parametrize("verb", ["show", "verify"])
def test_cli_damaged_one_line_error(db_path: Path, tmp_path: Path, verb: str, kind: str):
    make, fragment = DAMAGE[kind]
    bad = make(db_path, tmp_path / f"{kind}.h5")
    out = run_cli(verb, str(bad), cwd=tmp_path)
    assert out.returncode == (2 if kind == "missing" else 1)  # a missing file is refused by argument parsing
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1, out.stderr
    assert lines[0].startswith("qlab") and ": error: " in lines[0] and fragment in lines[0]
    assert "Traceback" not in out.stderr + out.stdout


# ----------------------------------------------------------------------------- attributes, versions, readers


@pytest.mark.parametrize(
    "attr,value",
    [("seed", np.int64(4)), ("robot", "starfish"), ("terrain", "uphill"), ("complete", np.bool_(False))],
)
def test_edited_root_attr_is_refused(db_path: Path, tmp_path: Path, attr: str, value):
    bad = tmp_path / "edited.h5"
    bad.write_bytes(db_path.read_bytes())
    with h5py.File(bad, "r+") as f:
        f.attrs[attr] = value
    with pytest.raises(QlabError, match="attributes or layout were changed") as exc:
        reward_db.read(bad)
    assert "\n" not in str(exc.value)
    report = reward_db.verify(bad)
    assert not report.ok and "attrs_sha256" in report.problems[0]


def test_edited_reward_scale_attr_is_refused(tmp_path: Path):
    extra = {"values": np.zeros((S, S)), "scale": 2.0, "unit": "mm", "source": "zero"}
    path = write_db(tmp_path / "x.h5", extra_rewards={"zero": extra})
    with h5py.File(path, "r+") as f:
        f["reward/zero"].attrs["scale"] = 20.0  # verify's arithmetic cannot see this one
    with pytest.raises(QlabError, match="attributes or layout were changed"):
        reward_db.read(path)


def test_read_verifies_numbers_by_default(db_path: Path, tmp_path: Path):
    bad = tamper(db_path, tmp_path / "bumped.h5", "mean/dx", lambda a: a.__setitem__((3, 4), a[3, 4] + 1.0))
    with pytest.raises(QlabError, match="not sound: mean/dx differs") as exc:
        reward_db.read(bad)
    assert "\n" not in str(exc.value)
    with pytest.raises(QlabError, match="not sound"):
        reward_db.as_database(bad)
    assert reward_db.read(bad, verify=False).mean["dx"][3, 4] != reward_db.read(db_path).mean["dx"][3, 4]


def test_version_1_file_is_still_read(db_path: Path, tmp_path: Path):
    old = tmp_path / "v1.h5"
    old.write_bytes(db_path.read_bytes())
    with h5py.File(old, "r+") as f:
        del f.attrs[h5io.DIGEST_ATTR]
        f.attrs["format_version"] = np.int64(1)
    db = reward_db.read(old)
    assert db.attrs["format_version"] == 1
    report = reward_db.verify(old)
    assert report.ok and any("no fingerprint" in c for c in report.checks)
    # a version-2 file relabelled 1 keeps its fingerprint, which is still checked
    relabelled = with_version(db_path, tmp_path / "relabelled.h5", 1)
    with pytest.raises(QlabError, match="attributes or layout were changed"):
        reward_db.read(relabelled)


def test_robot_files_round_trip_and_are_checked(tmp_path: Path):
    files, sha = consistent_files(b'name = "caterpillar"\nurdf = "x.urdf"\n', b"<robot name='x'/>")
    path = write_db(
        tmp_path / "self.h5", robot_files=files, urdf_sha256=sha, terrain_spec={"name": "flat", "slope_deg": 0.0}
    )
    db = reward_db.read(path)
    assert db.robot_files == files and db.attrs["terrain_spec"]["slope_deg"] == 0.0
    flipped = flip_byte(path, tmp_path / "flipped.h5", "robot_files/x.urdf")
    with pytest.raises(QlabError, match="robot_files/x.urdf' is corrupt"):
        reward_db.read(flipped)
    with pytest.raises(ValueError, match="plain file name"):
        write_db(tmp_path / "bad.h5", robot_files={"../robot.toml": b"x"})


def test_derived_database_keeps_everything(tmp_path: Path):
    files, sha = consistent_files(b"name = 'caterpillar'\nurdf = 'x.urdf'\n", b"<robot/>")
    src = write_db(
        tmp_path / "src.h5",
        robot_files=files,
        urdf_sha256=sha,
        terrain_spec={"name": "flat"},
        extra_attrs={"timeouts": 3},
    )
    db = reward_db.read(src)
    extra = reward_db.ExtraReward(np.clip(db.reward["rx"], -1, 1), db.scale["rx"], "mm", "copy of rx")
    out = reward_db.write_derived(db, tmp_path / "new.h5", {"copy": extra}, provenance={"rule": "copy"})
    new = reward_db.read(out)
    assert reward_db.verify(out).ok
    assert new.robot_files == files and new.attrs["terrain_spec"] == {"name": "flat"} and new.attrs["timeouts"] == 3
    assert json.loads(new.attrs["derived"])["rule"] == "copy" and "copy" in new.reward
    assert np.array_equal(new.samples["dx"], db.samples["dx"], equal_nan=True)
    with pytest.raises(QlabError, match="is the input database"):
        reward_db.write_derived(db, src, {"copy2": extra}, force=True)
    with pytest.raises(QlabError, match="exists; pass --force"):
        reward_db.write_derived(db, out, {"copy2": extra})


@pytest.mark.parametrize("err", [errno.ENOSPC, errno.EROFS])
def test_full_or_read_only_disk_is_one_line_and_loses_nothing(db_path: Path, monkeypatch, err: int):
    before = db_path.read_bytes()
    real_write = os.write

    def failing_write(fd, data):
        raise OSError(err, os.strerror(err))

    monkeypatch.setattr(h5io.os, "write", failing_write)
    with pytest.raises(QlabError, match="cannot write .*(no space left|read-only)") as exc:
        write_db(db_path, make_samples(seed=11))
    assert "\n" not in str(exc.value)
    monkeypatch.setattr(h5io.os, "write", real_write)
    assert db_path.read_bytes() == before
    assert sorted(p.name for p in db_path.parent.iterdir()) == [db_path.name]


def test_stale_temp_cleanup_matches_what_the_writer_makes(tmp_path: Path):
    target = tmp_path / "db.h5"
    mine = h5io.temp_path(target)
    assert mine.name.startswith(".db.h5.tmp-")
    dead = target.with_name(f".{target.name}.tmp-999999999.h5")  # no such process
    dead.write_bytes(b"half")
    mine.write_bytes(b"in progress")  # this process is alive: left alone
    other = tmp_path / ".other.h5.tmp-999999999.h5"
    other.write_bytes(b"x")
    assert h5io.clean_stale_temps(target) == [dead]
    assert mine.exists() and other.exists() and not dead.exists()
