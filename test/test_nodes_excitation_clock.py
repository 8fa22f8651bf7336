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


def test_chirp_excitation_is_tracked(ros_context):
    from shoulder_ros.nodes.joint_controller import JointController
    from shoulder_ros.nodes.motor_driver import MotorDriver

    drv = MotorDriver(context=ros_context, parameter_overrides={"backend": "emulator", "emulator_model": "nominal"})
    ctl = JointController(context=ros_context, parameter_overrides={
        "excitation": "chirp", "excitation_amplitude_deg": 8.0, "excitation_duration_s": 3.0,
        "excitation_f_min_hz": 0.3, "excitation_f_max_hz": 1.0, "excitation_axis": "both", "excitation_delay_s": 0.3})
    probe = Probe(ros_context)
    probe.listen("joint_states", JointState)
    ex = make_executor(ros_context, drv, ctl, probe)
    try:
        assert spin_until(ex, lambda: ctl.excitation_state == "running", 10.0)
        t0 = time.monotonic()
        center = ctl.excitation_center.copy()
        assert spin_until(ex, lambda: ctl.excitation_state == "done", 10.0)
        spin_for(ex, 0.2)
    finally:
        shutdown(ex, drv, ctl, probe)
    ref = make_excitation("chirp", amplitude_rad=math.radians(8.0), duration_s=3.0, f_min_hz=0.3, f_max_hz=1.0,
                          axis="both")
    t = np.array([a for a, _ in probe.msgs["joint_states"]])
    q = np.array([m.position[:2] for _, m in probe.msgs["joint_states"]])
    sel = (t > t0 + 0.5) & (t < t0 + 2.5)
    want = ref(t[sel] - t0)[0] + center
    got = q[sel]
    assert np.ptp(got[:, 0]) > math.radians(8.0)  # it moved (both directions)
    assert np.ptp(got[:, 1]) > math.radians(8.0)
    # PD tracking lag at <= 1 Hz: error well below the amplitude
    assert np.sqrt(np.mean((got - want) ** 2)) < 0.25 * math.radians(8.0)


def test_plant_sim_publishes_clock_faster_than_real_time(ros_context):
    from shoulder_ros.nodes.plant_sim import PlantSim

    plant = PlantSim(context=ros_context, parameter_overrides={"publish_clock": True, "realtime_factor": 2.0})
    probe = Probe(ros_context)
    probe.listen("/clock", Clock)
    probe.listen("hw/encoders", JointState)
    ex = make_executor(ros_context, plant, probe)
    try:
        assert spin_until(ex, lambda: len(probe.msgs["/clock"]) > 10, 10.0)
        w0, c0 = probe.msgs["/clock"][-1][0], probe.msgs["/clock"][-1][1].clock
        spin_for(ex, 1.0)
        w1, c1 = probe.msgs["/clock"][-1][0], probe.msgs["/clock"][-1][1].clock
    finally:
        shutdown(ex, plant, probe)
    sim_dt = (c1.sec - c0.sec) + 1e-9 * (c1.nanosec - c0.nanosec)
    ratio = sim_dt / (w1 - w0)
    assert 1.3 < ratio <= 2.1  # asked 2x; a loaded executor may not quite reach it, but beats real time
    enc = probe.last("hw/encoders")
    assert list(enc.name)[:2] == ["motor_right", "motor_left"]
    assert enc.header.stamp == c1 or (enc.header.stamp.sec, enc.header.stamp.nanosec) <= (c1.sec + 1, 0)
