"""World owns its pictures: pose, set_pose, markers and the camera (no caller drives the client)."""

from __future__ import annotations

import numpy as np
import pytest
from qlab.errors import QlabError
from qlab.robots import load_robot
from qlab.sim.world import World


@pytest.fixture(scope="module")
def world():
    with World(load_robot("caterpillar"), "flat") as w:
        w.settle(12)
        yield w


def test_set_pose_restores_a_recorded_pose(world):
    before = world.pose()
    world.execute(2)
    moved = world.pose()
    assert not np.allclose(moved.joints, before.joints)
    world.set_pose(before)
    again = world.pose()
    np.testing.assert_allclose(again.position, before.position, atol=1e-9)
    np.testing.assert_allclose(again.joints, before.joints, atol=1e-9)


def test_render_is_an_rgb_picture_of_the_robot(world):
    com = world.pose().com
    img = world.render(64, 48, eye=com + np.array([0.0, -0.5, 0.3]), target=com, up=(0, 0, 1))
    assert img.shape == (48, 64, 3) and img.dtype == np.uint8
    empty = world.render(64, 48, eye=com + np.array([0.0, -0.5, 0.3]), target=com + np.array([0, 0, 5.0]), up=(0, 0, 1))
    assert np.abs(img.astype(int) - empty.astype(int)).sum() > 0  # the robot is in the first picture only


def test_markers_are_visible_and_unknown_kinds_refused(world):
    com = world.pose().com
    cam = dict(eye=com + np.array([0.0, -0.4, 0.4]), target=com, up=(0, 0, 1))
    a = world.render(64, 48, **cam)
    world.add_marker("start", (com[0], com[1] - 0.05, 0.004))
    b = world.render(64, 48, **cam)
    assert np.abs(a.astype(int) - b.astype(int)).sum() > 0
    with pytest.raises(QlabError, match="unknown marker"):
        world.add_marker("flag", (0, 0, 0))
