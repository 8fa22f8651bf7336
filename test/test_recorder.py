"""Recorder node: every published message ends up in the bag, in-process and after SIGINT."""
from __future__ import annotations

import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from shoulder_ros.io.bag_io import joint_state_table, read_bag, recording_from_bag

pytestmark = pytest.mark.ros

JOINTS = ["shoulder_pitch", "shoulder_yaw", "motor_right", "motor_left"]
MOTORS = ["motor_right", "motor_left"]


def _spin_until(executor, predicate, timeout):
    deadline = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > deadline:
            return False
        executor.spin_once(timeout_sec=0.01)
    return True


def _joint_state(names, i, stamp_ns):
    from sensor_msgs.msg import JointState

    from shoulder_ros.nodes.contract import set_stamp_ns

    m = JointState()
    set_stamp_ns(m.header.stamp, stamp_ns)
    m.name = list(names)
    m.position = [float(i + k) for k in range(len(names))]
    m.velocity = [0.5 * i] * len(names)
    m.effort = [-0.25 * i] * len(names)
    return m


def _publish_at_rate(executor, node, pubs, n, rate_hz):
    """Publish n messages on each (publisher, names), paced at rate_hz on absolute deadlines.

    Header stamps lie on an exact synthetic grid t0 + i T (ns; T = 1/rate_hz, t0 the node clock
    at the start), so what the analysis reader derives from the stamps does not depend on how the
    publishing loop was scheduled. Returns (t0_ns, period_ns, the node clock (ns) just before each
    publish): a message cannot be received before it was sent."""
    period = 1.0 / rate_hz
    period_ns = round(1e9 / rate_hz)
    t0_ns = node.get_clock().now().nanoseconds
    sent_ns = []
    start = time.monotonic()
    for i in range(n):
        while (wait := start + i * period - time.monotonic()) > 0:
            executor.spin_once(timeout_sec=min(wait, 0.002))
        sent_ns.append(node.get_clock().now().nanoseconds)
        for pub, names in pubs:
            pub.publish(_joint_state(names, i, t0_ns + i * period_ns))
    return t0_ns, period_ns, np.array(sent_ns, dtype=np.int64)


@pytest.mark.parametrize("storage,drain_period_s", [("sqlite3", 0.02), ("mcap", 0.02), ("sqlite3", 0.0)],
                         ids=["sqlite3-drained", "mcap-drained", "sqlite3-callbacks"])
def test_recorder_in_process(ros_context, tmp_path, storage, drain_period_s):
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from rclpy.parameter import Parameter
    from rclpy.qos import QoSProfile
    from sensor_msgs.msg import JointState

    from shoulder_ros.nodes.recorder import Recorder

    out = tmp_path / f"bag_{storage}"
    rec = Recorder(context=ros_context, parameter_overrides=[
        Parameter("output", value=str(out)), Parameter("storage", value=storage),
        Parameter("topics", value=["joint_states", "motor_driver/applied"]),
        Parameter("drain_period_s", value=drain_period_s)])
    assert (len(list(rec.subscriptions)) == 0) == (drain_period_s > 0)  # drained: the reader node's, no executor's
    pub_node = Node("test_publisher", context=ros_context)
    qos = QoSProfile(depth=1000)
    js_pub = pub_node.create_publisher(JointState, "joint_states", qos)
    ap_pub = pub_node.create_publisher(JointState, "motor_driver/applied", qos)
    ex = SingleThreadedExecutor(context=ros_context)
    ex.add_node(rec)
    ex.add_node(pub_node)
    try:
        assert _spin_until(ex, lambda: js_pub.get_subscription_count() >= 1 and ap_pub.get_subscription_count() >= 1
                           and all(s.get_publisher_count() >= 1 for s in rec._subs.values()), 30.0)
        n, rate = 200, 200.0
        t0_ns, period_ns, sent_ns = _publish_at_rate(ex, pub_node, [(js_pub, JOINTS), (ap_pub, MOTORS)], n, rate)
        assert _spin_until(ex, lambda: rec.counts == {"joint_states": n, "motor_driver/applied": n}, 30.0), rec.counts
        done_ns = pub_node.get_clock().now().nanoseconds
        if drain_period_s > 0:  # every message came through the timer's drains, in batches
            assert rec.drains > 0 and rec.max_batch >= 1
    finally:
        ex.shutdown()
        rec.destroy_node()
        pub_node.destroy_node()
    bag = read_bag(out)
    assert bag.storage == storage
    assert bag.counts() == {"joint_states": n, "motor_driver/applied": n}
    js = joint_state_table(bag, "joint_states")
    assert js["names"] == JOINTS
    np.testing.assert_array_equal(js["position"][:, 0], np.arange(n, dtype=float))
    np.testing.assert_array_equal(js["effort"][:, 3], -0.25 * np.arange(n))
    np.testing.assert_array_equal(js["stamp_ns"], t0_ns + period_ns * np.arange(n))
    # the bag's times are receive times (the recorder's clock, the same system clock as ours):
    # each one after its message was sent, in order, none after every message was counted
    for topic in ("joint_states", "motor_driver/applied"):
        recv = bag[topic].t_ns
        assert np.all(recv >= sent_ns) and np.all(np.diff(recv) >= 0) and recv[-1] <= done_ns, topic
    recording = recording_from_bag(out)
    # the grid comes from the header stamps: exactly the published rate, one sample per message
    assert 1 / recording.dt == pytest.approx(rate, rel=1e-6)
    assert recording.meta["grid_period_s"] == pytest.approx(1 / rate, rel=1e-9)
    assert recording.meta["t0_ns"] == t0_ns and len(recording.t) == n
    np.testing.assert_array_equal(recording.channels["joint_states/shoulder_pitch/position"], np.arange(n, dtype=float))
    np.testing.assert_array_equal(recording.channels["motor_driver/applied/motor_left/effort"], -0.25 * np.arange(n))
    assert recording.meta["time_base"]["joint_states"]["header_stamp"] == n
    assert recording.meta["counts"] == {"joint_states": n, "motor_driver/applied": n}
    # achieved (receive-time) rates: plumbing only, the bag's value passed on (formula tested in
    # test_bag_io); the receive times themselves are bracketed by send and count times above
    assert recording.meta["rates_hz"] == {t: bag[t].rate_hz() for t in ("joint_states", "motor_driver/applied")}
    assert all(r > 0 for r in recording.meta["rates_hz"].values())


