"""Shared plumbing of the shoulder_ros nodes: contract topic names, QoS, parameters, diagnostics,
the fixed-rate loop and the ``main`` wrapper. No physics here.

QoS: every publisher is RELIABLE, KEEP_LAST (depth 10), so reliable subscribers (the recorder) and
best-effort ones both match. Control-loop subscribers of measurements use BEST_EFFORT KEEP_LAST 1:
at 1 kHz only the newest sample matters and a retransmission would only add latency; streamed
torque commands use RELIABLE KEEP_LAST 1 (newest only, not lost); sporadic commands (targets,
enable) RELIABLE KEEP_LAST 10.

Loop (:class:`RateLoop`), parameter ``loop_mode``:

- ``deadline`` (default): absolute deadlines t0 + k T on the monotonic clock, run by a
  :class:`LoopDriver` from the spinning thread (what :func:`run_node` and :func:`spin_executor` with
  ``nodes`` do): ``spin_once`` waits for events with a timeout up to the next deadline, then the
  due ticks run. No rcl timer in the loop, so no timer dispatch per tick and no period silently
  skipped when a callback delays the executor: a late tick runs at once and keeps the grid, a
  backlog of up to ``loop_max_catch_up`` periods (default 5) is run back to back (events spun in
  between), an older backlog is skipped and counted as missed deadlines. The loops of one process
  are staggered over the period. Under any other spinning (a test's own ``spin_once`` loop) a
  fallback rcl timer ticks the loop as in ``timer`` mode.
- ``timer``: ``create_timer`` on the node's clock (ROS time, so it follows ``/clock`` under
  ``use_sim_time``; use it for nodes that should follow simulated time). rcl skips a period when a
  callback is late.

Measured with plant_sim + motor_driver + joint_controller in one process (EventsExecutor) while
two CPU-bound processes of other work shared the two cores, 8 s runs: ``timer`` 750-980 ticks/s,
period p99 1.4-6 ms; ``deadline`` (driven, staggered) 994-996 ticks/s, period p99 1.1-1.2 ms, tick
lateness p99 0.2-0.3 ms in most runs, but some runs 660-780 ticks/s with lateness p99 about 5 ms
(the process then got about half a core: its main thread waited runnable for a CPU 21-28 % of the
time, against 1 % in the good runs, from ``/proc/<pid>/schedstat``: the scheduler, not the loop).
``benchmarks/ros_loop.py`` has the full numbers and reports that wait.

Per-message costs measured on this VM (CPU time): ``Clock.now().to_msg()`` 7 us (so stamps use
:func:`now_ns`, ``time.time_ns()`` when the node does not follow ``/clock``, 0.1 us), publish of a
4-joint JointState 7-9 us, take + dispatch of one subscription in EventsExecutor about 17 us, in
SingleThreadedExecutor 120-140 us per ``spin_once``.
"""
from __future__ import annotations

import math
import os
import time
from typing import Any, Callable, Iterable, Mapping, Sequence

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.clock import ClockType
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from rcl_interfaces.msg import ParameterDescriptor

from shoulder_ros.model.parameters import config_dir
from shoulder_ros.model.yamlio import safe_load_file

from .realtime import CpuLatencyRequest, scheduling_summary, set_process_fifo_priority
from .timing_trace import TimingTrace

__all__ = [
    "PUB_QOS", "LOOP_SUB_QOS", "CMD_SUB_QOS", "LATEST_SUB_QOS", "contract", "topic", "hw_topic", "JOINT_STATE_NAMES",
    "LINK_JOINTS", "MOTOR_JOINTS", "normalize_overrides", "declare_parameters", "params_file",
    "make_status", "DiagnosticsPublisher", "RateLoop", "ThrottledLog", "stamp_to_s", "s_to_stamp", "run_node",
    "make_executor", "spin_executor", "context_outlives", "named", "clock_s", "now_s", "now_ns", "set_stamp_ns", "NameIndex",
    "LoopDriver", "rate_loops", "CallbackCpu", "configure_realtime", "release_realtime", "realtime_values",
    "make_timing_trace", "save_timing_trace",
]

