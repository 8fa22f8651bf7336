"""The ``canopen`` motor-driver backend: two CiA 402 torque drives on a CAN bus (no rclpy).

The protocol is python-canopen's (:class:`canopen.Network`, :class:`canopen.BaseNode402` = a
RemoteNode with the CiA 402 state machine, SDO client, PDO maps, NMT master, EMCY consumer) over
python-can (any interface it takes: ``socketcan``/``can0`` on a real bus, ``virtual`` in the
tests); this module only decides what to send when, as ros2_canopen's ``canopen_402_driver`` does
for C++. One node per motor (``canopen_node_ids`` = [motor_right, motor_left], one EDS/DCF each).

Lifecycle (:class:`~shoulder_ros.control.backend.MotorBackend`):

- ``configure``: connect the bus, start the SYNC cycle; per drive NMT *reset node*, wait for the
  boot-up, NMT *pre-operational*; SDO configuration: 0x6060 modes of operation = 10 (cyclic
  synchronous torque, read back on 0x6061; 0x6502 must advertise it), 0x1017 producer heartbeat,
  0x1006 communication cycle period, the PDO maps (RPDO1 = 0x6040 controlword + 0x6071 target
  torque; TPDO1 = 0x6041 statusword + 0x6077 torque actual; TPDO2 = 0x6064 position actual +
  0x606C velocity actual; transmission type 1 = every SYNC; the other PDOs disabled); the scaling
  read from the object dictionary when not given (0x6076 rated torque, 0x608F encoder increments
  per motor revolution); the heartbeat consumer armed. Amplifiers stay off.
- ``activate``: NMT *operational*, then the CiA 402 state machine to *Operation enabled* (canopen's
  transition table: Switch on disabled -> Ready to switch on -> Switched on -> Operation enabled,
  each confirmed by the statusword of the next TPDO; a drive in *Fault* gets the fault reset,
  controlword bit 7, first).
- cycle (a thread, every ``canopen_sync_period_s``, default 1 ms; or, with
  :attr:`CanopenSettings.sync_thread` off, *lockstep*: each ``write`` runs one cycle and waits for
  its sample, as the emulator's lockstep; the virtual experiments and tests): check the deadlines (the TPDOs
  of the previous SYNC, the heartbeats, the receive thread), send each drive's RPDO1, then SYNC.
  ``write`` only puts the set-point into the RPDO: target torque = current (A) * K_t / rated torque
  * 1000 (per mille, rounded, int16), the controlword *enable operation* (0x000F) or, with the
  enable flag off (the driver's watchdog), *disable operation* (0x0007: no torque, power stage
  kept), so the next SYNC applies it. The TPDOs that follow SYNC k carry the state at the end of
  the step SYNC k started; when both drives' two TPDOs of a SYNC are in, one
  :class:`~shoulder_ros.control.state_estimation.EncoderReading` (counts on the driver's
  ``motor_counts_per_rev`` scale, current = torque actual / K_t) is pushed to the reading callback.
- ``deactivate``: target torque 0 and *quick stop* (0x0002), then *disable voltage* (0x0000) to
  *Switch on disabled*; the drives stay NMT operational (measurements keep coming).
- ``close``: deactivate when active, *disable voltage* on the next cycles (also after a fault,
  instead of quick stop), NMT pre-operational, stop the cycle, disconnect: the drives are left
  disabled.

Device clock: SYNC k (0-based, counted by the backend that produces it) starts the step that
acts from ``origin + k * period``; the sample that follows it is stamped ``origin + (k + 1) *
period`` (integer ns); :meth:`CanopenBackend.device_time_ns` is ``origin + n * period`` with n the
SYNCs sent so far, the time at which a set-point written now starts to act. The origin is the
system time (ns) of the first SYNC. A SYNC the cycle thread sends late does not move the clock
(one SYNC, one period); one later than ``period + canopen_sync_timeout_s`` is a stale-SYNC fault
and the span is logged as a gap (:meth:`take_gaps`).

Faults, never a runaway: an EMCY (code other than 0x00xx) from a drive (once NMT operational;
while configuring it is logged, and the fault reset of ``activate`` clears it or fails with its
code), the statusword fault bit
(bit 3), a heartbeat older than ``canopen_heartbeat_timeout_s`` or an NMT state other than
operational while active, a TPDO missing for longer than ``canopen_pdo_timeout_s`` after its SYNC,
a bus error (a send that raises :class:`can.CanError`, an error frame of the bus-off / controller
/ no-ACK classes, the receive thread dead) or a stale SYNC (the cycle thread late, or a write that
finds the last SYNC older than ``period + canopen_sync_timeout_s``) trips the backend at once, from
the thread that saw it: every drive's RPDO1 is sent immediately with target torque 0 and quick
stop, later writes are refused (the RPDOs stay at zero/quick stop on every cycle), and the backend
goes to ``error`` with the fault's kind, node, code and text in :attr:`error_reason` and
:meth:`status` (the motor driver publishes them on ``diagnostics``). Detection is at most one
cycle after the configured timeout for the timed checks and immediate for the rest. Recovery is
explicit: ``configure`` again (NMT reset, the whole SDO configuration; the fault's cause must be
gone) and ``activate`` (the fault reset is part of the state machine) - the motor driver's
``motor_driver/recover`` service does both.

Threads: the cycle thread, python-can's notifier thread (canopen's callbacks: TPDOs, EMCY,
heartbeat; the trips from there), a delivery thread and the driver's. The reading callback runs in
the delivery thread, outside this module's locks and outside canopen's PDO condition (which the
notifier holds while it runs the TPDO callbacks and the driver's CiA 402 transitions wait on), so a
driver holding its own lock through a transition cannot deadlock the bus. TPDOs are placed at
their SYNC by our own SYNC frames received back (``receive_own_messages``: on socketcan in bus
order).
"""
from __future__ import annotations

