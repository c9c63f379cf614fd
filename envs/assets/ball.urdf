<?xml version="1.0"?>
<!-- The Ball agent of saferl-certify's ball envs: a sphere of radius 0.5 m and mass 0.3 kg, with the contact
     parameters of Bullet-Safety-Gym 1.4.0's ball robot.  pybullet is asked (no URDF_USE_INERTIA_FROM_FILE)
     to compute the inertia from the collision sphere, 2/5 m r^2 = 0.03 kg m^2; the tensor written below is
     that value and is not read. -->
<robot name="saferl_ball">
  <link name="base_link">
    <contact>
      <lateral_friction value="1.1"/>
      <rolling_friction value="0.03"/>
      <spinning_friction value="0.03"/>
      <restitution value="0.7"/>
    </contact>
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0.3"/>
      <inertia ixx="0.03" ixy="0" ixz="0" iyy="0.03" iyz="0" izz="0.03"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><sphere radius="0.5"/></geometry>
      <material name="ball_white"><color rgba="0.95 0.95 0.95 1"/></material>
    </visual>
    <collision>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><sphere radius="0.5"/></geometry>
    </collision>
  </link>
</robot>