PUB_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10, reliability=ReliabilityPolicy.RELIABLE)
LOOP_SUB_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.BEST_EFFORT)
CMD_SUB_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10, reliability=ReliabilityPolicy.RELIABLE)
#: Streamed set-points (motor torques): reliable but only the newest kept, so a late subscriber
#: never works through a backlog of stale commands (which added 10+ ms of delay under load).
LATEST_SUB_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.RELIABLE)

_CONTRACT: dict[str, Any] | None = None


def contract() -> dict[str, Any]:
    """The parsed ``msg_config/contract.yaml`` (cached; read-only use)."""
    global _CONTRACT  # noqa: PLW0603 - a read-only cache of a shipped file
    if _CONTRACT is None:
        _CONTRACT = safe_load_file(os.path.join(config_dir(), "contract.yaml"))
    return _CONTRACT


def topic(name: str) -> str:
    """A contract topic name (raises KeyError for names the contract does not list)."""
    if name not in contract()["topics"]:
        raise KeyError(f"topic {name!r} is not in msg_config/contract.yaml")
    return name


def hw_topic(name: str) -> str:
    """A hardware-level topic name of the contract (``hw/...``, ``plant_sim/true_state``)."""
    if name not in contract()["hardware_topics"]:
        raise KeyError(f"hardware topic {name!r} is not in msg_config/contract.yaml")
    return name


LINK_JOINTS: tuple[str, ...] = tuple(contract()["joints"]["link"])
MOTOR_JOINTS: tuple[str, ...] = tuple(contract()["joints"]["motors"])
JOINT_STATE_NAMES: tuple[str, ...] = tuple(contract()["joints"]["joint_states_order"])


def params_file(node_name: str) -> str:
    """Path of the shipped ``msg_config/<node>.yaml``."""
    return os.path.join(config_dir(), f"{node_name}.yaml")


def normalize_overrides(overrides: Iterable[Parameter] | Mapping[str, Any] | None) -> list[Parameter]:
    """Accept a list of rclpy Parameters or a plain dict {name: value}."""
    if overrides is None:
        return []
    if isinstance(overrides, Mapping):
        return [Parameter(k, value=list(v) if isinstance(v, tuple) else v) for k, v in overrides.items()]
    return list(overrides)


def _coerce(name: str, value: Any, default: Any) -> Any:
    if isinstance(default, bool):
        if isinstance(value, bool):
            return value
        raise ValueError(f"parameter {name!r} must be a bool, got {value!r}")
    if isinstance(default, float):
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            return float(value)
        raise ValueError(f"parameter {name!r} must be a number, got {value!r}")
    if isinstance(default, int):
        if isinstance(value, int) and not isinstance(value, bool):
            return value
        if isinstance(value, float) and value.is_integer():
            return int(value)
        raise ValueError(f"parameter {name!r} must be an integer, got {value!r}")
    if isinstance(default, str):
        return str(value)
    if isinstance(default, (list, tuple)):
        return [float(v) for v in value] if all(isinstance(v, (int, float)) for v in default) else list(value)
    return value


def declare_parameters(node: Node, defaults: Mapping[str, Any]) -> dict[str, Any]:
    """Declare each parameter (dynamic typing, so ``-p rate_hz:=1000`` works for a float) and return
    the values coerced to the type of the default. Unknown types or bad values raise ValueError."""
    desc = ParameterDescriptor(dynamic_typing=True)
    out: dict[str, Any] = {}
    for name, default in defaults.items():
        val = node.declare_parameter(name, default, desc).value
        out[name] = _coerce(name, default if val is None else val, default)
    return out


def make_status(name: str, level: int, message: str, values: Mapping[str, Any], hardware_id: str = "") -> DiagnosticStatus:
    """A DiagnosticStatus with its values stringified (floats with 6 significant digits)."""
    kv = []
    for k, v in values.items():
        s = f"{v:.6g}" if isinstance(v, float) else str(v)
        kv.append(KeyValue(key=str(k), value=s))
    return DiagnosticStatus(level=level if isinstance(level, bytes) else bytes([level]), name=name, message=message, hardware_id=hardware_id, values=kv)


