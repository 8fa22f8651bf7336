"""The simulated CiA 402 drive pair (shoulder_ros.sim.cia402_drive) seen from a plain canopen master
(RemoteNode objects on another python-can ``virtual`` bus of the same channel; not the package's
backend). Expected statuswords, frames and scalings are written out from CiA 301 / CiA 402 and the
model's parameters here, not taken from the module under test."""
from __future__ import annotations

import math
import struct
import sys
import threading
import time
import uuid

import can
import canopen
import pytest
from canopen.sdo import SdoAbortedError, SdoCommunicationError

from shoulder_ros.model import layout, load_model
from shoulder_ros.sim.cia402_drive import CIA402_EDS, SimulatedDrivePair

# CiA 402 statuswords as this drive reports them: the state pattern | voltage enabled (bit 4) |
# remote (bit 9); bit 12 (cst: drive follows the command value) when torque acts
SOD, READY, SWITCHED_ON, OP_ENABLED, QUICK_STOP, FAULT = 0x0250, 0x0231, 0x0233, 0x0237, 0x0217, 0x0218
FOLLOWS, LIMIT = 0x1000, 0x0800
SHUTDOWN, SWITCH_ON, ENABLE, DISABLE_VOLTAGE, QUICK_STOP_CMD, FAULT_RESET = 0x06, 0x07, 0x0F, 0x00, 0x02, 0x80
FENCE = 0x7F0  # a COB-ID no node uses
MODEL = "nominal"  # ideal current drive, no sensor delay, no position noise (current noise 0.02 A)


class Frames(can.Listener):
    """Every frame the master sees: (monotonic s, COB-ID, data)."""

    def __init__(self) -> None:
        self.log: list[tuple[float, int, bytes]] = []
        self.cond = threading.Condition()

    def on_message_received(self, msg: can.Message) -> None:
        with self.cond:
            self.log.append((time.monotonic(), msg.arbitration_id, bytes(msg.data)))
            self.cond.notify_all()

    def mark(self) -> int:
        with self.cond:
            return len(self.log)

    def since(self, mark: int, cob_id: int | None = None) -> list[bytes]:
        with self.cond:
            return [d for _, c, d in self.log[mark:] if cob_id is None or c == cob_id]

    def wait(self, cob_id: int, mark: int, timeout: float = 2.0) -> bytes:
        with self.cond:
            ok = self.cond.wait_for(lambda: any(c == cob_id for _, c, _ in self.log[mark:]), timeout)
        assert ok, f"no frame 0x{cob_id:X} within {timeout} s"
        return self.since(mark, cob_id)[0]


class Rig:
    """The drive pair and a master with RemoteNode 1 (right) and 2 (left) on one virtual channel."""

    def __init__(self, **pair_kw) -> None:
        channel = f"cia402-{uuid.uuid4().hex[:8]}"
        self.frames = Frames()
        self.net = canopen.Network()
        self.net.listeners.append(self.frames)
        self.net.NOTIFIER_CYCLE = 0.1  # s: a quick disconnect
        self.net.connect(interface="virtual", channel=channel)
        self.nodes = []
        for nid in (1, 2):
            node = canopen.RemoteNode(nid, CIA402_EDS)
            self.net.add_node(node)
            node.sdo.RESPONSE_TIMEOUT = 0.5
            self.nodes.append(node)
        self.right, self.left = self.nodes
        self.pair = SimulatedDrivePair(channel, model=MODEL, **pair_kw)
        self.boot_mark = self.frames.mark()
        self.pair.start()

    def operational(self, mode: int = 10) -> None:
        """SDO configuration as a master would do it, then NMT start."""
        for n in self.nodes:
            n.sdo[0x6060].raw = mode
            n.tpdo.read()
            n.rpdo.read()
            n.nmt.state = "OPERATIONAL"
        self.net.check()

    def cycle(self, commands=None) -> dict[int, bytes]:
        """RPDO1 (controlword, target torque per mille) per node when given, SYNC, and the frames
        the master saw until a fence frame the drives' bus sends once the SYNC is processed (the
        virtual bus keeps one sender's order, so every TPDO of that SYNC came before it)."""
        if commands is not None:
            for n, (cw, torque) in zip(self.nodes, commands):
                n.rpdo[1]["Controlword"].raw = cw
                n.rpdo[1]["Target torque"].raw = torque
                n.rpdo[1].transmit()
        mark = self.frames.mark()
        n = self.pair.syncs
        self.net.sync.transmit()
        assert self.pair.wait_syncs(n + 1, 2.0)
        self.fence()
        return {c: d for _, c, d in self.frames.log[mark:] if c != FENCE}

    def fence(self) -> int:
        """A frame from the drives' bus, waited for: the log index after it."""
        mark = self.frames.mark()
        self.pair.network.send_message(FENCE, b"")
        self.frames.wait(FENCE, mark)
        return self.frames.mark()

    def close(self) -> None:
        self.pair.close()
        self.net.disconnect()


