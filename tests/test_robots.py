"""URDF models and robot specs: load, limits, masses, posture ids, symmetry maps."""

from __future__ import annotations

import math
import re

import numpy as np
import pytest
import yourdfpy
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from qlab.errors import QlabError
from qlab.robots import builtin_robots, catalogue, load_robot

ROBOTS = builtin_robots("crawl")  # the posture-grid robots, found by walking urdf/


def test_builtin_robots_listed():
    """Every folder under urdf/ with a robot.toml is a robot by its folder's name, at any depth."""
    from qlab.packaged import robots_dir

    folders = sorted(p.parent.name for p in robots_dir().rglob("robot.toml"))
    assert builtin_robots() == folders
    assert {"caterpillar", "starfish", "caterpillar6", "starfish-module-legs"} <= set(ROBOTS)
    assert {"biped": "balance", "lamp": "lamp"}.items() <= {e.name: e.task for e in catalogue()}.items()
    assert not list(robots_dir().rglob("biped.toml")) and not list(robots_dir().rglob("lamp.toml"))  # one schema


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
    assert cat.posture_angles(5 * 1 + 3) == (26.0, -26.0)  # id = 5 * i_front + i_rear, index 0 is +52
    # the paper's postures: Type D (2, 14, 20) and the bridge 24 (both tips pressed down)
    assert [cat.posture_angles(s) for s in (2, 14, 20, 24)] == [
        (52.0, 0.0),
        (0.0, -52.0),
        (-52.0, 52.0),
        (-52.0, -52.0),
    ]
    star = load_robot("starfish")
    assert star.n_postures == 81 and star.n_transitions == 6561
    assert star.posture_angles(40) == (0.0, 0.0, 0.0, 0.0)
    assert star.posture_angles(27 * 2 + 9 * 0 + 3 * 1 + 2) == (-52.0, 52.0, 0.0, -52.0)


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
    assert sym.state_map[2] == 10  # (front +52, rear 0) -> (front 0, rear +52)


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
    with pytest.raises(QlabError, match="caterpillar, caterpillar-rounded, caterpillar6, starfish"):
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


# ----- strict robot.toml (every key known, every type right, every error one line) -----------
def _write(user_robot_dir, text):
    (user_robot_dir / "robot.toml").write_text(text)
    return user_robot_dir


