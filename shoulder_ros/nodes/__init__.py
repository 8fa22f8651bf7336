"""Thin rclpy nodes of shoulder_ros (messages, parameters, timers, QoS, diagnostics; no physics)."""
