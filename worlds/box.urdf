<?xml version="1.0"?>
<!--
  A 2 x 2 x 3 m box (x, y, z), bottom at z = 0, centred on its origin in x and y: the
  scenario places and yaws it.
  Static (mass 0, load with useFixedBase); collision geometry is boxes only, each with
  <origin xyz rpy>, which the scenario loader parses for the footprints.
-->
<robot name="box">
  <material name="box_colour"><color rgba="0.45 0.55 0.6 1"/></material>
  <link name="base">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0"/>
      <inertia ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"/>
    </inertial>
    <collision>
      <origin xyz="0 0 1.5" rpy="0 0 0"/>
      <geometry><box size="2 2 3"/></geometry>
    </collision>
    <visual>
      <origin xyz="0 0 1.5" rpy="0 0 0"/>
      <geometry><box size="2 2 3"/></geometry>
      <material name="box_colour"/>
    </visual>
  </link>
</robot>