@pytest.mark.parametrize(
    ("old", "new", "match"),
    [
        ('name = "inchworm"', 'name = "Inch Worm"', "identifier"),
        ('name = "inchworm"', 'name = "../x"', "identifier"),
        ('heading_link = "body"', 'heading_link = "body"\ncolour = "red"', "unknown key 'colour'"),
        ("stall_torque_nm = 0.5", "stall_torque_nm = 0.5\ngearing = 2", "unknown key servo.'gearing'"),
        ("stall_torque_nm = 0.5", 'stall_torque_nm = "0.5"', "servo.stall_torque_nm must be a finite number"),
        ("stall_torque_nm = 0.5", "stall_torque_nm = true", "servo.stall_torque_nm must be a finite number"),
        (
            "stall_torque_nm = 0.5",
            "stall_torque_nm = 0.5\nproportional_band_deg = 45",
            r"proportional_band_deg must be a number in \[0, 30\]",
        ),
        (
            "stall_torque_nm = 0.5",
            "stall_torque_nm = 0.5\ndamping_nms = -1",
            r"damping_nms must be a number in \[0, 1\]",
        ),
        (
            "stall_torque_nm = 0.5",
            "stall_torque_nm = 0.5\nrotor_inertia_kgm2 = 0",
            r"rotor_inertia_kgm2 must be a number in \[1e-4, 0.1\]",
        ),
        (
            "stall_torque_nm = 0.5",
            "stall_torque_nm = 0.5\nrotor_inertia_kgm2 = nan",
            r"rotor_inertia_kgm2 must be a finite number",
        ),
        (
            '[[joints]]\nname = "a"',
            '[[joints]]\nname = "a"\nenabled = "false"',
            r"joints\[0\].enabled must be true or false",
        ),
        ('[[joints]]\nname = "a"', '[[joints]]\nname = "a"\nspeed = 1', r"unknown key joints\[0\].'speed'"),
        ("home = 4", "home = 4.5", "postures.home must be an integer"),
        ("grid_deg = [-40.0, 0.0, 40.0]", 'grid_deg = [-40.0, "0", 40.0]', "postures.grid_deg must hold only"),
        ("yaw_sign = -1.0", "yaw_sign = -2.0", "yaw_sign must be 1 or -1"),
        ("displacement = [[-1.0, 0.0], [0.0, 1.0]]", "displacement = [[-1.0, 0.0], [0.0]]", "2 x 2"),
        ('heading_link = "body"', 'heading_link = "body"\nmeasured_point = "tail"', "measured_point 'tail'"),
        ('heading_link = "body"', 'heading_link = "body"\ncalibration = "nope.json"', "calibration record"),
        ('heading_link = "body"', "heading_link = 3", "heading_link must be a string"),
        ("[servo]\nstall_torque_nm = 0.5\nno_load_speed_dps = 200.0", "servo = 1", "servo must be a table"),
    ],
)
def test_robot_toml_is_strict(user_robot_dir, old, new, match):
    from tests.conftest import TWO_JOINT_TOML

    assert old in TWO_JOINT_TOML
    _write(user_robot_dir, TWO_JOINT_TOML.replace(old, new, 1))
    with pytest.raises(QlabError, match=match):
        load_robot(user_robot_dir)


@pytest.mark.parametrize(
    ("old", "new", "match"),
    [
        ('lower="-1.0"', 'lower="abc"', "lower='abc'> is not a number"),
        ('<mass value="0.1"/>', '<mass value="heavy"/>', "is not a number"),
        ('<mass value="0.1"/>', '<mass value="-0.1"/>', "mass must be a positive"),
        ('<origin xyz="0.04 0 0"/>', '<origin xyz="0.04 0"/>', "three finite numbers"),
        ('<box size="0.08 0.03 0.03"/>', '<box size="0.08 x 0.03"/>', "not a list of numbers"),
        ('lower="-1.0" upper="1.0"', 'lower="1.0" upper="-1.0"', "is above upper"),
    ],
)
def test_urdf_wrong_values_are_one_line_errors(user_robot_dir, old, new, match):
    from tests.conftest import TWO_JOINT_URDF

    assert old in TWO_JOINT_URDF
    (user_robot_dir / "inchworm.urdf").write_text(TWO_JOINT_URDF.replace(old, new, 1))
    with pytest.raises(QlabError, match=match):
        load_robot(user_robot_dir)


def test_builtin_robots_cite_their_servo_model():
    for name in ROBOTS:
        spec = load_robot(name)
        assert spec.measured_point == "com" and spec.heading_link in spec.link_names
        assert spec.servo.torque_speed == "linear" and spec.servo.dead_band_deg >= 0


# ----- a fuzz test: any mutation of a valid robot.toml loads or is a one-line QlabError ------
def _toml_value(v) -> str:
    import json

    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int | float):
        return repr(v) if math.isfinite(v) else ("nan" if math.isnan(v) else ("inf" if v > 0 else "-inf"))
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    return "{" + ", ".join(f"{_toml_key(k)} = {_toml_value(x)}" for k, x in v.items()) + "}"


def _toml_key(k: str) -> str:
    import json

    return json.dumps(k)


def _dump(d: dict) -> str:
    return "".join(f"{_toml_key(k)} = {_toml_value(v)}\n" for k, v in d.items())


_SCALARS = st.one_of(
    st.booleans(),
    st.integers(-(10**6), 10**6),
    st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=12),
)
_VALUES = st.recursive(
    _SCALARS,
    lambda inner: st.lists(inner, max_size=3) | st.dictionaries(st.text(max_size=6), inner, max_size=3),
    max_leaves=6,
)


