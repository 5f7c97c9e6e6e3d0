<?xml version="1.0"?>
<!--
  Test arm: a revolute joint, a prismatic joint whose frame is rotated by an
  rpy offset, a revolute joint about an unaligned axis, a fixed joint carrying
  a massive link (Pinocchio merges it into its parent body), and a final
  revolute joint with an rpy offset. Inertias have off-diagonal terms and
  off-axis centres of mass so that no regressor column is trivially zero.
-->
<robot name="prismatic_rpy">
  <link name="base"/>
  <link name="l1">
    <inertial>
      <origin xyz="0.02 0.01 0.10" rpy="0.1 0.2 0.3"/>
      <mass value="2.0"/>
      <inertia ixx="0.020" ixy="0.001" ixz="0.002" iyy="0.025" iyz="0.0015" izz="0.015"/>
    </inertial>
  </link>
  <link name="l2">
    <inertial>
      <origin xyz="0.15 -0.02 0.03" rpy="-0.2 0.1 0.0"/>
      <mass value="1.5"/>
      <inertia ixx="0.010" ixy="-0.001" ixz="0.0005" iyy="0.012" iyz="0.001" izz="0.008"/>
    </inertial>
  </link>
  <link name="l3">
    <inertial>
      <origin xyz="0.05 0.08 -0.02" rpy="0.3 -0.1 0.2"/>
      <mass value="1.2"/>
      <inertia ixx="0.006" ixy="0.0004" ixz="-0.0003" iyy="0.007" iyz="0.0002" izz="0.005"/>
    </inertial>
  </link>
  <link name="l3_payload">
    <inertial>
      <origin xyz="0.0 0.0 0.02" rpy="0 0 0"/>
      <mass value="0.4"/>
      <inertia ixx="0.0008" ixy="0" ixz="0" iyy="0.0009" iyz="0" izz="0.0007"/>
    </inertial>
  </link>
  <link name="l4">
    <inertial>
      <origin xyz="0.04 0.0 0.06" rpy="0 0.4 0"/>
      <mass value="0.8"/>
      <inertia ixx="0.003" ixy="0.0001" ixz="0.0002" iyy="0.0035" iyz="-0.0001" izz="0.0025"/>
    </inertial>
  </link>
  <link name="tool"/>

  <joint name="j1_revolute" type="revolute">
    <parent link="base"/>
    <child link="l1"/>
    <origin xyz="0 0 0.10" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.0" upper="3.0" effort="80" velocity="5"/>
  </joint>
  <joint name="j2_prismatic" type="prismatic">
    <parent link="l1"/>
    <child link="l2"/>
    <origin xyz="0.05 0.02 0.20" rpy="0.3 -0.4 0.5"/>
    <axis xyz="1 0 0"/>
    <limit lower="-0.3" upper="0.3" effort="200" velocity="1"/>
  </joint>
  <joint name="j3_unaligned" type="revolute">
    <parent link="l2"/>
    <child link="l3"/>
    <origin xyz="0.30 0.0 0.0" rpy="-0.2 0.3 0.1"/>
    <axis xyz="0.267 0.535 0.802"/>
    <limit lower="-2.5" upper="2.5" effort="40" velocity="5"/>
  </joint>
  <joint name="j3_payload_fixed" type="fixed">
    <parent link="l3"/>
    <child link="l3_payload"/>
    <origin xyz="0.1 0.05 0.0" rpy="0.5 0 0.2"/>
  </joint>
  <joint name="j4_rpy" type="revolute">
    <parent link="l3"/>
    <child link="l4"/>
    <origin xyz="0.0 0.15 0.05" rpy="1.2 0.0 -0.7"/>
    <axis xyz="0 1 0"/>
    <limit lower="-2.5" upper="2.5" effort="20" velocity="5"/>
  </joint>
  <joint name="tool_joint" type="fixed">
    <parent link="l4"/>
    <child link="tool"/>
    <origin xyz="0.12 0 0.03" rpy="0 0.5 0"/>
  </joint>
</robot>
