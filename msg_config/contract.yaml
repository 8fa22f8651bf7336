# Topic/joint contract (shared/DESIGN.md section 2). Relative names, remappable; SI units.
joints:
  link: [shoulder_pitch, shoulder_yaw]
  motors: [motor_right, motor_left]
  joint_states_order: [shoulder_pitch, shoulder_yaw, motor_right, motor_left]
topics:
  joint_states: {type: sensor_msgs/msg/JointState, from: motor_driver}
  motor_commands: {type: sensor_msgs/msg/JointState, from: joint_controller, to: motor_driver}
  effort_controller/commands: {type: std_msgs/msg/Float64MultiArray, to: motor_driver, order: [motor_right, motor_left]}
  motor_driver/applied: {type: sensor_msgs/msg/JointState, from: motor_driver, to: recorder}
  joint_command: {type: sensor_msgs/msg/JointState, to: joint_controller}
  teleop/twist: {type: geometry_msgs/msg/TwistStamped, from: teleop, to: kinematics}
  end_effector/pose: {type: geometry_msgs/msg/PoseStamped, from: kinematics}
  end_effector/twist: {type: geometry_msgs/msg/TwistStamped, from: kinematics}
  kinematics/jacobian: {type: std_msgs/msg/Float64MultiArray, from: kinematics}
  diagnostics: {type: diagnostic_msgs/msg/DiagnosticArray, from: every node}
# Hardware-level topics of the motor driver's `sim` backend (plant_sim <-> motor_driver).
hardware_topics:
  hw/current_setpoint: {type: sensor_msgs/msg/JointState, content: "effort = current set-point (A), names motor_right, motor_left"}
  hw/enable: {type: std_msgs/msg/Bool, content: "amplifier enable"}
  hw/encoders: {type: sensor_msgs/msg/JointState, content: "position = raw encoder counts (motors, and link encoders when fitted), effort = measured current (A) for motors"}
  plant_sim/true_state: {type: sensor_msgs/msg/JointState, content: "true internal state for debugging (all bodies)"}
  plant_sim/applied: {type: sensor_msgs/msg/JointState, content: "the device's own report of what it applied: effort = motor torque (N m, K_t x set-point current, 0 when disabled) the plant stepped with, names motor_right, motor_left, stamp = device time at which those steps started (as motor_driver/applied); the analysis prefers it to motor_driver/applied"}
# Topics the recorder records by default (the analysis needs joint_states and motor_driver/applied;
# plant_sim/applied, the simulated device's own report, is preferred when recorded).
record: [joint_states, motor_driver/applied, plant_sim/applied, motor_commands, joint_command, diagnostics]
