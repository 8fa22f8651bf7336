"""Loop timing of the nodes: the fixed-rate loop (:class:`RateLoop`), the driver that ticks the
loops of a process (:class:`LoopDriver`), per-callback CPU accounting and the node clock in ns.

Loop (:class:`RateLoop`), parameter ``loop_mode``:

- ``deadline`` (default): absolute deadlines t0 + k T on the monotonic clock, run by a
  :class:`LoopDriver` (what :func:`~shoulder_ros.nodes.shutdown.run_node` and
  :func:`~shoulder_ros.nodes.shutdown.spin_executor` with ``nodes`` do, and the one-process stack
  in a loop thread): a late tick runs at once and keeps the grid, a backlog of up to
  ``loop_max_catch_up`` periods (default 5) is run back to back, an older backlog is skipped and
  counted as missed deadlines. The loops of one process share one deadline grid (``stagger``:
  spread over the period; :class:`LoopDriver` has the measurements). Under any
  other spinning (a test's own ``spin_once`` loop) a fallback rcl timer ticks the loop as in
  ``timer`` mode.
- ``timer``: ``create_timer`` on the node's clock (ROS time, so it follows ``/clock`` under
  ``use_sim_time``). rcl skips a period when a callback is late.
- ``stepped``: no timer and no driver; the owner calls :meth:`RateLoop.step` with the loop time
  (the lockstep stack of :mod:`shoulder_ros.nodes.lockstep`: deterministic, one tick per device
  step).

Measured with plant_sim + motor_driver + joint_controller in one process (EventsExecutor) while
two CPU-bound processes of other work shared the two cores, 8 s runs: ``timer`` 750-980 ticks/s,
period p99 1.4-6 ms; ``deadline`` (driven, staggered, the driver of that time) 994-996 ticks/s, period p99 1.1-1.2 ms, tick
lateness p99 0.2-0.3 ms in most runs (``benchmarks/ros_loop.py`` has the full numbers).

Per-message costs measured on this VM (CPU time): ``Clock.now().to_msg()`` 7 us (so stamps use
:func:`now_ns`, ``time.time_ns()`` when the node does not follow ``/clock``, 0.1 us), publish of a
4-joint JointState 7-9 us, take + dispatch of one subscription in EventsExecutor about 17 us.
"""
from __future__ import annotations

import contextlib
import math
import random
import sys
import threading
import time
from typing import Any, Callable, ContextManager, Iterable

import numpy as np
from rclpy.clock import ClockType
from rclpy.node import Node

from .gc_pauses import GcPauses, freeze_startup_heap, thaw_startup_heap
from .local_delivery import LocalDelivery

__all__ = ["LOOP_MODES", "RateLoop", "CallbackCpu", "rate_loops", "event_runner", "LoopDriver", "follows_ros_time",
           "now_ns", "now_s", "clock_s"]

