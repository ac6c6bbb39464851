# ruff: noqa: D103
"""Generate the biped's URDF and its description (``biped.urdf``, ``robot.toml``).

Run ``python urdf/biped/generate.py`` after changing a number here; both files are committed and
this script is the one place their numbers live (README.md gives each one's source). The robot
is a lower body after the HSR-IV of [Park 2004] section 3.1: 12 RC-servo joints (per leg hip
yaw, hip roll, hip pitch, knee, ankle pitch, ankle roll), no upper body, and four force-sensing
pads at the corners of each sole.

Frames: x forward, y left, z up; the pelvis is the base link. Every link is a uniform solid box
(Ixx = m (y^2 + z^2) / 12 ...); the pads are small spheres so that each touches the ground in
one point directly under its centre (the FSR position of eq. (6)).
"""

from __future__ import annotations

from pathlib import Path

HERE = Path(__file__).resolve().parent

# ---------------------------------------------------------------- numbers (README: sources)
SERVO_MASS = 0.060  # kg, a standard-size RC servo (assumption, README)
STALL_TORQUE = 1.2  # N*m, about 12 kgf*cm (assumption, README)
NO_LOAD_SPEED = 6.0  # rad/s, about 0.17 s / 60 deg (assumption, README)
JOINT_LIMIT_DEG = 90.0  # +/- deg, the RC servo's usable 180 deg range
BRACKET_MASS = 0.015  # kg, aluminium bracket per servo
HIP_SPACING = 0.090  # m, distance between the two hip yaw axes (y)
PELVIS = (0.080, 0.130, 0.040)  # m, x * y * z
PELVIS_MASS = 2 * (SERVO_MASS + BRACKET_MASS) + 0.150  # kg: two hip-yaw servos + plate and controller board
HIP_YAW_DROP = 0.020  # m, pelvis centre -> hip yaw joint
HIP_ROLL_DROP = 0.030  # m, hip yaw -> hip roll joint (hip roll and hip pitch axes intersect)
THIGH = 0.100  # m, hip pitch -> knee
SHIN = 0.100  # m, knee -> ankle pitch (ankle pitch and ankle roll axes intersect)
ANKLE_HEIGHT = 0.040  # m, ankle roll axis -> sole
FOOT = (0.120, 0.075, 0.006)  # m, sole plate x * y * z
FOOT_MASS = 0.060  # kg
PAD_RADIUS = 0.004  # m, FSR pad (a small dome under each corner)
PAD_MASS = 0.002  # kg
PAD_INSET = (0.015, 0.0075)  # m, pad centre from the sole's edge (x, y)
LEG_WIDTH = 0.040  # m, x and y size of the leg links

# (joint, parent link suffix, child link, axis, origin z in the parent frame, child box, box z offset, mass)
LEG = [
    ("hip_yaw", "pelvis", "hip_yaw_link", (0, 0, 1), None, (0.040, 0.040, 0.020), -0.010, SERVO_MASS + BRACKET_MASS),
    (
        "hip_roll",
        "hip_yaw_link",
        "hip_roll_link",
        (1, 0, 0),
        -HIP_ROLL_DROP,
        (0.040, 0.040, 0.030),
        0.0,
        SERVO_MASS + BRACKET_MASS,
    ),
    (
        "hip_pitch",
        "hip_roll_link",
        "thigh",
        (0, 1, 0),
        0.0,
        (LEG_WIDTH, 0.035, THIGH),
        -THIGH / 2,
        SERVO_MASS + 4 * BRACKET_MASS,
    ),
    ("knee", "thigh", "shin", (0, 1, 0), -THIGH, (LEG_WIDTH, 0.035, SHIN), -SHIN / 2, SERVO_MASS + 4 * BRACKET_MASS),
    ("ankle_pitch", "shin", "ankle_link", (0, 1, 0), -SHIN, (0.030, 0.030, 0.030), 0.0, SERVO_MASS + BRACKET_MASS),
    ("ankle_roll", "ankle_link", "foot", (1, 0, 0), 0.0, FOOT, -(ANKLE_HEIGHT - FOOT[2] / 2), FOOT_MASS),
]
CORNERS = {"front_outer": (1, 1), "front_inner": (1, -1), "rear_outer": (-1, 1), "rear_inner": (-1, -1)}

# Standing posture (deg): slightly bent knees, legs parallel, feet flat (README).
STANDING = {"hip_pitch": -10.0, "knee": 20.0, "ankle_pitch": -10.0}


def f(v: float) -> str:
    return f"{v:.6g}"


def box_inertia(m, size):
    x, y, z = size
    return m * (y * y + z * z) / 12.0, m * (x * x + z * z) / 12.0, m * (x * x + y * y) / 12.0


def link_box(name, size, z_off, mass, rgba="0.2 0.2 0.25 1"):
    ixx, iyy, izz = box_inertia(mass, size)
    s = " ".join(f(v) for v in size)
    o = f"0 0 {f(z_off)}"
    return f"""  <link name="{name}">
    <inertial><origin xyz="{o}"/><mass value="{f(mass)}"/>
      <inertia ixx="{f(ixx)}" ixy="0" ixz="0" iyy="{f(iyy)}" iyz="0" izz="{f(izz)}"/></inertial>
    <visual><origin xyz="{o}"/><geometry><box size="{s}"/></geometry>
      <material name="{name}_mat"><color rgba="{rgba}"/></material></visual>
    <collision><origin xyz="{o}"/><geometry><box size="{s}"/></geometry></collision>
  </link>
"""


