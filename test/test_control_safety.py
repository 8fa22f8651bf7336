"""Command validation, limits, watchdog and enable state (shoulder_ros.control.safety)."""
import math

import numpy as np
import pytest

from shoulder_ros.control.safety import (CommandRejected, SafetySupervisor, TorqueLimiter, validate_array_command,
                                         validate_named_command)


def test_named_command_reorders_by_name():
    out = validate_named_command(["motor_left", "motor_right"], [0.2, -0.1])
    assert out.tolist() == [-0.1, 0.2]


@pytest.mark.parametrize("names,values,reason", [
    (["motor_right", "motor_left"], [math.nan, 0.0], "NaN"),
    (["motor_right", "motor_left"], [0.0, math.inf], "inf"),
    (["motor_right", "motor_left"], [0.0, -math.inf], "inf"),
    (["motor_right", "elbow"], [0.0, 0.0], "unknown"),
    (["motor_right"], [0.0], "missing"),
    (["motor_right", "motor_left"], [0.0], "names but"),
    (["motor_right", "motor_right"], [0.0, 0.0], "duplicate"),
    ([], [], "missing"),
])
def test_named_command_rejections(names, values, reason):
    with pytest.raises(CommandRejected, match=reason):
        validate_named_command(names, values)


@pytest.mark.parametrize("values,reason", [([0.0], "1 values"), ([0.0, 0.0, 0.0], "3 values"),
                                           ([math.nan, 0.0], "NaN"), ([0.0, math.inf], "inf")])
def test_array_command_rejections(values, reason):
    with pytest.raises(CommandRejected, match=reason):
        validate_array_command(values)


def test_limiter_uses_tighter_of_torque_and_current_limit():
    lim = TorqueLimiter(torque_limit_nm=5.0, current_limit_a=20.0, torque_constant_nm_per_a=0.123)
    assert lim.limit_nm == pytest.approx(2.46)
    out, sat = lim.apply(np.array([3.0, -1.0]))
    assert sat and out.tolist() == pytest.approx([2.46, -1.0])
    assert lim.current_a(out)[0] == pytest.approx(20.0)
    out, sat = TorqueLimiter(1.0, 20.0, 0.123).apply(np.array([-3.0, 0.5]))
    assert sat and out.tolist() == [-1.0, 0.5]


def test_supervisor_enable_watchdog_and_limits():
    sup = SafetySupervisor(TorqueLimiter(1.0, 20.0, 0.123), watchdog_timeout_s=0.1, enabled=True)
    st = sup.output(0.0)
    assert st.watchdog_expired and st.applied_nm.tolist() == [0.0, 0.0]  # nothing commanded yet
    sup.accept(1.0, np.array([0.5, 2.0]))
    st = sup.output(1.05)
    assert not st.watchdog_expired and st.saturated and st.applied_nm.tolist() == [0.5, 1.0]
    st = sup.output(1.2)  # stale command -> zero torque, counted once
    assert st.watchdog_expired and st.applied_nm.tolist() == [0.0, 0.0]
    sup.output(1.3)
    assert sup.watchdog.trips == 1
    sup.accept(1.4, np.array([0.2, 0.1]))
    assert sup.output(1.41).applied_nm.tolist() == [0.2, 0.1]
    sup.set_enabled(False)
    sup.accept(1.42, np.array([0.2, 0.1]))
    st = sup.output(1.43)
    assert not st.enabled and st.applied_nm.tolist() == [0.0, 0.0]
    sup.set_enabled(True)  # disabling forgot the held command only until the next accept
    sup.accept(1.44, np.array([0.3, 0.1]))
    assert sup.output(1.45).applied_nm.tolist() == [0.3, 0.1]
    with pytest.raises(CommandRejected):
        sup.accept(1.5, np.array([math.nan, 0.0]))
