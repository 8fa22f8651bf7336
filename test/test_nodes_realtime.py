"""Real-time settings of the loop nodes (shoulder_ros/nodes/realtime.py) and the in-node timing trace
(shoulder_ros/nodes/timing_trace.py): SCHED_FIFO reaches every thread of a process (checked in a
child process, never in the test process), the PM QoS request writes an s32 and is released, the
trace keeps what was recorded, caps its size and refuses wrong rows; in a node, the trace agrees
with the node's own counters and with causality (sent before received)."""
from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from shoulder_ros.nodes.realtime import CpuLatencyRequest, set_process_fifo_priority
from shoulder_ros.nodes.timing_trace import TimingTrace, load_trace

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _run_child(code: str) -> dict:
    out = subprocess.run([sys.executable, "-c", textwrap.dedent(code)], capture_output=True, text=True, timeout=60,
                         cwd=ROOT, env=dict(os.environ, PYTHONPATH=ROOT))
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_fifo_priority_reaches_every_thread_or_is_refused_cleanly():
    """In a child process with a thread started before and one after: all SCHED_FIFO at the priority
    (threads started later inherit it), or, where the system refuses, PermissionError with the
    remedy and every thread still SCHED_OTHER."""
    r = _run_child("""
        import json, os, threading
        from shoulder_ros.nodes.realtime import set_process_fifo_priority
        ev, tids = threading.Event(), {}
        def worker(key):
            tids[key] = threading.get_native_id()
            ev.wait(10)
        before = threading.Thread(target=worker, args=("before",)); before.start()
        while "before" not in tids: pass
        try:
            summary = set_process_fifo_priority(7)
        except PermissionError as exc:
            summary = "refused: " + str(exc)
        after = threading.Thread(target=worker, args=("after",)); after.start()
        while "after" not in tids: pass
        pol = {k: (os.sched_getscheduler(t), os.sched_getparam(t).sched_priority)
               for k, t in dict(tids, main=threading.get_native_id()).items()}
        ev.set(); before.join(); after.join()
        print(json.dumps({"summary": summary, "pol": pol, "fifo": os.SCHED_FIFO, "other": os.SCHED_OTHER}))
    """)
    if r["summary"].startswith("refused"):
        assert "CAP_SYS_NICE" in r["summary"] and "ulimit -r" in r["summary"]
        assert all(p == [r["other"], 0] for p in r["pol"].values()), r
    else:
        assert r["summary"].startswith("SCHED_FIFO 7 (") and "threads" in r["summary"]
        assert all(p == [r["fifo"], 7] for p in r["pol"].values()), r


@pytest.mark.parametrize("bad", [0, 100, -3, 5.0, "50"])
def test_fifo_priority_out_of_range_is_refused_before_touching_anything(bad):
    with pytest.raises(ValueError, match="1-99"):
        set_process_fifo_priority(bad)
    assert os.sched_getscheduler(0) == os.SCHED_OTHER


def test_cpu_latency_request_writes_an_s32_and_releases(tmp_path):
    dev = tmp_path / "cpu_dma_latency"
    dev.write_bytes(b"")
    req = CpuLatencyRequest(25, device=str(dev))
    assert req.active
    req.release()
    req.release()  # idempotent
    assert not req.active
    assert int.from_bytes(dev.read_bytes(), sys.byteorder, signed=True) == 25 and len(dev.read_bytes()) == 4
    with pytest.raises(ValueError, match=">= 0"):
        CpuLatencyRequest(-1, device=str(dev))
    with pytest.raises(FileNotFoundError, match="does not exist"):
        CpuLatencyRequest(0, device=str(tmp_path / "missing"))


