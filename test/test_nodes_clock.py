"""One clock per recording: a bag of the live stack with the plant stalled by injected 120 ms
stops has its measurements and applied torques on one time base (the device clock), the stalls as
named bad spans, and the device clock's lag behind the wall clock grows across each span by the
steps it says it dropped (checked against the wall clock read beside the device clock by the test
while it runs, not against the bag's receive times, which a busy executor delays)."""
import time

import numpy as np
import pytest
from rclpy.node import Node

from shoulder_ros.io.bag_io import read_bag, recording_from_bag
from shoulder_ros.nodes.harness import NodeSpec, Stack

pytestmark = pytest.mark.ros
STALL_S = 0.12
STALL_EVERY_S = 0.7
TOPICS = ("joint_states", "motor_driver/applied")


class Staller(Node):
    """Holds the plant's lock for STALL_S every STALL_EVERY_S: the plant's loop (in the stack's
    loop thread) misses its deadlines meanwhile, while the driver's and the controller's loops run
    on, as when the host cannot give the plant its real time."""

    def __init__(self, context, plant):
        super().__init__("staller", context=context)
        self.plant = plant
        self.stalls = 0
        self.create_timer(STALL_EVERY_S, self._stall)

    def _stall(self):
        with self.plant.lock:
            time.sleep(STALL_S)
        self.stalls += 1


def test_stalled_plant_gives_one_time_base_and_named_gaps(tmp_path, ros_domain_id):
    bag = tmp_path / "stalled"
    nodes = [NodeSpec("plant_sim", {"model": "nominal", "diagnostics_period_s": 0.25}),
             NodeSpec("motor_driver", {"backend": "sim"}),
             NodeSpec("joint_controller", {"excitation": "chirp", "excitation_amplitude_deg": 10.0,
                                           "excitation_f_min_hz": 0.5, "excitation_f_max_hz": 2.0,
                                           "excitation_duration_s": 30.0, "excitation_delay_s": 0.2}),
             NodeSpec("recorder", {"output": str(bag), "topics": [*TOPICS, "diagnostics"]})]
    with Stack(nodes, domain_id=ros_domain_id) as stack:
        plant = stack.nodes["plant_sim"]
        staller = Staller(stack.context, plant)
        stack.add_node(staller)
        clocks = []  # (wall, device clock) read together

        def done():
            clocks.append((time.time(), plant.device.device_time_s))
            return plant.sim_time_s > 3.0 and staller.stalls >= 4  # by the device's own books
        assert stack.spin_until(done, 120.0)
        dropped = plant.dropped_steps
        books = (plant.loop.ticks + plant.loop.missed, plant.steps, plant.dropped_steps, plant.stepper.credit,
                 plant.device.dropped_steps, time.monotonic() - stack.started_at)
        stack.spin_for(0.6)  # the diagnostics carrying the last gaps reach the recorder
    assert dropped >= 0.5 * staller.stalls * STALL_S * 1000  # the stalls cost the device real time

    rec = recording_from_bag(bag, topics=TOPICS)
    assert rec.meta["diagnostics"] == "recorded"
    # one time base: both topics span the same device time (within a few periods), though the
    # wall clock ran on by every stall
    r_js, r_app = rec.meta["topic_time_ranges"]["joint_states"], rec.meta["topic_time_ranges"]["motor_driver/applied"]
    assert abs(r_js[1] - r_app[1]) < 0.02 and r_app[0] < 0.05 and r_js[0] < 0.05, (rec.meta["topic_time_ranges"], books)
    # the applied torque and the measured one (K_t x current, ideal current drive) agree on the
    # grid: aligned in time while the chirp moves the torque by far more than the difference
    meas = rec.channels["joint_states/motor_right/effort"]
    app = rec.channels["motor_driver/applied/motor_right/effort"]
    ok = np.isfinite(meas) & np.isfinite(app)
    assert np.ptp(app[ok]) > 0.2
    assert np.median(np.abs(meas[ok] - app[ok])) < 0.02 * np.ptp(app[ok])
    # the gaps, named, where the device clock fell behind: its lag behind the receive times grows
    # across each span by the dropped steps' time
    spans = [s for s in rec.meta["bad_spans"] if "dropped" in s[2]]
    assert spans and all(s[2].startswith("plant_sim: plant: dropped") for s in spans), rec.meta["bad_spans"]
    steps = np.array([int(r.split("dropped ")[1].split(" ")[0]) for _, _, r in spans])
    # no drop lost between the device's count and the spans: the plant's diagnostics in the bag
    # (cumulative dropped_steps, and the gaps since the previous one) account for each other exactly
    diag = []
    for m in read_bag(bag, topics=["diagnostics"])["diagnostics"].messages:
        for st in m.status:
            kv = {v.key: v.value for v in st.values}
            if st.name == "plant_sim: plant":
                logged = sum(int(g.split(":")[3]) for g in kv["gaps"].split(";") if g) if kv["gaps"] else 0
                diag.append((int(kv["dropped_steps"]), logged, kv["gaps"]))
    assert len(diag) >= 4
    assert sum(d[1] for d in diag[1:]) == diag[-1][0] - diag[0][0]
    t_rec0, t_end = rec.meta["t0_ns"] * 1e-9, rec.t[-1]
    in_rec = sum(int(g.split(":")[3]) for d in diag for g in d[2].split(";")
                 if g and 0.0 <= float(g.split(":")[0]) - t_rec0 <= t_end)
    assert steps.sum() == in_rec, (steps.sum(), in_rec)
    assert not [s for s in rec.meta["bad_spans"] if "clock jump" in s[2]], rec.meta["bad_spans"]
    wall, dev = np.array(clocks).T
    t = dev - rec.meta["t0_ns"] * 1e-9
    lag = wall - dev
    # lag at device time t = a constant + the periods dropped before t (by the spans, a span's
    # drops spread evenly over it: on a loaded machine drops go on for seconds, one span) + the periods
    # the plant's loop had not yet served when the test read the clocks (a backlog >= 0, large
    # only right after a stall): so lag - dropped_before stays at its floor but for short excursions
    # up; spans that miss drops make it drift up, spans that over-claim make it drift down
    starts, ends = np.array([a for a, _, _ in spans]), np.array([b for _, b, _ in spans])
    keep = t > 0.3
    t, lag = t[keep], lag[keep]
    assert t.size > 50
    frac = np.clip((t[:, None] - starts) / np.maximum(ends - starts, 1e-9), 0.0, 1.0)
    dropped_before = (frac * steps).sum(axis=1) * 1e-3
    rest = lag - dropped_before
    resid = rest - np.percentile(rest, 2)
    info = (np.percentile(resid, [1, 50, 80, 99]), steps.sum(), lag[-1] - lag[0], books)
    assert np.median(resid) < 0.05, info  # the spans account for the lag, all but short backlogs
    assert np.mean(resid > 0.15) < 0.3, info


