"""SyncStepper (shoulder_ros.sim.device_sync): plant_sim's stepping on its own clock or slaved to
the set-points, on synthetic times (deterministic)."""
import math

import numpy as np
import pytest

from shoulder_ros.sim.device_sync import SyncStepper

T = 1e-3


def run(stepper, loop_times, setpoint_times):
    """Feed loop ticks (one deadline each) and set-point arrivals in time order. Returns the step
    events (time, kind, n) and, after every event, the accounting residual and credit."""
    events = sorted([(t, 0) for t in loop_times] + [(t, 1) for t in setpoint_times])
    steps, credits = [], []
    for t, kind in events:
        if kind == 0:
            n = stepper.on_tick(t, 1)
            if n:
                steps.append((t, "tick", n))
        elif stepper.on_setpoint(t):
            steps.append((t, "setpoint", 1))
        assert stepper.steps + stepper.dropped + stepper.credit == stepper.periods
        credits.append(stepper.credit)
    return steps, np.array(credits)


def loop_grid(seconds, phase=0.0, late_max=0.0, seed=1):
    rng = np.random.default_rng(seed)
    k = np.arange(int(seconds / T))
    return k * T + phase + rng.uniform(0.0, late_max, k.size)


def test_clock_mode_is_the_old_deadline_accounting():
    s = SyncStepper(T, "clock", max_steps=3)
    assert s.on_tick(0.0, 1) == 1
    assert not s.on_setpoint(0.0004)  # only latched
    assert s.on_tick(0.001, 1) == 1
    assert s.on_tick(0.004, 3) == 3
    assert s.on_tick(0.009, 5) == 3 and s.dropped == 2
    assert s.steps + s.dropped == s.periods == 10 and s.credit == 0 and s.latched == 1


def test_command_mode_without_setpoints_steps_like_clock_mode():
    a, b = SyncStepper(T, "clock"), SyncStepper(T, "command")
    for i, d in enumerate([1, 1, 2, 1, 7, 1, 1]):
        assert a.on_tick(i * T, d) == b.on_tick(i * T, d)
    assert (a.steps, a.dropped) == (b.steps, b.dropped)


@pytest.mark.parametrize("phase", [0.05, 0.3, 0.5, 0.7, 0.95])
def test_1khz_master_with_jitter_every_setpoint_steps_at_once(phase):
    """5 s, the master writes at 1 kHz at an arbitrary phase to the device loop with +-0.25 period of
    jitter (arrivals cross the loop tick when phase is near 0 or 1): after slaving, every set-point
    runs its step on arrival, the loop adds none, and steps + dropped stay within one period of the
    periods elapsed."""
    rng = np.random.default_rng(7)
    loop = loop_grid(5.0 + 5 * T, late_max=0.1 * T)
    sp = np.arange(5000) * T + phase * T + rng.uniform(-0.25 * T, 0.25 * T, 5000) + 2 * T
    s = SyncStepper(T, "command", 3)
    steps, credit = run(s, loop, sp)
    assert credit.min() >= -1 and credit.max() <= 1
    assert abs(s.steps + s.dropped - s.periods) <= 1 and s.dropped == 0
    late = [e for e in steps if 5 * T < e[0] < sp[-1]]  # after slaving, before the master stops
    assert all(kind == "setpoint" for _, kind, _ in late)
    assert s.command_steps >= 4995 and s.latched <= 1


@pytest.mark.parametrize("second_at", [0.5, 0.55, 0.1, 0.9])
def test_master_writing_twice_per_period_never_runs_fast(second_at):
    """Writes at k T + 0.2 T and k T + (0.2 + second_at) T, plus jitter (5 s): simulated time stays
    within one period of the periods elapsed, one step per period, the other writes latched."""
    rng = np.random.default_rng(3)
    n = 5000
    base = np.arange(n) * T + 0.2 * T
    sp = np.concatenate([base, base + second_at * T]) + rng.uniform(-0.05 * T, 0.05 * T, 2 * n)
    loop = loop_grid(5.0 + 2 * T, late_max=0.05 * T)
    s = SyncStepper(T, "command", 3)
    _, credit = run(s, loop, sp)
    assert credit.min() >= -1 and credit.max() <= 1
    assert abs(s.steps + s.dropped - s.periods) <= 1
    assert s.latched >= n - 10 and s.command_steps >= n - 10


def test_step_grid_follows_setpoints_and_free_motion_resumes_when_the_master_stops():
    loop = loop_grid(0.1, phase=0.0)  # device loop ticks at k T
    sp = np.arange(20, 60) * T + 0.4 * T  # master at phase 0.4 from 20 ms to 60 ms, then stops
    s = SyncStepper(T, "command", 3)
    steps, _ = run(s, loop, sp)
    times = {round(t / T, 3): kind for t, kind, _ in steps}
    assert all(times[k] == "tick" for k in range(21))  # startup: free steps on the loop
    # the first set-point, 0.4 T after the loop step of period 20, runs the step of period 21 at once
    # (simulated time one period ahead of the loop grid), and so on: the loop adds no step
    assert all(times[k + 0.4] == "setpoint" for k in range(20, 60))
    assert not any(kind == "tick" for t, kind in times.items() if 21 <= t < 60)
    # last set-point 59.4; no set-point for more than 1.5 T: the loop steps again from 61 T on
    assert times.get(60.0) is None and all(times[k] == "tick" for k in range(61, 100))
    assert abs(s.steps + s.dropped - s.periods) <= 1


def test_setpoint_arriving_just_before_or_after_the_device_tick_steps_on_arrival():
    """Arrivals jitter across the loop tick: each one still runs its step (the credit goes to -1 at
    most: one period ahead), so the measurement never waits for the next tick."""
    loop = loop_grid(0.05)
    sp = [k * T + (0.02 if k % 2 else -0.02) * T for k in range(5, 45)]
    s = SyncStepper(T, "command", 3)
    steps, credit = run(s, loop, sp)
    # (the second one is latched: the loop's step at 5 T and the first set-point at 5.02 T already
    # took simulated time one period ahead)
    assert [t for t, kind, _ in steps if kind == "setpoint"] == pytest.approx(sp[:1] + sp[2:])
    assert not [t for t, kind, _ in steps if kind == "tick" and 6 * T < t < 45 * T]
    assert credit.min() >= -1


@pytest.mark.parametrize("phase", [0.3, 0.7])
def test_slow_master_and_overload_keep_simulated_time_with_wall_time(phase):
    # a master at 500 Hz: every set-point runs a step, the loop steps the periods in between
    loop = loop_grid(1.0, late_max=0.1 * T)
    sp = np.arange(0, 1.0, 2 * T) + phase * T
    s = SyncStepper(T, "command", 3)
    _, credit = run(s, loop, sp)
    assert abs(s.steps - s.periods) <= 1 and credit.max() <= 1 and credit.min() >= -1
    assert s.command_steps >= 490
    # a stalled tick serving 10 periods (master present): at most max_steps run, the rest dropped
    t = 1.0 + 10 * T
    s.on_setpoint(t - 0.5 * T)
    n = s.on_tick(t, 10)
    assert n == 3 and s.steps + s.dropped + s.credit == s.periods and s.credit <= 1


def test_rejects_unknown_mode():
    with pytest.raises(ValueError, match="sync"):
        SyncStepper(T, "fast")
    assert math.isfinite(SyncStepper(T).period_s)
