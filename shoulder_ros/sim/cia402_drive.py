"""A simulated CiA 402 torque drive pair on a CANopen bus, backed by the shoulder plant (no rclpy).

Contract (what the ``canopen`` backend can rely on): each motor is one CANopen node (default node ids
1 = motor_right, 2 = motor_left) with the object dictionary of the shipped EDS
``msg_config/canopen/cia402_torque_drive.eds`` (device type 0x00020192, a CiA 402 drive). It boots
(boot-up message 0x700+id) to NMT PRE-OPERATIONAL with the CiA 402 state *Switch on disabled*;
answers SDO on 0x600+id / 0x580+id; produces heartbeat on 0x700+id at 0x1017 ms (0 = off, the
default); obeys NMT start / stop / pre-operational / reset node / reset communication (a reset
sends the boot-up again and returns the object dictionary to the EDS values: application objects
too on reset node, the communication objects 0x1000-0x1FFF on reset communication). PDOs run only
in NMT OPERATIONAL. Default mapping (the EDS): RPDO1 (0x200+id) = 0x6040 controlword (u16) +
0x6071 target torque (i16, per mille of 0x6076 motor rated torque, mN m); TPDO1 (0x180+id) =
0x6041 statusword (u16) + 0x6077 torque actual (i16, per mille of rated); TPDO2 (0x280+id) = 0x6064
position actual (i32, encoder counts, 0x608F increments per motor revolution) + 0x606C velocity
actual (i32, counts/s); transmission type 1 (synchronous, every SYNC) for all; the master may remap
by SDO in PRE-OPERATIONAL (the drive re-reads its PDO configuration on NMT start). The cycle is
driven by SYNC (COB-ID 0x1005, default 0x80): on each SYNC the drive pair latches the latest RPDO
of each drive, runs ONE plant step of ``dt_s`` under the resulting motor currents and then sends
each drive's TPDOs with the measurement at the end of that step (so a set-point sent before SYNC k
is seen in the TPDOs that follow SYNC k, as the emulator's lockstep: one write, one step, one
sample). Motor current = target torque / 1000 * rated torque (N m) / K_t, limited by 0x6072 max
torque (per mille); torque acts only in *Operation enabled* with 0x6060 modes of operation = 10
(cyclic synchronous torque, the one mode 0x6502 advertises); in every other state, mode or NMT
state the drive's current is zero. Faults: an EMCY (0x80+id) with the CiA 402 error code (0x603F,
e.g. 0x2310 over-current) and 0x1001 error register, the state *Fault* (statusword bit 3), zero
torque; a rising edge of controlword bit 7 resets it (EMCY 0x0000 sent) when the cause is gone.

Objects (the EDS; units): 0x1000 device type, 0x1001 error register, 0x1005 COB-ID SYNC, 0x1006
cycle period (us, set to the plant step), 0x1014 COB-ID EMCY, 0x1017 producer heartbeat (ms), 0x1018
identity, 0x1200 SDO server, 0x1400-0x1403 / 0x1600-0x1603 RPDO, 0x1800-0x1803 / 0x1A00-0x1A03 TPDO,
0x603F error code, 0x6040 controlword, 0x6041 statusword, 0x605A quick stop option code (0-4, the
EDS default 2: zero torque over the next cycle, its TPDOs show Quick stop active, then Switch on
disabled at the SYNC after; 5-8: stay in Quick stop active), 0x6060 / 0x6061
modes of operation (/ display; 0 or 10, others aborted with 0x06090030), 0x6064 position actual
(counts), 0x606C velocity actual (counts/s), 0x6071 target torque, 0x6072 max torque, 0x6077 torque
actual (per mille of 0x6076), 0x6075 motor rated current (mA), 0x6076 motor rated torque (mN m;
0x6076 / 0x6075 = K_t in N m/A), 0x6078 current actual (per mille of 0x6075), 0x608F position
encoder resolution (increments : motor revolutions), 0x6091 gear ratio (1:1, positions are motor
shaft), 0x6502 supported drive modes (bit 9 = cst). Statuswords this drive sends: Switch on
disabled 0x0250, Ready to switch on 0x0231, Switched on 0x0233, Operation enabled 0x0237 (| 0x1000
while the torque acts in cst, | 0x0800 while 0x6072 clips the target), Quick stop active 0x0217,
Fault 0x0218.

Use (master side, e.g. a test or the ``canopen`` backend): ``pair = SimulatedDrivePair("can0sim",
model="full", node_ids=(1, 2)).start()`` opens its own python-can ``virtual`` bus on that channel
(the master connects ``canopen.Network().connect(interface="virtual", channel="can0sim")``), or
``SimulatedDrivePair(network=net)`` joins a connected drive-side network (the master needs a bus
of its own on the channel: a python-can bus does not receive its own frames); ``pair.close()``. ``pair.right`` /
``pair.left`` (:class:`SimulatedCiA402Drive`) carry the fault injection: ``inject_overcurrent(
persistent=False)`` / ``inject_fault(code, register)``, ``clear_fault()``, ``stop_heartbeat()`` /
``resume_heartbeat()``, ``drop_pdos(n_syncs=-1)`` / ``resume_pdos()``, ``inject_sdo_fault(index,
subindex, abort_code=... | value=...)`` / ``clear_sdo_faults()``; ``SimulatedDrivePair(...,
overcurrent_trip_a=...)`` faults a drive whose plant current exceeds it. ``pair.device`` is the
plant (:class:`~shoulder_ros.sim.device.SimulatedDevice`), ``pair.current_a`` the currents held
over the last step, ``pair.syncs`` / ``pair.wait_syncs(n)`` the SYNCs processed. The plant's time
advances only by SYNC (one ``dt_s`` each, no step dropped): the bus master is the clock.
"""
from __future__ import annotations

