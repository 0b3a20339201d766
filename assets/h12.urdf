<?xml version="1.0"?>
<!-- The project's H1_2 ("H12") model, handless. Kinematic and inertial figures (joint origins,
     axes, limits, efforts, velocities, masses, inertias, sensor frames) are Unitree's, from their
     official H1_2 description (unitree_ros robots/h1_2_description, BSD-3-Clause; see
     assets/README.md). The geometry is the project's own: primitives for drawing and contact.
     The hand points (left_hand_point, right_hand_point) are frames defined by the project. -->
<robot name="h12">
  <link name="pelvis">
    <inertial>
      <origin xyz="-0.0004 3.7E-05 -0.046864" rpy="0 0 0"/>
      <mass value="5.983"/>
      <inertia ixx="49168.411E-06" ixy="-19.869E-06" ixz="-48.460E-06" iyy="9025.844E-06" iyz="3.431E-06" izz="53155.891E-06"/>
    </inertial>
    <visual>
      <origin xyz="0.0 0.0 -0.04" rpy="0.0 0.0 0.0"/>
      <geometry><box size="0.13 0.28 0.09"/></geometry>
      <material name="pelvis_color"><color rgba="0.25 0.27 0.30 1"/></material>
    </visual>
    <collision>
      <origin xyz="0.0 0.0 -0.04" rpy="0.0 0.0 0.0"/>
      <geometry><box size="0.13 0.28 0.09"/></geometry>
    </collision>
  </link>
  <link name="left_hip_yaw_link">
    <inertial>
      <origin xyz="0 -0.026197 0.006647" rpy="0 0 0"/>
      <mass value="2.829"/>
      <inertia ixx="4553.605E-06" ixy="0.005E-06" ixz="0.817E-06" iyy="5688.730E-06" iyz="-345.157E-06" izz="3548.907E-06"/>
    </inertial>
    <visual>
      <origin xyz="0.0 -0.02 0.0" rpy="0.0 0.0 0.0"/>
      <geometry><cylinder radius="0.055" length="0.12"/></geometry>
      <material name="left_hip_yaw_link_color"><color rgba="0.35 0.37 0.40 1"/></material>
    </visual>
  </link>
  <link name="left_hip_pitch_link">
    <inertial>
      <origin xyz="-0.00781 -0.004724 -0.000063" rpy="0 0 0"/>
      <mass value="2.920"/>
      <inertia ixx="5594.7E-06" ixy="143.308E-06" ixz="-11.847E-06" iyy="3862.581E-06" iyz="-9.607E-06" izz="4450.563E-06"/>
    </inertial>
    <visual>
      <origin xyz="0.0 0.0 0.0" rpy="1.5707963267948966 0.0 0.0"/>
      <geometry><cylinder radius="0.06" length="0.12"/></geometry>
      <material name="left_hip_pitch_link_color"><color rgba="0.35 0.37 0.40 1"/></material>
    </visual>
  </link>
  <link name="left_hip_roll_link">
    <inertial>
      <origin xyz="0.004171 -0.008576 -0.194509" rpy="0 0 0"/>
      <mass value="4.962"/>
      <inertia ixx="46305.869E-06" ixy="-322.626E-06" ixz="-1199.703E-06" iyy="47955.402E-06" iyz="288.147E-06" izz="8914.518E-06"/>
    </inertial>
    <visual>
      <origin xyz="0.0 0.0 -0.2" rpy="0.0 0.0 0.0"/>
      <geometry><cylinder radius="0.06" length="0.34"/></geometry>
      <material name="left_hip_roll_link_color"><color rgba="0.55 0.58 0.62 1"/></material>
    </visual>
    <collision>
      <origin xyz="0.0 0.0 -0.2" rpy="0.0 0.0 0.0"/>
      <geometry><cylinder radius="0.055" length="0.26"/></geometry>
    </collision>
  </link>
  <link name="left_knee_link">
    <inertial>
      <origin xyz="0.000179 0.000121 -0.168936" rpy="0 0 0"/>
      <mass value="3.839"/>
      <inertia ixx="39002.363e-6" ixy="-72.364e-6" ixz="-794.506e-6" iyy="39042.376e-6" iyz="-18.663e-6" izz="5029.829e-6"/>
    </inertial>
    <visual>
      <origin xyz="0.0 0.0 -0.2" rpy="0.0 0.0 0.0"/>
      <geometry><cylinder radius="0.045" length="0.36"/></geometry>
      <material name="left_knee_link_color"><color rgba="0.55 0.58 0.62 1"/></material>
    </visual>
    <collision>
      <origin xyz="0.0 0.0 -0.2" rpy="0.0 0.0 0.0"/>
      <geometry><cylinder radius="0.04" length="0.2"/></geometry>
    </collision>
  </link>
  <link name="left_ankle_pitch_link">
    <inertial>
      <origin xyz="-0.000294 0 -0.010794" rpy="0 0 0"/>
      <mass value="0.102"/>
      <inertia ixx="0.000023944" ixy="0" ixz="0.000000121" iyy="0.000021837" iyz="0" izz="0.000013414"/>
    </inertial>
    <visual>
      <origin xyz="0.0 0.0 0.0" rpy="0.0 0.0 0.0"/>
      <geometry><sphere radius="0.025"/></geometry>
      <material name="left_ankle_pitch_link_color"><color rgba="0.35 0.37 0.40 1"/></material>
    </visual>
  </link>
  <link name="left_ankle_roll_link">
    <inertial>
      <origin xyz="0.029589 0 -0.015973" rpy="0 0 0"/>
      <mass value="0.747"/>
      <inertia ixx="648.830e-6" ixy="0" ixz="158.380e-6" iyy="3435.339e-6" iyz="0" izz="3583.259e-6"/>
    </inertial>
    <visual>
      <origin xyz="0.045 0.0 -0.025" rpy="0.0 0.0 0.0"/>
      <geometry><box size="0.26 0.086 0.04"/></geometry>
      <material name="left_ankle_roll_link_color"><color rgba="0.15 0.15 0.17 1"/></material>
    </visual>
    <collision>
      <origin xyz="0.045 0.038 -0.04" rpy="0.0 1.5707963267948966 0.0"/>
      <geometry><cylinder radius="0.005" length="0.25"/></geometry>
    </collision>
    <collision>
      <origin xyz="0.045 -0.038 -0.04" rpy="0.0 1.5707963267948966 0.0"/>
      <geometry><cylinder radius="0.005" length="0.25"/></geometry>
    </collision>
    <collision>
      <origin xyz="-0.08 0.0 -0.04" rpy="1.5707963267948966 0.0 0.0"/>
      <geometry><cylinder radius="0.005" length="0.076"/></geometry>
    </collision>
    <collision>
      <origin xyz="0.17 0.0 -0.04" rpy="1.5707963267948966 0.0 0.0"/>
      <geometry><cylinder radius="0.005" length="0.076"/></geometry>
    </collision>
  </link>
  <link name="right_hip_yaw_link">
    <inertial>
      <origin xyz="0 0.026197 0.006647" rpy="0 0 0"/>
      <mass value="2.829"/>
      <inertia ixx="4553.605E-06" ixy="-0.005E-06" ixz="0.817E-06" iyy="5688.730E-06" iyz="345.157E-06" izz="3548.907E-06"/>
    </inertial>
    <visual>
      <origin xyz="0.0 0.02 0.0" rpy="0.0 0.0 0.0"/>
      <geometry><cylinder radius="0.055" length="0.12"/></geometry>
      <material name="right_hip_yaw_link_color"><color rgba="0.35 0.37 0.40 1"/></material>
    </visual>
  </link>
  <link name="right_hip_pitch_link">
    <inertial>
      <origin xyz="-0.00781 0.004724 -0.000063" rpy="0 0 0"/>
      <mass value="2.920"/>
      <inertia ixx="5594.7E-06" ixy="-143.308E-06" ixz="-11.847E-06" iyy="3862.581E-06" iyz="9.607E-06" izz="4450.563E-06"/>
    </inertial>
    <visual>
      <origin xyz="0.0 0.0 0.0" rpy="1.5707963267948966 0.0 0.0"/>
      <geometry><cylinder radius="0.06" length="0.12"/></geometry>
      <material name="right_hip_pitch_link_color"><color rgba="0.35 0.37 0.40 1"/></material>
    </visual>
  </link>
  <link name="right_hip_roll_link">
    <inertial>
      <origin xyz="0.004171 0.008576 -0.194509" rpy="0 0 0"/>
      <mass value="4.962"/>
      <inertia ixx="46305.869E-06" ixy="322.626E-06" ixz="-1199.703E-06" iyy="47955.402E-06" iyz="-288.147E-06" izz="8914.518E-06"/>
    </inertial>
    <visual>
      <origin xyz="0.0 0.0 -0.2" rpy="0.0 0.0 0.0"/>
      <geometry><cylinder radius="0.06" length="0.34"/></geometry>
      <material name="right_hip_roll_link_color"><color rgba="0.55 0.58 0.62 1"/></material>
    </visual>
    <collision>
      <origin xyz="0.0 0.0 -0.2" rpy="0.0 0.0 0.0"/>
      <geometry><cylinder radius="0.055" length="0.26"/></geometry>
    </collision>
  </link>
  <link name="right_knee_link">
    <inertial>
      <origin xyz="0.000179 -0.000121 -0.168936" rpy="0 0 0"/>
      <mass value="3.839"/>
      <inertia ixx="39002.363e-6" ixy="72.364e-6" ixz="-794.506e-6" iyy="39042.376e-6" iyz="18.663e-6" izz="5029.829e-6"/>
    </inertial>
    <visual>
      <origin xyz="0.0 0.0 -0.2" rpy="0.0 0.0 0.0"/>
      <geometry><cylinder radius="0.045" length="0.36"/></geometry>
      <material name="right_knee_link_color"><color rgba="0.55 0.58 0.62 1"/></material>
    </visual>
    <collision>
      <origin xyz="0.0 0.0 -0.2" rpy="0.0 0.0 0.0"/>
      <geometry><cylinder radius="0.04" length="0.2"/></geometry>
    </collision>
  </link>
  <link name="right_ankle_pitch_link">
    <inertial>
      <origin xyz="-0.000294 0 -0.010794" rpy="0 0 0"/>
      <mass value="0.102"/>
      <inertia ixx="0.000023944" ixy="0" ixz="0.000000121" iyy="0.000021837" iyz="0" izz="0.000013414"/>
    </inertial>
    <visual>
      <origin xyz="0.0 0.0 0.0" rpy="0.0 0.0 0.0"/>
      <geometry><sphere radius="0.025"/></geometry>
      <material name="right_ankle_pitch_link_color"><color rgba="0.35 0.37 0.40 1"/></material>
    </visual>
  </link>
  <link name="right_ankle_roll_link">
    <inertial>
      <origin xyz="0.029589 0 -0.015973" rpy="0 0 0"/>
      <mass value="0.747"/>
      <inertia ixx="648.830e-6" ixy="0" ixz="158.380e-6" iyy="3435.339e-6" iyz="0" izz="3583.259e-6"/>
    </inertial>
    <visual>
      <origin xyz="0.045 0.0 -0.025" rpy="0.0 0.0 0.0"/>
      <geometry><box size="0.26 0.086 0.04"/></geometry>
      <material name="right_ankle_roll_link_color"><color rgba="0.15 0.15 0.17 1"/></material>
    </visual>
    <collision>
      <origin xyz="0.045 0.038 -0.04" rpy="0.0 1.5707963267948966 0.0"/>
      <geometry><cylinder radius="0.005" length="0.25"/></geometry>
    </collision>
    <collision>
      <origin xyz="0.045 -0.038 -0.04" rpy="0.0 1.5707963267948966 0.0"/>
      <geometry><cylinder radius="0.005" length="0.25"/></geometry>
    </collision>
    <collision>
      <origin xyz="-0.08 0.0 -0.04" rpy="1.5707963267948966 0.0 0.0"/>
      <geometry><cylinder radius="0.005" length="0.076"/></geometry>
    </collision>
    <collision>
      <origin xyz="0.17 0.0 -0.04" rpy="1.5707963267948966 0.0 0.0"/>
      <geometry><cylinder radius="0.005" length="0.076"/></geometry>
    </collision>
  </link>
  <link name="torso_link">
    <inertial>
      <origin xyz="0.000489 0.002797 0.20484" rpy="0 0 0"/>
      <mass value="17.789"/>
      <inertia ixx="0.4873" ixy="-0.00053763" ixz="0.0020276" iyy="0.40963" iyz="-0.00074582" izz="0.12785"/>
    </inertial>
    <visual>
      <origin xyz="0.02 0.0 0.25" rpy="0.0 0.0 0.0"/>
      <geometry><box size="0.17 0.3 0.42"/></geometry>
      <material name="torso_link_color"><color rgba="0.75 0.77 0.80 1"/></material>
    </visual>
    <visual>
      <origin xyz="0.03 0.0 0.62" rpy="0.0 0.0 0.0"/>
      <geometry><sphere radius="0.09"/></geometry>
      <material name="torso_link_color"><color rgba="0.75 0.77 0.80 1"/></material>
    </visual>
    <collision>
      <origin xyz="0.0 0.0 0.15" rpy="0.0 0.0 0.0"/>
      <geometry><box size="0.08 0.16 0.1"/></geometry>
    </collision>
    <collision>
      <origin xyz="0.02 0.0 0.25" rpy="0.0 0.0 0.0"/>
      <geometry><box size="0.17 0.3 0.42"/></geometry>
    </collision>
  </link>
  <link name="left_shoulder_pitch_link">
    <inertial>
      <origin xyz="0.003053 0.06042 -0.0059" rpy="0 0 0"/>
      <mass value="1.327"/>
      <inertia ixx="0.00058661" ixy="-2.0157E-05" ixz="2.985E-06" iyy="0.0003989" iyz="2.238E-05" izz="0.00052936"/>
    </inertial>
    <visual>
      <origin xyz="0.0 0.05 0.0" rpy="1.5707963267948966 0.0 0.0"/>
      <geometry><cylinder radius="0.045" length="0.1"/></geometry>
      <material name="left_shoulder_pitch_link_color"><color rgba="0.35 0.37 0.40 1"/></material>
    </visual>
  </link>
  <link name="left_shoulder_roll_link">
    <inertial>
      <origin xyz="-0.030932 -1E-06 -0.10609" rpy="0 0 0"/>
      <mass value="1.393"/>
      <inertia ixx="0.0018408" ixy="3.98E-07" ixz="-0.00048324" iyy="0.001934638" iyz="1.61E-07" izz="0.000617733"/>
    </inertial>
    <visual>
      <origin xyz="-0.034 0.0 -0.07" rpy="0.0 0.0 0.0"/>
      <geometry><cylinder radius="0.045" length="0.12"/></geometry>
      <material name="left_shoulder_roll_link_color"><color rgba="0.35 0.37 0.40 1"/></material>
    </visual>
  </link>
  <link name="left_shoulder_yaw_link">
    <inertial>
      <origin xyz="0.004583 0.001128 -0.001128" rpy="0 0 0"/>
      <mass value="1.505"/>
      <inertia ixx="0.004199" ixy="-1.7786E-05" ixz="0.00018372" iyy="0.0043139" iyz="9.278E-05" izz="0.00065755"/>
    </inertial>
    <visual>
      <origin xyz="0.0 0.0 -0.1" rpy="0.0 0.0 0.0"/>
      <geometry><cylinder radius="0.04" length="0.2"/></geometry>
      <material name="left_shoulder_yaw_link_color"><color rgba="0.55 0.58 0.62 1"/></material>
    </visual>
    <collision>
      <origin xyz="0.0 0.0 -0.1" rpy="0.0 0.0 0.0"/>
      <geometry><cylinder radius="0.04" length="0.16"/></geometry>
    </collision>
  </link>
  <link name="left_elbow_link">
    <inertial>
      <origin xyz="0.077092 -0.028751 -0.009714 " rpy="0 0 0"/>
      <mass value="0.691"/>
      <inertia ixx="0.000318491" ixy="0.000224554" ixz="6.62076E-05" iyy="0.000861224" iyz="-2.3329E-05" izz="0.000897899"/>
    </inertial>
    <visual>
      <origin xyz="0.06 -0.0329 0.0" rpy="0.0 1.5707963267948966 0.0"/>
      <geometry><cylinder radius="0.038" length="0.14"/></geometry>
      <material name="left_elbow_link_color"><color rgba="0.55 0.58 0.62 1"/></material>
    </visual>
    <collision>
      <origin xyz="0.07 -0.0329 0.0" rpy="0.0 1.5707963267948966 0.0"/>
      <geometry><cylinder radius="0.035" length="0.1"/></geometry>
    </collision>
  </link>
  <link name="left_wrist_roll_link">
    <inertial>
      <origin xyz="0.035281 -0.002320 0.000337" rpy="0 0 0"/>
      <mass value="0.683"/>
      <inertia ixx="0.000313275" ixy="0.000016521" ixz="-0.000002501" iyy="0.000310412" iyz="0.000005435" izz="0.000345998"/>
    </inertial>
    <visual>
      <origin xyz="0.045 0.0 0.0" rpy="0.0 1.5707963267948966 0.0"/>
      <geometry><cylinder radius="0.033" length="0.09"/></geometry>
      <material name="left_wrist_roll_link_color"><color rgba="0.35 0.37 0.40 1"/></material>
    </visual>
    <collision>
      <origin xyz="0.045 0.0 0.0" rpy="0.0 1.5707963267948966 0.0"/>
      <geometry><cylinder radius="0.03" length="0.08"/></geometry>
    </collision>
  </link>
  <link name="left_wrist_pitch_link">
    <inertial>
      <origin xyz="0.020395 0.000036 -0.002973" rpy="0 0 0"/>
      <mass value="0.484"/>
      <inertia ixx="0.000071364" ixy="0.000000308" ixz="0.000001485" iyy="0.000069915" iyz="-0.000000088" izz="0.000070702"/>
    </inertial>
    <visual>
      <origin xyz="0.01 0.0 0.0" rpy="0.0 0.0 0.0"/>
      <geometry><sphere radius="0.032"/></geometry>
      <material name="left_wrist_pitch_link_color"><color rgba="0.35 0.37 0.40 1"/></material>
    </visual>
  </link>
  <link name="left_wrist_yaw_link">
    <inertial>
      <origin xyz="0.027967 0.000096 0.000739" rpy="0 0 0"/>
      <mass value="0.124"/>
      <inertia ixx="137.3e-6" ixy="-0.171e-6" ixz="2.942e-6" iyy="169.998e-6" iyz="-0.025e-6" izz="84.808e-6"/>
    </inertial>
    <visual>
      <origin xyz="0.025 0.0 0.0" rpy="0.0 0.0 0.0"/>
      <geometry><box size="0.08 0.05 0.08"/></geometry>
      <material name="left_wrist_yaw_link_color"><color rgba="0.95 0.55 0.15 1"/></material>
    </visual>
    <collision>
      <origin xyz="0.025 0.0 0.0" rpy="0.0 0.0 0.0"/>
      <geometry><box size="0.08 0.05 0.08"/></geometry>
    </collision>
  </link>
  <link name="right_shoulder_pitch_link">
    <inertial>
      <origin xyz="0.003053 -0.06042 -0.0059" rpy="0 0 0"/>
      <mass value="1.327"/>
      <inertia ixx="0.00058661" ixy="2.0157E-05" ixz="2.985E-06" iyy="0.0003989" iyz="-2.238E-05" izz="0.00052936"/>
    </inertial>
    <visual>
      <origin xyz="0.0 -0.05 0.0" rpy="1.5707963267948966 0.0 0.0"/>
      <geometry><cylinder radius="0.045" length="0.1"/></geometry>
      <material name="right_shoulder_pitch_link_color"><color rgba="0.35 0.37 0.40 1"/></material>
    </visual>
  </link>
  <link name="right_shoulder_roll_link">
    <inertial>
      <origin xyz="-0.030932 1E-06 -0.10609" rpy="0 0 0"/>
      <mass value="1.393"/>
      <inertia ixx="0.0018408" ixy="-3.98E-07" ixz="-0.00048324" iyy="0.001934638" iyz="-1.61E-07" izz="0.000617733"/>
    </inertial>
    <visual>
      <origin xyz="-0.034 0.0 -0.07" rpy="0.0 0.0 0.0"/>
      <geometry><cylinder radius="0.045" length="0.12"/></geometry>
      <material name="right_shoulder_roll_link_color"><color rgba="0.35 0.37 0.40 1"/></material>
    </visual>
  </link>
  <link name="right_shoulder_yaw_link">
    <inertial>
      <origin xyz="0.004583 -0.001128 -0.001128" rpy="0 0 0"/>
      <mass value="1.505"/>
      <inertia ixx="0.004199" ixy="1.7786E-05" ixz="0.00018372" iyy="0.0043139" iyz="-9.278E-05" izz="0.00065755"/>
    </inertial>
    <visual>
      <origin xyz="0.0 0.0 -0.1" rpy="0.0 0.0 0.0"/>
      <geometry><cylinder radius="0.04" length="0.2"/></geometry>
      <material name="right_shoulder_yaw_link_color"><color rgba="0.55 0.58 0.62 1"/></material>
    </visual>
    <collision>
      <origin xyz="0.0 0.0 -0.1" rpy="0.0 0.0 0.0"/>
      <geometry><cylinder radius="0.04" length="0.16"/></geometry>
    </collision>
  </link>
  <link name="right_elbow_link">
    <inertial>
      <origin xyz="0.077092 0.028751 -0.009714 " rpy="0 0 0"/>
      <mass value="0.691"/>
      <inertia ixx="0.000318491" ixy="-0.000224554" ixz="6.62076E-05" iyy="0.000861224" iyz="2.3329E-05" izz="0.000897899"/>
    </inertial>
    <visual>
      <origin xyz="0.06 0.0329 0.0" rpy="0.0 1.5707963267948966 0.0"/>
      <geometry><cylinder radius="0.038" length="0.14"/></geometry>
      <material name="right_elbow_link_color"><color rgba="0.55 0.58 0.62 1"/></material>
    </visual>
    <collision>
      <origin xyz="0.07 0.0329 0.0" rpy="0.0 1.5707963267948966 0.0"/>
      <geometry><cylinder radius="0.035" length="0.1"/></geometry>
    </collision>
  </link>
  <link name="right_wrist_roll_link">
    <inertial>
      <origin xyz="0.035281 -0.002320 0.000337" rpy="0 0 0"/>
      <mass value="0.683"/>
      <inertia ixx="0.000313275" ixy="0.000016521" ixz="-0.000002501" iyy="0.000310412" iyz="0.000005435" izz="0.000345998"/>
    </inertial>
    <visual>
      <origin xyz="0.045 0.0 0.0" rpy="0.0 1.5707963267948966 0.0"/>
      <geometry><cylinder radius="0.033" length="0.09"/></geometry>
      <material name="right_wrist_roll_link_color"><color rgba="0.35 0.37 0.40 1"/></material>
    </visual>
    <collision>
      <origin xyz="0.045 0.0 0.0" rpy="0.0 1.5707963267948966 0.0"/>
      <geometry><cylinder radius="0.03" length="0.08"/></geometry>
    </collision>
  </link>
  <link name="right_wrist_pitch_link">
    <inertial>
      <origin xyz="0.020395 0.000036 -0.002973" rpy="0 0 0"/>
      <mass value="0.484"/>
      <inertia ixx="0.000071364" ixy="0.000000308" ixz="0.000001485" iyy="0.000069915" iyz="-0.000000088" izz="0.000070702"/>
    </inertial>
    <visual>
      <origin xyz="0.01 0.0 0.0" rpy="0.0 0.0 0.0"/>
      <geometry><sphere radius="0.032"/></geometry>
      <material name="right_wrist_pitch_link_color"><color rgba="0.35 0.37 0.40 1"/></material>
    </visual>
  </link>
  <link name="right_wrist_yaw_link">
    <inertial>
      <origin xyz="0.027967 -0.000096 0.000739" rpy="0 0 0"/>
      <mass value="0.124"/>
      <inertia ixx="137.3e-6" ixy="0.171e-6" ixz="2.942e-6" iyy="169.998e-6" iyz="0.025e-6" izz="84.808e-6"/>
    </inertial>
    <visual>
      <origin xyz="0.025 0.0 0.0" rpy="0.0 0.0 0.0"/>
      <geometry><box size="0.08 0.05 0.08"/></geometry>
      <material name="right_wrist_yaw_link_color"><color rgba="0.95 0.55 0.15 1"/></material>
    </visual>
    <collision>
      <origin xyz="0.025 0.0 0.0" rpy="0.0 0.0 0.0"/>
      <geometry><box size="0.08 0.05 0.08"/></geometry>
    </collision>
  </link>
  <link name="logo_link">
  </link>
  <link name="imu_link">
  </link>
  <link name="camera_link">
  </link>
  <link name="lidar_link">
  </link>
  <joint name="left_hip_yaw_joint" type="revolute">
    <origin xyz="0 0.0875 -0.1632" rpy="0 0 0"/>
    <parent link="pelvis"/>
    <child link="left_hip_yaw_link"/>
    <axis xyz="0 0 1"/>
    <limit lower="-0.43" upper="0.43" effort="200" velocity="23"/>
  </joint>
  <joint name="left_hip_pitch_joint" type="revolute">
    <origin xyz="0 0.0755 0" rpy="0 0 0"/>
    <parent link="left_hip_yaw_link"/>
    <child link="left_hip_pitch_link"/>
    <axis xyz="0 1 0"/>
    <limit lower="-3.14" upper="2.5" effort="200" velocity="23"/>
  </joint>
  <joint name="left_hip_roll_joint" type="revolute">
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <parent link="left_hip_pitch_link"/>
    <child link="left_hip_roll_link"/>
    <axis xyz="1 0 0"/>
    <limit lower="-0.43" upper="3.14" effort="200" velocity="23"/>
  </joint>
  <joint name="left_knee_joint" type="revolute">
    <origin xyz="0 0 -0.4" rpy="0 0 0"/>
    <parent link="left_hip_roll_link"/>
    <child link="left_knee_link"/>
    <axis xyz="0 1 0"/>
    <limit lower="-0.12" upper="2.19" effort="300" velocity="14"/>
  </joint>
  <joint name="left_ankle_pitch_joint" type="revolute">
    <origin xyz="0 0 -0.4" rpy="0 0 0"/>
    <parent link="left_knee_link"/>
    <child link="left_ankle_pitch_link"/>
    <axis xyz="0 1 0"/>
    <limit lower="-0.897334" upper="0.523598" effort="60" velocity="9"/>
  </joint>
  <joint name="left_ankle_roll_joint" type="revolute">
    <origin xyz="0 0 -0.02" rpy="0 0 0"/>
    <parent link="left_ankle_pitch_link"/>
    <child link="left_ankle_roll_link"/>
    <axis xyz="1 0 0"/>
    <limit lower="-0.261799" upper="0.261799" effort="40" velocity="9"/>
  </joint>
  <joint name="right_hip_yaw_joint" type="revolute">
    <origin xyz="0 -0.0875 -0.1632" rpy="0 0 0"/>
    <parent link="pelvis"/>
    <child link="right_hip_yaw_link"/>
    <axis xyz="0 0 1"/>
    <limit lower="-0.43" upper="0.43" effort="200" velocity="23"/>
  </joint>
  <joint name="right_hip_pitch_joint" type="revolute">
    <origin xyz="0 -0.0755 0" rpy="0 0 0"/>
    <parent link="right_hip_yaw_link"/>
    <child link="right_hip_pitch_link"/>
    <axis xyz="0 1 0"/>
    <limit lower="-3.14" upper="2.5" effort="200" velocity="23"/>
  </joint>
  <joint name="right_hip_roll_joint" type="revolute">
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <parent link="right_hip_pitch_link"/>
    <child link="right_hip_roll_link"/>
    <axis xyz="1 0 0"/>
    <limit lower="-3.14" upper="0.43" effort="200" velocity="23"/>
  </joint>
  <joint name="right_knee_joint" type="revolute">
    <origin xyz="0 0 -0.4" rpy="0 0 0"/>
    <parent link="right_hip_roll_link"/>
    <child link="right_knee_link"/>
    <axis xyz="0 1 0"/>
    <limit lower="-0.12" upper="2.19" effort="300" velocity="14"/>
  </joint>
  <joint name="right_ankle_pitch_joint" type="revolute">
    <origin xyz="0 0 -0.4" rpy="0 0 0"/>
    <parent link="right_knee_link"/>
    <child link="right_ankle_pitch_link"/>
    <axis xyz="0 1 0"/>
    <limit lower="-0.897334" upper="0.523598" effort="60" velocity="9"/>
  </joint>
  <joint name="right_ankle_roll_joint" type="revolute">
    <origin xyz="0 0 -0.02" rpy="0 0 0"/>
    <parent link="right_ankle_pitch_link"/>
    <child link="right_ankle_roll_link"/>
    <axis xyz="1 0 0"/>
    <limit lower="-0.261799" upper="0.261799" effort="40" velocity="9"/>
  </joint>
  <joint name="torso_joint" type="revolute">
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <parent link="pelvis"/>
    <child link="torso_link"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.35" upper="2.35" effort="200" velocity="23"/>
  </joint>
  <joint name="left_shoulder_pitch_joint" type="revolute">
    <origin xyz="0 0.14806 0.42333" rpy="0.2618 0 0"/>
    <parent link="torso_link"/>
    <child link="left_shoulder_pitch_link"/>
    <axis xyz="0 1 0"/>
    <limit lower="-3.14" upper="1.57" effort="40" velocity="9"/>
  </joint>
  <joint name="left_shoulder_roll_joint" type="revolute">
    <origin xyz="0.0342 0.061999 -0.0060011" rpy="-0.2618 0 0"/>
    <parent link="left_shoulder_pitch_link"/>
    <child link="left_shoulder_roll_link"/>
    <axis xyz="1 0 0"/>
    <limit lower="-0.38" upper="3.4" effort="40" velocity="9"/>
  </joint>
  <joint name="left_shoulder_yaw_joint" type="revolute">
    <origin xyz="-0.0342 0 -0.1456" rpy="0 0 0"/>
    <parent link="left_shoulder_roll_link"/>
    <child link="left_shoulder_yaw_link"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.66" upper="3.01" effort="18" velocity="20"/>
  </joint>
  <joint name="left_elbow_joint" type="revolute">
    <origin xyz="0.006 0.0329 -0.182" rpy="0 0 0"/>
    <parent link="left_shoulder_yaw_link"/>
    <child link="left_elbow_link"/>
    <axis xyz="0 1 0"/>
    <limit lower="-0.95" upper="3.18" effort="18" velocity="20"/>
  </joint>
  <joint name="left_wrist_roll_joint" type="revolute">
    <origin xyz="0.121 -0.0329 -0.011" rpy="0 0 0"/>
    <parent link="left_elbow_link"/>
    <child link="left_wrist_roll_link"/>
    <axis xyz="1 0 0"/>
    <limit lower="-3.01" upper="2.75" effort="19" velocity="31.4"/>
  </joint>
  <joint name="left_wrist_pitch_joint" type="revolute">
    <origin xyz="0.087 0 0" rpy="0 0 0"/>
    <parent link="left_wrist_roll_link"/>
    <child link="left_wrist_pitch_link"/>
    <axis xyz="0 1 0"/>
    <limit lower="-0.4625" upper="0.4625" effort="19" velocity="31.4"/>
  </joint>
  <joint name="left_wrist_yaw_joint" type="revolute">
    <origin xyz="0.020 0 0" rpy="0 0 0"/>
    <parent link="left_wrist_pitch_link"/>
    <child link="left_wrist_yaw_link"/>
    <axis xyz="0 0 1"/>
    <limit lower="-1.27" upper="1.27" effort="19" velocity="31.4"/>
  </joint>
  <joint name="right_shoulder_pitch_joint" type="revolute">
    <origin xyz="0 -0.14806 0.42333" rpy="-0.2618 0 0"/>
    <parent link="torso_link"/>
    <child link="right_shoulder_pitch_link"/>
    <axis xyz="0 1 0"/>
    <limit lower="-3.14" upper="1.57" effort="40" velocity="9"/>
  </joint>
  <joint name="right_shoulder_roll_joint" type="revolute">
    <origin xyz="0.0342 -0.061999 -0.0060011" rpy="0.2618 0 0"/>
    <parent link="right_shoulder_pitch_link"/>
    <child link="right_shoulder_roll_link"/>
    <axis xyz="1 0 0"/>
    <limit lower="-3.4" upper="0.38" effort="40" velocity="9"/>
  </joint>
  <joint name="right_shoulder_yaw_joint" type="revolute">
    <origin xyz="-0.0342 0 -0.1456" rpy="0 0 0"/>
    <parent link="right_shoulder_roll_link"/>
    <child link="right_shoulder_yaw_link"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.01" upper="2.66" effort="18" velocity="20"/>
  </joint>
  <joint name="right_elbow_joint" type="revolute">
    <origin xyz="0.006 -0.0329 -0.182" rpy="0 0 0"/>
    <parent link="right_shoulder_yaw_link"/>
    <child link="right_elbow_link"/>
    <axis xyz="0 1 0"/>
    <limit lower="-0.95" upper="3.18" effort="18" velocity="20"/>
  </joint>
  <joint name="right_wrist_roll_joint" type="revolute">
    <origin xyz="0.121 0.0329 -0.011" rpy="0 0 0"/>
    <parent link="right_elbow_link"/>
    <child link="right_wrist_roll_link"/>
    <axis xyz="1 0 0"/>
    <limit lower="-2.75" upper="3.01" effort="19" velocity="31.4"/>
  </joint>
  <joint name="right_wrist_pitch_joint" type="revolute">
    <origin xyz="0.087 0 0" rpy="0 0 0"/>
    <parent link="right_wrist_roll_link"/>
    <child link="right_wrist_pitch_link"/>
    <axis xyz="0 1 0"/>
    <limit lower="-0.4625" upper="0.4625" effort="19" velocity="31.4"/>
  </joint>
  <joint name="right_wrist_yaw_joint" type="revolute">
    <origin xyz="0.020 0 0" rpy="0 0 0"/>
    <parent link="right_wrist_pitch_link"/>
    <child link="right_wrist_yaw_link"/>
    <axis xyz="0 0 1"/>
    <limit lower="-1.27" upper="1.27" effort="19" velocity="31.4"/>
  </joint>
  <joint name="logo_joint" type="fixed">
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <parent link="torso_link"/>
    <child link="logo_link"/>
  </joint>
  <joint name="imu_joint" type="fixed">
    <origin xyz="-0.04452 -0.01891 0.27756" rpy="0 0 0"/>
    <parent link="torso_link"/>
    <child link="imu_link"/>
  </joint>
  <joint name="camera_joint" type="fixed">
    <origin xyz="0.11109 0.01750 0.68789" rpy="0 0.8859291283123216 0"/>
    <parent link="torso_link"/>
    <child link="camera_link"/>
  </joint>
  <joint name="lidar_joint" type="fixed">
    <origin xyz="0.04874 0 0.67980" rpy="0 0.24015730507441985 0"/>
    <parent link="torso_link"/>
    <child link="lidar_link"/>
  </joint>
  <!-- left hand point: where hand forces act and are estimated. It is the centre of mass of
       left_wrist_yaw_link, the point where Isaac Gym (the paper's simulator) applies a body force. -->
  <link name="left_hand_point"/>
  <joint name="left_hand_point_joint" type="fixed">
    <origin xyz="0.027967 0.000096 0.000739" rpy="0 0 0"/>
    <parent link="left_wrist_yaw_link"/>
    <child link="left_hand_point"/>
  </joint>
  <!-- right hand point: where hand forces act and are estimated. It is the centre of mass of
       right_wrist_yaw_link, the point where Isaac Gym (the paper's simulator) applies a body force. -->
  <link name="right_hand_point"/>
  <joint name="right_hand_point_joint" type="fixed">
    <origin xyz="0.027967 -0.000096 0.000739" rpy="0 0 0"/>
    <parent link="right_wrist_yaw_link"/>
    <child link="right_hand_point"/>
  </joint>
</robot>
