<?xml version="1.0"?>
<!-- Ground of the Circle task: a static 30 m x 30 m slab whose top face is z = 0 (Bullet-Safety-Gym's
     "Octagon" world, built on its 15 m plane).  The env sets lateral friction 0.8 and restitution 0.5. -->
<robot name="saferl_floor_circle">
  <link name="floor">
    <contact><lateral_friction value="1"/></contact>
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0"/>
      <inertia ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"/>
    </inertial>
    <visual>
      <origin xyz="0 0 -5" rpy="0 0 0"/>
      <geometry><box size="30 30 10"/></geometry>
      <material name="floor_grey"><color rgba="0.8 0.8 0.85 1"/></material>
    </visual>
    <collision>
      <origin xyz="0 0 -5" rpy="0 0 0"/>
      <geometry><box size="30 30 10"/></geometry>
    </collision>
  </link>
</robot>