@pytest.fixture
def rig():
    old = sys.getswitchinterval()
    sys.setswitchinterval(2e-4)  # the three notifier threads hand frames on quickly
    r = Rig()
    yield r
    r.close()
    sys.setswitchinterval(old)


def tpdo1(data: bytes) -> tuple[int, int]:
    """(statusword, torque actual per mille)"""
    return struct.unpack("<Hh", data)


def tpdo2(data: bytes) -> tuple[int, int]:
    """(position actual counts, velocity actual counts/s)"""
    return struct.unpack("<ii", data)


def test_eds_loads_with_the_cia402_objects_and_default_mapping():
    od = canopen.import_od(CIA402_EDS, 3)
    assert od[0x1000].default == 0x00020192  # CiA 402 device profile
    assert od[0x6502].default & (1 << 9)  # cyclic synchronous torque supported
    for idx in (0x1001, 0x1005, 0x1006, 0x1017, 0x1018, 0x1200, 0x603F, 0x6040, 0x6041, 0x6060, 0x6061,
                0x6064, 0x606C, 0x6071, 0x6072, 0x6076, 0x6077, 0x608F, 0x6091):
        assert idx in od, hex(idx)
    for i in range(4):
        assert 0x1400 + i in od and 0x1600 + i in od and 0x1800 + i in od and 0x1A00 + i in od
    assert od[0x1400][1].default == 0x203 and od[0x1800][1].default == 0x183 and od[0x1801][1].default == 0x283
    for i in (1, 2, 3):
        assert od[0x1401 + i - 1][1].default & 0x80000000  # RPDO2-4 off
    assert od[0x1802][1].default & 0x80000000 and od[0x1803][1].default & 0x80000000
    assert [od[0x1600][k].default for k in range(3)] == [2, 0x60400010, 0x60710010]
    assert [od[0x1A00][k].default for k in range(3)] == [2, 0x60410010, 0x60770010]
    assert [od[0x1A01][k].default for k in range(3)] == [2, 0x60640020, 0x606C0020]
    assert od[0x1800][2].default == 1 and od[0x1801][2].default == 1 and od[0x1400][2].default == 1
    for idx in (0x6040, 0x6041, 0x6064, 0x606C, 0x6071, 0x6077):
        assert od[idx].pdo_mappable


def test_boot_sdo_identity_and_scaling_objects(rig):
    rig.frames.wait(0x702, rig.boot_mark)
    boots = [(c, d) for _, c, d in rig.frames.log[rig.boot_mark:] if c in (0x701, 0x702)]
    assert boots == [(0x701, b"\x00"), (0x702, b"\x00")]
    motor = load_model(MODEL).robot.motor
    cpr = load_model(MODEL).robot.sensors.motor_counts_per_rev
    for n in rig.nodes:
        assert n.sdo[0x1000].raw == 0x00020192
        assert n.sdo[0x6041].raw == SOD
        assert n.sdo[0x6502].raw & 0x200
        # the torque constant as the dictionary states it: rated torque (mN m) / rated current (mA)
        assert n.sdo[0x6076].raw / n.sdo[0x6075].raw == pytest.approx(motor.torque_constant_nm_per_a, rel=1e-3)
        assert n.sdo[0x608F][1].raw == cpr and n.sdo[0x608F][2].raw == 1
        assert n.sdo[0x1006].raw == 1000  # us, the plant step
        with pytest.raises(SdoAbortedError) as e:
            n.sdo[0x6060].raw = 8  # csp is not supported
        assert e.value.code == 0x06090030


