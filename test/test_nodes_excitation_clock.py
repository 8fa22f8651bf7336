"""joint_controller's built-in excitation drives the loop along the trajectory; plant_sim publishes
/clock (simulated time) faster than real time when asked."""
import math
import time

import numpy as np
import pytest
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState

from node_helpers import Probe, make_executor, shutdown, spin_for, spin_until
from shoulder_ros.control.excitation import make_excitation

pytestmark = pytest.mark.ros
ROS_DOMAIN_ID = 146


def test_chirp_excitation_is_tracked(ros_domain_id):
    """The excitation is timed on the loop's clock: in the lockstep stack that is the device clock,
    so the tracking checked is the same on an idle and on a loaded machine (live, a stall moved the
    wall-clocked reference on while the emulated plant dropped steps)."""
    from shoulder_ros.nodes.harness import NodeSpec, Stack
    from shoulder_ros.nodes.lockstep import LockstepStack

    nodes = [NodeSpec("motor_driver", {"backend": "emulator", "emulator_model": "nominal",
                                       "emulator_stepping": "lockstep", "loop_mode": "stepped"}),
             NodeSpec("joint_controller", {
                 "excitation": "chirp", "excitation_amplitude_deg": 8.0, "excitation_duration_s": 3.0,
                 "excitation_f_min_hz": 0.3, "excitation_f_max_hz": 1.0, "excitation_axis": "both",
                 "excitation_delay_s": 0.3, "loop_mode": "stepped"})]
    t, q = [], []
    with Stack(nodes, domain_id=ros_domain_id) as stack:
        lock = LockstepStack(stack)
        ctl = stack.nodes["joint_controller"]
        while ctl.excitation_state != "done" and lock.cycles < 5000:
            t_ns = lock.step()
            if ctl.feedback is not None:
                t.append(t_ns * 1e-9)
                q.append(ctl.pd.measured(ctl.feedback)[0])
        assert ctl.excitation_state == "done"
        t0, center = ctl.excitation_start_s, ctl.excitation_center.copy()
    ref = make_excitation("chirp", amplitude_rad=math.radians(8.0), duration_s=3.0, f_min_hz=0.3, f_max_hz=1.0,
                          axis="both")
    t, q = np.array(t), np.array(q)
    sel = (t > t0 + 0.5) & (t < t0 + 2.5)
    want = ref(t[sel] - t0)[0] + center
    got = q[sel]
    assert np.ptp(got[:, 0]) > math.radians(8.0)  # it moved (both directions)
    assert np.ptp(got[:, 1]) > math.radians(8.0)
    # PD tracking lag at <= 1 Hz: error well below the amplitude, everywhere (no stall can intervene)
    err = np.abs(got - want) / math.radians(8.0)
    assert np.median(err) < 0.1 and err.max() < 0.2, (np.median(err), err.max())


def test_plant_sim_publishes_clock_faster_than_real_time(ros_context):
    from shoulder_ros.nodes.plant_sim import PlantSim

    # 200 Hz x 3: 600 ticks/s of wall time, each advancing 5 ms of simulated time (sub-stepped inside);
    # light enough to keep up on a loaded 2-core machine, unlike 1 kHz x 2 (0.99x under a CPU hog)
    plant = PlantSim(context=ros_context, parameter_overrides={"publish_clock": True, "realtime_factor": 3.0,
                                                               "rate_hz": 200.0})
    probe = Probe(ros_context)
    probe.listen("/clock", Clock)
    probe.listen("hw/encoders", JointState)
    ex = make_executor(ros_context, plant, probe)
    try:
        assert spin_until(ex, lambda: len(probe.msgs["/clock"]) > 10, 10.0)
        w0, c0 = probe.msgs["/clock"][-1][0], probe.msgs["/clock"][-1][1].clock
        # the node's own books, read between callbacks (one thread): periods the loop served, steps
        # integrated, steps dropped, simulated time
        books0 = (plant.loop.ticks + plant.loop.missed, plant.steps, plant.dropped_steps, plant.sim_time_s)
        spin_for(ex, 2.0)
        books1 = (plant.loop.ticks + plant.loop.missed, plant.steps, plant.dropped_steps, plant.sim_time_s)
        w1, c1 = probe.msgs["/clock"][-1][0], probe.msgs["/clock"][-1][1].clock

        def clock_s(m):  # a /clock message's simulated time (s)
            return m.clock.sec + 1e-9 * m.clock.nanosec
        # the /clock the node published with the books just read may still be in flight to the
        # probe (1 s of simulated time behind, once beside two CPU hogs): wait for it, by content
        assert spin_until(ex, lambda: clock_s(probe.msgs["/clock"][-1][1]) >= books1[3] - 1e-6, 20.0)
        received = np.array([clock_s(m) for _, m in probe.msgs["/clock"]])
    finally:
        shutdown(ex, plant, probe)
    # /clock as received: simulated time beats real time by far (about 3x unloaded, 1.9x measured
    # with two CPU hogs on this 2-core machine, 0.99x there at 1 kHz x 2)
    sim_dt = (c1.sec - c0.sec) + 1e-9 * (c1.nanosec - c0.nanosec)
    ratio = sim_dt / (w1 - w0)
    assert 1.1 < ratio <= 3.2, ratio  # 1.35 with the test process stopped 40 % of the time
    assert plant.loop.period_s == pytest.approx(1.0 / 600.0)  # the loop's grid: 3 x 200 Hz of wall time
    # every period the loop served (its grid runs at 600 Hz of wall time, 1200 in the 2 s) was integrated as one 5 ms
    # step of simulated time or dropped and counted: nothing else moves the simulated clock
    served, steps, dropped, sim_books_dt = (b - a for a, b in zip(books0, books1))
    assert steps + dropped == served and served > 600, (served, steps, dropped)
    assert sim_books_dt == pytest.approx(steps * 0.005, abs=1e-9)
    # what /clock said is the node's time: the simulated time of the books was published as it is
    assert np.min(np.abs(received - books1[3])) < 1e-6, (books1[3], received[-5:])
    enc = probe.last("hw/encoders")
    assert list(enc.name)[:2] == ["motor_right", "motor_left"]
    assert enc.header.stamp == c1 or (enc.header.stamp.sec, enc.header.stamp.nanosec) <= (c1.sec + 1, 0)
