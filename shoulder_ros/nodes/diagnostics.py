"""Diagnostics of the nodes: DiagnosticStatus construction, the periodic publisher, throttled warnings."""
from __future__ import annotations

import math
import time
from typing import Any, Callable, Mapping

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.node import Node

from .contract import PUB_QOS, topic

__all__ = ["make_status", "DiagnosticsPublisher", "ThrottledLog"]


def make_status(name: str, level: int, message: str, values: Mapping[str, Any], hardware_id: str = "") -> DiagnosticStatus:
    """A DiagnosticStatus with its values stringified (floats with 6 significant digits)."""
    kv = []
    for k, v in values.items():
        s = f"{v:.6g}" if isinstance(v, float) else str(v)
        kv.append(KeyValue(key=str(k), value=s))
    return DiagnosticStatus(level=level if isinstance(level, bytes) else bytes([level]), name=name, message=message, hardware_id=hardware_id, values=kv)


class DiagnosticsPublisher:
    """Publishes ``diagnostics`` every ``period_s`` from ``collect() -> list[DiagnosticStatus]``."""

    def __init__(self, node: Node, collect: Callable[[], list[DiagnosticStatus]], period_s: float = 1.0) -> None:
        self._node = node
        self._collect = collect
        self.pub = node.create_publisher(DiagnosticArray, topic("diagnostics"), PUB_QOS)
        self.timer = node.create_timer(period_s, self.publish)

    def publish(self) -> None:
        msg = DiagnosticArray()
        msg.header.stamp = self._node.get_clock().now().to_msg()
        msg.status = self._collect()
        self.pub.publish(msg)


class ThrottledLog:
    """A warning at most every ``period_s`` (counting the suppressed ones)."""

    def __init__(self, node: Node, period_s: float = 1.0) -> None:
        self._node = node
        self._period = period_s
        self._last = -math.inf
        self.suppressed = 0

    def warn(self, text: str) -> None:
        now = time.monotonic()
        if now - self._last >= self._period:
            extra = f" ({self.suppressed} similar suppressed)" if self.suppressed else ""
            self._node.get_logger().warning(text + extra)
            self._last, self.suppressed = now, 0
        else:
            self.suppressed += 1

