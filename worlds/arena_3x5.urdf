<?xml version="1.0"?>
<!--
  Floor of the 3 x 5 m arena: a 0.1 m slab whose top is z = 0, spanning x in [0, 3] m and y
  in [0, 5] m when placed at the world origin (box at (1.5, 2.5, -0.05) inside this file).
  Static (mass 0, load with useFixedBase); collision geometry is boxes only, each with
  <origin xyz rpy>, which the scenario loader parses for the footprints.
-->
<robot name="arena_3x5">
  <material name="arena_3x5_colour"><color rgba="0.75 0.75 0.7 1"/></material>
  <link name="base">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0"/>
      <inertia ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"/>
    </inertial>
    <collision>
      <origin xyz="1.5 2.5 -0.05" rpy="0 0 0"/>
      <geometry><box size="3 5 0.1"/></geometry>
    </collision>
    <visual>
      <origin xyz="1.5 2.5 -0.05" rpy="0 0 0"/>
      <geometry><box size="3 5 0.1"/></geometry>
      <material name="arena_3x5_colour"/>
    </visual>
  </link>
</robot>
