<?xml version="1.0"?>
<!--
  A Kinova Gen3-like 7-DoF arm with a 2F-85-style parallel gripper, written by hand for the tests
  and benches (not a shipped arm). Kinematics from Kinova's published classic DH table for the
  Gen3 7-DoF (Gen3 user guide): base to frame 0 Rx(pi), then per joint
  (theta offset, d, a, alpha) = (0, -0.2848, 0, pi/2), (pi, -0.0118, 0, pi/2), (pi, -0.4208, 0, pi/2),
  (pi, -0.0128, 0, pi/2), (pi, -0.3143, 0, pi/2), (pi, 0, 0, pi/2), (pi, -0.1674, 0, pi) [m, rad];
  d1 is split into 0.1564 m (base) + 0.1284 m (shoulder). Each joint's origin is the previous
  row's Rz(offset) Tz(d) Tx(a) Rx(alpha), so q = 0 is Kinova's zero (the arm straight up, 1.187 m).
  Limits as ros_kortex's gen3 description gives them: joints 2, 4, 6 +-2.41, +-2.66, +-2.23 rad;
  the continuous joints 1, 3, 5, 7 are given +-2 pi; 1.3963 rad/s and 39 Nm (joints 1-4),
  1.2218 rad/s and 9 Nm (5-7). Masses are the published link masses; inertias and collision
  shapes are cylinders along each link. The gripper is the UR5e description's 2F-85-style pair
  of prismatic fingers on end_effector_link (the tool flange, +z out of it); `tcp` is 0.15 m out.
  Frame-only links carry 1 g (PyBullet gives a link without <inertial> 1 kg).