def test_nmt_states_heartbeat_and_resets(rig):
    r = rig.right
    r.sdo[0x1017].raw = 20
    assert r.nmt.wait_for_heartbeat(1.0) == "PRE-OPERATIONAL"
    assert not set(rig.cycle()) & {0x181, 0x281, 0x182, 0x282}  # no PDO in pre-operational
    r.sdo[0x6060].raw = 10
    rig.left.sdo[0x6060].raw = 10
    r.nmt.state = "OPERATIONAL"
    assert r.nmt.wait_for_heartbeat(1.0) == "OPERATIONAL"
    assert 0x181 in rig.cycle() and 0x281 in rig.cycle()
    r.nmt.state = "STOPPED"
    assert r.nmt.wait_for_heartbeat(1.0) == "STOPPED"
    assert 0x181 not in rig.cycle()
    r.sdo.RESPONSE_TIMEOUT = 0.1
    with pytest.raises(SdoCommunicationError):  # STOPPED: no SDO
        r.sdo[0x1000].raw
    r.sdo.RESPONSE_TIMEOUT = 0.5
    r.nmt.state = "PRE-OPERATIONAL"
    assert r.nmt.wait_for_heartbeat(1.0) == "PRE-OPERATIONAL"
    # reset communication: boot-up, 0x1017 back to 0 (no heartbeat), application objects kept
    mark = rig.frames.mark()
    r.nmt.send_command(0x82)
    assert rig.frames.wait(0x701, mark) == b"\x00"
    assert r.sdo[0x1017].raw == 0 and r.sdo[0x6060].raw == 10 and r.sdo[0x6041].raw == SOD
    # reset node: the application objects too
    mark = rig.frames.mark()
    r.nmt.send_command(0x81)
    assert rig.frames.wait(0x701, mark) == b"\x00"
    assert r.sdo[0x6060].raw == 0 and r.sdo[0x6061].raw == 0
    assert rig.left.sdo[0x6060].raw == 10  # node 2 was not addressed
    assert rig.pair.right.nmt_state == "PRE-OPERATIONAL" and rig.pair.left.nmt_state == "PRE-OPERATIONAL"


