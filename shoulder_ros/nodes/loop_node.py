"""The base of the three loop nodes (plant_sim, motor_driver, joint_controller): their common
parameters, the fixed-rate loop, diagnostics, real-time settings, timing trace and teardown, once.

A subclass sets :attr:`LoopNode.NODE_DEFAULTS` (its own parameters; :data:`LOOP_DEFAULTS` are
added) and :attr:`LoopNode.TRACE_CHANNELS`, calls ``super().__init__(name, ...)``, builds its
publishers and subscriptions (wrapping hot callbacks with :meth:`LoopNode.guarded`), then calls
:meth:`LoopNode.start_loop` with its tick; it implements :meth:`LoopNode.status` (level, message,
values) for its diagnostics and may override :meth:`LoopNode.teardown`.

Locking: the node's tick and its guarded callbacks hold :attr:`LoopNode.lock` (re-entrant), so a
loop ticked from the one-process stack's loop thread (:class:`~shoulder_ros.nodes.loop.LoopDriver`
``threaded``) never interleaves with the node's callbacks; in a single-threaded process the lock
is never contended.
"""
from __future__ import annotations

import threading
from typing import Any, Callable, ClassVar, Mapping, Sequence

from diagnostic_msgs.msg import DiagnosticStatus
from rclpy.node import Node

from .diagnostics import DiagnosticsPublisher, make_status
from .local_delivery import LocalDelivery
from .loop import CallbackCpu, RateLoop
from .parameters import declare_parameters, normalize_overrides
from .realtime import configure_realtime, realtime_values, release_realtime
from .timing_trace import make_timing_trace, save_timing_trace

__all__ = ["LOOP_DEFAULTS", "LoopNode"]

LOOP_DEFAULTS: dict[str, Any] = {
    "rate_hz": 1000.0,
    "loop_mode": "deadline",  # deadline (absolute monotonic deadlines) | timer (rcl timer, follows /clock) | stepped (lockstep stack), see nodes/loop.py
    "loop_max_catch_up": 5,  # deadline mode: a backlog of up to this many periods runs late, back to back; older ones are skipped
    "diagnostics_period_s": 1.0,
    "loop_stats_window_s": 10.0,  # loop rate/period/CPU statistics in diagnostics over this window
    "realtime_priority": 0,  # 1-99: SCHED_FIFO for every thread of the process (nodes/realtime.py); 0 = off
    "cpu_dma_latency_us": -1,  # >= 0: PM QoS CPU wake-up latency request (0 = idle CPUs poll; nodes/realtime.py); -1 = off
    "timing_trace_file": "",  # "" = off; else the loop's event times to this .npz at shutdown (nodes/timing_trace.py)
}


