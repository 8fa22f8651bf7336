"""Motor-driver backends that need rclpy, and the backend factory.

The interface is :class:`shoulder_ros.control.backend.MotorBackend` (write set-points, read raw
samples, close). :class:`SimTopicBackend` implements it over the hardware-level topics of
``msg_config/contract.yaml`` to the ``plant_sim`` node:

- publishes ``hw/current_setpoint`` (JointState, names motor_right, motor_left; effort = current
  set-point in A; position/velocity NaN) every tick and ``hw/enable`` (Bool) on change and at 10 Hz;
- subscribes ``hw/encoders`` (JointState: names motor_right, motor_left [, shoulder_pitch,
  shoulder_yaw]; position = raw counts; effort = measured current in A for the motors, NaN for the
  link encoders; header stamp = sample time).

A real drive protocol is another subclass of ``MotorBackend`` registered in :func:`make_backend`.
"""
from __future__ import annotations

import array
import math
import time

import numpy as np
from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool

from shoulder_ros.control.backend import EmulatorBackend, MotorBackend
from shoulder_ros.control.state_estimation import EncoderReading

from .common import LINK_JOINTS, LOOP_SUB_QOS, MOTOR_JOINTS, PUB_QOS, NameIndex, hw_topic, now_ns, set_stamp_ns, stamp_to_s

__all__ = ["SimTopicBackend", "make_backend", "encoders_to_reading"]

_NAN2 = [math.nan, math.nan]


def encoders_to_reading(msg: JointState, motor_index: NameIndex | None = None,
                        link_index: NameIndex | None = None) -> EncoderReading:
    """Parse an ``hw/encoders`` message (raises ValueError on a malformed one). The optional
    :class:`NameIndex` es (motor, link joints) cache the name lookups of a stream."""
    if len(msg.position) != len(msg.name):
        raise ValueError(f"hw/encoders with {len(msg.name)} names but {len(msg.position)} positions")
    motor_index = motor_index or NameIndex(MOTOR_JOINTS)
    link_index = link_index or NameIndex(LINK_JOINTS)
    try:
        motor = motor_index(msg, "position")
    except KeyError as exc:
        raise ValueError(f"hw/encoders without motor counts: names {list(msg.name)}") from exc
    cur = motor_index(msg, "effort") if len(msg.effort) == len(msg.name) else np.zeros(2)
    try:
        link = link_index(msg, "position")
    except KeyError:
        link = None
    return EncoderReading(stamp_to_s(msg.header.stamp), motor, cur, link)


class SimTopicBackend(MotorBackend):
    """Hardware topics to the plant_sim node."""

    name = "sim"

    def __init__(self, node: Node, enable_period_s: float = 0.1) -> None:
        self._node = node
        self._pub_set = node.create_publisher(JointState, hw_topic("hw/current_setpoint"), PUB_QOS)
        self._pub_en = node.create_publisher(Bool, hw_topic("hw/enable"), PUB_QOS)
        self._sub = node.create_subscription(JointState, hw_topic("hw/encoders"), self._on_encoders, LOOP_SUB_QOS)
        self._latest: EncoderReading | None = None
        self._enabled: bool | None = None
        self._last_en_pub = -math.inf
        self._enable_period_s = enable_period_s
        self.received = 0
        self.malformed = 0
        self._callback = None
        self._msg = JointState(name=list(MOTOR_JOINTS), position=list(_NAN2), velocity=list(_NAN2), effort=[0.0, 0.0])
        self._motor_index = NameIndex(MOTOR_JOINTS)
        self._link_index = NameIndex(LINK_JOINTS)

    def _on_encoders(self, msg: JointState) -> None:
        try:
            reading = encoders_to_reading(msg, self._motor_index, self._link_index)
        except (ValueError, IndexError):
            self.malformed += 1
            return
        self.received += 1
        if self._callback is not None:
            self._callback(reading)
        else:
            self._latest = reading

    def set_reading_callback(self, callback) -> bool:
        self._callback = callback
        return True

    def write(self, t_s: float, current_setpoint_a: np.ndarray, enabled: bool) -> None:
        m = self._msg
        set_stamp_ns(m.header.stamp, now_ns(self._node))
        m.effort = array.array("d", (current_setpoint_a[0], current_setpoint_a[1]))
        self._pub_set.publish(m)
        now = time.monotonic()
        if enabled != self._enabled or now - self._last_en_pub >= self._enable_period_s:
            self._pub_en.publish(Bool(data=bool(enabled)))
            self._enabled, self._last_en_pub = bool(enabled), now

    def read(self) -> EncoderReading | None:
        r, self._latest = self._latest, None
        return r

    def status(self) -> dict[str, str]:
        return {"hw_encoder_msgs": str(self.received), "hw_malformed_msgs": str(self.malformed),
                "plant_sim_subscribers": str(self._pub_set.get_subscription_count())}

    def close(self) -> None:
        """Zero current and disable, if the context still allows publishing (after SIGINT it does
        not; plant_sim's set-point timeout then zeroes the current)."""
        if not self._node.context.ok():
            return
        self._msg.effort = array.array("d", (0.0, 0.0))
        self._pub_set.publish(self._msg)
        self._pub_en.publish(Bool(data=False))


def make_backend(kind: str, node: Node, *, emulator_model: str = "full", emulator_seed: int = 0,
                 dt_s: float = 1e-3) -> MotorBackend:
    """Backend by name: ``sim`` (plant_sim over hardware topics) or ``emulator`` (in-process plant)."""
    if kind == "sim":
        return SimTopicBackend(node)
    if kind == "emulator":
        return EmulatorBackend(emulator_model, dt_s=dt_s, seed=emulator_seed)
    raise ValueError(f"unknown backend {kind!r}; known: sim, emulator")