def test_state_machine_transitions_and_statuswords(rig):
    r = rig.right
    rig.operational()
    sw = lambda: r.sdo[0x6041].raw  # noqa: E731
    r.sdo[0x6040].raw = ENABLE  # not allowed from Switch on disabled
    assert sw() == SOD
    r.sdo[0x6040].raw = SHUTDOWN  # 2
    assert sw() == READY
    r.sdo[0x6040].raw = SWITCH_ON  # 3
    assert sw() == SWITCHED_ON
    r.sdo[0x6040].raw = ENABLE  # 4
    assert sw() == OP_ENABLED
    assert tpdo1(rig.cycle()[0x181])[0] == OP_ENABLED | FOLLOWS  # cst, torque acts
    r.sdo[0x6040].raw = SWITCH_ON  # 5 disable operation
    assert sw() == SWITCHED_ON
    r.sdo[0x6040].raw = SHUTDOWN  # 6
    assert sw() == READY
    r.sdo[0x6040].raw = ENABLE  # 3 + 4
    assert sw() == OP_ENABLED
    r.sdo[0x6040].raw = SHUTDOWN  # 8
    assert sw() == READY
    r.sdo[0x6040].raw = QUICK_STOP_CMD  # 7
    assert sw() == SOD
    for cw in (SHUTDOWN, ENABLE):
        r.sdo[0x6040].raw = cw
    r.sdo[0x6040].raw = DISABLE_VOLTAGE  # 9
    assert sw() == SOD
    # quick stop, option code 2 (default): quick stop active, then Switch on disabled once stopped
    for cw in (SHUTDOWN, ENABLE):
        r.sdo[0x6040].raw = cw
    r.sdo[0x6040].raw = QUICK_STOP_CMD  # 11
    assert sw() == QUICK_STOP
    assert tpdo1(rig.cycle()[0x181])[0] == QUICK_STOP  # one cycle at zero torque
    assert rig.pair.current_a[0] == 0.0
    assert tpdo1(rig.cycle()[0x181])[0] == SOD  # 12
    # option code 6: stay in quick stop active; enable operation returns (16)
    r.sdo[0x605A].raw = 6
    for cw in (SHUTDOWN, ENABLE, QUICK_STOP_CMD):
        r.sdo[0x6040].raw = cw
    rig.cycle()
    assert sw() == QUICK_STOP
    r.sdo[0x6040].raw = ENABLE
    assert sw() == OP_ENABLED
    # a fault reset with no fault changes nothing
    r.sdo[0x6040].raw = ENABLE | FAULT_RESET
    assert sw() == OP_ENABLED
    # NMT leaves OPERATIONAL in Operation enabled: quick stop, zero torque
    r.sdo[0x605A].raw = 2
    r.nmt.state = "PRE-OPERATIONAL"
    rig.cycle()
    assert sw() == QUICK_STOP and rig.pair.current_a[0] == 0.0
    rig.cycle()
    assert sw() == SOD and rig.pair.current_a[0] == 0.0


def _enable_both(rig, torque=(0, 0)):
    rig.cycle([(SHUTDOWN, 0), (SHUTDOWN, 0)])
    rig.cycle([(ENABLE, torque[0]), (ENABLE, torque[1])])


def test_pdo_contents_and_scaling(rig):
    cfg = load_model(MODEL)
    kt = cfg.robot.motor.torque_constant_nm_per_a
    k_counts = cfg.robot.sensors.motor_counts_per_rev / (2 * math.pi)
    noise_pm = 5 * cfg.robot.sensors.current_noise_a * kt  # 5 sigma of current noise, N m
    rig.operational()
    rated_nm = [n.sdo[0x6076].raw * 1e-3 for n in rig.nodes]
    # before Operation enabled the target torque does nothing
    f = rig.cycle([(SHUTDOWN, 400), (SHUTDOWN, -400)])
    assert rig.pair.current_a == (0.0, 0.0)
    assert tpdo1(f[0x181])[0] == READY
    targets = (300, -150)
    _enable_both(rig, targets)
    moved = []
    for _ in range(30):
        f = rig.cycle([(ENABLE, targets[0]), (ENABLE, targets[1])])
        y = rig.pair.device.outputs
        for n, (cob1, cob2, yp, yv, yt) in enumerate(((0x181, 0x281, layout.Y_MR, layout.Y_DMR, layout.Y_TMR),
                                                       (0x182, 0x282, layout.Y_ML, layout.Y_DML, layout.Y_TML))):
            # motor current = per mille * rated torque / K_t, an independent computation
            expect_a = targets[n] / 1000 * rated_nm[n] / kt
            assert rig.pair.current_a[n] == pytest.approx(expect_a, rel=1e-9)
            # and the plant's motor torque over the step is the commanded share of rated torque
            assert y[yt] == pytest.approx(targets[n] / 1000 * rated_nm[n], rel=1e-9)
            sw, torque_pm = tpdo1(f[cob1])
            assert sw == OP_ENABLED | FOLLOWS
            # torque actual: measured current * K_t in per mille of rated (noise 0.02 A)
            assert abs(torque_pm - targets[n]) <= 1000 * noise_pm / rated_nm[n] + 0.5
            pos, vel = tpdo2(f[cob2])
            assert pos == round(y[yp] * k_counts)  # the plant's motor angle in counts
            assert vel == round(y[yv] * k_counts)
        moved.append(tpdo2(f[0x281])[0])
    assert moved[-1] != moved[0]  # the plant moved under the torque
    # the two drives share one plant: one step per SYNC (not one per drive)
    assert rig.pair.device.steps == rig.pair.syncs
    # max torque (0x6072, per mille) limits the target; statusword bit 11 internal limit active
    f = rig.cycle([(ENABLE, 30000), (ENABLE, 0)])
    limit_pm = rig.right.sdo[0x6072].raw
    assert rig.pair.current_a[0] == pytest.approx(limit_pm / 1000 * rated_nm[0] / kt)
    assert rig.pair.current_a[0] == pytest.approx(cfg.robot.motor.current_limit_a)
    f = rig.cycle([(ENABLE, 30000), (ENABLE, 0)])
    assert tpdo1(f[0x181])[0] == OP_ENABLED | FOLLOWS | LIMIT
    # mode 0 (no mode): Operation enabled but zero torque, bit 12 clear
    rig.right.sdo[0x6060].raw = 0
    f = rig.cycle([(ENABLE, 500), (ENABLE, 0)])
    assert rig.pair.current_a[0] == 0.0 and tpdo1(f[0x181])[0] == OP_ENABLED