class DiagnosticsPublisher:
    """Publishes ``diagnostics`` every ``period_s`` from ``collect() -> list[DiagnosticStatus]``."""

    def __init__(self, node: Node, collect: Callable[[], list[DiagnosticStatus]], period_s: float = 1.0) -> None:
        self._node = node
        self._collect = collect
        self.pub = node.create_publisher(DiagnosticArray, topic("diagnostics"), PUB_QOS)
        self.timer = node.create_timer(period_s, self.publish)

    def publish(self) -> None:
        msg = DiagnosticArray()
        msg.header.stamp = self._node.get_clock().now().to_msg()
        msg.status = self._collect()
        self.pub.publish(msg)


class ThrottledLog:
    """A warning at most every ``period_s`` (counting the suppressed ones)."""

    def __init__(self, node: Node, period_s: float = 1.0) -> None:
        self._node = node
        self._period = period_s
        self._last = -math.inf
        self.suppressed = 0

    def warn(self, text: str) -> None:
        now = time.monotonic()
        if now - self._last >= self._period:
            extra = f" ({self.suppressed} similar suppressed)" if self.suppressed else ""
            self._node.get_logger().warning(text + extra)
            self._last, self.suppressed = now, 0
        else:
            self.suppressed += 1


class RateLoop:
    """Fixed-rate loop calling ``tick(now_s, deadlines_passed)`` in the spinning thread.

    ``now_s`` is the node clock (s) when the tick runs. ``deadlines_passed`` is the number of loop
    periods this tick serves: 1 normally; n > 1 when n - 1 periods were skipped (counted in
    :attr:`missed`, never run). Summed over the ticks it is the number of periods elapsed, in
    either mode, so a tick that advances a simulation by ``deadlines_passed`` periods (plant_sim,
    up to its own ``max_catchup_steps``, dropping and counting the rest) keeps simulated time equal
    to wall time; ticks that only act on the newest data (controller, driver) ignore it. Modes:

    - ``deadline`` (default): absolute deadlines t0 + k T on the monotonic clock. A
      :class:`LoopDriver` (what :func:`spin_executor` and :func:`run_node` use) runs the tick from the
      spinning thread at each deadline, waiting for executor events with ``spin_once`` and a timeout
      up to the next deadline: no rcl timer, so no timer dispatch and no period lost when a
      callback makes the executor late. Bounded catch-up, like a real-time loop on absolute
      deadlines (``clock_nanosleep(TIMER_ABSTIME)``, ros2_control's ``next += period``): a late tick
      runs at once with ``deadlines_passed`` = 1 and the grid is kept, so the next passed deadline
      runs right after it (the driver spins the executor in between); jitter of a few periods costs
      no iteration (counted in :attr:`caught_up`). A backlog of more than ``max_catch_up``
      (node parameter ``loop_max_catch_up``) periods is cut: the oldest excess deadlines are
      skipped and served by one tick (``deadlines_passed`` = 1 + skipped, counted in
      :attr:`missed`), the last ``max_catch_up`` run back to back; a stall longer than
      :attr:`RESYNC_PERIODS` is served by one tick (no catch-up), the grid keeping its phase. ``max_catch_up`` = 0 skips every passed
      deadline (no catch-up). The price: under sustained overload (ticks slower than the rate) the
      loop runs up to ``max_catch_up`` periods behind its grid, back to back, where the skipping
      loop ran at most one period late; the tick still gets the current ``now_s``. Under any other spinning (a test's own ``spin_once`` loop) a fallback
      rcl timer at the rate ticks the loop, as in ``timer`` mode.
    - ``timer``: one rcl timer at the rate on the node clock (follows ``/clock`` under
      ``use_sim_time``); rcl skips periods when a callback is late (no catch-up; the skipped ones
      are reported in ``deadlines_passed`` and :attr:`missed`).

    The last :attr:`RING` tick times, tick CPU times and (driven) lateness are kept for
    :meth:`window_stats`.
    """

    RING = 1 << 17  # 131 s of history at 1 kHz
    RESYNC_PERIODS = 50  # a stall longer than this many periods is served by one tick, not caught up
    MAX_CATCH_UP = 5  # default backlog (periods) run late back to back in deadline mode

    def __init__(self, node: Node, rate_hz: float, tick: Callable[[float, int], None], mode: str = "deadline",
                 max_catch_up: int = MAX_CATCH_UP) -> None:
        if not rate_hz > 0:
            raise ValueError("rate_hz must be positive")
        if mode not in ("deadline", "timer"):
            raise ValueError(f"loop_mode must be 'deadline' or 'timer', got {mode!r}")
        if not 0 <= max_catch_up <= self.RESYNC_PERIODS:
            raise ValueError(f"loop_max_catch_up must be in [0, {self.RESYNC_PERIODS}], got {max_catch_up!r}")
        self.node = node
        self.period_s = 1.0 / rate_hz
        self.mode = mode
        self.max_catch_up = int(max_catch_up)
        self._tick = tick
        self.ticks = 0
        self.missed = 0  # deadlines skipped: never run, reported in the deadlines_passed of the tick after them
        self.caught_up = 0  # deadline mode: ticks run late, back to back with the next passed deadline
        self.max_period_s = 0.0
        self._last_tick: float | None = None
        self._timer_next: float | None = None
        self._ring_t = np.zeros(self.RING)  # monotonic tick times (s)
        self._ring_cpu = np.zeros(self.RING)  # thread CPU time spent in each tick (s)
        self._ring_late = np.zeros(self.RING)  # driven ticks: start time minus the deadline (s)
        self._n = 0
        self._next: float | None = None  # next absolute deadline (driven deadline mode, monotonic s)
        self.driven = False
        self._timer = node.create_timer(self.period_s, self._on_timer)

    # --- driven deadline mode (LoopDriver) -------------------------------------------------------
    def attach(self, phase_s: float = 0.0, start_s: float | None = None) -> None:
        """Hand the loop to a :class:`LoopDriver`: the fallback timer stops, deadlines start
        ``phase_s`` after ``start_s`` (monotonic s; default now)."""
        if self.mode != "deadline":
            raise ValueError("only a deadline-mode RateLoop can be driven")
        if self._timer is not None:
            self._timer.cancel()
        self.driven = True
        self._last_tick = None  # driven ticks are timed on the monotonic clock, timer ticks on the node's
        self._next = (time.monotonic() if start_s is None else start_s) + phase_s

    def detach(self) -> None:
        """Back to the fallback timer (the driver stopped)."""
        if self.driven:
            if self._timer is not None:
                self._timer.reset()
            self._timer_next = None  # the timer's grid starts again: nothing to count against
            self._last_tick = None
        self.driven = False

    @property
    def next_deadline(self) -> float:
        """Next absolute deadline (monotonic s); +inf when not driven."""
        return self._next if self.driven and self._next is not None else math.inf

    def run_if_due(self, now: float) -> bool:
        """Run the tick if a deadline has passed at monotonic time ``now``; True if it ran.

        One tick per call (the :class:`LoopDriver` spins the executor between calls). A tick up to
        :attr:`max_catch_up` periods behind serves one deadline and keeps the grid (the next call
        runs the next passed deadline at once); a larger backlog is cut to :attr:`max_catch_up`
        by skipping the oldest deadlines (this tick serves them too: ``deadlines_passed`` > 1,
        counted in :attr:`missed`); beyond :attr:`RESYNC_PERIODS` this tick serves the whole backlog
        and the next deadline is the grid's next one after ``now``."""
        nxt = self._next
        if nxt is None or now < nxt:
            return False
        backlog = 1 + int((now - nxt) / self.period_s)  # deadlines passed and not yet served
        if backlog > self.RESYNC_PERIODS:  # a long stall: this tick serves the whole backlog, no catch-up;
            n = backlog                      # the grid keeps its phase (loops of one driver stay staggered)
            self._next = nxt + n * self.period_s
        else:
            n = max(1, backlog - self.max_catch_up)  # deadlines this tick serves (skips n - 1 of them)
            self._next = nxt + n * self.period_s
            if backlog > n:
                self.caught_up += 1  # run late, back to back with the next one
        self.missed += n - 1
        self._record(now)
        self._run_tick(now_s(self.node), n, now - nxt)
        return True

    # --- fallback / timer mode ---------------------------------------------------------------
    def _on_timer(self) -> None:
        now = now_s(self.node)
        # rcl already moved the timer to its next grid point: count the periods on that grid (a tick
        # more than half a period late, counted against the previous tick, counted one period twice)
        until_ns = self._timer.time_until_next_call()
        nxt = None if until_ns is None else now + until_ns * 1e-9
        n = 1
        if self._timer_next is not None and nxt is not None:  # not the first timer tick since (re)start
            n = max(1, int(round((nxt - self._timer_next) / self.period_s)))
            self.missed += n - 1
        self._timer_next = nxt
        self._record(now)
        self._run_tick(now, n, math.nan)

    def _record(self, now: float) -> None:
        if self._last_tick is not None:
            self.max_period_s = max(self.max_period_s, now - self._last_tick)
        self._last_tick = now
        self.ticks += 1

    def _run_tick(self, now: float, n: int, lateness_s: float) -> None:
        if not self.node.context.ok():  # shutting down (SIGINT/SIGTERM): publishing would fail
            return
        i = self._n % self.RING
        self._ring_t[i] = time.monotonic()
        self._ring_late[i] = lateness_s
        c0 = time.thread_time()
        try:
            self._tick(now, n)
        finally:
            self._ring_cpu[i] = time.thread_time() - c0
            self._n += 1

    def window_stats(self, window_s: float, stall_s: float = 0.010) -> dict[str, float]:
        """Achieved rate, period p50/p99/max (ms), stalls (periods > stall_s), tick CPU % and (when
        driven) tick lateness p50/p99 (ms) over the last ``window_s`` seconds of wall time."""
        n = min(self._n, self.RING, int(1.5 * window_s / self.period_s) + 10)
        if n < 3:
            return {"window_ticks": n}
        order = np.arange(self._n - n, self._n) % self.RING
        t = self._ring_t[order]
        cpu = self._ring_cpu[order]
        late = self._ring_late[order]
        keep = t >= time.monotonic() - window_s
        t, cpu, late = t[keep], cpu[keep], late[keep]
        if t.size < 3:
            return {"window_ticks": int(t.size)}
        per = np.diff(t)
        span = float(t[-1] - t[0])
        out = {"window_s": span, "window_ticks": int(t.size), "rate_hz": (t.size - 1) / span,
               "period_p50_ms": 1e3 * float(np.percentile(per, 50)), "period_p99_ms": 1e3 * float(np.percentile(per, 99)),
               "period_max_ms": 1e3 * float(per.max()), "stalls_over_10ms": int(np.sum(per > stall_s)),
               "tick_cpu_percent": 100.0 * float(cpu.sum()) / span}
        late = late[np.isfinite(late)]
        if late.size:
            out["lateness_p50_ms"] = 1e3 * float(np.percentile(late, 50))
            out["lateness_p99_ms"] = 1e3 * float(np.percentile(late, 99))
        return out

    def stats(self) -> dict[str, Any]:
        return {"loop_mode": self.mode + (" (driven)" if self.driven else ""), "loop_ticks": self.ticks,
                "loop_missed_deadlines": self.missed, "loop_caught_up_ticks": self.caught_up,
                "loop_max_catch_up": self.max_catch_up, "loop_max_period_ms": 1e3 * self.max_period_s}

    def stop(self) -> None:
        """Stop ticking (idempotent)."""
        self.driven = False
        self._next = None
        if self._timer is not None:
            self._timer.cancel()


