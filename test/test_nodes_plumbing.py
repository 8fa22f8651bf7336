"""nodes/contract.py, parameters.py, loop.py, shutdown.py: contract names, parameter coercion, RateLoop
statistics (every mode), the loop driver (single-threaded and threaded), shutdown helpers."""
import math
import time as _time

import numpy as np
import pytest
from rclpy.node import Node

from node_helpers import catch_up, make_executor, spin_for

pytestmark = pytest.mark.ros
ROS_DOMAIN_ID = 147


class _InjectedClock:
    """Stands in for the ``time`` module of ``shoulder_ros.nodes.loop`` (what RateLoop and
    LoopDriver read): ``monotonic()`` is the real clock while :attr:`now` is None, else exactly
    :attr:`now`, which only the test moves. So a late tick or a stall is exactly as many periods as
    the test says, whatever the machine does meanwhile (a loaded VM sleeps 10+ ms too long and
    stalls for 50-800 ms, which made real sleeps miss or overshoot the backlog they meant to
    build). Everything else (``time_ns``, ``thread_time``) is the real ``time``."""

    def __init__(self, now=None):
        self.now = now

    def monotonic(self):
        return _time.monotonic() if self.now is None else self.now

    def __getattr__(self, name):
        return getattr(_time, name)


def test_contract_names():
    from shoulder_ros.nodes.contract import JOINT_STATE_NAMES, hw_topic, topic

    assert topic("motor_driver/applied") == "motor_driver/applied"
    assert hw_topic("hw/encoders") == "hw/encoders"
    assert JOINT_STATE_NAMES == ("shoulder_pitch", "shoulder_yaw", "motor_right", "motor_left")
    with pytest.raises(KeyError):
        topic("not/in/contract")


def test_parameter_coercion(ros_context):
    from shoulder_ros.nodes.parameters import declare_parameters, normalize_overrides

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
    import time

    from shoulder_ros.nodes.loop import RateLoop

    node = Node(f"loop_{mode}", context=ros_context)
    seen = []  # (monotonic time in the tick, deadlines passed)
    loop = RateLoop(node, 200.0, lambda now, n: seen.append((time.monotonic(), n)), mode)
    ex = make_executor(ros_context, node)
    try:
        spin_for(ex, 1.0)
    finally:
        loop.stop()
        ex.shutdown()
        node.destroy_node()
    T = loop.period_s
    # 1 s at 200 Hz: never more ticks than periods; how many fewer is the machine's (a stall of
    # 0.2 s on the loaded CI VM costs 40), so the rate is checked through the accounting below
    assert 20 <= loop.ticks <= 205 and len(seen) == loop.ticks
    # every period between the first and the last tick is served: run, or reported as passed by the
    # tick after it (deadlines_passed) and counted in missed
    served = sum(n for _, n in seen)
    assert served == loop.ticks + loop.missed
    span = seen[-1][0] - seen[0][0]
    elapsed = span / T + 1
    assert served >= elapsed - (0.03 * elapsed + 2), (served, elapsed, loop.ticks, loop.missed)  # none lost
    # ... and none reported twice (RateLoop's docstring: summed, the periods elapsed, in either mode).
    # A tick more than T/2 late reports 2 and the on-time one after it still reports 1:
    double = sum(1 for (t1, n), (t2, _) in zip(seen[1:], seen[2:]) if n > 1 and t2 - t1 < T / 2)
    assert served <= elapsed + (0.03 * elapsed + 2), (served, elapsed, loop.ticks, loop.missed,
                                                      f"{double} late ticks reported a period the next one did too")
    st = loop.window_stats(10.0)
    assert st["window_ticks"] == loop.ticks  # the window holds every tick of the run ...
    assert st["rate_hz"] == pytest.approx((loop.ticks - 1) / span, rel=2e-3)  # ... and its rate is theirs
    # its period statistics are those of the ticks (an independent median of the callbacks' own
    # monotonic times), and a loop never runs ahead of its period; how much slower the median is
    # belongs to the machine (6-8 ms at load 15), not to the loop
    import numpy as np

    p50_seen_ms = 1e3 * float(np.median(np.diff([t for t, _ in seen])))
    assert st["period_p50_ms"] == pytest.approx(p50_seen_ms, abs=0.5), (st["period_p50_ms"], p50_seen_ms)
    assert st["period_p50_ms"] >= 0.9 * 1e3 * T
    assert st["period_p99_ms"] >= st["period_p50_ms"] and st["stalls_over_10ms"] >= 0
    with pytest.raises(ValueError):
        RateLoop(node, 100.0, lambda now, n: None, "bogus")