def link_pad(name):
    i = 0.4 * PAD_MASS * PAD_RADIUS**2
    return f"""  <link name="{name}">
    <inertial><mass value="{f(PAD_MASS)}"/><inertia ixx="{f(i)}" ixy="0" ixz="0" iyy="{f(i)}" iyz="0" izz="{f(i)}"/>
    </inertial>
    <visual><geometry><sphere radius="{f(PAD_RADIUS)}"/></geometry>
      <material name="{name}_mat"><color rgba="0.9 0.5 0.1 1"/></material></visual>
    <collision><geometry><sphere radius="{f(PAD_RADIUS)}"/></geometry></collision>
  </link>
"""


def joint(name, parent, child, xyz, axis=None):
    if axis is None:
        return f"""  <joint name="{name}" type="fixed"><parent link="{parent}"/><child link="{child}"/>
    <origin xyz="{" ".join(f(v) for v in xyz)}"/></joint>
"""
    lim = JOINT_LIMIT_DEG * 3.141592653589793 / 180.0
    return f"""  <joint name="{name}" type="revolute"><parent link="{parent}"/><child link="{child}"/>
    <origin xyz="{" ".join(f(v) for v in xyz)}"/><axis xyz="{" ".join(f(v) for v in axis)}"/>
    <limit lower="{f(-lim)}" upper="{f(lim)}" effort="{f(STALL_TORQUE)}" velocity="{f(NO_LOAD_SPEED)}"/>
    <dynamics damping="0.01" friction="0.0"/></joint>
"""


def pad_positions() -> dict[str, tuple[float, float]]:
    """Pad centres (x, y) in the left foot's frame (m), by corner; the right foot mirrors y."""
    hx = FOOT[0] / 2 - PAD_INSET[0]
    hy = FOOT[1] / 2 - PAD_INSET[1]
    return {c: (sx * hx, sy * hy) for c, (sx, sy) in CORNERS.items()}


def urdf() -> str:
    out = ['<?xml version="1.0"?>', "<!-- generated by urdf/biped/generate.py: edit there -->", '<robot name="biped">']
    out.append(link_box("pelvis", PELVIS, 0.0, PELVIS_MASS, "0.1 0.3 0.6 1"))
    for leg, side in (("left", 1), ("right", -1)):
        for jn, parent, child, axis, z, size, z_off, mass in LEG:
            parent_name = "pelvis" if parent == "pelvis" else f"{leg}_{parent}"
            out.append(link_box(f"{leg}_{child}", size, z_off, mass))
            xyz = (0.0, side * HIP_SPACING / 2, -HIP_YAW_DROP) if z is None else (0.0, 0.0, z)
            out.append(joint(f"{leg}_{jn}", parent_name, f"{leg}_{child}", xyz, axis))
        # pads hang from the sole plate; their bottoms are the contact plane ANKLE_HEIGHT + PAD below the ankle
        for corner, (px, py) in pad_positions().items():
            name = f"{leg}_pad_{corner}"
            out.append(link_pad(name))
            out.append(joint(f"{name}_mount", f"{leg}_foot", name, (px, side * py, -ANKLE_HEIGHT)))
    out.append("</robot>")
    return "\n".join(out) + "\n"


def description() -> str:
    joints = [f"{leg}_{jn}" for leg in ("left", "right") for jn, *_ in LEG]
    standing = {j: STANDING.get(j.split("_", 1)[1], 0.0) for j in joints}
    lines = [
        "# generated by urdf/biped/generate.py: edit there (README.md gives every number's source)",
        'name = "biped"',
        'task = "balance"',
        'urdf = "biped.urdf"',
        'summary = "12-servo biped: keeps its balance under a sideways push with its ankle roll servos"',
        'base_link = "pelvis"',
        f"joints = [{', '.join(repr(j).replace(chr(39), chr(34)) for j in joints)}]",
        'ankle_roll = ["left_ankle_roll", "right_ankle_roll"]',
        'hip_roll = ["left_hip_roll", "right_hip_roll"]',
        f"pad_radius_m = {f(PAD_RADIUS)}",
        "",
        "[servo]",
        f"stall_torque_nm = {f(STALL_TORQUE)}",
        f"no_load_speed_rad_s = {f(NO_LOAD_SPEED)}",
        f"limit_deg = {f(JOINT_LIMIT_DEG)}",
        "",
        "[standing_deg]",
    ]
    lines += [f"{j} = {f(v)}" for j, v in standing.items()]
    lines += ["", "[pads]"]
    lines += [
        f"{leg} = [{', '.join(f'{chr(34)}{leg}_pad_{c}{chr(34)}' for c in CORNERS)}]" for leg in ("left", "right")
    ]
    return "\n".join(lines) + "\n"


def total_mass() -> float:
    leg = sum(m for *_, m in LEG) + 4 * PAD_MASS
    return PELVIS_MASS + 2 * leg


if __name__ == "__main__":
    (HERE / "biped.urdf").write_text(urdf())
    (HERE / "robot.toml").write_text(description())
    print(f"wrote biped.urdf and robot.toml; total mass {total_mass():.3f} kg")
