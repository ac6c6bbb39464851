"""Generate the caterpillar and starfish URDFs from the numbers in their READMEs.

Run ``python urdf/generate.py`` after changing a number here; the URDFs are committed, this
script is the single place their geometry is computed (box inertias, joint origins, signs).

Every link is a solid box (the servo modules and brackets are box-like); inertia is that of a
uniform solid box of the link's mass: Ixx = m (y^2 + z^2) / 12 and so on.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

HERE = Path(__file__).resolve().parent

# AI-Motor (Megarobotics AI-1001) servo module ([Hara] Fig. 1-2): box 52 x 32 x 38 mm, 45 g,
# stall torque ~10 kgf*cm = 0.98 N*m, no-load speed 0.2 s / 60 deg at the rated supply.
SERVO = (0.052, 0.032, 0.038)  # m (length along the chain, width, height)
SERVO_MASS = 0.045  # kg
STALL_TORQUE = 1.0  # N*m (rounded from 0.98)
NO_LOAD_SPEED = 5.236  # rad/s = 60 deg / 0.2 s
JOINT_LIMIT = 1.5708  # rad (+/- 90 deg), beyond the +/-52 deg the posture grid uses
BRACKET_MASS = 0.005  # kg, aluminium bracket that couples a module to its neighbour
TIP_LENGTH = 0.040  # m, the caterpillar's end brackets ("tips")
TIP_MASS = 0.012  # kg
LEG_LENGTH = 0.050  # m, the starfish's legs (a bracket as high as a module)
LEG_MASS = 0.015  # kg
HUB = (0.100, 0.100, 0.038)  # m, starfish hub carrying the four servo modules
HUB_MASS = 4 * SERVO_MASS + 0.020  # kg, four modules plus the cross plate
# The variant whose legs are the servo modules ([Hara] Fig. 2: "all the AI-Motors (legs) are
# enabled"): each leg is a module swinging about its horn at the hub's edge, the hub a plate.
PLATE = (0.100, 0.100, 0.012)  # m, cross plate (assumed: the paper gives no hub size)
PLATE_MASS = 0.030  # kg, plate 20 g plus horns and cables 10 g (assumed)


@dataclass
class Link:
    name: str
    size: tuple[float, float, float]  # m
    mass: float  # kg
    offset: tuple[float, float, float] = (0.0, 0.0, 0.0)  # box centre in the link frame, m
    rgba: str = "0.15 0.15 0.15 1"


def box_inertia(m: float, size: tuple[float, float, float]) -> tuple[float, float, float]:
    x, y, z = size
    return (m * (y * y + z * z) / 12.0, m * (x * x + z * z) / 12.0, m * (x * x + y * y) / 12.0)


def f(v: float) -> str:
    return f"{v:.6g}"


def link_xml(link: Link) -> str:
    ixx, iyy, izz = box_inertia(link.mass, link.size)
    o = " ".join(f(v) for v in link.offset)
    s = " ".join(f(v) for v in link.size)
    return f"""  <link name="{link.name}">
    <inertial>
      <origin xyz="{o}" rpy="0 0 0"/>
      <mass value="{f(link.mass)}"/>
      <inertia ixx="{f(ixx)}" ixy="0" ixz="0" iyy="{f(iyy)}" iyz="0" izz="{f(izz)}"/>
    </inertial>
    <visual>
      <origin xyz="{o}" rpy="0 0 0"/>
      <geometry><box size="{s}"/></geometry>
      <material name="{link.name}_mat"><color rgba="{link.rgba}"/></material>
    </visual>
    <collision>
      <origin xyz="{o}" rpy="0 0 0"/>
      <geometry><box size="{s}"/></geometry>
    </collision>
  </link>
"""


def joint_xml(name: str, parent: str, child: str, xyz, axis) -> str:
    return f"""  <joint name="{name}" type="revolute">
    <parent link="{parent}"/>
    <child link="{child}"/>
    <origin xyz="{" ".join(f(v) for v in xyz)}" rpy="0 0 0"/>
    <axis xyz="{" ".join(f(v) for v in axis)}"/>
    <limit lower="{f(-JOINT_LIMIT)}" upper="{f(JOINT_LIMIT)}" effort="{f(STALL_TORQUE)}" velocity="{f(NO_LOAD_SPEED)}"/>
    <dynamics damping="0.0" friction="0.0"/>
  </joint>
"""


def rounded_tip_xml(link: Link, sign: float) -> str:
    """A tip whose contact is a rounded foot: a half-round end across the tip instead of box corners.

    A cylinder (radius H / 2, its axis along y, as wide as the tip) at the free end and the box up
    to the cylinder's axis replace the box's collision;
    the inertia and the visual box are the box's, so only the contact geometry changes. A real
    bracket end is bent or rubber-capped; the paper's figure shows neither, so both shapes are
    plausible and the robustness study treats the shape as a dimension.
    """
    x, w, h = link.size
    r = h / 2.0
    cx = sign * (x - r)  # the foot's axis: r inside the free end, so its outer surface is the end
    box = link_xml(link)
    capsule = f"""    <collision>
      <origin xyz="{f(cx)} 0 0" rpy="1.5707963 0 0"/>
      <geometry><cylinder radius="{f(r)}" length="{f(w)}"/></geometry>
    </collision>
    <collision>
      <origin xyz="{f(sign * (x - r) / 2)} 0 0" rpy="0 0 0"/>
      <geometry><box size="{f(x - r)} {f(w)} {f(h)}"/></geometry>
    </collision>