@pytest.mark.parametrize("drain_period_s", [0.02, 0.0], ids=["drained", "callbacks"])
def test_recorder_takes_what_is_still_queued_at_close(ros_context, tmp_path, drain_period_s):
    """Messages the middleware delivered but no executor handed to the recorder yet are written
    at close: a bag of a busy one-process stack ended each topic where its backlog was (the cause
    of joint_states ending 1.25 s of device time before motor_driver/applied)."""
    from rclpy.node import Node as RclNode
    from rclpy.parameter import Parameter
    from rclpy.qos import QoSProfile
    from sensor_msgs.msg import JointState

    from shoulder_ros.nodes.recorder import Recorder

    out = tmp_path / "queued"
    rec = Recorder(context=ros_context, parameter_overrides=[
        Parameter("output", value=str(out)), Parameter("topics", value=["joint_states"]),
        Parameter("drain_period_s", value=drain_period_s)])
    pub_node = RclNode("queued_publisher", context=ros_context)
    pub = pub_node.create_publisher(JointState, "joint_states", QoSProfile(depth=1000))
    try:
        deadline = time.monotonic() + 30.0
        while not (pub.get_subscription_count() >= 1 and rec._subs["joint_states"].get_publisher_count() >= 1):
            assert time.monotonic() < deadline, "no match"
            time.sleep(0.02)
        n = 300
        for i in range(n):  # never spun: every message stays queued on the recorder's subscription
            msg = JointState(name=["a"], position=[float(i)])
            msg.header.stamp.sec, msg.header.stamp.nanosec = 1000 + i // 1000, (i % 1000) * 1_000_000
            pub.publish(msg)
        time.sleep(0.5)  # delivered (reliable, in process) but not taken
        assert rec.counts["joint_states"] == 0
    finally:
        rec.destroy_node()
        pub_node.destroy_node()
    assert rec.drained == n
    msgs = read_bag(out, topics=["joint_states"])["joint_states"].messages
    assert [m.position[0] for m in msgs] == [float(i) for i in range(n)]


def test_gap_at_a_sample_reads_back_at_its_stamp():
    """A gap logged at a sample's device time reads back (diagnostics text, parsed as
    recording_from_bag does) at exactly that sample's stamp, with an origin of arbitrary ns: it
    starts inside a recording that starts with that sample (six decimals put it up to 0.5 us
    before, outside)."""
    from shoulder_ros.sim.device import SimulatedDevice, format_gaps

    misses = 0
    for origin_ns in (1_797_513_208_889_310_031, 1_797_513_208_889_310_731, 1_797_513_208_889_310_400, 1_797_513_209_000_000_499):
        dev = SimulatedDevice("nominal", 1e-3, origin_ns=origin_ns)
        dev.advance(7)
        dev.sample_raw()
        stamp_ns = dev.device_time_ns  # the sample's header stamp (plant_sim: set_stamp_ns)
        dev.advance(1, dropped=5)
        (item,) = format_gaps(dev.take_gaps()).split(";")
        t0, t1, reason = item.split(":", 2)
        assert reason == "dropped_steps:5"
        misses += float(t0) - stamp_ns * 1e-9 != 0.0
        assert float(t1) - float(t0) == pytest.approx(1e-3, abs=1e-6)
    assert misses == 0
