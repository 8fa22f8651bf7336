"""The ``canopen`` backend against the simulated CiA 402 drive pair on python-can's virtual bus.

No hardware and no kernel CAN module: the backend (``shoulder_ros.control.canopen_backend``, the
master) and :class:`shoulder_ros.sim.cia402_drive.SimulatedDrivePair` (two CiA 402 nodes and the
plant) each open a ``virtual`` bus on the same channel; a third bus on it (:class:`Sniffer`) records
every frame as a wire observer independent of both, so the sequences and the PDO bytes are checked
on what was on the bus, decoded here with ``struct`` from the PDO layout (RPDO1 = u16 controlword +
i16 target torque; TPDO1 = u16 statusword + i16 torque actual; TPDO2 = i32 position + i32 velocity).

Claims:

- start-up: NMT reset, boot-up, pre-operational, the SDO configuration (0x6060 = 10, heartbeat,
  PDO maps, transmission type 1) is what the drive's dictionary holds afterwards; activate = NMT
  start and the CiA 402 controlwords disable voltage -> shutdown -> switch on -> enable operation
  (0x0, 0x6, 0x7, 0xF);
  deactivate = quick stop (0x2) then disable voltage (0x0); close leaves Switch on disabled and
  pre-operational;
- scaling: target torque = round(I K_t / rated * 1000) on the wire; the readings carry the drive's
  counts (rescaled to the driver's counts/rev, with polarity) and torque actual / K_t, stamped on
  the SYNC clock (origin + (k + 1) period for the sample that follows SYNC k);
- every fault path (EMCY, the statusword fault bit without EMCY, heartbeat loss, missing TPDOs, an
  error frame, a failing send, a stale SYNC) ends in the backend's ``error`` state, target torque 0
  with quick stop on the wire from the trip on, zero current in the drive, and a status with the
  kind, node, error code and text; the timed ones within the configured timeout plus one cycle
  (the cycle's own measured lateness, as the bound);
- recover: configure + activate clears a fault whose cause is gone, and refuses one that persists;
- a wrong SDO answer or an SDO abort fails configure with the object named;
- closed loop: a joint step tracked through the bus (lockstep: one SYNC per write, as the
  emulator's lockstep) follows the emulator backend's run of the same plant, controller and seed
  within the per-mille torque quantisation (stated below); and at 1 kHz in real time (the SYNC
  thread) it settles within the driver's tracking tolerance;
- ``-m slow``: a recording through the bus path with a hidden 1 kg payload is diagnosed by
  ``shoulder-analyze diagnose`` as ``missing: payload``.
"""
from __future__ import annotations

import json
import os
import math
import struct
import threading
import time
import uuid

import can
import numpy as np
import pytest

from shoulder_ros.control.backend import BackendError, make_backend
from shoulder_ros.control.canopen_backend import (CW, CanopenBackend, CanopenSettings, DriveScaling, SW_FAULT,
                                                  current_from_per_mille, emcy_text, per_mille_from_current)
from shoulder_ros.control.closed_loop import ClosedLoop
from shoulder_ros.control.driver import DriverCore, DriverSettings
from shoulder_ros.control.joint_loop import JointControlLoop
from shoulder_ros.control.joint_pd import JointPDController
from shoulder_ros.model import load_model
from shoulder_ros.sim.cia402_drive import EMCY_OVER_CURRENT, Cia402State, SimulatedDrivePair
from shoulder_ros.sim.emulator import EmulatorBackend

KT = 0.123  # robot.yaml K_t (N m/A); the drives' rated torque is K_t x 10 A = 1.23 N m
RATED = 1.23
NODES = (1, 2)


