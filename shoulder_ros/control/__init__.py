"""Control layer: safety, joint PD, resolved-rate teleop, excitation, state estimation (no rclpy)."""
