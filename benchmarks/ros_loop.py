"""ROS loop benchmark: plant_sim (nominal) + motor_driver (sim backend) + joint_controller at 1 kHz.

Layouts on an isolated domain (localhost discovery), each measured over ``--seconds`` (default 60)
after a warm-up:

- ``one_process``: the three nodes in one child process, one executor (the nodes' own
  :func:`shoulder_ros.nodes.shutdown.make_executor`, i.e. rclpy's EventsExecutor);
- ``multi_process``: each node its own process (``python -m shoulder_ros.nodes.<name>``);
- ``multi_process_default_scheduling``: the same without the real-time settings, for comparison.

Real-time settings (``one_process`` and ``multi_process``; :mod:`shoulder_ros.nodes.realtime`): the
nodes run with ``realtime_priority`` 50 (SCHED_FIFO for every thread of the process, as ros2_control's
controller manager runs its loop; ``--realtime-priority``) and ``cpu_dma_latency_us`` 0 (a PM QoS
request that keeps idle CPUs polling instead of halting, as cyclictest does;
``--cpu-dma-latency-us``). Each node reports what it got in diagnostics (``scheduling``, copied to
the JSON per node): a system that refuses them runs the benchmark without, and says so there.

Latency is measured where the loop closes (``--latency-from trace``, default): the nodes write
timing traces (parameter ``timing_trace_file``, :mod:`shoulder_ros.nodes.timing_trace`): the
controller its command stamps and the arrival of every ``joint_states`` in its callback, the driver
every hardware write (``motor_driver/applied``) and raw sample, the plant every measurement it
publishes. The benchmark process only listens to ``diagnostics``. ``--latency-from probe`` is the
earlier way: this process subscribes to ``motor_commands``, ``motor_driver/applied`` and
``joint_states`` (serialized; only the stamp and efforts are read from the CDR bytes,
:func:`joint_state_stamp_effort`) and takes their arrival there. On two cores that probe used a
quarter of a core and was one more reader of each stream, and it measured the arrival at a fourth
process, not at the controller: multi process, default scheduling, 1.61-1.82 ms p50 with the
probe (20 s runs) against 1.13-1.65 ms traced (20-60 s runs), both over the day on the idle VM.

Definitions (the controller runs a small multisine excitation so commands change every tick):

- loop rate, period p50/p99/max and stalls (periods > 10 ms) of each node, from the nodes' own
  tick histories (:meth:`RateLoop.window_stats`, reported on ``diagnostics``). The driver applies
  commands on arrival (``write_on_command``), so its tick mostly only checks the watchdog; its real
  output rate is reported as ``hardware_write_*`` (from the stamps of ``motor_driver/applied``);
- ``latency_command_to_applied_*``: ``motor_commands`` header stamp (controller publish time) to the
  header stamp of the ``motor_driver/applied`` message carrying the identical torques (driver send
  time); both stamped by the nodes with the same system clock;
- ``latency_applied_to_joint_states_*``: from that applied stamp to the arrival (at the controller,
  or the probe) of the first ``joint_states`` whose sample time (header stamp) is not earlier than
  it, i.e. the first measurement that can reflect the command (plant_sim runs with
  ``stamp_clock: wall`` here so sample stamps are wall-clock); ``latency_applied_to_sample_*``: from
  the applied stamp to that measurement's sample stamp; ``latency_*`` = command -> joint_states (the
  sum path), the figure the target is about;
- ``latency_reflected_*``: the plant runs the nominal model with a noise-free current sensor (written
  to ``out/bench_model/``), so the ideal drive's measured current is exactly the set-point of the
  plant's last step: the time from a command to the first ``joint_states`` whose motor efforts equal
  its applied torques, i.e. the first measurement that really used it (``commands_never_reflected``:
  none within 30 samples, because the set-point was superseded before a step or the measurement was
  lost on the way: the measurement subscriptions are best effort, keep last 1);
- ``commands_never_applied``: commands whose torques no ``motor_driver/applied`` carried (superseded
  in the driver's keep-last-1 queue before it took them); they are not in the latencies;
- ``hops`` (trace only, medians, so they need not add up exactly): ``setpoint_to_plant`` the driver's
  set-point stamp (just before its publish, so inside command -> applied) -> arrival at the plant;
  ``plant_step`` that arrival -> the measurement published; ``sample_to_driver`` sample stamp -> arrival
  at the driver; ``driver_reading_to_joint_states`` the driver's conversion and publish;
  ``joint_states_to_controller`` publish -> arrival at the controller. Command -> applied, then
  plant_step onwards, cover the latency path (``setpoint_to_plant`` overlaps the applied stamp);
- ``realtime_applied``: every node reports the requested scheduling and PM QoS request (else the
  benchmark warns: the system refused them and the layout ran without); ``idle_polling_cpu_percent``:
  CPU time (percent of one core, all CPUs) spent polling in idle over the window, the price of
  ``cpu_dma_latency_us`` 0 that per-process CPU figures do not show; ``probe_scheduling``: this
  process's scheduling during the layout;
- CPU per node: ``/proc/<pid>/stat`` time over the window for processes; in one process the
  thread CPU spent in each node's ticks plus its hot subscription callbacks (``callback_cpu_s`` in
  diagnostics, :class:`shoulder_ros.nodes.loop.CallbackCpu`; rclpy's take and deserialization and
  the executor are only in the process total, ``process_cpu_percent``);
- contention: the time each stack process's main thread spent runnable but waiting for a CPU
  (``/proc/<pid>/task/<pid>/schedstat``, percent of the window) and the CPU used meanwhile by every
  other process on the machine (the sum over ``/proc/<pid>/stat`` of every other process). The VM has two cores
  shared with other work; a loop whose thread waits for a CPU misses deadlines whatever it does.

Loops: the deadline loops catch up a backlog of up to ``loop_max_catch_up`` (default 5) periods
(see :class:`shoulder_ros.nodes.loop.RateLoop`), so jitter of a few periods costs no iteration;
``missed_deadlines_total`` counts only the skipped ones (since the node started, warm-up included).
plant_sim steps synchronously (``sync: command``, :class:`shoulder_ros.sim.device_sync.SyncStepper`):
a set-point runs the due plant step at once; ``--plant-sync clock`` makes it step on its own tick.

Why the real-time settings (``benchmarks/results/ros_loop_ab/``: 30 s multi-process runs on the idle
VM with ``--realtime-priority`` 0/50 and ``--cpu-dma-latency-us`` -1/0, traced latency p50 / p99):
default scheduling 1.65 / 5.16 ms (node main threads waiting for a CPU 14-21 % of the time);
SCHED_FIFO 50 alone 1.20 / 2.35 ms (wait 2 %); PM QoS 0 alone 0.80 / 2.69 ms (idle CPUs polling 91 %
of a core); both 0.85 / 2.04 ms (66 %). The Firecracker VM's only
idle state besides polling is ``haltpoll`` with guest halt polling off (kernel command line
``haltpoll.guest_halt_poll_ns=0``), so waking an idle vCPU is a trip through the hypervisor, and
every DDS hop between processes wakes two threads (the Fast DDS receive thread, then the executor):
the cycle controller -> driver -> plant -> driver -> controller has four hops.

The earlier study behind ``sync: command`` (2026-12-15, under load from other work, probe latency):
one process ``command`` reflected p50 0.57-1.13 ms against 1.80-2.11 ms with ``clock`` (there the
first sample after the command often had not used it yet); multi process 1.7-4.9 ms against
2.1-6.0 ms, set by CPU contention (node main threads waiting for a CPU 24-74 % of the time).

Also measured in the same run (issue 10): ``host_anchor`` before each layout
(:func:`host_speed_anchor`: CPU per rclpy publish of the loops' JointState, and a pure-Python
loop), so that a one-process rate, which is CPU-bound on one core, can be read against the host's
speed that hour (``cpu_per_cycle_us``, ``cpu_per_cycle_over_publish``); ``raw_round_trip``, a bare rclpy round trip between two
processes (two DDS hops, nothing done at either end; the loop's four hops are compared with it:
``latency_over_raw_round_trip``, target <= 2; the echo and this process at default scheduling, as
the issue states it) and ``raw_round_trip_realtime``, the same round trip with both ends under the
layouts' real-time settings (the like-for-like reference: ``latency_over_raw_round_trip_realtime``,
larger, since SCHED_FIFO and polling idle CPUs shorten the bare hops too); ``teleop``, with ``kinematics`` in the stack
(its own process, or a node of the one process): bursts of ``teleop/twist`` from this process and
the ``joint_command`` answers of kinematics' 100 Hz teleop timer: the teleop command latency, from
the first twist of a burst to the first ``joint_command`` that reflects it (non-zero joint rate;
arrival here), and the command rate over the burst (it starved in one process beside three 1 kHz
loops while :class:`shoulder_ros.nodes.loop.LoopDriver` ran one executor event per round; its round
robin now runs every ready event between the loops' deadlines). ``all_nodes``: every node of the
stack (the three loops, kinematics, teleop_keyboard) with what it achieved against its nominal
rate: loop ticks, teleop commands, poses (kinematics' joint_states callback, at most its
``max_rate_hz`` 200), teleop_keyboard's twists (20 Hz, remapped to ``bench/teleop_keyboard_twist``
so that its zero twist does not override the probe's), and each node's 1 Hz diagnostics.

Writes ``benchmarks/results/ros_loop.json`` and prints it. Runs with no arguments in about 3.5 minutes.
"""
from __future__ import annotations