class CallbackCpu:
    """Thread CPU time spent in a node's hot subscription callbacks (s, cumulative,
    :attr:`seconds`): with the loop's tick CPU it is the node's own work when several nodes share
    one process and thread, where process CPU cannot be split (rclpy's take and deserialization
    before a callback are not included). Nested wrapped calls count once."""

    def __init__(self) -> None:
        self.seconds = 0.0
        self._depth = 0

    def wrap(self, callback: Callable[..., Any]) -> Callable[..., Any]:
        """``callback`` with its thread CPU time added to :attr:`seconds`."""
        def charged(*args: Any) -> Any:
            self._depth += 1
            c0 = time.thread_time() if self._depth == 1 else 0.0
            try:
                return callback(*args)
            finally:
                if self._depth == 1:
                    self.seconds += time.thread_time() - c0
                self._depth -= 1
        return charged


def rate_loops(nodes: Iterable[Node]) -> list[RateLoop]:
    """The :class:`RateLoop` attributes of ``nodes`` (in node order)."""
    return [v for n in nodes for v in vars(n).values() if isinstance(v, RateLoop)]


class LoopDriver:
    """Runs deadline-mode :class:`RateLoop` ticks from the thread that spins ``executor``.

    :meth:`spin_once` runs every loop whose deadline has passed (one tick each), then waits for one
    executor event at most until the next deadline. One thread, so ticks and callbacks never
    overlap. A loop catching up (a backlog of passed deadlines, see :meth:`RateLoop.run_if_due`)
    runs one tick per call, and each call spins the executor (timeout 0 when a deadline has already
    passed), so a catch-up burst never starves subscriptions and services.

    Loops of nodes that follow ``/clock`` (``use_sim_time``) are left to their fallback timer, which
    runs on ROS time. With ``stagger`` (default) loop i of n starts i/n of its period later, so the loops of one
    process tick in turn instead of in one burst. Measured with plant_sim, motor_driver and
    joint_controller in one process while two CPU-bound processes shared the two cores: in one
    burst 690-780 ticks/s with tick lateness p99 4.6-5.1 ms (the process ran at about 50 % of a
    core); staggered 990 ticks/s, lateness p99 0.36 ms, period p99 1.2 ms (82 % of a core).
    """

    def __init__(self, executor, loops: Iterable[RateLoop], stagger: bool = True) -> None:
        self.executor = executor
        # a node following /clock (use_sim_time) keeps its fallback timer on ROS time
        self.loops = [lp for lp in loops if lp.mode == "deadline"
                      and not getattr(lp.node.get_clock(), "ros_time_is_active", False)]
        t0 = time.monotonic()  # one origin: the stagger is exact whatever happens between the attaches
        for i, lp in enumerate(self.loops):
            lp.attach(lp.period_s * i / len(self.loops) if stagger else 0.0, t0)

    def spin_once(self, timeout_sec: float = 0.1) -> None:
        now = time.monotonic()
        nxt = now + timeout_sec  # then the earliest next deadline
        for lp in self.loops:
            if lp.run_if_due(now):
                now = time.monotonic()
            d = lp.next_deadline  # changes only when lp runs
            if d < nxt:
                nxt = d
        self.executor.spin_once(timeout_sec=max(0.0, nxt - time.monotonic()))

    def close(self) -> None:
        for lp in self.loops:
            lp.detach()


