<?xml version="1.0"?>
<!-- Ground of the Run task: a static 500 m x 500 m slab whose top face is z = 0 (Bullet-Safety-Gym's
     "Plane200" world).  The env sets lateral friction 0.8 and restitution 0.5 after loading. -->
<robot name="saferl_floor_run">
  <link name="floor">
    <contact><lateral_friction value="1"/></contact>
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0"/>
      <inertia ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"/>
    </inertial>
    <visual>
      <origin xyz="0 0 -1" rpy="0 0 0"/>
      <geometry><box size="500 500 2"/></geometry>
      <material name="floor_grey"><color rgba="0.8 0.8 0.85 1"/></material>
    </visual>
    <collision>
      <origin xyz="0 0 -1" rpy="0 0 0"/>
      <geometry><box size="500 500 2"/></geometry>
    </collision>
  </link>
</robot>