import argparse
import json
import os
import signal
import struct
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

NODES = ["plant_sim", "motor_driver", "joint_controller"]  # the loop nodes
#: the stack run: the loop nodes, kinematics (whose 100 Hz teleop timer has to keep its rate beside
#: three 1 kHz loops; issue 10: in one process it never fired) and teleop_keyboard (no keys: its
#: 20 Hz timer publishes a zero twist, remapped to TELEOP_KEYBOARD_TWIST so that it does not
#: override the probe's teleop twists; its rate is measured there), the stack of issue 10
STACK_NODES = NODES + ["kinematics", "teleop_keyboard"]
TELEOP_KEYBOARD_TWIST = "bench/teleop_keyboard_twist"
TELEOP_KEYBOARD_REMAP = ["-r", f"teleop/twist:={TELEOP_KEYBOARD_TWIST}"]
TELEOP_BURST_S, TELEOP_PERIOD_S, TELEOP_TWIST_HZ = 0.5, 1.0, 50.0
#: layout -> processes ("one": the three nodes in one process, "multi": one process each) and whether
#: the real-time settings (--realtime-priority, --cpu-dma-latency-us) apply
LAYOUTS = {"one_process": ("one", True), "multi_process": ("multi", True),
           "multi_process_default_scheduling": ("multi", False)}


def exact_current_model() -> str:
    """The nominal model with a noise-free current sensor (written under out/bench_model/): the ideal
    drive's measured current is then exactly the set-point of the plant's last step, so each
    ``joint_states`` motor effort (K_t times it) tells which command that measurement reflects."""
    d = ROOT / "out" / "bench_model"
    d.mkdir(parents=True, exist_ok=True)
    cfg = ROOT / "msg_config"
    robot = (cfg / "robot.yaml").read_text()
    lines = [ln if not ln.strip().startswith("current_noise_a:") else
             "  current_noise_a: {value: 0.0, source: \"benchmark: noise-free current sensor\"}"
             for ln in robot.splitlines()]
    assert any("benchmark: noise-free" in ln for ln in lines)
    (d / "robot.yaml").write_text("\n".join(lines) + "\n")
    model = (cfg / "models" / "nominal.yaml").read_text().replace("name: nominal", "name: nominal_exact_current", 1)
    (d / "nominal_exact_current.yaml").write_text(model.replace("model: shoulder", "model: shoulder\nrobot: robot.yaml", 1))
    return str(d / "nominal_exact_current.yaml")
CLASSES = {"plant_sim": "PlantSim", "motor_driver": "MotorDriver", "joint_controller": "JointController",
           "kinematics": "Kinematics", "teleop_keyboard": "TeleopKeyboard"}
TARGETS = {"rate_hz_min": 990.0, "period_p99_ms_max": 2.5, "latency_p50_ms_max": 1.0}


def trace_file(layout: str, name: str) -> Path:
    """Where node ``name`` of ``layout`` writes its timing trace (parameter ``timing_trace_file``)."""
    return ROOT / "out" / "bench_trace" / f"{layout}_{name}.npz"


def node_params(seconds: float, loop_mode: str | None = None, write_on_command: bool = True,
                plant_sync: str | None = None, realtime_priority: int = 0, cpu_dma_latency_us: int = -1,
                trace_layout: str | None = None) -> dict[str, dict]:
    """Parameter overrides of the three nodes (``loop_mode``, ``plant_sync`` None: the nodes' default;
    ``trace_layout``: write timing traces to :func:`trace_file` of that layout)."""
    window = seconds
    params = {
        "plant_sim": {"model": exact_current_model(), "loop_stats_window_s": window,
                      "stamp_clock": "wall"},  # wall-clock sample stamps: latencies need one clock
        "motor_driver": {"backend": "sim", "loop_stats_window_s": window, "write_on_command": write_on_command},
        "joint_controller": {"loop_stats_window_s": window, "excitation": "multisine",
                             "excitation_amplitude_deg": 5.0, "excitation_duration_s": seconds + 60.0,
                             "excitation_f_min_hz": 0.2, "excitation_f_max_hz": 2.0, "excitation_delay_s": 0.5},
    }
    if loop_mode is not None:
        for p in params.values():
            p["loop_mode"] = loop_mode
    params["kinematics"] = {"teleop_rate_hz": 100.0}
    params["teleop_keyboard"] = {"rate_hz": 20.0}
    if plant_sync is not None:
        params["plant_sim"]["sync"] = plant_sync
    for name in NODES:
        p = params[name]
        p["realtime_priority"] = realtime_priority
        p["cpu_dma_latency_us"] = cpu_dma_latency_us
        if trace_layout is not None:
            p["timing_trace_file"] = str(trace_file(trace_layout, name))
    return params


