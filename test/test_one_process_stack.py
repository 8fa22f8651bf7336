"""One process that serves every node (issue 10, deliverable 4): the loop driver's round robin
(:class:`shoulder_ros.nodes.loop.LoopDriver`) runs the loops' ticks and the executor's callbacks
and timers in turn, so neither starves the other; teleop works in the one-process stack.

Timing is judged by the loops' own accounting (ticks, missed deadlines), never by a wall-clock
window: on a loaded machine the process gets the CPU in bursts, and what must hold is that every
node advances with the loops, not that the loops keep wall time.
"""
from __future__ import annotations

import time

import numpy as np
import pytest
from geometry_msgs.msg import TwistStamped
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from std_msgs.msg import Int32

from shoulder_ros.model.kinematics import tip_position

pytestmark = pytest.mark.ros
ROS_DOMAIN_ID = 153


def test_round_robin_serves_timers_and_every_message_under_overload(ros_context):
    """Three 1 kHz loops whose ticks together need more CPU than a period (always due), driven in
    one thread: another node's 100 Hz timer keeps firing, and every message a tick publishes is
    taken by a subscriber in the same process (each round drains the executor's queue; the earlier
    driver ran one event per round, so the queue grew and the timer starved)."""
    from shoulder_ros.nodes.loop import LoopDriver, RateLoop
    from shoulder_ros.nodes.shutdown import make_executor

    loop_nodes = [Node(f"rr_busy_{i}", context=ros_context) for i in range(3)]
    other = Node("rr_other", context=ros_context)
    qos = QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE)
    pub = loop_nodes[0].create_publisher(Int32, "rr_ticks", qos)
    got: list[int] = []
    sub = other.create_subscription(Int32, "rr_ticks", lambda m: got.append(m.data), qos)
    fired: list[int] = []
    other.create_timer(0.01, lambda: fired.append(1))
    sent = {"n": 0}

    def busy(_now, _n, spin_s=0.0005):  # holds the GIL, as a Python tick does
        end = time.perf_counter() + spin_s
        while time.perf_counter() < end:
            pass

    def busy_publishing(now, n):
        busy(now, n)
        if pub.get_subscription_count():
            pub.publish(Int32(data=sent["n"]))
            sent["n"] += 1

    loops = [RateLoop(loop_nodes[0], 1000.0, busy_publishing)] + [RateLoop(nd, 1000.0, busy) for nd in loop_nodes[1:]]
    ex = make_executor(loop_nodes + [other], context=ros_context)
    driver = LoopDriver(ex, loops)
    try:
        assert not driver.threaded  # the default: the round robin in the spinning thread
        t_end = time.monotonic() + 60.0
        while not (pub.get_subscription_count() and sub.get_publisher_count()) and time.monotonic() < t_end:
            driver.spin_once(0.05)
        fired.clear()
        start = [lp.ticks + lp.missed for lp in loops]
        while min(lp.ticks for lp in loops) < 600 and time.monotonic() < t_end:
            driver.spin_once(0.05)
        periods = min(lp.ticks + lp.missed - s for lp, s in zip(loops, start))
        overloaded = sum(lp.missed for lp in loops) + sum(lp.caught_up for lp in loops)
        driver.spin_once(0.0)  # the round after the last tick takes its message
        n_sent = sent["n"]
    finally:
        driver.close()
        ex.shutdown()
        for nd in loop_nodes + [other]:
            nd.destroy_node()
    assert min(lp.ticks for lp in loops) >= 600
    assert overloaded > 0  # the loops really were behind (else this tests nothing)
    assert len(fired) >= 0.3 * periods / 10, (len(fired), periods)
    assert n_sent > 100 and got == list(range(got[0], n_sent)) and got[0] <= 5, (got[:3], len(got), n_sent)


def _until(stack, predicate, timeout_s: float = 120.0) -> None:
    """Spin the stack until ``predicate()``; the timeout only guards against a hang."""
    assert stack.spin_until(predicate, timeout_s), "timed out (guard, not the claim)"


