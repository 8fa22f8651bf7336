"""The demo's checks (shoulder_ros.demo.demo_checks): pure functions over a stage summary."""
from __future__ import annotations

import copy
import math

import numpy as np
import pytest

from shoulder_ros.demo import STEP_WAIT_S, TOLERANCES, demo_checks, expected_teleop_motion, offline_step_error_deg

L_O = 0.315


def _good() -> dict:
    return {
        "ros": {
            "step": {"target_deg": [20.0, -10.0], "final_deg": [19.9, -10.05], "error_deg": 0.1, "wait_s": 2.0},
            "teleop": {"pitch_change_deg": 12.9, "yaw_change_deg": 0.7, "expected_pitch_change_deg": 13.0,
                       "expected_yaw_change_deg": 0.8},
            "bag": {"counts": {"joint_states": 5500, "motor_driver/applied": 5500, "motor_commands": 5400,
                               "joint_command": 140, "diagnostics": 30},
                    "rates_hz": {"joint_states": 998.0, "motor_driver/applied": 997.0, "motor_commands": 990.0,
                                 "joint_command": 25.0, "diagnostics": 5.0},
                    "expected_topics": ["joint_states", "motor_driver/applied", "motor_commands", "joint_command",
                                        "diagnostics"],
                    "sim_time_ratio": 0.999},
        },
        "analysis": {"first_verdict": "missing: motor_friction", "final_verdict": "no significant missing effect",
                     "fitted": 0.0201, "nrmse_before": 0.5, "nrmse_after": 0.01},
    }


def _failed(summary: dict) -> list[str]:
    return [c.line() for c in demo_checks(summary) if not c.ok]


def test_good_summary_passes_every_check():
    checks = demo_checks(_good())
    assert len(checks) == 3 + 1 + 3 + 2 + 4
    assert all(c.ok for c in checks), [c.line() for c in checks if not c.ok]
    assert all(c.line().startswith("demo check passed: ") for c in checks)


@pytest.mark.parametrize("path, value, expect", [
    (("ros", "step", "error_deg"), 84.0, "demo check failed: step error after 2 s (max over pitch, yaw; deg) = 84, "
                                          "expected <= 1 deg"),
    (("ros", "teleop", "pitch_change_deg"), 0.35, "demo check failed: teleop pitch change (deg) = 0.35, "
                                                  "expected 13.00 deg +- 25 %"),
    (("ros", "teleop", "pitch_change_deg"), 16.5, "teleop pitch change (deg) = 16.5"),
    (("ros", "teleop", "yaw_change_deg"), 2.0, "teleop yaw change (deg) = 2, expected 0.80 +- 1 deg"),
    (("ros", "bag", "rates_hz", "motor_commands"), 700.0, "bag motor_commands rate (Hz) = 700, expected >= 900 Hz"),
    (("ros", "bag", "counts", "joint_command"), 12, "bag joint_command messages = 12, expected >= 76"),
    (("ros", "bag", "counts", "diagnostics"), 0, "bag topics without messages = ['diagnostics']"),
    (("ros", "bag", "sim_time_ratio"), 0.88, "plant simulated time / wall time (joint_states stamps / receive times) "
                                             "= 0.88, expected >= 0.95"),
    (("analysis", "first_verdict"), "missing: payload", "first diagnosis = missing: payload"),
    (("analysis", "fitted"), 0.03, "fitted coulomb_friction_nm (N m) = 0.03, expected 0.02 +- 15 %"),
    (("analysis", "fitted"), None, "fitted coulomb_friction_nm (N m) = none"),
    (("analysis", "final_verdict"), "missing: cable_slack", "final verdict = missing: cable_slack"),
    (("analysis", "nrmse_after"), 0.4, "error after / before improve (nrmse) = 0.8, expected <= 0.5"),
])
def test_each_check_fails_alone_with_a_clear_line(path, value, expect):
    s = copy.deepcopy(_good())
    d = s
    for k in path[:-1]:
        d = d[k]
    d[path[-1]] = value
    failed = _failed(s)
    if path[-1] == "error_deg":  # an unsettled step also leaves the teleop motion unjudged (see below)
        failed = [ln for ln in failed if "teleop" not in ln]
    assert len(failed) == 1, failed
    assert failed[0].startswith("demo check failed: ") and expect in failed[0], failed[0]


def test_missing_stages_have_no_checks_and_tolerances_are_the_stated_ones():
    assert demo_checks({}) == []
    assert len(demo_checks({"analysis": _good()["analysis"]})) == 4
    loose = dict(TOLERANCES, step_error_deg=100.0)
    s = _good()
    s["ros"]["step"]["error_deg"] = 84.0
    assert _failed(s) and all(c.ok for c in demo_checks(s, loose))


def test_expected_teleop_motion_closed_form_at_zero_yaw():
    """At yaw 0 the least-squares rate of a +Y twist is pitch' = v cos(pitch)/l, yaw' = 0 (the
    part of the twist along the sphere), so atanh(sin pitch) grows by v t / l exactly."""
    p0 = math.radians(20.0)
    dp, dy = expected_teleop_motion(p0, 0.0, 0.05, 1.5, L_O)
    assert dy == pytest.approx(0.0, abs=1e-15)
    assert dp == pytest.approx(math.asin(math.tanh(math.atanh(math.sin(p0)) + 0.05 * 1.5 / L_O)) - p0, abs=1e-12)


def test_expected_teleop_motion_against_hand_derived_rates():
    """J's columns are orthogonal (J^T J = diag(l^2 cy^2, l^2)), so the least-squares rates are
    pitch' = v cp / (l cy), yaw' = -v sp sy / l; integrated by scipy independently."""
    from scipy.integrate import solve_ivp

    v = 0.05
    q0 = [math.radians(20.0), math.radians(-10.0)]
    sol = solve_ivp(lambda _t, q: [v * math.cos(q[0]) / (L_O * math.cos(q[1])), -v * math.sin(q[0]) * math.sin(q[1]) / L_O],
                    (0.0, 1.5), q0, rtol=1e-11, atol=1e-12)
    dp, dy = expected_teleop_motion(q0[0], q0[1], v, 1.5, L_O)
    np.testing.assert_allclose([dp, dy], sol.y[:, -1] - q0, atol=1e-9)
    assert math.degrees(dp) == pytest.approx(13.0, abs=1.0)  # the "expected about 13"


def test_teleop_motion_of_an_unsettled_step_is_not_a_pass():
    """The twist starts where the step ended; a step that had not settled moves the link during
    the twist by itself (a late step: 11 deg of pitch while teleop did nothing, inside the band)."""
    s = _good()
    s["ros"]["step"]["error_deg"] = 20.25
    lines = _failed(s)
    assert any(ln.startswith("demo check failed: teleop pitch change (deg) = 12.9, expected 13.00 deg +- 25 % after a "
                             "settled step (the step's error was 20.2 deg") for ln in lines), lines
    assert any(ln.startswith("demo check failed: teleop yaw change (deg)") for ln in lines), lines


def test_step_tolerance_against_the_same_loop_offline():
    """The step tolerance is attainable and not slack: the demo's loop offline (no DDS) is well
    inside it at the end of the wait, and a step arriving more than 1.75 s late (0.25 s of
    response left) is outside it."""
    at_end, late = offline_step_error_deg((STEP_WAIT_S, 0.25))
    assert at_end <= 0.5 * TOLERANCES["step_error_deg"], at_end
    # outside it (1.55 deg with the controller's 2 rad/s reference slew limit, which also removes
    # the saturated overshoot: 3.1 deg without it)
    assert late > TOLERANCES["step_error_deg"], late

