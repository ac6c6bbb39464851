<?xml version="1.0"?>
<!-- A six-joint caterpillar built from the numbers of urdf/generate.py (see README.md). -->
<robot name="caterpillar6">
  <link name="center">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0.1"/>
      <inertia ixx="2.05667e-05" ixy="0" ixz="0" iyy="0.000102167" iyz="0" izz="9.86667e-05"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><box size="0.104 0.032 0.038"/></geometry>
      <material name="center_mat"><color rgba="0.20 0.20 0.22 1"/></material>
    </visual>
    <collision>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><box size="0.104 0.032 0.038"/></geometry>
    </collision>
  </link>
  <link name="front_module">
    <inertial>
      <origin xyz="0.026 0 0" rpy="0 0 0"/>
      <mass value="0.05"/>
      <inertia ixx="1.02833e-05" ixy="0" ixz="0" iyy="1.72833e-05" iyz="0" izz="1.55333e-05"/>
    </inertial>
    <visual>
      <origin xyz="0.026 0 0" rpy="0 0 0"/>
      <geometry><box size="0.052 0.032 0.038"/></geometry>
      <material name="front_module_mat"><color rgba="0.25 0.25 0.30 1"/></material>
    </visual>
    <collision>
      <origin xyz="0.026 0 0" rpy="0 0 0"/>
      <geometry><box size="0.052 0.032 0.038"/></geometry>
    </collision>
  </link>
  <link name="front_module2">
    <inertial>
      <origin xyz="0.026 0 0" rpy="0 0 0"/>
      <mass value="0.05"/>
      <inertia ixx="1.02833e-05" ixy="0" ixz="0" iyy="1.72833e-05" iyz="0" izz="1.55333e-05"/>
    </inertial>
    <visual>
      <origin xyz="0.026 0 0" rpy="0 0 0"/>
      <geometry><box size="0.052 0.032 0.038"/></geometry>
      <material name="front_module2_mat"><color rgba="0.30 0.30 0.35 1"/></material>
    </visual>
    <collision>
      <origin xyz="0.026 0 0" rpy="0 0 0"/>
      <geometry><box size="0.052 0.032 0.038"/></geometry>
    </collision>
  </link>
  <link name="front_tip">
    <inertial>
      <origin xyz="0.02 0 0" rpy="0 0 0"/>
      <mass value="0.012"/>
      <inertia ixx="2.468e-06" ixy="0" ixz="0" iyy="3.044e-06" iyz="0" izz="2.624e-06"/>
    </inertial>
    <visual>
      <origin xyz="0.02 0 0" rpy="0 0 0"/>
      <geometry><box size="0.04 0.032 0.038"/></geometry>
      <material name="front_tip_mat"><color rgba="0.80 0.35 0.10 1"/></material>
    </visual>
    <collision>
      <origin xyz="0.02 0 0" rpy="0 0 0"/>
      <geometry><box size="0.04 0.032 0.038"/></geometry>
    </collision>
  </link>
  <link name="rear_module">
    <inertial>
      <origin xyz="-0.026 0 0" rpy="0 0 0"/>
      <mass value="0.05"/>
      <inertia ixx="1.02833e-05" ixy="0" ixz="0" iyy="1.72833e-05" iyz="0" izz="1.55333e-05"/>
    </inertial>
    <visual>
      <origin xyz="-0.026 0 0" rpy="0 0 0"/>
      <geometry><box size="0.052 0.032 0.038"/></geometry>
      <material name="rear_module_mat"><color rgba="0.25 0.25 0.30 1"/></material>
    </visual>
    <collision>
      <origin xyz="-0.026 0 0" rpy="0 0 0"/>
      <geometry><box size="0.052 0.032 0.038"/></geometry>
    </collision>
  </link>
  <link name="rear_module2">
    <inertial>
      <origin xyz="-0.026 0 0" rpy="0 0 0"/>
      <mass value="0.05"/>
      <inertia ixx="1.02833e-05" ixy="0" ixz="0" iyy="1.72833e-05" iyz="0" izz="1.55333e-05"/>
    </inertial>
    <visual>
      <origin xyz="-0.026 0 0" rpy="0 0 0"/>
      <geometry><box size="0.052 0.032 0.038"/></geometry>
      <material name="rear_module2_mat"><color rgba="0.30 0.30 0.35 1"/></material>
    </visual>
    <collision>
      <origin xyz="-0.026 0 0" rpy="0 0 0"/>
      <geometry><box size="0.052 0.032 0.038"/></geometry>
    </collision>
  </link>
  <link name="rear_tip">
    <inertial>
      <origin xyz="-0.02 0 0" rpy="0 0 0"/>
      <mass value="0.012"/>
      <inertia ixx="2.468e-06" ixy="0" ixz="0" iyy="3.044e-06" iyz="0" izz="2.624e-06"/>
    </inertial>
    <visual>
      <origin xyz="-0.02 0 0" rpy="0 0 0"/>
      <geometry><box size="0.04 0.032 0.038"/></geometry>
      <material name="rear_tip_mat"><color rgba="0.10 0.45 0.80 1"/></material>
    </visual>
    <collision>
      <origin xyz="-0.02 0 0" rpy="0 0 0"/>
      <geometry><box size="0.04 0.032 0.038"/></geometry>
    </collision>
  </link>
  <joint name="front_inner" type="revolute">
    <parent link="center"/>
    <child link="front_module"/>
    <origin xyz="0.052 0 0" rpy="0 0 0"/>
    <axis xyz="0 -1 0"/>
    <limit lower="-1.5708" upper="1.5708" effort="1" velocity="5.236"/>
    <dynamics damping="0.0" friction="0.0"/>
  </joint>
  <joint name="front_mid" type="revolute">
    <parent link="front_module"/>
    <child link="front_module2"/>
    <origin xyz="0.052 0 0" rpy="0 0 0"/>
    <axis xyz="0 -1 0"/>
    <limit lower="-1.5708" upper="1.5708" effort="1" velocity="5.236"/>
    <dynamics damping="0.0" friction="0.0"/>
  </joint>
  <joint name="front" type="revolute">
    <parent link="front_module2"/>
    <child link="front_tip"/>
    <origin xyz="0.052 0 0" rpy="0 0 0"/>
    <axis xyz="0 -1 0"/>
    <limit lower="-1.5708" upper="1.5708" effort="1" velocity="5.236"/>
    <dynamics damping="0.0" friction="0.0"/>
  </joint>
  <joint name="rear_inner" type="revolute">
    <parent link="center"/>
    <child link="rear_module"/>
    <origin xyz="-0.052 0 0" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-1.5708" upper="1.5708" effort="1" velocity="5.236"/>
    <dynamics damping="0.0" friction="0.0"/>
  </joint>
  <joint name="rear_mid" type="revolute">
    <parent link="rear_module"/>
    <child link="rear_module2"/>
    <origin xyz="-0.052 0 0" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-1.5708" upper="1.5708" effort="1" velocity="5.236"/>
    <dynamics damping="0.0" friction="0.0"/>
  </joint>
  <joint name="rear" type="revolute">
    <parent link="rear_module2"/>
    <child link="rear_tip"/>
    <origin xyz="-0.052 0 0" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-1.5708" upper="1.5708" effort="1" velocity="5.236"/>
    <dynamics damping="0.0" friction="0.0"/>
  </joint>
</robot>
