# Parameters of motor_driver: hardware access (backend: a name of the shoulder_ros.backends entry
# points, sim | emulator | a third party's), limits, watchdog.
# Defaults of shoulder_ros/nodes/motor_driver.py DEFAULTS; `/**` matches any node name.
/**:
  ros__parameters:
    backend: "sim"
    emulator_model: "full"
    emulator_seed: 0
    emulator_stepping: "clock"
    robot_yaml: ""
    rate_hz: 1000.0
    loop_mode: "deadline"
    loop_max_catch_up: 5
    torque_limit_nm: 2.0
    current_limit_a: 20.0
    watchdog_timeout_s: 0.2
    start_enabled: true
    velocity_cutoff_hz: 100.0
    use_link_encoders: true
    write_on_command: true
    hardware_timeout_s: 0.1
    diagnostics_period_s: 1.0
    loop_stats_window_s: 10.0
    realtime_priority: 0
    cpu_dma_latency_us: -1
    timing_trace_file: ""
