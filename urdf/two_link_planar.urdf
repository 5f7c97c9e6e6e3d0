<?xml version="1.0"?>
<!--
  The two-link planar arm of the paper's simulation (Table 1).
  Links move in the x-y plane (joint axes along z). Each link's centre of mass
  sits at mid-link; izz is the inertia about the centre of mass, out of the
  plane. ixx, iyy are those of a slender rod (they never act in planar motion
  but keep the inertia physically valid). Gravity is not part of the URDF: it is
  a model setting of ilc_pin.Arm (the paper's scenarios use -y).
-->
<robot name="two_link_planar">
  <material name="blue"><color rgba="0.20 0.40 0.80 1.0"/></material>
  <material name="orange"><color rgba="0.95 0.55 0.15 1.0"/></material>
  <material name="grey"><color rgba="0.50 0.50 0.50 1.0"/></material>

  <link name="base_link">
    <visual>
      <geometry><cylinder radius="0.05" length="0.04"/></geometry>
      <material name="grey"/>
    </visual>
  </link>

  <link name="link1">
    <inertial>
      <origin xyz="0.25 0 0" rpy="0 0 0"/>
      <mass value="8.20"/>
      <inertia ixx="1.0e-3" ixy="0" ixz="0" iyy="4.33e-2" iyz="0" izz="4.33e-2"/>
    </inertial>
    <visual>
      <origin xyz="0.25 0 0" rpy="0 0 0"/>
      <geometry><box size="0.50 0.04 0.04"/></geometry>
      <material name="blue"/>
    </visual>
  </link>

  <link name="link2">
    <inertial>
      <origin xyz="0.20 0 0" rpy="0 0 0"/>
      <mass value="8.50"/>
      <inertia ixx="1.0e-3" ixy="0" ixz="0" iyy="2.50e-2" iyz="0" izz="2.50e-2"/>
    </inertial>
    <visual>
      <origin xyz="0.20 0 0" rpy="0 0 0"/>
      <geometry><box size="0.40 0.035 0.035"/></geometry>
      <material name="orange"/>
    </visual>
  </link>

  <link name="ee"/>

  <joint name="joint1" type="revolute">
    <parent link="base_link"/>
    <child link="link1"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.14159" upper="3.14159" effort="150" velocity="10"/>
  </joint>

  <joint name="joint2" type="revolute">
    <parent link="link1"/>
    <child link="link2"/>
    <origin xyz="0.50 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.14159" upper="3.14159" effort="150" velocity="10"/>
  </joint>

  <joint name="ee_joint" type="fixed">
    <parent link="link2"/>
    <child link="ee"/>
    <origin xyz="0.40 0 0" rpy="0 0 0"/>
  </joint>
</robot>