class Sniffer:
    """Every frame on the channel (a third virtual bus), with its send time on the monotonic clock
    (python-can's virtual bus stamps a frame with the sender's ``time.time()``; shifted here).

    The record lags the bus by as long as the sniffer's receive thread waits for the GIL (ms); the
    drives may have acted on a frame the record does not hold yet. :meth:`settle` waits until
    every frame sent before the call is recorded."""

    #: the marker of :meth:`settle`: no CANopen service (function code 0xF) nor node id 0x70 here
    MARK_ID = 0x7F0

    def __init__(self, channel: str) -> None:
        # receive_own_messages: the marker comes back through the same queue as the other frames
        self.bus = can.Bus(interface="virtual", channel=channel, receive_own_messages=True)
        self.frames: list[tuple[float, can.Message]] = []
        self._lock = threading.Lock()
        self._marks_seen = 0
        self._marks_sent = 0
        self.notifier = can.Notifier(self.bus, [self._on])

    OFFSET = time.time() - time.monotonic()

    def _on(self, msg: can.Message) -> None:
        with self._lock:
            if msg.arbitration_id == self.MARK_ID:
                self._marks_seen = max(self._marks_seen, int.from_bytes(bytes(msg.data), "little"))
                return
            self.frames.append((msg.timestamp - self.OFFSET, msg))

    def settle(self, timeout_s: float = 5.0) -> None:
        """Until every frame sent before this call is recorded: python-can's virtual bus puts a
        frame into every receiver's queue before its send returns, so a marker sent now is queued
        behind them, and the one receive thread takes them in order."""
        self._marks_sent += 1
        n = self._marks_sent
        self.bus.send(can.Message(arbitration_id=self.MARK_ID, is_extended_id=False, data=n.to_bytes(4, "little")))
        assert _wait(lambda: self._marks_seen >= n, timeout_s), "the sniffer's receive thread is stuck"

    def snapshot(self) -> list[tuple[float, can.Message]]:
        with self._lock:
            return list(self.frames)

    def mark(self) -> int:
        with self._lock:
            return len(self.frames)

    def rpdo1(self, node: int, since: int = 0) -> list[tuple[float, int, int]]:
        """(time, controlword, target torque per mille) of node's RPDO1 frames."""
        return [(t, *struct.unpack("<Hh", bytes(m.data))) for t, m in self.snapshot()[since:]
                if m.arbitration_id == 0x200 + node and not m.is_error_frame]

    def ids(self, since: int = 0) -> list[int]:
        return [m.arbitration_id for _, m in self.snapshot()[since:] if not m.is_error_frame]

    def nmt(self, node: int) -> list[int]:
        return [m.data[0] for _, m in self.snapshot() if m.arbitration_id == 0 and m.data[1] in (0, node)]

    def close(self) -> None:
        self.notifier.stop()
        self.bus.shutdown()


def _dedup(xs):
    out = []
    for x in xs:
        if not out or out[-1] != x:
            out.append(x)
    return out


def _wait(pred, timeout_s: float = 5.0, poll_s: float = 0.002) -> bool:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(poll_s)
    return bool(pred())


#: timeouts in real time for the tests that do not check them: generous against a loaded 2-core
#: host (threads starved for over a second by another job's SCHED_FIFO process were seen); each
#: test that checks a timeout sets its own and bounds it by the stalls measured in its run
RELAXED = dict(heartbeat_timeout_s=3.0, pdo_timeout_s=3.0, sync_timeout_s=3.0, boot_timeout_s=5.0, sdo_timeout_s=2.0)


@pytest.fixture
def rig():
    """make(model=..., **settings) -> (pair, backend, sniffer) on a fresh virtual channel; closed after."""
    made = []

    def make(model="nominal", seed=0, pair_kw=None, **kw):
        ch = f"canopen-test-{uuid.uuid4().hex[:8]}"
        sniffer = Sniffer(ch)
        pair = SimulatedDrivePair(ch, model=model, seed=seed, **(pair_kw or {})).start()
        cfg = load_model(model)
        args = dict(interface="virtual", channel=ch, node_ids=NODES, torque_constant_nm_per_a=KT,
                    driver_counts_per_rev=cfg.robot.sensors.motor_counts_per_rev, **RELAXED)
        args.update(kw)
        backend = CanopenBackend(CanopenSettings(**args))
        made.append((pair, backend, sniffer))
        return pair, backend, sniffer

    yield make
    for pair, backend, sniffer in made:
        try:
            backend.close()
        finally:
            pair.close()
            sniffer.close()


# --- scaling (pure) -----------------------------------------------------------------------------
def test_per_mille_scaling_against_hand_values():
    # 1 A x 0.123 N m/A = 0.123 N m = 100 per mille of 1.23 N m; half a per mille rounds to even
    assert per_mille_from_current(1.0, KT, RATED) == 100
    assert per_mille_from_current(-2.5, KT, RATED) == -250
    assert per_mille_from_current(0.0123 * 0.5 / KT * 100, KT, RATED) == round(0.0123 * 0.5 * 100 / RATED * 1000)
    assert per_mille_from_current(1e6, KT, RATED) == 32767 and per_mille_from_current(-1e6, KT, RATED) == -32768
    assert per_mille_from_current(math.nan, KT, RATED) == 0
    assert current_from_per_mille(100, KT, RATED) == pytest.approx(1.0)
    s = DriveScaling(RATED, KT, counts_per_rev=4096.0, driver_counts_per_rev=1000.0, polarity=-1.0)
    assert s.target_per_mille(1.0) == -100 and s.current_a(-100) == pytest.approx(1.0)
    assert s.driver_counts(4096) == pytest.approx(-1000.0)
    assert s.velocity_rad_s(4096) == pytest.approx(-2 * math.pi)
    assert emcy_text(EMCY_OVER_CURRENT) == "continuous over-current"


