"""ROS loop benchmark: plant_sim (nominal) + motor_driver (sim backend) + joint_controller at 1 kHz.

Two layouts on an isolated domain (localhost discovery):

- ``one_process``: the three nodes in one child process, one executor (the nodes' own
  :func:`shoulder_ros.nodes.common.make_executor`, i.e. rclpy's EventsExecutor);
- ``multi_process``: each node its own process (``python -m shoulder_ros.nodes.<name>``).

The benchmark process itself is the probe (a separate process in both layouts, so it does not load
the stack's executor). The controller runs a small multisine excitation so commands change every
tick. Measured over ``--seconds`` (default 60) after a warm-up:

- loop rate, period p50/p99/max and stalls (periods > 10 ms) of each node, from the nodes' own
  tick histories (:meth:`RateLoop.window_stats`, reported on ``diagnostics``). The driver applies
  commands on arrival (``write_on_command``), so its tick mostly only checks the watchdog; its real
  output rate is reported as ``hardware_write_*`` (from the stamps of ``motor_driver/applied``);
- latency command -> applied: ``motor_commands`` header stamp (controller publish time) to the
  header stamp of the ``motor_driver/applied`` message carrying the identical torques (driver send
  time); both stamped by the nodes with the same system clock;
- latency applied -> joint_states: from that applied stamp to the arrival at the probe of the first
  ``joint_states`` whose sample time (header stamp) is not earlier than it, i.e. the first
  measurement that can reflect the command (plant_sim runs with ``stamp_clock: wall`` here so sample
  stamps are wall-clock); ``latency_*`` = command -> joint_states (the sum path);
- CPU per node: ``/proc/<pid>/stat`` time over the window for processes; in one process the
  thread CPU spent in each node's ticks (subscription callbacks not included) plus the process total;
- contention: the time each stack process's main thread spent runnable but waiting for a CPU
  (``/proc/<pid>/task/<pid>/schedstat``, percent of the window) and the CPU used meanwhile by every
  other process on the machine (``/proc/stat`` minus the stack and the probe). The VM has two cores
  shared with other work; a loop whose thread waits for a CPU misses deadlines whatever it does.

Loops: the deadline loops catch up a backlog of up to ``loop_max_catch_up`` (default 5) periods
(see :class:`shoulder_ros.nodes.common.RateLoop`), so jitter of a few periods costs no iteration;
``missed_deadlines_total`` counts only the skipped ones (since the node started, warm-up included).

Multi-process latency floor (measured 2026-12-15 while two CPU-bound processes of other work used
the two cores, load average 4-6). The path command -> joint_states crosses four DDS hops between
Python processes: controller -> driver (``motor_commands``), driver -> plant
(``hw/current_setpoint``), plant -> driver (``hw/encoders``), driver -> probe (``joint_states``),
plus the wait for the plant's next tick. One hop (publish to callback, EventsExecutor in both
processes, 4-joint JointState at 1 kHz, ping-pong) costs 0.14 ms p50 (round trip 0.26 ms, p90
0.34 ms); inside the running stack a hop measured 0.2-0.5 ms p50 (the receiving process is often
busy or waiting for a CPU). The plant's wait is set by the relative phase of the processes' loops,
fixed by their start times: applied -> joint_states p50 was 0.62, 0.95, 1.03 and 0.99 ms in four
10 s runs at the same load (command -> joint_states 0.99-1.63 ms). A fixed or adaptive plant
phase right after the set-point arrives was tried and not kept: set-point arrival phases at the
plant were spread nearly uniformly over the period under that load (circular concentration 0.16),
fixed phases helped in some runs only, and the best honest value depends on the hop cost, i.e. on
the load. Note that the first sample stamped after the applied time did not yet use the new
set-point in 16-46 % of the commands (its set-point was still in flight), so applied ->
joint_states is a lower bound of the time until a measurement reflects the command. The floor of
command -> joint_states is four hops plus the tick work: an estimated 0.8-1.0 ms with an ideal
phase on idle cores, 1.0-1.6 ms measured with the random phase under load; the 1 ms target is met in one process
(one executor, no inter-process wake-ups), not reliably across processes in Python on 2 cores.

Writes ``benchmarks/results/ros_loop.json`` and prints it. Runs with no arguments in about 3 minutes.
"""
from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