def test_timer_mode_counts_periods_on_the_timer_grid(ros_context):
    """Timer mode on ROS time (use_sim_time), /clock published by hand in steps of 2.5 periods: rcl
    runs the timer once per step and moves it to its next grid point, so the ticks report 2 and 3
    periods in turn and, summed, exactly the periods elapsed (counting each tick against the
    previous one, round(2.5) = 2, lost one period in two; a tick more than half a period late then
    counted one twice on a wall clock)."""
    from rclpy.parameter import Parameter
    from rosgraph_msgs.msg import Clock

    from node_helpers import spin_until
    from shoulder_ros.nodes.contract import s_to_stamp
    from shoulder_ros.nodes.loop import RateLoop

    node = Node("timer_grid", context=ros_context, parameter_overrides=[Parameter("use_sim_time", value=True)])
    src = Node("timer_grid_clock", context=ros_context)
    pub = src.create_publisher(Clock, "/clock", 10)
    seen = []
    loop = RateLoop(node, 200.0, lambda now, n: seen.append((now, n)), "timer")
    ex = make_executor(ros_context, node, src)

    def publish(t_s: float) -> None:
        k = len(seen)
        pub.publish(Clock(clock=s_to_stamp(t_s)))
        assert spin_until(ex, lambda: len(seen) > k, 10.0), t_s

    try:
        assert spin_until(ex, lambda: pub.get_subscription_count() > 0, 10.0)
        T = loop.period_s
        t0 = 100.0 + T / 10  # off the grid, as a clock mostly is
        for i in range(21):
            publish(t0 + i * 2.5 * T)
        ns = [n for _, n in seen]
        served = loop.ticks + loop.missed
    finally:
        loop.stop()
        ex.shutdown()
        node.destroy_node()
        src.destroy_node()
    assert [now for now, _ in seen[:2]] == pytest.approx([t0, t0 + 2.5 * T])  # the ticks ran on /clock
    assert ns[0] == 1 and set(ns[1:]) == {2, 3} and sum(ns) == served
    assert served == 1 + 50  # the first tick, then 20 steps of 2.5 periods


def test_run_if_due_catches_up_a_bounded_backlog_and_skips_the_rest(ros_context):
    """The deadline grid logic on synthetic times: small lateness caught up (one tick per deadline,
    back to back, grid kept), a backlog above max_catch_up cut and counted, a long stall served by
    one tick with the grid's phase kept."""
    from shoulder_ros.nodes.loop import RateLoop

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
        # a stall longer than RESYNC_PERIODS: one tick reports all of them, no catch-up, and the grid
        # keeps its phase (deadline 17 + 61 = 78, not now + T: loops of one driver stay staggered)
        seen.clear()
        now = t0 + (17 + RateLoop.RESYNC_PERIODS + 10.5) * T
        assert drain(now) == 1 and seen == [RateLoop.RESYNC_PERIODS + 11]
        assert loop.next_deadline == pytest.approx(t0 + (17 + RateLoop.RESYNC_PERIODS + 11) * T)
        assert loop.ticks + loop.missed == 17 + RateLoop.RESYNC_PERIODS + 11  # still every period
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


