<?xml version="1.0"?>
<!--
  The two-link planar arm of the paper's experiment (§VI.A): l1 = l2 = 0.35 m,
  m1 = 0.32 kg, m2 = 0.44 kg; the paper gives no inertias, so each link is a
  uniform rod, izz = m l² / 12 about its centre of mass. Effort limits suit
  small DC motors.
  Links move in the x-y plane (joint axes along z).
-->
<robot name="two_link_experiment">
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
      <origin xyz="0.175 0 0" rpy="0 0 0"/>
      <mass value="0.32"/>
      <inertia ixx="1.0e-5" ixy="0" ixz="0" iyy="3.267e-3" iyz="0" izz="3.267e-3"/>
    </inertial>
    <visual>
      <origin xyz="0.175 0 0" rpy="0 0 0"/>
      <geometry><box size="0.35 0.03 0.03"/></geometry>
      <material name="blue"/>
    </visual>
  </link>

  <link name="link2">
    <inertial>
      <origin xyz="0.175 0 0" rpy="0 0 0"/>
      <mass value="0.44"/>
      <inertia ixx="1.0e-5" ixy="0" ixz="0" iyy="4.492e-3" iyz="0" izz="4.492e-3"/>
    </inertial>
    <visual>
      <origin xyz="0.175 0 0" rpy="0 0 0"/>
      <geometry><box size="0.35 0.025 0.025"/></geometry>
      <material name="orange"/>
    </visual>
  </link>

  <link name="ee"/>

  <joint name="joint1" type="revolute">
    <parent link="base_link"/>
    <child link="link1"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.14159" upper="3.14159" effort="5" velocity="10"/>
  </joint>

  <joint name="joint2" type="revolute">
    <parent link="link1"/>
    <child link="link2"/>
    <origin xyz="0.35 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.14159" upper="3.14159" effort="5" velocity="10"/>
  </joint>

  <joint name="ee_joint" type="fixed">
    <parent link="link2"/>
    <child link="ee"/>
    <origin xyz="0.35 0 0" rpy="0 0 0"/>
  </joint>
</robot>
