"""nodes/common.py: contract names, parameter coercion, RateLoop statistics (both modes)."""
import pytest
from rclpy.node import Node

from node_helpers import make_executor, spin_for

pytestmark = pytest.mark.ros
ROS_DOMAIN_ID = 147


def test_contract_names():
    from shoulder_ros.nodes.common import JOINT_STATE_NAMES, hw_topic, topic

    assert topic("motor_driver/applied") == "motor_driver/applied"
    assert hw_topic("hw/encoders") == "hw/encoders"
    assert JOINT_STATE_NAMES == ("shoulder_pitch", "shoulder_yaw", "motor_right", "motor_left")
    with pytest.raises(KeyError):
        topic("not/in/contract")


def test_parameter_coercion(ros_context):
    from shoulder_ros.nodes.common import declare_parameters, normalize_overrides

    overrides = normalize_overrides({"rate_hz": 500, "gains": (1, 2), "flag": "yes"})
    node = Node("coerce", context=ros_context, parameter_overrides=overrides)
    try:
        p = declare_parameters(node, {"rate_hz": 1000.0, "gains": [0.5, 0.5], "name": "x"})
        assert p == {"rate_hz": 500.0, "gains": [1.0, 2.0], "name": "x"}  # int accepted for a float
        assert isinstance(p["rate_hz"], float)
        with pytest.raises(ValueError, match="flag"):
            declare_parameters(node, {"flag": True})  # a string for a bool is refused
    finally:
        node.destroy_node()


@pytest.mark.parametrize("mode", ["timer", "deadline"])
def test_rate_loop_ticks_and_window_stats(ros_context, mode):
    from shoulder_ros.nodes.common import RateLoop

    node = Node(f"loop_{mode}", context=ros_context)
    seen = []
    loop = RateLoop(node, 200.0, lambda now, n: seen.append((now, n)), mode)
    ex = make_executor(ros_context, node)
    try:
        spin_for(ex, 1.0)
    finally:
        loop.stop()
        ex.shutdown()
        node.destroy_node()
    assert 140 <= loop.ticks <= 205 and len(seen) == loop.ticks
    assert sum(n for _, n in seen) >= loop.ticks  # deadlines passed are reported, never fewer than ticks
    st = loop.window_stats(10.0)
    assert 140 <= st["rate_hz"] <= 205 and 4.0 <= st["period_p50_ms"] <= 6.0
    assert st["period_p99_ms"] >= st["period_p50_ms"] and st["stalls_over_10ms"] >= 0
    with pytest.raises(ValueError):
        RateLoop(node, 100.0, lambda now, n: None, "bogus")
