# Parameters of kinematics: pose/twist/Jacobian, resolved-rate teleop, queries.
# Defaults of shoulder_ros/nodes/kinematics.py DEFAULTS; `/**` matches any node name.
/**:
  ros__parameters:
    robot_yaml: ""
    base_frame: "base"
    max_rate_hz: 200.0
    teleop_rate_hz: 100.0
    twist_timeout_s: 0.3
    state_timeout_s: 0.25
    max_joint_rate_rad_s: 1.5
    limit_margin_deg: 3.0
    diagnostics_period_s: 1.0