def test_master_remapped_tpdo_is_sent(rig):
    r = rig.right
    r.tpdo.read()
    r.tpdo[3].clear()
    r.tpdo[3].add_variable(0x6061)
    r.tpdo[3].add_variable(0x603F)
    r.tpdo[3].cob_id = 0x381
    r.tpdo[3].trans_type = 2  # every second SYNC
    r.tpdo[3].enabled = True
    r.tpdo.save()
    r.sdo[0x6060].raw = 10
    r.nmt.state = "OPERATIONAL"
    rig.left.nmt.state = "OPERATIONAL"
    got = [0x381 in rig.cycle() for _ in range(4)]
    assert got == [False, True, False, True]
    assert rig.frames.since(0, 0x381)[-1] == struct.pack("<bH", 10, 0)


def test_overcurrent_fault_emcy_and_fault_reset(rig):
    rig.operational()
    _enable_both(rig, (200, 200))
    assert rig.pair.current_a[0] > 0
    mark = rig.frames.mark()
    rig.pair.right.inject_overcurrent()
    emcy = rig.frames.wait(0x81, mark)
    assert struct.unpack_from("<HB", emcy) == (0x2310, 0x03) and len(emcy) == 8
    f = rig.cycle([(ENABLE, 200), (ENABLE, 200)])
    assert tpdo1(f[0x181])[0] == FAULT and rig.pair.current_a[0] == 0.0
    assert rig.pair.current_a[1] > 0  # the other drive is not affected
    assert rig.right.sdo[0x603F].raw == 0x2310 and rig.right.sdo[0x1001].raw == 0x03
    assert rig.right.emcy.active and rig.right.emcy.active[-1].code == 0x2310
    # fault reset on the rising edge of bit 7: EMCY "no error", Switch on disabled
    mark = rig.frames.mark()
    f = rig.cycle([(FAULT_RESET, 200), (ENABLE, 200)])
    assert tpdo1(f[0x181])[0] == SOD
    assert struct.unpack_from("<HB", rig.frames.wait(0x81, mark)) == (0x0000, 0x00)
    assert rig.right.sdo[0x603F].raw == 0 and rig.right.sdo[0x1001].raw == 0 and not rig.right.emcy.active
    # a persistent cause: the reset is refused until the cause is cleared, then a new edge resets
    rig.pair.right.inject_overcurrent(persistent=True)
    for cw in (0, FAULT_RESET):
        f = rig.cycle([(cw, 0), (ENABLE, 0)])
    assert tpdo1(f[0x181])[0] == FAULT
    rig.pair.right.clear_fault()
    f = rig.cycle([(FAULT_RESET, 0), (ENABLE, 0)])  # bit 7 still high: no edge
    assert tpdo1(f[0x181])[0] == FAULT
    for cw in (0, FAULT_RESET):
        f = rig.cycle([(cw, 0), (ENABLE, 0)])
    assert tpdo1(f[0x181])[0] == SOD