def test_catch_up_ticks_spin_the_executor_in_between(ros_context, monkeypatch):
    """A backlog is run back to back but the executor is spun between the ticks: a message that
    arrived during the stall is taken before the catch-up ends. The loop's clock is injected and
    only moved by the test, so the backlog is exactly 5 deadlines (a real sleep overshot it on the
    loaded CI VM, and a stall beyond RESYNC_PERIODS turned it into one resync tick)."""
    from rclpy.duration import Duration
    from std_msgs.msg import Int32

    from shoulder_ros.nodes import loop as common
    from shoulder_ros.nodes.loop import LoopDriver, RateLoop

    clock = _InjectedClock(now=1000.0)
    monkeypatch.setattr(common, "time", clock)
    node = Node("catch_up", context=ros_context)
    talker = Node("catch_up_talker", context=ros_context)
    log = []
    node.loop = RateLoop(node, 200.0, lambda now, n: log.append(("tick", n)), max_catch_up=5)
    sub = node.create_subscription(Int32, "catch_up_topic", lambda m: log.append(("msg", m.data)), 10)
    pub = talker.create_publisher(Int32, "catch_up_topic", 10)
    ex = make_executor(ros_context, node)
    driver = LoopDriver(_RecordingExecutor(ex, log), [node.loop])
    T = node.loop.period_s
    try:
        assert node.loop.next_deadline == 1000.0  # attached at the injected instant
        end = _time.monotonic() + 5.0
        while not (pub.get_subscription_count() and sub.get_publisher_count()) and _time.monotonic() < end:
            driver.spin_once(0.05)  # the clock stands still: only the first deadline runs
        assert pub.get_subscription_count() and sub.get_publisher_count()
        for _ in range(20):  # on time: each deadline runs when the clock reaches it
            clock.now = node.loop.next_deadline
            driver.spin_once(0.05)
        on_time = [e for e in log if e[0] == "tick"]
        assert len(on_time) >= 20 and set(on_time) == {("tick", 1)} and node.loop.caught_up == node.loop.missed == 0
        pub.publish(Int32(data=7))
        # reliable: acknowledged once it is in the subscription's queue (taken only by a spin)
        assert pub.wait_for_all_acked(Duration(seconds=5.0))
        assert ("msg", 7) not in log
        nxt = node.loop.next_deadline
        clock.now = nxt + 4.2 * T  # a stall: 5 deadlines passed, within max_catch_up = 5
        start = len(log)
        for _ in range(12):
            driver.spin_once(0.05)
        next_after = node.loop.next_deadline
    finally:
        driver.close()
        node.loop.stop()
        ex.shutdown()
        node.destroy_node()
        talker.destroy_node()
    burst = log[start:]
    ticks = [i for i, e in enumerate(burst) if e[0] == "tick"]
    # the 5 passed deadlines all ran, one period each: nothing skipped; and the next deadline has
    # not passed, so nothing more ran
    assert [burst[i] for i in ticks] == [("tick", 1)] * 5, burst
    assert node.loop.missed == 0 and node.loop.caught_up == 4 and next_after == pytest.approx(nxt + 5 * T)
    for i, j in zip(ticks, ticks[1:]):
        # between any two ticks the executor was spun once, without waiting (a deadline had passed)
        assert [e for e in burst[i + 1:j] if e[0] == "spin"] == [("spin", 0.0)], burst
    assert ("msg", 7) in burst[:ticks[4]], burst  # taken during the catch-up, not after it


