"""Process lifetime of the nodes: the executor a node process uses, spinning until shutdown (with
the loops driven), and the standard ``main`` with a clean shutdown: an exception the context does
not outlive (SIGINT racing a callback) is the shutdown, not an error."""
from __future__ import annotations

import os
import time
from typing import Callable, Sequence

from rclpy.node import Node

from .gc_pauses import freeze_startup_heap
from .loop import LoopDriver, rate_loops

__all__ = ["make_executor", "context_outlives", "spin_executor", "run_node"]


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


def spin_executor(executor, context=None, nodes: Sequence[Node] = (), stop: Callable[[], bool] = lambda: False,
                  threaded: bool | None = None, stagger: bool = False) -> None:
    """Spin until shutdown or ``stop()`` with a ``spin_once`` loop (``EventsExecutor.spin()`` ignores
    signals here). The deadline-mode :class:`RateLoop` s of ``nodes`` are driven by a
    :class:`LoopDriver`: from this thread in its round robin (default, :meth:`LoopDriver.auto_threaded`:
    the due ticks, then every ready executor event, in turn, so several 1 kHz loops never starve
    the other nodes' callbacks and timers), or in a loop thread of their own when ``threaded``."""
    import rclpy

    ctx = context if context is not None else rclpy.get_default_context()
    loops = rate_loops(nodes)
    driver = LoopDriver(executor, loops, stagger=stagger, threaded=threaded)
    try:
        while ctx.ok() and not stop():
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
    """Standard ``main``: init with args (so --ros-args -p / --params-file work), the startup heap
    frozen (:func:`~shoulder_ros.nodes.gc_pauses.freeze_startup_heap`; the process ends with the
    node, so the lease is never returned), spin (driving the node's deadline loops), clean shutdown."""
    import rclpy
    from rclpy.executors import ExternalShutdownException

    import signal

    from rclpy.signals import SignalHandlerOptions

    # SIGINT/SIGTERM only end the spin loop; the context is shut down after the executor and the
    # node are gone. rclpy's own handlers shut it down from their thread while callbacks still ran
    # and published: "[FATAL] ... Exception in 'subscriptions' callback: publisher's context is invalid".
    stop: list[int] = []
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda signum, _frame: stop.append(signum))
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    node = None
    executor = None
    try:
        node = factory()
        executor = make_executor([node])
        # the process's startup heap out of the collector's way (nodes/gc_pauses.py): a node without
        # loops too (the recorder, whose drains a 40-130 ms full collection would stall)
        freeze_startup_heap()
        spin_executor(executor, nodes=[node], stop=lambda: bool(stop))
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