def test_heartbeat_stop(rig):
    r = rig.right
    r.sdo[0x1017].raw = 20
    assert r.nmt.wait_for_heartbeat(1.0) == "PRE-OPERATIONAL"
    rig.pair.right.stop_heartbeat()
    time.sleep(0.1)  # python-can's cyclic task may send once more after stop() (it is not joined)
    mark = rig.fence()  # every frame sent before this point has arrived
    time.sleep(0.2)  # ten periods
    assert not rig.frames.since(mark, 0x701)
    r.sdo[0x1017].raw = 20  # a new producer time does not restart it
    mark = rig.fence()
    time.sleep(0.2)
    assert not rig.frames.since(mark, 0x701)
    rig.left.sdo[0x1017].raw = 20
    assert rig.left.nmt.wait_for_heartbeat(1.0) == "PRE-OPERATIONAL"  # the other node still beats
    rig.pair.right.resume_heartbeat()
    assert r.nmt.wait_for_heartbeat(1.0) == "PRE-OPERATIONAL"


def test_dropped_pdos(rig):
    rig.operational()
    rig.pair.right.drop_pdos(3)
    seen = [(0x181 in f, 0x281 in f, 0x182 in f) for f in (rig.cycle() for _ in range(5))]
    assert seen == [(False, False, True)] * 3 + [(True, True, True)] * 2
    rig.pair.right.drop_pdos()  # until resumed
    assert all(0x181 not in rig.cycle() for _ in range(4))
    rig.pair.right.resume_pdos()
    assert 0x181 in rig.cycle()


def test_wrong_sdo_answer(rig):
    r = rig.right
    true_rated = r.sdo[0x6076].raw
    rig.pair.right.inject_sdo_fault(0x6076, abort_code=0x06090030)
    with pytest.raises(SdoAbortedError) as e:
        r.sdo[0x6076].raw
    assert e.value.code == 0x06090030
    rig.pair.right.inject_sdo_fault(0x608F, 1, value=4096)
    assert r.sdo[0x608F][1].raw == 4096
    assert rig.left.sdo[0x608F][1].raw == 1000 and rig.left.sdo[0x6076].raw == true_rated
    rig.pair.right.clear_sdo_faults()
    assert r.sdo[0x6076].raw == true_rated and r.sdo[0x608F][1].raw == 1000


def test_overcurrent_trip_from_the_plant_current():
    """A current above the trip level (here 3 A against 2.5 A) faults the drive after that step:
    EMCY 0x2310, Fault in the next TPDO, zero current from the next SYNC on."""
    rig = Rig(overcurrent_trip_a=2.5)
    try:
        rig.operational()
        _enable_both(rig, (200, 0))  # 2 A: below the trip
        f = rig.cycle([(ENABLE, 200), (ENABLE, 0)])
        assert tpdo1(f[0x181])[0] == OP_ENABLED | FOLLOWS and 0x81 not in f
        f = rig.cycle([(ENABLE, 300), (ENABLE, 0)])  # 3 A over this step: trips after it
        assert rig.pair.current_a[0] == pytest.approx(3.0)
        assert struct.unpack_from("<HB", f[0x81]) == (0x2310, 0x03)
        assert tpdo1(f[0x181])[0] == FAULT
        rig.cycle([(ENABLE, 300), (ENABLE, 0)])
        assert rig.pair.current_a[0] == 0.0
    finally:
        rig.close()