def test_entry_point_and_parameters():
    with pytest.raises(BackendError, match="cannot open"):  # found by name; no such socketcan device here
        make_backend("canopen", {"canopen_interface": "socketcan", "canopen_channel": "nocan9"})
    with pytest.raises(ValueError, match="two values"):
        make_backend("canopen", {"canopen_node_ids": [1]})


# --- start-up, state machine, shutdown ----------------------------------------------------------
def test_startup_sdo_configuration_and_state_machine(rig):
    pair, b, sn = rig()
    b.configure()
    assert b.state == "inactive"
    sn.settle()
    for d, nid in zip(pair.drives, NODES):
        assert d.nmt_state == "PRE-OPERATIONAL" and d.state is Cia402State.SWITCH_ON_DISABLED
        assert sn.nmt(nid)[:2] == [0x81, 0x80]  # reset node, then pre-operational
        assert d.read_od(0x6060) == 10 and d.read_od(0x6061) == 10
        assert d.read_od(0x1017) == 10 and d.read_od(0x1006) == 1000
        assert [d.read_od(0x1600, i) for i in (0, 1, 2)] == [2, 0x60400010, 0x60710010]
        assert [d.read_od(0x1A00, i) for i in (0, 1, 2)] == [2, 0x60410010, 0x60770010]
        assert [d.read_od(0x1A01, i) for i in (0, 1, 2)] == [2, 0x60640020, 0x606C0020]
        assert d.read_od(0x1400, 2) == 1 and d.read_od(0x1800, 2) == 1 and d.read_od(0x1801, 2) == 1
        assert d.read_od(0x1802, 1) & 0x80000000 and d.read_od(0x1401, 1) & 0x80000000  # the others disabled
    st = b.status()
    assert st["canopen_motor_right_rated_torque_nm"] == "1.23" and st["canopen_motor_left_counts_per_rev"] == "1000"
    mark = sn.mark()
    b.activate()
    assert b.state == "active"
    sn.settle()  # the drives enabled on the last controlword: the record may not hold it yet
    for d, nid in zip(pair.drives, NODES):
        assert d.nmt_state == "OPERATIONAL" and d.state is Cia402State.OPERATION_ENABLED
        assert sn.nmt(nid)[-1] == 0x01
        cws = _dedup([cw for _, cw, _ in sn.rpdo1(nid, mark)])
        # (disable voltage while the first TPDOs come,) shutdown, switch on, enable operation
        assert cws[-3:] == [CW.SHUTDOWN, CW.DISABLE_OPERATION, CW.ENABLE_OPERATION], [hex(c) for c in cws]
        assert set(cws[:-3]) <= {CW.DISABLE_VOLTAGE}, [hex(c) for c in cws]
    assert [b.drive_state(i) for i in (0, 1)] == ["OPERATION ENABLED"] * 2
    mark = sn.mark()
    b.deactivate()
    assert _wait(lambda: all(any(cw == CW.DISABLE_VOLTAGE for _, cw, _ in sn.rpdo1(n, mark)) for n in NODES), 2.0)
    for d, nid in zip(pair.drives, NODES):
        frames = sn.rpdo1(nid, mark)
        cws = _dedup([cw for _, cw, _ in frames if cw != CW.ENABLE_OPERATION])  # the cycle's before the call
        assert cws[0] == CW.QUICK_STOP and CW.DISABLE_VOLTAGE in cws[1:], [hex(c) for c in cws]
        assert all(tq == 0 for _, _, tq in frames)
        assert d.state is Cia402State.SWITCH_ON_DISABLED
    assert pair.current_a == (0.0, 0.0)
    b.activate()  # again from Switch on disabled
    assert all(d.state is Cia402State.OPERATION_ENABLED for d in pair.drives)
    b.close()
    assert b.state == "finalized"
    assert _wait(lambda: all(d.nmt_state == "PRE-OPERATIONAL" for d in pair.drives), 2.0)  # the drive's thread
    for d in pair.drives:
        assert d.state is Cia402State.SWITCH_ON_DISABLED and d.nmt_state == "PRE-OPERATIONAL"


