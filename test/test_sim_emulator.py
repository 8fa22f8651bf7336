"""The in-process device emulator behind the MotorBackend interface (no ROS): clock stepping by
elapsed time with dropped periods logged, lockstep stepping, and the same device stepping as the
plant's own per-call path."""
import numpy as np
import pytest

from shoulder_ros.control.backend import MotorBackend
from shoulder_ros.model import Plant, load_model
from shoulder_ros.sim.emulator import EmulatorBackend


class FakeClock:
    """The emulator's clock, moved only by the test."""

    def __init__(self, t: float) -> None:
        self.t = t

    def __call__(self) -> float:
        return self.t


def test_emulator_steps_by_elapsed_time_and_holds_the_command():
    clock = FakeClock(10.0)
    emu = EmulatorBackend("nominal", dt_s=1e-3, max_steps=3, clock=clock)
    assert isinstance(emu, MotorBackend) and not emu.set_reading_callback(lambda r: None)
    emu.configure()
    emu.activate()
    emu.write(np.zeros(2), True)
    r0 = emu.read()
    assert r0 is not None and r0.stamp_s == 10.0 and emu.steps == 0
    clock.t = 10.0004
    emu.write(np.array([1.0, 1.0]), True)  # same device period: no step, no sample
    assert emu.steps == 0 and emu.read() is None
    for k in range(1, 201):
        clock.t = 10.0 + 1e-3 * k
        emu.write(np.array([1.0, 1.0]), True)
    assert emu.steps == 200 and emu.dropped_steps == 0
    r = emu.read()
    assert r is not None and r.link_counts is not None
    assert r.stamp_s == pytest.approx(10.2, abs=1e-9) and emu.device_time_s() == pytest.approx(10.2, abs=1e-9)
    # +1 A on both motors = +pitch torque (tau_p = 9 (tau_r + tau_l)); the link moved up in pitch only
    assert emu.last_signals["shoulder_pitch/position"] > 0.01
    assert abs(emu.last_signals["shoulder_yaw/position"]) < 1e-6
    assert r.current_a == pytest.approx([1.0, 1.0], abs=0.1)
    clock.t = 10.0 + 0.2 + 0.05
    emu.write(np.zeros(2), True)  # a 50 ms stall: 3 steps, 47 dropped, logged as one gap
    assert emu.steps == 203 and emu.dropped_steps == 47
    gaps = emu.device.take_gaps()
    assert len(gaps) == 1 and gaps[0].reason == "dropped_steps:47"
    assert gaps[0].t0_s == pytest.approx(10.2, abs=1e-9)  # at the device time of the stall, not the wall's
    # the device clock slowed: 203 steps of device time after 250 ms of the clock
    assert emu.device_time_s() == pytest.approx(10.203, abs=1e-9)
    clock.t = 10.0 + 0.2 + 0.051
    emu.write(np.zeros(2), False)
    assert emu.steps == 204


def test_lockstep_runs_one_step_per_write_like_the_plant():
    """Each lockstep write is one step of Plant.step under that write's torque (K_t x current),
    sampled after the step; an inactive backend sends zero current, amplifiers off."""
    cfg = load_model("nominal")
    emu = EmulatorBackend(cfg, dt_s=1e-3, stepping="lockstep", origin_s=5.0)
    emu.configure()
    r = emu.read()
    assert r is not None and r.stamp_s == 5.0  # the state at the origin, before any write
    plant = Plant(cfg)
    x = plant.rest_state(0.0, 0.0)
    kt = cfg.robot.motor.torque_constant_nm_per_a
    rng = np.random.default_rng(1)
    emu.write(np.array([3.0, 3.0]), True)  # inactive: zero current, disabled
    x = plant.step(x, motor_torque_nm=np.zeros(2), dt_s=1e-3, enabled=False, t_s=0.0)
    emu.activate()
    t = 1e-3
    for _ in range(50):
        cur = rng.normal(0.0, 2.0, 2)
        emu.write(cur, True)
        assert emu.device_time_s() == pytest.approx(5.0 + t, abs=1e-12)  # the step it acts on starts there
        x = plant.step(x, motor_torque_nm=kt * cur, dt_s=1e-3, enabled=True, t_s=t)
        t += 1e-3
        assert np.array_equal(emu.device.x, x)
        r = emu.read()
        assert r.stamp_s == pytest.approx(5.0 + t, abs=1e-12) and emu.read() is None
    emu.deactivate()
    assert emu.state == "inactive" and emu.device.current_a == (0.0, 0.0) and not emu.device.enabled
