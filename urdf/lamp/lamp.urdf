<?xml version="1.0"?>
<!-- The lamp robot of "Multi Behavior Learning of Lamp Robot based on Q-learning" [Lamp robot]:
     a weighted base with a post, a shoulder servo, an upper arm, a head servo and a shade that
     carries the light (bulb) and an SRF04-like ultrasonic sensor. Units: m, kg, rad.
     Every number and its source: README.md. Joint angles 0..180 deg as the paper's servos. -->
<robot name="lamp">
  <material name="base_grey"><color rgba="0.25 0.25 0.28 1"/></material>
  <material name="arm_white"><color rgba="0.85 0.85 0.82 1"/></material>
  <material name="servo_blue"><color rgba="0.15 0.3 0.6 1"/></material>
  <material name="shade_red"><color rgba="0.75 0.2 0.15 1"/></material>
  <material name="bulb_off"><color rgba="0.45 0.45 0.4 1"/></material>
  <material name="sensor_green"><color rgba="0.1 0.5 0.25 1"/></material>

  <link name="base">
    <inertial>
      <origin xyz="0 0 0.03"/>
      <mass value="0.9"/>
      <inertia ixx="1.4e-3" ixy="0" ixz="0" iyy="1.4e-3" iyz="0" izz="2.5e-3"/>
    </inertial>
    <visual><origin xyz="0 0 0.015"/><geometry><cylinder radius="0.075" length="0.03"/></geometry><material name="base_grey"/></visual>
    <visual><origin xyz="0 0 0.09"/><geometry><cylinder radius="0.012" length="0.12"/></geometry><material name="arm_white"/></visual>
    <visual><origin xyz="0 0 0.15"/><geometry><box size="0.04 0.02 0.04"/></geometry><material name="servo_blue"/></visual>
    <collision><origin xyz="0 0 0.015"/><geometry><cylinder radius="0.075" length="0.03"/></geometry></collision>
  </link>

  <!-- Shoulder servo: 0 deg puts the arm 30 deg below the forward horizontal, 180 deg 30 deg
       above the backward one (arm elevation = angle - 30 deg). -->
  <joint name="shoulder" type="revolute">
    <parent link="base"/>
    <child link="upper_arm"/>
    <origin xyz="0 0 0.15" rpy="0 0.5235987755982988 0"/>
    <axis xyz="0 -1 0"/>
    <limit lower="0" upper="3.141592653589793" effort="0.98" velocity="6.545"/>
    <dynamics damping="0.01" friction="0.0"/>
  </joint>

  <link name="upper_arm">
    <inertial>
      <origin xyz="0.14 0 0"/>
      <mass value="0.10"/>
      <inertia ixx="5e-6" ixy="0" ixz="0" iyy="6.6e-4" iyz="0" izz="6.6e-4"/>
    </inertial>
    <visual><origin xyz="0.14 0 0" rpy="0 1.5707963267948966 0"/><geometry><cylinder radius="0.01" length="0.28"/></geometry><material name="arm_white"/></visual>
    <visual><origin xyz="0.28 0 0"/><geometry><box size="0.04 0.02 0.04"/></geometry><material name="servo_blue"/></visual>
    <collision><origin xyz="0.14 0 0" rpy="0 1.5707963267948966 0"/><geometry><cylinder radius="0.01" length="0.28"/></geometry></collision>
  </link>

  <!-- Head servo: beam elevation = shoulder + head - 180 deg (0 deg: the shade points 150 deg
       below the arm's direction). -->
  <joint name="head" type="revolute">
    <parent link="upper_arm"/>
    <child link="head"/>
    <origin xyz="0.28 0 0" rpy="0 2.6179938779914944 0"/>
    <axis xyz="0 -1 0"/>
    <limit lower="0" upper="3.141592653589793" effort="0.98" velocity="6.545"/>
    <dynamics damping="0.01" friction="0.0"/>
  </joint>

  <link name="head">
    <inertial>
      <origin xyz="0.04 0 0"/>
      <mass value="0.12"/>
      <inertia ixx="6e-5" ixy="0" ixz="0" iyy="8e-5" iyz="0" izz="8e-5"/>
    </inertial>
    <visual><origin xyz="0.015 0 0" rpy="0 1.5707963267948966 0"/><geometry><cylinder radius="0.008" length="0.03"/></geometry><material name="arm_white"/></visual>
    <visual><origin xyz="0.05 0 0" rpy="0 1.5707963267948966 0"/><geometry><cylinder radius="0.04" length="0.05"/></geometry><material name="shade_red"/></visual>
    <collision><origin xyz="0.05 0 0" rpy="0 1.5707963267948966 0"/><geometry><cylinder radius="0.04" length="0.05"/></geometry></collision>
  </link>

  <joint name="bulb_mount" type="fixed">
    <parent link="head"/>
    <child link="bulb"/>
    <origin xyz="0.075 0 0.0"/>
  </joint>
  <link name="bulb">
    <inertial><mass value="0.001"/><inertia ixx="1e-8" ixy="0" ixz="0" iyy="1e-8" iyz="0" izz="1e-8"/></inertial>
    <visual><geometry><sphere radius="0.025"/></geometry><material name="bulb_off"/></visual>
  </link>

  <!-- The ultrasonic sensor (SRF04-like) on the rim of the shade, looking along the shade's axis. -->
  <joint name="sensor_mount" type="fixed">
    <parent link="head"/>
    <child link="sensor"/>
    <origin xyz="0.08 0 0.045"/>
  </joint>
  <link name="sensor">
    <inertial><mass value="0.001"/><inertia ixx="1e-8" ixy="0" ixz="0" iyy="1e-8" iyz="0" izz="1e-8"/></inertial>
    <visual><geometry><box size="0.01 0.043 0.02"/></geometry><material name="sensor_green"/></visual>
  </link>
</robot>