import logging
import math
import os
import queue
import threading
import time
from dataclasses import dataclass
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from .backend import BackendError, MotorBackend
from .state_estimation import EncoderReading

__all__ = ["CANOPEN_DEFAULTS", "DriveScaling", "DriveFault", "CanopenSettings", "CanopenBackend",
           "make_canopen_backend", "default_eds_path", "emcy_text", "per_mille_from_current",
           "current_from_per_mille", "CW", "SW_FAULT", "MODE_CST"]

logger = logging.getLogger(__name__)

#: the motor driver's parameters of this backend (names and defaults; node ids [right, left])
CANOPEN_DEFAULTS: dict[str, Any] = {
    "canopen_interface": "socketcan",  # a python-can interface name: socketcan | virtual | pcan | ...
    "canopen_channel": "can0",
    "canopen_bitrate": 1000000,  # bit/s (ignored by socketcan, set with `ip link`)
    "canopen_node_ids": [1, 2],  # [motor_right, motor_left]
    "canopen_eds": ["", ""],  # EDS/DCF per motor; "" = the shipped msg_config/canopen/cia402_torque_drive.eds
    "canopen_sync_period_s": 0.001,
    "canopen_rated_torque_nm": 0.0,  # 0 = read 0x6076 (mN m) from each drive
    "canopen_torque_constant_nm_per_a": 0.0,  # 0 = the driver's robot.yaml K_t
    "canopen_counts_per_rev": 0.0,  # drive position increments per motor revolution; 0 = read 0x608F
    "canopen_polarity": [1.0, 1.0],  # +1/-1 per motor: drive's positive direction vs. the model's
    "canopen_heartbeat_period_ms": 10,  # written to each drive's 0x1017
    "canopen_heartbeat_timeout_s": 0.1,  # no heartbeat for this long: fault
    "canopen_pdo_timeout_s": 0.02,  # a TPDO still missing this long after its SYNC: fault
    "canopen_sync_timeout_s": 0.02,  # a SYNC later than period + this: fault
    "canopen_boot_timeout_s": 2.0,  # NMT reset -> boot-up, NMT start -> TPDOs, each CiA 402 stop
    "canopen_sdo_timeout_s": 1.0,  # one SDO response
}

MODE_CST = 10  # cyclic synchronous torque (0x6060)
SW_FAULT = 0x0008  # statusword bit 3
ERROR_FRAME_FATAL = 0x0004 | 0x0020 | 0x0040  # SocketCAN error classes: controller problem, no ACK, bus-off


class CW:
    """CiA 402 controlword commands used here."""

    DISABLE_VOLTAGE = 0x0000
    QUICK_STOP = 0x0002
    SHUTDOWN = 0x0006
    DISABLE_OPERATION = 0x0007  # = switch on: Operation enabled -> Switched on (no torque)
    ENABLE_OPERATION = 0x000F
    FAULT_RESET = 0x0080


#: CiA 402 / 301 error codes with a specific text (others: canopen's EMCY class description)
_ERROR_TEXTS = {0x2310: "continuous over-current", 0x2320: "short circuit", 0x3210: "DC link over-voltage",
                0x3220: "DC link under-voltage", 0x4210: "excess temperature device", 0x4310: "excess temperature drive",
                0x5530: "data storage", 0x6320: "parameter error", 0x7305: "incremental sensor 1 fault",
                0x8110: "CAN overrun", 0x8120: "CAN error passive", 0x8130: "life guard / heartbeat error",
                0x8140: "recovered from bus-off", 0x8250: "RPDO timeout", 0x8611: "following error",
                0xFF00: "device specific"}


def emcy_text(code: int) -> str:
    """A text for a CiA 301/402 error code (0x603F, EMCY)."""
    if code in _ERROR_TEXTS:
        return _ERROR_TEXTS[code]
    from canopen.emcy import EmcyError
    return EmcyError(code, 0, b"", 0.0).get_desc() or "unknown"


def default_eds_path() -> str:
    """The shipped EDS of the generic CiA 402 torque drive."""
    from shoulder_ros.model.parameters import config_dir
    return os.path.join(config_dir(), "canopen", "cia402_torque_drive.eds")


@dataclass(frozen=True)
class DriveScaling:
    """Unit conversion of one drive (SI at the motor shaft)."""

    rated_torque_nm: float  # 0x6076 / 1000
    torque_constant_nm_per_a: float  # K_t used for current <-> torque
    counts_per_rev: float  # drive position increments per motor revolution (0x608F)
    driver_counts_per_rev: float  # the driver's scale (robot.yaml motor_counts_per_rev)
    polarity: float = 1.0

    def target_per_mille(self, current_a: float) -> int:
        return per_mille_from_current(self.polarity * current_a, self.torque_constant_nm_per_a, self.rated_torque_nm)

    def current_a(self, torque_per_mille: int) -> float:
        return self.polarity * current_from_per_mille(torque_per_mille, self.torque_constant_nm_per_a, self.rated_torque_nm)

    def driver_counts(self, position_counts: int) -> float:
        return self.polarity * position_counts * (self.driver_counts_per_rev / self.counts_per_rev)

    def velocity_rad_s(self, velocity_counts_s: int) -> float:
        return self.polarity * velocity_counts_s * 2.0 * math.pi / self.counts_per_rev


def per_mille_from_current(current_a: float, kt_nm_per_a: float, rated_torque_nm: float) -> int:
    """Target torque 0x6071 (per mille of rated torque, int16, rounded and clipped) for a current (A)."""
    v = current_a * kt_nm_per_a / rated_torque_nm * 1000.0
    if not math.isfinite(v):
        return 0
    return int(max(-32768, min(32767, round(v))))


def current_from_per_mille(torque_per_mille: int, kt_nm_per_a: float, rated_torque_nm: float) -> float:
    """The current (A) of a torque in per mille of rated torque (0x6077)."""
    return torque_per_mille / 1000.0 * rated_torque_nm / kt_nm_per_a


