"""The in-process device emulator behind the MotorBackend interface (no ROS)."""
import numpy as np
import pytest

from shoulder_ros.control.backend import EmulatorBackend, MotorBackend


def test_emulator_steps_by_elapsed_time_and_holds_the_command():
    emu = EmulatorBackend("nominal", dt_s=1e-3, max_steps=3)
    assert isinstance(emu, MotorBackend) and not emu.set_reading_callback(lambda r: None)
    emu.write(10.0, np.zeros(2), True)
    assert emu.read() is not None and emu.steps == 0
    emu.write(10.0004, np.array([1.0, 1.0]), True)  # same device period: no step, no sample
    assert emu.steps == 0 and emu.read() is None
    for k in range(1, 201):
        emu.write(10.0 + 1e-3 * k, np.array([1.0, 1.0]), True)
    assert emu.steps == 200 and emu.dropped_steps == 0
    r = emu.read()
    assert r is not None and r.link_counts is not None
    # +1 A on both motors = +pitch torque (tau_p = 9 (tau_r + tau_l)); the link moved up in pitch only
    assert emu.last_signals["shoulder_pitch/position"] > 0.01
    assert abs(emu.last_signals["shoulder_yaw/position"]) < 1e-6
    assert r.current_a == pytest.approx([1.0, 1.0], abs=0.1)
    emu.write(10.0 + 0.2 + 0.05, np.zeros(2), True)  # a 50 ms stall: 3 steps, 47 dropped
    assert emu.steps == 203 and emu.dropped_steps == 47
    emu.write(10.0 + 0.2 + 0.051, np.zeros(2), False)
    assert emu.steps == 204