"""
    start = box.index("    <collision>")
    end = box.index("    </collision>\n") + len("    </collision>\n")
    return box[:start] + capsule + box[end:]


def caterpillar(rounded: bool = False) -> str:
    # Chain along x: rear_tip | rear_module | center (two modules) | front_module | front_tip.
    # Joints sit at the link boundaries, at mid-height. The base frame is the centre of `center`.
    # A positive angle lifts the moving part's free end: the front joints turn about -y (so +q
    # raises the +x end), the rear joints about +y (so +q raises the -x end).
    L, W, H = SERVO
    center = Link("center", (2 * L, W, H), 2 * SERVO_MASS + 2 * BRACKET_MASS, rgba="0.20 0.20 0.22 1")
    fmod = Link("front_module", (L, W, H), SERVO_MASS + BRACKET_MASS, (L / 2, 0, 0), "0.25 0.25 0.30 1")
    rmod = Link("rear_module", (L, W, H), SERVO_MASS + BRACKET_MASS, (-L / 2, 0, 0), "0.25 0.25 0.30 1")
    ftip = Link("front_tip", (TIP_LENGTH, W, H), TIP_MASS, (TIP_LENGTH / 2, 0, 0), "0.80 0.35 0.10 1")
    rtip = Link("rear_tip", (TIP_LENGTH, W, H), TIP_MASS, (-TIP_LENGTH / 2, 0, 0), "0.10 0.45 0.80 1")
    parts = [
        '<?xml version="1.0"?>\n<!-- Generated by urdf/generate.py; edit the numbers there. -->\n',
        f'<robot name="{"caterpillar-rounded" if rounded else "caterpillar"}">\n',
    ]
    for link in (center, fmod, rmod):
        parts.append(link_xml(link))
    for link, sign in ((ftip, 1.0), (rtip, -1.0)):
        parts.append(rounded_tip_xml(link, sign) if rounded else link_xml(link))
    parts.append(joint_xml("front_inner", "center", "front_module", (L, 0, 0), (0, -1, 0)))
    parts.append(joint_xml("front", "front_module", "front_tip", (L, 0, 0), (0, -1, 0)))
    parts.append(joint_xml("rear_inner", "center", "rear_module", (-L, 0, 0), (0, 1, 0)))
    parts.append(joint_xml("rear", "rear_module", "rear_tip", (-L, 0, 0), (0, 1, 0)))
    parts.append("</robot>\n")
    return "".join(parts)


def starfish(module_legs: bool = False) -> str:
    # Square hub, four legs hinged at the middle of each hub edge at mid-height. Each hinge axis is
    # horizontal and tangential to the hub; signs chosen so that +q lifts the leg's free end:
    # front (+x) about -y, left (+y) about +x, rear (-x) about +y, right (-y) about -x.
    hx, hy, _ = HUB
    W, H = SERVO[1], SERVO[2]
    hub = Link("hub", PLATE if module_legs else HUB, PLATE_MASS if module_legs else HUB_MASS, rgba="0.20 0.20 0.22 1")
    leg_len, leg_mass = (SERVO[0], SERVO_MASS) if module_legs else (LEG_LENGTH, LEG_MASS)
    name = "starfish-module-legs" if module_legs else "starfish"
    legs = [
        (
            "front",
            (hx / 2, 0, 0),
            (0, -1, 0),
            (leg_len, W, H),
            (leg_len / 2, 0, 0),
            "0.80 0.35 0.10 1",
        ),
        (
            "left",
            (0, hy / 2, 0),
            (1, 0, 0),
            (W, leg_len, H),
            (0, leg_len / 2, 0),
            "0.20 0.60 0.25 1",
        ),
        (
            "rear",
            (-hx / 2, 0, 0),
            (0, 1, 0),
            (leg_len, W, H),
            (-leg_len / 2, 0, 0),
            "0.10 0.45 0.80 1",
        ),
        (
            "right",
            (0, -hy / 2, 0),
            (-1, 0, 0),
            (W, leg_len, H),
            (0, -leg_len / 2, 0),
            "0.70 0.65 0.15 1",
        ),
    ]
    parts = [
        '<?xml version="1.0"?>\n<!-- Generated by urdf/generate.py; edit the numbers there. -->\n',
        f'<robot name="{name}">\n',
        link_xml(hub),
    ]
    for name, _origin, _axis, size, offset, rgba in legs:
        parts.append(link_xml(Link(f"leg_{name}", size, leg_mass, offset, rgba)))
    for name, origin, axis, *_ in legs:
        parts.append(joint_xml(name, "hub", f"leg_{name}", origin, axis))
    parts.append("</robot>\n")
    return "".join(parts)


def main() -> None:
    (HERE / "caterpillar" / "caterpillar.urdf").write_text(caterpillar())
    (HERE / "starfish" / "starfish.urdf").write_text(starfish())
    variant = HERE / "extra" / "starfish-module-legs" / "starfish-module-legs.urdf"
    variant.write_text(starfish(module_legs=True))
    (HERE / "extra" / "caterpillar-rounded" / "caterpillar-rounded.urdf").write_text(caterpillar(rounded=True))


if __name__ == "__main__":
    main()
