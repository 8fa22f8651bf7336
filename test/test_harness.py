"""Launch-free harness: one-process and multi-process stacks start, talk over DDS and stop cleanly."""
from __future__ import annotations

import json
import os
import subprocess
import sys
import time

import numpy as np
import pytest

from shoulder_ros.io.bag_io import joint_state_table, read_bag
from shoulder_ros.nodes.harness import NodeSpec, Stack, StackError, format_ros_arg
from shoulder_ros.nodes.stack import parse_overrides

MOTORS = ["motor_right", "motor_left"]


def _js(i):
    from sensor_msgs.msg import JointState

    return JointState(name=MOTORS, position=[float(i), 0.0], velocity=[0.0, 0.0], effort=[0.0, -float(i)])


def test_format_ros_arg():
    assert format_ros_arg(3.0) == "3.0" and format_ros_arg(3) == "3" and format_ros_arg(True) == "true"
    assert format_ros_arg(1e-5) == "1e-05" and format_ros_arg("it's") == "'it''s'"
    assert format_ros_arg(["a", "b/c"]) == "['a', 'b/c']"


def test_parse_overrides():
    got = parse_overrides(["recorder.storage:=mcap", "recorder.qos_depth:=10", "x.gain:=1e5"], ["recorder", "x"])
    assert got == {"recorder": {"storage": "mcap", "qos_depth": 10}, "x": {"gain": 1e5}}
    with pytest.raises(ValueError, match="not in the stack"):
        parse_overrides(["y.a:=1"], ["recorder"])
    with pytest.raises(ValueError, match="node.param:=value"):
        parse_overrides(["storage:=mcap"], ["recorder"])


def test_unknown_node_and_bad_overrides():
    with pytest.raises(StackError, match="unknown node"):
        Stack(["no_such_node"])
    with pytest.raises(ValueError, match="not in the stack"):
        Stack(["recorder"], parameter_overrides={"plant_sim": {"a": 1}})


@pytest.mark.ros
def test_one_process_stack(ros_domain_id, tmp_path):
    from rclpy.node import Node
    from sensor_msgs.msg import JointState

    out = tmp_path / "bag"
    stack = Stack([NodeSpec("recorder", {"topics": ["joint_states"]})], mode="one_process", domain_id=ros_domain_id,
                  parameter_overrides={"recorder": {"output": str(out), "storage": "mcap"}})
    with stack:
        rec = stack.nodes["recorder"]
        assert rec.context is stack.context
        pub_node = Node("harness_test_pub", context=stack.context)
        stack.add_node(pub_node)
        pub = pub_node.create_publisher(JointState, "joint_states", 1000)
        assert stack.spin_until(lambda: pub.get_subscription_count() >= 1, 10.0)
        n = 150
        for i in range(n):
            pub.publish(_js(i))
            stack.spin_once(0.0)
        assert stack.spin_until(lambda: rec.counts["joint_states"] == n, 10.0), rec.counts
        summary = stack.summary()
        assert summary["topics"]["/joint_states"]["publishers"] == 1
    assert not stack.context.ok()
    assert stack.stop() == {}  # idempotent
    bag = read_bag(out)
    assert bag.counts() == {"joint_states": n}
    np.testing.assert_array_equal(joint_state_table(bag, "joint_states")["effort"][:, 1], -np.arange(n))


@pytest.mark.ros
def test_multi_process_stack_talks_over_dds(ros_domain_id, tmp_path):
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.node import Node
    from sensor_msgs.msg import JointState

    out = tmp_path / "bag"
    seen: dict[str, int] = {}

    def on_diag(msg):
        for st in msg.status:
            if st.name.endswith("recorder"):
                seen.update({kv.key: int(kv.value) for kv in st.values if kv.value.isdigit()})

    stack = Stack([NodeSpec("recorder", {"output": str(out), "topics": ["joint_states"], "storage": "sqlite3"})],
                  mode="multi_process", domain_id=ros_domain_id, log_dir=tmp_path / "logs")
    n = 120
    with stack:
        proc = stack.processes["recorder"]
        node = Node("harness_mp_pub", context=stack.context)
        stack.add_node(node)
        pub = node.create_publisher(JointState, "joint_states", 1000)
        node.create_subscription(DiagnosticArray, "diagnostics", on_diag, 10)
        assert stack.spin_until(lambda: pub.get_subscription_count() >= 1, 60.0), stack.log_tail("recorder")
        for i in range(n):
            pub.publish(_js(i))
            stack.spin_once(0.001)
        # the recorder reports its counts in its 1 Hz diagnostics: a generous deadline for a loaded VM
        assert stack.spin_until(lambda: seen.get("joint_states") == n, 30.0), (seen, stack.log_tail("recorder"))
    assert stack.returncodes == {"recorder": 0}, stack.log_tail("recorder")
    with pytest.raises(ChildProcessError):
        os.waitpid(proc.pid, os.WNOHANG)  # reaped: not our child any more
    assert read_bag(out).counts() == {"joint_states": n}


STUBBORN = '''
import signal, sys, time
signal.signal(signal.SIGINT, signal.SIG_IGN)
print("ignoring SIGINT", flush=True)
while True:
    time.sleep(0.05)
'''


@pytest.mark.ros
def test_multi_process_stop_escalates(ros_domain_id, tmp_path, monkeypatch):
    """A process ignoring SIGINT gets SIGTERM; nothing is left running."""
    (tmp_path / "stubborn_node.py").write_text(STUBBORN)
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join([str(tmp_path), os.environ.get("PYTHONPATH", "")]))
    stack = Stack([NodeSpec("stubborn_node:Unused")], mode="multi_process", domain_id=ros_domain_id,
                  log_dir=tmp_path / "logs")
    stack.start()
    proc = stack.processes["Unused"]
    assert stack.spin_until(lambda: "ignoring" in stack.log_tail("Unused"), 10.0)
    t = time.monotonic()
    codes = stack.stop(sigint_timeout=0.5, sigterm_timeout=5.0)
    assert codes["Unused"] == -15  # SIGTERM
    assert time.monotonic() - t < 5.0
    with pytest.raises(ChildProcessError):
        os.waitpid(proc.pid, os.WNOHANG)


@pytest.mark.ros
def test_shoulder_stack_cli(ros_env, tmp_path):
    out = tmp_path / "cli_bag"
    res = subprocess.run([sys.executable, "-m", "shoulder_ros.nodes.stack", "--domain", ros_env["ROS_DOMAIN_ID"],
                          "--duration", "4", "--graph-json", "-p", f"recorder.output:={out}", "-p", "recorder.storage:=mcap",
                          "recorder"], env=ros_env, capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    summary = json.loads(res.stderr[res.stderr.index("\n{\n") + 1:])
    assert summary["mode"] == "one_process" and summary["domain_id"] == int(ros_env["ROS_DOMAIN_ID"])
    bag = read_bag(out)
    assert bag.storage == "mcap" and bag["diagnostics"].count >= 1  # its own 1 Hz diagnostics (the first at 1 s)
