# Parameters of joint_controller: PD + gravity/spring compensation, excitation.
# Defaults of shoulder_ros/nodes/joint_controller.py DEFAULTS; `/**` matches any node name.
/**:
  ros__parameters:
    robot_yaml: ""
    rate_hz: 1000.0
    loop_mode: "deadline"
    loop_max_catch_up: 5
    kp_nm_per_rad: [200.0, 160.0]
    kd_nm_s_per_rad: [4.0, 3.0]
    feedback: "motor"
    compensate_gravity: true
    compensate_spring_tension: true
    compensate_payload: true
    motor_torque_limit_nm: 0.0
    limit_margin_deg: 3.0
    state_timeout_s: 0.05
    max_reference_rate_rad_s: 2.0
    reference_max_step_s: 0.01
    excitation: "none"
    experiment: "none"
    excitation_amplitude_deg: 10.0
    excitation_duration_s: 20.0
    excitation_f_min_hz: 0.2
    excitation_f_max_hz: 5.0
    excitation_axis: "pitch"
    excitation_seed: 0
    excitation_delay_s: 1.0
    diagnostics_period_s: 1.0
    loop_stats_window_s: 10.0
    realtime_priority: 0
    cpu_dma_latency_us: -1
    timing_trace_file: ""