def fmt(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    return str(v)


# ---------------------------------------------------------------- child: all nodes in one process --
def child_one_process(params: dict[str, dict], threaded: bool | None = None, stagger: bool = False,
                      local_delivery: bool = True) -> None:
    import importlib

    import rclpy
    from rclpy.executors import ExternalShutdownException
    from rclpy.utilities import get_default_context

    from shoulder_ros.nodes.local_delivery import LocalDelivery
    from shoulder_ros.nodes.shutdown import make_executor, spin_executor

    rclpy.init()
    if local_delivery:  # as the one-process shoulder-stack (harness.Stack local_delivery=True)
        LocalDelivery.attach(get_default_context())
    nodes = []
    try:
        for name in STACK_NODES:
            cls = getattr(importlib.import_module(f"shoulder_ros.nodes.{name}"), CLASSES[name])
            extra = ({"key_source": lambda: [], "cli_args": ["--ros-args", *TELEOP_KEYBOARD_REMAP]}
                     if name == "teleop_keyboard" else {})
            nodes.append(cls(parameter_overrides=params[name], **extra))
        ex = make_executor(nodes)
        spin_executor(ex, nodes=nodes, threaded=threaded, stagger=stagger)  # default: as the one-process stack
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        for n in nodes:
            n.destroy_node()
        rclpy.try_shutdown()


def child_echo(realtime_priority: int = 0, cpu_dma_latency_us: int = -1) -> None:
    """The raw round trip's far end: every ``bench/ping`` back on ``bench/pong``, unchanged (under
    SCHED_FIFO ``realtime_priority`` and a PM QoS request ``cpu_dma_latency_us`` when given, as the
    loop nodes run in the layouts with real-time settings)."""
    import rclpy
    from rclpy.executors import ExternalShutdownException
    from rclpy.node import Node
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import JointState

    from shoulder_ros.nodes.shutdown import make_executor, spin_executor

    rclpy.init()
    node = Node("bench_echo")
    qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
    pub = node.create_publisher(JointState, "bench/pong", qos)
    node.create_subscription(JointState, "bench/ping", pub.publish, qos)
    from shoulder_ros.nodes.realtime import CpuLatencyRequest, set_process_fifo_priority

    latency = CpuLatencyRequest(cpu_dma_latency_us) if cpu_dma_latency_us >= 0 else None
    if realtime_priority:
        set_process_fifo_priority(realtime_priority)  # after rclpy.init: its DDS threads too
    try:
        spin_executor(make_executor([node]))
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
        if latency is not None:
            latency.release()


def raw_round_trip(domain: int, seconds: float = 10.0, rate_hz: float = 1000.0, realtime_priority: int = 0,
                   cpu_dma_latency_us: int = -1) -> dict:
    """A raw rclpy round trip between two processes (two DDS hops, no work at either end): this
    process publishes a JointState stamped with the send time at ``rate_hz``, an echo process sends
    it back; p50/p99 of arrival minus stamp (ms). The reference for the loop latency (four hops).
    With ``realtime_priority`` / ``cpu_dma_latency_us`` both ends run under the real-time settings
    of the loop layouts (this process's scheduling restored after), the like-for-like reference."""
    import rclpy
    from rclpy.context import Context
    from rclpy.experimental import EventsExecutor
    from rclpy.node import Node
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import JointState

    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
               PYTHONPATH=os.pathsep.join(p for p in (str(ROOT), os.environ.get("PYTHONPATH", "")) if p))
    echo = subprocess.Popen([sys.executable, __file__, "--echo", "--echo-realtime",
                             f"{realtime_priority},{cpu_dma_latency_us}"], env=env, stdout=subprocess.DEVNULL,
                            stderr=subprocess.STDOUT)
    ctx = Context()
    rclpy.init(context=ctx, domain_id=domain)
    node = Node("bench_ping", context=ctx, start_parameter_services=False)
    qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
    rtt: list[float] = []
    on = {"rec": False}

    def on_pong(m):
        if on["rec"]:
            rtt.append(time.time() - (m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec))

    pub = node.create_publisher(JointState, "bench/ping", qos)
    node.create_subscription(JointState, "bench/pong", on_pong, qos)
    msg = JointState(name=["a", "b", "c", "d"], position=[0.0] * 4, velocity=[0.0] * 4, effort=[0.0] * 4)

    def ping():
        ns = time.time_ns()
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(ns, 1_000_000_000)
        pub.publish(msg)

    node.create_timer(1.0 / rate_hz, ping)
    ex = EventsExecutor(context=ctx)
    ex.add_node(node)
    from shoulder_ros.nodes.realtime import CpuLatencyRequest, set_process_fifo_priority, set_process_scheduling

    before = (os.sched_getscheduler(0), os.sched_getparam(0).sched_priority)
    latency = CpuLatencyRequest(cpu_dma_latency_us) if cpu_dma_latency_us >= 0 else None
    if realtime_priority:
        set_process_fifo_priority(realtime_priority)  # this process's DDS threads too
    try:
        end = time.monotonic() + 60.0
        while time.monotonic() < end and not (pub.get_subscription_count() and node.count_publishers("bench/pong")):
            ex.spin_once(timeout_sec=0.05)
        t_end = time.monotonic() + 2.0  # warm-up
        while time.monotonic() < t_end:
            ex.spin_once(timeout_sec=0.05)
        on["rec"] = True
        t_end = time.monotonic() + seconds
        while time.monotonic() < t_end:
            ex.spin_once(timeout_sec=0.05)
        on["rec"] = False
    finally:
        set_process_scheduling(*before)
        if latency is not None:
            latency.release()
        ex.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)
        echo.send_signal(signal.SIGINT)
        try:
            echo.wait(timeout=15)
        except subprocess.TimeoutExpired:
            echo.kill()
            echo.wait()
    a = 1e3 * np.asarray(rtt)
    return {"samples": int(a.size), "p50_ms": float(np.percentile(a, 50)) if a.size else float("nan"),
            "p99_ms": float(np.percentile(a, 99)) if a.size else float("nan"), "rate_hz": rate_hz,
            "scheduling": (f"SCHED_FIFO {realtime_priority} (both processes)" if realtime_priority
                           else "default (both processes)"),
            "cpu_dma_latency_us": cpu_dma_latency_us}


def host_speed_anchor(messages: int = 3000) -> dict:
    """The host's speed for this process's kind of work, measured in the same run (these VMs vary
    2-3x from hour to hour): the CPU time of one rclpy publish of the loops' JointState (4 joints,
    every field) on a publisher nobody subscribes to (message conversion and the middleware's write),
    best of 5 blocks of ``messages`` (us), and of a pure-Python reference loop (``sum(range(10**6))``,
    best of 5, ms). The one-process stack is CPU-bound on one core: its CPU per cycle over the
    publish anchor (``cpu_per_cycle_over_publish``) is the cost of a cycle in host-independent
    units, which the achieved rate alone is not."""
    import rclpy
    from rclpy.context import Context
    from rclpy.node import Node
    from sensor_msgs.msg import JointState

    ctx = Context()
    rclpy.init(context=ctx, domain_id=232)
    try:
        node = Node("bench_anchor", context=ctx, start_parameter_services=False)
        pub = node.create_publisher(JointState, "bench/anchor", 10)
        msg = JointState(name=["a", "b", "c", "d"], position=[0.1] * 4, velocity=[0.2] * 4, effort=[0.3] * 4)
        best = float("inf")
        for _ in range(5):
            c0 = time.thread_time()
            for _k in range(messages):
                pub.publish(msg)
            best = min(best, (time.thread_time() - c0) / messages)
        node.destroy_node()
    finally:
        rclpy.try_shutdown(context=ctx)
    py = float("inf")
    for _ in range(5):
        c0 = time.thread_time()
        sum(range(10 ** 6))
        py = min(py, time.thread_time() - c0)
    return {"publish_us": 1e6 * best, "python_loop_ms": 1e3 * py}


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


def other_processes_cpu_s(exclude: set[int]) -> dict[int, float]:
    """CPU time (s) of every process on the machine except ``exclude``, by pid (/proc/<pid>/stat;
    the difference of two snapshots is the CPU they used in between, processes started in between
    counted from zero). The /proc/stat machine total is not used: on this VM it counted less busy
    time than the stack's own processes used (negative 'other' figures)."""
    out: dict[int, float] = {}
    for name in os.listdir("/proc"):
        if name.isdigit() and int(name) not in exclude:
            try:
                out[int(name)] = cpu_seconds(int(name))
            except (OSError, IndexError, ValueError):
                pass  # ended meanwhile
    return out


_U32 = struct.Struct("<I")
_STAMP = struct.Struct("<iI")


