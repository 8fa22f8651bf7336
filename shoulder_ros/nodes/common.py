"""Shared plumbing of the shoulder_ros nodes: contract topic names, QoS, parameters, diagnostics,
the fixed-rate loop and the ``main`` wrapper. No physics here.

QoS: every publisher is RELIABLE, KEEP_LAST (depth 10), so reliable subscribers (the recorder) and
best-effort ones both match. Control-loop subscribers of measurements use BEST_EFFORT KEEP_LAST 1:
at 1 kHz only the newest sample matters and a retransmission would only add latency; streamed
torque commands use RELIABLE KEEP_LAST 1 (newest only, not lost); sporadic commands (targets,
enable) RELIABLE KEEP_LAST 10.

Loop (:class:`RateLoop`), parameter ``loop_mode``:

- ``timer`` (default): ``create_timer`` on the node's clock (ROS time, so it follows ``/clock`` under
  ``use_sim_time``). rcl skips a period when a callback is late. Measured with plant_sim +
  motor_driver + joint_controller in one process on a quiet machine: about 995 ticks/s each at
  80 % of a core under rclpy's ``EventsExecutor`` (what node processes use, :func:`make_executor`),
  970-990 ticks/s at a full core under ``SingleThreadedExecutor``; with a probe process and other
  work on the two cores, 850-940 ticks/s (``benchmarks/results/ros_loop.json``).
- ``deadline``: a timer polls at 4x the rate and the tick runs at the first poll after each absolute
  deadline t0 + k T, told how many deadlines passed (overruns counted, never hidden). Measured in
  the same setting it was not better (about 870 ticks/s, period p50 1.12 ms from the poll
  quantisation) because the limit is the executor's throughput, so ``timer`` is the default.
"""
from __future__ import annotations

import math
import os
import time
from typing import Any, Callable, Iterable, Mapping, Sequence

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from rcl_interfaces.msg import ParameterDescriptor

from shoulder_ros.model.parameters import config_dir
from shoulder_ros.model.yamlio import safe_load_file