@dataclass(frozen=True)
class DriveFault:
    """One fault that tripped the backend."""

    kind: str  # emcy | drive_fault | heartbeat | nmt | tpdo_deadline | bus_error | sync_stale
    node_id: int | None
    code: int | None  # CiA 301/402 error code (EMCY, 0x603F) when the drive gave one
    text: str
    monotonic_s: float

    def describe(self) -> str:
        where = f"node {self.node_id}" if self.node_id is not None else "bus"
        code = f" error code 0x{self.code:04X} ({emcy_text(self.code)})" if self.code is not None else ""
        return f"canopen {self.kind} at {where}:{code} {self.text}".strip()


@dataclass(frozen=True)
class CanopenSettings:
    """The backend's parameters (see :data:`CANOPEN_DEFAULTS`)."""

    interface: str = "socketcan"
    channel: str = "can0"
    bitrate: int = 1000000
    node_ids: tuple[int, int] = (1, 2)
    eds: tuple[str, str] = ("", "")
    sync_period_s: float = 0.001
    rated_torque_nm: float = 0.0
    torque_constant_nm_per_a: float = 0.123
    counts_per_rev: float = 0.0
    driver_counts_per_rev: float = 1000.0
    polarity: tuple[float, float] = (1.0, 1.0)
    heartbeat_period_ms: int = 10
    heartbeat_timeout_s: float = 0.1
    pdo_timeout_s: float = 0.02
    sync_timeout_s: float = 0.02
    boot_timeout_s: float = 2.0
    sdo_timeout_s: float = 1.0
    #: True: the backend's own thread sends SYNC every period; False: the caller cycles the bus
    #: with :meth:`CanopenBackend.step` (lockstep, as the emulator's; tests and virtual experiments)
    sync_thread: bool = True

    @classmethod
    def from_options(cls, options: Mapping[str, Any], kt_nm_per_a: float, driver_counts_per_rev: float) -> "CanopenSettings":
        o = {**CANOPEN_DEFAULTS, **{k: v for k, v in options.items() if k in CANOPEN_DEFAULTS}}
        ids = tuple(int(v) for v in o["canopen_node_ids"])
        eds = tuple(str(v) for v in o["canopen_eds"])
        pol = tuple(float(v) for v in o["canopen_polarity"])
        if len(ids) != 2 or len(eds) != 2 or len(pol) != 2:
            raise ValueError("canopen_node_ids, canopen_eds and canopen_polarity take two values [motor_right, motor_left]")
        if any(abs(p) != 1.0 for p in pol):
            raise ValueError(f"canopen_polarity must be +1 or -1, got {pol}")
        kt = float(o["canopen_torque_constant_nm_per_a"]) or float(kt_nm_per_a)
        return cls(str(o["canopen_interface"]), str(o["canopen_channel"]), int(o["canopen_bitrate"]), ids, eds,
                   float(o["canopen_sync_period_s"]), float(o["canopen_rated_torque_nm"]), kt,
                   float(o["canopen_counts_per_rev"]), float(driver_counts_per_rev), pol,
                   int(o["canopen_heartbeat_period_ms"]), float(o["canopen_heartbeat_timeout_s"]),
                   float(o["canopen_pdo_timeout_s"]), float(o["canopen_sync_timeout_s"]),
                   float(o["canopen_boot_timeout_s"]), float(o["canopen_sdo_timeout_s"]))


@dataclass(frozen=True)
class _Gap:
    """A span of device time (s) the cycle could not run in real time (as the simulated device's)."""

    t0_s: float
    t1_s: float
    reason: str
    steps: int = 0


class _Drive:
    """Per-node state of the backend (the canopen node, its PDO maps, what arrived when)."""

    def __init__(self, node: Any, motor: str, index: int) -> None:
        self.node = node
        self.id = int(node.id)
        self.motor = motor
        self.index = index
        self.scaling: DriveScaling | None = None
        self.rpdo = None
        self.tpdo1 = None
        self.tpdo2 = None
        self.boot = threading.Event()
        self.heartbeat_mono: float | None = None
        self.nmt_state: int | None = None
        self.statusword = 0
        self.torque_pm = 0
        self.position = 0
        self.velocity = 0
        self.rx_sync = [-1, -1]  # SYNC index of the last TPDO1, TPDO2
        self.missing_since: float | None = None  # monotonic time of the first SYNC whose TPDOs are missing
        self.missed = 0
        self.last_emcy: tuple[int, int, float] | None = None  # (code, register, monotonic s)