def joint_state_stamp_effort(data: bytes) -> tuple[float, tuple[float, ...]]:
    """(header stamp in s, effort) of a serialized sensor_msgs/JointState, read straight from the CDR
    bytes (little endian, XCDR1 or XCDR2): the probe's subscriptions take serialized messages, so no
    Python message object is built per sample. Other encodings: ValueError."""
    if data[:2] == b"\x00\x01":
        wide = 8  # XCDR1: doubles aligned to 8 bytes (offsets count from after the 4-byte header)
    elif data[:2] == b"\x00\x07":
        wide = 4  # XCDR2 plain: at most 4
    else:
        raise ValueError(f"unexpected CDR encapsulation {data[:2].hex()}")
    sec, nsec = _STAMP.unpack_from(data, 4)
    o = 12 + 4 + _U32.unpack_from(data, 12)[0]  # past frame_id
    o += -(o - 4) % 4
    n = _U32.unpack_from(data, o)[0]
    o += 4
    for _ in range(n):  # names
        o += -(o - 4) % 4
        o += 4 + _U32.unpack_from(data, o)[0]
    for _ in range(2):  # position, velocity
        o += -(o - 4) % 4
        k = _U32.unpack_from(data, o)[0]
        o += 4
        if k:
            o += -(o - 4) % wide + 8 * k
    o += -(o - 4) % 4
    k = _U32.unpack_from(data, o)[0]
    o += 4
    if k:
        o += -(o - 4) % wide
    return sec + 1e-9 * nsec, struct.unpack_from(f"<{k}d", data, o)


def _check_stamp_effort_parser(JointState) -> None:
    """joint_state_stamp_effort against rclpy's own serialization (odd name lengths, empty arrays)."""
    from rclpy.serialization import serialize_message

    for names, pos, vel, eff in ((["motor_right", "motor_left"], [0.1, 0.2], [], [0.5, -0.25]),
                                 (list(JOINT_STATE_NAMES_FOR_CHECK), [1.0] * 4, [2.0] * 4, [float("nan"), 3.0, 4.0, -5.0]),
                                 (["a"], [], [1.0], [])):
        m = JointState(name=names, position=pos, velocity=vel, effort=eff)
        m.header.stamp.sec, m.header.stamp.nanosec, m.header.frame_id = 1765812345, 987654321, "xy"
        t, e = joint_state_stamp_effort(serialize_message(m))
        assert t == m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec, t
        assert len(e) == len(eff) and all(a == b or (a != a and b != b) for a, b in zip(e, eff)), (e, eff)


JOINT_STATE_NAMES_FOR_CHECK = ("shoulder_pitch", "shoulder_yaw", "motor_right", "motor_left")


def run_layout(layout: str, seconds: float, warmup: float, domain: int, loop_mode: str | None = None,
               write_on_command: bool = True, plant_sync: str | None = None, realtime_priority: int = 0,
               cpu_dma_latency_us: int = -1, latency_from: str = "trace", one_process_loops: str = "auto",
               one_process_stagger: str = "off", one_process_delivery: str = "local") -> dict:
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
    traced = latency_from == "trace"
    params = node_params(seconds, loop_mode, write_on_command, plant_sync, realtime_priority, cpu_dma_latency_us,
                         layout if traced else None)
    for name in NODES:
        trace_file(layout, name).unlink(missing_ok=True)  # never read a previous run's trace
    procs: dict[str, subprocess.Popen] = {}
    logs = {}
    if LAYOUTS[layout][0] == "one":
        logs["stack"] = open(ROOT / "out" / f"bench_{layout}.log", "w")
        procs["stack"] = subprocess.Popen([sys.executable, __file__, "--child", json.dumps(params),
                                           "--one-process-loops", one_process_loops,
                                           "--one-process-stagger", one_process_stagger,
                                           "--one-process-delivery", one_process_delivery], env=env,
                                          stdout=logs["stack"], stderr=subprocess.STDOUT)
    else:
        for name in STACK_NODES:
            cmd = [sys.executable, "-m", f"shoulder_ros.nodes.{name}", "--ros-args"]
            for k, v in params[name].items():
                cmd += ["-p", f"{k}:={fmt(v)}"]
            if name == "teleop_keyboard":
                cmd += TELEOP_KEYBOARD_REMAP
            logs[name] = open(ROOT / "out" / f"bench_{layout}_{name}.log", "w")
            # kinematics and teleop_keyboard have no real-time parameters and run SCHED_OTHER here
            # (under SCHED_FIFO 40 beside the loops the FIFO processes needed more than the two
            # cores: the loops stalled 93 times over 10 ms in 30 s, 950 Hz)
            procs[name] = subprocess.Popen(cmd, env=env, stdout=logs[name], stderr=subprocess.STDOUT,
                                           stdin=subprocess.DEVNULL)  # teleop_keyboard: no tty, no keys

    from shoulder_ros.nodes.realtime import scheduling_summary, set_process_fifo_priority, set_process_scheduling

    policy_before = (os.sched_getscheduler(0), os.sched_getparam(0).sched_priority)
    if realtime_priority and not traced:
        # the probe measures arrivals: under the nodes' SCHED_FIFO a normal probe thread would wait
        # behind them and add that wait to every latency (its DDS threads are started by rclpy.init);
        # set back after the layout, so a later layout's probe is not real-time by accident
        try:
            set_process_fifo_priority(realtime_priority)
        except PermissionError as exc:
            print(f"  probe: {exc}; the probe runs without it", flush=True)
    probe_scheduling = scheduling_summary()
    ctx = Context()
    rclpy.init(context=ctx, domain_id=domain)
    probe = Node("bench_probe", context=ctx, start_parameter_services=False)
    qos = QoSProfile(depth=200, reliability=ReliabilityPolicy.RELIABLE)
    rec = {"cmd": [], "applied": [], "states": []}
    diags: dict[str, tuple[float, dict]] = {}
    recording = {"on": False}

    # the three 1 kHz streams are taken serialized (raw=True) and only the stamp and efforts are read
    # from the bytes: no message object per sample, so the probe takes less of the 2 cores
    _check_stamp_effort_parser(JointState)
    cmd_append, applied_append, states_append = rec["cmd"].append, rec["applied"].append, rec["states"].append

    def on_cmd(data):
        if recording["on"]:
            cmd_append(joint_state_stamp_effort(data))

    def on_applied(data):
        if recording["on"]:
            applied_append(joint_state_stamp_effort(data))

    def on_states(data):
        if recording["on"]:
            arrival = time.time()
            t, eff = joint_state_stamp_effort(data)
            states_append((t, arrival, eff[2], eff[3]))

    # every node's achieved rates, beside the loops' own statistics: diagnostics publications per
    # node (1 Hz timers), kinematics' pose rate (its joint_states callback, at most max_rate_hz) and
    # teleop_keyboard's twist rate (its 20 Hz timer), arrivals here during the window
    diag_arrivals: dict[str, list[float]] = {}
    rates = {"pose": [], "keyboard_twist": []}

    def on_diag(m):
        now = time.monotonic()
        for s in m.status:
            name = s.name.split(":")[0]
            diags[name] = (now, {v.key: v.value for v in s.values})
            if recording["on"]:
                diag_arrivals.setdefault(name, []).append(now)

    # teleop: bursts of a constant tip twist (TELEOP_BURST_S every TELEOP_PERIOD_S, published at
    # TELEOP_TWIST_HZ); kinematics answers each with joint_command at its teleop rate and stops
    # after twist_timeout_s. Latency: first twist of a burst -> first joint_command (arrival here);
    # rate: joint_command arrivals over the rest of the burst.
    from geometry_msgs.msg import TwistStamped

    teleop = {"bursts": [], "arrivals": []}
    pub_twist = probe.create_publisher(TwistStamped, "teleop/twist", 10)

    def on_twist_timer():
        if not recording["on"]:
            return
        now = time.time()
        if not teleop["bursts"] or now - teleop["bursts"][-1] >= TELEOP_PERIOD_S:
            teleop["bursts"].append(now)
        if now - teleop["bursts"][-1] < TELEOP_BURST_S:
            m = TwistStamped()
            m.twist.linear.y = 0.02  # m/s along the base y axis: a yaw jog
            pub_twist.publish(m)

    def on_joint_command(m):
        if recording["on"] and len(m.velocity) and any(v != 0.0 for v in m.velocity):
            teleop["arrivals"].append(time.time())

    probe.create_timer(1.0 / TELEOP_TWIST_HZ, on_twist_timer)
    probe.create_subscription(JointState, "joint_command", on_joint_command, qos)
    from geometry_msgs.msg import PoseStamped

    probe.create_subscription(PoseStamped, "end_effector/pose",
                              lambda m: rates["pose"].append(time.monotonic()) if recording["on"] else None, qos)
    probe.create_subscription(TwistStamped, TELEOP_KEYBOARD_TWIST,
                              lambda m: rates["keyboard_twist"].append(time.monotonic()) if recording["on"] else None,
                              qos)
    if not traced:
        probe.create_subscription(JointState, "motor_commands", on_cmd, qos, raw=True)
        probe.create_subscription(JointState, "motor_driver/applied", on_applied, qos, raw=True)
        probe.create_subscription(JointState, "joint_states", on_states, qos, raw=True)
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
    diag0 = dict(diags)  # (receipt time, values) per node at the window's start
    cpu0 = {n: cpu_seconds(p.pid) for n, p in procs.items()}
    wait0 = {n: run_queue_wait_s(p.pid) for n, p in procs.items()}
    mine = {os.getpid(), *(p.pid for p in procs.values())}
    me0, others0 = cpu_seconds(os.getpid()), other_processes_cpu_s(mine)
    poll0 = idle_polling_s()
    t0, t0_wall = time.monotonic(), time.time()
    recording["on"] = True
    spin(seconds)
    recording["on"] = False
    span, t1_wall = time.monotonic() - t0, time.time()
    idle_poll = 100.0 * (idle_polling_s() - poll0) / span
    cpu = {n: 100.0 * (cpu_seconds(p.pid) - cpu0[n]) / span for n, p in procs.items()}
    wait = {n: 100.0 * (run_queue_wait_s(p.pid) - wait0[n]) / span for n, p in procs.items()}
    probe_cpu = 100.0 * (cpu_seconds(os.getpid()) - me0) / span
    others1 = other_processes_cpu_s(mine)
    other_cpu = 100.0 * sum(max(0.0, v - others0.get(pid, 0.0)) for pid, v in others1.items()) / span
    spin(1.2)  # one more diagnostics round: window statistics that end now
    final = {k: v[1] for k, v in diags.items()}
    # the nodes' own callback CPU (cumulative in diagnostics) over the window, per receipt time
    callback_cpu = {}
    for name in NODES:
        if name in diag0 and name in diags and "callback_cpu_s" in diags[name][1]:
            (ta, va), (tb, vb) = diag0[name], diags[name]
            # NaN: no diagnostics of that node during the window (its timer starved)
            callback_cpu[name] = (100.0 * (float(vb["callback_cpu_s"]) - float(va["callback_cpu_s"])) / (tb - ta)
                                  if tb > ta else float("nan"))
    ex.shutdown()
    probe.destroy_node()
    rclpy.try_shutdown(context=ctx)
    set_process_scheduling(*policy_before)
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
    hops: dict[str, float] = {}
    if traced:
        rec, hops = traced_records(layout, t0_wall, t1_wall)
    out = summarize(layout, rec, hops, span, final, cpu, wait, probe_cpu, other_cpu, latency_from, callback_cpu)
    out["probe_scheduling"] = probe_scheduling
    out["idle_polling_cpu_percent"] = idle_poll
    out["teleop"] = teleop_summary(teleop["bursts"], teleop["arrivals"])
    out["all_nodes"] = all_node_rates(out, diag_arrivals, rates, params, span)
    return out