-->
<robot name="gen3_2f85">
  <material name="kinova_grey"><color rgba="0.75 0.76 0.78 1"/></material>
  <material name="dark"><color rgba="0.15 0.15 0.15 1"/></material>
  <material name="pad"><color rgba="0.05 0.05 0.05 1"/></material>

  <link name="base_link">
    <inertial><mass value="1.697"/><origin xyz="0 0 0.0782"/><inertia ixx="0.00452" ixy="0" ixz="0" iyy="0.00452" iyz="0" izz="0.002121"/></inertial>
    <visual><origin xyz="0 0 0.0782"/><geometry><cylinder radius="0.05" length="0.1564"/></geometry><material name="kinova_grey"/></visual>
    <collision><origin xyz="0 0 0.0782"/><geometry><cylinder radius="0.05" length="0.0564"/></geometry></collision>
  </link>
  <joint name="joint_1" type="revolute">
    <parent link="base_link"/><child link="shoulder_link"/>
    <origin xyz="0 0 0.1564" rpy="3.141592653589793 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-6.28319" upper="6.28319" effort="39" velocity="1.3963"/>
  </joint>
  <link name="shoulder_link">
    <inertial><mass value="1.377"/><origin xyz="0 0 -0.0642" rpy="3.14159 -0 1.5708"/><inertia ixx="0.002589" ixy="0" ixz="0" iyy="0.002589" iyz="0" izz="0.001394"/></inertial>
    <visual><origin xyz="0 0 -0.0642" rpy="3.14159 -0 1.5708"/><geometry><cylinder radius="0.045" length="0.1284"/></geometry><material name="kinova_grey"/></visual>
    <collision><origin xyz="0 0 -0.0642" rpy="3.14159 -0 1.5708"/><geometry><cylinder radius="0.045" length="0.0384"/></geometry></collision>
  </link>
  <joint name="joint_2" type="revolute">
    <parent link="shoulder_link"/><child link="half_arm_1_link"/>
    <origin xyz="0 0 -0.1284" rpy="1.5707963267948966 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-2.41" upper="2.41" effort="39" velocity="1.3963"/>
  </joint>
  <link name="half_arm_1_link">
    <inertial><mass value="1.164"/><origin xyz="0 0 -0.0059" rpy="3.14159 -0 1.5708"/><inertia ixx="0.0008318" ixy="0" ixz="0" iyy="0.0008318" iyz="0" izz="0.001179"/></inertial>
    <visual><origin xyz="0 0 -0.0059" rpy="3.14159 -0 1.5708"/><geometry><cylinder radius="0.045" length="0.05"/></geometry><material name="kinova_grey"/></visual>
    <collision><origin xyz="0 0 -0.0059" rpy="3.14159 -0 1.5708"/><geometry><cylinder radius="0.045" length="0.02"/></geometry></collision>
  </link>
  <joint name="joint_3" type="revolute">
    <parent link="half_arm_1_link"/><child link="half_arm_2_link"/>
    <origin xyz="0 0 -0.0118" rpy="1.5707963267948966 0 3.141592653589793"/><axis xyz="0 0 1"/>
    <limit lower="-6.28319" upper="6.28319" effort="39" velocity="1.3963"/>
  </joint>
  <link name="half_arm_2_link">
    <inertial><mass value="1.164"/><origin xyz="0 0 -0.2104" rpy="3.14159 -0 1.5708"/><inertia ixx="0.01777" ixy="0" ixz="0" iyy="0.01777" iyz="0" izz="0.001179"/></inertial>
    <visual><origin xyz="0 0 -0.2104" rpy="3.14159 -0 1.5708"/><geometry><cylinder radius="0.045" length="0.4208"/></geometry><material name="kinova_grey"/></visual>
    <collision><origin xyz="0 0 -0.2104" rpy="3.14159 -0 1.5708"/><geometry><cylinder radius="0.045" length="0.3308"/></geometry></collision>
  </link>
  <joint name="joint_4" type="revolute">
    <parent link="half_arm_2_link"/><child link="forearm_link"/>
    <origin xyz="0 0 -0.4208" rpy="1.5707963267948966 0 3.141592653589793"/><axis xyz="0 0 1"/>
    <limit lower="-2.66" upper="2.66" effort="39" velocity="1.3963"/>
  </joint>
  <link name="forearm_link">
    <inertial><mass value="0.93"/><origin xyz="0 0 -0.0064" rpy="3.14159 -0 1.5708"/><inertia ixx="0.0005658" ixy="0" ixz="0" iyy="0.0005658" iyz="0" izz="0.000744"/></inertial>
    <visual><origin xyz="0 0 -0.0064" rpy="3.14159 -0 1.5708"/><geometry><cylinder radius="0.04" length="0.05"/></geometry><material name="kinova_grey"/></visual>
    <collision><origin xyz="0 0 -0.0064" rpy="3.14159 -0 1.5708"/><geometry><cylinder radius="0.04" length="0.02"/></geometry></collision>
  </link>
  <joint name="joint_5" type="revolute">
    <parent link="forearm_link"/><child link="spherical_wrist_1_link"/>
    <origin xyz="0 0 -0.0128" rpy="1.5707963267948966 0 3.141592653589793"/><axis xyz="0 0 1"/>
    <limit lower="-6.28319" upper="6.28319" effort="9" velocity="1.2218"/>
  </joint>
  <link name="spherical_wrist_1_link">
    <inertial><mass value="0.678"/><origin xyz="0 0 -0.1572" rpy="3.14159 -0 1.5708"/><inertia ixx="0.005853" ixy="0" ixz="0" iyy="0.005853" iyz="0" izz="0.0005424"/></inertial>
    <visual><origin xyz="0 0 -0.1572" rpy="3.14159 -0 1.5708"/><geometry><cylinder radius="0.04" length="0.3143"/></geometry><material name="kinova_grey"/></visual>
    <collision><origin xyz="0 0 -0.1572" rpy="3.14159 -0 1.5708"/><geometry><cylinder radius="0.04" length="0.2343"/></geometry></collision>
  </link>
  <joint name="joint_6" type="revolute">
    <parent link="spherical_wrist_1_link"/><child link="spherical_wrist_2_link"/>
    <origin xyz="0 0 -0.3143" rpy="1.5707963267948966 0 3.141592653589793"/><axis xyz="0 0 1"/>
    <limit lower="-2.23" upper="2.23" effort="9" velocity="1.2218"/>
  </joint>
  <link name="spherical_wrist_2_link">
    <inertial><mass value="0.678"/><origin xyz="0 0 0" rpy="0 -0 0"/><inertia ixx="0.0004125" ixy="0" ixz="0" iyy="0.0004125" iyz="0" izz="0.0005424"/></inertial>
    <visual><origin xyz="0 0 0" rpy="0 -0 0"/><geometry><cylinder radius="0.04" length="0.05"/></geometry><material name="kinova_grey"/></visual>
    <collision><origin xyz="0 0 0" rpy="0 -0 0"/><geometry><cylinder radius="0.04" length="0.02"/></geometry></collision>
  </link>
  <joint name="joint_7" type="revolute">
    <parent link="spherical_wrist_2_link"/><child link="bracelet_link"/>
    <origin xyz="0 0 0" rpy="1.5707963267948966 0 3.141592653589793"/><axis xyz="0 0 1"/>
    <limit lower="-6.28319" upper="6.28319" effort="9" velocity="1.2218"/>
  </joint>
  <link name="bracelet_link">
    <inertial><mass value="0.5"/><origin xyz="0 0 -0.0837" rpy="3.14159 -0 1.5708"/><inertia ixx="0.001368" ixy="0" ixz="0" iyy="0.001368" iyz="0" izz="0.0004"/></inertial>
    <visual><origin xyz="0 0 -0.0837" rpy="3.14159 -0 1.5708"/><geometry><cylinder radius="0.04" length="0.1674"/></geometry><material name="kinova_grey"/></visual>
    <collision><origin xyz="0 0 -0.0837" rpy="3.14159 -0 1.5708"/><geometry><cylinder radius="0.04" length="0.0874"/></geometry></collision>
  </link>

  <joint name="bracelet-end_effector" type="fixed">
    <parent link="bracelet_link"/><child link="end_effector_link"/>
    <origin xyz="0 0 -0.1674" rpy="3.141592653589793 0 3.141592653589793"/>
  </joint>
  <link name="end_effector_link">
    <inertial><mass value="0.001"/><origin xyz="0 0 0"/><inertia ixx="1e-6" ixy="0" ixz="0" iyy="1e-6" iyz="0" izz="1e-6"/></inertial>
  </link>

  <!-- 2F-85-style gripper (as in runtime/robots/descriptions/ur5e/ur5e_2f85.urdf): coupling 0.011 m out, housing 85 x 75 mm, 90 mm tall. -->
  <joint name="end_effector-gripper_base" type="fixed">
    <parent link="end_effector_link"/><child link="gripper_base_link"/>
    <origin xyz="0 0 0.011" rpy="0 0 0"/>
  </joint>
  <link name="gripper_base_link">
    <inertial><mass value="0.825"/><origin xyz="0 0 0.045"/><inertia ixx="0.000944" ixy="0" ixz="0" iyy="0.001054" iyz="0" izz="0.000883"/></inertial>
    <visual><origin xyz="0 0 0.045"/><geometry><box size="0.085 0.075 0.09"/></geometry><material name="dark"/></visual>
    <collision><origin xyz="0 0 0.045"/><geometry><box size="0.085 0.075 0.09"/></geometry></collision>
  </link>
  <joint name="left_finger_joint" type="prismatic">
    <parent link="gripper_base_link"/><child link="left_finger_link"/>
    <origin xyz="0.0005 0 0.09" rpy="0 0 0"/><axis xyz="1 0 0"/>
    <limit lower="0.0" upper="0.0425" effort="120" velocity="0.15"/>
  </joint>
  <link name="left_finger_link">
    <contact><lateral_friction value="1.5"/><spinning_friction value="0.005"/><rolling_friction value="0.0"/></contact>
    <inertial><mass value="0.05"/><origin xyz="0.004 0 0.03"/><inertia ixx="2.2e-5" ixy="0" ixz="0" iyy="2.2e-5" iyz="0" izz="2.3e-6"/></inertial>
    <visual><origin xyz="0.004 0 0.0151"/><geometry><box size="0.008 0.022 0.03025"/></geometry><material name="kinova_grey"/></visual>
    <collision><origin xyz="0.004 0 0.0151"/><geometry><box size="0.008 0.022 0.03025"/></geometry></collision>
    <visual><origin xyz="0.004 0 0.049"/><geometry><box size="0.008 0.022 0.0375"/></geometry><material name="pad"/></visual>
    <collision><origin xyz="0.004 0 0.049"/><geometry><box size="0.008 0.022 0.0375"/></geometry></collision>
  </link>
  <joint name="right_finger_joint" type="prismatic">
    <parent link="gripper_base_link"/><child link="right_finger_link"/>
    <origin xyz="-0.0005 0 0.09" rpy="0 0 0"/><axis xyz="-1 0 0"/>
    <limit lower="0.0" upper="0.0425" effort="120" velocity="0.15"/>
  </joint>
  <link name="right_finger_link">
    <contact><lateral_friction value="1.5"/><spinning_friction value="0.005"/><rolling_friction value="0.0"/></contact>
    <inertial><mass value="0.05"/><origin xyz="-0.004 0 0.03"/><inertia ixx="2.2e-5" ixy="0" ixz="0" iyy="2.2e-5" iyz="0" izz="2.3e-6"/></inertial>
    <visual><origin xyz="-0.004 0 0.0151"/><geometry><box size="0.008 0.022 0.03025"/></geometry><material name="kinova_grey"/></visual>
    <collision><origin xyz="-0.004 0 0.0151"/><geometry><box size="0.008 0.022 0.03025"/></geometry></collision>
    <visual><origin xyz="-0.004 0 0.049"/><geometry><box size="0.008 0.022 0.0375"/></geometry><material name="pad"/></visual>
    <collision><origin xyz="-0.004 0 0.049"/><geometry><box size="0.008 0.022 0.0375"/></geometry></collision>
  </link>
  <joint name="end_effector-tcp" type="fixed">
    <parent link="end_effector_link"/><child link="tcp"/>
    <origin xyz="0 0 0.15" rpy="0 0 0"/>
  </joint>
  <link name="tcp">
    <inertial><mass value="0.001"/><origin xyz="0 0 0"/><inertia ixx="1e-6" ixy="0" ixz="0" iyy="1e-6" iyz="0" izz="1e-6"/></inertial>
  </link>
</robot>
