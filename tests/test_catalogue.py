"""The robots' catalogue: every folder under urdf/ is a robot of one schema, tested without a list.

Like dm_control's suite test and MuJoCo Menagerie's model test, the robots are parametrized from
the folders: a new robot folder is loaded, settled and stepped here without editing anything.
"""

from __future__ import annotations

import shutil

import numpy as np
import pytest
from qlab.errors import QlabError
from qlab.packaged import robots_dir
from qlab.robots import DESCRIPTION_FILE, TASKS, catalogue, load_robot, resolve_description, task_of

from tests.conftest import REPO, run_cli

ENTRIES = catalogue()


def test_every_folder_with_a_description_is_in_the_catalogue_once():
    folders = sorted(p.parent.name for p in robots_dir().rglob(DESCRIPTION_FILE))
    assert [e.name for e in ENTRIES] == folders
    assert all(not e.error and e.task in TASKS for e in ENTRIES)
    assert {e.task for e in ENTRIES} == set(TASKS)  # every task has a shipped robot


@pytest.mark.parametrize("entry", ENTRIES, ids=lambda e: e.name)
def test_every_robot_loads_settles_and_steps(entry):
    """Each robot by its task's loader: a crawler executes one transition, a biped one control
    tick after settling, the lamp one tick of its scene."""
    if entry.task == "crawl":
        from qlab.sim.world import World

        spec = load_robot(entry.name)
        with World(spec, "flat") as w:
            w.settle(spec.home)
            target = (spec.home + 1) % spec.n_postures
            rec = w.execute(target)
        assert not rec.failed and np.isfinite(rec.dx)
    elif entry.task == "balance":
        from qlab.sim.biped import BipedConfig, BipedWorld, load_biped

        desc = load_biped(entry.name)
        with BipedWorld(BipedConfig(), desc) as w:
            before = w.joint_positions_deg()
            w.tick()
            assert np.all(np.isfinite(w.joint_positions_deg())) and before.shape == (len(desc.joints),)
    else:
        from qlab.sim.lamp import LampScene, load_lamp_description

        desc = load_lamp_description(entry.name)
        with LampScene(desc) as scene:
            scene.place_person(80.0)
            scene.command(90.0, 90.0)
            scene.tick()
            assert all(np.isfinite(scene.angles_deg()))
            reading = scene.sensor_cm()
            assert reading is None or np.isfinite(reading)


@pytest.mark.parametrize("entry", ENTRIES, ids=lambda e: e.name)
def test_a_robot_of_another_task_is_refused_naming_its_verbs(entry):
    loaders = {"crawl": load_robot}
    from qlab.sim.biped import load_biped
    from qlab.sim.lamp import load_lamp_description

    loaders |= {"balance": load_biped, "lamp": load_lamp_description}
    for task, load in loaders.items():
        if task != entry.task:
            with pytest.raises(QlabError, match=f"is a '{entry.task}' robot"):
                load(entry.name)


def test_a_new_robot_folder_is_found_without_editing_a_list(tmp_path, monkeypatch):
    """A copy of the caterpillar under another name, dropped into the robots folder, is a robot."""
    root = tmp_path / "urdf"
    shutil.copytree(robots_dir(), root)
    new = root / "extra" / "inchworm"
    shutil.copytree(root / "caterpillar", new)
    toml = new / DESCRIPTION_FILE
    toml.write_text(toml.read_text().replace('name = "caterpillar"', 'name = "inchworm"'))
    import qlab.robots as robots

    monkeypatch.setattr(robots, "_builtin_root", lambda: root)
    assert "inchworm" in [e.name for e in robots.catalogue("crawl")]
    assert task_of("inchworm") == "crawl" and load_robot("inchworm").n_postures == 25


def test_legacy_description_names_are_still_read(tmp_path):
    from qlab.sim.biped import load_biped
    from qlab.sim.lamp import load_lamp_description

    for name, load in (("biped", load_biped), ("lamp", load_lamp_description)):
        folder = tmp_path / name
        shutil.copytree(robots_dir() / name, folder)
        (folder / DESCRIPTION_FILE).rename(folder / f"{name}.toml")
        assert (
            resolve_description(folder, "balance" if name == "biped" else "lamp", legacy=f"{name}.toml").name
            == f"{name}.toml"
        )
        load(folder)


def test_qlab_list_shows_every_robot_with_its_task():
    out = run_cli("list", cwd=REPO).stdout
    for e in ENTRIES:
        line = next(ln for ln in out.splitlines() if ln.split()[:1] == [e.name])
        assert e.task in line.split()