def arrival_rate_hz(times: list[float]) -> float:
    """Mean rate (Hz) of arrival times (s): (n - 1) / span; NaN for fewer than two."""
    t = np.sort(np.asarray(times, dtype=float))
    return float((t.size - 1) / (t[-1] - t[0])) if t.size > 1 and t[-1] > t[0] else float("nan")


def all_node_rates(out: dict, diag_arrivals: dict[str, list[float]], rates: dict[str, list[float]],
                   params: dict[str, dict], span_s: float) -> dict:
    """Every node of the stack with what it achieved against its nominal rate (ratio = achieved /
    nominal): the loop nodes' ticks (their own statistics), kinematics' teleop commands (during
    bursts) and poses, teleop_keyboard's twists, and each node's diagnostics publications (1 Hz
    timers; teleop_keyboard has none) received during the window."""
    res: dict[str, dict] = {}

    def entry(name: str, what: str, achieved: float, nominal: float) -> None:
        res.setdefault(name, {})[what] = {"achieved_hz": achieved, "nominal_hz": nominal,
                                          "ratio": achieved / nominal if nominal else float("nan")}

    for name in NODES:
        entry(name, "loop", out["nodes"][name]["rate_hz"], 1000.0)
    entry("kinematics", "teleop_commands", out["teleop"]["command_rate_hz"], params["kinematics"]["teleop_rate_hz"])
    entry("kinematics", "poses", arrival_rate_hz(rates["pose"]), 200.0)  # max_rate_hz default, joint_states at 1 kHz
    entry("teleop_keyboard", "twists", arrival_rate_hz(rates["keyboard_twist"]), params["teleop_keyboard"]["rate_hz"])
    for name in NODES + ["kinematics"]:
        n = len(diag_arrivals.get(name, []))
        entry(name, "diagnostics", n / span_s, 1.0)
    return res


def teleop_summary(bursts: list[float], arrivals: list[float]) -> dict:
    """Teleop latency (first twist of each burst -> first joint_command arriving after it, ms) and
    the joint_command rate over each burst after its first command (Hz); bursts without an answer
    within the burst are counted in ``bursts_unanswered``."""
    arr = np.sort(np.asarray(arrivals, dtype=float))
    lat, rates, missed = [], [], 0
    for t0 in bursts[:-1]:  # the last burst may be cut by the window's end
        inside = arr[(arr >= t0) & (arr < t0 + TELEOP_BURST_S + 0.05)]
        if inside.size == 0:
            missed += 1
            continue
        lat.append(1e3 * (inside[0] - t0))
        if inside.size > 2 and inside[-1] > inside[0]:
            rates.append((inside.size - 1) / (inside[-1] - inside[0]))
    pct = (lambda a, q: float(np.percentile(a, q)) if len(a) else float("nan"))
    return {"bursts": max(0, len(bursts) - 1), "bursts_unanswered": missed,
            "latency_p50_ms": pct(lat, 50), "latency_p99_ms": pct(lat, 99), "latency_max_ms": max(lat, default=float("nan")),
            "command_rate_hz": pct(rates, 50), "command_rate_min_hz": min(rates, default=float("nan"))}


def idle_polling_s() -> float:
    """CPU seconds all CPUs spent in the polling idle state (cpuidle state ``POLL``) since boot: the
    price of ``cpu_dma_latency_us`` 0, which idle time in /proc/stat hides (0 without cpuidle)."""
    total_us = 0
    base = Path("/sys/devices/system/cpu")
    for state in base.glob("cpu[0-9]*/cpuidle/state*"):
        try:
            if (state / "name").read_text().strip() == "POLL":
                total_us += int((state / "time").read_text())
        except (OSError, ValueError):
            continue
    return total_us * 1e-6


