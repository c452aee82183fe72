<?xml version="1.0"?>
<!--
  The simulated quadrotor: one rigid base link, X frame (arms at +-45 deg from body x).
  The numbers must equal sandbox.params.DroneParams (tests/test_plant.py parses this file):
    mass 1.282 kg, inertia diag(0.0139, 0.0139, 0.0256) kg m^2 about the COM (link origin),
    collision cylinder radius 0.375 m = arm 0.275 m + propeller radius 0.10 m, height 0.08 m.
  Body frame: x forward, y left, z up. Load with URDF_USE_INERTIA_FROM_FILE, or Bullet
  recomputes the inertia from the collision cylinder.
  Visual only: hub, two arms, four rotor discs at (+-a, +-a, 0.03), a = 0.275 / sqrt(2);
  the front arms' discs are red.
-->
<robot name="quadrotor">
  <material name="grey"><color rgba="0.3 0.3 0.3 1"/></material>
  <material name="red"><color rgba="0.85 0.15 0.15 0.8"/></material>
  <material name="blue"><color rgba="0.15 0.35 0.85 0.8"/></material>
  <link name="base">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="1.282"/>
      <inertia ixx="0.0139" ixy="0" ixz="0" iyy="0.0139" iyz="0" izz="0.0256"/>
    </inertial>
    <collision>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><cylinder radius="0.375" length="0.08"/></geometry>
    </collision>
    <visual>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><box size="0.12 0.12 0.05"/></geometry>
      <material name="grey"/>
    </visual>
    <visual>
      <origin xyz="0 0 0.01" rpy="0 0 0.785398163397"/>
      <geometry><box size="0.55 0.03 0.02"/></geometry>
      <material name="grey"/>
    </visual>
    <visual>
      <origin xyz="0 0 0.01" rpy="0 0 -0.785398163397"/>
      <geometry><box size="0.55 0.03 0.02"/></geometry>
      <material name="grey"/>
    </visual>
    <visual>
      <origin xyz="0.194454 0.194454 0.03" rpy="0 0 0"/>
      <geometry><cylinder radius="0.10" length="0.01"/></geometry>
      <material name="red"/>
    </visual>
    <visual>
      <origin xyz="-0.194454 0.194454 0.03" rpy="0 0 0"/>
      <geometry><cylinder radius="0.10" length="0.01"/></geometry>
      <material name="blue"/>
    </visual>
    <visual>
      <origin xyz="-0.194454 -0.194454 0.03" rpy="0 0 0"/>
      <geometry><cylinder radius="0.10" length="0.01"/></geometry>
      <material name="blue"/>
    </visual>
    <visual>
      <origin xyz="0.194454 -0.194454 0.03" rpy="0 0 0"/>
      <geometry><cylinder radius="0.10" length="0.01"/></geometry>
      <material name="red"/>
    </visual>
  </link>
</robot>