def test_one_process_stack_teleop_moves_the_joints(ros_domain_id):
    """plant_sim, motor_driver, joint_controller and kinematics in one process (the stack a user
    starts with ``shoulder-stack``), a tip twist on ``teleop/twist``: kinematics answers within a
    few teleop periods of the controller loop, at its rate relative to the loop's ticks, with the
    joint rates the forward kinematics gives for that twist, and the measured posture follows.

    Counted in ticks of the controller's loop (its own accounting), so it holds at any load: a
    starved timer beside running loops (the issue: 100 Hz teleop never firing beside three 1 kHz
    loops) fails it, a machine that slows everything together does not."""
    from shoulder_ros.nodes.harness import NodeSpec, Stack

    rate = np.array([0.0, 0.3])  # commanded joint rate (rad/s): a yaw jog
    teleop_hz = 100.0
    nodes = [NodeSpec("plant_sim", {"model": "nominal"}), NodeSpec("motor_driver", {"backend": "sim"}),
             NodeSpec("joint_controller", {"kp_nm_per_rad": [200.0, 160.0], "kd_nm_s_per_rad": [4.0, 3.0],
                                           "feedback": "motor"}),
             NodeSpec("kinematics", {"teleop_rate_hz": teleop_hz})]
    with Stack(nodes, mode="one_process", domain_id=ros_domain_id) as stack:
        ctl = stack.nodes["joint_controller"]
        kin = stack.nodes["kinematics"]
        lo = kin.lo
        probe = Node("teleop_probe", context=stack.context)
        cmds: list[tuple[int, JointState]] = []  # (controller ticks at arrival, command)
        states: list[np.ndarray] = []
        probe.create_subscription(JointState, "joint_command",
                                  lambda m: cmds.append((ctl.loop.ticks, m)) if any(m.velocity) else None, 50)
        probe.create_subscription(JointState, "joint_states", lambda m: states.append(np.array(m.position[:2])), 10)
        pub = probe.create_publisher(TwistStamped, "teleop/twist", 10)
        stack.add_node(probe)
        _until(stack, lambda: pub.get_subscription_count() > 0 and len(states) > 0 and kin.q is not None)
        base = ctl.loop.ticks
        _until(stack, lambda: ctl.loop.ticks - base >= 300)  # settled at the hold posture
        q0 = states[-1].copy()
        h = 1e-7  # the tip velocity of that joint rate, by finite differences of the forward kinematics
        jac = np.stack([(tip_position(q0[0] + h, q0[1], lo) - tip_position(q0[0] - h, q0[1], lo)) / (2 * h),
                        (tip_position(q0[0], q0[1] + h, lo) - tip_position(q0[0], q0[1] - h, lo)) / (2 * h)], 1)
        v = jac @ rate
        tw = TwistStamped()
        tw.twist.linear.x, tw.twist.linear.y, tw.twist.linear.z = map(float, v)
        t_first = ctl.loop.ticks
        last_pub = -10**9
        # 0.5 s of loop time (a twist every 10 ticks), or 60 teleop commands where the loops run
        # slower than wall time (a starved process: kinematics' timer is on wall time)
        while ctl.loop.ticks - t_first < 500 and len(cmds) < 60:
            if ctl.loop.ticks - last_pub >= 10:
                pub.publish(tw)
                last_pub = ctl.loop.ticks
            stack.spin_once(0.02)
        t_stop = ctl.loop.ticks
        _until(stack, lambda: ctl.loop.ticks - t_stop >= 1500)  # twist stale, one hold command, settle
        q1 = states[-1].copy()
        stats = ctl.loop.stats()
    assert cmds, "kinematics never answered the twist"
    first_after = cmds[0][0] - t_first
    assert first_after <= 50, (first_after, stats)  # within 5 teleop periods of the loop
    n_cmd = sum(1 for k, _ in cmds if k <= t_stop)
    span = t_stop - t_first
    assert n_cmd >= 0.5 * span * teleop_hz / 1000.0, (n_cmd, span, stats)  # 1000 Hz: the loop's rate
    moving = [m for _, m in cmds if any(m.velocity)]
    assert np.allclose(moving[0].velocity, rate, atol=0.02), moving[0].velocity
    target = np.array(moving[-1].position)
    # the target integrates the commanded rates (the rate for a fixed tip velocity changes with the posture)
    integrated = sum(np.array(m.velocity) for m in moving[1:]) / teleop_hz
    assert target - np.array(moving[0].position) == pytest.approx(integrated, abs=1e-6)
    # the measured posture followed the command: yaw moved most of the way, pitch stayed
    commanded = target[1] - q0[1]
    assert commanded > 0.05, commanded
    assert q1[1] - q0[1] >= 0.5 * commanded, (q0, q1, target)
    assert abs(q1[0] - q0[0]) < 0.05, (q0, q1)
