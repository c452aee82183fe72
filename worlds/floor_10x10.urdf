<?xml version="1.0"?>
<!--
  Floor of the 10 x 10 m map: a 0.1 m slab whose top is z = 0, spanning x, y in [0, 10] m
  when placed at the world origin (its box sits at (5, 5, -0.05) inside this file).
  Static (mass 0, load with useFixedBase); collision geometry is boxes only, each with
  <origin xyz rpy>, which the scenario loader parses for the footprints.
-->
<robot name="floor_10x10">
  <material name="floor_10x10_colour"><color rgba="0.75 0.75 0.7 1"/></material>
  <link name="base">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0"/>
      <inertia ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"/>
    </inertial>
    <collision>
      <origin xyz="5 5 -0.05" rpy="0 0 0"/>
      <geometry><box size="10 10 0.1"/></geometry>
    </collision>
    <visual>
      <origin xyz="5 5 -0.05" rpy="0 0 0"/>
      <geometry><box size="10 10 0.1"/></geometry>
      <material name="floor_10x10_colour"/>
    </visual>
  </link>
</robot>
