"""The newest message of a fast topic, taken when a node needs it instead of a callback per message.

Kinematics and teleop_keyboard need the newest ``joint_states`` (1 kHz) a few hundred times a
second at most. A subscription callback per message costs the process one executor event each
(40 us of CPU for rclpy's EventsExecutor on this VM, ``benchmarks/ros_loop.py``): in the one-process
stack two such readers cost 8 % of the core the three 1 kHz loops share. :class:`LatestMessage`
keeps a KEEP_LAST 1 subscription that no executor dispatches (it belongs to a reader node of its
own, in the same context, never added to an executor): DDS overwrites the one-sample history as
messages arrive and :meth:`LatestMessage.take` takes the newest one, if a new one came, when asked.

Remapping: the topic is resolved by the owning node (its remaps and namespace) and the reader
subscribes to the resolved, absolute name.
"""
from __future__ import annotations

import itertools
import re
import time
from typing import Any

from rclpy.node import Node
from rclpy.qos import QoSProfile
from rclpy.serialization import deserialize_message

from .contract import LOOP_SUB_QOS
from .local_delivery import LocalDelivery, latest_slot

__all__ = ["LatestMessage", "reader_node"]

_ids = itertools.count()


def reader_node(owner: Node, name: str) -> Node:
    """A node beside ``owner`` (same context and namespace) to hold subscriptions that no executor
    dispatches, taken from by their owner (:class:`LatestMessage`, the recorder's drains): no
    global remaps (topics are resolved by ``owner``), no parameter services, no rosout."""
    return Node(name, namespace=owner.get_namespace(), context=owner.context, use_global_arguments=False,
                start_parameter_services=False, enable_rosout=False)


class LatestMessage:
    """The newest message on ``topic`` (resolved by ``node``), taken on demand.

    :meth:`take` returns the message that arrived since the previous call (decoded; the newest
    when several did: the history holds one) or None; :attr:`taken_mono_s` is the monotonic time
    of the last successful take (s), an upper bound of its arrival that is late by at most the
    interval between calls. :meth:`destroy` (also called by the owner's ``destroy_node``)
    removes the reader node.
    """

    def __init__(self, node: Node, msg_type: Any, topic: str, qos: QoSProfile = LOOP_SUB_QOS) -> None:
        self.msg_type = msg_type
        self.topic = node.resolve_topic_name(topic)
        slug = re.sub(r"[^A-Za-z0-9_]", "_", self.topic.strip("/")) or "topic"
        self._reader: Node | None = reader_node(node, f"{node.get_name()}_latest_{slug}_{next(_ids)}")
        # raw=True: the wire bytes, decoded only when taken (rclpy's conversion of each message
        # to a Python object is part of what a callback per message costs)
        self._sub = self._reader.create_subscription(msg_type, self.topic, _never_called, qos, raw=True)
        # with local delivery (one process, nodes/local_delivery.py) the newest local message is
        # written here instead (a snapshot, not an rclpy message); DDS still brings other processes'
        self._slot = latest_slot(self._reader, self.topic, msg_type)
        self.taken = 0
        self.taken_mono_s = -float("inf")

    def take(self) -> Any | None:
        """The message that arrived since the last call (the newest), or None."""
        if self._reader is None:
            return None
        if self._slot is not None:
            local = self._slot.take()
            if local is not None:
                self.taken += 1
                self.taken_mono_s = time.monotonic()
                return local
        with self._sub.handle:
            got = self._sub.handle.take_message(self.msg_type, True)
        if got is None:
            return None
        data = got[0]
        self.taken += 1
        self.taken_mono_s = time.monotonic()
        return deserialize_message(data, self.msg_type)

    def destroy(self) -> None:
        """Remove the reader node (idempotent)."""
        if self._reader is not None:
            reader, self._reader = self._reader, None
            delivery = LocalDelivery.of(reader.context)
            if delivery is not None:
                delivery.forget(reader)
            reader.destroy_node()


def _never_called(_msg: Any) -> None:
    """The reader's callback: no executor dispatches the reader node."""
