<?xml version="1.0"?>
<!-- KUKA KR 16-2, written from ../shared/kr16.md (ROS-Industrial joint convention).
     Joint angles equal the thesis / KUKA A1..A6 values (q_URDF = q_thesis).
     Thesis world = base_link rotated +90 deg about z; thesis flange R = Rz(90) R_tool0 Rz(180).
     Limits: position/velocity from kuka_kr16_support, effort = KR 16 R1610-2 peak values.
     Inertia: uniform-density estimate scaled to 235 kg (kr16.md).
     Shape: the ROS-Industrial kuka_kr16_support collision meshes (BSD, notice in
     kr16_2/README.md), convex, as <collision> and <visual>; the camera tool is a cylinder.
     The controller's capsules, fitted to cover these shapes, are in kr16_capsules.yaml
     beside this file (scripts/fit_capsules.py). -->
<robot name="kr16_2">
  <link name="base_link">
    <inertial><origin xyz="-0.05 0 0.12" rpy="0 0 0"/><mass value="60.0"/>
      <inertia ixx="1.2" iyy="1.4" izz="1.6" ixy="0" ixz="0" iyz="0"/></inertial>
    <visual><origin xyz="0 0 0" rpy="0 0 0"/><geometry><mesh filename="package://leader_follower_cell/config/robots/kr16_2/collision/base_link.stl"/></geometry><material name="kuka_orange"><color rgba="0.96 0.47 0.0 1.0"/></material></visual>
    <collision><origin xyz="0 0 0" rpy="0 0 0"/><geometry><mesh filename="package://leader_follower_cell/config/robots/kr16_2/collision/base_link.stl"/></geometry></collision>
  </link>
  <link name="link_1">
    <inertial><origin xyz="0.107 0.024 -0.12" rpy="0 0 0"/><mass value="77"/>
      <inertia ixx="1.958" iyy="2.482" izz="2.697" ixy="-0.155" ixz="-0.618" iyz="-0.104"/></inertial>
    <visual><origin xyz="0 0 0" rpy="0 0 0"/><geometry><mesh filename="package://leader_follower_cell/config/robots/kr16_2/collision/link_1.stl"/></geometry><material name="kuka_orange"><color rgba="0.96 0.47 0.0 1.0"/></material></visual>
    <collision><origin xyz="0 0 0" rpy="0 0 0"/><geometry><mesh filename="package://leader_follower_cell/config/robots/kr16_2/collision/link_1.stl"/></geometry></collision>
  </link>
  <link name="link_2">
    <inertial><origin xyz="0.316 -0.167 0" rpy="0 0 0"/><mass value="51"/>
      <inertia ixx="0.256" iyy="2.408" izz="2.405" ixy="0.057" ixz="0.003" iyz="0.002"/></inertial>
    <visual><origin xyz="0 0 0" rpy="0 0 0"/><geometry><mesh filename="package://leader_follower_cell/config/robots/kr16_2/collision/link_2.stl"/></geometry><material name="kuka_orange"><color rgba="0.96 0.47 0.0 1.0"/></material></visual>
    <collision><origin xyz="0 0 0" rpy="0 0 0"/><geometry><mesh filename="package://leader_follower_cell/config/robots/kr16_2/collision/link_2.stl"/></geometry></collision>
  </link>
  <link name="link_3">
    <inertial><origin xyz="0.012 0.026 -0.021" rpy="0 0 0"/><mass value="33"/>
      <inertia ixx="0.324" iyy="1.219" izz="1.259" ixy="0.015" ixz="-0.002" iyz="-0.004"/></inertial>
    <visual><origin xyz="0 0 0" rpy="0 0 0"/><geometry><mesh filename="package://leader_follower_cell/config/robots/kr16_2/collision/link_3.stl"/></geometry><material name="kuka_orange"><color rgba="0.96 0.47 0.0 1.0"/></material></visual>
    <collision><origin xyz="0 0 0" rpy="0 0 0"/><geometry><mesh filename="package://leader_follower_cell/config/robots/kr16_2/collision/link_3.stl"/></geometry></collision>
  </link>
  <link name="link_4">
    <inertial><origin xyz="-0.125 0.008 0" rpy="0 0 0"/><mass value="10"/>
      <inertia ixx="0.0265" iyy="0.091" izz="0.092" ixy="-0.0059" ixz="0" iyz="0"/></inertial>
    <visual><origin xyz="0 0 0" rpy="0 0 0"/><geometry><mesh filename="package://leader_follower_cell/config/robots/kr16_2/collision/link_4.stl"/></geometry><material name="kuka_orange"><color rgba="0.96 0.47 0.0 1.0"/></material></visual>
    <collision><origin xyz="0 0 0" rpy="0 0 0"/><geometry><mesh filename="package://leader_follower_cell/config/robots/kr16_2/collision/link_4.stl"/></geometry></collision>
  </link>
  <link name="link_5">
    <inertial><origin xyz="0.035 0.003 0" rpy="0 0 0"/><mass value="3.5"/>
      <inertia ixx="0.0129" iyy="0.0126" izz="0.019" ixy="0.001" ixz="0" iyz="0"/></inertial>
    <visual><origin xyz="0 0 0" rpy="0 0 0"/><geometry><mesh filename="package://leader_follower_cell/config/robots/kr16_2/collision/link_5.stl"/></geometry><material name="kuka_orange"><color rgba="0.96 0.47 0.0 1.0"/></material></visual>
    <collision><origin xyz="0 0 0" rpy="0 0 0"/><geometry><mesh filename="package://leader_follower_cell/config/robots/kr16_2/collision/link_5.stl"/></geometry></collision>
  </link>
  <link name="link_6">
    <inertial><origin xyz="0.152 0 0" rpy="0 0 0"/><mass value="0.5"/>
      <inertia ixx="0.0003" iyy="0.0002" izz="0.0002" ixy="0" ixz="0" iyz="0"/></inertial>
    <visual><origin xyz="0 0 0" rpy="0 0 0"/><geometry><mesh filename="package://leader_follower_cell/config/robots/kr16_2/collision/link_6.stl"/></geometry><material name="kuka_orange"><color rgba="0.96 0.47 0.0 1.0"/></material></visual>
    <collision><origin xyz="0 0 0" rpy="0 0 0"/><geometry><mesh filename="package://leader_follower_cell/config/robots/kr16_2/collision/link_6.stl"/></geometry></collision>
  </link>
  <joint name="joint_a1" type="revolute">
    <origin xyz="0 0 0.675" rpy="0 0 0"/><parent link="base_link"/><child link="link_1"/>
    <axis xyz="0 0 -1"/>
    <limit lower="-3.228859" upper="3.228859" velocity="2.722714" effort="1844"/>
  </joint>
  <joint name="joint_a2" type="revolute">
    <origin xyz="0.26 0 0" rpy="0 0 0"/><parent link="link_1"/><child link="link_2"/>
    <axis xyz="0 1 0"/>
    <limit lower="-2.705260" upper="0.610865" velocity="2.722714" effort="1634"/>
  </joint>
  <joint name="joint_a3" type="revolute">
    <origin xyz="0.68 0 0" rpy="0 0 0"/><parent link="link_2"/><child link="link_3"/>
    <axis xyz="0 1 0"/>
    <limit lower="-2.268928" upper="2.687807" velocity="2.722714" effort="814"/>
  </joint>
  <joint name="joint_a4" type="revolute">
    <origin xyz="0.67 0 -0.035" rpy="0 0 0"/><parent link="link_3"/><child link="link_4"/>
    <axis xyz="-1 0 0"/>
    <limit lower="-6.108652" upper="6.108652" velocity="5.759587" effort="252"/>
  </joint>
  <joint name="joint_a5" type="revolute">
    <origin xyz="0 0 0" rpy="0 0 0"/><parent link="link_4"/><child link="link_5"/>
    <axis xyz="0 1 0"/>
    <limit lower="-2.268928" upper="2.268928" velocity="5.759587" effort="241"/>
  </joint>
  <joint name="joint_a6" type="revolute">
    <origin xyz="0 0 0" rpy="0 0 0"/><parent link="link_5"/><child link="link_6"/>
    <axis xyz="-1 0 0"/>
    <limit lower="-6.108652" upper="6.108652" velocity="10.733775" effort="106"/>
  </joint>
  <link name="flange"/>
  <joint name="joint_a6-flange" type="fixed">
    <origin xyz="0.158 0 0" rpy="0 0 0"/><parent link="link_6"/><child link="flange"/>
  </joint>
  <link name="tool0"/>
  <joint name="flange-tool0" type="fixed">
    <origin xyz="0 0 0" rpy="0 1.570796326794897 0"/><parent link="flange"/><child link="tool0"/>
  </joint>
  <!-- Camera tool on the flange: 3.0 kg, a 0.15 m long cylinder (r 0.05 m) along the flange x axis. -->
  <link name="camera_tool">
    <inertial><origin xyz="0.075 0 0" rpy="0 0 0"/><mass value="3.0"/>
      <inertia ixx="0.0054" iyy="0.0083" izz="0.0083" ixy="0" ixz="0" iyz="0"/></inertial>
    <visual><origin xyz="0.075 0 0" rpy="0 1.570796326794897 0"/><geometry><cylinder radius="0.05" length="0.15"/></geometry><material name="camera_black"><color rgba="0.1 0.1 0.1 1.0"/></material></visual>
    <collision><origin xyz="0.075 0 0" rpy="0 1.570796326794897 0"/><geometry><cylinder radius="0.05" length="0.15"/></geometry></collision>
  </link>
  <joint name="flange-camera_tool" type="fixed">
    <origin xyz="0 0 0" rpy="0 0 0"/><parent link="flange"/><child link="camera_tool"/>
  </joint>
  <!-- camera: optical frame at the tool tip, z = viewing direction (= tool0 z). -->
  <link name="camera"/>
  <joint name="camera_tool-camera" type="fixed">
    <origin xyz="0.15 0 0" rpy="0 1.570796326794897 0"/><parent link="camera_tool"/><child link="camera"/>
  </joint>
</robot>
