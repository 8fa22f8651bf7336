# Parameters of teleop_keyboard: keys -> teleop/twist and joint jogs.
# Defaults of shoulder_ros/nodes/teleop_keyboard.py DEFAULTS; `/**` matches any node name.
/**:
  ros__parameters:
    rate_hz: 20.0
    speed_m_s: 0.05
    jog_step_deg: 1.0
    hold_s: 0.25
    base_frame: "base"
    robot_yaml: ""
    limit_margin_deg: 3.0
