# Parameters of motor_driver: hardware access (backend: a name of the shoulder_ros.backends entry
# points, sim | emulator | canopen | a third party's), limits, watchdog; canopen_*: the canopen
# backend's bus, drives and fault timeouts (shoulder_ros/control/canopen_backend.py).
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
    canopen_interface: "socketcan"
    canopen_channel: "can0"
    canopen_bitrate: 1000000
    canopen_node_ids: [1, 2]
    canopen_eds: ["", ""]
    canopen_sync_period_s: 0.001
    canopen_rated_torque_nm: 0.0
    canopen_torque_constant_nm_per_a: 0.0
    canopen_counts_per_rev: 0.0
    canopen_polarity: [1.0, 1.0]
    canopen_heartbeat_period_ms: 10
    canopen_heartbeat_timeout_s: 0.1
    canopen_pdo_timeout_s: 0.02
    canopen_sync_timeout_s: 0.02
    canopen_boot_timeout_s: 2.0
    canopen_sdo_timeout_s: 1.0
    diagnostics_period_s: 1.0
    loop_stats_window_s: 10.0
    realtime_priority: 0
    cpu_dma_latency_us: -1
    timing_trace_file: ""
