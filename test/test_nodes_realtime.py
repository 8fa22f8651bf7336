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
        initial = [os.sched_getscheduler(0), os.sched_getparam(0).sched_priority]
        done, tids = threading.Event(), {}
        def worker(key, started):
            tids[key] = threading.get_native_id()
            started.set()
            done.wait(10)
        def start(key):
            started = threading.Event()
            th = threading.Thread(target=worker, args=(key, started))
            th.start()
            started.wait(10)
            return th
        before = start("before")
        try:
            summary = set_process_fifo_priority(7)
        except PermissionError as exc:
            summary = "refused: " + str(exc)
        after = start("after")
        pol = {k: [os.sched_getscheduler(t), os.sched_getparam(t).sched_priority]
               for k, t in dict(tids, main=threading.get_native_id()).items()}
        done.set(); before.join(); after.join()
        print(json.dumps({"summary": summary, "pol": pol, "fifo": os.SCHED_FIFO, "initial": initial}))
    """)
    if r["summary"].startswith("refused"):  # e.g. CI as a user without CAP_SYS_NICE: nothing changed
        assert "CAP_SYS_NICE" in r["summary"] and "ulimit -r" in r["summary"]
        assert all(p == r["initial"] for p in r["pol"].values()), r
    else:
        assert r["summary"].startswith("SCHED_FIFO 7 (") and "threads" in r["summary"]
        assert all(p == [r["fifo"], 7] for p in r["pol"].values()), r


@pytest.mark.parametrize("bad", [0, 100, -3, 5.0, "50"])
def test_fifo_priority_out_of_range_is_refused_before_touching_anything(bad):
    before = (os.sched_getscheduler(0), os.sched_getparam(0).sched_priority)
    with pytest.raises(ValueError, match="1-99"):
        set_process_fifo_priority(bad)
    assert (os.sched_getscheduler(0), os.sched_getparam(0).sched_priority) == before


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
    with pytest.raises(ValueError, match="__"):
        TimingTrace(str(tmp_path / "u"), {"a__b": ("t",)})


@pytest.mark.ros
def test_traces_of_a_running_loop_agree_with_the_nodes(ros_context, tmp_path):
    """motor_driver (emulator backend) + joint_controller in one executor with timing traces: the
    controller traced every command it published and the driver every hardware write and sample; every
    joint_states the controller traced was published by the driver (same sample stamp) before it
    arrived, and each sample was published after it arrived at the driver."""
    from node_helpers import make_executor, shutdown, spin_until
    from shoulder_ros.nodes.joint_controller import JointController
    from shoulder_ros.nodes.motor_driver import MotorDriver

    ct, dt = tmp_path / "controller.npz", tmp_path / "driver.npz"
    drv = MotorDriver(context=ros_context, parameter_overrides={
        "backend": "emulator", "emulator_model": "nominal", "loop_mode": "timer", "timing_trace_file": str(dt)})
    ctl = JointController(context=ros_context, parameter_overrides={"loop_mode": "timer", "timing_trace_file": str(ct)})
    assert "SCHED_FIFO" not in drv.realtime_setup and "cpu_dma_latency" not in drv.realtime_setup  # defaults: untouched
    assert drv._realtime.request is None and not drv._realtime._fifo  # nothing held
    ex = make_executor(ros_context, drv, ctl)
    try:
        # by the loops' own counts (a loaded machine runs fewer ticks in any wall-clock window)
        assert spin_until(ex, lambda: ctl.published > 150 and ctl.states_received > 150, 120.0)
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


@pytest.mark.ros
def test_a_traced_controller_still_refuses_malformed_joint_states(ros_context, tmp_path):
    """Tracing must not change what the controller does with a joint_states lacking the contract
    joints: a throttled warning, no feedback, no trace row, no exception out of the callback."""
    from sensor_msgs.msg import JointState
    from shoulder_ros.nodes.joint_controller import JointController

    ctl = JointController(context=ros_context, parameter_overrides={"timing_trace_file": str(tmp_path / "c.npz")})
    try:
        ctl._on_states(JointState(name=["shoulder_pitch", "motor_right"], position=[0.0, 0.0], velocity=[0.0, 0.0],
                                  effort=[0.0, 0.0]))
        assert ctl.feedback is None and ctl.trace.rows("state") == 0
        good = JointState(name=["shoulder_pitch", "shoulder_yaw", "motor_right", "motor_left"], position=[0.0] * 4,
                          velocity=[0.0] * 4, effort=[0.0, 0.0, 0.25, -0.5])
        ctl._on_states(good)
        assert ctl.feedback is not None and ctl.trace.rows("state") == 1
        assert list(ctl.trace.arrays()["state"][0, 2:]) == [0.25, -0.5]  # motor efforts, by name
    finally:
        ctl.destroy_node()


def test_realtime_grants_restore_the_process_scheduling_after_the_last():
    """Two nodes' grants in one process (the in-process stack): the scheduling stays FIFO until the
    last is released, then every thread (one started under FIFO too) is back to what it was, and a
    process started after that is not SCHED_FIFO (a FIFO test process had handed its policy to its
    CPU hogs, which then held both cores; issue 10's live proof hung). Where the system refuses
    FIFO nothing changes."""
    r = _run_child("""
        import json, os, subprocess, sys, threading
        from shoulder_ros.nodes.realtime import configure_realtime, release_realtime
        class N:
            def get_logger(self):
                class L:
                    def warning(self, m): pass
                return L()
        initial = [os.sched_getscheduler(0), os.sched_getparam(0).sched_priority]
        s1, g1 = configure_realtime(N(), 9)
        s2, g2 = configure_realtime(N(), 9)
        done, tids = threading.Event(), {}
        def worker():
            tids["later"] = threading.get_native_id()
            done.wait(10)
        th = threading.Thread(target=worker); th.start()
        while "later" not in tids: pass
        pol = lambda t: [os.sched_getscheduler(t), os.sched_getparam(t).sched_priority]
        after_one = None
        release_realtime(g1)
        after_one = pol(0)
        release_realtime(g2)
        release_realtime(g2)  # idempotent
        after_all = [pol(0), pol(tids["later"])]
        child = subprocess.run([sys.executable, "-c", "import os; print(os.sched_getscheduler(0))"],
                               capture_output=True, text=True).stdout.strip()
        done.set(); th.join()
        print(json.dumps({"s1": s1, "after_one": after_one, "after_all": after_all, "child": int(child),
                          "initial": initial, "fifo": os.SCHED_FIFO}))
    """)
    if "refused" in r["s1"]:
        assert r["after_one"] == r["initial"] and r["after_all"] == [r["initial"], r["initial"]]
    else:
        assert r["s1"].startswith("SCHED_FIFO 9") and r["after_one"] == [r["fifo"], 9]
        assert r["after_all"] == [r["initial"], [os.SCHED_OTHER, 0]], r  # the later thread: the default
    assert r["child"] != r["fifo"]