def configure_realtime(node: Node, priority: int, cpu_dma_latency_us: int = -1) -> tuple[str, CpuLatencyRequest | None]:
    """Parameters ``realtime_priority`` and ``cpu_dma_latency_us`` of a loop node
    (:mod:`shoulder_ros.nodes.realtime`). Priority 0 leaves the scheduling alone, 1-99 puts every
    thread of the process under SCHED_FIFO at that priority; latency -1 leaves the CPU idle states
    alone, >= 0 holds a PM QoS request (release it in ``destroy_node``). A refusal by the system is
    logged as a warning and the node runs on without it (as ros2_control's controller manager does);
    values out of range raise ValueError. Returns (summary for diagnostics, the request or None)."""
    if priority == 0:
        summary = scheduling_summary()
    else:
        try:
            summary = set_process_fifo_priority(priority)
        except PermissionError as exc:
            node.get_logger().warning(f"{exc}; running without real-time priority")
            summary = f"{scheduling_summary()} (SCHED_FIFO {priority} refused)"
    request = None
    if cpu_dma_latency_us != -1:
        try:
            request = CpuLatencyRequest(cpu_dma_latency_us)
            summary += f"; cpu_dma_latency {cpu_dma_latency_us} us"
        except (PermissionError, FileNotFoundError) as exc:
            node.get_logger().warning(f"{exc}; CPU idle states left alone")
            summary += f"; cpu_dma_latency {cpu_dma_latency_us} us refused"
    return summary, request


