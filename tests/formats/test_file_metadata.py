"""Every dataset of a shipped database and of a results file says its units and what it holds."""

from __future__ import annotations

import json

import h5py
import pytest
from qlab.formats.catalog import shipped_dir

SHIPPED = sorted(shipped_dir().glob("*.h5"))


def _datasets(f):
    out = []
    f.visititems(lambda name, obj: out.append((name, obj)) if isinstance(obj, h5py.Dataset) else None)
    return out


@pytest.mark.parametrize("path", SHIPPED, ids=[p.name for p in SHIPPED])
def test_every_dataset_has_units_and_a_description(path):
    with h5py.File(path, "r") as f:
        if f.attrs.get("format") != "qlab-reward-db":
            pytest.skip(f"{path.name} is not a reward database")
        sets = _datasets(f)
        assert sets
        for name, d in sets:
            assert "units" in d.attrs, name
            assert str(d.attrs.get("description", "")).strip(), name
        joints = json.loads(f["postures"].attrs["joints"])
        assert len(joints) == f["postures"].shape[1]


def test_writer_documents_every_dataset(tmp_path):
    import numpy as np
    from qlab.formats import reward_db

    n, r = 4, 2
    rng = np.random.default_rng(0)
    samples = {k: rng.normal(size=(r, n, n)) for k in ("dx", "dy", "dyaw", "tilt")}
    samples["steps"] = np.ones((r, n, n), dtype=np.int32)
    path = reward_db.write(
        tmp_path / "t.h5",
        robot="t",
        terrain="flat",
        postures=np.zeros((n, 2)),
        samples=samples,
        config={},
        seed=0,
        urdf_sha256="0" * 64,
    )
    with h5py.File(path, "r") as f:
        for name, d in _datasets(f):
            assert "units" in d.attrs and d.attrs["description"], name


def test_results_file_documents_every_dataset(tmp_path):
    from qlab.formats.catalog import find_database

    from tests.conftest import run_cli

    out = tmp_path / "runs.h5"
    proc = run_cli("learn", str(find_database("caterpillar-flat")), "--runs", "1", "--steps", "2000", "--out", out)
    assert proc.returncode == 0, proc.stderr
    with h5py.File(out, "r") as f:
        for name, d in _datasets(f):
            assert "units" in d.attrs and d.attrs["description"], name


def test_noise_warning_only_for_rewards_below_the_noise():
    from qlab.formats import reward_db
    from qlab.formats.catalog import find_database

    cat = reward_db.read(find_database("caterpillar-flat"))
    star = reward_db.read(find_database("starfish-flat"))
    assert "noise" in reward_db.noise_warning(cat, "ry")  # the caterpillar cannot move sideways
    assert reward_db.noise_warning(cat, "rx") is None
    assert reward_db.noise_warning(star, "ry") is None
