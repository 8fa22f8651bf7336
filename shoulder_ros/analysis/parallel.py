"""Spread independent candidate evaluations over the machine's cores (forked worker processes).

The diagnosis evaluates every candidate effect independently of the others (screening, then the
joint fit), and each evaluation is dominated by compiled simulations that hold one core. A forked
pool shares the parent's recording, caches and compiled kernels copy-on-write, so a task is only a
closure over them; results come back pickled. Families are rebuilt in the parent from their effect
values (a family holds compiled plant objects that need not travel).

``workers``: the ``SHOULDER_ANALYSIS_WORKERS`` environment variable if set, else the number of
CPUs (at most ``MAX_WORKERS``). Serial (in-process) when one worker is asked for, when there are
fewer than two tasks, where ``fork`` is not available, or when the process runs other Python
threads (an rclpy executor, a GUI): forking a multi-threaded process is not safe.
"""
from __future__ import annotations

import multiprocessing
import os
import threading
from typing import Any, Callable, Sequence

__all__ = ["workers", "map_tasks", "MAX_WORKERS"]

MAX_WORKERS = 4
_TASK: Callable[[Any], Any] | None = None


def workers() -> int:
    """Worker processes to use (see the module docstring)."""
    env = os.environ.get("SHOULDER_ANALYSIS_WORKERS", "").strip()
    if env:
        return max(1, int(env))
    return max(1, min(MAX_WORKERS, os.cpu_count() or 1))


def _run(item: Any) -> Any:
    assert _TASK is not None
    return _TASK(item)


def map_tasks(task: Callable[[Any], Any], items: Sequence[Any], n_workers: int | None = None) -> list[Any]:
    """``[task(x) for x in items]``, in order, over forked workers where that is safe."""
    global _TASK
    n = workers() if n_workers is None else max(1, int(n_workers))
    n = min(n, len(items))
    if n < 2 or threading.active_count() > 1 or "fork" not in multiprocessing.get_all_start_methods():
        return [task(x) for x in items]
    _TASK = task
    try:
        with multiprocessing.get_context("fork").Pool(n) as pool:
            return pool.map(_run, list(items), chunksize=1)
    finally:
        _TASK = None
