<?xml version="1.0"?>
<!--
  The 2-DOF cable-driven compound shoulder joint (Pitakwatchara), for robot_state_publisher and RViz.

  Frames are those of the paper's Eqs. 1-10 (shoulder_ros/model/kinematics.py, shared/DESIGN.md
  section 2): fixed frame `base` = {XYZ} with Y up (gravity along -Y), origin at the shoulder centre;
  the link points along -Z at pitch = yaw = 0; link orientation R = Rx(pitch) Ry(yaw) (Eq. 8), so
  shoulder_pitch (axis X of `base`) is the outer joint and shoulder_yaw (axis Y of the pitched
  frame) the inner one; the tip r = R [0, 0, -l_o] with l_o = 0.315 m (robot.yaml
  geometry.link_length_m) is the fixed frame `tip`. `base` is also the kinematics node's default
  `base_frame` (the frame of end_effector/pose).

  Joint names are those of the topic contract (msg_config/contract.yaml joints.link / motors), so
  robot_state_publisher takes the driver's joint_states as they are: run it with its parameter
  robot_description set to the text of install/shoulder_ros/share/shoulder_ros/urdf/shoulder.urdf
  (README, section "ROS nodes and topics", has the command line).

  Limits: +-65 deg (robot.yaml geometry.joint_limit_rad, Table 1). Effort and velocity are the
  hardware bounds implied by robot.yaml and Eqs. 1-10 (test/test_urdf.py recomputes them):
  motor torque K_t I_max = 0.123 x 20 = 2.46 N m; by virtual work tau_pitch = 9 (tau_r + tau_l) and
  tau_yaw = 9 (tau_r - tau_l), so at most 18 x 2.46 = 44.28 N m per link joint; motor no-load speed
  V_bus / K_e = 48 / 0.123 = 390.24 rad/s, and pitch rate = (w_r + w_l) / 18, so at most 43.36 rad/s.
  (The driver's default software limit, torque_limit_nm 2.0, and the teleop's 1.5 rad/s are lower.)

  Inertials (robot.yaml inertia, DESIGN.md section 3): link m_l = 4 kg with its centre of mass at
  l_c = 0.16 m along -Z of the link frame; DESIGN gives the link inertia diag(0.1355, 0.1355, 0.005)
  kg m^2 about the shoulder centre, URDF wants it about the centre of mass: Ixx = Iyy = 0.1355 -
  m_l l_c^2 = 0.0331, Izz = 0.005 (parallel-axis theorem, checked in test/test_urdf.py). The pitch
  aggregate inertia I_a (0.05 kg m^2 about X, the pulleys and differential reflected to pitch) and
  the motor/winch inertias are lumped, reflected quantities without a mass or placement of their
  own, so no URDF link carries them; this file is for display and kinematics, not for a dynamics
  simulator.

  motor_right / motor_left are continuous joints so that robot_state_publisher accepts the full
  joint_states (four names) without unknown-joint warnings. They do NOT move the link in URDF terms:
  the cable transmission (pitch = (theta_r + theta_l)/18, yaw = (theta_r - theta_l)/18 for rigid
  cables) is not expressible as URDF joints, and with compliant cables the link angles differ from
  the motor-derived ones anyway, so the link pose comes from the shoulder_pitch / shoulder_yaw
  positions only. The rotor frames sit at the shoulder centre: the paper gives no motor placement.
-->
<robot name="shoulder">
  <material name="grey"><color rgba="0.6 0.6 0.6 1.0"/></material>
  <material name="orange"><color rgba="1.0 0.5 0.1 1.0"/></material>

  <link name="base">
    <visual>
      <geometry><box size="0.12 0.12 0.04"/></geometry>
      <origin xyz="0 0 0.05" rpy="0 0 0"/>
      <material name="grey"/>
    </visual>
  </link>

  <!-- pitch: the outer joint, axis X of {XYZ} (Eq. 8, R = Rx(pitch) Ry(yaw)) -->
  <joint name="shoulder_pitch" type="revolute">
    <parent link="base"/>
    <child link="pitch_frame"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="1 0 0"/>
    <limit lower="-1.1344640137963142" upper="1.1344640137963142" effort="44.28" velocity="43.36"/>
  </joint>

  <link name="pitch_frame"/>

  <!-- yaw: the inner joint, axis Y of the pitched frame -->
  <joint name="shoulder_yaw" type="revolute">
    <parent link="pitch_frame"/>
    <child link="link"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-1.1344640137963142" upper="1.1344640137963142" effort="44.28" velocity="43.36"/>
  </joint>

  <!-- the distal link, along -Z of its frame -->
  <link name="link">
    <inertial>
      <origin xyz="0 0 -0.16" rpy="0 0 0"/>
      <mass value="4.0"/>
      <inertia ixx="0.0331" ixy="0" ixz="0" iyy="0.0331" iyz="0" izz="0.005"/>
    </inertial>
    <visual>
      <origin xyz="0 0 -0.1575" rpy="0 0 0"/>
      <geometry><cylinder radius="0.02" length="0.315"/></geometry>
      <material name="orange"/>
    </visual>
  </link>

  <joint name="tip_joint" type="fixed">
    <parent link="link"/>
    <child link="tip"/>
    <origin xyz="0 0 -0.315" rpy="0 0 0"/>
  </joint>

  <link name="tip">
    <visual>
      <geometry><sphere radius="0.015"/></geometry>
      <material name="grey"/>
    </visual>
  </link>

  <!-- motor shafts: continuous, published by robot_state_publisher, no effect on the link (see the
       comment at the top); effort K_t I_max, velocity V_bus / K_e -->
  <joint name="motor_right" type="continuous">
    <parent link="base"/>
    <child link="motor_right_rotor"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="1 0 0"/>
    <limit effort="2.46" velocity="390.24"/>
  </joint>
  <link name="motor_right_rotor"/>

  <joint name="motor_left" type="continuous">
    <parent link="base"/>
    <child link="motor_left_rotor"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="1 0 0"/>
    <limit effort="2.46" velocity="390.24"/>
  </joint>
  <link name="motor_left_rotor"/>
</robot>