import enum
import logging
import math
import os
import threading
from dataclasses import dataclass
from typing import Any, Sequence

import canopen
from canopen.sdo import SdoAbortedError

from shoulder_ros.model import layout
from shoulder_ros.model.parameters import config_dir

from .device import SimulatedDevice

__all__ = [
    "CIA402_EDS", "Cia402State", "SimulatedCiA402Drive", "SimulatedDrivePair", "DriveMeasurement",
    "decode_command", "statusword_of", "state_of_statusword", "MODE_CST", "EMCY_OVER_CURRENT",
    "default_eds_path",
]

logger = logging.getLogger(__name__)

MODE_CST = 10  #: 0x6060 modes of operation: cyclic synchronous torque
SUPPORTED_MODES = (0, MODE_CST)  #: 0 = no mode (the drive then gives zero torque)
EMCY_OVER_CURRENT = 0x2310  #: CiA 402 error code "continuous over-current"
ERR_REG_GENERIC, ERR_REG_CURRENT = 0x01, 0x02  #: 0x1001 error register bits
ABORT_VALUE_RANGE = 0x06090030  #: SDO abort: value range of parameter exceeded
ABORT_GENERAL = 0x08000000  #: SDO abort: general error
COMM_RANGE = range(0x1000, 0x2000)  #: communication profile objects (reset by "reset communication")


def default_eds_path() -> str:
    """Path of the shipped EDS ``msg_config/canopen/cia402_torque_drive.eds``."""
    return os.path.join(config_dir(), "canopen", "cia402_torque_drive.eds")


CIA402_EDS = default_eds_path()


class Cia402State(enum.Enum):
    """The CiA 402 power state machine's states; the value is the statusword pattern (bits 0-3, 5, 6)."""

    NOT_READY_TO_SWITCH_ON = 0x0000
    SWITCH_ON_DISABLED = 0x0040
    READY_TO_SWITCH_ON = 0x0021
    SWITCHED_ON = 0x0023
    OPERATION_ENABLED = 0x0027
    QUICK_STOP_ACTIVE = 0x0007
    FAULT_REACTION_ACTIVE = 0x000F
    FAULT = 0x0008


SW_VOLTAGE_ENABLED = 1 << 4
SW_WARNING = 1 << 7
SW_REMOTE = 1 << 9
SW_INTERNAL_LIMIT = 1 << 11
SW_FOLLOWS_COMMAND = 1 << 12  #: csp/csv/cst: the drive follows the command value
CW_FAULT_RESET = 1 << 7
CW_HALT = 1 << 8


def statusword_of(state: Cia402State, *, follows_command: bool = False, limit_active: bool = False) -> int:
    """The statusword of ``state`` as this drive reports it: the CiA 402 pattern, voltage enabled
    (bit 4) in every state after initialisation, remote (bit 9), internal limit (bit 11) when the
    target torque was clipped, and bit 12 (cst: drive follows the command value) when torque acts."""
    sw = state.value
    if state is not Cia402State.NOT_READY_TO_SWITCH_ON:
        sw |= SW_VOLTAGE_ENABLED | SW_REMOTE
    if limit_active:
        sw |= SW_INTERNAL_LIMIT
    if follows_command:
        sw |= SW_FOLLOWS_COMMAND
    return sw


def state_of_statusword(sw: int) -> Cia402State:
    """Decode a statusword per CiA 402 (masks 0x4F / 0x6F), the master's view."""
    for state in Cia402State:
        mask = 0x4F if state in (Cia402State.NOT_READY_TO_SWITCH_ON, Cia402State.SWITCH_ON_DISABLED,
                                 Cia402State.FAULT_REACTION_ACTIVE, Cia402State.FAULT) else 0x6F
        if sw & mask == state.value & mask:
            return state
    raise ValueError(f"statusword 0x{sw:04X} is no CiA 402 state")


