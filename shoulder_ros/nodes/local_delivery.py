"""In-process delivery of the loop topics between nodes of one process (rclcpp's intra-process
communication, for rclpy, which has none).

In the one-process stack every message between the three 1 kHz loops went through DDS: the
publisher serialised it, Fast DDS handed it to the reader in the same participant and the
EventsExecutor took, deserialised and dispatched it. That cost the process 50-80 us of CPU per
message (``benchmarks/ros_loop.py``'s micro-measurement: one publisher and one subscriber in one
EventsExecutor at 1 kHz, process CPU per message with and without the subscriber), four messages
per cycle of a loop whose whole budget is 1 ms, so on a loaded 2-core machine the stack could not
keep 1 kHz (issue 10, point 4).

:class:`LocalDelivery` is attached to an rclpy ``Context`` by whoever composes nodes in one
process (:class:`~shoulder_ros.nodes.harness.Stack` ``one_process``, the benchmark's one-process
child); nodes created in that context publish and subscribe the loop topics through it
(:func:`loop_publisher`, :func:`loop_subscription`, :func:`latest_slot`); without it (a node
process, a test's own context) they are plain rclpy publishers and subscriptions.

Rules, per topic (resolved name), decided at every publish:

- **Local** when every subscriber DDS knows of the topic is one of this process's registered
  ones (``publisher.get_subscription_count()`` <= registered, 1 us): the message is not handed
  to DDS; a snapshot of it (header stamp copied, fields referenced: the nodes assign new arrays
  to their reused messages, never mutate them) is queued for each registered callback and written
  to each registered latest slot. Nobody subscribed at all: nothing is done (a publish DDS would
  have converted and dropped).
- **DDS** as soon as anyone else subscribes (a recorder, ``ros2 topic echo``, a test probe, a
  node in another process): the message goes to DDS only, and the registered subscribers get it
  from DDS as before; so each subscriber gets each message exactly once in either mode, and a
  recording sees everything. Messages from publishers in other processes always come through DDS
  (nothing local is published to DDS in local mode, so a DDS message is never a copy).
- A publish from another thread than the one that attached the delivery (a loop thread, a drive
  backend's own thread) goes to DDS: the queue is served by one thread only.

Order: the queue is served first in, first out, at the outermost callback boundary: after the
tick or callback whose publish queued it returns (:meth:`LocalDelivery.scoped`, applied by
:class:`~shoulder_ros.nodes.loop_node.LoopNode` to its ticks and guarded callbacks), or at once
when published outside any (a test calling a node method). So a callback never runs inside
another node's callback (no re-entry into a node half way through its update) and each node's
CPU accounting stays its own. One tick of the controller thus runs the whole cycle in one round:
command -> driver -> set-point -> plant step -> sample -> driver -> joint_states -> controller.

Differences from DDS delivery: KEEP_LAST 1 subscribers get every message of a burst (the queue
is drained at once, so there is no backlog to drop); a delivered message is a
:class:`JointStateSnapshot` / :class:`BoolSnapshot` (the fields the nodes read; not an rclpy
message: assign its stamp field by field). QoS matching is not checked for local subscribers (the
loop topics use compatible profiles by design, ``msg_config/contract.yaml``). The mode is per
topic: when an outside subscriber listens to ``hw/enable`` but not to ``hw/current_setpoint``, a
set-point published right after an enable change can reach plant_sim before the enable (one step
under the old state; the enable is republished at 10 Hz).
"""
from __future__ import annotations

import collections
import threading
from typing import Any, Callable

from rclpy.node import Node
from rclpy.qos import QoSProfile
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool

__all__ = ["LocalDelivery", "JointStateSnapshot", "BoolSnapshot", "loop_publisher", "loop_subscription",
           "latest_slot", "copy_stamp"]

_ATTR = "_shoulder_ros_local_delivery"


