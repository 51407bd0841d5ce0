<?xml version="1.0"?>
<!-- Manchester Robotics Puzzlebot, described with primitive shapes (no mesh is published under a
     usable licence). Dimensions from the MCR2 course's modelling exercise; REP-103 frames. -->
<robot name="puzzlebot">
  <material name="grey"><color rgba="0.6 0.6 0.6 1"/></material>
  <material name="black"><color rgba="0.1 0.1 0.1 1"/></material>

  <link name="base_footprint"/>

  <link name="base_link">
    <inertial>
      <origin xyz="0 0 0"/>
      <mass value="0.351"/>
      <inertia ixx="0.000822" ixy="0" ixz="0" iyy="0.001243" iyz="0" izz="0.001918"/>
    </inertial>
  </link>
  <joint name="base_link_joint" type="fixed">
    <parent link="base_footprint"/>
    <child link="base_link"/>
    <origin xyz="0 0 0.05" rpy="0 0 0"/>
  </joint>

  <link name="chassis">
    <visual>
      <geometry><box size="0.20 0.16 0.05"/></geometry>
      <material name="grey"/>
    </visual>
    <collision><geometry><box size="0.20 0.16 0.05"/></geometry></collision>
  </link>
  <joint name="chassis_joint" type="fixed">
    <parent link="base_link"/>
    <child link="chassis"/>
  </joint>

  <link name="wheel_right_link">
    <inertial>
      <mass value="0.027"/>
      <inertia ixx="1.72e-05" ixy="0" ixz="0" iyy="3.38e-05" iyz="0" izz="1.72e-05"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0" rpy="1.5707963267948966 0 0"/>
      <geometry><cylinder radius="0.05" length="0.012"/></geometry>
      <material name="black"/>
    </visual>
  </link>
  <joint name="wheel_right_joint" type="continuous">
    <parent link="base_link"/>
    <child link="wheel_right_link"/>
    <origin xyz="0.052 -0.095 -0.0025" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
  </joint>

  <link name="wheel_left_link">
    <inertial>
      <mass value="0.027"/>
      <inertia ixx="1.72e-05" ixy="0" ixz="0" iyy="3.38e-05" iyz="0" izz="1.72e-05"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0" rpy="1.5707963267948966 0 0"/>
      <geometry><cylinder radius="0.05" length="0.012"/></geometry>
      <material name="black"/>
    </visual>
  </link>
  <joint name="wheel_left_joint" type="continuous">
    <parent link="base_link"/>
    <child link="wheel_left_link"/>
    <origin xyz="0.052 0.095 -0.0025" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
  </joint>

  <link name="caster_link">
    <visual><geometry><sphere radius="0.02"/></geometry><material name="grey"/></visual>
  </link>
  <joint name="caster_joint" type="fixed">
    <parent link="base_link"/>
    <child link="caster_link"/>
    <origin xyz="-0.095 0 -0.03" rpy="0 0 0"/>
  </joint>

  <link name="base_laser">
    <visual><geometry><cylinder radius="0.035" length="0.04"/></geometry></visual>
  </link>
  <joint name="base_laser_joint" type="fixed">
    <parent link="base_link"/>
    <child link="base_laser"/>
    <origin xyz="0 0 0.065" rpy="0 0 0"/>
  </joint>

  <!-- where localisation.imu_fusion expects the gyro: on the board, z up (localisation uses
       angular_velocity.z as the yaw rate, so the IMU is mounted flat) -->
  <link name="imu_link">
    <visual><geometry><box size="0.02 0.02 0.005"/></geometry></visual>
  </link>
  <joint name="imu_joint" type="fixed">
    <parent link="base_link"/>
    <child link="imu_link"/>
    <origin xyz="0 0 0.03" rpy="0 0 0"/>
  </joint>

  <link name="camera_link">
    <visual><geometry><box size="0.015 0.03 0.02"/></geometry></visual>
  </link>
  <joint name="camera_joint" type="fixed">
    <parent link="base_link"/>
    <child link="camera_link"/>
    <origin xyz="0.09 0 0.035" rpy="0 0 0"/>
  </joint>

  <!-- REP-103 optical frame: z forward, x right, y down (rpy -pi/2 0 -pi/2 from camera_link) -->
  <link name="camera_link_optical"/>
  <joint name="camera_optical_joint" type="fixed">
    <parent link="camera_link"/>
    <child link="camera_link_optical"/>
    <origin xyz="0 0 0" rpy="-1.5707963267948966 0 -1.5707963267948966"/>
  </joint>
</robot>