def decode_command(cw: int) -> str:
    """The device-control command of controlword bits 0-3 (fault reset, bit 7, is an edge handled
    apart): ``disable_voltage`` (xx0x), ``quick_stop`` (x01x), ``shutdown`` (x110), ``switch_on``
    (0111, also "disable operation"), ``enable_operation`` (1111)."""
    if not cw & 0x02:
        return "disable_voltage"
    if not cw & 0x04:
        return "quick_stop"
    if not cw & 0x01:
        return "shutdown"
    if not cw & 0x08:
        return "switch_on"
    return "enable_operation"


@dataclass(frozen=True)
class DriveMeasurement:
    """What one drive measures after a plant step: motor position (encoder counts), velocity
    (counts/s, rounded), and the measured motor current (A)."""

    position_counts: int
    velocity_counts_s: int
    current_a: float


S = Cia402State


class SimulatedCiA402Drive:
    """One CiA 402 torque drive as a canopen :class:`canopen.LocalNode` (see the module docstring).

    The drive does not step any plant: :class:`SimulatedDrivePair` owns the plant and calls
    :meth:`current_command_a` before, and :meth:`publish` after, each SYNC's plant step.

    Args:
        node_id: CANopen node id (1-127).
        torque_constant_nm_per_a: the motor's K_t (N m/A), the drive's current-to-torque scale.
        counts_per_rev: encoder increments per motor revolution (0x608F:1).
        rated_current_a: the motor rated current (A, 0x6075); rated torque 0x6076 = K_t * it.
        current_limit_a: the amplifier's peak current (A); 0x6072 max torque defaults to it.
        dt_s: the cycle (s) written to 0x1006 communication cycle period (us).
        eds_path: the object dictionary (default: the shipped EDS).
        lock: shared with the drive pair (SYNC processing, SDO callbacks, fault injection).
    """

    def __init__(self, node_id: int, *, torque_constant_nm_per_a: float, counts_per_rev: float,
                 rated_current_a: float = 10.0, current_limit_a: float = 20.0, dt_s: float = 1e-3,
                 eds_path: str | None = None, lock: threading.RLock | None = None) -> None:
        if not 1 <= int(node_id) <= 127:
            raise ValueError(f"node id must be 1..127, got {node_id}")
        self.node_id = int(node_id)
        self.kt = float(torque_constant_nm_per_a)
        self.counts_per_rev = float(counts_per_rev)
        self.lock = lock or threading.RLock()
        self.eds_path = eds_path or CIA402_EDS
        self.node = canopen.LocalNode(self.node_id, canopen.import_od(self.eds_path, self.node_id))
        self._od_vars: dict[tuple[int, int], Any] = {}
        od = self.node.object_dictionary
        # the drive's factory parameters (as a DCF would set them): they survive NMT resets
        rated_torque_mnm = round(self.kt * rated_current_a * 1e3)
        od[0x6075].value = round(rated_current_a * 1e3)
        od[0x6076].value = rated_torque_mnm
        od[0x6072].value = min(0xFFFF, round(current_limit_a / rated_current_a * 1e3))
        od[0x608F][1].value = round(self.counts_per_rev)
        od[0x608F][2].value = 1
        od[0x1006].value = round(dt_s * 1e6)
        self.state = S.NOT_READY_TO_SWITCH_ON
        self._cw = 0
        self._qs_cycles = 0  # SYNCs since Quick stop active was entered
        self._limit_active = False
        self._torque_acts = False
        self._fault_cause: int | None = None  # the active fault's error code
        self._fault_persistent = False
        self._fault_register = 0
        self._last: DriveMeasurement | None = None
        self._pending_rpdo: list[Any] = []
        self._tpdo_count: dict[int, int] = {}
        self._tx_plan: list[tuple[int, Any, int, list[tuple[int, int]] | None]] = []
        self._nmt_prev = 0
        # fault injection
        self.drop_tpdos = 0  # SYNCs whose TPDOs are not sent (-1: until cleared)
        self.heartbeat_stopped = False
        self._sdo_faults: dict[tuple[int, int], tuple[int | None, int | None]] = {}
        self._internal_read = False
        self.tpdos_sent = 0
        self.tpdos_dropped = 0
        self.node.add_read_callback(self._on_sdo_read)
        self.node.add_write_callback(self._on_write)

    # --- bus ---------------------------------------------------------------------------------------
    def attach(self, network: canopen.Network) -> None:
        """Put the node on ``network`` (SDO server, NMT slave, EMCY producer, RPDO reception)."""
        network.add_node(self.node)  # LocalNode.associate_network subscribes SDO and NMT
        network.unsubscribe(self.node.sdo.rx_cobid, self.node.sdo.on_request)
        network.subscribe(self.node.sdo.rx_cobid, self._on_sdo_request)  # silent when STOPPED
        network.subscribe(0, self._on_nmt)
        for m in self.node.rpdo.map.values():
            m.add_callback(self._on_rpdo)

    def boot(self) -> None:
        """Power-on / reset: boot-up message, NMT PRE-OPERATIONAL, state Switch on disabled."""
        with self.lock:
            self.node.nmt.stop_heartbeat()
            self.state = S.NOT_READY_TO_SWITCH_ON
            self._cw = 0
            self._pending_rpdo.clear()
            self._store_status()
            if not self._fault_persistent:
                self._fault_cause = None
            self._store(0x603F, 0, self._fault_cause or 0)
            self._store(0x1001, 0, 0 if self._fault_cause is None else self._fault_register)
            if self._last is not None:  # the actual values survive a reset (the encoder keeps counting)
                self.publish(self._last, transmit=False)
            self._internal_read = True  # NmtSlave reads 0x1017 through the SDO server's view
            try:
                self.node.nmt.send_command(0x81)  # INITIALISING: sends the boot-up message
                self.node.nmt.send_command(0x80)  # PRE-OPERATIONAL: starts the heartbeat (0x1017)
            finally:
                self._internal_read = False
            self._nmt_prev = self.node.nmt._state
            if self.heartbeat_stopped:
                self.node.nmt.stop_heartbeat()
            self.state = S.FAULT if self._fault_cause is not None else S.SWITCH_ON_DISABLED  # transition 1
            self._store_status()
            if self._fault_cause is not None:  # the cause outlived the reset: announced again
                self.node.emcy.send(self._fault_cause, self._fault_register)

    @property
    def nmt_state(self) -> str:
        """The NMT state (canopen's names: 'PRE-OPERATIONAL', 'OPERATIONAL', 'STOPPED', ...)."""
        return self.node.nmt.state

    def _on_sdo_request(self, can_id: int, data: bytearray, timestamp: float) -> None:
        if self.node.nmt.state != "STOPPED":
            self.node.sdo.on_request(can_id, data, timestamp)

    def _on_nmt(self, can_id: int, data: bytearray, timestamp: float) -> None:
        """After canopen's NmtSlave took the command: resets, PDO (re)configuration on start."""
        if len(data) < 2 or data[1] not in (0, self.node_id):
            return
        cmd = data[0]
        with self.lock:
            if cmd in (0x81, 0x82):
                if cmd == 0x81:  # reset node: the whole dictionary back to its parameter values
                    self.node.data_store.clear()
                else:  # reset communication: 0x1000-0x1FFF
                    for index in [i for i in self.node.data_store if i in COMM_RANGE]:
                        del self.node.data_store[index]
                self.boot()
                return
            now = self.node.nmt._state
            prev, self._nmt_prev = self._nmt_prev, now
            if now == 5 and prev != 5:
                self._configure_pdos()
            elif prev == 5 and now != 5:
                self._pending_rpdo.clear()
                if self.state is S.OPERATION_ENABLED:  # communication lost: quick stop, zero torque
                    self.state = S.QUICK_STOP_ACTIVE
                    self._qs_cycles = 0
                    self._store_status()

    def _configure_pdos(self) -> None:
        """Read the PDO communication and mapping objects as they are now (the master's SDO
        configuration or the EDS defaults)."""
        net = self.node.network
        for m in self.node.rpdo.map.values():
            if m.enabled and m.cob_id:
                try:
                    net.unsubscribe(m.cob_id, m.on_message)
                except (KeyError, ValueError):
                    pass
        self._internal_read = True
        try:
            self.node.rpdo.read(from_od=False)
            self.node.tpdo.read(from_od=False)
        finally:
            self._internal_read = False
        for m in self.node.tpdo.map.values():  # the drive sends its TPDOs, it does not receive them
            if m.enabled and m.cob_id:
                try:
                    net.unsubscribe(m.cob_id, m.on_message)
                except (KeyError, ValueError):
                    pass
        self._tpdo_count = {}
        # the synchronous TPDOs: (number, map, trans type, byte-aligned [(index, subindex)] or None)
        self._tx_plan = []
        for no, pdo in self.node.tpdo.map.items():
            if pdo.enabled and pdo.trans_type is not None and 1 <= pdo.trans_type <= 240:
                vars_ = [v for v in pdo.map if v.length]
                aligned = all(v.length % 8 == 0 and v.offset % 8 == 0 and v.length == len(v.od) for v in vars_)
                self._tx_plan.append((no, pdo, pdo.trans_type,
                                      [(v.index, v.subindex) for v in vars_] if aligned else None))

    def _on_rpdo(self, pdo_map: Any) -> None:
        if self.node.nmt.state != "OPERATIONAL":
            return
        with self.lock:
            if pdo_map.trans_type is not None and pdo_map.trans_type <= 240:
                if pdo_map not in self._pending_rpdo:
                    self._pending_rpdo.append(pdo_map)
            else:
                self._apply_rpdo(pdo_map, bytes(pdo_map.data))

    def _apply_rpdo(self, pdo_map: Any, data: bytes) -> None:
        """Write the RPDO's mapped objects into the dictionary (as an SDO download would)."""
        for var in pdo_map.map:
            if not var.length:
                continue
            start = var.offset // 8
            chunk = data[start:start + var.length // 8]
            try:
                self.node.set_data(var.index, var.subindex, chunk)
            except SdoAbortedError as exc:
                logger.warning("node %d: RPDO value for 0x%04X rejected (%s)", self.node_id, var.index, exc)

    # --- object dictionary -------------------------------------------------------------------------
    def _od_var(self, index: int, subindex: int = 0):
        key = (index, subindex)
        var = self._od_vars.get(key)
        if var is None:
            obj = self.node.object_dictionary[index]
            var = obj if isinstance(obj, canopen.objectdictionary.ODVariable) else obj[subindex]
            self._od_vars[key] = var
        return var

    def _store(self, index: int, subindex: int, value: int) -> None:
        """Set an object's value without the write callbacks (the drive's own process data)."""
        self.node.data_store.setdefault(index, {})[subindex] = self._od_var(index, subindex).encode_raw(value)

    def read_od(self, index: int, subindex: int = 0) -> int:
        """The object's current value as the drive holds it (no SDO, no injected SDO fault)."""
        obj = self._od_var(index, subindex)
        try:
            return obj.decode_raw(self.node.data_store[index][subindex])
        except KeyError:
            return obj.value if obj.value is not None else obj.default

    def _store_status(self) -> None:
        self._store(0x6041, 0, self.statusword)

    @property
    def statusword(self) -> int:
        """The statusword (0x6041) of the present state."""
        return statusword_of(self.state, follows_command=self._torque_acts, limit_active=self._limit_active)

    def _on_sdo_read(self, index: int, subindex: int, od: Any) -> int | None:
        """Read callback: an injected wrong SDO answer (abort or wrong value)."""
        if self._internal_read:
            return None
        fault = self._sdo_faults.get((index, subindex))
        if fault is None:
            return None
        abort_code, value = fault
        if abort_code is not None:
            raise SdoAbortedError(abort_code)
        return value

    def _on_write(self, index: int, subindex: int, od: Any, data: bytes) -> None:
        """Write callback (SDO download or RPDO): controlword drives the state machine, modes of
        operation are checked, a heartbeat stop injection outlasts a new 0x1017."""
        with self.lock:
            if index == 0x6040:
                self._on_controlword(od.decode_raw(data))
            elif index == 0x6060:
                mode = od.decode_raw(data)
                if mode not in SUPPORTED_MODES:
                    raise SdoAbortedError(ABORT_VALUE_RANGE)
                self._store(0x6061, 0, mode)
            elif index == 0x1017 and self.heartbeat_stopped:
                # canopen's NmtSlave.on_write (registered first) has just restarted it
                self.node.nmt.stop_heartbeat()

    # --- CiA 402 state machine ---------------------------------------------------------------------
    def _on_controlword(self, cw: int) -> None:
        prev, self._cw = self._cw, int(cw)
        st = self.state
        if st is S.FAULT:
            if cw & CW_FAULT_RESET and not prev & CW_FAULT_RESET:  # transition 15 on the rising edge
                if self._fault_cause is None or not self._fault_persistent:
                    self._fault_cause = None
                    self._fault_persistent = False
                    self._store(0x603F, 0, 0)
                    self._store(0x1001, 0, 0)
                    self.node.emcy.reset(0)
                    self.state = S.SWITCH_ON_DISABLED
            self._store_status()
            return
        if st in (S.NOT_READY_TO_SWITCH_ON, S.FAULT_REACTION_ACTIVE):
            return
        cmd = decode_command(cw)
        if st is S.SWITCH_ON_DISABLED:
            if cmd == "shutdown":
                st = S.READY_TO_SWITCH_ON  # 2
        elif st is S.READY_TO_SWITCH_ON:
            if cmd == "switch_on":
                st = S.SWITCHED_ON  # 3
            elif cmd == "enable_operation":
                st = S.OPERATION_ENABLED  # 3 then 4
            elif cmd in ("disable_voltage", "quick_stop"):
                st = S.SWITCH_ON_DISABLED  # 7
        elif st is S.SWITCHED_ON:
            if cmd == "enable_operation":
                st = S.OPERATION_ENABLED  # 4
            elif cmd == "shutdown":
                st = S.READY_TO_SWITCH_ON  # 6
            elif cmd in ("disable_voltage", "quick_stop"):
                st = S.SWITCH_ON_DISABLED  # 10
        elif st is S.OPERATION_ENABLED:
            if cmd == "switch_on":
                st = S.SWITCHED_ON  # 5
            elif cmd == "shutdown":
                st = S.READY_TO_SWITCH_ON  # 8
            elif cmd == "disable_voltage":
                st = S.SWITCH_ON_DISABLED  # 9
            elif cmd == "quick_stop":
                st = S.QUICK_STOP_ACTIVE  # 11
                self._qs_cycles = 0
        elif st is S.QUICK_STOP_ACTIVE:
            if cmd == "disable_voltage":
                st = S.SWITCH_ON_DISABLED  # 12
            elif cmd == "enable_operation" and self.read_od(0x605A) in (5, 6, 7, 8):
                st = S.OPERATION_ENABLED  # 16
        if st is not S.OPERATION_ENABLED:
            self._torque_acts = False
        self.state = st
        self._store_status()

    # --- faults ------------------------------------------------------------------------------------
    def inject_fault(self, code: int = EMCY_OVER_CURRENT, register: int = ERR_REG_GENERIC | ERR_REG_CURRENT,
                     *, persistent: bool = False) -> None:
        """A drive fault now: fault reaction (zero torque), state Fault, 0x603F = ``code``, 0x1001 =
        ``register``, an EMCY (0x80+id) with both. ``persistent``: the cause stays, a fault reset
        is refused until :meth:`clear_fault`."""
        with self.lock:
            self._fault_cause = int(code)
            self._fault_persistent = bool(persistent)
            self._fault_register = int(register)
            self.state = S.FAULT_REACTION_ACTIVE  # 13: the reaction is zero torque, done at once
            self._torque_acts = False
            self._store(0x603F, 0, int(code))
            self._store(0x1001, 0, int(register))
            self.node.emcy.send(int(code), int(register))
            self.state = S.FAULT  # 14
            self._store_status()

    def inject_overcurrent(self, *, persistent: bool = False) -> None:
        """:meth:`inject_fault` with the CiA 402 over-current code 0x2310 and error register
        generic + current (0x03)."""
        self.inject_fault(EMCY_OVER_CURRENT, ERR_REG_GENERIC | ERR_REG_CURRENT, persistent=persistent)

    def clear_fault(self) -> None:
        """The persistent fault's cause is gone (a fault reset now succeeds)."""
        with self.lock:
            self._fault_persistent = False

    @property
    def fault_code(self) -> int:
        """0x603F error code (0 = none)."""
        return int(self.read_od(0x603F))

    def stop_heartbeat(self) -> None:
        """Fault injection: the heartbeat producer stops (also across 0x1017 writes and resets)."""
        with self.lock:
            self.heartbeat_stopped = True
            self.node.nmt.stop_heartbeat()

    def resume_heartbeat(self) -> None:
        """Undo :meth:`stop_heartbeat`: heartbeat at 0x1017 again."""
        with self.lock:
            self.heartbeat_stopped = False
            self.node.nmt.start_heartbeat(int(self.read_od(0x1017)))

    def drop_pdos(self, n_syncs: int = -1) -> None:
        """Fault injection: send no TPDO on the next ``n_syncs`` SYNCs (-1: until :meth:`resume_pdos`)."""
        with self.lock:
            self.drop_tpdos = int(n_syncs)

    def resume_pdos(self) -> None:
        with self.lock:
            self.drop_tpdos = 0

    def inject_sdo_fault(self, index: int, subindex: int = 0, *, abort_code: int | None = None,
                         value: int | None = None) -> None:
        """Fault injection: an SDO upload of ``index:subindex`` answers with ``abort_code`` (an SDO
        abort) or, when only ``value`` is given, that wrong value; the drive itself keeps using the
        true one."""
        if abort_code is None and value is None:
            abort_code = ABORT_GENERAL
        with self.lock:
            self._sdo_faults[(int(index), int(subindex))] = (abort_code, value)

    def clear_sdo_faults(self) -> None:
        with self.lock:
            self._sdo_faults.clear()

    # --- the cycle ---------------------------------------------------------------------------------
    @property
    def rated_torque_nm(self) -> float:
        """0x6076 motor rated torque (N m)."""
        return self.read_od(0x6076) * 1e-3

    def latch_rpdos(self) -> None:
        """SYNC: the synchronous RPDOs received since the last SYNC act now."""
        maps, self._pending_rpdo = self._pending_rpdo, []
        for m in maps:
            self._apply_rpdo(m, bytes(m.data))

    def current_command_a(self) -> float:
        """SYNC: the motor current (A) the drive applies over the coming cycle: target torque
        (per mille of 0x6076) limited by 0x6072, divided by K_t; zero unless Operation enabled
        in cst, NMT OPERATIONAL and no halt. Quick stop active ends (option codes 0-4) here."""
        if self.state is S.QUICK_STOP_ACTIVE and self.read_od(0x605A) in (0, 1, 2, 3, 4):
            if self._qs_cycles >= 1:  # one cycle at zero torque (visible in its TPDOs), then 12
                self.state = S.SWITCH_ON_DISABLED
            self._qs_cycles += 1
        self._torque_acts = (self.state is S.OPERATION_ENABLED and self.read_od(0x6061) == MODE_CST
                             and self.node.nmt.state == "OPERATIONAL" and not self._cw & CW_HALT)
        self._limit_active = False
        if not self._torque_acts:
            return 0.0
        target = int(self.read_od(0x6071))
        limit = int(self.read_od(0x6072))
        if abs(target) > limit:
            target = limit if target > 0 else -limit
            self._limit_active = True
        return target * 1e-3 * self.rated_torque_nm / self.kt

    def publish(self, m: DriveMeasurement, transmit: bool = True) -> None:
        """SYNC, after the plant step: actual values into the dictionary, then (``transmit``) the
        synchronous TPDOs due on this SYNC (none while NMT is not OPERATIONAL or PDOs are dropped)."""
        self._last = m
        rated = self.rated_torque_nm
        self._store(0x6064, 0, _clip(m.position_counts, 32))
        self._store(0x606C, 0, _clip(m.velocity_counts_s, 32))
        self._store(0x6077, 0, _clip(round(m.current_a * self.kt / rated * 1e3) if rated > 0 else 0, 16))
        self._store(0x6078, 0, _clip(round(m.current_a / (self.read_od(0x6075) * 1e-3) * 1e3), 16))
        self._store_status()
        if not transmit or self.node.nmt.state != "OPERATIONAL":
            return
        if self.drop_tpdos:
            if self.drop_tpdos > 0:
                self.drop_tpdos -= 1
            self.tpdos_dropped += 1
            return
        net = self.node.network
        for no, pdo, trans_type, fields in self._tx_plan:
            k = self._tpdo_count.get(no, 0) + 1
            self._tpdo_count[no] = k
            if k % trans_type:
                continue
            if fields is not None:  # byte-aligned mapping: the frame is the objects' bytes in order
                net.send_message(pdo.cob_id, b"".join([self.read_od_bytes(i, s) for i, s in fields]))
            else:
                for var in pdo.map:
                    if var.length:
                        var.set_data(self.read_od_bytes(var.index, var.subindex))
                pdo.transmit()
            self.tpdos_sent += 1

    def read_od_bytes(self, index: int, subindex: int = 0) -> bytes:
        """:meth:`read_od` encoded as on the bus."""
        try:
            return self.node.data_store[index][subindex]
        except KeyError:
            return self._od_var(index, subindex).encode_raw(self.read_od(index, subindex))


def _clip(v: int, bits: int) -> int:
    lo, hi = -(1 << (bits - 1)), (1 << (bits - 1)) - 1
    return max(lo, min(hi, int(v)))


class SimulatedDrivePair:
    """The shoulder's two drives (motor_right, motor_left) and the ONE plant they share, on a
    CANopen network (see the module docstring).

    Args:
        channel, interface: the python-can bus the pair opens (default: ``virtual`` bus
            ``shoulder_can``; a master on another ``virtual`` bus of the same channel sees it).
        network: an already connected :class:`canopen.Network` instead (channel/interface unused).
        node_ids: (motor_right, motor_left).
        model, dt_s, seed, initial_pitch_rad, initial_yaw_rad: the :class:`SimulatedDevice`.
        rated_current_a: both motors' rated current (A, 0x6075).
        eds_path: the object dictionary of both nodes (default: the shipped EDS).
        overcurrent_trip_a: when set, a drive whose motor current (the plant's, A) exceeds it in
            magnitude after a step faults with 0x2310 as :meth:`SimulatedCiA402Drive.inject_overcurrent`
            does (default off: the plant's own current limit bounds the current).

    Each SYNC runs one plant step of ``dt_s`` (the bus master is the clock): RPDOs latched, the
    drives' currents held, :meth:`SimulatedDevice.advance`, one sensor sample, TPDOs sent.
    """

    def __init__(self, channel: str = "shoulder_can", *, interface: str = "virtual",
                 network: canopen.Network | None = None, node_ids: Sequence[int] = (1, 2),
                 model: Any = "full", dt_s: float = 1e-3, seed: int = 0, rated_current_a: float = 10.0,
                 initial_pitch_rad: float = 0.0, initial_yaw_rad: float = 0.0,
                 eds_path: str | None = None, overcurrent_trip_a: float | None = None) -> None:
        if len(node_ids) != 2 or node_ids[0] == node_ids[1]:
            raise ValueError(f"node_ids must be two distinct ids (right, left), got {node_ids}")
        self.lock = threading.RLock()
        self.device = SimulatedDevice(model, dt_s, seed=seed, initial_pitch_rad=initial_pitch_rad,
                                      initial_yaw_rad=initial_yaw_rad)
        motor = self.device.cfg.robot.motor
        cpr = self.device.cfg.robot.sensors.motor_counts_per_rev
        self.drives = tuple(SimulatedCiA402Drive(
            nid, torque_constant_nm_per_a=motor.torque_constant_nm_per_a, counts_per_rev=cpr,
            rated_current_a=rated_current_a, current_limit_a=motor.current_limit_a, dt_s=dt_s,
            eds_path=eds_path, lock=self.lock) for nid in node_ids)
        self._channel, self._interface = channel, interface
        self._own_network = network is None
        self.network = network
        self.syncs = 0
        self.current_a = (0.0, 0.0)  #: the currents held over the last step (A, right, left)
        self.sync_event = threading.Condition(self.lock)
        self._raw = self.device.sample_raw()  # the state at the origin, before any SYNC
        # the plant's step kernel compiled now (numba compiles on the first call: about 30 s with a
        # cold cache), not in the first SYNC's callback, where it held up the bus's receive thread
        # that long: the master's NMT reset and SDO requests queued behind it (no boot-up within the
        # master's timeout). A throwaway stream of the same plant: the device is not stepped.
        self.device.plant.stream(dt_s).step(self.device.x, 0.0, 0.0, False, 0.0)
        self.overcurrent_trip_a = overcurrent_trip_a
        self._started = False

    @property
    def right(self) -> SimulatedCiA402Drive:
        return self.drives[0]

    @property
    def left(self) -> SimulatedCiA402Drive:
        return self.drives[1]

    def start(self) -> "SimulatedDrivePair":
        """Open the bus (unless a network was given), attach both nodes, boot them (boot-up,
        PRE-OPERATIONAL, Switch on disabled) and listen to SYNC."""
        if self._started:
            return self
        if self.network is None:
            self.network = canopen.Network()
            self.network.NOTIFIER_CYCLE = 0.1  # s: close() waits at most this for the notifier
            self.network.connect(interface=self._interface, channel=self._channel)
        for d in self.drives:
            d.attach(self.network)
        with self.lock:
            self._publish_actuals(send=False)
        self.sync_cob_id = int(self.drives[0].read_od(0x1005)) & 0x7FF
        self.network.subscribe(self.sync_cob_id, self._on_sync)
        for d in self.drives:
            d.boot()
        self._started = True
        return self

    def close(self) -> None:
        """Stop heartbeats, leave the bus (and close it if the pair opened it)."""
        if not self._started:
            return
        self._started = False
        for d in self.drives:
            d.node.nmt.stop_heartbeat()
        try:
            self.network.unsubscribe(self.sync_cob_id, self._on_sync)
        except (KeyError, ValueError):
            pass
        if self._own_network:
            self.network.disconnect()
            self.network = None

    def __enter__(self) -> "SimulatedDrivePair":
        return self.start()

    def __exit__(self, *exc: Any) -> None:
        self.close()

    def _measurements(self) -> tuple[DriveMeasurement, DriveMeasurement]:
        raw, y = self._raw, self.device.outputs
        cpr = self.device.cfg.robot.sensors.motor_counts_per_rev
        k = cpr / (2.0 * math.pi)
        return (DriveMeasurement(int(raw[0]), round(y[layout.Y_DMR] * k), float(raw[-2])),
                DriveMeasurement(int(raw[1]), round(y[layout.Y_DML] * k), float(raw[-1])))

    def _publish_actuals(self, send: bool = True) -> None:
        for d, m in zip(self.drives, self._measurements()):
            d.publish(m, transmit=send)

    def _on_sync(self, can_id: int, data: bytearray, timestamp: float) -> None:
        with self.lock:
            for d in self.drives:
                d.latch_rpdos()
            cur = [d.current_command_a() for d in self.drives]
            enabled = any(d._torque_acts for d in self.drives)
            self.current_a = (cur[0], cur[1])
            self.device.set_setpoint(cur, enabled)
            self.device.advance(1)
            self._raw = self.device.sample_raw()
            if self.overcurrent_trip_a is not None:
                y = self.device.outputs
                for d, i_a in zip(self.drives, (y[layout.Y_IR], y[layout.Y_IL])):
                    if abs(i_a) > self.overcurrent_trip_a and d.state is not S.FAULT:
                        d.inject_overcurrent()
            self._publish_actuals()
            self.syncs += 1
            self.sync_event.notify_all()

    def wait_syncs(self, n: int, timeout_s: float = 2.0) -> bool:
        """Block until ``n`` SYNCs in total have been processed (True) or ``timeout_s`` passed."""
        with self.lock:
            return self.sync_event.wait_for(lambda: self.syncs >= n, timeout_s)