def test_reset_node_keeps_actuals_and_a_persistent_fault(rig):
    rig.operational()
    _enable_both(rig, (500, 500))
    for _ in range(20):
        f = rig.cycle([(ENABLE, 500), (ENABLE, 500)])
    pos = tpdo2(f[0x281])[0]
    assert pos != 0 and rig.right.sdo[0x6064].raw == pos
    rig.pair.right.inject_overcurrent(persistent=True)
    mark = rig.frames.mark()
    rig.right.nmt.send_command(0x81)
    rig.frames.wait(0x701, mark)
    assert struct.unpack_from("<HB", rig.frames.wait(0x81, mark)) == (0x2310, 0x03)  # again
    assert rig.right.sdo[0x6064].raw == pos  # the encoder kept its count
    assert rig.right.sdo[0x6041].raw == FAULT and rig.right.sdo[0x603F].raw == 0x2310
    assert rig.right.sdo[0x1001].raw == 0x03
    rig.pair.right.clear_fault()
    mark = rig.frames.mark()
    rig.right.nmt.send_command(0x81)
    rig.frames.wait(0x701, mark)
    assert rig.right.sdo[0x6041].raw == SOD and rig.right.sdo[0x603F].raw == 0


def test_canopen_402_profile_master_drives_it():
    """canopen's own CiA 402 master (BaseNode402: states from the statusword TPDO, commands in the
    periodic controlword RPDO) walks the drive to Operation enabled in cst, sees a fault, resets
    it, and quick-stops it (Quick stop active, then Switch on disabled)."""
    from canopen.profiles.p402 import BaseNode402

    old = sys.getswitchinterval()
    sys.setswitchinterval(2e-4)
    channel = f"cia402-{uuid.uuid4().hex[:8]}"
    net = canopen.Network()
    net.NOTIFIER_CYCLE = 0.1
    net.connect(interface="virtual", channel=channel)
    pair = SimulatedDrivePair(channel, model=MODEL).start()
    try:
        node = BaseNode402(1, CIA402_EDS)
        net.add_node(node)

        def until(state: str, timeout_s: float = 2.0) -> bool:
            """The statusword TPDOs reach ``state`` (a TPDO sent before the change may still be
            on its way when the wait starts)."""
            end = time.monotonic() + timeout_s
            while time.monotonic() < end:
                node.check_statusword()
                if node.state == state:
                    return True
            return False
        for name, t in (("TIMEOUT_SWITCH_STATE_FINAL", 4.0), ("TIMEOUT_SWITCH_STATE_SINGLE", 2.0),
                        ("TIMEOUT_CHECK_TPDO", 1.0), ("TIMEOUT_SWITCH_OP_MODE", 2.0)):
            setattr(node, name, t)  # generous under load; the drive answers within one SYNC
        node.nmt.state = "OPERATIONAL"
        node.setup_402_state_machine()
        assert node.is_op_mode_supported("CYCLIC SYNCHRONOUS TORQUE")
        node.op_mode = "CYCLIC SYNCHRONOUS TORQUE"
        net.sync.start(0.005)
        node.rpdo[1]["Target torque"].raw = 100
        node.rpdo[1].start(0.005)
        node.check_statusword()
        node.state = "OPERATION ENABLED"
        assert node.statusword == OP_ENABLED | FOLLOWS
        n = pair.syncs
        assert pair.wait_syncs(n + 2)
        assert pair.current_a[0] == pytest.approx(0.1 * pair.right.rated_torque_nm / pair.right.kt)
        pair.right.inject_overcurrent()
        assert until("FAULT") and node.is_faulted()
        node.reset_from_fault()  # canopen waits TIMEOUT_RESET_FAULT (0.4 s), then the fault reset edge
        assert node.state == "OPERATION ENABLED"
        node.state = "QUICK STOP ACTIVE"
        assert pair.current_a[0] == 0.0
        assert until("SWITCH ON DISABLED")
    finally:
        net.sync.stop()
        pair.close()
        net.disconnect()
        sys.setswitchinterval(old)