def realtime_values(realtime_setup: str, callback_cpu: CallbackCpu) -> dict[str, Any]:
    """Diagnostics values of a loop node's real-time settings and own CPU: ``scheduling`` (the
    calling thread's policy now), ``realtime_setup`` (what :func:`configure_realtime` asked and
    got) and ``callback_cpu_s`` (:class:`CallbackCpu`)."""
    return {"scheduling": scheduling_summary(), "realtime_setup": realtime_setup, "callback_cpu_s": callback_cpu.seconds}


def release_realtime(request: CpuLatencyRequest | None) -> None:
    """Drop the PM QoS request :func:`configure_realtime` returned (None: nothing to do)."""
    if request is not None:
        request.release()


def make_timing_trace(node: Node, path: str, channels: Mapping[str, Sequence[str]]) -> TimingTrace | None:
    """Parameter ``timing_trace_file`` of a loop node: "" = no trace, else a
    :class:`~shoulder_ros.nodes.timing_trace.TimingTrace` written to that path when the node is
    destroyed (``~`` and environment variables expanded)."""
    if not path:
        return None
    trace = TimingTrace(os.path.expandvars(os.path.expanduser(path)), channels)
    node.get_logger().info(f"timing trace of {sorted(channels)} -> {trace.path} (written at shutdown)")
    return trace


