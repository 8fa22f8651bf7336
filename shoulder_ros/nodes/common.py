"""Shared plumbing of the shoulder_ros nodes: contract topic names, QoS, parameters, diagnostics,
the fixed-rate loop and the ``main`` wrapper. No physics here.

QoS: every publisher is RELIABLE, KEEP_LAST (depth 10), so reliable subscribers (the recorder) and
best-effort ones both match. Control-loop subscribers of measurements use BEST_EFFORT KEEP_LAST 1:
at 1 kHz only the newest sample matters and a retransmission would only add latency; streamed
torque commands use RELIABLE KEEP_LAST 1 (newest only, not lost); sporadic commands (targets,
enable) RELIABLE KEEP_LAST 10.

Loop (:class:`RateLoop`), parameter ``loop_mode``:

- ``timer`` (default): ``create_timer`` on the node's clock (ROS time, so it follows ``/clock`` under
  ``use_sim_time``). Measured here with plant_sim + motor_driver + joint_controller in one process:
  about 995 ticks/s each at 80 % of a core under rclpy's ``EventsExecutor`` (what the node
  processes use, :func:`make_executor`), about 970-990 ticks/s at a full core under
  ``SingleThreadedExecutor``.
- ``deadline``: one small thread per (context, rate) sleeps to absolute wall-clock deadlines
  t0 + k T and triggers a guard condition per loop, so the tick runs in the executor thread (no
  locks) and is told how many deadlines passed (overruns are counted, never hidden). Lighter for a
  single node, but guard conditions are not supported by ``EventsExecutor`` and an rclpy wait-set
  rebuild per wake-up made it slower (about 630-780 ticks/s) with three nodes in one executor.
"""
from __future__ import annotations

import math
import os
import threading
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
    "make_executor", "spin_executor",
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


class _Ticker:
    """One wall-clock deadline thread per (context, period), shared by the RateLoops of that context.

    Triggering every loop's guard condition at the same instant lets one executor wait serve all of
    them (an rclpy wait rebuilds its wait set, costing hundreds of microseconds with a few nodes, so
    unsynchronised 1 kHz loops in one executor would saturate it).
    """

    def __init__(self, period_s: float) -> None:
        self.period_s = period_s
        self.loops: list["RateLoop"] = []
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self.thread = threading.Thread(target=self._run, name=f"rate_loop_{1.0 / period_s:.0f}hz", daemon=True)
        self.thread.start()

    def add(self, loop: "RateLoop") -> None:
        with self._lock:
            self.loops.append(loop)

    def remove(self, loop: "RateLoop") -> bool:
        """Remove a loop; True when none is left (the thread then stops)."""
        with self._lock:
            if loop in self.loops:
                self.loops.remove(loop)
            empty = not self.loops
        if empty:
            self._stop.set()
            if threading.current_thread() is not self.thread:
                self.thread.join(timeout=1.0)
        return empty

    def _run(self) -> None:
        t0 = time.monotonic()
        k = 0
        while not self._stop.is_set():
            k += 1
            delay = t0 + k * self.period_s - time.monotonic()
            n = 1
            if delay > 0:
                time.sleep(delay)
            elif delay < -50 * self.period_s:  # a long stall: resynchronise rather than burst
                skip = int(-delay / self.period_s)
                k += skip
                n += skip
            with self._lock:
                loops = list(self.loops)
            for loop in loops:
                loop._deadline_count += n
                try:
                    loop._guard.trigger()
                except Exception:  # guard destroyed during shutdown
                    pass


_TICKERS: dict[tuple[int, float], _Ticker] = {}
_TICKERS_LOCK = threading.Lock()


class RateLoop:
    """Fixed-rate loop calling ``tick(now_s, deadlines_passed)`` in the executor thread.

    ``now_s`` is the wall-clock (monotonic) time of the tick for ``deadline`` mode, the node clock for
    ``timer`` mode. ``deadlines_passed`` > 1 means the executor was late (the extra deadlines are
    counted in ``missed``, never hidden). Loops of the same rate in the same context share one
    deadline thread (:class:`_Ticker`), so they tick together. The last :attr:`RING` tick times and
    tick CPU times are kept for :meth:`window_stats`.
    """

    RING = 1 << 17  # 131 s of history at 1 kHz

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
        self._deadline_count = 0
        self._served_count = 0
        self._ticker: _Ticker | None = None
        self._key = (id(node.context), round(self.period_s, 12))
        self._ring_t = np.zeros(self.RING)  # monotonic tick times (s)
        self._ring_cpu = np.zeros(self.RING)  # thread CPU time spent in each tick (s)
        self._n = 0
        if mode == "timer":
            self._timer = node.create_timer(self.period_s, self._on_timer)
        else:
            self._guard = node.create_guard_condition(self._on_guard)
            with _TICKERS_LOCK:
                ticker = _TICKERS.get(self._key)
                if ticker is None or ticker._stop.is_set():
                    ticker = _TICKERS[self._key] = _Ticker(self.period_s)
                ticker.add(self)
            self._ticker = ticker

    def _record(self, now: float) -> None:
        if self._last_tick is not None:
            self.max_period_s = max(self.max_period_s, now - self._last_tick)
        self._last_tick = now
        self.ticks += 1

    def _run_tick(self, now: float, n: int) -> None:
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

    def _on_guard(self) -> None:
        pending = self._deadline_count - self._served_count
        if pending <= 0:
            return
        self._served_count += pending
        self.missed += pending - 1
        now = time.monotonic()
        self._record(now)
        self._run_tick(now, pending)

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
        """Detach from the deadline thread (stopping it when this was its last loop)."""
        if self._ticker is not None:
            with _TICKERS_LOCK:
                if self._ticker.remove(self) and _TICKERS.get(self._key) is self._ticker:
                    del _TICKERS[self._key]
            self._ticker = None


def stamp_to_s(stamp) -> float:
    """builtin_interfaces/Time -> seconds."""
    return stamp.sec + 1e-9 * stamp.nanosec


def s_to_stamp(t_s: float):
    """Seconds -> builtin_interfaces/Time."""
    from builtin_interfaces.msg import Time

    sec = math.floor(t_s)
    return Time(sec=int(sec), nanosec=int(round((t_s - sec) * 1e9)) % 1_000_000_000)


def make_executor(nodes: Sequence[Node], context=None):
    """The executor a node process uses: rclpy's C++ ``EventsExecutor`` (about 1 kHz timers at a
    fraction of the CPU of ``SingleThreadedExecutor`` on this VM) unless a node needs guard conditions
    (``loop_mode: deadline``), which it does not support, or ``SHOULDER_ROS_EXECUTOR=single`` is set;
    then ``SingleThreadedExecutor``."""
    from rclpy.executors import SingleThreadedExecutor

    needs_guards = any(getattr(getattr(n, "loop", None), "mode", "timer") == "deadline" for n in nodes)
    if os.environ.get("SHOULDER_ROS_EXECUTOR", "events") == "single":  # diagnosis / comparison switch
        needs_guards = True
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
        executor.spin_once(timeout_sec=0.1)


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