def traced_records(layout: str, t0_wall: float, t1_wall: float) -> tuple[dict, dict[str, float]]:
    """The probe's three streams rebuilt from the nodes' timing traces over [t0_wall, t1_wall]:
    ``cmd`` and ``applied`` as (stamp, efforts), ``states`` as (stamp, arrival at the controller,
    motor efforts); and the hop breakdown p50 (ms) from the driver's and the plant's traces."""
    from shoulder_ros.nodes.timing_trace import load_trace

    tr = {}
    for name in NODES:
        f = trace_file(layout, name)
        if not f.exists():
            raise RuntimeError(f"{name} wrote no timing trace {f}; see out/bench_{layout}*.log")
        tr[name] = load_trace(str(f))
    for name, t in tr.items():
        for ch, cols in t.items():
            if int(cols["_dropped"]):
                raise RuntimeError(f"{name} trace {ch} is full ({int(cols['_dropped'])} events dropped)")
    c, a, st = tr["joint_controller"]["command"], tr["motor_driver"]["applied"], tr["joint_controller"]["state"]
    inw = lambda t: (t >= t0_wall) & (t <= t1_wall)  # noqa: E731
    mc, ma, ms = inw(c["stamp_s"]), inw(a["stamp_s"]), inw(st["arrival_s"])
    rec = {"cmd": list(zip(c["stamp_s"][mc], zip(c["effort_right_nm"][mc], c["effort_left_nm"][mc]))),
           "applied": list(zip(a["stamp_s"][ma], zip(a["effort_right_nm"][ma], a["effort_left_nm"][ma]))),
           "states": list(zip(st["stamp_s"][ms], st["arrival_s"][ms], st["effort_right_nm"][ms], st["effort_left_nm"][ms]))}
    rd, sm = tr["motor_driver"]["reading"], tr["plant_sim"]["sample"]
    mr, mp = inw(rd["arrival_s"]), inw(sm["published_s"]) & np.isfinite(sm["setpoint_arrival_s"])
    med = lambda x: float(1e3 * np.median(x)) if len(x) else float("nan")  # noqa: E731
    hops = {"setpoint_to_plant_p50_ms": med(sm["setpoint_arrival_s"][mp] - sm["setpoint_stamp_s"][mp]),
            "plant_step_p50_ms": med(sm["published_s"][mp] - sm["setpoint_arrival_s"][mp]),
            "sample_to_driver_p50_ms": med(rd["arrival_s"][mr] - rd["stamp_s"][mr]),
            "driver_reading_to_joint_states_p50_ms": med(rd["published_s"][mr] - rd["arrival_s"][mr]),
            "joint_states_to_controller_p50_ms": float("nan")}
    # joint_states publish (driver) -> arrival at the controller, matched on the sample stamp (the same
    # ns integer made seconds on two paths: equal within 1 us; samples are about 1 ms apart)
    order = np.argsort(rd["stamp_s"][mr])
    stamps, published_s = rd["stamp_s"][mr][order], rd["published_s"][mr][order]
    if stamps.size > 1 and ms.any():
        want, arrival = st["stamp_s"][ms], st["arrival_s"][ms]
        i = np.clip(np.searchsorted(stamps, want), 1, stamps.size - 1)
        i = np.where(np.abs(stamps[i - 1] - want) < np.abs(stamps[i] - want), i - 1, i)
        ok = np.abs(stamps[i] - want) < 1e-6
        hops["joint_states_to_controller_p50_ms"] = med(arrival[ok] - published_s[i[ok]])
    return rec, hops


