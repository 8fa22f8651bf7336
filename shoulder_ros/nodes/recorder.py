"""Recorder node: writes the exact wire bytes of the contract topics to a rosbag2 bag.

Parameters:
    output (string): bag directory to create; default ``./bags/shoulder_<YYYYmmdd_HHMMSS>``.
    storage (string): ``sqlite3`` or ``mcap``.
    topics (string[]): topics to record; default the ``record:`` list of msg_config/contract.yaml.
        Each topic's type comes from the contract (``topics:`` or ``hardware_topics:``).
    qos_depth (int): subscription queue depth (default 1000, enough for 1 kHz topics).
    reliability (string): ``reliable`` (default) or ``best_effort``.
    drain_period_s (float): > 0 (default 0.02): the subscriptions belong to a reader node that no
        executor dispatches, and a timer takes every queued message each period (batches of ~20 per
        topic at 1 kHz); 0: a callback per message, as ``ros2 bag record`` does. Why: an executor
        event costs 40 us of CPU per message here (rclpy's EventsExecutor), a take 2-5 us, and on
        a loaded machine beside the 1 kHz loops the recorder got too little CPU for 3,000 events a
        second (issue 10: 1,387 of ~25,700 device reports lost in a live proof); the queues (the
        subscription's ``qos_depth`` and the publishers' 1 s) hold the messages between drains.
    realtime_priority (int): 0 (default) leaves the scheduling alone; 1-99 puts every thread of the
        process under SCHED_FIFO (:func:`shoulder_ros.nodes.realtime.configure_realtime`, as the
        loop nodes' parameter). Give it the loops' priority. Why: the publishers keep the last
        second of messages (``PUB_QOS``, depth 1000) for a reliable reader, so a recorder that does
        not get the CPU for longer loses messages whatever its own queue depth. Beside two CPU hogs
        and the loops at SCHED_FIFO 50 a SCHED_OTHER recorder wrote 3,564 of the driver's 25,632
        ``joint_states`` (publishers keeping 10), and one at FIFO 40 stalled for 8.5 s while the
        FIFO tasks ran into the kernel's real-time budget (the plant's 50 ms stall each second,
        RT throttling's signature) and lost 541-1,977 device reports (2 of 2 payload live proofs);
        at FIFO 50 no run was refused for lost reports (5 of 5; none lost in the one checked). Its drains (every ``drain_period_s``, ~0.1 ms of work)
        delay a loop on the same core by at most that.

Subscriptions are ``raw=True`` (no deserialisation, and none of rclpy's re-serialisation problems
with empty float64[] arrays); each message is written with its receive time: the middleware's
reception stamp (system clock, ns) when the node clock is the system clock, else the node clock
when the message is taken (``use_sim_time``).
``diagnostics`` (diagnostic_msgs/DiagnosticArray) carries the per-topic counts at 1 Hz. The bag is
flushed and closed in :meth:`Recorder.destroy_node` (idempotent), which ``main`` (the common
``run_node``) always reaches on SIGINT, SIGTERM or shutdown, with exit code 0; before closing, every
message still queued on the subscriptions is taken and written (:meth:`Recorder.drain`), so each
topic ends where its publisher stopped, not where a busy executor had got to.
"""
from __future__ import annotations

import importlib
import sys
import time
from pathlib import Path
from typing import Any

from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy, HistoryPolicy

from shoulder_ros.io.bag_io import BagWriter
from shoulder_ros.model.yamlio import safe_load_file
from shoulder_ros.nodes.shutdown import run_node

__all__ = ["Recorder", "main", "load_contract", "message_class"]


def _contract_path() -> Path:
    here = Path(__file__).resolve().parents[2] / "msg_config" / "contract.yaml"
    if here.exists():
        return here
    from ament_index_python.packages import get_package_share_directory  # installed package

    return Path(get_package_share_directory("shoulder_ros")) / "msg_config" / "contract.yaml"


def load_contract() -> dict[str, Any]:
    """The topic contract (msg_config/contract.yaml) as a dict."""
    return safe_load_file(str(_contract_path()))