def _paths(d, prefix=()):
    yield prefix
    if isinstance(d, dict):
        for k, v in d.items():
            yield from _paths(v, (*prefix, k))
    elif isinstance(d, list):
        for i, v in enumerate(d):
            yield from _paths(v, (*prefix, i))


@st.composite
def _mutated(draw):
    import copy
    import tomllib

    from tests.conftest import TWO_JOINT_TOML

    d = tomllib.loads(TWO_JOINT_TOML)
    for _ in range(draw(st.integers(1, 3))):
        paths = [p for p in _paths(d) if p]
        path = draw(st.sampled_from(paths))
        parent = d
        for k in path[:-1]:
            parent = parent[k]
        action = draw(st.sampled_from(["replace", "delete", "add"]))
        if action == "replace":
            parent[path[-1]] = draw(_VALUES)
        elif action == "delete" and isinstance(parent, dict):
            del parent[path[-1]]
        elif isinstance(parent, dict):
            parent[draw(st.text(min_size=1, max_size=8))] = draw(_VALUES)
        d = copy.deepcopy(d)
    return d


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(d=_mutated())
def test_fuzzed_robot_toml_loads_or_fails_in_one_line(user_robot_dir, d):
    (user_robot_dir / "robot.toml").write_text(_dump(d))
    try:
        spec = load_robot(user_robot_dir)
    except QlabError as exc:
        assert "\n" not in str(exc) and str(exc)
    else:
        assert spec.n_postures >= 1 and NAME_RE.fullmatch(spec.name)


NAME_RE = re.compile(r"[a-z0-9_-]+")


@settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(text=st.text(max_size=200))
def test_fuzzed_robot_toml_text_fails_in_one_line(user_robot_dir, text):
    from tests.conftest import TWO_JOINT_TOML

    cut = len(TWO_JOINT_TOML) // 2
    (user_robot_dir / "robot.toml").write_text(TWO_JOINT_TOML[:cut] + text + TWO_JOINT_TOML[cut:])
    try:
        load_robot(user_robot_dir)
    except QlabError as exc:
        assert "\n" not in str(exc).strip()


def test_robot_name_is_checked_when_the_robot_loads():
    for bad in ("Caterpillar", "cat pillar", "../urdf/caterpillar", "caterpillar;rm"):
        with pytest.raises(QlabError):
            load_robot(bad)


def test_shipped_learning_defaults_are_the_papers():
    """The caterpillar's and the starfish's [learning] carry [Hara]'s rates (the paper's numbers, defined once)."""
    from qlab.paper import HARA_LEARNING

    for robot, paper_says in HARA_LEARNING.items():
        mine = load_robot(robot).learning.as_dict()
        for key, value in paper_says.items():
            if key != "steps":  # [Hara]'s 10000 steps: qlab measured that more are needed (docs/learning.md)
                assert mine[key] == value, (robot, key)


@pytest.mark.parametrize(
    ("section", "fragment"),
    [
        ("alpha = 0.0\ngamma = 0.8\nsteps = 10", "learning.alpha"),
        ("alpha = 0.9\ngamma = 1.0\nsteps = 10", "learning.gamma"),
        ("alpha = 0.9\ngamma = 0.8\nsteps = 0", "learning.steps"),
        ("alpha = 0.9\ngamma = 0.8", "missing key learning.'steps'"),
        ("alpha = 0.9\ngamma = 0.8\nsteps = 10\nepsilon = 0.1", "unknown key learning.'epsilon'"),
    ],
)
def test_bad_learning_section_is_one_line(user_robot_dir, section, fragment):
    toml = user_robot_dir / "robot.toml"
    toml.write_text(toml.read_text() + f"\n[learning]\n{section}\n")
    with pytest.raises(QlabError, match=re.escape(fragment)):
        load_robot(toml)
