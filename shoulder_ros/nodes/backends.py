"""The motor-driver backend that needs rclpy: ``sim``, the hardware topics to ``plant_sim``.

The interface is :class:`shoulder_ros.control.backend.MotorBackend` (lifecycle, named command and
state interfaces; found by name through the ``shoulder_ros.backends`` entry points, this one as
``sim = shoulder_ros.nodes.backends:make_sim_backend``). :class:`SimTopicBackend` implements it
over the hardware-level topics of ``msg_config/contract.yaml``:

- publishes ``hw/current_setpoint`` (JointState, names motor_right, motor_left; effort = current
  set-point in A; position/velocity NaN) every tick and ``hw/enable`` (Bool) on change and at 10 Hz;
- subscribes ``hw/encoders`` (JointState: names motor_right, motor_left [, shoulder_pitch,
  shoulder_yaw]; position = raw counts; effort = measured current in A for the motors, NaN for the
  link encoders; header stamp = sample time on the device clock).

Device time: plant_sim runs the step of a set-point from its newest state, whose sample was the
newest ``hw/encoders``; so :meth:`SimTopicBackend.device_time_s` is the stamp of the newest sample
(a set-point written while the device stalls is latched for its next step, from the same state).
A real drive protocol is another subclass of ``MotorBackend`` with its own entry point.
"""
from __future__ import annotations

import array
import math
import time

from typing import Any, Mapping

import numpy as np
from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool

from shoulder_ros.control.backend import MotorBackend
from shoulder_ros.control.state_estimation import EncoderReading

from .contract import LINK_JOINTS, LOOP_SUB_QOS, MOTOR_JOINTS, PUB_QOS, NameIndex, hw_topic, set_stamp_ns, stamp_to_s
from .local_delivery import loop_publisher, loop_subscription
from .loop import now_ns

__all__ = ["SimTopicBackend", "make_sim_backend", "encoders_to_reading"]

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
    st = msg.header.stamp
    return EncoderReading(stamp_to_s(st), motor, cur, link, st.sec * 1_000_000_000 + st.nanosec)


class SimTopicBackend(MotorBackend):
    """Hardware topics to the plant_sim node."""

    name = "sim"

    def __init__(self, node: Node, enable_period_s: float = 0.1) -> None:
        super().__init__()
        self._node = node
        # the enable state and the set-points through the same delivery (local in one process, see
        # nodes/local_delivery.py), so the enable still reaches the device before the set-point
        self._pub_set = loop_publisher(node, JointState, hw_topic("hw/current_setpoint"), PUB_QOS)
        self._pub_en = loop_publisher(node, Bool, hw_topic("hw/enable"), PUB_QOS)
        self._sub = loop_subscription(node, JointState, hw_topic("hw/encoders"), self._on_encoders, LOOP_SUB_QOS)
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
        self._last_stamp_ns: int | None = None

    def _on_encoders(self, msg: JointState) -> None:
        try:
            reading = encoders_to_reading(msg, self._motor_index, self._link_index)
        except (ValueError, IndexError):
            self.malformed += 1
            return
        self.received += 1
        self._last_stamp_ns = reading.stamp_ns
        if self._callback is not None:
            self._callback(reading)
        else:
            self._latest = reading

    def set_reading_callback(self, callback) -> bool:
        self._callback = callback
        return True

    def on_write(self, current_setpoint_a: np.ndarray, enabled: bool) -> None:
        if not self._node.context.ok():  # after SIGINT: plant_sim's set-point timeout zeroes the current
            return
        now = time.monotonic()  # the enable state first: a set-point must not reach a device still disabled
        if enabled != self._enabled or now - self._last_en_pub >= self._enable_period_s:
            self._pub_en.publish(Bool(data=bool(enabled)))
            self._enabled, self._last_en_pub = bool(enabled), now
        m = self._msg
        set_stamp_ns(m.header.stamp, now_ns(self._node))
        m.effort = array.array("d", (current_setpoint_a[0], current_setpoint_a[1]))
        self._pub_set.publish(m)

    def device_time_ns(self) -> int | None:
        return self._last_stamp_ns

    def read(self) -> EncoderReading | None:
        r, self._latest = self._latest, None
        return r

    def status(self) -> dict[str, str]:
        out = super().status()
        out.update({"hw_encoder_msgs": str(self.received), "hw_malformed_msgs": str(self.malformed),
                    "plant_sim_subscribers": str(self._pub_set.get_subscription_count())})
        return out


def make_sim_backend(options: Mapping[str, Any], node: Any = None) -> SimTopicBackend:
    """Entry point ``sim``: needs the driver's rclpy node."""
    if node is None:
        raise ValueError("the sim backend talks to plant_sim over topics: it needs the driver's rclpy node")
    return SimTopicBackend(node)