# --- PDO contents, scaling, device clock ---------------------------------------------------------
@pytest.mark.parametrize("driver_cpr,polarity", [(1000.0, (1.0, 1.0)), (4000.0, (-1.0, 1.0))])
def test_pdo_contents_scaling_and_clock(rig, driver_cpr, polarity):
    pair, b, sn = rig(sync_thread=False, driver_counts_per_rev=driver_cpr, polarity=polarity)
    b.configure()
    b.activate()
    b.read()
    readings = []
    for k in range(300):
        i = np.array([1.0 + 0.5 * math.sin(k / 30.0), -0.7])
        t_act = b.device_time_ns()
        mark = sn.mark()
        b.write(i, True)  # lockstep: RPDO, SYNC, the sample
        r = b.read()
        assert r is not None and r.stamp_ns == t_act + 1_000_000  # the end of the step SYNC k started
        want = [per_mille_from_current(polarity[j] * i[j], KT, RATED) for j in range(2)]
        assert _wait(lambda: all(sn.rpdo1(n, mark) for n in NODES), 2.0)  # the sniffer's thread lags
        for j, nid in enumerate(NODES):
            frames = sn.rpdo1(nid, mark)
            assert frames[-1][1:] == (CW.ENABLE_OPERATION, want[j])
            d = pair.drives[j]
            assert d.read_od(0x6071) == want[j]  # what the drive latched
            pos, vel = d.read_od(0x6064), d.read_od(0x606C)
            assert r.motor_counts[j] == pytest.approx(polarity[j] * pos * driver_cpr / 1000.0)
            assert r.current_a[j] == pytest.approx(polarity[j] * d.read_od(0x6077) / 1000.0 * RATED / KT)
        # the drive's current over the step is the per-mille torque / K_t (quantised, as on the wire)
        assert pair.current_a == pytest.approx(tuple(w / 1000.0 * RATED / KT for w in want))
        readings.append(r)
    ts = np.array([r.stamp_ns for r in readings])
    assert np.all(np.diff(ts) == 1_000_000)
    tpdo = [(t, m) for t, m in sn.snapshot() if m.arbitration_id in (0x181, 0x182)]
    sw, tq = struct.unpack("<Hh", bytes(tpdo[-1][1].data))
    assert sw & 0x6F == 0x27  # operation enabled on the wire
    mark = sn.mark()
    b.write(np.array([1.0, 1.0]), False)  # the driver's watchdog: disable operation, zero torque
    assert _wait(lambda: sn.rpdo1(1, mark), 2.0)
    assert sn.rpdo1(1, mark)[-1][1:] == (CW.DISABLE_OPERATION, 0)
    assert pair.current_a == (0.0, 0.0)


# --- faults --------------------------------------------------------------------------------------
def _assert_tripped(b, pair, sn, kind, node=None, code=None, text=None, since=0):
    assert _wait(lambda: b.state == "error", 5.0), b.status()
    f = b.fault
    assert f.kind == kind, f
    if node is not None:
        assert f.node_id == node
    if code is not None:
        assert _wait(lambda: b.fault.code == code, 3.0), b.fault
    st = b.status()
    assert st["backend_state"] == "error" and st["canopen_fault_kind"] == kind
    if code is not None:
        assert st["canopen_fault_code"] == f"0x{code:04X}"
    if text is not None:
        assert text in st["canopen_fault_text"], st
        assert text in b.error_reason or (code is not None and emcy_text(code) in b.error_reason), b.error_reason
    # zero torque + quick stop on the wire from the trip on, for both drives; writes refused
    b.write(np.array([3.0, -3.0]), True)
    def stopped(n):
        return any(t >= f.monotonic_s - 1e-3 and tq == 0 for t, _, tq in sn.rpdo1(n, since))
    assert _wait(lambda: all(stopped(n) for n in NODES), 5.0)  # the sniffer's thread may lag
    for n in NODES:
        frames = sn.rpdo1(n, since)
        first = next(i for i, (t, cw, tq) in enumerate(frames) if t >= f.monotonic_s - 1e-3 and tq == 0)
        assert all(tq == 0 and cw == CW.QUICK_STOP for _, cw, tq in frames[first:]), frames[first:][:5]
    assert _wait(lambda: pair.current_a == (0.0, 0.0), 2.0), pair.current_a
    return f


def _running(rig, **kw):
    pair, b, sn = rig(**kw)
    b.configure()
    b.activate()
    b.write(np.array([2.0, -2.0]), True)
    assert _wait(lambda: pair.current_a[0] > 1.9, 2.0), pair.current_a
    return pair, b, sn


def test_fault_emcy_over_current(rig):
    pair, b, sn = _running(rig)
    mark = sn.mark()
    pair.right.inject_overcurrent()
    f = _assert_tripped(b, pair, sn, "emcy", 1, EMCY_OVER_CURRENT, "continuous over-current", mark)
    # on the wire: both quick stops (target 0) before the second SYNC sent after the trip (one
    # cycle: one SYNC may be on its way when the trip happens); the EMCY before all of it
    rest = [(t, m) for t, m in sn.snapshot()[mark:] if not m.is_error_frame]
    assert min(t for t, m in rest if m.arbitration_id == 0x81) <= f.monotonic_s
    rest = [m for t, m in rest if t >= f.monotonic_s]
    i = -1
    syncs = 0
    stopped = set()
    for m in rest[i + 1:]:
        if m.arbitration_id == 0x80:
            syncs += 1
        elif m.arbitration_id in (0x201, 0x202) and struct.unpack("<Hh", bytes(m.data)) == (CW.QUICK_STOP, 0):
            stopped.add(m.arbitration_id)
        if stopped == {0x201, 0x202}:
            break
    assert stopped == {0x201, 0x202} and syncs <= 1, (stopped, syncs)
    assert f.code == EMCY_OVER_CURRENT