def test_loop_driver_ticks_on_absolute_deadlines_and_catches_up_late_ones(ros_context, monkeypatch):
    """Real time first (deadline grid, accounting), then, on an injected clock that
    stands still while the driver runs, a tick exactly 1.5 periods late and a stall of exactly 10
    periods (real sleeps overshot them on the loaded CI VM, and a stall beyond RESYNC_PERIODS
    is served by one tick instead of being caught up)."""
    import time

    from rclpy.parameter import Parameter

    from shoulder_ros.nodes import loop as common
    from shoulder_ros.nodes.loop import LoopDriver, RateLoop, rate_loops

    clock = _InjectedClock()  # the real clock until the test sets clock.now
    monkeypatch.setattr(common, "time", clock)
    a = Node("driven_a", context=ros_context)
    b = Node("driven_b", context=ros_context)
    sim = Node("driven_sim", context=ros_context, parameter_overrides=[Parameter("use_sim_time", value=True)])
    seen = {"a": [], "b": []}  # (the loop's clock in the tick, deadlines passed)
    a.loop = RateLoop(a, 200.0, lambda now, n: seen["a"].append((clock.monotonic(), n)), max_catch_up=3)
    b.loop = RateLoop(b, 200.0, lambda now, n: seen["b"].append((clock.monotonic(), n)))
    sim.loop = RateLoop(sim, 200.0, lambda now, n: None)
    ex = make_executor(ros_context, a, b, sim)
    driver = LoopDriver(ex, rate_loops([a, b, sim]), stagger=True)
    T = a.loop.period_s
    t_first = a.loop.next_deadline  # a's first deadline (phase 0)
    grid_offset_s = b.loop.next_deadline - t_first  # nothing has ticked yet

    def caught_up():
        """Every passed deadline of a and b run; the instant (injected clock) by which they had."""
        return catch_up(driver, 10.0, clock.monotonic)

    try:
        assert [lp.driven for lp in (a.loop, b.loop, sim.loop)] == [True, True, False]  # sim time: its timer
        end = time.monotonic() + 10.0
        while a.loop.ticks < 200 and time.monotonic() < end:  # about 1 s at 200 Hz
            driver.spin_once(0.05)
        t_real = caught_up()
        k = len(seen["a"])
        accounting = (a.loop.ticks, a.loop.missed)
        # a tick 1.5 periods late
        late_by = a.loop.next_deadline
        m0, c0 = a.loop.missed, a.loop.caught_up
        clock.now = late_by + 1.5 * T
        caught_up()
        after_late = (a.loop.missed - m0, a.loop.caught_up - c0, a.loop.next_deadline - late_by)
        # a stall of 10 periods
        k2 = len(seen["a"])
        stall_from = a.loop.next_deadline
        m1 = a.loop.missed
        clock.now = stall_from + 9.5 * T
        caught_up()
        after_stall = (a.loop.missed - m1, a.loop.next_deadline - stall_from)
        st = a.loop.window_stats(10.0)
    finally:
        driver.close()
        for n in (a, b, sim):
            n.loop.stop()
        ex.shutdown()
        for n in (a, b, sim):
            n.destroy_node()
    ticks = seen["a"]
    # real time: every deadline that passed was served, run or counted as missed, none twice (a stall
    # beyond RESYNC_PERIODS included: the grid keeps its phase)
    ticks_run, missed = accounting
    assert ticks_run == k >= 200 and sum(n for _, n in ticks[:k]) == ticks_run + missed
    elapsed = int((t_real - t_first) / T) + 1
    assert ticks_run + missed == elapsed, (elapsed, ticks_run, missed)
    # 1.5 periods late: the late tick and the next passed deadline both run (one period each), back
    # to back, and nothing is skipped; the grid is kept
    assert [n for _, n in ticks[k:k2]] == [1, 1], ticks[k:]
    assert after_late[:2] == (0, 1) and after_late[2] == pytest.approx(2 * T)
    # the 10-period stall: the backlog is cut to max_catch_up = 3, the rest is served by the late tick
    assert [n for _, n in ticks[k2:]] == [7, 1, 1, 1], ticks[k2:]
    assert after_stall[0] == 6 and after_stall[1] == pytest.approx(10 * T)
    # at every tick the loop never runs ahead of the grid (how far behind a tick may be is the
    # catch-up rule, tested on synthetic times above: the tick's own clock reading here comes after
    # the driver's, and the process may be stopped in between)
    served = 0
    for t, n in ticks:
        served += n
        elapsed = int((t - t_first) / T) + 1
        assert served <= elapsed, (t - t_first, served, elapsed)
    assert 4.5 <= st["period_p50_ms"] <= 5.5 and st["lateness_p50_ms"] >= 0.0
    # staggered: b's deadlines lie half a period after a's (2 loops driven; its ticks:
    # test_loop_driver_staggers_the_loops_it_drives)
    assert grid_offset_s == pytest.approx(T / 2, abs=1e-9)  # one origin for both (LoopDriver)


def test_loop_driver_staggers_the_loops_it_drives(ros_context, monkeypatch):
    """Loop i of n starts i/n of a period late and the driver waits for the earliest deadline, so
    two loops tick in turn half a period apart: exactly, on an injected clock; and in real time, in
    the median phase of their ticks (one late wake-up on a loaded machine must not decide it: a
    single pair of ticks did, and failed in CI by 0.3 ms). A stall beyond RESYNC_PERIODS keeps both
    grids' phases (the CI VM stalls for up to 0.8 s; the grids once restarted together there)."""
    import time

    from shoulder_ros.nodes import loop as common
    from shoulder_ros.nodes.loop import LoopDriver, RateLoop

    clock = _InjectedClock(now=1000.0)
    monkeypatch.setattr(common, "time", clock)
    a = Node("stagger_a", context=ros_context)
    b = Node("stagger_b", context=ros_context)
    log = []
    seen = {"a": [], "b": []}  # (the loop's clock in the tick, deadlines passed)

    def tick(key):
        def record(now, n):
            log.append(("tick", key, n))
            seen[key].append((clock.monotonic(), n))
        return record

    a.loop = RateLoop(a, 200.0, tick("a"))
    b.loop = RateLoop(b, 200.0, tick("b"))
    T = a.loop.period_s
    ex = make_executor(ros_context, a, b)
    driver = LoopDriver(_RecordingExecutor(ex, log), [a.loop, b.loop], stagger=True)
    try:
        assert (a.loop.next_deadline, b.loop.next_deadline) == (1000.0, pytest.approx(1000.0 + T / 2))
        for _ in range(10):  # the clock moves to the driver's next wake-up each time
            driver.spin_once(0.05)
            clock.now = min(a.loop.next_deadline, b.loop.next_deadline)
        ticks = [e[1] for e in log if e[0] == "tick"]
        waits = [e[1] for e in log if e[0] == "spin"]
        assert ticks == ["a", "b"] * 5 and waits == pytest.approx([T / 2] * 10), log
        assert a.loop.next_deadline == pytest.approx(1000.0 + 5 * T)
        assert b.loop.next_deadline == pytest.approx(1000.0 + 5.5 * T)
        # a stall of 60 periods (beyond RESYNC_PERIODS): one tick each, both grids keep their phase
        log.clear()
        clock.now = 1000.0 + 65.2 * T
        driver.spin_once(0.0)
        driver.spin_once(0.0)
        assert [e[1:] for e in log if e[0] == "tick"] == [("a", 61), ("b", 60)], log
        assert a.loop.next_deadline == pytest.approx(1000.0 + 66 * T)
        assert b.loop.next_deadline == pytest.approx(1000.0 + 65.5 * T)
        driver.close()
        clock.now = None  # real time from here on
        seen["a"].clear()
        seen["b"].clear()
        driver = LoopDriver(ex, [a.loop, b.loop], stagger=True)
        t_first = a.loop.next_deadline
        end = time.monotonic() + 30.0
        while min(len(seen["a"]), len(seen["b"])) < 120 and time.monotonic() < end:
            driver.spin_once(0.05)
        phases = {k: [(t - t_first) % T for t, _ in seen[k]] for k in "ab"}
    finally:
        driver.close()
        a.loop.stop()
        b.loop.stop()
        ex.shutdown()
        a.destroy_node()
        b.destroy_node()
    assert min(len(phases["a"]), len(phases["b"])) >= 100, (len(phases["a"]), len(phases["b"]))
    phase_a, phase_b = np.median(phases["a"]), np.median(phases["b"])
    assert 0.0015 <= phase_b - phase_a <= 0.0035, (phase_a, phase_b)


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

    from shoulder_ros.nodes.loop import CallbackCpu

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


