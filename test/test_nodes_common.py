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


def test_loop_driver_ticks_on_absolute_deadlines_and_counts_late_ones(ros_context):
    import time

    from rclpy.parameter import Parameter

    from shoulder_ros.nodes.common import LoopDriver, RateLoop, rate_loops

    a = Node("driven_a", context=ros_context)
    b = Node("driven_b", context=ros_context)
    sim = Node("driven_sim", context=ros_context, parameter_overrides=[Parameter("use_sim_time", value=True)])
    seen = {"a": [], "b": []}
    a.loop = RateLoop(a, 200.0, lambda now, n: seen["a"].append((time.monotonic(), n)))
    b.loop = RateLoop(b, 200.0, lambda now, n: seen["b"].append((time.monotonic(), n)))
    sim.loop = RateLoop(sim, 200.0, lambda now, n: None)
    ex = make_executor(ros_context, a, b, sim)
    driver = LoopDriver(ex, rate_loops([a, b, sim]))
    try:
        assert [lp.driven for lp in (a.loop, b.loop, sim.loop)] == [True, True, False]  # sim time: its timer
        end = time.monotonic() + 1.0
        while time.monotonic() < end:
            driver.spin_once(0.05)
        time.sleep(0.03)  # an overrun of 6 periods: counted as missed, not run in a burst
        k = len(seen["a"])
        end = time.monotonic() + 0.2
        while time.monotonic() < end:
            driver.spin_once(0.05)
    finally:
        driver.close()
        for n in (a, b, sim):
            n.loop.stop()
        ex.shutdown()
        for n in (a, b, sim):
            n.destroy_node()
    assert 160 <= k <= 202  # 1 s at 200 Hz on absolute deadlines (a loaded VM misses a few)
    assert seen["a"][k][1] >= 5 and a.loop.missed >= 5  # the late tick reports the passed deadlines
    assert len(seen["a"]) - k <= 42  # 0.2 s at 200 Hz after the overrun: no catch-up burst of the 5 missed
    st = a.loop.window_stats(10.0)
    assert 4.5 <= st["period_p50_ms"] <= 5.5 and st["lateness_p50_ms"] >= 0.0
    # staggered: b ticks half a period after a (2 loops driven)
    ta, tb = seen["a"][5][0], seen["b"][5][0]
    assert 0.0015 <= tb - ta <= 0.0035