NODES = ["plant_sim", "motor_driver", "joint_controller"]
CLASSES = {"plant_sim": "PlantSim", "motor_driver": "MotorDriver", "joint_controller": "JointController"}
TARGETS = {"rate_hz_min": 990.0, "period_p99_ms_max": 2.5, "latency_p50_ms_max": 1.0}


def node_params(seconds: float, loop_mode: str | None = None, write_on_command: bool = True) -> dict[str, dict]:
    """Parameter overrides of the three nodes (``loop_mode`` None: the nodes' default)."""
    window = seconds
    params = {
        "plant_sim": {"model": "nominal", "loop_stats_window_s": window,
                      "stamp_clock": "wall"},  # wall-clock sample stamps: latencies need one clock
        "motor_driver": {"backend": "sim", "loop_stats_window_s": window, "write_on_command": write_on_command},
        "joint_controller": {"loop_stats_window_s": window, "excitation": "multisine",
                             "excitation_amplitude_deg": 5.0, "excitation_duration_s": seconds + 60.0,
                             "excitation_f_min_hz": 0.2, "excitation_f_max_hz": 2.0, "excitation_delay_s": 0.5},
    }
    if loop_mode is not None:
        for p in params.values():
            p["loop_mode"] = loop_mode
    return params


def fmt(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    return str(v)


# ---------------------------------------------------------------- child: all nodes in one process --
def child_one_process(seconds: float, loop_mode: str | None, write_on_command: bool) -> None:
    import importlib

    import rclpy
    from rclpy.executors import ExternalShutdownException

    from shoulder_ros.nodes.common import make_executor, spin_executor

    rclpy.init()
    params = node_params(seconds, loop_mode, write_on_command)
    nodes = []
    try:
        for name in NODES:
            cls = getattr(importlib.import_module(f"shoulder_ros.nodes.{name}"), CLASSES[name])
            nodes.append(cls(parameter_overrides=params[name]))
        ex = make_executor(nodes)
        spin_executor(ex, nodes=nodes)  # as run_node does: drives deadline-mode loops
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        for n in nodes:
            n.destroy_node()
        rclpy.try_shutdown()


# ---------------------------------------------------------------- probe ----------------------------
def cpu_seconds(pid: int) -> float:
    with open(f"/proc/{pid}/stat") as fh:
        parts = fh.read().rsplit(")", 1)[1].split()
    return (int(parts[11]) + int(parts[12])) / os.sysconf("SC_CLK_TCK")


def run_queue_wait_s(pid: int) -> float:
    """Time the process's main thread spent runnable but waiting for a CPU (s, /proc schedstat)."""
    try:
        with open(f"/proc/{pid}/task/{pid}/schedstat") as fh:
            return int(fh.read().split()[1]) * 1e-9
    except (OSError, IndexError, ValueError):
        return float("nan")


def machine_busy_s() -> float:
    """CPU time used by everything on the machine (s, all cores, /proc/stat)."""
    with open("/proc/stat") as fh:
        v = [int(x) for x in fh.readline().split()[1:]]
    idle = v[3] + v[4]  # idle + iowait
    return (sum(v[:8]) - idle) / os.sysconf("SC_CLK_TCK")


def run_layout(layout: str, seconds: float, warmup: float, domain: int, loop_mode: str | None = None,
               write_on_command: bool = True) -> dict:
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.context import Context
    from rclpy.experimental import EventsExecutor
    from rclpy.node import Node
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import JointState

    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
               PYTHONPATH=os.pathsep.join(p for p in (str(ROOT), os.environ.get("PYTHONPATH", "")) if p))
    env.setdefault("ROS_LOG_DIR", str(ROOT / "out" / "ros_log"))
    params = node_params(seconds, loop_mode, write_on_command)
    procs: dict[str, subprocess.Popen] = {}
    logs = {}
    if layout == "one_process":
        logs["stack"] = open(ROOT / "out" / f"bench_{layout}.log", "w")
        procs["stack"] = subprocess.Popen([sys.executable, __file__, "--child", "--seconds", str(seconds)]
                                          + ([] if loop_mode is None else ["--loop-mode", loop_mode])
                                          + ([] if write_on_command else ["--no-write-on-command"]), env=env,
                                          stdout=logs["stack"], stderr=subprocess.STDOUT)
    else:
        for name in NODES:
            cmd = [sys.executable, "-m", f"shoulder_ros.nodes.{name}", "--ros-args"]
            for k, v in params[name].items():
                cmd += ["-p", f"{k}:={fmt(v)}"]
            logs[name] = open(ROOT / "out" / f"bench_{layout}_{name}.log", "w")
            procs[name] = subprocess.Popen(cmd, env=env, stdout=logs[name], stderr=subprocess.STDOUT)

    ctx = Context()
    rclpy.init(context=ctx, domain_id=domain)
    probe = Node("bench_probe", context=ctx, start_parameter_services=False)
    qos = QoSProfile(depth=200, reliability=ReliabilityPolicy.RELIABLE)
    rec = {"cmd": [], "applied": [], "states": []}
    diags: dict[str, tuple[float, dict]] = {}
    recording = {"on": False}

    def on_cmd(m):
        if recording["on"]:
            rec["cmd"].append((m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec, tuple(m.effort)))

    def on_applied(m):
        if recording["on"]:
            rec["applied"].append((m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec, tuple(m.effort)))

    def on_states(m):
        if recording["on"]:
            rec["states"].append((m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec, time.time()))

    def on_diag(m):
        for s in m.status:
            diags[s.name.split(":")[0]] = (time.monotonic(), {v.key: v.value for v in s.values})

    probe.create_subscription(JointState, "motor_commands", on_cmd, qos)
    probe.create_subscription(JointState, "motor_driver/applied", on_applied, qos)
    probe.create_subscription(JointState, "joint_states", on_states, qos)
    probe.create_subscription(DiagnosticArray, "diagnostics", on_diag, qos)
    ex = EventsExecutor(context=ctx)
    ex.add_node(probe)

    def spin(sec):
        end = time.monotonic() + sec
        while time.monotonic() < end:
            ex.spin_once(timeout_sec=0.05)
            for name, p in procs.items():
                if p.poll() is not None:
                    raise RuntimeError(f"{name} exited with {p.returncode}; see out/bench_{layout}*.log")

    t_start = time.monotonic()
    while len(diags) < 3 and time.monotonic() - t_start < 90:
        spin(0.2)
    if len(diags) < 3:
        raise RuntimeError(f"only {sorted(diags)} reported diagnostics")
    spin(warmup)
    cpu0 = {n: cpu_seconds(p.pid) for n, p in procs.items()}
    wait0 = {n: run_queue_wait_s(p.pid) for n, p in procs.items()}
    me0, busy0 = cpu_seconds(os.getpid()), machine_busy_s()
    t0 = time.monotonic()
    recording["on"] = True
    spin(seconds)
    recording["on"] = False
    span = time.monotonic() - t0
    cpu = {n: 100.0 * (cpu_seconds(p.pid) - cpu0[n]) / span for n, p in procs.items()}
    wait = {n: 100.0 * (run_queue_wait_s(p.pid) - wait0[n]) / span for n, p in procs.items()}
    probe_cpu = 100.0 * (cpu_seconds(os.getpid()) - me0) / span
    other_cpu = 100.0 * (machine_busy_s() - busy0) / span - sum(cpu.values()) - probe_cpu
    spin(1.2)  # one more diagnostics round: window statistics that end now
    final = {k: v[1] for k, v in diags.items()}
    ex.shutdown()
    probe.destroy_node()
    rclpy.try_shutdown(context=ctx)
    for p in procs.values():
        p.send_signal(signal.SIGINT)
    for name, p in procs.items():
        try:
            p.wait(timeout=15)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()
    for fh in logs.values():
        fh.close()

    # latencies
    cmd_t: dict[tuple, float] = {}
    for t, eff in rec["cmd"]:
        cmd_t.setdefault(eff, t)
    states = np.array(rec["states"]) if rec["states"] else np.zeros((0, 2))
    order = np.argsort(states[:, 0]) if len(states) else np.zeros(0, int)
    st_stamp, st_arrival = states[order, 0], states[order, 1]
    # arrival of the first state at or after each stamp: a running minimum of arrivals from the end
    first_arrival = np.minimum.accumulate(st_arrival[::-1])[::-1] if len(states) else st_arrival
    c2a, a2s, c2s = [], [], []
    seen = set()
    for t_app, eff in rec["applied"]:
        if eff in seen or eff not in cmd_t or eff == (0.0, 0.0):
            continue
        seen.add(eff)
        i = np.searchsorted(st_stamp, t_app)
        if i >= len(st_stamp):
            continue
        c2a.append(t_app - cmd_t[eff])
        a2s.append(first_arrival[i] - t_app)
        c2s.append(first_arrival[i] - cmd_t[eff])

    def pct(a, q):
        return float(1e3 * np.percentile(a, q)) if len(a) else float("nan")

    out: dict = {"window_s": span, "matched_commands": len(c2s), "commands": len(rec["cmd"]),
                 "latency_p50_ms": pct(c2s, 50), "latency_p99_ms": pct(c2s, 99),
                 "latency_command_to_applied_p50_ms": pct(c2a, 50), "latency_command_to_applied_p99_ms": pct(c2a, 99),
                 "latency_applied_to_joint_states_p50_ms": pct(a2s, 50),
                 "latency_applied_to_joint_states_p99_ms": pct(a2s, 99), "nodes": {}}
    # contention: how long the stack's main threads waited for a CPU, and what the rest of the
    # machine (not the stack, not this probe) used meanwhile (percent of one core; 2 cores = 200)
    out["run_queue_wait_percent"] = wait
    out["probe_cpu_percent"] = probe_cpu
    out["other_processes_cpu_percent"] = other_cpu
    if layout == "one_process":
        out["process_cpu_percent"] = cpu["stack"]
    for name in NODES:
        d = final.get(name, {})
        f = lambda k: float(d.get(k, "nan"))  # noqa: E731
        nd = {"rate_hz": f("window_rate_hz"), "period_p50_ms": f("window_period_p50_ms"),
              "period_p99_ms": f("window_period_p99_ms"), "period_max_ms": f("window_period_max_ms"),
              "stalls_over_10ms": int(f("window_stalls_over_10ms")) if d else -1,
              "tick_cpu_percent": f("window_tick_cpu_percent"),
              "tick_lateness_p50_ms": f("window_lateness_p50_ms"), "tick_lateness_p99_ms": f("window_lateness_p99_ms"),
              "missed_deadlines_total": int(f("loop_missed_deadlines")) if d else -1, "loop_mode": d.get("loop_mode", "")}
        nd["cpu_percent"] = cpu[name] if layout == "multi_process" else nd["tick_cpu_percent"]
        if name == "plant_sim":
            nd["dropped_steps_total"] = int(f("dropped_steps")) if d else -1
        if name == "motor_driver":  # hardware writes (one per applied message): the driver's real output rate
            ta = np.array(sorted(t for t, _ in rec["applied"]))
            if ta.size > 2:
                da = np.diff(ta)
                nd["hardware_write_rate_hz"] = (ta.size - 1) / float(ta[-1] - ta[0])
                nd["hardware_write_period_p50_ms"] = 1e3 * float(np.percentile(da, 50))
                nd["hardware_write_period_p99_ms"] = 1e3 * float(np.percentile(da, 99))
                nd["hardware_write_stalls_over_10ms"] = int(np.sum(da > 0.010))
        out["nodes"][name] = nd
    rates = [n["rate_hz"] for n in out["nodes"].values()]
    p99 = [n["period_p99_ms"] for n in out["nodes"].values()]
    out["rate_hz"] = min(rates)
    out["period_p50_ms"] = max(n["period_p50_ms"] for n in out["nodes"].values())
    out["period_p99_ms"] = max(p99)
    out["cpu_percent"] = {n: v["cpu_percent"] for n, v in out["nodes"].items()}
    out["stalls_over_10ms"] = sum(n["stalls_over_10ms"] for n in out["nodes"].values())
    out["meets_targets"] = {"rate": out["rate_hz"] >= TARGETS["rate_hz_min"],
                            "period_p99": out["period_p99_ms"] <= TARGETS["period_p99_ms_max"],
                            "latency_p50": out["latency_p50_ms"] < TARGETS["latency_p50_ms_max"]}
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seconds", type=float, default=60.0, help="measurement window per layout (s)")
    ap.add_argument("--warmup", type=float, default=5.0)
    ap.add_argument("--domain", type=int, default=165)
    ap.add_argument("--layouts", default="one_process,multi_process")
    ap.add_argument("--output", default=str(ROOT / "benchmarks" / "results" / "ros_loop.json"))
    ap.add_argument("--loop-mode", default=None, choices=["timer", "deadline"],
                    help="RateLoop mode of the three nodes (default: the nodes' default; see shoulder_ros/nodes/common.py)")
    ap.add_argument("--no-write-on-command", action="store_true",
                    help="motor_driver writes only on its tick (write_on_command:=false)")
    ap.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.child:
        child_one_process(a.seconds, a.loop_mode, not a.no_write_on_command)
        return 0
    (ROOT / "out").mkdir(exist_ok=True)
    result = {"description": "plant_sim(nominal) + motor_driver(sim) + joint_controller at 1 kHz; see "
                             "benchmarks/ros_loop.py docstring for the definitions",
              "targets": TARGETS, "machine": {"cpus": os.cpu_count(), "loadavg_start": os.getloadavg()},
              "notes": ["loops catch up a backlog of up to loop_max_catch_up (default 5) periods; "
                        "missed_deadlines_total counts skipped deadlines since node start (warm-up included)",
                        "multi_process latency floor: four DDS hops between Python processes (one hop 0.14 ms p50 "
                        "in a ping-pong, 0.2-0.5 ms inside the loaded stack) plus the wait for the plant tick, "
                        "whose phase relative to the controller is set by the process start times (applied -> "
                        "joint_states 0.62-1.03 ms p50 between runs at one load); see the module docstring"]}
    for i, layout in enumerate(a.layouts.split(",")):
        print(f"[ros_loop] {layout}: {a.seconds:.0f} s ...", flush=True)
        result[layout] = run_layout(layout, a.seconds, a.warmup, a.domain + i, a.loop_mode, not a.no_write_on_command)
        result[layout]["write_on_command"] = not a.no_write_on_command
        result[layout]["loop_mode"] = a.loop_mode or "node default"
        r = result[layout]
        print(f"  rate {r['rate_hz']:.1f} Hz (min over nodes), period p50 {r['period_p50_ms']:.3f} ms, "
              f"p99 {r['period_p99_ms']:.3f} ms, stalls>10ms {r['stalls_over_10ms']}")
        print(f"  latency command->joint_states p50 {r['latency_p50_ms']:.3f} ms, p99 {r['latency_p99_ms']:.3f} ms "
              f"(command->applied p50 {r['latency_command_to_applied_p50_ms']:.3f} ms; "
              f"applied->joint_states p50 {r['latency_applied_to_joint_states_p50_ms']:.3f} ms; "
              f"{r['matched_commands']} matched)")
        for n, v in r["nodes"].items():
            print(f"  {n:17s} rate {v['rate_hz']:7.1f} Hz  p50 {v['period_p50_ms']:.3f} ms  p99 {v['period_p99_ms']:.3f} ms"
                  f"  max {v['period_max_ms']:.1f} ms  stalls {v['stalls_over_10ms']}  cpu {v['cpu_percent']:.1f} %")
            if "hardware_write_rate_hz" in v:
                print(f"  {'':17s} hardware writes {v['hardware_write_rate_hz']:7.1f} Hz  p50 "
                      f"{v['hardware_write_period_p50_ms']:.3f} ms  p99 {v['hardware_write_period_p99_ms']:.3f} ms  "
                      f"stalls {v['hardware_write_stalls_over_10ms']}")
        print(f"  main threads waiting for a CPU (% of wall): "
              + ", ".join(f"{k} {v:.1f}" for k, v in r["run_queue_wait_percent"].items())
              + f"; other processes used {r['other_processes_cpu_percent']:.0f} % of a core, probe "
              f"{r['probe_cpu_percent']:.0f} %")
        print(f"  targets met: {r['meets_targets']}", flush=True)
    result["machine"]["loadavg_end"] = os.getloadavg()
    Path(a.output).parent.mkdir(parents=True, exist_ok=True)
    Path(a.output).write_text(json.dumps(result, indent=2) + "\n")
    print(f"[ros_loop] wrote {a.output}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