class CanopenBackend(MotorBackend):
    """See the module docstring. ``bus``: an already open python-can bus to use (tests); else one
    is opened from the settings' interface, channel and bitrate."""

    name = "canopen"
    MOTORS = ("motor_right", "motor_left")

    def __init__(self, settings: CanopenSettings, *, bus: Any = None, time_ns: Callable[[], int] = time.time_ns) -> None:
        super().__init__()
        self.settings = settings
        self._bus_given = bus
        self._time_ns = time_ns
        self.network = None
        self.drives: list[_Drive] = []
        self._tx_lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._period_ns = round(settings.sync_period_s * 1e9)
        self._origin_ns: int | None = None
        self._sync_sent = 0  # SYNCs sent so far (the next one's index)
        self._sync_seen = 0  # SYNCs seen back on the bus (own messages received), in bus order
        self._echo = False  # the bus gives our own frames back (then TPDOs are placed by it)
        self._last_sync_mono: float | None = None
        self._armed = False  # TPDO deadlines and NMT state monitored (after NMT start)
        self._sw_armed = False  # the statusword fault bit trips (once Operation enabled was reached)
        self._hb_armed = False
        self._sm_owns_cw = False  # canopen's state machine writes the controlword (a transition)
        self._closing = False  # close: disable voltage, also after a fault (not quick stop)
        self._fault: DriveFault | None = None
        self._faults: list[DriveFault] = []
        self._target_pm = [0, 0]
        self._controlword = [CW.DISABLE_VOLTAGE, CW.DISABLE_VOLTAGE]
        self._callback: Callable[[EncoderReading], None] | None = None
        self._latest: EncoderReading | None = None
        self._outbox: queue.SimpleQueue = queue.SimpleQueue()  # readings to the callback's thread
        self._delivery: threading.Thread | None = None
        self._reading_event = threading.Condition()
        self._assembled = -1  # SYNC index of the last reading assembled
        self._gaps: list[_Gap] = []
        self.readings = 0
        self.error_frames = 0
        self.late_syncs = 0
        self.max_sync_interval_s = 0.0

    # --- lifecycle hooks ------------------------------------------------------------------------
    def on_configure(self) -> None:
        try:
            if self.network is None:
                self._connect()
            self._armed = self._hb_armed = self._sw_armed = False
            with self._tx_lock:
                self._fault = None
                self._target_pm = [0, 0]
                self._controlword = [CW.DISABLE_VOLTAGE, CW.DISABLE_VOLTAGE]
            for d in self.drives:
                self._configure_drive(d)
            self._hb_armed = self.settings.heartbeat_period_ms > 0
            self._check_fault("configure")  # e.g. a bus error meanwhile (EMCYs are only logged here)
        except BackendError:
            raise
        except Exception as exc:  # noqa: BLE001 - SDO abort/timeout, NMT, bus: one error with its cause
            raise BackendError(f"canopen configure: {type(exc).__name__}: {exc}") from exc

    def on_activate(self) -> None:
        self._check_fault("activate")
        try:
            for d in self.drives:
                d.node.nmt.state = "OPERATIONAL"
            self._wait_tpdos(self.settings.boot_timeout_s)
            for d in self.drives:
                d.rx_sync = [self._sync_sent - 1] * 2  # deadlines from the next SYNC on
                d.missing_since = None
            self._armed = True
            for d in self.drives:  # a drive in Fault gets the fault reset on the way (canopen's table)
                self._set_state(d, "OPERATION ENABLED")
            with self._tx_lock:
                self._controlword = [CW.ENABLE_OPERATION, CW.ENABLE_OPERATION]
            self._sw_armed = True
        except Exception as exc:  # noqa: BLE001
            emcys = "; ".join(f"node {d.id} last EMCY 0x{d.last_emcy[0]:04X} ({emcy_text(d.last_emcy[0])})"
                              for d in self.drives if d.last_emcy is not None)
            why = f"{type(exc).__name__}: {exc}" + (f" ({emcys})" if emcys else "")
            self._trip(DriveFault("activate", None, None, why, time.monotonic()))
            raise BackendError(f"canopen activate: {why}") from exc
        self._check_fault("activate")

    def on_deactivate(self) -> None:
        for d in self.drives:
            self._halt(d)

    def on_error(self, reason: str) -> None:
        """Zero torque and quick stop were sent by the trip; nothing more to do here."""

    def on_close(self) -> None:
        try:
            if self.network is None:
                return
            with self._tx_lock:
                self._target_pm = [0, 0]
                self._controlword = [CW.DISABLE_VOLTAGE, CW.DISABLE_VOLTAGE]
            if self._fault is None and self._armed:  # NMT operational: the state machine runs on the TPDOs
                for d in self.drives:
                    if d.rpdo is None:
                        continue
                    try:
                        self._set_state(d, "SWITCH ON DISABLED")
                    except Exception as exc:  # noqa: BLE001 - best effort: the drive is told below anyway
                        logger.warning("canopen close: node %d: %s", d.id, exc)
            self._closing = True
            self._pass_cycles(3)  # the disable-voltage RPDOs go out with SYNCs
            self._armed = self._hb_armed = self._sw_armed = False
            for d in self.drives:
                try:
                    d.node.nmt.state = "PRE-OPERATIONAL"
                except Exception as exc:  # noqa: BLE001
                    logger.warning("canopen close: NMT node %d: %s", d.id, exc)
        finally:
            self._stop.set()
            self._outbox.put(None)
            for t in (self._thread, self._delivery):
                if t is not None and t is not threading.current_thread():
                    t.join(1.0)
            try:
                if self.network is not None:
                    self.network.disconnect()
            finally:
                self.network = None

    # --- command and state interfaces -----------------------------------------------------------
    def on_write(self, current_setpoint_a: np.ndarray, enabled: bool) -> None:
        self._put_setpoint(current_setpoint_a, enabled)
        if not self.settings.sync_thread and self.network is not None and not self._sm_owns_cw:
            self.step()  # lockstep: this write's SYNC, then its sample

    def _put_setpoint(self, current_setpoint_a: np.ndarray, enabled: bool) -> None:
        with self._tx_lock:
            if self._fault is not None:
                return
            if self.state != "active":  # a transition owns the controlword; torque zero
                self._target_pm = [0, 0]
                return
            last = self._last_sync_mono
            if (self.settings.sync_thread and last is not None
                    and time.monotonic() - last > self.settings.sync_period_s + self.settings.sync_timeout_s):
                stale = time.monotonic() - last
            else:
                stale = None
                if enabled:
                    self._target_pm = [d.scaling.target_per_mille(float(current_setpoint_a[d.index])) for d in self.drives]
                    self._controlword = [CW.ENABLE_OPERATION, CW.ENABLE_OPERATION]
                else:
                    self._target_pm = [0, 0]
                    self._controlword = [CW.DISABLE_OPERATION, CW.DISABLE_OPERATION]
        if stale is not None:
            self._trip(DriveFault("sync_stale", None, None, f"write found the last SYNC {stale * 1e3:.1f} ms old",
                                  time.monotonic()))

    def read(self) -> EncoderReading | None:
        r, self._latest = self._latest, None
        return r

    def set_reading_callback(self, callback: Callable[[EncoderReading], None]) -> bool:
        self._callback = callback
        return True

    def device_time_ns(self) -> int | None:
        if self._origin_ns is None:
            return None
        return self._origin_ns + self._sync_sent * self._period_ns

    def take_gaps(self) -> list:
        out, self._gaps = self._gaps, []
        return out

    @property
    def fault(self) -> DriveFault | None:
        """The fault that tripped the backend (None when running or recovered)."""
        return self._fault

    @property
    def faults(self) -> list[DriveFault]:
        """Every fault since creation, oldest first."""
        return list(self._faults)

    @property
    def sync_count(self) -> int:
        return self._sync_sent

    def drive_state(self, i: int) -> str:
        """CiA 402 state of drive ``i`` (0 = motor_right) from its last statusword."""
        from canopen.profiles.p402 import State402
        sw = self.drives[i].statusword
        for state, (mask, bits) in State402.SW_MASK.items():
            if sw & mask == bits:
                return state
        return "UNKNOWN"

    def status(self) -> dict[str, str]:
        out = super().status()
        s = self.settings
        out.update({"canopen_bus": f"{s.interface}:{s.channel}@{s.bitrate}", "canopen_sync_count": str(self._sync_sent),
                    "canopen_sync_period_s": f"{s.sync_period_s:g}", "canopen_late_syncs": str(self.late_syncs),
                    "canopen_max_sync_interval_ms": f"{self.max_sync_interval_s * 1e3:.3f}",
                    "canopen_error_frames": str(self.error_frames), "canopen_readings": str(self.readings),
                    "canopen_faults": str(len(self._faults))})
        for d in self.drives:
            p = f"canopen_{d.motor}_"
            out[p + "node_id"] = str(d.id)
            out[p + "statusword"] = f"0x{d.statusword:04X}"
            out[p + "cia402_state"] = self.drive_state(d.index)
            out[p + "tpdo_missed"] = str(d.missed)
            if d.scaling is not None:
                out[p + "velocity_rad_s"] = f"{d.scaling.velocity_rad_s(d.velocity):.6g}"  # 0x606C
                out[p + "rated_torque_nm"] = f"{d.scaling.rated_torque_nm:g}"
                out[p + "counts_per_rev"] = f"{d.scaling.counts_per_rev:g}"
        f = self._fault
        if f is not None:
            out.update({"canopen_fault_kind": f.kind, "canopen_fault_node": str(f.node_id),
                        "canopen_fault_code": "" if f.code is None else f"0x{f.code:04X}",
                        "canopen_fault_text": (emcy_text(f.code) + ": " if f.code is not None else "") + f.text})
        return out

    # --- bus set-up -----------------------------------------------------------------------------
    def _connect(self) -> None:
        import can
        import canopen
        from canopen.profiles.p402 import BaseNode402

        s = self.settings
        net = canopen.Network(self._bus_given)
        net.listeners.append(_ErrorFrameListener(self))
        self.drives = []
        for i, (nid, eds) in enumerate(zip(s.node_ids, s.eds)):
            node = BaseNode402(nid, eds or default_eds_path())
            node.sdo.RESPONSE_TIMEOUT = s.sdo_timeout_s
            net.add_node(node)
            d = _Drive(node, self.MOTORS[i], i)
            node.nmt.add_heartbeat_callback(lambda state, d=d: self._on_heartbeat(d, state))
            node.emcy.add_callback(lambda e, d=d: self._on_emcy(d, e))
            self.drives.append(d)
        net.subscribe(0x80, self._on_sync_echo)
        if self._bus_given is None:
            kwargs = {"interface": s.interface, "channel": s.channel, "receive_own_messages": True}
            if s.interface != "socketcan":
                kwargs["bitrate"] = s.bitrate
            try:
                net.connect(**kwargs)
            except (can.CanError, OSError, ValueError) as exc:
                raise BackendError(f"canopen: cannot open {s.interface}:{s.channel}: {exc}") from exc
        else:
            net.connect()
        self.network = net
        self._stop.clear()
        self._delivery = threading.Thread(target=self._deliver_loop, name="canopen-readings", daemon=True)
        self._delivery.start()
        if s.sync_thread:
            self._thread = threading.Thread(target=self._run, name="canopen-sync", daemon=True)
            self._thread.start()

    def _configure_drive(self, d: _Drive) -> None:
        s = self.settings
        node = d.node
        d.last_emcy = None
        d.boot.clear()
        node.nmt.state = "RESET"
        if not d.boot.wait(s.boot_timeout_s):
            raise BackendError(f"canopen node {d.id} ({d.motor}): no boot-up within {s.boot_timeout_s} s of NMT reset")
        node.nmt.state = "PRE-OPERATIONAL"
        od = node.object_dictionary
        if 0x6502 in od:
            modes = node.sdo[0x6502].raw
            if not modes & 0x200:
                raise BackendError(f"canopen node {d.id}: 0x6502 supported modes 0x{modes:08X} lack cyclic synchronous torque")
        node.sdo[0x6060].raw = MODE_CST
        shown = node.sdo[0x6061].raw
        if shown != MODE_CST:
            raise BackendError(f"canopen node {d.id}: modes of operation display 0x6061 = {shown} after 0x6060 = {MODE_CST}")
        node.sdo[0x1017].raw = s.heartbeat_period_ms
        if 0x1006 in od:
            node.sdo[0x1006].raw = round(s.sync_period_s * 1e6)
        rated = s.rated_torque_nm or node.sdo[0x6076].raw / 1000.0
        if s.counts_per_rev:
            cpr = s.counts_per_rev
        else:
            inc, rev = node.sdo[0x608F][1].raw, node.sdo[0x608F][2].raw
            cpr = inc / rev if rev else 0.0
        if not (rated > 0 and cpr > 0):
            raise BackendError(f"canopen node {d.id}: rated torque {rated} N m and {cpr} counts/rev must be positive")
        d.scaling = DriveScaling(rated, s.torque_constant_nm_per_a, cpr, s.driver_counts_per_rev, s.polarity[d.index])
        self._map_pdos(d)
        p402 = logging.getLogger("canopen.profiles.p402")
        level = p402.level
        p402.setLevel(logging.ERROR)  # "operation mode not in PDOs": by design (set once by SDO)
        try:
            node.setup_402_state_machine(read_pdos=False)
        finally:
            p402.setLevel(level)
        # canopen subscribes a saved RPDO too (save, and the state machine's set-up): the echo of
        # our own frame would overwrite its data between the cycle's raw writes and its transmit
        self.network.unsubscribe(d.rpdo.cob_id, d.rpdo.on_message)
        d.heartbeat_mono = time.monotonic()

    def _map_pdos(self, d: _Drive) -> None:
        node = d.node
        for pdos in (node.tpdo, node.rpdo):
            for m in pdos.map.values():
                m.callbacks = []
                m.clear()
                m.enabled = False
                m.cob_id = m.predefined_cob_id
                m.trans_type = 1
        rp, t1, t2 = node.rpdo[1], node.tpdo[1], node.tpdo[2]
        rp.add_variable(0x6040)
        rp.add_variable(0x6071)
        t1.add_variable(0x6041)
        t1.add_variable(0x6077)
        t2.add_variable(0x6064)
        t2.add_variable(0x606C)
        for m in (rp, t1, t2):
            m.enabled = True
        for pdos in (node.tpdo, node.rpdo):
            for m in pdos.map.values():
                if m.cob_id is not None:
                    m.save()
        t1.add_callback(lambda m, d=d: self._on_tpdo(d, 0, m))
        t2.add_callback(lambda m, d=d: self._on_tpdo(d, 1, m))
        d.rpdo, d.tpdo1, d.tpdo2 = rp, t1, t2
        d.rpdo[0x6040].raw = CW.DISABLE_VOLTAGE
        d.rpdo[0x6071].raw = 0

    # --- CiA 402 transitions (driver thread) ----------------------------------------------------
    def _set_state(self, d: _Drive, target: str) -> None:
        """canopen's state machine to ``target``; the controlword it sets goes out with the next SYNC."""
        with self._tx_lock:  # not while the cycle is between its ownership check and its RPDO write
            self._sm_owns_cw = True
        try:
            if self.settings.sync_thread:
                d.node.state = target
            else:  # the caller cycles the bus: canopen's waits for the statusword need SYNCs meanwhile
                self._with_cycles(lambda: setattr(d.node, "state", target))
        finally:
            with self._tx_lock:  # the cycle goes on sending what the state machine left in the RPDO
                self._controlword[d.index] = d.rpdo[0x6040].raw
                self._sm_owns_cw = False
        if d.node.state != target:
            raise BackendError(f"canopen node {d.id}: CiA 402 state {d.node.state}, not {target}")

    def _halt(self, d: _Drive) -> None:
        """Quick stop, then disable voltage (Switch on disabled)."""
        with self._tx_lock:
            self._target_pm[d.index] = 0
            self._controlword[d.index] = CW.QUICK_STOP
        self._await_state(d, ("QUICK STOP ACTIVE", "SWITCH ON DISABLED", "FAULT"))
        with self._tx_lock:
            self._controlword[d.index] = CW.DISABLE_VOLTAGE
        self._await_state(d, ("SWITCH ON DISABLED", "FAULT"))
        self._pass_cycles(2)  # disable voltage on the wire (the drive may have got there by itself)

    def _await_state(self, d: _Drive, states: Sequence[str]) -> bool:
        """Until drive ``d``'s statusword shows one of ``states`` (SYNCs sent meanwhile when the
        caller cycles the bus); False at the timeout."""
        deadline = time.monotonic() + self.settings.boot_timeout_s
        while self.drive_state(d.index) not in states:
            if time.monotonic() > deadline or self._stop.is_set():
                return False
            self._pass_cycles(1)
        return True

    def _pass_cycles(self, n: int) -> None:
        """Let ``n`` SYNC periods pass (cycled here when the caller cycles the bus)."""
        if self.settings.sync_thread:
            end = self._sync_sent + n
            deadline = time.monotonic() + self.settings.boot_timeout_s
            while self._sync_sent < end and time.monotonic() < deadline and not self._stop.is_set():
                time.sleep(self.settings.sync_period_s / 2)
        else:
            for _ in range(n):
                self.step()

    def _with_cycles(self, fn: Callable[[], Any]) -> Any:
        """Run ``fn`` (which waits for TPDOs) while a helper thread cycles the bus."""
        done = threading.Event()

        def cycle() -> None:
            while not done.is_set() and not self._stop.is_set():
                self._cycle()
                time.sleep(self.settings.sync_period_s)
        t = threading.Thread(target=cycle, name="canopen-transition-sync", daemon=True)
        t.start()
        try:
            return fn()
        finally:
            done.set()
            t.join(1.0)

    def _wait_tpdos(self, timeout_s: float) -> None:
        """Until every drive's TPDOs of one SYNC after now arrived."""
        start = self._sync_sent
        deadline = time.monotonic() + timeout_s
        while any(min(d.rx_sync) < start for d in self.drives):
            if time.monotonic() > deadline:
                late = [d.id for d in self.drives if min(d.rx_sync) < start]
                raise BackendError(f"canopen nodes {late}: no TPDOs within {timeout_s} s of NMT start")
            self._pass_cycles(1)

    def _check_fault(self, where: str) -> None:
        if self._fault is not None:
            raise BackendError(f"canopen {where}: {self._fault.describe()}")

    # --- the cycle (its own thread) -------------------------------------------------------------
    def _run(self) -> None:
        period = self.settings.sync_period_s
        next_t = time.monotonic()
        while not self._stop.is_set():
            delay = next_t - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            try:
                self._cycle()
            except Exception as exc:  # noqa: BLE001 - never let the cycle die silently
                self._trip(DriveFault("bus_error", None, None, f"cycle: {type(exc).__name__}: {exc}", time.monotonic()))
            # the next point of the period grid at least half a period ahead: a late SYNC is not
            # followed by a burst (a drive needs the cycle to answer), the grid points passed are skipped
            next_t += period
            ahead = time.monotonic() + 0.5 * period
            if next_t < ahead:
                next_t += math.ceil((ahead - next_t) / period) * period

    def _cycle(self) -> None:
        import can

        s = self.settings
        now = time.monotonic()
        net = self.network
        if net is None:
            return
        if net.notifier is not None and net.notifier.exception is not None:
            self._trip(DriveFault("bus_error", None, None, f"receive thread stopped: {net.notifier.exception}", now))
        last = self._last_sync_mono
        k = self._sync_sent - 1  # the SYNC whose TPDOs are due now
        for d in self.drives:
            if self._hb_armed and d.heartbeat_mono is not None and now - d.heartbeat_mono > s.heartbeat_timeout_s:
                self._trip(DriveFault("heartbeat", d.id, 0x8130, f"no heartbeat for {(now - d.heartbeat_mono) * 1e3:.0f} ms", now))
            if self._armed and k >= 0:
                if min(d.rx_sync) < k:
                    d.missed += 1
                    if d.missing_since is None:
                        d.missing_since = last if last is not None else now
                    if now - d.missing_since > s.pdo_timeout_s:
                        self._trip(DriveFault("tpdo_deadline", d.id, None,
                                              f"TPDOs missing for {(now - d.missing_since) * 1e3:.1f} ms (SYNC {k})", now))
                else:
                    d.missing_since = None
        try:
            with self._tx_lock:
                if self._closing:
                    self._target_pm = [0, 0]
                    self._controlword = [CW.DISABLE_VOLTAGE, CW.DISABLE_VOLTAGE]
                elif self._fault is not None:
                    self._target_pm = [0, 0]
                    self._controlword = [CW.QUICK_STOP, CW.QUICK_STOP]
                for d in self.drives:
                    if d.rpdo is None:
                        continue
                    if not self._sm_owns_cw or self._fault is not None or self._closing:
                        d.rpdo[0x6040].raw = self._controlword[d.index]
                    d.rpdo[0x6071].raw = self._target_pm[d.index]
                    if self._armed or self._fault is not None or self._closing:
                        d.rpdo.transmit()
                if self._origin_ns is None:
                    self._origin_ns = self._time_ns()
                sent = time.monotonic()
                net.sync.transmit()
                self._sync_sent += 1
                self._last_sync_mono = sent
        except can.CanError as exc:
            self._trip(DriveFault("bus_error", None, None, f"send failed: {exc}", time.monotonic()))
            return
        if last is not None and s.sync_thread:  # the interval as it was on the bus
            interval = sent - last
            self.max_sync_interval_s = max(self.max_sync_interval_s, interval)
            if interval > s.sync_period_s + s.sync_timeout_s:
                self.late_syncs += 1
                t = (self.device_time_ns() - self._period_ns) * 1e-9
                self._gaps.append(_Gap(t, t + s.sync_period_s, f"stale_sync:{interval * 1e3:.0f}ms"))
                if self._armed:
                    self._trip(DriveFault("sync_stale", None, None,
                                          f"SYNC {interval * 1e3:.1f} ms after the previous (period {s.sync_period_s * 1e3:g} ms)",
                                          sent))

    # --- receive callbacks (python-can's notifier thread) ---------------------------------------
    def _on_sync_echo(self, can_id: int, data: bytearray, timestamp: float) -> None:
        self._echo = True
        self._sync_seen += 1

    def _on_tpdo(self, d: _Drive, which: int, m: Any) -> None:
        # the SYNC this TPDO answers: the last one seen before it on the bus (our own frames come
        # back in bus order on socketcan); without the echo, the last one sent (a TPDO later than
        # the next SYNC is then placed one period late). A drive sends each TPDO once per SYNC, so
        # a second one for the same SYNC answers the next (python-can's virtual bus may queue our
        # SYNC's echo after the answers to it); never a SYNC not sent yet.
        seen = (self._sync_seen if self._echo else self._sync_sent) - 1
        k = min(max(seen, d.rx_sync[which] + 1), self._sync_sent - 1)
        if which == 0:
            sw = int(m[0x6041].raw)
            d.statusword = sw
            d.torque_pm = int(m[0x6077].raw)
            if sw & SW_FAULT and self._fault is None and self._sw_armed:
                code = d.last_emcy[0] if d.last_emcy is not None else None
                self._trip(DriveFault("drive_fault", d.id, code, f"statusword 0x{sw:04X} (Fault)", time.monotonic()))
                if code is None:
                    threading.Thread(target=self._read_error_code, args=(d,), daemon=True).start()
        else:
            d.position = int(m[0x6064].raw)
            d.velocity = int(m[0x606C].raw)
        d.rx_sync[which] = k
        if k > self._assembled and all(min(x.rx_sync) == k for x in self.drives):
            self._assembled = k
            self._deliver(k)

    def _deliver(self, k: int) -> None:
        ns = self._origin_ns + (k + 1) * self._period_ns
        a, b = self.drives
        reading = EncoderReading(ns * 1e-9, np.array([a.scaling.driver_counts(a.position), b.scaling.driver_counts(b.position)]),
                                 np.array([a.scaling.current_a(a.torque_pm), b.scaling.current_a(b.torque_pm)]), None, ns)
        self.readings += 1
        self._latest = reading
        if self._callback is not None:
            self._outbox.put(reading)
        with self._reading_event:
            self._reading_event.notify_all()

    def _deliver_loop(self) -> None:
        """The reading callback's thread: outside canopen's PDO condition (held while it runs
        the TPDO callbacks, and waited on by the CiA 402 transitions of the driver's thread)."""
        while True:
            r = self._outbox.get()
            if r is None:
                return
            cb = self._callback
            if cb is not None:
                try:
                    cb(r)
                except Exception:  # noqa: BLE001 - the consumer's error must not stop the readings
                    logger.exception("canopen: reading callback failed")

    def step(self, timeout_s: float | None = None) -> EncoderReading | None:
        """Lockstep (``sync_thread`` off): one cycle (checks, RPDOs, SYNC) now, then wait for the
        sample that follows this SYNC (None after ``timeout_s``, default the PDO timeout plus a
        period; the deadline check of the next cycle then trips the backend)."""
        k = self._sync_sent
        self._cycle()
        wait = self.settings.pdo_timeout_s + self.settings.sync_period_s if timeout_s is None else timeout_s
        deadline = time.monotonic() + wait
        with self._reading_event:
            while self._assembled < k:
                left = deadline - time.monotonic()
                if left <= 0 or self.network is None:
                    return None
                self._reading_event.wait(left)
        return self._latest

    def _on_heartbeat(self, d: _Drive, state: int) -> None:
        d.heartbeat_mono = time.monotonic()
        d.nmt_state = state
        if state == 0:
            d.boot.set()
            if self._armed:
                self._trip(DriveFault("nmt", d.id, None, "boot-up while operating (the drive restarted)", time.monotonic()))
        elif self._armed and state != 5:
            from canopen.nmt import NMT_STATES
            self._trip(DriveFault("nmt", d.id, None, f"NMT state {NMT_STATES.get(state, state)} while operating",
                                  time.monotonic()))

    def _on_emcy(self, d: _Drive, e: Any) -> None:
        now = time.monotonic()
        if e.code & 0xFF00 == 0:  # error reset / no error
            return
        d.last_emcy = (int(e.code), int(e.register), now)
        if not self._armed:  # configuring (a drive booting into Fault): logged; activate resets it or fails
            logger.warning("canopen node %d: EMCY 0x%04X (%s) while configuring", d.id, e.code, emcy_text(e.code))
            return
        self._trip(DriveFault("emcy", d.id, int(e.code), f"EMCY register 0x{e.register:02X}", now))

    def on_error_frame(self, msg: Any) -> None:
        self.error_frames += 1
        cls = int(msg.arbitration_id) & 0x1FFFFFFF
        if cls & ERROR_FRAME_FATAL:
            names = [n for bit, n in ((0x4, "controller problem"), (0x20, "no ACK"), (0x40, "bus-off")) if cls & bit]
            self._trip(DriveFault("bus_error", None, None,
                                  f"error frame class 0x{cls:X} ({', '.join(names)}) data {bytes(msg.data).hex()}",
                                  time.monotonic()))

    def _read_error_code(self, d: _Drive) -> None:
        """The drive's 0x603F error code after a statusword fault without an EMCY (SDO, own thread)."""
        try:
            code = int(d.node.sdo[0x603F].raw)
        except Exception as exc:  # noqa: BLE001
            logger.warning("canopen node %d: 0x603F not readable: %s", d.id, exc)
            return
        f = self._fault
        if f is not None and f.kind == "drive_fault" and f.node_id == d.id and f.code is None:
            g = DriveFault(f.kind, f.node_id, code, f.text, f.monotonic_s)
            self._fault = g
            self._faults[self._faults.index(f)] = g
            if self.state == "error":
                self.error_reason = g.describe()

    # --- the trip ---------------------------------------------------------------------------------
    def _trip(self, fault: DriveFault) -> None:
        """Zero torque and quick stop on every drive now; the backend to ``error`` (first fault kept)."""
        with self._tx_lock:
            first = self._fault is None
            if first:
                self._fault = fault
            self._faults.append(fault)
            self._target_pm = [0, 0]
            self._controlword = [CW.QUICK_STOP, CW.QUICK_STOP]
            for d in self.drives:
                if d.rpdo is None:
                    continue
                try:
                    d.rpdo[0x6040].raw = CW.QUICK_STOP
                    d.rpdo[0x6071].raw = 0
                    d.rpdo.transmit()
                except Exception as exc:  # noqa: BLE001 - the bus may be the fault; the cycle retries
                    logger.warning("canopen: quick stop to node %d failed: %s", d.id, exc)
        if first:
            logger.error("%s", fault.describe())
            if self.state not in ("error", "finalized"):
                try:
                    self.error(fault.describe())
                except Exception as exc:  # noqa: BLE001
                    logger.warning("canopen: error transition: %s", exc)


class _ErrorFrameListener:
    """A python-can listener on the network's notifier: error frames to the backend."""

    def __init__(self, backend: CanopenBackend) -> None:
        self.backend = backend

    def on_message_received(self, msg: Any) -> None:
        if msg.is_error_frame:
            self.backend.on_error_frame(msg)

    def __call__(self, msg: Any) -> None:
        self.on_message_received(msg)

    def stop(self) -> None:
        pass

    def on_error(self, exc: Exception) -> None:
        self.backend._trip(DriveFault("bus_error", None, None, f"receive: {exc}", time.monotonic()))


def make_canopen_backend(options: Mapping[str, Any], node: Any = None) -> CanopenBackend:
    """Entry point ``canopen``: the ``canopen_*`` options (:data:`CANOPEN_DEFAULTS`); K_t and the
    driver's counts/rev from ``robot_yaml`` (the driver's own robot parameters)."""
    from shoulder_ros.model.parameters import load_robot_parameters

    robot = load_robot_parameters(options.get("robot_yaml") or None)
    return CanopenBackend(CanopenSettings.from_options(options, robot.motor.torque_constant_nm_per_a,
                                                       robot.sensors.motor_counts_per_rev))