__all__ = [
    "PUB_QOS", "LOOP_SUB_QOS", "CMD_SUB_QOS", "LATEST_SUB_QOS", "contract", "topic", "hw_topic", "JOINT_STATE_NAMES",
    "LINK_JOINTS", "MOTOR_JOINTS", "normalize_overrides", "declare_parameters", "params_file",
    "make_status", "DiagnosticsPublisher", "RateLoop", "ThrottledLog", "stamp_to_s", "s_to_stamp", "run_node",
    "make_executor", "spin_executor", "named", "clock_s",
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
    """Fixed-rate loop calling ``tick(now_s, deadlines_passed)`` in the executor thread.

    ``now_s`` is the node clock (s). ``deadlines_passed`` > 1 means the executor was late (the extra
    periods are counted in ``missed``, never hidden). Modes:

    - ``timer``: one rcl timer at the rate; rcl skips periods when a callback is late.
    - ``deadline``: a timer polls at ``POLL_FACTOR`` times the rate and the tick runs at the first poll
      after each absolute wall-clock deadline t0 + k T (monotonic clock), so lateness does not
      accumulate into a lower rate; costs more executor wake-ups.

    The last :attr:`RING` tick times and tick CPU times are kept for :meth:`window_stats`.
    """

    RING = 1 << 17  # 131 s of history at 1 kHz
    POLL_FACTOR = 4

    def __init__(self, node: Node, rate_hz: float, tick: Callable[[float, int], None], mode: str = "deadline") -> None:
        if not rate_hz > 0:
            raise ValueError("rate_hz must be positive")
        if mode not in ("deadline", "timer"):
            raise ValueError(f"loop_mode must be 'deadline' or 'timer', got {mode!r}")
        self.node = node
        self.period_s = 1.0 / rate_hz
        self.mode = mode
        self._tick = tick
        self.ticks = 0
        self.missed = 0
        self.max_period_s = 0.0
        self._last_tick: float | None = None
        self._ring_t = np.zeros(self.RING)  # monotonic tick times (s)
        self._ring_cpu = np.zeros(self.RING)  # thread CPU time spent in each tick (s)
        self._n = 0
        self._next: float | None = None  # next absolute deadline (deadline mode, monotonic s)
        if mode == "timer":
            self._timer = node.create_timer(self.period_s, self._on_timer)
        else:  # poll at POLL_FACTOR x the rate; tick at absolute deadlines t0 + k T
            self._timer = node.create_timer(self.period_s / self.POLL_FACTOR, self._on_poll)

    def _record(self, now: float) -> None:
        if self._last_tick is not None:
            self.max_period_s = max(self.max_period_s, now - self._last_tick)
        self._last_tick = now
        self.ticks += 1

    def _run_tick(self, now: float, n: int) -> None:
        if not self.node.context.ok():  # shutting down (SIGINT/SIGTERM): publishing would fail
            return
        i = self._n % self.RING
        self._ring_t[i] = time.monotonic()
        c0 = time.thread_time()
        try:
            self._tick(now, n)
        finally:
            self._ring_cpu[i] = time.thread_time() - c0
            self._n += 1

    def window_stats(self, window_s: float, stall_s: float = 0.010) -> dict[str, float]:
        """Achieved rate, period p50/p99/max (ms), stalls (periods > stall_s) and tick CPU % over
        the last ``window_s`` seconds of wall time."""
        n = min(self._n, self.RING, int(1.5 * window_s / self.period_s) + 10)
        if n < 3:
            return {"window_ticks": n}
        order = np.arange(self._n - n, self._n) % self.RING
        t = self._ring_t[order]
        cpu = self._ring_cpu[order]
        keep = t >= time.monotonic() - window_s
        t, cpu = t[keep], cpu[keep]
        if t.size < 3:
            return {"window_ticks": int(t.size)}
        per = np.diff(t)
        span = float(t[-1] - t[0])
        return {"window_s": span, "window_ticks": int(t.size), "rate_hz": (t.size - 1) / span,
                "period_p50_ms": 1e3 * float(np.percentile(per, 50)), "period_p99_ms": 1e3 * float(np.percentile(per, 99)),
                "period_max_ms": 1e3 * float(per.max()), "stalls_over_10ms": int(np.sum(per > stall_s)),
                "tick_cpu_percent": 100.0 * float(cpu.sum()) / span}

    def _on_poll(self) -> None:
        now = time.monotonic()
        if self._next is None:
            self._next = now
        if now < self._next:
            return
        n = 1 + int((now - self._next) / self.period_s)  # deadlines passed since the last tick
        self._next += n * self.period_s
        if n > 50:  # a long stall: resynchronise rather than keep a backlog of deadlines
            self._next = now + self.period_s
        self.missed += n - 1
        self._record(now)
        self._run_tick(self.node.get_clock().now().nanoseconds * 1e-9, n)

    def _on_timer(self) -> None:
        now = self.node.get_clock().now().nanoseconds * 1e-9
        n = 1
        if self._last_tick is not None:
            n = max(1, int(round((now - self._last_tick) / self.period_s)))
            self.missed += n - 1
        self._record(now)
        self._run_tick(now, n)

    def stats(self) -> dict[str, Any]:
        return {"loop_mode": self.mode, "loop_ticks": self.ticks, "loop_missed_deadlines": self.missed,
                "loop_max_period_ms": 1e3 * self.max_period_s}

    def stop(self) -> None:
        """Stop ticking (idempotent)."""
        if self._timer is not None:
            self._timer.cancel()

def named(msg, field: str, names: Sequence[str]) -> np.ndarray:
    """Values of the JointState array ``field`` for ``names`` in that order (the message's own order
    is free); raises KeyError for a missing name, IndexError for a short array."""
    idx = {n: i for i, n in enumerate(msg.name)}
    values = getattr(msg, field)
    return np.array([values[idx[n]] for n in names], dtype=float)


def clock_s(node: Node) -> float:
    """The node clock in seconds."""
    return node.get_clock().now().nanoseconds * 1e-9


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


def spin_executor(executor, context=None) -> None:
    """Spin until shutdown with a ``spin_once`` loop (``EventsExecutor.spin()`` ignores signals here)."""
    import rclpy

    ctx = context if context is not None else rclpy.get_default_context()
    while ctx.ok():
        try:
            executor.spin_once(timeout_sec=0.1)
        except Exception:
            # SIGINT shuts the context down first; a callback already dispatched by the
            # EventsExecutor then fails to publish. That is the shutdown, not an error.
            if ctx.ok():
                raise
            break


def run_node(factory: Callable[[], Node], args: Sequence[str] | None = None) -> None:
    """Standard ``main``: init with args (so --ros-args -p / --params-file work), spin, clean shutdown."""
    import rclpy
    from rclpy.executors import ExternalShutdownException

    rclpy.init(args=args)
    node = None
    executor = None
    try:
        node = factory()
        executor = make_executor([node])
        spin_executor(executor)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if executor is not None:
            executor.shutdown()
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
