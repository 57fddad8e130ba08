<?xml version="1.0"?>
<!-- A made-up planar 3-link chain for the jaxlag.bodies tests: every joint turns about z, origins and
     inertial axes turned about z only; read with from_urdf(..., planar=True) (gravity in the x-y plane). -->
<robot name="planar3">
  <link name="world"/>
  <link name="a">
    <inertial>
      <origin xyz="0.21 0.03 0.01" rpy="0 0 0.4"/>
      <mass value="1.3"/>
      <inertia ixx="0.004" ixy="0.0002" ixz="0.0001" iyy="0.021" iyz="-0.0002" izz="0.023"/>
    </inertial>
  </link>
  <link name="b">
    <inertial>
      <origin xyz="0.16 -0.02 0" rpy="0 0 0"/>
      <mass value="0.9"/>
      <inertia ixx="0.002" ixy="0" ixz="0" iyy="0.011" iyz="0" izz="0.012"/>
    </inertial>
  </link>
  <link name="c">
    <inertial>
      <origin xyz="0.12 0.015 -0.02" rpy="0 0 -0.2"/>
      <mass value="0.6"/>
      <inertia ixx="0.001" ixy="0.0001" ixz="0" iyy="0.006" iyz="0" izz="0.0065"/>
    </inertial>
  </link>
  <joint name="shoulder" type="continuous">
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <parent link="world"/>
    <child link="a"/>
    <axis xyz="0 0 1"/>
  </joint>
  <joint name="elbow" type="revolute">
    <origin xyz="0.4 0.01 0.02" rpy="0 0 0.25"/>
    <parent link="a"/>
    <child link="b"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3" upper="3" effort="10" velocity="10"/>
    <dynamics damping="0.07"/>
  </joint>
  <joint name="wrist" type="revolute">
    <origin xyz="0.3 -0.02 0" rpy="0 0 -0.1"/>
    <parent link="b"/>
    <child link="c"/>
    <axis xyz="0 0 -1"/>
    <limit lower="-3" upper="3" effort="10" velocity="10"/>
    <dynamics damping="0.04"/>
  </joint>
</robot>
