"""LatestMessage: the newest sample of a topic, taken on demand (nodes/latest.py)."""
from __future__ import annotations

import time

from rclpy.node import Node
from sensor_msgs.msg import JointState

from shoulder_ros.nodes.contract import PUB_QOS
from shoulder_ros.nodes.latest import LatestMessage


def _wait_take(lm: LatestMessage, timeout_s: float = 5.0):
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        m = lm.take()
        if m is not None:
            return m
        time.sleep(0.005)
    return None


def test_newest_only_none_when_nothing_new_remapped_and_destroyed(ros_context):
    owner = Node("latest_owner", context=ros_context, cli_args=["--ros-args", "-r", "joint_states:=/elsewhere"])
    pub_node = Node("latest_pub", context=ros_context)
    lm = LatestMessage(owner, JointState, "joint_states")
    try:
        assert lm.topic == "/elsewhere"  # resolved by the owner's remap
        pub = pub_node.create_publisher(JointState, "/elsewhere", PUB_QOS)
        end = time.monotonic() + 5.0
        while pub.get_subscription_count() < 1 and time.monotonic() < end:
            time.sleep(0.01)
        assert pub.get_subscription_count() == 1
        assert lm.take() is None  # nothing published yet
        pub.publish(JointState(name=["a"], position=[-1.0]))
        assert list(_wait_take(lm).position) == [-1.0]
        for k in range(5):  # five before the next take: only the newest is kept (depth 1)
            pub.publish(JointState(name=["a"], position=[float(k)]))
        time.sleep(0.2)
        t0 = time.monotonic()
        m = lm.take()
        assert m is not None and list(m.position) == [4.0] and lm.taken_mono_s >= t0
        assert lm.take() is None  # nothing new since
        assert lm.taken == 2
        names = owner.get_node_names()
        assert any(n.startswith("latest_owner_latest_elsewhere") for n in names), names
    finally:
        lm.destroy()
        lm.destroy()  # idempotent
        assert lm.take() is None
        owner.destroy_node()
        pub_node.destroy_node()
