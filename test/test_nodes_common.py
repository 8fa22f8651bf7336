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


def test_run_if_due_catches_up_a_bounded_backlog_and_skips_the_rest(ros_context):
    """The deadline grid logic on synthetic times: small lateness caught up (one tick per deadline,
    back to back, grid kept), a backlog above max_catch_up cut and counted, a long stall resyncs."""
    from shoulder_ros.nodes.common import RateLoop

    node = Node("grid", context=ros_context)
    seen = []
    loop = RateLoop(node, 1000.0, lambda now, n: seen.append(n), max_catch_up=3)
    skip = RateLoop(node, 1000.0, lambda now, n: seen.append(("skip", n)), max_catch_up=0)
    try:
        T = loop.period_s
        loop.attach(0.0)
        t0 = loop.next_deadline

        def drain(now):  # what LoopDriver does while the deadlines have passed: one tick per call
            k = 0
            while loop.run_if_due(now):
                k += 1
                assert k <= 60
            return k

        assert not loop.run_if_due(t0 - 0.1 * T) and seen == []
        assert drain(t0 + 0.2 * T) == 1 and seen == [1]
        assert loop.next_deadline == pytest.approx(t0 + T)
        # deadline 1 served 1.3 periods late: it runs at once, deadline 2 right after; nothing skipped
        seen.clear()
        assert drain(t0 + 2.3 * T) == 2 and seen == [1, 1]
        assert loop.missed == 0 and loop.caught_up == 1 and loop.next_deadline == pytest.approx(t0 + 3 * T)
        # a backlog of exactly max_catch_up + 1 deadlines (3..6) is still caught up in full
        seen.clear()
        assert drain(t0 + 6.5 * T) == 4 and seen == [1, 1, 1, 1] and loop.missed == 0
        # 10 deadlines passed (7..16): the oldest 7 are served by one tick (6 skipped), 3 run back to back
        seen.clear()
        assert drain(t0 + 16.5 * T) == 4 and seen == [7, 1, 1, 1]
        assert loop.missed == 6 and loop.next_deadline == pytest.approx(t0 + 17 * T)
        assert loop.ticks + loop.missed == 17  # every period elapsed is served or counted
        # a stall longer than RESYNC_PERIODS: one tick reports all of them, the grid restarts
        seen.clear()
        now = t0 + (17 + RateLoop.RESYNC_PERIODS + 10.5) * T
        assert drain(now) == 1 and seen == [RateLoop.RESYNC_PERIODS + 11]
        assert loop.next_deadline == pytest.approx(now + T)
        # max_catch_up = 0: the previous behaviour, a late tick skips every passed deadline
        skip.attach(0.0)
        s0 = skip.next_deadline
        seen.clear()
        assert skip.run_if_due(s0 + 2.3 * T) and not skip.run_if_due(s0 + 2.3 * T)
        assert seen == [("skip", 3)] and skip.missed == 2 and skip.caught_up == 0
        with pytest.raises(ValueError):
            RateLoop(node, 1000.0, lambda now, n: None, max_catch_up=-1)
    finally:
        loop.stop()
        skip.stop()
        node.destroy_node()


class _RecordingExecutor:
    """Wraps an executor: logs each ``spin_once`` in the shared event log."""

    def __init__(self, ex, log):
        self.ex, self.log = ex, log

    def spin_once(self, timeout_sec=None):
        self.log.append(("spin", timeout_sec))
        self.ex.spin_once(timeout_sec=timeout_sec)


