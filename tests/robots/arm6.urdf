<?xml version="1.0"?>
<!-- A made-up 6-DOF spatial arm for the jaxlag.bodies tests (not a library model): non-trivial centres of
     mass, full inertia tensors (one written in turned inertial axes), joint origins with roll-pitch-yaw,
     canonical, negative and oblique joint axes, and a massive tool fixed to the last link. -->
<robot name="arm6">
  <link name="base_link">
    <inertial>
      <origin xyz="0.01 -0.02 0.1" rpy="0 0 0"/>
      <mass value="4.0"/>
      <inertia ixx="0.05" ixy="0.001" ixz="0.002" iyy="0.06" iyz="-0.001" izz="0.04"/>
    </inertial>
  </link>
  <link name="link1">
    <inertial>
      <origin xyz="0.012 0.031 -0.045" rpy="0 0 0"/>
      <mass value="3.1"/>
      <inertia ixx="0.021" ixy="0.0011" ixz="-0.0015" iyy="0.025" iyz="0.002" izz="0.018"/>
    </inertial>
  </link>
  <link name="link2">
    <inertial>
      <origin xyz="0.17 -0.012 0.021" rpy="0.3 -0.2 0.5"/>
      <mass value="2.4"/>
      <inertia ixx="0.006" ixy="-0.0004" ixz="0.0007" iyy="0.031" iyz="0.0003" izz="0.029"/>
    </inertial>
  </link>
  <link name="link3">
    <inertial>
      <origin xyz="0.024 0.13 -0.011" rpy="0 0 0"/>
      <mass value="1.7"/>
      <inertia ixx="0.017" ixy="0.0009" ixz="0.0002" iyy="0.004" iyz="-0.0006" izz="0.016"/>
    </inertial>
  </link>
  <link name="link4">
    <inertial>
      <origin xyz="-0.008 0.015 0.11" rpy="0 0 0"/>
      <mass value="1.1"/>
      <inertia ixx="0.0062" ixy="0.0003" ixz="-0.0004" iyy="0.0058" iyz="0.0005" izz="0.0021"/>
    </inertial>
  </link>
  <link name="link5">
    <inertial>
      <origin xyz="0.011 -0.007 0.032" rpy="0 0 0"/>
      <mass value="0.8"/>
      <inertia ixx="0.0012" ixy="-0.0001" ixz="0.0002" iyy="0.0015" iyz="0.00012" izz="0.0011"/>
    </inertial>
  </link>
  <link name="link6">
    <inertial>
      <origin xyz="0.003 0.004 0.021" rpy="0 0 0"/>
      <mass value="0.45"/>
      <inertia ixx="0.00041" ixy="0.00002" ixz="-0.00003" iyy="0.00037" iyz="0.00001" izz="0.00029"/>
    </inertial>
  </link>
  <link name="tool">
    <inertial>
      <origin xyz="0.01 -0.005 0.04" rpy="0 0 0"/>
      <mass value="0.3"/>
      <inertia ixx="0.00021" ixy="0.00001" ixz="0.00002" iyy="0.00025" iyz="-0.00001" izz="0.00012"/>
    </inertial>
  </link>
  <joint name="joint1" type="revolute">
    <origin xyz="0 0 0.3" rpy="0 0 0"/>
    <parent link="base_link"/>
    <child link="link1"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.1" upper="3.1" effort="100" velocity="3"/>
    <dynamics damping="0.31" friction="0.12"/>
  </joint>
  <joint name="joint2" type="revolute">
    <origin xyz="0.05 0 0.1" rpy="-1.5707963267948966 0 0"/>
    <parent link="link1"/>
    <child link="link2"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2" upper="2" effort="100" velocity="3"/>
    <dynamics damping="0.27" friction="0.09"/>
  </joint>
  <joint name="joint3" type="revolute">
    <origin xyz="0.35 0.02 0" rpy="0 0 0.3"/>
    <parent link="link2"/>
    <child link="link3"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.5" upper="2.5" effort="60" velocity="3"/>
    <dynamics damping="0.18" friction="0.07"/>
  </joint>
  <joint name="joint4" type="continuous">
    <origin xyz="0.06 0.3 0.01" rpy="1.5707963267948966 0 0"/>
    <parent link="link3"/>
    <child link="link4"/>
    <axis xyz="0 0.6 0.8"/>
    <dynamics damping="0.05" friction="0.03"/>
  </joint>
  <joint name="joint5" type="revolute">
    <origin xyz="0 0.01 0.25" rpy="-1.2 0.3 0.1"/>
    <parent link="link4"/>
    <child link="link5"/>
    <axis xyz="0 1 0"/>
    <limit lower="-2" upper="2" effort="20" velocity="4"/>
    <dynamics damping="0.04" friction="0.02"/>
  </joint>
  <joint name="joint6" type="revolute">
    <origin xyz="0.02 0 0.08" rpy="0 1.5707963267948966 0"/>
    <parent link="link5"/>
    <child link="link6"/>
    <axis xyz="-1 0 0"/>
    <limit lower="-3" upper="3" effort="10" velocity="5"/>
    <dynamics damping="0.02" friction="0.01"/>
  </joint>
  <joint name="tool_mount" type="fixed">
    <origin xyz="0 0 0.05" rpy="0.2 0 0"/>
    <parent link="link6"/>
    <child link="tool"/>
  </joint>
</robot>