def test_fault_statusword_without_emcy_reads_0x603f(rig):
    """A drive whose EMCY does not reach the master (here: the master's EMCY consumer of node 2
    detached): the statusword fault bit trips it, and the error code is read from 0x603F."""
    pair, b, sn = _running(rig)
    b.drives[1].node.emcy.callbacks.clear()
    mark = sn.mark()
    pair.left.inject_overcurrent()
    f = _assert_tripped(b, pair, sn, "drive_fault", 2, EMCY_OVER_CURRENT, "Fault", mark)
    assert int(b.status()["canopen_motor_left_statusword"], 16) & SW_FAULT
    assert "0x2310" in b.error_reason and f.node_id == 2


def test_fault_heartbeat_loss_within_timeout(rig):
    pair, b, sn = _running(rig, heartbeat_timeout_s=0.1)
    mark = sn.mark()
    t0 = time.monotonic()
    pair.right.stop_heartbeat()
    f = _assert_tripped(b, pair, sn, "heartbeat", 1, 0x8130, "no heartbeat", mark)
    assert f.monotonic_s - t0 <= 0.1 + b.max_sync_interval_s + 0.002, (f.monotonic_s - t0, b.max_sync_interval_s)
    assert f.monotonic_s - b.drives[0].heartbeat_mono > 0.1  # not before the timeout after the last heartbeat


def test_fault_missed_tpdo_deadline(rig):
    pair, b, sn = _running(rig, pdo_timeout_s=0.05)
    mark = sn.mark()
    t0 = time.monotonic()
    pair.left.drop_pdos(-1)
    f = _assert_tripped(b, pair, sn, "tpdo_deadline", 2, None, "TPDOs missing", mark)
    # the first SYNC without TPDOs comes within a period; then the timeout, then at most one cycle
    assert f.monotonic_s - t0 <= 0.05 + 2 * b.max_sync_interval_s + 0.002, (f.monotonic_s - t0, b.max_sync_interval_s)
    assert b.drives[1].missed > 0


def test_fault_bus_error_frame(rig):
    pair, b, sn = _running(rig)
    mark = sn.mark()
    sn.bus.send(can.Message(arbitration_id=0x40, is_error_frame=True, is_extended_id=False, data=bytes(8)))
    _assert_tripped(b, pair, sn, "bus_error", None, None, "bus-off", mark)
    assert b.error_frames == 1


def test_fault_bus_send_failure(rig, monkeypatch):
    """A send that raises (socketcan: ENOBUFS / bus-off) trips the backend; the quick stop is
    retried every cycle, so it reaches the drives once sending works again."""
    pair, b, sn = _running(rig)
    bus = b.network.bus
    real_send = bus.send
    fails = {"n": 0}

    def failing(msg, timeout=None):
        if fails["n"] < 3:
            fails["n"] += 1
            raise can.CanOperationError("Transmit buffer full")
        return real_send(msg, timeout)
    mark = sn.mark()
    monkeypatch.setattr(bus, "send", failing)
    _assert_tripped(b, pair, sn, "bus_error", None, None, "Transmit buffer full", mark)


def test_fault_stale_sync(rig):
    """The SYNC producer stalls: the cycle thread blocked (here on its own transmit lock, held by a
    test thread for 150 ms) trips on resuming; a dead cycle thread is caught by the next write."""
    pair, b, sn = _running(rig, sync_timeout_s=0.05)
    mark = sn.mark()
    with b._tx_lock:
        time.sleep(0.15)
    _assert_tripped(b, pair, sn, "sync_stale", None, None, "after the previous", mark)
    assert b.take_gaps() and b.late_syncs >= 1

    pair2, b2, sn2 = _running(rig, sync_timeout_s=0.05)
    b2._stop.set()
    b2._thread.join(1.0)  # the cycle thread gone
    time.sleep(0.08)
    mark = sn2.mark()
    b2.write(np.array([1.0, 1.0]), True)
    assert b2.state == "error" and b2.fault.kind == "sync_stale" and "write found" in b2.fault.text
    assert _wait(lambda: len([1 for _, m in sn2.snapshot()[mark:] if m.arbitration_id in (0x201, 0x202)]) >= 2, 2.0)
    frames = [struct.unpack("<Hh", bytes(m.data)) for _, m in sn2.snapshot()[mark:] if m.arbitration_id in (0x201, 0x202)]
    assert frames and all(f == (CW.QUICK_STOP, 0) for f in frames)


