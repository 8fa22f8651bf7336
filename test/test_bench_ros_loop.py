"""The latency arithmetic of benchmarks/ros_loop.py on synthetic timing traces whose delays are known
by construction: command -> applied 0.2 ms, a stale sample (still the previous command's torques)
stamped 0.3 ms after the command arriving at the controller after 0.6 ms, the sample that used the
command stamped at 0.6 ms arriving after 0.9 ms (each 0.15 ms to the driver, 0.05 ms in it, 0.1 ms
to the controller). The benchmark must report exactly these, count nothing
outside the window, and refuse a trace that overflowed."""
from __future__ import annotations

import importlib.util
import os

import numpy as np
import pytest

from shoulder_ros.nodes.timing_trace import TimingTrace

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


@pytest.fixture()
def ros_loop(tmp_path, monkeypatch):
    spec = importlib.util.spec_from_file_location("ros_loop_bench", os.path.join(ROOT, "benchmarks", "ros_loop.py"))
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    monkeypatch.setattr(mod, "trace_file", lambda layout, name: tmp_path / f"{layout}_{name}.npz")
    return mod


def _write_traces(mod, n: int = 200, t0: float = 1.8e9, max_events: int = 600_000) -> float:
    ms = 1e-3
    ctl = TimingTrace(str(mod.trace_file("x", "joint_controller")), {
        "command": ("stamp_s", "effort_right_nm", "effort_left_nm"),
        "state": ("arrival_s", "stamp_s", "effort_right_nm", "effort_left_nm")}, max_events=max_events)
    drv = TimingTrace(str(mod.trace_file("x", "motor_driver")), {
        "applied": ("stamp_s", "effort_right_nm", "effort_left_nm"),
        "reading": ("arrival_s", "stamp_s", "published_s")}, max_events=max_events)
    plant = TimingTrace(str(mod.trace_file("x", "plant_sim")), {
        "sample": ("setpoint_stamp_s", "setpoint_arrival_s", "published_s", "steps")}, max_events=max_events)
    eff = lambda k: (0.01 + 1e-4 * k, -0.02 - 1e-4 * k)  # noqa: E731  unique per command
    for k in range(n):
        t = t0 + k * ms
        ctl.add("command", t, *eff(k))
        drv.add("applied", t + 0.2 * ms, *eff(k))
        plant.add("sample", t + 0.18 * ms, t + 0.25 * ms, t + 0.6 * ms, 1)  # set-point sent, arrived; step published
        for stamp, e in ((t + 0.3 * ms, eff(k - 1)), (t + 0.6 * ms, eff(k))):  # stale, then the one using k
            drv.add("reading", stamp + 0.15 * ms, stamp, stamp + 0.2 * ms)  # arrival, sample stamp, published
            ctl.add("state", stamp + 0.3 * ms, stamp, *e)
    for tr in (ctl, drv, plant):
        tr.save()
    return t0


def test_latencies_from_traces_are_the_constructed_ones(ros_loop):
    t0 = _write_traces(ros_loop)
    window = (t0 + 0.0105, t0 + 0.1908)  # commands 11..190; the stale sample of 190 arrives inside, its fresh one not
    rec, hops = ros_loop.traced_records("x", *window)
    assert len(rec["cmd"]) == 180
    out = ros_loop.summarize("one_process", rec, hops, 0.18, {}, {"stack": 50.0}, {}, 0.0, 0.0, "trace")
    assert out["matched_commands"] == 180
    assert out["latency_command_to_applied_p50_ms"] == pytest.approx(0.2, abs=1e-3)
    assert out["latency_applied_to_sample_p50_ms"] == pytest.approx(0.1, abs=1e-3)  # the stale sample is first
    assert out["latency_p50_ms"] == pytest.approx(0.6, abs=1e-3)
    assert out["latency_reflected_p50_ms"] == pytest.approx(0.9, abs=1e-3)
    assert out["latency_reflected_p99_ms"] == pytest.approx(0.9, abs=1e-3)
    assert out["commands_never_reflected"] == 1  # the last: its measurement arrived after the window closed
    assert out["commands_never_applied"] == 0
    assert hops["plant_step_p50_ms"] == pytest.approx(0.35, abs=1e-3)
    assert hops["setpoint_to_plant_p50_ms"] == pytest.approx(0.07, abs=1e-3)
    assert hops["sample_to_driver_p50_ms"] == pytest.approx(0.15, abs=1e-3)
    assert hops["driver_reading_to_joint_states_p50_ms"] == pytest.approx(0.05, abs=1e-3)
    assert hops["joint_states_to_controller_p50_ms"] == pytest.approx(0.1, abs=1e-3)
    assert out["latency_from"] == "trace" and not out["meets_targets"]["rate"]  # no diagnostics: no rate


def test_a_full_trace_is_refused(ros_loop):
    t0 = _write_traces(ros_loop, n=50, max_events=40)
    with pytest.raises(RuntimeError, match="dropped"):
        ros_loop.traced_records("x", t0, t0 + 1.0)


def test_a_missing_trace_is_refused(ros_loop):
    with pytest.raises(RuntimeError, match="wrote no timing trace"):
        ros_loop.traced_records("x", 0.0, 1.0)