LOOP_MODES = ("deadline", "timer", "stepped")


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
                 max_catch_up: int = MAX_CATCH_UP, lock: ContextManager[Any] | None = None,
                 cpu_sample_fraction: float = 1.0) -> None:
        if not rate_hz > 0:
            raise ValueError("rate_hz must be positive")
        if mode not in LOOP_MODES:
            raise ValueError(f"loop_mode must be one of {LOOP_MODES}, got {mode!r}")
        if not 0 <= max_catch_up <= self.RESYNC_PERIODS:
            raise ValueError(f"loop_max_catch_up must be in [0, {self.RESYNC_PERIODS}], got {max_catch_up!r}")
        if not 0.0 < cpu_sample_fraction <= 1.0:
            raise ValueError(f"cpu_sample_fraction must be in (0, 1], got {cpu_sample_fraction!r}")
        # the share of ticks whose thread CPU is timed (random; the others NaN in the ring, the
        # window's tick CPU is the timed ticks' mean times all ticks): thread_time() costs 3 us
        self.cpu_sample_fraction = float(cpu_sample_fraction)
        self._random = random.Random(0x71C).random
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
        self.lock: ContextManager[Any] = lock if lock is not None else contextlib.nullcontext()
        self._step_time_ns: int | None = None  # stepped mode: the lockstep clock (ns)
        self.gc_pauses: GcPauses | None = None  # the driver's collector monitor while driven
        # the context's shutdown as a flag (rclpy calls this right after shutting it down):
        # Context.ok() costs 5 us per call on this VM, once per tick
        self._context_down = False
        node.context.on_shutdown(self._on_context_shutdown)
        self._timer = None if mode == "stepped" else node.create_timer(self.period_s, self._on_timer)
        delivery = LocalDelivery.of(node.context)
        if delivery is not None:  # a tick is a callback boundary: what it publishes locally runs after it
            self._run_tick = delivery.scoped(self._run_tick)

    def _on_context_shutdown(self) -> None:
        self._context_down = True

    # --- time -------------------------------------------------------------------------------------
    def clock_s(self) -> float:
        """The loop's time (s): the node clock, or in ``stepped`` mode the lockstep clock
        (:meth:`set_clock_ns`; NaN before it is set)."""
        if self.mode == "stepped":
            return math.nan if self._step_time_ns is None else self._step_time_ns * 1e-9
        return now_s(self.node)

    def clock_ns(self) -> int:
        """:meth:`clock_s` in integer ns (exact in ``stepped`` mode; 0 there before it is set)."""
        if self.mode == "stepped":
            return 0 if self._step_time_ns is None else self._step_time_ns
        return now_ns(self.node)

    # --- stepped mode -----------------------------------------------------------------------------
    def set_clock_ns(self, t_ns: int) -> None:
        """``stepped`` mode: the loop's clock reads ``t_ns`` (ns) from now on (callbacks see it too)."""
        if self.mode != "stepped":
            raise ValueError("only a stepped RateLoop is stepped by hand")
        self._step_time_ns = int(t_ns)

    def step(self) -> None:
        """``stepped`` mode: run one tick now at the loop's clock, serving one period."""
        if self.mode != "stepped" or self._step_time_ns is None:
            raise ValueError("a stepped RateLoop ticks after set_clock_ns")
        self.ticks += 1
        self._run_tick(self._step_time_ns * 1e-9, 1, math.nan)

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
        if self._context_down:  # shutting down (SIGINT/SIGTERM): publishing would fail
            return
        i = self._n % self.RING
        self._ring_t[i] = time.monotonic()
        self._ring_late[i] = lateness_s
        if self.cpu_sample_fraction < 1.0 and self._random() >= self.cpu_sample_fraction:
            self._ring_cpu[i] = math.nan  # not timed (see cpu_sample_fraction)
            try:
                with self.lock:
                    self._tick(now, n)
            finally:
                self._n += 1
            return
        c0 = time.thread_time()
        try:
            with self.lock:
                self._tick(now, n)
        finally:
            self._ring_cpu[i] = time.thread_time() - c0
            self._n += 1

    def window_stats(self, window_s: float, stall_s: float = 0.010) -> dict[str, float]:
        """Achieved rate, period p50/p99/max (ms), stalls (periods > stall_s), tick CPU % and (when
        driven) tick lateness p50/p99 (ms) over the last ``window_s`` seconds of wall time.

        Runs in the loop's own thread (the diagnostics timer) and so delays the next tick: the
        ring is read as slices (no gather), the window's start found by bisection (the tick times
        are in order) and each quantile pair taken in one partition (with a gather, a mask and four
        percentile calls it took 13-21 ms over 10-30 s windows on this VM, a loop stall each time)."""
        n = min(self._n, self.RING, int(1.5 * window_s / self.period_s) + 10)
        if n < 3:
            return {"window_ticks": n}
        t, cpu, late = (self._ring_slice(r, n) for r in (self._ring_t, self._ring_cpu, self._ring_late))
        i0 = int(np.searchsorted(t, time.monotonic() - window_s, side="left"))
        t, cpu, late = t[i0:], cpu[i0:], late[i0:]
        if t.size < 3:
            return {"window_ticks": int(t.size)}
        per = np.diff(t)
        span = float(t[-1] - t[0])
        p50, p99 = np.percentile(per, [50, 99])
        out = {"window_s": span, "window_ticks": int(t.size), "rate_hz": (t.size - 1) / span,
               "period_p50_ms": 1e3 * float(p50), "period_p99_ms": 1e3 * float(p99),
               "period_max_ms": 1e3 * float(per.max()), "stalls_over_10ms": int(np.count_nonzero(per > stall_s)),
               "tick_cpu_percent": 100.0 * self._cpu_total(cpu) / span}
        late = late[np.isfinite(late)]
        if late.size:
            l50, l99 = np.percentile(late, [50, 99])
            out["lateness_p50_ms"] = 1e3 * float(l50)
            out["lateness_p99_ms"] = 1e3 * float(l99)
        return out

    def _ring_slice(self, ring: np.ndarray, n: int) -> np.ndarray:
        """The last ``n`` entries of ``ring`` in order: a view, or two views joined when they wrap."""
        start = (self._n - n) % self.RING
        if start + n <= self.RING:
            return ring[start:start + n]
        return np.concatenate((ring[start:], ring[:start + n - self.RING]))

    @staticmethod
    def _cpu_total(cpu: np.ndarray) -> float:
        """Thread CPU of all the ticks of ``cpu`` (s): the timed ones' mean times their number."""
        timed = cpu[np.isfinite(cpu)]
        if timed.size == cpu.size:
            return float(cpu.sum())
        return float(timed.mean()) * cpu.size if timed.size else math.nan

    def stats(self) -> dict[str, Any]:
        out = {"loop_mode": self.mode + (" (driven)" if self.driven else ""), "loop_ticks": self.ticks,
               "loop_missed_deadlines": self.missed, "loop_caught_up_ticks": self.caught_up,
               "loop_max_catch_up": self.max_catch_up, "loop_max_period_ms": 1e3 * self.max_period_s}
        if self.gc_pauses is not None:
            out.update(self.gc_pauses.values())
        return out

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
    before a callback are not included). Nested wrapped calls count once.

    ``sample_fraction`` < 1: only a random share of the (outermost) calls is timed and
    :attr:`seconds` is their CPU scaled to every call (an unbiased estimate: which call is timed
    does not depend on the call). ``time.thread_time()`` is a system call, 3 us on this VM, twice
    per call; the loop nodes' callbacks run thousands of times a second (:class:`LoopNode
    <shoulder_ros.nodes.loop_node.LoopNode>` samples a quarter)."""

    def __init__(self, sample_fraction: float = 1.0) -> None:
        if not 0.0 < sample_fraction <= 1.0:
            raise ValueError(f"sample_fraction must be in (0, 1], got {sample_fraction!r}")
        self.sample_fraction = float(sample_fraction)
        self.calls = 0  # outermost calls
        self.timed_calls = 0
        self.timed_seconds = 0.0
        self._depth = 0
        self._random = random.Random(0x5EED).random

    @property
    def seconds(self) -> float:
        """Thread CPU of every call so far (s; estimated from the timed ones when sampling)."""
        if self.sample_fraction >= 1.0 or not self.timed_calls:
            return self.timed_seconds
        return self.timed_seconds * self.calls / self.timed_calls

    def wrap(self, callback: Callable[..., Any], lock: ContextManager[Any] | None = None) -> Callable[..., Any]:
        """``callback`` with its thread CPU time added to :attr:`seconds`, holding ``lock``
        (if given) around it: one wrapper, not two (a Python call layer costs 1 us here)."""
        lock = lock if lock is not None else contextlib.nullcontext()
        thread_time = time.thread_time
        rnd = self._random
        everything = self.sample_fraction >= 1.0
        fraction = self.sample_fraction

        def charged(*args: Any) -> Any:
            with lock:
                if self._depth:  # nested: counted by the outer call
                    return callback(*args)
                self.calls += 1
                if not everything and rnd() >= fraction:
                    self._depth = 1
                    try:
                        return callback(*args)
                    finally:
                        self._depth = 0
                self._depth = 1
                c0 = thread_time()
                try:
                    return callback(*args)
                finally:
                    self.timed_seconds += thread_time() - c0
                    self.timed_calls += 1
                    self._depth = 0
        return charged


def rate_loops(nodes: Iterable[Node]) -> list[RateLoop]:
    """The :class:`RateLoop` attributes of ``nodes`` (in node order)."""
    return [v for n in nodes for v in vars(n).values() if isinstance(v, RateLoop)]


class _NeverDone:
    """A future that never completes and keeps no done callbacks (the EventsExecutor's
    ``spin_until_future_complete`` adds one per call and, in this rclpy, never removes it)."""

    def done(self) -> bool:
        return False

    def add_done_callback(self, callback: Callable[..., Any]) -> None:
        """Never called back: nothing to keep."""

    def remove_done_callback(self, callback: Callable[..., Any]) -> bool:
        return False


def event_runner(executor) -> Callable[[float], None]:
    """``run(timeout_s)``: run the executor's events for up to ``timeout_s`` seconds (>= 0).

    rclpy's C++ ``EventsExecutor``: ``spin_until_future_complete`` with a future that never
    completes runs every ready event and every one that arrives until the timeout, in one call
    (a timeout of 0 drains what is ready); its ``spin_once`` runs exactly one event per call, and
    a call costs 17 us of CPU and, under the default 50 us timer slack, 50-150 us of wall time
    even when an event is ready (measured on this VM), so one call per event could not keep up
    with three 1 kHz loops. This rclpy adds a done callback per call and
    never removes it: the future is :class:`_NeverDone`, which keeps no callbacks (one object for
    every call; a new rclpy Future per call cost 3 us). Any other executor
    (``SingleThreadedExecutor``, a test's wrapper): one ``spin_once`` with the timeout."""
    if type(executor).__name__ == "EventsExecutor" and hasattr(executor, "spin_until_future_complete"):
        spin = executor.spin_until_future_complete
        never = _NeverDone()

        def run_events(timeout_s: float) -> None:
            spin(never, timeout_sec=max(0.0, timeout_s))
        return run_events
    spin_once = executor.spin_once
    return lambda timeout_s: spin_once(timeout_sec=max(0.0, timeout_s))


class LoopDriver:
    """Runs deadline-mode :class:`RateLoop` ticks, in the thread that spins ``executor`` (default)
    or in a loop thread of their own (``threaded``).

    Single-threaded (the default, for a node process and for the one-process stack): a fair round
    robin between the loops and the executor. Each :meth:`spin_once` runs every loop whose
    deadline has passed (one tick each, in deadline order of the stagger), then runs the executor's
    events (:func:`event_runner`): every event that is ready, and then those that arrive, until
    the next deadline. So each round serves the loops once and the executor's whole queue once
    (the messages the ticks just published among them), whatever the load: a tick never waits for
    more than one round of callbacks and no callback or timer (kinematics' 100 Hz teleop, the
    diagnostics timers, parameter services) waits for more than one round of ticks. Ticks and
    callbacks never overlap.

    Why not one event per round (``EventsExecutor.spin_once``, what this driver did before): with
    three 1 kHz loops always due on a loaded machine the executor ran one event per tick while each
    tick produced several; its queue grew without bound and kinematics' teleop timer fired seconds
    late (issue 10: 2.7 s, and under SCHED_FIFO at load 11-13 never within a burst).

    ``freeze_gc`` (default True, with loops to drive): the process's heap is frozen out of the
    garbage collector's scans while the driver runs (:func:`~shoulder_ros.nodes.gc_pauses.freeze_startup_heap`,
    returned at :meth:`close`); a full collection of it had been a 40-130 ms stall of every loop.
    The collector's pauses are counted meanwhile (:class:`~shoulder_ros.nodes.gc_pauses.GcPauses`,
    ``gc_*`` in each loop's :meth:`RateLoop.stats`).

    The spinning thread's timer slack is set to 1 ns while the driver runs (Linux
    ``PR_SET_TIMERSLACK``, :func:`~shoulder_ros.nodes.realtime.set_timer_slack_ns`; SCHED_FIFO
    threads have none anyway): with the default 50 us every wait for a deadline or an event woke
    50 us late or more.

    ``threaded`` (``None``: :meth:`auto_threaded`): the loops tick in a dedicated thread that
    sleeps until the next deadline, and the executor's own thread runs every callback and timer as
    events come (the GIL is shared; the switch interval is lowered to ``switch_interval_s`` while
    the thread runs). A loop's tick and its node's callbacks are serialised by the node's lock
    (:attr:`RateLoop.lock`, taken by :class:`~shoulder_ros.nodes.loop_node.LoopNode` around both).
    An exception in the loop thread stops it and is raised by the next :meth:`spin_once`. Measured
    worse than the round robin (``benchmarks/ros_loop.py``, one process, three loops and
    kinematics): under SCHED_FIFO the GIL hand-over between two FIFO threads convoys (757 Hz, loop
    latency 4.6 ms, teleop never answered, on a moderately loaded VM).

    Loops of nodes that follow ``/clock`` (``use_sim_time``) are left to their fallback timer, which
    runs on ROS time. By default the loops of one process share one deadline grid: at each deadline
    the due ticks run in node order (plant_sim, motor_driver, joint_controller) and one executor
    drain serves the messages they published, so the cycle costs one executor call. With
    ``stagger`` loop i of n starts i/n of its period later (the loops tick in turn, one executor
    call per loop per period). Measured with ``benchmarks/ros_loop.py --layouts one_process`` (the
    three loops, kinematics and teleop_keyboard in one process, SCHED_FIFO 50), 2026-12-17, 8 s
    runs: idle, staggered 720 ticks/s at 96 % of a core, one grid 996 ticks/s at 94 %, period p99
    1.9 ms; with two CPU hogs, staggered 885 ticks/s, one grid 951 ticks/s. An empty call of the
    EventsExecutor costs 29-37 us of CPU here and one event 40 us, so three calls per period cost
    more than the spreading saved. (With the former driver, one event per call, staggering had been
    the better choice: 990 against 690-780 ticks/s under load.)
    """

    def __init__(self, executor, loops: Iterable[RateLoop], stagger: bool = False, threaded: bool | None = False,
                 switch_interval_s: float = 2e-4, timer_slack_ns: int | None = 1, freeze_gc: bool = True) -> None:
        self.executor = executor
        # a node following /clock (use_sim_time) keeps its fallback timer on ROS time
        self.loops = [lp for lp in loops if lp.mode == "deadline"
                      and not getattr(lp.node.get_clock(), "ros_time_is_active", False)]
        # the collector: the startup heap frozen (a full collection of it is a 40-130 ms stall) and
        # its pauses counted for the loops' diagnostics (nodes/gc_pauses.py)
        self._gc_frozen = bool(freeze_gc) and bool(self.loops)
        if self._gc_frozen:
            freeze_startup_heap()
        self.gc_pauses = GcPauses().install() if self.loops else None
        for lp in self.loops:
            lp.gc_pauses = self.gc_pauses
        t0 = time.monotonic()  # one origin: the stagger is exact whatever happens between the attaches
        for i, lp in enumerate(self.loops):
            lp.attach(lp.period_s * i / len(self.loops) if stagger else 0.0, t0)
        if threaded is None:
            threaded = self.auto_threaded(len(self.loops))
        self.threaded = bool(threaded) and bool(self.loops)
        self._run_events = event_runner(executor)
        self._stop = threading.Event()
        self._error: BaseException | None = None
        self._thread: threading.Thread | None = None
        self._switch_interval_s = switch_interval_s
        self._old_switch_interval: float | None = None
        self._timer_slack_ns = timer_slack_ns
        self._slack: tuple[int, int] | None = None  # (thread ident, previous slack) to restore at close
        if self._timer_slack_ns is not None and self.loops:
            from .realtime import set_timer_slack_ns

            prev = set_timer_slack_ns(self._timer_slack_ns)
            if prev is not None:
                self._slack = (threading.get_ident(), prev)
        if self.threaded:
            self._old_switch_interval = sys.getswitchinterval()
            sys.setswitchinterval(min(self._old_switch_interval, switch_interval_s))
            self._thread = threading.Thread(target=self._run, name="shoulder_ros_loops", daemon=True)
            self._thread.start()

    @staticmethod
    def auto_threaded(n_loops: int) -> bool:
        """The default: no loop thread (the round robin of :meth:`spin_once` serves loops and
        callbacks in one thread; see the class docstring for the measurements)."""
        return False

    def _run_due(self, now: float) -> float:
        """Run every loop whose deadline passed at ``now`` (one tick each); the earliest next deadline."""
        nxt = math.inf
        for lp in self.loops:
            if lp.run_if_due(now):
                now = time.monotonic()
            d = lp.next_deadline  # changes only when lp runs
            if d < nxt:
                nxt = d
        return nxt

    def _run(self) -> None:
        try:
            if self._timer_slack_ns is not None:
                from .realtime import set_timer_slack_ns

                set_timer_slack_ns(self._timer_slack_ns)  # the loop thread's own (per thread)
            while not self._stop.is_set():
                nxt = self._run_due(time.monotonic())
                wait = nxt - time.monotonic()
                if wait > 0:
                    self._stop.wait(min(wait, 0.1))
        except BaseException as exc:  # noqa: BLE001 - handed to the spinning thread
            self._error = exc

    def spin_once(self, timeout_sec: float = 0.1) -> None:
        """One round: the due ticks, then the executor's events until the next deadline (at most
        ``timeout_sec`` s from the call; ready events run even when a deadline has passed)."""
        if self._thread is not None:
            if self._error is not None:
                err, self._error = self._error, None
                raise err
            self._run_events(timeout_sec)  # every event until the timeout (the loops tick in their thread)
            return
        now = time.monotonic()
        nxt = min(now + timeout_sec, self._run_due(now))
        self._run_events(nxt - time.monotonic())

    def close(self) -> None:
        """Stop the loop thread (if any) and hand the loops back to their fallback timers."""
        if self._thread is not None:
            self._stop.set()
            self._thread.join(timeout=5.0)
            self._thread = None
            if self._old_switch_interval is not None:
                sys.setswitchinterval(self._old_switch_interval)
        if self._slack is not None and self._slack[0] == threading.get_ident():
            from .realtime import set_timer_slack_ns

            set_timer_slack_ns(self._slack[1])
        self._slack = None
        for lp in self.loops:
            lp.detach()
        if self.gc_pauses is not None:
            self.gc_pauses.remove()
        if self._gc_frozen:
            self._gc_frozen = False
            thaw_startup_heap()


def follows_ros_time(node: Node) -> bool:
    """True if the node's clock follows ``/clock`` (``use_sim_time``) or is not a ROS clock, i.e.
    ``time.time_ns()`` is not its time.

    Read from the node's time source (a Python attribute; rclpy's TimeSource sets the same flag on
    every clock it drives, the node's among them) when there is one: ``Clock.ros_time_is_active``
    is a call into rcl that cost 5 us on this VM, and the loop nodes read their clock several
    times per 1 kHz tick. Without a time source: the clock's own flag."""
    clock = node.get_clock()
    if clock.clock_type != ClockType.ROS_TIME:
        return True
    source = getattr(node, "_time_source", None)
    active = getattr(source, "ros_time_is_active", None) if source is not None else None
    if isinstance(active, bool):
        return active
    return bool(getattr(clock, "ros_time_is_active", True))


def now_ns(node: Node) -> int:
    """The node clock in ns: ``time.time_ns()`` (the same system clock rcl reads, at a fraction of
    the cost of ``Clock.now()``) unless the node follows ``/clock`` (``use_sim_time``,
    :func:`follows_ros_time`)."""
    if follows_ros_time(node):
        return node.get_clock().now().nanoseconds
    return time.time_ns()


def now_s(node: Node) -> float:
    """The node clock in seconds (see :func:`now_ns`)."""
    return now_ns(node) * 1e-9


clock_s = now_s