def test_close_after_fault_leaves_drives_disabled(rig):
    """A drive whose quick stop stays in *Quick stop active* (0x605A = 6, written here by SDO) is
    left *Switch on disabled* by close after a trip (disable voltage, transition 12)."""
    pair, b, sn = rig()
    b.configure()
    b.drives[1].node.sdo[0x605A].raw = 6
    b.activate()
    b.write(np.array([1.0, 1.0]), True)
    assert _wait(lambda: pair.current_a == pytest.approx((1.0, 1.0)), 2.0)
    sn.bus.send(can.Message(arbitration_id=0x40, is_error_frame=True, is_extended_id=False, data=bytes(8)))
    assert _wait(lambda: pair.left.state is Cia402State.QUICK_STOP_ACTIVE, 2.0), pair.left.state
    assert pair.current_a == (0.0, 0.0)
    b.close()
    assert _wait(lambda: all(d.state is Cia402State.SWITCH_ON_DISABLED for d in pair.drives), 2.0), \
        [d.state for d in pair.drives]
    assert _wait(lambda: all(d.nmt_state == "PRE-OPERATIONAL" for d in pair.drives), 2.0)


def test_recover_after_fault_and_refused_while_cause_persists(rig):
    pair, b, sn = _running(rig)
    pair.right.inject_overcurrent(persistent=True)
    assert _wait(lambda: b.state == "error")
    with pytest.raises(BackendError):  # the lifecycle: no activate from error
        b.activate()
    with pytest.raises(BackendError, match="Fault|0x2310|OPERATION ENABLED|state"):
        b.configure()  # NMT reset keeps a persistent fault: the drive boots into Fault ...
        b.activate()  # ... and the fault reset is refused
    assert b.state == "error" and pair.current_a == (0.0, 0.0)
    pair.right.clear_fault()
    b.configure()
    b.activate()
    assert b.state == "active" and b.fault is None
    assert all(d.state is Cia402State.OPERATION_ENABLED for d in pair.drives)
    b.write(np.array([1.0, 1.0]), True)
    assert _wait(lambda: pair.current_a[0] > 0.9, 2.0)
    assert len(b.faults) >= 2  # the history is kept


def test_wrong_sdo_answers_fail_configure(rig):
    pair, b, sn = rig()
    pair.left.inject_sdo_fault(0x6061, value=3)
    with pytest.raises(BackendError, match="0x6061 = 3"):
        b.configure()
    pair.left.clear_sdo_faults()
    pair.right.inject_sdo_fault(0x6076, abort_code=0x06090030)
    with pytest.raises(BackendError, match="Abort|abort|0x06090030|SdoAbortedError"):
        b.configure()
    pair.right.clear_sdo_faults()
    b.configure()
    b.activate()
    assert b.state == "active"


# --- closed loop through the bus ----------------------------------------------------------------
TARGET = (0.30, -0.20)  # rad, pitch and yaw
PD = dict(kp_nm_per_rad=(200.0, 160.0), kd_nm_s_per_rad=(4.0, 3.0), feedback="motor")
NO_LINK = DriverSettings(use_link_encoders=False)  # a CANopen drive carries the motor encoder only


def _step_run(backend, cfg, n, device_time_ns, pre_steps=0):
    """``pre_steps`` zero-current device steps first (the bus run's activation SYNCs: the drives'
    plant steps on every SYNC); returns the samples and the device steps before the loop."""
    for _ in range(pre_steps):
        backend.write(np.zeros(2), False)
    core = DriverCore(cfg.robot, backend, NO_LINK)
    before = getattr(backend, "sync_count", pre_steps)
    ctrl = JointControlLoop(JointPDController(cfg.robot, **PD), excitation=None, excitation_delay_s=0.0)
    loop = ClosedLoop(ctrl, core, device_time_ns)
    out = []
    for k in range(n):
        if k == 10:
            assert ctrl.on_command({"shoulder_pitch": (TARGET[0], None, None), "shoulder_yaw": (TARGET[1], None, None)})
        c = loop.step()
        if c.estimate is not None:
            out.append(np.r_[c.estimate.link_position_rad, c.applied.torque_nm])
    return np.array(out), before