def test_catch_up_ticks_spin_the_executor_in_between(ros_context):
    """A backlog is run back to back but the executor is spun between the ticks: a message that
    arrived during the stall is taken before the catch-up ends."""
    import time

    from std_msgs.msg import Int32

    from shoulder_ros.nodes.common import LoopDriver, RateLoop

    node = Node("catch_up", context=ros_context)
    talker = Node("catch_up_talker", context=ros_context)
    log = []
    node.loop = RateLoop(node, 200.0, lambda now, n: log.append(("tick", n)), max_catch_up=5)
    node.create_subscription(Int32, "catch_up_topic", lambda m: log.append(("msg", m.data)), 10)
    pub = talker.create_publisher(Int32, "catch_up_topic", 10)
    ex = make_executor(ros_context, node)
    driver = LoopDriver(_RecordingExecutor(ex, log), [node.loop])
    try:
        end = time.monotonic() + 5.0
        while pub.get_subscription_count() == 0 and time.monotonic() < end:
            driver.spin_once(0.05)
        spin_end = time.monotonic() + 0.3
        while time.monotonic() < spin_end:
            driver.spin_once(0.05)
        pub.publish(Int32(data=7))
        nxt = node.loop.next_deadline
        time.sleep(max(0.0, nxt - time.monotonic()) + 4.2 * node.loop.period_s)  # 5 deadlines passed
        start = len(log)
        for _ in range(12):
            driver.spin_once(0.05)
    finally:
        driver.close()
        node.loop.stop()
        ex.shutdown()
        node.destroy_node()
        talker.destroy_node()
    burst = log[start:]
    ticks = [i for i, e in enumerate(burst) if e[0] == "tick"]
    assert len(ticks) >= 5, burst  # the 5 passed deadlines all ran (plus later ones)
    assert burst[ticks[0]] == ("tick", 1)  # nothing skipped: the backlog is within max_catch_up
    for i, j in zip(ticks, ticks[1:]):
        assert any(e[0] == "spin" for e in burst[i + 1:j]), burst  # events between any two ticks
    assert ("msg", 7) in burst[:ticks[4]], burst  # taken during the catch-up, not after it


def test_loop_driver_ticks_on_absolute_deadlines_and_catches_up_late_ones(ros_context):
    import time

    from rclpy.parameter import Parameter

    from shoulder_ros.nodes.common import LoopDriver, RateLoop, rate_loops

    a = Node("driven_a", context=ros_context)
    b = Node("driven_b", context=ros_context)
    sim = Node("driven_sim", context=ros_context, parameter_overrides=[Parameter("use_sim_time", value=True)])
    seen = {"a": [], "b": []}
    a.loop = RateLoop(a, 200.0, lambda now, n: seen["a"].append((time.monotonic(), n)), max_catch_up=3)
    b.loop = RateLoop(b, 200.0, lambda now, n: seen["b"].append((time.monotonic(), n)))
    sim.loop = RateLoop(sim, 200.0, lambda now, n: None)
    ex = make_executor(ros_context, a, b, sim)
    driver = LoopDriver(ex, rate_loops([a, b, sim]))
    T = a.loop.period_s
    t_first = a.loop.next_deadline  # a's first deadline (phase 0)

    def spin(sec):
        end = time.monotonic() + sec
        while time.monotonic() < end:
            driver.spin_once(0.05)

    try:
        assert [lp.driven for lp in (a.loop, b.loop, sim.loop)] == [True, True, False]  # sim time: its timer
        spin(1.0)
        k = len(seen["a"])
        time.sleep(max(0.0, a.loop.next_deadline - time.monotonic()) + 1.5 * T)  # 1.5 periods late
        spin(0.3)
        m1 = a.loop.missed
        time.sleep(max(0.0, a.loop.next_deadline - time.monotonic()) + 9.5 * T)  # a stall of 10 periods
        k2 = len(seen["a"])
        spin(0.2)
    finally:
        driver.close()
        for n in (a, b, sim):
            n.loop.stop()
        ex.shutdown()
        for n in (a, b, sim):
            n.destroy_node()
    ticks = seen["a"]
    assert 160 <= k <= 202  # 1 s at 200 Hz on absolute deadlines (a loaded VM misses a few)
    # 1.5 periods late: the late tick and the next passed deadline both run (one period each), back
    # to back, and nothing is skipped
    assert ticks[k][1] == 1 and ticks[k + 1][1] == 1
    # the 10-period stall: the backlog is cut to max_catch_up = 3, the rest is served by the late tick
    assert ticks[k2][1] >= 7 and a.loop.missed - m1 >= 6
    assert [n for _, n in ticks[k2 + 1:k2 + 4]] == [1, 1, 1]
    # at every tick the loop has served every elapsed period but at most max_catch_up (+1 for the
    # deadline that may pass while the tick starts), and never runs ahead of the grid
    served = 0
    for t, n in ticks:
        served += n
        elapsed = int((t - t_first) / T) + 1
        assert elapsed - 4 <= served <= elapsed, (t - t_first, served, elapsed)
    st = a.loop.window_stats(10.0)
    assert 4.5 <= st["period_p50_ms"] <= 5.5 and st["lateness_p50_ms"] >= 0.0
    # staggered: b ticks half a period after a (2 loops driven)
    ta, tb = seen["a"][5][0], seen["b"][5][0]
    assert 0.0015 <= tb - ta <= 0.0035



