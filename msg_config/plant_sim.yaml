# Parameters of plant_sim: the plant model behind the hardware topics.
# Defaults of shoulder_ros/nodes/plant_sim.py DEFAULTS; `/**` matches any node name.
/**:
  ros__parameters:
    model: "nominal"
    seed: 0
    rate_hz: 1000.0
    realtime_factor: 1.0
    publish_clock: false
    loop_mode: "deadline"
    loop_max_catch_up: 5
    initial_pitch_deg: 0.0
    initial_yaw_deg: 0.0
    stamp_clock: "device"
    true_state_every: 10
    setpoint_timeout_s: 0.1
    max_catchup_steps: 3
    sync: "command"
    diagnostics_period_s: 1.0
    loop_stats_window_s: 10.0
    realtime_priority: 0
    cpu_dma_latency_us: -1
    timing_trace_file: ""