class LoopNode(Node):
    """See the module docstring."""

    #: the node's own parameters (name -> default); :data:`LOOP_DEFAULTS` are added after them
    NODE_DEFAULTS: ClassVar[Mapping[str, Any]] = {}
    #: timing-trace channels (name -> field names), written when ``timing_trace_file`` is set
    TRACE_CHANNELS: ClassVar[Mapping[str, Sequence[str]]] = {}
    #: the DiagnosticStatus name suffix (``<node>: <kind>``)
    DIAGNOSTICS_KIND: ClassVar[str] = "loop"
    #: share of the ticks and hot callbacks whose thread CPU is timed (the rest estimated from them;
    #: :class:`~shoulder_ros.nodes.loop.CallbackCpu`): a timing costs two 3 us system calls here
    CPU_SAMPLE_FRACTION: ClassVar[float] = 0.25

    @classmethod
    def defaults(cls) -> dict[str, Any]:
        """Every parameter of the node with its default."""
        return {**cls.NODE_DEFAULTS, **LOOP_DEFAULTS}

    def __init__(self, node_name: str, *, context=None, parameter_overrides=None, **kwargs) -> None:
        super().__init__(node_name, context=context, parameter_overrides=normalize_overrides(parameter_overrides),
                         **kwargs)
        self.params = declare_parameters(self, self.defaults())
        self.lock = threading.RLock()
        self.callback_cpu = CallbackCpu(self.CPU_SAMPLE_FRACTION)
        self.trace = make_timing_trace(self, self.params["timing_trace_file"], self.TRACE_CHANNELS)
        self.loop: RateLoop | None = None
        self.diagnostics: DiagnosticsPublisher | None = None
        self.realtime_setup = ""
        self._realtime = None
        self._final_diagnostics = False

    def guarded(self, callback: Callable[..., Any]) -> Callable[..., Any]:
        """``callback`` holding the node's lock, its thread CPU counted in ``callback_cpu_s``; with
        local delivery (:mod:`~shoulder_ros.nodes.local_delivery`) a callback boundary, so what it
        publishes locally runs after it returns."""
        charged = self.callback_cpu.wrap(callback, self.lock)
        delivery = LocalDelivery.of(self.context)
        return delivery.scoped(charged) if delivery is not None else charged

    def as_callback(self, fn: Callable[[], Any]) -> Any:
        """Run ``fn`` (called from outside any callback, e.g. by the lockstep stack) as a callback
        boundary: what it publishes locally is delivered after it returns, not inside it."""
        delivery = LocalDelivery.of(self.context)
        return delivery.scoped(fn)() if delivery is not None else fn()

    def start_loop(self, tick: Callable[[float, int], None], rate_hz: float | None = None) -> None:
        """Create the loop (``rate_hz``, default the parameter), the diagnostics publisher and,
        last, the real-time settings (so a constructor that fails leaves the process's scheduling
        alone; threads started later inherit SCHED_FIFO, in one process for every node in it)."""
        p = self.params
        self.loop = RateLoop(self, p["rate_hz"] if rate_hz is None else rate_hz, tick, p["loop_mode"],
                             p["loop_max_catch_up"], lock=self.lock, cpu_sample_fraction=self.CPU_SAMPLE_FRACTION)
        self.diagnostics = DiagnosticsPublisher(self, self._diagnostics, p["diagnostics_period_s"])
        self.realtime_setup, self._realtime = configure_realtime(self, p["realtime_priority"], p["cpu_dma_latency_us"])

    def clock_s(self) -> float:
        """The loop's time (s): the node clock, or the lockstep time in ``stepped`` mode."""
        return self.loop.clock_s()

    def status(self) -> tuple[int, str, dict[str, Any]]:
        """(level, message, values) of the node's diagnostics, without the loop's own values."""
        return DiagnosticStatus.OK, "ok", {}

    def loop_values(self) -> dict[str, Any]:
        """The loop's counters, window statistics and real-time settings (every loop node reports them)."""
        values = dict(self.loop.stats())
        values.update(realtime_values(self.realtime_setup, self.callback_cpu))
        values.update({f"window_{k}": v for k, v in self.loop.window_stats(self.params["loop_stats_window_s"]).items()})
        delivery = LocalDelivery.of(self.context)  # the process's, counted over every loop topic
        values["local_delivery"] = "off" if delivery is None else \
            "on: {local_messages} local, {dds_messages} to DDS, {unsubscribed_messages} unsubscribed".format(**delivery.stats())
        return values

    def _diagnostics(self) -> list[DiagnosticStatus]:
        with self.lock:
            level, msg, values = self.status()
            values = {**values, **self.loop_values()}
        return [make_status(f"{self.get_name()}: {self.DIAGNOSTICS_KIND}", level, msg, values)]

    def publish_final_diagnostics(self) -> bool:
        """Publish the diagnostics once more, now (once; True if published): what the node logged
        since the last period (plant_sim's device gaps) is not lost with the node. A busy executor
        runs the periodic timer late (seconds in a loaded one-process stack), so without this a
        recording lacked the last drops and its device clock lagged by more than its spans named.
        Needs the context still up (the one-process stack's teardown, before the recorder closes;
        not after SIGINT, where the context is gone)."""
        if self._final_diagnostics or self.diagnostics is None or not self.context.ok():
            return False
        self._final_diagnostics = True
        try:
            self.diagnostics.publish()
        except Exception:  # noqa: BLE001 - context shut down meanwhile: nothing to publish on
            return False
        return True

    def teardown(self) -> None:
        """The node's own cleanup at destruction (after the loop stopped); default nothing."""

    def destroy_node(self) -> None:
        if self.loop is not None:
            self.loop.stop()
        delivery = LocalDelivery.of(self.context)
        if delivery is not None:
            delivery.forget(self)
        self.publish_final_diagnostics()
        try:
            try:
                save_timing_trace(self, self.trace)
            finally:
                self.teardown()
        finally:
            release_realtime(self._realtime)
            super().destroy_node()