def test_closed_loop_step_lockstep_matches_emulator(rig):
    """The same plant (nominal, seed 3, the same device steps before the loop), controller and
    driver: emulator lockstep vs. the bus in lockstep. The only differences are the drive's per-mille torque resolution (1.23 mN m at the
    motor, <= 0.62 mN m rounding) and the torque actual's; tolerance: 2 mrad on the link angles
    at every sample (3 motor counts; the step is 300 mrad; measured: 0.7 mrad, one count), the same
    settled posture within 0.5 mrad and holding torque within 0.01 N m."""
    cfg = load_model("nominal")
    n = 2500
    pair, b, sn = rig("nominal", seed=3, sync_thread=False)
    b.configure()
    got, pre = _step_run(b, cfg, n, b.device_time_ns)
    # the emulator from the same state: as many zero-current steps as the activation's SYNCs
    emu = EmulatorBackend(cfg, dt_s=1e-3, seed=3, stepping="lockstep", origin_s=0.0)
    emu.configure()
    ref, _ = _step_run(emu, cfg, n, lambda: emu.device.device_time_ns, pre_steps=pre)
    m = min(len(ref), len(got))
    assert m >= n - 10
    dev = np.abs(got[:m, :2] - ref[:m, :2])
    assert dev.max() < 2e-3, dev.max()  # 3 counts of the motor encoder at the link (0.7 mrad each)
    assert np.abs(got[-200:, :2].mean(0) - ref[-200:, :2].mean(0)).max() < 5e-4
    assert np.abs(got[-1, :2] - TARGET).max() < 0.01  # tracked
    # the holding torque (gravity) the same; sample by sample the PD's torques differ by its gain
    # times a count (0.14 N m at kp 200) where the two runs' counts part
    assert np.abs(got[-200:, 2:].mean(0) - ref[-200:, 2:].mean(0)).max() < 0.01


def test_closed_loop_step_real_time_sync_thread(rig):
    """At 1 kHz in real time: the SYNC thread, the readings pushed from the bus, the controller
    run on each (as motor_driver + joint_controller would). Settles within 0.01 rad as the sim
    backend's step test; the device clock counts one period per SYNC."""
    cfg = load_model("nominal")
    pair, b, sn = rig("nominal", seed=3)
    b.configure()
    core = DriverCore(cfg.robot, b, NO_LINK)
    ctrl = JointControlLoop(JointPDController(cfg.robot, **PD), excitation=None, excitation_delay_s=0.0)
    lock = threading.Lock()
    seen = []

    def on_reading(r):
        with lock:
            est = core.estimate(r)
            from shoulder_ros.control.closed_loop import feedback_from_estimate
            t = r.stamp_ns * 1e-9
            ctrl.on_state(t, feedback_from_estimate(est))
            out = ctrl.update(t)
            if out is not None:
                core.command(t, out.motor_torque_nm)
            core.write(t)
            seen.append((r.stamp_ns, *est.link_position_rad))
    b.set_reading_callback(on_reading)
    assert _wait(lambda: len(seen) > 50, 5.0)
    with lock:
        ctrl.on_command({"shoulder_pitch": (TARGET[0], None, None), "shoulder_yaw": (TARGET[1], None, None)})
    n0 = len(seen)
    assert _wait(lambda: len(seen) > n0 + 2500, 30.0), len(seen)
    if b.state != "active":
        pytest.fail(f"backend {b.state}: {b.error_reason}")
    with lock:
        arr = np.array([x[1:] for x in seen])
        stamps = np.array([x[0] for x in seen], dtype=np.int64)
    assert np.abs(arr[-200:] - TARGET).max() < 0.01, arr[-1]
    steps = np.diff(stamps)
    assert np.all(steps % 1_000_000 == 0) and np.all(steps > 0)  # samples on the SYNC grid, in order
    print(f"real-time: {len(stamps)} samples over {(stamps[-1] - stamps[0]) * 1e-9:.3f} s of device time "
          f"({np.mean(steps == 1_000_000):.3f} one period apart), max SYNC interval {b.max_sync_interval_s * 1e3:.1f} ms")