@pytest.mark.parametrize("max_catch_up", [5, 0])
def test_plant_sim_time_accounts_for_every_period_with_or_without_catch_up(ros_context, max_catch_up):
    """plant_sim on its RateLoop (synthetic deadline times): every elapsed period is either
    integrated (simulated time) or dropped and counted, whether the loop catches up (ticks of one
    period) or skips (one tick reporting several); more than max_catchup_steps in one tick drop."""
    from shoulder_ros.nodes.plant_sim import PlantSim

    plant = PlantSim(context=ros_context, parameter_overrides={"model": "nominal", "loop_max_catch_up": max_catch_up,
                                                               "max_catchup_steps": 3})
    try:
        loop = plant.loop
        assert loop.max_catch_up == max_catch_up
        T = loop.period_s
        loop.attach(0.0)
        t0 = loop.next_deadline
        for now in (t0 + 0.1 * T, t0 + 2.4 * T, t0 + 4.6 * T, t0 + 16.5 * T, t0 + 17.2 * T):
            while loop.run_if_due(now):
                pass
        # 18 deadlines (0..17) elapsed
        assert loop.ticks + loop.missed == 18
        assert plant.steps + plant.dropped_steps == 18
        assert plant.sim_time_s == pytest.approx(plant.steps * plant.dt_s)
        if max_catch_up:  # 1.4 and 1.6 periods late: caught up; a backlog of 12 cut to 5: one tick
            # serves 7 (3 integrated, 4 dropped), then 5 + 1 ticks of one period
            assert loop.missed == 6 and plant.dropped_steps == 4 and plant.steps == 14
        else:  # every late tick skips: 1, 2, 2, 12 (3 integrated), 1
            assert loop.missed == 13 and plant.dropped_steps == 9 and plant.steps == 9
    finally:
        plant.destroy_node()


def test_callback_cpu_counts_thread_cpu_of_nested_calls_once():
    """CallbackCpu: thread CPU (not wall time: a sleep costs nothing), a wrapped call inside a
    wrapped call counted once, and an exception neither lost nor leaving the meter stuck."""
    import time

    from shoulder_ros.nodes.common import CallbackCpu

    def busy(s=0.02):
        t = time.thread_time()
        while time.thread_time() - t < s:
            pass

    cc = CallbackCpu()
    inner = cc.wrap(busy)
    cc.wrap(lambda: (busy(), inner()))()
    assert 0.04 <= cc.seconds < 0.055  # 2 x 20 ms of work; counting the inner call again would give >= 0.06
    before = cc.seconds
    cc.wrap(time.sleep)(0.05)
    assert cc.seconds - before < 0.005

    def fail():
        busy()
        raise RuntimeError("boom")

    with pytest.raises(RuntimeError, match="boom"):
        cc.wrap(fail)()
    before = cc.seconds
    inner()
    assert cc.seconds - before >= 0.02  # counted again at depth 1 after the exception