class _Stamp:
    __slots__ = ("sec", "nanosec")

    def __init__(self, sec: int, nanosec: int) -> None:
        self.sec = sec
        self.nanosec = nanosec


class _Header:
    __slots__ = ("stamp", "frame_id")

    def __init__(self, stamp: _Stamp, frame_id: str) -> None:
        self.stamp = stamp
        self.frame_id = frame_id


class JointStateSnapshot:
    """A sensor_msgs/JointState as it was when published (header stamp copied; name, position,
    velocity, effort the sequences the message held then)."""

    __slots__ = ("header", "name", "position", "velocity", "effort")

    def __init__(self, msg: Any) -> None:
        h = msg.header
        st = h.stamp
        self.header = _Header(_Stamp(st.sec, st.nanosec), h.frame_id)
        self.name = msg.name
        self.position = msg.position
        self.velocity = msg.velocity
        self.effort = msg.effort


class BoolSnapshot:
    """A std_msgs/Bool as it was when published."""

    __slots__ = ("data",)

    def __init__(self, msg: Any) -> None:
        self.data = bool(msg.data)


_SNAPSHOTS: dict[type, Callable[[Any], Any]] = {JointState: JointStateSnapshot, Bool: BoolSnapshot}


def copy_stamp(dst, src) -> None:
    """Copy a header stamp (an rclpy Time or a snapshot's) into an rclpy Time field in place."""
    dst.sec, dst.nanosec = src.sec, src.nanosec


class LatestSlot:
    """The newest message delivered locally to a take-on-demand reader
    (:class:`~shoulder_ros.nodes.latest.LatestMessage`); None when none came since the last take."""

    __slots__ = ("msg",)

    def __init__(self) -> None:
        self.msg: Any = None

    def take(self) -> Any:
        m, self.msg = self.msg, None
        return m


class LocalDelivery:
    """The in-process delivery of one rclpy context (see the module docstring)."""

    def __init__(self) -> None:
        self.owner_thread = threading.get_ident()
        self._callbacks: dict[str, list[Callable[[Any], Any]]] = {}
        self._slots: dict[str, list[LatestSlot]] = {}
        self._registered: dict[str, int] = {}  # topic -> local DDS subscriptions (callbacks + slots)
        self._by_node: dict[int, list[tuple[str, Any]]] = {}
        self._queue: collections.deque = collections.deque()
        self._depth = 0
        self._draining = False
        #: messages delivered locally / published to DDS by loop publishers / dropped (no subscriber)
        self.local_messages = 0
        self.dds_messages = 0
        self.unsubscribed_messages = 0

    # --- attaching -------------------------------------------------------------------------------
    @staticmethod
    def attach(context) -> "LocalDelivery":
        """Attach a delivery to ``context`` (idempotent); nodes created in it afterwards use it.
        The calling thread is the one that serves the queue."""
        d = getattr(context, _ATTR, None)
        if d is None:
            d = LocalDelivery()
            setattr(context, _ATTR, d)
        return d

    @staticmethod
    def of(context) -> "LocalDelivery | None":
        """The delivery attached to ``context``, or None."""
        return getattr(context, _ATTR, None)

    # --- registration ----------------------------------------------------------------------------
    def _register(self, node: Node, topic: str, kind: str, item: Any) -> None:
        table = self._callbacks if kind == "callback" else self._slots
        table.setdefault(topic, []).append(item)
        self._registered[topic] = self._registered.get(topic, 0) + 1
        self._by_node.setdefault(id(node), []).append((topic, item))

    def forget(self, node: Node) -> None:
        """Remove ``node``'s local subscribers (its ``destroy_node``)."""
        for topic, item in self._by_node.pop(id(node), []):
            for table in (self._callbacks, self._slots):
                lst = table.get(topic)
                if lst is not None and item in lst:
                    lst.remove(item)
                    self._registered[topic] -= 1

    # --- delivery --------------------------------------------------------------------------------
    def post(self, topic: str, snapshot: Any) -> None:
        """Deliver ``snapshot`` to the local subscribers of ``topic`` (queued; served now when
        outside any callback)."""
        for slot in self._slots.get(topic, ()):
            slot.msg = snapshot
        cbs = self._callbacks.get(topic)
        if cbs:
            q = self._queue
            for cb in cbs:
                q.append((cb, snapshot))
            if not self._depth:
                self.drain()
        self.local_messages += 1

    def drain(self) -> None:
        """Run the queued deliveries, first in, first out (those they queue included)."""
        if self._draining:
            return
        self._draining = True
        q = self._queue
        try:
            while q:
                cb, m = q.popleft()
                cb(m)
        finally:
            self._draining = False

    def scoped(self, fn: Callable[..., Any]) -> Callable[..., Any]:
        """``fn`` as a callback boundary: what it publishes locally runs after it returns."""
        owner = self.owner_thread
        get_ident = threading.get_ident

        def boundary(*args: Any) -> Any:
            if get_ident() != owner:
                return fn(*args)
            self._depth += 1
            try:
                return fn(*args)
            finally:
                self._depth -= 1
                if not self._depth and self._queue:
                    self.drain()
        return boundary

    def stats(self) -> dict[str, int]:
        return {"local_messages": self.local_messages, "dds_messages": self.dds_messages,
                "unsubscribed_messages": self.unsubscribed_messages}