def test_context_outlives_tells_an_error_from_the_shutdown_it_coincides_with(ros_env):
    """spin_executor re-raises an error only if the context outlives it: a context shut down while
    it waits (SIGINT's shutdown lands just after the callback failed) is the shutdown."""
    import threading
    import time

    import rclpy
    from rclpy.context import Context

    from shoulder_ros.nodes.shutdown import context_outlives

    ctx = Context()
    rclpy.init(context=ctx, domain_id=int(ros_env["ROS_DOMAIN_ID"]))
    try:
        t0 = time.monotonic()
        assert context_outlives(ctx, 0.05) and time.monotonic() - t0 >= 0.05
        threading.Timer(0.05, lambda: rclpy.shutdown(context=ctx)).start()
        t0 = time.monotonic()
        assert not context_outlives(ctx, 10.0) and time.monotonic() - t0 < 5.0
        assert not context_outlives(ctx, 10.0)  # already down: at once
    finally:
        rclpy.try_shutdown(context=ctx)


def test_threaded_loop_driver_keeps_other_timers_alive_under_overload(ros_context):
    """Three 1 kHz loops whose ticks need more CPU than a period (always due: the case where the
    single-threaded driver gave the executor one event per tick and a 100 Hz timer of another node
    starved) in a loop thread: the timer keeps firing. By the loops' own accounting (periods
    elapsed = ticks + missed deadlines), not by a wall-clock window."""
    from shoulder_ros.nodes.loop import LoopDriver, RateLoop
    from shoulder_ros.nodes.shutdown import make_executor as node_executor

    def busy(_now, _n, spin_s=0.0005):  # holds the GIL, as a Python tick does
        end = _time.perf_counter() + spin_s
        while _time.perf_counter() < end:
            pass

    loop_nodes = [Node(f"busy_{i}", context=ros_context) for i in range(3)]
    other = Node("teleop_like", context=ros_context)
    fired = []
    other.create_timer(0.01, lambda: fired.append(1))
    loops = [RateLoop(n, 1000.0, busy) for n in loop_nodes]
    ex = node_executor(loop_nodes + [other], context=ros_context)
    driver = LoopDriver(ex, loops, threaded=True)
    try:
        assert driver.threaded
        t_end = _time.monotonic() + 60.0
        while min(lp.ticks for lp in loops) < 400 and _time.monotonic() < t_end:
            driver.spin_once(0.05)
        periods = min(lp.ticks + lp.missed for lp in loops)
        assert min(lp.ticks for lp in loops) >= 400
        assert len(fired) >= 0.3 * periods / 10, (len(fired), periods, [lp.missed for lp in loops])
    finally:
        driver.close()
        ex.shutdown()
        for n in loop_nodes + [other]:
            n.destroy_node()
    assert not driver.threaded or driver._thread is None  # the loop thread stopped on close