def test_recorder_sigint_leaves_complete_bag(ros_env, ros_context, tmp_path):
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from rclpy.qos import QoSProfile
    from sensor_msgs.msg import JointState

    out = tmp_path / "bag_sigint"
    cmd = [sys.executable, "-m", "shoulder_ros.nodes.recorder", "--ros-args", "-p", f"output:='{out}'",
           "-p", "storage:=mcap", "-p", "topics:=[joint_states, diagnostics]"]
    log = open(tmp_path / "recorder.log", "wb")
    proc = subprocess.Popen(cmd, env=ros_env, stdout=log, stderr=subprocess.STDOUT)
    node = Node("test_sigint_publisher", context=ros_context)
    ex = SingleThreadedExecutor(context=ros_context)
    ex.add_node(node)
    seen: dict[str, int] = {}

    def on_diag(msg):
        for st in msg.status:
            if st.name.endswith("recorder"):
                seen.update({kv.key: int(kv.value) for kv in st.values if kv.value.isdigit()})

    pub = node.create_publisher(JointState, "joint_states", QoSProfile(depth=1000))
    node.create_subscription(DiagnosticArray, "diagnostics", on_diag, 10)
    n = 100
    try:
        assert _spin_until(ex, lambda: pub.get_subscription_count() >= 1 or proc.poll() is not None, 60.0)
        assert proc.poll() is None, (tmp_path / "recorder.log").read_text()
        _publish_at_rate(ex, node, [(pub, JOINTS)], n, 500.0)
        # diagnostics at 1 Hz; wait until the recorder reports one of its own diagnostics recorded:
        # a SIGINT right after its first one could otherwise beat the recorder taking that message
        # (it was delivered to its reader but not yet taken: seen once on a fresh clone)
        _spin_until(ex, lambda: seen.get("joint_states") == n and seen.get("diagnostics", 0) >= 1, 30.0)
        assert seen.get("joint_states") == n and seen.get("diagnostics", 0) >= 1, seen
        proc.send_signal(signal.SIGINT)
        rc = proc.wait(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        log.close()
        ex.shutdown()
        node.destroy_node()
    assert rc == 0, (tmp_path / "recorder.log").read_text()
    bag = read_bag(out)
    assert bag["joint_states"].count == n
    assert bag["diagnostics"].count >= 1
    np.testing.assert_array_equal(joint_state_table(bag, "joint_states")["position"][:, 1], np.arange(n) + 1.0)