def summarize(layout: str, rec: dict, hops: dict[str, float], span: float, final: dict, cpu: dict, wait: dict,
              probe_cpu: float, other_cpu: float, latency_from: str, callback_cpu: dict | None = None) -> dict:
    """The layout's result: latencies matched from ``rec`` and the nodes' final diagnostics
    (``callback_cpu``: percent of a core in each node's hot subscription callbacks over the window)."""
    callback_cpu = callback_cpu or {}
    cmd_t: dict[tuple, float] = {}
    for t, eff in rec["cmd"]:
        cmd_t.setdefault(eff, t)
    states = np.array(rec["states"]) if rec["states"] else np.zeros((0, 4))
    order = np.argsort(states[:, 0]) if len(states) else np.zeros(0, int)
    st_stamp, st_arrival = states[order, 0], states[order, 1]
    # arrival of the first state at or after each stamp: a running minimum of arrivals from the end
    first_arrival = np.minimum.accumulate(st_arrival[::-1])[::-1] if len(states) else st_arrival
    applied_effs = {eff for _, eff in rec["applied"]}
    never_applied = sum(1 for eff in cmd_t if eff not in applied_effs and eff != (0.0, 0.0))
    c2a, a2s, c2s, a2p, c2r = [], [], [], [], []
    st_eff = states[order, 2:4]
    unreflected = 0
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
        a2p.append(st_stamp[i] - t_app)  # to the plant's sampling of that measurement (wall stamp)
        # the first measurement that reflects the command: motor efforts equal to the applied torques
        j = i + np.flatnonzero(np.all(np.abs(st_eff[i:i + 30] - np.asarray(eff)) <= 1e-9 * (1 + np.abs(eff)), axis=1))
        if j.size:
            c2r.append(st_arrival[j[0]] - cmd_t[eff])
        else:
            unreflected += 1
        c2s.append(first_arrival[i] - cmd_t[eff])

    def pct(a, q):
        return float(1e3 * np.percentile(a, q)) if len(a) else float("nan")

    out: dict = {"window_s": span, "latency_from": latency_from, "matched_commands": len(c2s), "commands": len(rec["cmd"]),
                 "latency_p50_ms": pct(c2s, 50), "latency_p99_ms": pct(c2s, 99),
                 "latency_command_to_applied_p50_ms": pct(c2a, 50), "latency_command_to_applied_p99_ms": pct(c2a, 99),
                 "latency_applied_to_joint_states_p50_ms": pct(a2s, 50),
                 "latency_applied_to_joint_states_p99_ms": pct(a2s, 99),
                 "latency_applied_to_sample_p50_ms": pct(a2p, 50), "latency_applied_to_sample_p99_ms": pct(a2p, 99),
                 "latency_reflected_p50_ms": pct(c2r, 50), "latency_reflected_p99_ms": pct(c2r, 99),
                 "commands_never_reflected": unreflected, "commands_never_applied": never_applied,
                 **({"hops": hops} if hops else {}),
                 "nodes": {}}
    # contention: how long the stack's main threads waited for a CPU, and what the rest of the
    # machine (not the stack, not this probe) used meanwhile (percent of one core; 2 cores = 200)
    out["run_queue_wait_percent"] = wait
    out["probe_cpu_percent"] = probe_cpu
    out["other_processes_cpu_percent"] = other_cpu
    if LAYOUTS[layout][0] == "one":
        out["process_cpu_percent"] = cpu["stack"]
    for name in NODES:
        d = final.get(name, {})
        f = lambda k: float(d.get(k, "nan"))  # noqa: E731
        nd = {"rate_hz": f("window_rate_hz"), "period_p50_ms": f("window_period_p50_ms"),
              "period_p99_ms": f("window_period_p99_ms"), "period_max_ms": f("window_period_max_ms"),
              "stalls_over_10ms": int(f("window_stalls_over_10ms")) if d else -1,
              "tick_cpu_percent": f("window_tick_cpu_percent"),
              "tick_lateness_p50_ms": f("window_lateness_p50_ms"), "tick_lateness_p99_ms": f("window_lateness_p99_ms"),
              "missed_deadlines_total": int(f("loop_missed_deadlines")) if d else -1, "loop_mode": d.get("loop_mode", ""),
              "scheduling": d.get("scheduling", ""), "realtime_setup": d.get("realtime_setup", ""),
              # the process's garbage collector since the loop started (nodes/gc_pauses.py): collections
              # per generation, longest pause (ms), longest full (generation 2) pause
              "gc_collections": d.get("gc_collections", ""), "gc_pause_max_ms": f("gc_pause_max_ms"),
              "gc_full_pause_max_ms": f("gc_full_pause_max_ms")}
        nd["callback_cpu_percent"] = callback_cpu.get(name, float("nan"))
        # one process: the node's share of the process is its ticks plus its own callbacks (rclpy's
        # take/deserialize and the executor are the process total's rest); separate: the process
        nd["cpu_percent"] = (cpu[name] if LAYOUTS[layout][0] == "multi"
                             else nd["tick_cpu_percent"] + nd["callback_cpu_percent"])
        if name == "plant_sim":
            nd["dropped_steps_total"] = int(f("dropped_steps")) if d else -1
            # stepping (sync: command steps in the set-point callback, so in one process
            # tick_cpu_percent leaves those steps out); totals since node start
            nd["sync"] = d.get("sync", "")
            for k in ("sync_command_steps", "sync_free_steps", "sync_latched_setpoints", "steps"):
                nd[k + "_total"] = int(f(k)) if k in d else -1
            ts = np.sort(st_arrival)  # measurements reaching the probe or controller (one joint_states per plant step)
            if ts.size > 2:
                nd["joint_states_rate_hz"] = (ts.size - 1) / float(ts[-1] - ts[0])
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
    ap.add_argument("--layouts", default=",".join(LAYOUTS), help=f"comma-separated, of {', '.join(LAYOUTS)}")
    ap.add_argument("--output", default=str(ROOT / "benchmarks" / "results" / "ros_loop.json"))
    ap.add_argument("--loop-mode", default=None, choices=["timer", "deadline"],
                    help="RateLoop mode of the three nodes (default: the nodes' default; see shoulder_ros/nodes/loop.py)")
    ap.add_argument("--no-write-on-command", action="store_true",
                    help="motor_driver writes only on its tick (write_on_command:=false)")
    ap.add_argument("--plant-sync", default=None, choices=["clock", "command"],
                    help="plant_sim sync mode (default: the node's default, command; see shoulder_ros/nodes/plant_sim.py)")
    ap.add_argument("--realtime-priority", type=int, default=50,
                    help="realtime_priority of the three nodes (1-99: SCHED_FIFO, see shoulder_ros/nodes/realtime.py; "
                         "0 = off) in the layouts with real-time settings")
    ap.add_argument("--cpu-dma-latency-us", type=int, default=0,
                    help="cpu_dma_latency_us of the three nodes (PM QoS request, 0 = idle CPUs poll; -1 = off) in the "
                         "layouts with real-time settings")
    ap.add_argument("--latency-from", default="trace", choices=["trace", "probe"],
                    help="trace: the nodes' timing traces (arrival of joint_states at the controller); probe: this "
                         "process subscribes to the three 1 kHz streams (arrival at the probe)")
    ap.add_argument("--child", default=None, help=argparse.SUPPRESS)  # one_process child: the nodes' parameters (JSON)
    ap.add_argument("--one-process-loops", default="auto", choices=["auto", "thread", "spin"],
                    help="one_process: the loops tick in a thread of their own, in the spinning thread's round robin "
                         "(spin), or as shoulder-stack does (auto, default: LoopDriver.auto_threaded, the round robin)")
    ap.add_argument("--one-process-stagger", default="off", choices=["on", "off"],
                    help="one_process: the loops' deadlines staggered over the period (on) or one grid (off, "
                         "default, as shoulder-stack; see LoopDriver)")
    ap.add_argument("--one-process-delivery", default="local", choices=["local", "dds"],
                    help="one_process: the loop topics delivered in process while nobody else subscribes (local, "
                         "default, as shoulder-stack; nodes/local_delivery.py) or every message through DDS")
    ap.add_argument("--echo", action="store_true", help=argparse.SUPPRESS)  # the raw round trip's echo process
    ap.add_argument("--echo-realtime", default="0,-1", help=argparse.SUPPRESS)  # its priority,cpu_dma_latency_us
    ap.add_argument("--round-trip-seconds", type=float, default=10.0,
                    help="window of the raw rclpy round trip between two processes (the latency reference)")
    a = ap.parse_args(argv)
    if a.child is not None:
        child_one_process(json.loads(a.child), {"thread": True, "spin": False, "auto": None}[a.one_process_loops],
                          a.one_process_stagger == "on", a.one_process_delivery == "local")
        return 0
    if a.echo:
        prio_s, lat_s = a.echo_realtime.split(",")
        child_echo(int(prio_s), int(lat_s))
        return 0
    (ROOT / "out").mkdir(exist_ok=True)
    result = {"description": "plant_sim(nominal) + motor_driver(sim) + joint_controller at 1 kHz; see "
                             "benchmarks/ros_loop.py docstring for the definitions",
              "targets": TARGETS, "machine": {"cpus": os.cpu_count(), "loadavg_start": os.getloadavg()},
              "notes": ["loops catch up a backlog of up to loop_max_catch_up (default 5) periods; "
                        "missed_deadlines_total counts skipped deadlines since node start (warm-up included)",
                        "plant_sim sync (node default command): a set-point runs the due plant step at once, so "
                        "no wait for the plant's own tick; --plant-sync clock for the previous behaviour",
                        "latency_reflected_*: command to the first joint_states whose motor efforts equal the "
                        "applied torques (noise-free current sensor), the measurement that really used it; "
                        "latency_* (first sample stamped after applied) is only a lower bound with sync clock",
                        "latency measured from the nodes' timing traces (arrival of joint_states at the controller) "
                        "unless latency_from says probe (arrival at this process, which subscribes to the streams)",
                        "real-time settings (realtime_priority: SCHED_FIFO; cpu_dma_latency_us: PM QoS request, 0 = "
                        "idle CPUs poll) in one_process and multi_process, not in multi_process_default_scheduling; "
                        "what each node got is its 'scheduling'",
                        "multi_process: four DDS hops between Python processes per cycle (controller -> driver -> "
                        "plant -> driver -> controller), each waking two threads; see the module docstring"]}
    if a.latency_from == "trace" and a.seconds + a.warmup + 100.0 > 600.0:
        ap.error("the nodes' timing traces hold 600 s at 1 kHz (discovery and warm-up included): use "
                 "--seconds <= 495 or --latency-from probe")
    layouts = a.layouts.split(",")
    unknown = [x for x in layouts if x not in LAYOUTS]
    if unknown:
        ap.error(f"unknown layout(s) {unknown}; choose from {list(LAYOUTS)}")
    print(f"[ros_loop] raw rclpy round trip between two processes: {a.round_trip_seconds:.0f} s ...", flush=True)
    rtt = result["raw_round_trip"] = raw_round_trip(a.domain + len(LAYOUTS), a.round_trip_seconds)
    print(f"  round trip (two hops) p50 {rtt['p50_ms']:.3f} ms, p99 {rtt['p99_ms']:.3f} ms ({rtt['samples']} samples)")
    rtt_rt = None
    if a.realtime_priority or a.cpu_dma_latency_us >= 0:
        # the like-for-like reference: both ends under the loop layouts' real-time settings
        print(f"[ros_loop] raw round trip under SCHED_FIFO {a.realtime_priority}, cpu_dma_latency "
              f"{a.cpu_dma_latency_us} us: {a.round_trip_seconds:.0f} s ...", flush=True)
        rtt_rt = result["raw_round_trip_realtime"] = raw_round_trip(
            a.domain + len(LAYOUTS) + 1, a.round_trip_seconds, realtime_priority=a.realtime_priority,
            cpu_dma_latency_us=a.cpu_dma_latency_us)
        print(f"  round trip (two hops, real-time settings) p50 {rtt_rt['p50_ms']:.3f} ms, p99 "
              f"{rtt_rt['p99_ms']:.3f} ms ({rtt_rt['samples']} samples)")
    for i, layout in enumerate(layouts):
        rt = LAYOUTS[layout][1]
        prio, lat = (a.realtime_priority, a.cpu_dma_latency_us) if rt else (0, -1)
        anchor = host_speed_anchor()
        print(f"[ros_loop] {layout}: {a.seconds:.0f} s ... (host anchor: publish {anchor['publish_us']:.1f} us, "
              f"python loop {anchor['python_loop_ms']:.1f} ms)", flush=True)
        load0 = os.getloadavg()
        result[layout] = run_layout(layout, a.seconds, a.warmup, a.domain + i, a.loop_mode, not a.no_write_on_command,
                                    a.plant_sync, prio, lat, a.latency_from, a.one_process_loops, a.one_process_stagger,
                                    a.one_process_delivery)
        if LAYOUTS[layout][0] == "one":
            result[layout]["one_process_loops"] = a.one_process_loops
            result[layout]["one_process_delivery"] = a.one_process_delivery
            result[layout]["one_process_stagger"] = a.one_process_stagger
        result[layout]["host_anchor"] = anchor
        if LAYOUTS[layout][0] == "one" and result[layout].get("rate_hz", 0) > 0:
            # CPU per achieved cycle (us) and in publish-anchor units (host-independent)
            cyc = 1e4 * result[layout]["process_cpu_percent"] / result[layout]["rate_hz"]
            result[layout]["cpu_per_cycle_us"] = cyc
            result[layout]["cpu_per_cycle_over_publish"] = cyc / anchor["publish_us"]
            print(f"  one process: {cyc:.0f} us of CPU per cycle = {cyc / anchor['publish_us']:.0f} publishes of the "
                  f"anchor ({anchor['publish_us']:.1f} us each; a 1 kHz cycle has 1000 us)")
        result[layout]["realtime_priority"], result[layout]["cpu_dma_latency_us"] = prio, lat
        nodes = result[layout]["nodes"].values()
        result[layout]["realtime_applied"] = all(
            v["scheduling"] == (f"SCHED_FIFO {prio}" if prio else "SCHED_OTHER")
            and (lat == -1 or f"cpu_dma_latency {lat} us" in v["realtime_setup"]) and "refused" not in v["realtime_setup"]
            for v in nodes)
        result[layout]["write_on_command"] = not a.no_write_on_command
        result[layout]["plant_sync"] = a.plant_sync or "node default"
        result[layout]["loadavg_start"], result[layout]["loadavg_end"] = load0, os.getloadavg()
        result[layout]["loop_mode"] = a.loop_mode or "node default"
        r = result[layout]
        print(f"  rate {r['rate_hz']:.1f} Hz (min over nodes), period p50 {r['period_p50_ms']:.3f} ms, "
              f"p99 {r['period_p99_ms']:.3f} ms, stalls>10ms {r['stalls_over_10ms']}")
        print(f"  latency command->joint_states p50 {r['latency_p50_ms']:.3f} ms, p99 {r['latency_p99_ms']:.3f} ms "
              f"(command->applied p50 {r['latency_command_to_applied_p50_ms']:.3f} ms; "
              f"applied->joint_states p50 {r['latency_applied_to_joint_states_p50_ms']:.3f} ms, of it "
              f"applied->plant sample {r['latency_applied_to_sample_p50_ms']:.3f} ms; "
              f"{r['matched_commands']} matched)")
        if "hops" in r:
            print("  hops p50 (ms): " + ", ".join(f"{k[:-7]} {v:.3f}" for k, v in r["hops"].items()))
        print(f"  command->first joint_states reflecting it p50 {r['latency_reflected_p50_ms']:.3f} ms, p99 "
              f"{r['latency_reflected_p99_ms']:.3f} ms ({r['commands_never_reflected']} commands never measured, "
              f"{r['commands_never_applied']} never applied)")
        for n, v in r["nodes"].items():
            print(f"  {n:17s} rate {v['rate_hz']:7.1f} Hz  p50 {v['period_p50_ms']:.3f} ms  p99 {v['period_p99_ms']:.3f} ms"
                  f"  max {v['period_max_ms']:.1f} ms  stalls {v['stalls_over_10ms']}  cpu {v['cpu_percent']:.1f} %"
                  f"  gc {v['gc_collections'] or '?'} (max pause {v['gc_pause_max_ms']:.2f} ms)")
            if "hardware_write_rate_hz" in v:
                print(f"  {'':17s} hardware writes {v['hardware_write_rate_hz']:7.1f} Hz  p50 "
                      f"{v['hardware_write_period_p50_ms']:.3f} ms  p99 {v['hardware_write_period_p99_ms']:.3f} ms  "
                      f"stalls {v['hardware_write_stalls_over_10ms']}")
        ps = r["nodes"]["plant_sim"]
        print(f"  plant_sim sync {ps['sync']}: steps on set-point {ps['sync_command_steps_total']}, by the loop "
              f"{ps['sync_free_steps_total']}, set-points latched {ps['sync_latched_setpoints_total']} (since start); "
              f"joint_states {ps.get('joint_states_rate_hz', float('nan')):.1f} Hz")
        print(f"  main threads waiting for a CPU (% of wall): "
              + ", ".join(f"{k} {v:.1f}" for k, v in r["run_queue_wait_percent"].items())
              + f"; other processes used {r['other_processes_cpu_percent']:.0f} % of a core, probe "
              f"{r['probe_cpu_percent']:.0f} %")
        print("  scheduling: " + "; ".join(f"{n} {v['scheduling'] or '?'} [{v['realtime_setup']}]"
                                          for n, v in r["nodes"].items())
              + f"; idle CPUs polling {r['idle_polling_cpu_percent']:.0f} % of a core")
        if not r["realtime_applied"]:
            print(f"  WARNING: the nodes did not get the requested settings (priority {prio}, cpu_dma_latency {lat}); "
                  "this layout ran without them", flush=True)
        r["latency_over_raw_round_trip"] = r["latency_p50_ms"] / rtt["p50_ms"]
        r["meets_targets"]["latency_within_2x_round_trip"] = bool(r["latency_over_raw_round_trip"] <= 2.0)
        print(f"  loop latency p50 / raw round trip p50 = {r['latency_over_raw_round_trip']:.2f} (target <= 2)")
        if rtt_rt is not None and rt:
            r["latency_over_raw_round_trip_realtime"] = r["latency_p50_ms"] / rtt_rt["p50_ms"]
            print(f"  loop latency p50 / raw round trip p50 under the same real-time settings = "
                  f"{r['latency_over_raw_round_trip_realtime']:.2f} (like for like; the target's reference is the "
                  "default-scheduling one above)")
        tp = r["teleop"]
        print(f"  teleop: twist -> joint_command p50 {tp['latency_p50_ms']:.1f} ms, p99 {tp['latency_p99_ms']:.1f} ms, "
              f"max {tp['latency_max_ms']:.1f} ms; kinematics teleop rate {tp['command_rate_hz']:.1f} Hz "
              f"(min {tp['command_rate_min_hz']:.1f}); {tp['bursts_unanswered']} of {tp['bursts']} bursts unanswered")
        print("  every node (achieved / nominal Hz): " + "; ".join(
            f"{n} " + ", ".join(f"{w} {v['achieved_hz']:.1f}/{v['nominal_hz']:g}" for w, v in d.items())
            for n, d in r["all_nodes"].items()))
        print(f"  targets met: {r['meets_targets']}", flush=True)
    result["machine"]["loadavg_end"] = os.getloadavg()
    Path(a.output).parent.mkdir(parents=True, exist_ok=True)
    Path(a.output).write_text(json.dumps(result, indent=2) + "\n")
    print(f"[ros_loop] wrote {a.output}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