def test_timing_trace_round_trip_cap_and_bad_rows(tmp_path):
    tr = TimingTrace(str(tmp_path / "sub" / "t"), {"a": ("t_s", "x"), "b": ("t_s",)}, max_events=3)
    assert tr.path.endswith("t.npz")
    rows = [(1.5, 2.0), (2.5, -1.0), (3.5, np.nan), (4.5, 9.0), (5.5, 9.0)]
    for r in rows:
        tr.add("a", *r)
    tr.add("b", 1e9 + 0.25)
    with pytest.raises(ValueError, match="fields"):
        tr.add("b", 1.0, 2.0)
    with pytest.raises(KeyError):
        tr.add("c", 1.0)
    assert tr.rows("a") == 3 and tr.dropped == {"a": 2, "b": 0}
    back = load_trace(tr.save())
    np.testing.assert_array_equal(back["a"]["t_s"], [1.5, 2.5, 3.5])
    np.testing.assert_array_equal(back["a"]["x"], [2.0, -1.0, np.nan])
    assert int(back["a"]["_dropped"]) == 2 and int(back["b"]["_dropped"]) == 0
    assert back["b"]["t_s"][0] == pytest.approx(1e9 + 0.25, abs=1e-6)  # seconds since the epoch keep us resolution
    assert not list((tmp_path / "sub").glob("*partial*"))
    with pytest.raises(ValueError):
        TimingTrace("", {"a": ("t",)})


@pytest.mark.ros
def test_traces_of_a_running_loop_agree_with_the_nodes(ros_context, tmp_path):
    """motor_driver (emulator backend) + joint_controller in one executor with timing traces: the
    controller traced every command it published and the driver every hardware write and sample; every
    joint_states the controller traced was published by the driver (same sample stamp) before it
    arrived, and each sample was published after it arrived at the driver."""
    from node_helpers import make_executor, shutdown, spin_for
    from shoulder_ros.nodes.joint_controller import JointController
    from shoulder_ros.nodes.motor_driver import MotorDriver

    ct, dt = tmp_path / "controller.npz", tmp_path / "driver.npz"
    drv = MotorDriver(context=ros_context, parameter_overrides={
        "backend": "emulator", "emulator_model": "nominal", "loop_mode": "timer", "timing_trace_file": str(dt)})
    ctl = JointController(context=ros_context, parameter_overrides={"loop_mode": "timer", "timing_trace_file": str(ct)})
    assert "SCHED_OTHER" in drv.scheduling and "cpu_dma_latency" not in drv.scheduling  # defaults: untouched
    ex = make_executor(ros_context, drv, ctl)
    try:
        spin_for(ex, 1.5)
        published, writes, states = ctl.published, drv.writes, drv.states_published
    finally:
        shutdown(ex, drv, ctl)
    c, d = load_trace(str(ct)), load_trace(str(dt))
    assert published > 100 and c["command"]["stamp_s"].size == published
    assert d["applied"]["stamp_s"].size == writes and d["reading"]["stamp_s"].size == states
    assert np.all(np.diff(c["command"]["stamp_s"]) > 0)
    # every applied torque pair the driver wrote after the first command is one the controller sent (or zero)
    sent = set(zip(c["command"]["effort_right_nm"], c["command"]["effort_left_nm"]))
    late = d["applied"]["stamp_s"] > c["command"]["stamp_s"][0]
    wrote = set(zip(d["applied"]["effort_right_nm"][late], d["applied"]["effort_left_nm"][late]))
    assert wrote <= sent | {(0.0, 0.0)}  # torque limit 2 N m: the PD holding still stays well inside it
    rd, st = d["reading"], c["state"]
    assert np.all(rd["published_s"] >= rd["arrival_s"])
    # match on the sample stamp (the same ns integer, made seconds on two paths: within 1 us; samples are 1 ms apart)
    order = np.argsort(rd["stamp_s"])
    stamps, published_s = rd["stamp_s"][order], rd["published_s"][order]
    i = np.clip(np.searchsorted(stamps, st["stamp_s"]), 1, stamps.size - 1)
    i = np.where(np.abs(stamps[i - 1] - st["stamp_s"]) < np.abs(stamps[i] - st["stamp_s"]), i - 1, i)
    assert st["arrival_s"].size > 100 and np.all(np.abs(stamps[i] - st["stamp_s"]) < 1e-6)
    assert np.all(st["arrival_s"] >= published_s[i])
