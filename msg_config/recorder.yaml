# Parameters of recorder: contract topics -> a rosbag2 bag (wire bytes with their receive times).
# Defaults of shoulder_ros/nodes/recorder.py (declared in Recorder.__init__); `/**` matches any node name.
/**:
  ros__parameters:
    output: ""  # bag directory to create; "" = ./bags/shoulder_<YYYYmmdd_HHMMSS>
    storage: "sqlite3"  # sqlite3 | mcap
    topics: [joint_states, motor_driver/applied, plant_sim/applied, motor_commands, joint_command, diagnostics]  # contract.yaml record
    qos_depth: 1000
    reliability: "reliable"  # reliable | best_effort
    realtime_priority: 0  # 1-99: SCHED_FIFO for the process (the loops' priority); 0 = off
    drain_period_s: 0.02  # > 0: a timer takes the queued messages in batches each period; 0 = a callback per message
