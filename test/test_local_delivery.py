"""In-process delivery of the loop topics (shoulder_ros/nodes/local_delivery.py).

Claims tested: each subscriber gets each message exactly once, in order, whether the topic is
delivered locally (only this process's registered subscribers) or through DDS (anyone else
subscribed), across the switch between the two; a callback's local publishes run after it
returns (no re-entry); a snapshot keeps the values of its publish; a publish from another thread
goes through DDS; and the lockstep stack cycles the same numbers with and without it (bit for bit:
local delivery changes how messages travel, never what the loop computes).
"""
import threading

import numpy as np
import pytest
import rclpy
from rclpy.context import Context
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState

from shoulder_ros.nodes.harness import NodeSpec, Stack
from shoulder_ros.nodes.local_delivery import JointStateSnapshot, LocalDelivery, loop_publisher, loop_subscription
from shoulder_ros.nodes.lockstep import LockstepStack

from node_helpers import make_executor, spin_until

pytestmark = pytest.mark.ros

QOS = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)


@pytest.fixture
def context(ros_domain_id):
    ctx = Context()
    rclpy.init(context=ctx, domain_id=ros_domain_id)
    yield ctx
    rclpy.try_shutdown(context=ctx)


def _msg(i: int) -> JointState:
    m = JointState(name=["motor_right", "motor_left"])
    m.header.stamp.sec, m.header.stamp.nanosec = 100 + i, i
    m.effort = [float(i), -float(i)]
    return m


def _publisher_and_subscriber(context, topic: str):
    """A loop publisher and a registered loop subscriber on ``topic`` in two nodes of ``context``
    (with a delivery attached); the subscriber's received effort[0] values in ``got``."""
    delivery = LocalDelivery.attach(context)
    a = Node(f"pub_{topic}", context=context)
    b = Node(f"sub_{topic}", context=context)
    got: list[int] = []
    loop_subscription(b, JointState, topic, lambda m: got.append(int(m.effort[0])), QOS)
    pub = loop_publisher(a, JointState, topic, QOS)
    return delivery, pub, got, make_executor(context, a, b)


def test_exactly_once_in_order_across_local_and_dds(context):
    delivery, pub, got, ex = _publisher_and_subscriber(context, "loop_topic")
    for i in range(5):  # only the registered subscriber: local, no DDS message
        pub.publish(_msg(i))
    assert got == [0, 1, 2, 3, 4]
    assert delivery.local_messages == 5 and delivery.dds_messages == 0
    # someone else subscribes (a probe, a recorder): DDS from then on, still once each
    outside = []
    c = Node("outside", context=context)
    c.create_subscription(JointState, "loop_topic", lambda m: outside.append(int(m.effort[0])), QOS)
    ex.add_node(c)
    assert spin_until(ex, lambda: pub.get_subscription_count() >= 2, 10.0)
    for i in range(5, 10):
        pub.publish(_msg(i))
    assert spin_until(ex, lambda: len(got) >= 10 and len(outside) >= 5, 10.0)
    assert delivery.dds_messages == 5
    # the outside subscriber leaves: local again
    c.destroy_node()
    assert spin_until(ex, lambda: pub.get_subscription_count() == 1, 10.0)
    for i in range(10, 13):
        pub.publish(_msg(i))
    spin_until(ex, lambda: False, 0.2)  # a DDS copy, if one were sent, would arrive meanwhile
    assert got == list(range(13)), got
    assert outside == list(range(5, 10))
    ex.shutdown()


def test_callback_publishes_run_after_it_returns_with_their_own_values(context):
    LocalDelivery.attach(context)
    a = Node("a", context=context)
    b = Node("b", context=context)
    d = LocalDelivery.of(context)
    events = []
    pub = loop_publisher(a, JointState, "t2", QOS)
    loop_subscription(b, JointState, "t2", lambda m: events.append(("got", m.header.stamp.sec, m.effort[0])), QOS)
    msg = _msg(1)

    def callback():  # one reused message published twice, mutated in between, as the nodes do
        pub.publish(msg)
        msg.header.stamp.sec = 7
        msg.effort = [2.0, -2.0]
        pub.publish(msg)
        events.append(("callback returns",))

    d.scoped(callback)()
    assert events == [("callback returns",), ("got", 101, 1.0), ("got", 7, 2.0)]


def test_snapshot_fields():
    m = _msg(3)
    s = JointStateSnapshot(m)
    m.header.stamp.sec = 0
    assert (s.header.stamp.sec, s.header.stamp.nanosec, list(s.effort), list(s.name)) == \
        (103, 3, [3.0, -3.0], ["motor_right", "motor_left"])


def test_other_thread_publishes_through_dds(context):
    delivery, pub, got, ex = _publisher_and_subscriber(context, "t3")
    th = threading.Thread(target=lambda: [pub.publish(_msg(i)) for i in range(3)])
    th.start()
    th.join()
    assert spin_until(ex, lambda: len(got) >= 3, 10.0)
    spin_until(ex, lambda: False, 0.1)
    assert got == [0, 1, 2] and delivery.dds_messages == 3 and delivery.local_messages == 0
    ex.shutdown()


def _lockstep_cycle_values(domain: int, local: bool, cycles: int = 400) -> tuple[np.ndarray, dict]:
    nodes = [NodeSpec("plant_sim", {"model": "nominal", "seed": 5, "sync": "lockstep", "loop_mode": "stepped"}),
             NodeSpec("motor_driver", {"backend": "sim", "loop_mode": "stepped"}),
             NodeSpec("joint_controller", {"loop_mode": "stepped", "experiment": "chirp_pitch",
                                           "excitation_duration_s": 0.4, "excitation_delay_s": 0.0})]
    rows = []
    with Stack(nodes, domain_id=domain, local_delivery=local) as stack:
        lock = LockstepStack(stack)
        drv, ctl = stack.nodes["motor_driver"], stack.nodes["joint_controller"]
        for _ in range(cycles):
            lock.step()
            fb = ctl.feedback
            rows.append([*drv.last_applied, *fb.motor_position_rad, *fb.motor_velocity_rad_s, *fb.link_position_rad])
        d = LocalDelivery.of(stack.context)
        stats = d.stats() if d is not None else {}
    return np.array(rows), stats


def test_lockstep_stack_same_numbers_with_and_without_local_delivery(ros_domain_id):
    local, stats = _lockstep_cycle_values(ros_domain_id, True)
    dds, no_stats = _lockstep_cycle_values(ros_domain_id, False)
    assert stats["local_messages"] > 3 * 400 and stats["dds_messages"] == 0, stats  # it was used
    assert no_stats == {}
    assert np.ptp(local[:, 2]) > 0.01  # the experiment moved the motor (not a test of equal zeros)
    assert np.array_equal(local, dds)
