"""A measurement delay delays the sensed motor current too (red-team case, not the suite's 3 ms).

The recording's sensor model (``SensorModel``) delays every measured channel by ``delay_s``, the
motor currents included (linear interpolation at t_k - d). The shoulder family's prediction of the
ideal drive's effort used the set-point undelayed, so even the truth's own model left the effort
channels at 8.5-8.9x their noise floor on 1.2 ms of delay (seed 57, 12 s), ``improve`` ended
"unexplained residual" after finding the right delay, and a bus voltage (whose current state does
see the delayed input) "explained" 55 % of what a friction truth left. The drive's own 0/1-sample
current lag is decided on the delayed set-point: undelayed, a lag of 1 + 1.2 samples read as 0.

Threshold: a perfect model's residual is 0.9-2.0x the sensor floor on simulated data (README,
the decision rule); the effort channels of nominal data read 0.89x. 1.5x separates that from the
8.5x of the bug by a wide margin on every seed and delay below.
"""
from __future__ import annotations

import numpy as np
import pytest

from shoulder_ros.analysis.diagnose import NO_MISSING, improve
from shoulder_ros.analysis.shoulder_family import ShoulderFamily, effort_channel
from shoulder_ros.analysis.virtual_experiment import run_experiment, to_recording
from shoulder_ros.model import load_model


def _truth_and_analyst(delay_s: float):
    nominal = load_model("nominal")
    return nominal.added("sensor_delay", {"delay_s": delay_s}), nominal


@pytest.mark.parametrize("delay_s,seed", [(0.0012, 57), (0.0027, 23)])
def test_truth_model_predicts_the_delayed_current_to_the_floor(delay_s, seed):
    truth, _ = _truth_and_analyst(delay_s)
    rec = to_recording(run_experiment(truth, "identification", 8.0, seed))
    fam = ShoulderFamily(truth)
    tg = fam.targets(rec, "short_horizon")
    pr = fam.predict(rec, "short_horizon")
    for mo in ("motor_right", "motor_left"):
        c = effort_channel(mo)
        r = tg[c] - pr[c]
        ok = np.isfinite(r)
        ratio = float(np.sqrt(np.mean(r[ok] ** 2)) / fam.noise_floor(rec, c))
        assert ratio < 1.5, (mo, ratio)
    # independent check of the alignment: the measured current is the drive's set-point, one sample
    # late (nominal drive), read delay_s later by linear interpolation (plus white sensor noise)
    u = np.asarray(rec.channels["motor_driver/applied/motor_right/effort"], float)
    lagged = np.concatenate([u[:1], u[:-1]])
    expect = np.interp(rec.t - delay_s, rec.t, lagged, left=lagged[0])
    meas = np.asarray(rec.channels[effort_channel("motor_right")], float)
    resid = meas - expect
    sigma = truth.robot.sensors.current_noise_a * truth.robot.motor.torque_constant_nm_per_a
    assert np.std(resid[10:]) < 1.2 * sigma, (np.std(resid[10:]), sigma)


def test_improve_finds_the_delay_and_ends_at_the_floor():
    truth, analyst = _truth_and_analyst(0.0012)
    rec = to_recording(run_experiment(truth, "identification", 8.0, 57))
    res = improve(ShoulderFamily(analyst), rec)
    added = [s["effect"] for s in res.steps[1:]]
    assert added == ["sensor_delay"], (added, res.verdict)
    assert res.verdict == NO_MISSING, (res.verdict, res.diagnoses[-1].floor_ratio)
    est = res.family.effects()["sensor_delay"]["delay_s"]
    assert abs(est - 0.0012) < 0.03 * 0.0012, est
    ratios = res.diagnoses[-1].floor_ratio
    for mo in ("motor_right", "motor_left"):
        assert ratios[effort_channel(mo)] < 1.5, ratios


@pytest.mark.parametrize("delay_s", [0.0, 0.0027])
def test_recording_cut_mid_move_keeps_the_efforts_at_the_floor(delay_s):
    # a recording that starts mid-move (here cut at 0.3 s, as data_check cuts a bad start): the
    # current sensed at its first rows follows set-points from before the cut; predicted from the
    # first set-point instead, one step of 0.07 N m at row 0 read 3.1x the floor on nominal data
    truth = load_model("nominal")
    if delay_s:
        truth = truth.added("sensor_delay", {"delay_s": delay_s})
    full = to_recording(run_experiment(truth, "identification", 8.0, 31))
    rec = full.slice(300, len(full))
    fam = ShoulderFamily(truth)
    tg = fam.targets(rec, "short_horizon")
    pr = fam.predict(rec, "short_horizon")
    for mo in ("motor_right", "motor_left"):
        c = effort_channel(mo)
        r = tg[c] - pr[c]
        ok = np.isfinite(r)
        ratio = float(np.sqrt(np.mean(r[ok] ** 2)) / fam.noise_floor(rec, c))
        assert ratio < 1.5, (mo, ratio)
