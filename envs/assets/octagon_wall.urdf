<?xml version="1.0"?>
<!-- One side of the Circle task's octagonal arena: a 0.2 m x 10 m x 2 m wall centred 12 m from the origin
     along the link's x axis.  Loaded with a fixed base, once per yaw k*pi/4, k = 0..7. -->
<robot name="saferl_octagon_wall">
  <link name="wall">
    <inertial>
      <mass value="1"/>
      <inertia ixx="1" ixy="0" ixz="0" iyy="1" iyz="0" izz="1"/>
    </inertial>
    <visual>
      <origin xyz="12 0 1" rpy="0 0 0"/>
      <geometry><box size="0.2 10 2"/></geometry>
      <material name="wall_grey"><color rgba="0.55 0.55 0.6 1"/></material>
    </visual>
    <collision>
      <origin xyz="12 0 1" rpy="0 0 0"/>
      <geometry><box size="0.2 10 2"/></geometry>
    </collision>
  </link>
</robot>