def message_class(type_name: str):
    """Python message class for ``pkg/msg/Type``."""
    pkg, kind, cls = type_name.split("/")
    return getattr(importlib.import_module(f"{pkg}.{kind}"), cls)


class Recorder(Node):
    """Record contract topics to a bag (see module docstring for parameters)."""

    def __init__(self, *, context=None, parameter_overrides=None, node_name: str = "recorder", **kwargs):
        super().__init__(node_name, context=context, parameter_overrides=parameter_overrides, **kwargs)
        contract = load_contract()
        types = {**{k: v["type"] for k, v in contract.get("topics", {}).items()},
                 **{k: v["type"] for k, v in contract.get("hardware_topics", {}).items()}}
        self.declare_parameter("output", "")
        self.declare_parameter("storage", "sqlite3")
        self.declare_parameter("topics", list(contract.get("record", [])))
        self.declare_parameter("qos_depth", 1000)
        self.declare_parameter("reliability", "reliable")
        self.declare_parameter("realtime_priority", 0)
        self.declare_parameter("drain_period_s", 0.02)
        self.drain_period_s = float(self.get_parameter("drain_period_s").value)
        if not (self.drain_period_s >= 0.0 and self.drain_period_s < 1.0):
            raise ValueError(f"drain_period_s must be in [0, 1) s, not {self.drain_period_s}")
        output = self.get_parameter("output").value or str(
            Path("bags") / time.strftime("shoulder_%Y%m%d_%H%M%S"))
        storage = self.get_parameter("storage").value
        topics = [t.lstrip("/") for t in self.get_parameter("topics").value]
        rel = self.get_parameter("reliability").value
        if rel not in ("reliable", "best_effort"):
            raise ValueError(f"reliability must be 'reliable' or 'best_effort', not {rel!r}")
        unknown = [t for t in topics if t not in types]
        if unknown:
            raise ValueError(f"topics not in the contract (no type known): {unknown}")
        qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=int(self.get_parameter("qos_depth").value),
                         reliability=ReliabilityPolicy.RELIABLE if rel == "reliable" else ReliabilityPolicy.BEST_EFFORT)
        self.output_path = Path(output)
        self._writer = BagWriter(self.output_path, storage).open()
        self._counts: dict[str, int] = {}
        self._topic_names: dict[str, str] = {}
        self._subs: dict[str, Any] = {}
        self._reader: Node | None = None
        if self.drain_period_s > 0:  # subscriptions no executor dispatches, drained by a timer
            from .latest import reader_node

            self._reader = reader_node(self, f"{self.get_name()}_reader")
        for topic in topics:
            if self._reader is not None:
                resolved = self.resolve_topic_name(topic)  # this node's namespace and remaps
                sub = self._reader.create_subscription(message_class(types[topic]), resolved, _never_called, qos, raw=True)
            else:
                def callback(data: bytes, _topic: str = topic) -> None:
                    self._on_message(_topic, data)

                sub = self.create_subscription(message_class(types[topic]), topic, callback, qos, raw=True)
            self._subs[topic] = sub
            resolved = sub.topic_name  # fully qualified, after namespace and remapping
            self._topic_names[topic] = resolved
            self._writer.add_topic(resolved, types[topic])
            self._counts[topic] = 0
        from .loop import follows_ros_time

        self._system_clock = not follows_ros_time(self)
        self.drains = 0  # timer drains run
        self.max_batch = 0  # most messages one drain took
        if self._reader is not None:
            self._drain_timer = self.create_timer(self.drain_period_s, self._drain_tick)
        from diagnostic_msgs.msg import DiagnosticArray

        from .realtime import configure_realtime

        self.realtime_setup, self._realtime = configure_realtime(self, int(self.get_parameter("realtime_priority").value))
        self._diag_pub = self.create_publisher(DiagnosticArray, "diagnostics", 10)
        self._diag_timer = self.create_timer(1.0, self._publish_diagnostics)
        self._closed = False
        self.drained = 0  # messages taken by drain() at close
        self.get_logger().info(f"recording {topics} to {self.output_path} ({storage})")

    # ------------------------------------------------------------------------------------------
    @property
    def counts(self) -> dict[str, int]:
        """Messages written per topic (topic names as in the ``topics`` parameter)."""
        return dict(self._counts)

    def _on_message(self, topic: str, data: bytes, received_ns: int | None = None) -> None:
        if self._closed:
            return
        t_ns = received_ns if received_ns and self._system_clock else self.get_clock().now().nanoseconds
        self._writer.write_raw(self._topic_names[topic], t_ns, data)
        self._counts[topic] += 1

    def _drain_tick(self) -> None:
        n = self.drain()
        self.drains += 1
        self.max_batch = max(self.max_batch, n)

    def _publish_diagnostics(self) -> None:
        from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue

        arr = DiagnosticArray()
        arr.header.stamp = self.get_clock().now().to_msg()
        st = DiagnosticStatus(level=DiagnosticStatus.OK, name=f"{self.get_name()}: recorder",
                              message=f"recording to {self.output_path}", hardware_id="")
        st.values = [KeyValue(key=t, value=str(n)) for t, n in self._counts.items()]
        st.values.append(KeyValue(key="output", value=str(self.output_path)))
        st.values.append(KeyValue(key="realtime_setup", value=self.realtime_setup))
        st.values.append(KeyValue(key="drain_period_s", value=str(self.drain_period_s)))
        st.values.append(KeyValue(key="max_batch", value=str(self.max_batch)))
        arr.status = [st]
        self._diag_pub.publish(arr)

    def drain(self) -> int:
        """Write every message queued on the subscriptions (received by the middleware, not yet
        taken); returns how many. The drain timer's work (``drain_period_s`` > 0), and at close
        what is left in either mode. A busy executor runs
        seconds behind the publishers (the one-process stack on a loaded machine: 0.1-1.3 s), and
        by different amounts per topic, so a bag closed without this lost each topic's last
        backlog: its topics ended at different device times (issue 10, one clock per recording)."""
        n = 0
        for topic, sub in self._subs.items():
            while True:
                try:
                    with sub.handle:
                        taken = sub.handle.take_message(sub.msg_type, True)
                except Exception:  # noqa: BLE001 - subscription or context already gone: nothing to take
                    break
                if taken is None:
                    break
                self._on_message(topic, taken[0], taken[1].get("received_timestamp") if len(taken) > 1 else None)
                n += 1
        return n

    def close_bag(self) -> None:
        """Take what is still queued (:meth:`drain`), then flush and close the bag (idempotent)."""
        if not self._closed:
            self.drained = self.drain()
            self._closed = True
            self._writer.close()
            text = f"closed {self.output_path}: {self._counts} ({self.drained} taken at close)"
            if self.context.ok():
                self.get_logger().info(text)
            else:  # after shutdown rosout is gone
                print(f"[recorder] {text}", file=sys.stderr)

    def destroy_node(self) -> None:
        try:
            self.close_bag()
        finally:
            if self._reader is not None:
                reader, self._reader = self._reader, None
                reader.destroy_node()
            from .realtime import release_realtime

            release_realtime(self._realtime)  # the process's scheduling as before (the last grant)
            super().destroy_node()


def _never_called(_data: bytes) -> None:
    """The reader node's callback: no executor dispatches it (the drain timer takes the messages)."""


def main(args: list[str] | None = None) -> None:
    """Console entry point: ``recorder --ros-args -p output:=bags/run1 -p storage:=mcap``.

    Spun like every node process (:func:`~shoulder_ros.nodes.shutdown.run_node`): a ``spin_once``
    loop that ends when SIGINT/SIGTERM shuts the context down, where an exception from a callback
    or wait interrupted by that shutdown is the shutdown, not an error (``rclpy.spin`` raised
    ``RCLError`` then, exit code 1). ``run_node`` then destroys the node, which closes the bag."""
    run_node(Recorder, args)


if __name__ == "__main__":
    main()