class LoopPublisher:
    """A publisher of a loop topic: local delivery while only this process's registered
    subscribers listen, DDS otherwise (see the module docstring). Other attributes are the rclpy
    publisher's."""

    def __init__(self, delivery: LocalDelivery, publisher: Any, topic: str, snapshot: Callable[[Any], Any]) -> None:
        self._delivery = delivery
        self._pub = publisher
        self.resolved_topic = topic
        self._snapshot = snapshot
        self._count = publisher.get_subscription_count

    def publish(self, msg: Any) -> None:
        d = self._delivery
        n_local = d._registered.get(self.resolved_topic, 0)
        if threading.get_ident() != d.owner_thread or self._count() > n_local:
            d.dds_messages += 1
            self._pub.publish(msg)
            return
        if not n_local:
            d.unsubscribed_messages += 1
            return
        d.post(self.resolved_topic, self._snapshot(msg))

    def __getattr__(self, name: str) -> Any:
        return getattr(self._pub, name)


def loop_publisher(node: Node, msg_type: Any, topic: str, qos: QoSProfile):
    """``node.create_publisher``, through the context's :class:`LocalDelivery` when it has one
    (and the type a snapshot is known for: JointState, Bool)."""
    pub = node.create_publisher(msg_type, topic, qos)
    d = LocalDelivery.of(node.context)
    snap = _SNAPSHOTS.get(msg_type)
    if d is None or snap is None:
        return pub
    return LoopPublisher(d, pub, node.resolve_topic_name(topic), snap)


def loop_subscription(node: Node, msg_type: Any, topic: str, callback: Callable[[Any], Any], qos: QoSProfile):
    """``node.create_subscription``, also registered for local delivery when the context has a
    :class:`LocalDelivery` (the callback then gets snapshots from local publishers, messages from
    DDS otherwise)."""
    sub = node.create_subscription(msg_type, topic, callback, qos)
    d = LocalDelivery.of(node.context)
    if d is not None and msg_type in _SNAPSHOTS:
        d._register(node, node.resolve_topic_name(topic), "callback", callback)
    return sub


def latest_slot(owner: Node, resolved_topic: str, msg_type: Any) -> LatestSlot | None:
    """A latest slot of ``resolved_topic`` for ``owner`` when its context has a delivery, else None."""
    d = LocalDelivery.of(owner.context)
    if d is None or msg_type not in _SNAPSHOTS:
        return None
    slot = LatestSlot()
    d._register(owner, resolved_topic, "slot", slot)
    return slot