# --- a recording through the bus, analysed -------------------------------------------------------
@pytest.mark.slow
def test_recording_through_bus_diagnosed_hidden_payload(rig, tmp_path, capsys):
    """The virtual identification experiment (20 s, as the hidden-effect matrix's payload case)
    through the bus in lockstep, the drive's plant = nominal + 1 kg payload; ``shoulder-analyze
    diagnose`` with the nominal model reports the payload, within 25 % of 1 kg."""
    from shoulder_ros.analysis.cli import main as analyze
    from shoulder_ros.analysis.virtual_experiment import CONTROLLER_OPTIONS, ExperimentData, write_bag
    from shoulder_ros.control.experiments import make_experiment

    nominal = load_model("nominal")
    truth = nominal.added("payload", {"payload_kg": 1.0})
    truth_path = tmp_path / "truth.yaml"
    truth_path.write_text(__import__("yaml").safe_dump(truth.to_dict()))
    duration, seed = float(os.environ.get("CANOPEN_RECORDING_S", "20")), 1
    # lockstep, so the run's length does not depend on the host; the fault timeouts only against a
    # drive gone for good (the host starves threads for seconds at times)
    pair, b, sn = rig(str(truth_path), seed=seed, sync_thread=False, heartbeat_timeout_s=30.0, pdo_timeout_s=30.0)
    b.configure()
    core = DriverCore(truth.robot, b, NO_LINK)
    pd = JointPDController(truth.robot, **CONTROLLER_OPTIONS)
    ctrl = JointControlLoop(pd, excitation=make_experiment("identification", duration, seed), excitation_delay_s=0.0)
    loop = ClosedLoop(ctrl, core, b.device_time_ns)
    n = int(duration * 1000)
    rows = []
    origin = None
    while len(rows) < n:
        assert b.state == "active", b.error_reason  # (in error no write cycles the bus: no samples)
        c = loop.step()
        e = c.estimate
        if e is None:
            continue
        origin = c.t_ns if origin is None else origin
        cmd = c.command_nm if c.command_nm is not None else np.full(2, np.nan)
        tp = c.target_rad if c.command_nm is not None else np.full(2, np.nan)
        tv = (c.target_velocity_rad_s if c.target_velocity_rad_s is not None else np.zeros(2)) \
            if c.command_nm is not None else np.full(2, np.nan)
        rows.append(((c.t_ns - origin) * 1e-9, tp, tv, cmd, c.applied.torque_nm, e))
    assert b.state == "active" and b.fault is None
    t = np.array([r[0] for r in rows])
    pos = np.array([np.r_[r[5].link_position_rad, r[5].motor_position_rad] for r in rows])
    vel = np.array([np.r_[r[5].link_velocity_rad_s, r[5].motor_velocity_rad_s] for r in rows])
    eff = np.array([np.r_[np.nan, np.nan, r[5].motor_effort_nm] for r in rows])
    data = ExperimentData(t, np.array([r[1] for r in rows]), np.array([r[2] for r in rows]),
                          np.array([r[3] for r in rows]), np.array([r[4] for r in rows]), pos, vel, eff,
                          truth.to_dict(), "nominal+payload(canopen)", "identification", seed)
    bag = write_bag(data, tmp_path / "bag")
    model_path = tmp_path / "nominal.yaml"
    model_path.write_text(__import__("yaml").safe_dump(nominal.to_dict()))
    out_json = tmp_path / "diag.json"
    rc = analyze(["diagnose", str(bag), "--model", str(model_path), "--json", str(out_json)])
    assert rc == 0, capsys.readouterr()
    d = json.loads(out_json.read_text())
    assert d["verdict"] == "missing: payload", d.get("verdict")
    top = d["ranking"][0] if "ranking" in d else d["candidates"][0]
    assert top["effect"] == "payload"
    est = {p["name"]: p["value"] for p in top["params"]}["payload_kg"]
    assert abs(est - 1.0) <= 0.25, est


# --- the benchmark's bus-load arithmetic ---------------------------------------------------------
def test_bus_load_arithmetic():
    """Frame lengths against a bit-by-bit count, and the cycle's share of 1 Mbit/s."""
    import importlib.util
    import os

    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    spec = importlib.util.spec_from_file_location("canopen_loop_bench", os.path.join(root, "benchmarks", "canopen_loop.py"))
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    for n in range(9):
        stuffed_region = 1 + 11 + 1 + 1 + 1 + 4 + 8 * n + 15  # SOF, ID, RTR, IDE, r0, DLC, data, CRC
        fixed = 1 + 1 + 1 + 7 + 3  # CRC delimiter, ACK slot, ACK delimiter, EOF, intermission
        assert mod.frame_bits(n, False) == stuffed_region + fixed
        # worst case: a stuff bit after the first 5 equal bits, then after every 4 more
        assert mod.frame_bits(n, True) == stuffed_region + fixed + (stuffed_region - 1) // 4
    assert (mod.frame_bits(0), mod.frame_bits(4), mod.frame_bits(8)) == (55, 95, 135)
    bl = mod.bus_load(1000.0, 1e6)
    # SYNC + 2 x RPDO1 (4 B) + 2 x TPDO1 (4 B) + 2 x TPDO2 (8 B) per ms, 2 heartbeats (1 B) per 10 ms
    assert bl["cycle_bits_worst_case"] == 55 + 4 * 95 + 2 * 135
    assert bl["load_worst_case"] == pytest.approx((705 * 1000 + 2 * 65 * 100) / 1e6)
    assert bl["fits"] and not mod.bus_load(1000.0, 5e5)["fits"]
