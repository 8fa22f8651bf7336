"""recording_from_bag on what a live bag under load looks like: device gaps logged as float
seconds since the epoch land exactly on the samples they sit between, and a topic whose stamps
skip most device samples is put on the device's period (its holes named), not on the median step."""
import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.serialization import serialize_message

from shoulder_ros.analysis.data_check import check_recording
from shoulder_ros.io.bag_io import BagWriter, recording_from_bag

ORIGIN_NS = 1_797_517_220_000_310_731  # an epoch like a live run's, with a sub-us part
JOINTS = ["shoulder_pitch", "shoulder_yaw", "motor_right", "motor_left"]


def _write(path, ks, gaps_text=""):
    """joint_states and motor_driver/applied at device samples ``ks`` (1 ms period) and one
    diagnostics message carrying ``gaps_text``."""
    with BagWriter(path) as w:
        for k in ks:
            t = ORIGIN_NS + int(k) * 1_000_000
            x = 0.1 * np.sin(2 * np.pi * 0.5 * k * 1e-3)
            w.write_joint_state("joint_states", t, JOINTS, [x, -x, 3 * x, 3 * x], [0.0] * 4, [np.nan, np.nan, 0.1, 0.1])
            w.write_joint_state("motor_driver/applied", t, ["motor_right", "motor_left"], [np.nan] * 2, [np.nan] * 2,
                                [0.1, 0.1])
        msg = DiagnosticArray(status=[DiagnosticStatus(name="plant_sim: plant", values=[KeyValue(key="gaps", value=gaps_text)])])
        w.add_topic("diagnostics", "diagnostic_msgs/msg/DiagnosticArray")
        w.write_raw("diagnostics", ORIGIN_NS + int(ks[-1]) * 1_000_000, serialize_message(msg))
    return path


def test_one_period_gaps_hold_no_sample(tmp_path):
    """The device slowed between sample k and k+1 (a one-period gap at sample k's device time,
    written as the device writes it: float seconds, nine decimals): no sample lies inside any span,
    so nothing is cut (float seconds at 1.8e9 s resolve 2.4e-7 s: read back without snapping, the
    span ended after sample k+1 and cut it)."""
    n = 3000
    gap_ks = list(range(1, n - 1, 3))
    text = ";".join(f"{(ORIGIN_NS + k * 1_000_000) * 1e-9:.9f}:{(ORIGIN_NS + (k + 1) * 1_000_000) * 1e-9:.9f}"
                    ":dropped_steps:4" for k in gap_ks)
    rec = recording_from_bag(_write(tmp_path / "gaps", range(n), text), topics=("joint_states", "motor_driver/applied"))
    spans = rec.meta["bad_spans"]
    assert len(spans) == len(gap_ks) and all("dropped 4 steps" in r for _a, _b, r in spans)
    t = rec.t
    assert not any(((t > a) & (t < b)).any() for a, b, _r in spans)
    for (a, b, _r), k in zip(spans, gap_ks):  # exactly on the samples' grid times
        assert a == t[k] and b == t[k + 1]
    res = check_recording(rec)
    assert not [f for f in res.findings if f.code == "bad_span" and f.severity == "error"]


def test_sparse_stamps_put_on_the_device_period(tmp_path):
    """85 % of the 1 ms device samples missing (holes of 2-10 periods, median 7 ms): the grid is
    1 ms, and holes longer than 5 periods are named as stalls for the check to cut."""
    rng = np.random.default_rng(0)
    steps = rng.choice([1, 3, 5, 6, 7, 8, 9, 10], size=400, p=[0.15, 0.05, 0.05, 0.1, 0.2, 0.2, 0.15, 0.1])
    ks = np.concatenate([[0], np.cumsum(steps)])
    rec = recording_from_bag(_write(tmp_path / "sparse", ks), topics=("joint_states", "motor_driver/applied"))
    assert abs(rec.meta["grid_period_s"] - 1e-3) < 1e-9
    stalls = [s for s in rec.meta["bad_spans"] if s[2].startswith("joint_states") and "stall" in s[2]]
    assert len(stalls) == int(np.sum(steps > 5))
    # a uniform 1 ms topic keeps its median period
    rec2 = recording_from_bag(_write(tmp_path / "dense", range(500)), topics=("joint_states", "motor_driver/applied"))
    assert abs(rec2.meta["grid_period_s"] - 1e-3) < 1e-12 and not rec2.meta["bad_spans"]


def test_gap_ending_at_a_sample_that_never_arrived_snaps_to_the_grid(tmp_path):
    """A one-period gap whose end, the device's next step, is missing from the bag (the driver never
    had it): its end snaps to the grid point, so the span holds no grid sample."""
    ks = [k for k in range(2000) if k % 10 != 5]  # every sample k = 10 i + 5 missing
    gap_ks = list(range(4, 1990, 10))  # gaps from k = 10 i + 4 to the missing 10 i + 5
    text = ";".join(f"{(ORIGIN_NS + k * 1_000_000) * 1e-9:.9f}:{(ORIGIN_NS + (k + 1) * 1_000_000) * 1e-9:.9f}"
                    ":dropped_steps:2" for k in gap_ks)
    rec = recording_from_bag(_write(tmp_path / "missing", ks, text), topics=("joint_states", "motor_driver/applied"))
    assert abs(rec.meta["grid_period_s"] - 1e-3) < 1e-12
    spans = [s for s in rec.meta["bad_spans"] if "dropped" in s[2]]
    assert len(spans) == len(gap_ks)
    t = rec.t
    assert not any(((t > a) & (t < b)).any() for a, b, _r in spans)

