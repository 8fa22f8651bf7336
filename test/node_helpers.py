"""Helpers for the node tests: one executor, a probe node recording topics, spin-until."""
from __future__ import annotations

import time
from typing import Callable

from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy


class Probe(Node):
    """Subscribes to topics and keeps every message with its receive time (monotonic s)."""

    def __init__(self, context, name: str = "probe") -> None:
        super().__init__(name, context=context, start_parameter_services=False)
        self.msgs: dict[str, list] = {}
        self.subs = {}

    def listen(self, topic: str, msg_type, reliable: bool = True) -> None:
        self.msgs[topic] = []
        qos = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT)
        self.subs[topic] = self.create_subscription(
            msg_type, topic, lambda m, t=topic: self.msgs[t].append((time.monotonic(), m)), qos)

    def last(self, topic: str):
        return self.msgs[topic][-1][1] if self.msgs.get(topic) else None


def make_executor(context, *nodes) -> SingleThreadedExecutor:
    ex = SingleThreadedExecutor(context=context)
    for n in nodes:
        ex.add_node(n)
    return ex


def spin_until(ex, predicate: Callable[[], bool], timeout: float) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        ex.spin_once(timeout_sec=0.005)
    return predicate()


def spin_for(ex, seconds: float) -> None:
    spin_until(ex, lambda: False, seconds)


def catch_up(driver, timeout: float, now: Callable[[], float] = time.monotonic) -> float:
    """Spin ``driver`` (a LoopDriver) until every passed deadline of its loops has run; returns the
    instant (``now()``, the loops' clock) by which they had. AssertionError after ``timeout`` s."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        t = now()
        if min(lp.next_deadline for lp in driver.loops) > t:
            return t
        driver.spin_once(0.0)
    raise AssertionError(f"the loops did not catch up within {timeout} s")


def shutdown(ex, *nodes) -> None:
    ex.shutdown()
    for n in nodes:
        n.destroy_node()