def save_timing_trace(node: Node, trace: TimingTrace | None) -> None:
    """Write ``trace`` (if any) at node shutdown; a failure is logged, never raised from destroy_node."""
    if trace is None:
        return
    try:
        trace.save()
    except OSError as exc:
        node.get_logger().error(f"timing trace not written to {trace.path}: {exc}")


def named(msg, field: str, names: Sequence[str]) -> np.ndarray:
    """Values of the JointState array ``field`` for ``names`` in that order (the message's own order
    is free); raises KeyError for a missing name, IndexError for a short array."""
    idx = {n: i for i, n in enumerate(msg.name)}
    values = getattr(msg, field)
    return np.array([values[idx[n]] for n in names], dtype=float)


class NameIndex:
    """:func:`named` for a stream of JointStates: the name -> index lookup is rebuilt only when the
    message's name list changes (at 1 kHz the names are the same every time)."""

    def __init__(self, names: Sequence[str]) -> None:
        self.names = tuple(names)
        self._key: list[str] | None = None
        self._idx: list[int] = []

    def __call__(self, msg, field: str) -> np.ndarray:
        """Like ``named(msg, field, self.names)``; same errors."""
        if msg.name != self._key:
            where = {n: i for i, n in enumerate(msg.name)}
            self._idx = [where[n] for n in self.names]  # KeyError for a missing name
            self._key = list(msg.name)
        values = getattr(msg, field)
        return np.array([values[i] for i in self._idx], dtype=float)


def now_ns(node: Node) -> int:
    """The node clock in ns: ``time.time_ns()`` (the same system clock rcl reads, at a fraction of
    the cost of ``Clock.now()``) unless the node follows ``/clock`` (``use_sim_time``)."""
    clock = node.get_clock()
    if getattr(clock, "ros_time_is_active", True) or clock.clock_type != ClockType.ROS_TIME:
        return clock.now().nanoseconds
    return time.time_ns()


