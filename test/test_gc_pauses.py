"""The garbage collector in loop processes (nodes/gc_pauses.py): the startup heap frozen out of
the collector's scans, leases, the pause counter, and the LoopDriver reporting both."""
from __future__ import annotations

import gc

from rclpy.node import Node

from node_helpers import make_executor


def _tracked(obj) -> bool:
    """True if ``obj`` is in one of the collector's three generations (not the permanent one)."""
    return any(x is obj for x in gc.get_objects())


def test_freeze_takes_the_heap_out_of_collections_and_the_last_lease_thaws():
    from shoulder_ros.nodes.gc_pauses import freeze_startup_heap, thaw_startup_heap

    before = gc.get_freeze_count()
    witness = [object()]  # a tracked container that lives through the freeze
    assert gc.is_tracked(witness) and _tracked(witness)
    n = freeze_startup_heap()
    try:
        assert n >= 1 and gc.get_freeze_count() > 0
        assert not _tracked(witness)  # frozen: no generation's collection scans it
        freeze_startup_heap()  # a second lease (the driver inside run_node's process)
        thaw_startup_heap()
        assert gc.get_freeze_count() > 0 and not _tracked(witness)  # one lease still out
        fresh = [object()]
        assert _tracked(fresh)  # what is allocated after the freeze is collected as before
    finally:
        thaw_startup_heap()
    if before == 0:  # no lease of another test outstanding: the heap is back in the collector's hands
        assert gc.get_freeze_count() == 0 and _tracked(witness)
    thaw_startup_heap()  # more returns than leases: nothing happens
    assert gc.get_freeze_count() == before or before == 0


def test_pause_counter_counts_generations_and_times_pauses():
    from shoulder_ros.nodes.gc_pauses import GcPauses

    mon = GcPauses().install()
    try:
        gc.collect(2)
        gc.collect(0)
        gc.collect(0)
    finally:
        mon.remove()
    assert mon.collections[2] >= 1 and mon.collections[0] >= 2
    assert mon.max_pause_s[2] > 0 and mon.total_pause_s >= mon.max_pause_s[2]
    counted = list(mon.collections)
    gc.collect(2)  # removed: no longer counted
    assert mon.collections == counted
    v = mon.values()
    assert v["gc_collections"] == "/".join(str(c) for c in counted)
    assert v["gc_full_pause_max_ms"] == round(1e3 * mon.max_pause_s[2], 3) > 0


def test_loop_driver_freezes_reports_and_returns_its_lease(ros_context):
    from shoulder_ros.nodes.loop import LoopDriver, RateLoop

    node = Node("gc_driver", context=ros_context)
    try:
        node.loop = RateLoop(node, 100.0, lambda now, n: None)
        before = gc.get_freeze_count()
        driver = LoopDriver(make_executor(ros_context, node), [node.loop])
        try:
            assert gc.get_freeze_count() > before
            gc.collect(2)
            stats = node.loop.stats()
            assert int(stats["gc_collections"].split("/")[2]) >= 1 and stats["gc_full_pause_max_ms"] > 0
        finally:
            driver.close()
        assert gc.get_freeze_count() == before or before > 0
        assert driver.gc_pauses._callback not in gc.callbacks
        off = LoopDriver(make_executor(ros_context, node), [node.loop], freeze_gc=False)
        try:
            assert gc.get_freeze_count() == before or before > 0
        finally:
            off.close()
    finally:
        node.destroy_node()
