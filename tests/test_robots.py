"""URDF models and robot specs: load, limits, masses, posture ids, symmetry maps."""

from __future__ import annotations

import math

import numpy as np
import pytest
import yourdfpy

from lab.errors import QlabError
from lab.robots import builtin_robots, load_robot

ROBOTS = builtin_robots()


def test_builtin_robots_listed():
    assert ROBOTS == ["caterpillar", "starfish"]


@pytest.mark.parametrize("name", ROBOTS)
def test_urdf_loads_with_yourdfpy(name):
    spec = load_robot(name)
    urdf = yourdfpy.URDF.load(str(spec.urdf_path), build_scene_graph=True, load_meshes=False)
    actuated = set(urdf.actuated_joint_names)
    assert {j.name for j in spec.joints} == actuated
    for jname in actuated:
        joint = urdf.joint_map[jname]
        assert math.isfinite(joint.limit.lower) and math.isfinite(joint.limit.upper)
        assert joint.limit.lower < 0 < joint.limit.upper
        assert joint.limit.effort > 0 and joint.limit.velocity > 0
    for link in urdf.robot.links:
        inertial = link.inertial
        assert inertial is not None and inertial.mass > 0, link.name
        eig = np.linalg.eigvalsh(inertial.inertia)
        assert np.all(eig > 0), link.name
        # triangle inequality of principal moments (physically valid inertia)
        assert eig[0] + eig[1] >= eig[2] - 1e-12


def test_expected_joints():
    cat = load_robot("caterpillar")
    assert cat.order == ("front", "rear")
    assert {j.name: j.enabled for j in cat.joints} == {
        "front": True,
        "rear": True,
        "front_inner": False,
        "rear_inner": False,
    }
    star = load_robot("starfish")
    assert star.order == ("front", "left", "rear", "right")
    assert all(j.enabled for j in star.joints)


def test_paper_posture_ids():
    cat = load_robot("caterpillar")
    assert cat.n_postures == 25 and cat.n_transitions == 625
    assert cat.posture_angles(12) == (0.0, 0.0)
    assert cat.posture_angles(5 * 1 + 3) == (-26.0, 26.0)  # id = 5 * i_front + i_rear
    star = load_robot("starfish")
    assert star.n_postures == 81 and star.n_transitions == 6561
    assert star.posture_angles(40) == (0.0, 0.0, 0.0, 0.0)
    assert star.posture_angles(27 * 2 + 9 * 0 + 3 * 1 + 2) == (52.0, -52.0, 0.0, 52.0)


@pytest.mark.parametrize("name", ROBOTS)
def test_posture_ids_round_trip(name):
    spec = load_robot(name)
    for s in range(spec.n_postures):
        assert spec.posture_id(spec.posture_indices(s)) == s
        assert spec.posture_id_from_angles(spec.posture_angles(s)) == s
    table = spec.posture_table
    assert table.shape == (spec.n_postures, len(spec.order))
    assert len({tuple(r) for r in table}) == spec.n_postures


@pytest.mark.parametrize("name", ROBOTS)
def test_symmetry_maps_are_permutations(name):
    spec = load_robot(name)
    assert spec.symmetries
    for sym in spec.symmetries:
        perm = np.asarray(sym.state_map)
        assert sorted(perm.tolist()) == list(range(spec.n_postures))
        # the displacement map is orthogonal and its order matches the state map's order
        m = np.asarray(sym.displacement)
        assert np.allclose(m @ m.T, np.eye(2))
        assert np.allclose(np.linalg.matrix_power(m, sym.order), np.eye(2))


def test_caterpillar_mirror():
    spec = load_robot("caterpillar")
    sym = spec.symmetry("mirror_front_rear")
    assert sym.order == 2
    for s in range(spec.n_postures):
        f, r = spec.posture_angles(s)
        assert spec.posture_angles(sym.state_map[s]) == (r, f)
    assert sym.state_map[12] == 12
    assert sym.state_map[2] == 10  # (front -52, rear 0) -> (front 0, rear -52)


def test_starfish_rotation():
    spec = load_robot("starfish")
    sym = spec.symmetry("rotate_90")
    assert sym.order == 4
    assert sym.state_map[40] == 40
    for s in range(spec.n_postures):
        f, left, r, ri = spec.posture_angles(s)
        assert spec.posture_angles(sym.state_map[s]) == (ri, f, left, r)
    # (dx, dy) -> (-dy, dx)
    assert np.allclose(np.asarray(sym.displacement) @ [1.0, 0.0], [0.0, 1.0])


def test_user_robot_needs_no_code(user_robot_dir):
    spec = load_robot(user_robot_dir)
    assert spec.name == "inchworm" and spec.n_postures == 9 and spec.home == 4
    assert spec.symmetry("swap").state_map[1] == 3
    spec2 = load_robot(user_robot_dir / "robot.toml")
    assert spec2.posture_table.tolist() == spec.posture_table.tolist()


def test_unknown_robot_lists_valid():
    with pytest.raises(QlabError, match="caterpillar, starfish"):
        load_robot("snake")


def test_missing_joint_lists_valid(user_robot_dir):
    toml = user_robot_dir / "robot.toml"
    toml.write_text(toml.read_text().replace('name = "b"', 'name = "c"').replace('"a", "b"]', '"a", "c"]'))
    with pytest.raises(QlabError, match=r"movable joints: \['a', 'b'\]"):
        load_robot(user_robot_dir)


def test_posture_outside_limits(user_robot_dir):
    toml = user_robot_dir / "robot.toml"
    toml.write_text(toml.read_text().replace("[-40.0, 0.0, 40.0]", "[-80.0, 0.0, 40.0]"))
    with pytest.raises(QlabError, match="outside its URDF limits"):
        load_robot(user_robot_dir)


def test_malformed_urdf(user_robot_dir):
    (user_robot_dir / "inchworm.urdf").write_text("<robot><link name='x'>")
    with pytest.raises(QlabError, match="cannot parse URDF"):
        load_robot(user_robot_dir)


@pytest.mark.parametrize("bad", [-1, 25, 2.5, "x", None])
def test_posture_out_of_range(bad):
    with pytest.raises(QlabError, match="0..24"):
        load_robot("caterpillar").check_posture(bad)