def now_s(node: Node) -> float:
    """The node clock in seconds (see :func:`now_ns`)."""
    return now_ns(node) * 1e-9


clock_s = now_s


def set_stamp_ns(stamp, t_ns: int) -> None:
    """Write ``t_ns`` (ns) into an existing builtin_interfaces/Time in place."""
    stamp.sec, stamp.nanosec = divmod(int(t_ns), 1_000_000_000)


def stamp_to_s(stamp) -> float:
    """builtin_interfaces/Time -> seconds."""
    return stamp.sec + 1e-9 * stamp.nanosec


def s_to_stamp(t_s: float):
    """Seconds -> builtin_interfaces/Time."""
    from builtin_interfaces.msg import Time

    sec = math.floor(t_s)
    return Time(sec=int(sec), nanosec=int(round((t_s - sec) * 1e9)) % 1_000_000_000)


def make_executor(nodes: Sequence[Node], context=None):
    """The executor a node process uses: rclpy's C++ ``EventsExecutor`` (1 kHz timers at a fraction
    of the CPU of ``SingleThreadedExecutor`` on this VM), or ``SingleThreadedExecutor`` when
    ``SHOULDER_ROS_EXECUTOR=single`` is set (comparison / diagnosis)."""
    from rclpy.executors import SingleThreadedExecutor

    needs_guards = os.environ.get("SHOULDER_ROS_EXECUTOR", "events") == "single"
    try:
        from rclpy.experimental import EventsExecutor
    except ImportError:  # pragma: no cover - older rclpy
        EventsExecutor = None
    cls = SingleThreadedExecutor if needs_guards or EventsExecutor is None else EventsExecutor
    ex = cls(context=context)
    for n in nodes:
        ex.add_node(n)
    return ex


def context_outlives(ctx, wait_s: float = 1.0) -> bool:
    """True if ``ctx`` is still ok ``wait_s`` seconds from now (polled; False once it shuts down).
    An exception the context does not outlive is taken as part of the shutdown (SIGINT), not an
    error (:func:`spin_executor`, the shoulder-stack CLI)."""
    end = time.monotonic() + wait_s
    while ctx.ok():
        if time.monotonic() >= end:
            return True
        time.sleep(0.01)
    return False


def spin_executor(executor, context=None, nodes: Sequence[Node] = ()) -> None:
    """Spin until shutdown with a ``spin_once`` loop (``EventsExecutor.spin()`` ignores signals here).
    The deadline-mode :class:`RateLoop` s of ``nodes`` are driven by a :class:`LoopDriver`."""
    import rclpy

    ctx = context if context is not None else rclpy.get_default_context()
    driver = LoopDriver(executor, rate_loops(nodes))
    try:
        while ctx.ok():
            try:
                driver.spin_once(timeout_sec=0.1)
            except Exception:
                # SIGINT shuts the context down; a callback already dispatched by the EventsExecutor
                # then fails to publish, or its message fails to convert ("Unable to convert call
                # argument '0'"), sometimes just before ctx.ok() turns false. That is the shutdown,
                # not an error: an error is one the context outlives.
                if context_outlives(ctx):
                    raise
                break
    finally:
        driver.close()


def run_node(factory: Callable[[], Node], args: Sequence[str] | None = None) -> None:
    """Standard ``main``: init with args (so --ros-args -p / --params-file work), spin (driving the
    node's deadline loops), clean shutdown."""
    import rclpy
    from rclpy.executors import ExternalShutdownException

    rclpy.init(args=args)
    node = None
    executor = None
    try:
        node = factory()
        executor = make_executor([node])
        spin_executor(executor, nodes=[node])
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        try:
            if executor is not None:
                executor.shutdown()
        finally:  # the node's own cleanup (a bag closed, PM QoS released) runs whatever the executor did
            try:
                if node is not None:
                    node.destroy_node()
            finally:
                rclpy.try_shutdown()
