"""Python's cyclic garbage collector in a loop process: its pauses, and the startup heap frozen.

A collection of the oldest generation scans every tracked object of the process: with rclpy,
numpy, scipy and the nodes' modules imported that is ~70,000 objects and one full collection took
41-45 ms on this VM (``gc.collect(2)``; 0.004 ms once the startup heap is frozen). Over their
whole life (startup and shutdown included) the processes of 25 s ``benchmarks/ros_loop.py`` runs
had one to four full collections of 56-129 ms each; one inside the loop would be a stall of 50-130
periods at 1 kHz, in whichever callback's allocation triggered it. The loops themselves allocate
few tracked objects: with the heap frozen, 15 s windows saw 0-5 young collections of at most
0.3 ms and no full one (2026-12-17, both layouts), so the collector is not what stalls the loops
there; the counters say so in every node's diagnostics. The startup heap (modules, nodes, models, compiled
kernels) lives as long as the process, so :func:`freeze_startup_heap` moves it to the collector's
permanent generation (``gc.freeze``, what CPython documents for long-lived processes): later
collections scan only what was allocated since, and the loop's own garbage (messages, arrays) is
collected as before. :class:`GcPauses` counts the collections and times their pauses (a
``gc.callbacks`` hook, ~1 us per collection), reported in the loop nodes' diagnostics, so a stall
that was the collector says so.

:class:`~shoulder_ros.nodes.loop.LoopDriver` does both for the loops it drives (``freeze_gc``).
"""
from __future__ import annotations

import gc
import threading
import time
from typing import Any

__all__ = ["GcPauses", "freeze_startup_heap", "thaw_startup_heap"]

_lock = threading.Lock()
_frozen_leases = 0  # gc.freeze is per process: the last thaw unfreezes


def freeze_startup_heap() -> int:
    """Collect once, then move every surviving object to the permanent generation (``gc.freeze``).
    Returns the number of objects frozen. Each call is a lease: :func:`thaw_startup_heap` undoes
    it when the process's last lease is returned (tests build and tear down many stacks in one
    process; a frozen object that later becomes garbage is freed only after the thaw)."""
    global _frozen_leases
    with _lock:
        gc.collect()
        gc.freeze()
        _frozen_leases += 1
        return gc.get_freeze_count()


def thaw_startup_heap() -> None:
    """Return a lease of :func:`freeze_startup_heap`; the last one unfreezes (``gc.unfreeze``)."""
    global _frozen_leases
    with _lock:
        if _frozen_leases <= 0:
            return
        _frozen_leases -= 1
        if _frozen_leases == 0:
            gc.unfreeze()


class GcPauses:
    """Count and time the collector's pauses while installed (``gc.callbacks``).

    :meth:`values`: collections per generation, the longest pause and the total pause time (ms)
    since installation. The collector runs in whichever thread allocates, holding the GIL, so a
    pause is a pause of every Python thread of the process."""

    def __init__(self) -> None:
        self.collections = [0, 0, 0]
        self.max_pause_s = [0.0, 0.0, 0.0]
        self.total_pause_s = 0.0
        self._t0 = 0.0
        self._installed = False

    def _callback(self, phase: str, info: dict[str, Any]) -> None:
        if phase == "start":
            self._t0 = time.perf_counter()
            return
        dt = time.perf_counter() - self._t0
        g = int(info.get("generation", 2))
        self.collections[g] += 1
        self.total_pause_s += dt
        if dt > self.max_pause_s[g]:
            self.max_pause_s[g] = dt

    def install(self) -> "GcPauses":
        if not self._installed:
            gc.callbacks.append(self._callback)
            self._installed = True
        return self

    def remove(self) -> None:
        if self._installed:
            try:
                gc.callbacks.remove(self._callback)
            except ValueError:
                pass
            self._installed = False

    def values(self) -> dict[str, Any]:
        """Diagnostics values (process-wide: every node of a process reports the same). Not the
        frozen count: ``gc.get_freeze_count()`` walks the permanent generation, 13 ms here, a loop
        stall at every diagnostics period."""
        return {"gc_collections": "/".join(str(n) for n in self.collections),
                "gc_pause_max_ms": round(1e3 * max(self.max_pause_s), 3),
                "gc_full_pause_max_ms": round(1e3 * self.max_pause_s[2], 3),
                "gc_pause_total_ms": round(1e3 * self.total_pause_s, 3)}
