"""plant_sim: the plant model (``shoulder_ros.model.Plant``) on a fixed-rate loop behind the
hardware-level topics of ``msg_config/contract.yaml``.

- subscribes ``hw/current_setpoint`` (JointState effort, A, names motor_right, motor_left) and
  ``hw/enable`` (Bool). The torque command to the plant is K_t (of this model) times the set-point
  current, held between set-points; a set-point older than ``setpoint_timeout_s`` is dropped to
  zero (the drive's own watchdog).
- the steps (``sync: clock``; in ``command`` mode the same while no set-points arrive, see below):
  every tick advances the plant by ``1/rate_hz`` times the periods it serves (``deadlines_passed``
  of :class:`~shoulder_ros.nodes.loop.RateLoop`), up to ``max_catchup_steps``, so simulated time
  keeps pace with wall time; beyond that the periods are dropped and counted, so under overload
  simulated time slows down instead of integrating long stretches under a stale command, which
  destabilised the loop. In deadline mode the loop itself runs a late tick at once and a backlog of
  up to ``loop_max_catch_up`` periods back to back (one step each, with the set-points that
  arrived in between); only older skipped periods reach a tick as ``deadlines_passed`` > 1. So
  ``steps + dropped_steps`` is the number of loop periods elapsed in either case (a stall of more
  than ``RateLoop.RESYNC_PERIODS`` included: one tick reports it whole). Every step
  event (a tick, or a set-point in ``command`` mode) then samples the sensor model and publishes ``hw/encoders`` (JointState: names motor_right, motor_left [, shoulder_pitch,
  shoulder_yaw]; position = raw counts; effort = measured current (A) for the motors, NaN for link
  encoders; velocity NaN; header stamp = sample time on the simulated device's clock, start time +
  simulated time, which equals wall time while the loop keeps up; ``stamp_clock: wall`` stamps with
  the node clock instead, for wall-clock latency measurements) and, every ``true_state_every`` ticks,
  ``plant_sim/true_state`` (every true signal, names ``<body>/<quantity>`` in ``position``).
- ``plant_sim/applied`` (JointState, names motor_right, motor_left; effort = the motor torque the
  integrator used, N m = K_t x the held set-point current, 0 while the amplifiers are disabled;
  position, velocity NaN; the units and names of ``motor_driver/applied``): one message per step
  event that ran steps, published right after its ``hw/encoders`` sample, stamped with the device
  time at which those steps *started* (the stamp of the sample before them, as the driver stamps
  ``motor_driver/applied``), so held from its stamp to the next one it is the plant's input of
  every step, exactly. It is the device's own report of what it applied (a drive's torque actual,
  CiA 402 0x6077): the driver's ``motor_driver/applied`` is what it *wrote*, and when it writes
  twice before the device's next sample (both stamped with the same device time) it cannot know
  which one the device stepped with; ``recording_from_bag`` prefers this topic when recorded.
  Limits: the torque is the integrator's command input (K_t of this model: the driver's torque
  when the model's robot K_t is the driver's); a disabled amplifier reads as 0 N m, which is the
  same input for the ideal amplifier but not for ``motor_electrical`` (disabling also clears the
  current loop's state).
- ``publish_clock``: the simulated time is published on ``/clock`` (rosgraph_msgs/Clock) and used
  as the stamp; ``realtime_factor`` r scales the loop rate (the loop period is 1/(r rate_hz) of
  wall time while each tick still advances 1/rate_hz of simulated time). Nodes that should follow
  it run with ``use_sim_time:=true`` and ``loop_mode:=timer``.
- ``sync`` (:class:`~shoulder_ros.sim.device_sync.SyncStepper`, which has the precise rules):
  ``command`` (default) slaves the device clock to the driver like a synchronous fieldbus (EtherCAT
  distributed clocks, ros2_control's read/update/write cycle): a set-point arriving when the next
  step is due (at least half a period after the previous step run by a set-point, and simulated
  time then not more than one period ahead of the loop's wall-time grid) runs that step at once
  with the new set-point and publishes the measurement; later set-points of the same period are
  latched for the next step.
  The loop then only keeps the books, and steps by itself (as in ``clock``) when no set-point came
  for 1.5 periods (driver stopped, watchdog, startup) or a step is overdue beyond the one left for
  the driver. ``clock``: the loop steps, set-points are held until its next tick, so a measurement
  waits for that tick (its phase relative to the driver is set by the process start times: 0-1
  period, 0.5 on average, and a set-point just missing the tick waits a whole period). Default
  ``command`` because it removes that wait, as a synchronous device does, without changing the
  time accounting: steps + dropped steps still equal the loop periods elapsed, within one period
  (``benchmarks/ros_loop.py``, one process: command -> first measurement that used it p50 0.57-1.13
  ms against 1.80-2.11 ms with ``clock``, on a loaded machine). Simulated time may then run up to one
  period ahead of the loop's grid, so ``device`` stamps may lead wall time by up to a period. With
  ``publish_clock``, ``realtime_factor`` != 1 or ``use_sim_time`` the device is not on wall time and
  ``clock`` is used whatever ``sync`` says (diagnostics ``sync``).
- One clock (device time): the device is a :class:`~shoulder_ros.sim.device.SimulatedDevice`; its
  clock (start + simulated time) stamps every ``hw/encoders`` sample, and the driver stamps the
  torques it applies with it too, so every message an analysis uses is on the device clock. When
  the host cannot keep real time the device clock slows down for everyone (dropped periods are
  not integrated); each drop is logged as a gap in device time, published in diagnostics
  (``gaps``: ``t0:t1:reason`` items separated by ``;``, device-clock seconds, the gaps since the
  previous diagnostics; ``gaps_total``; ``device_time_s``; ``lag_s`` = wall minus device clock),
  which ``recording_from_bag`` turns into ``meta["bad_spans"]``.
- ``sync: lockstep`` (the lockstep stack, :mod:`shoulder_ros.nodes.lockstep`): every set-point runs
  exactly one step and publishes its sample; the loop never steps (:meth:`PlantSim.prime` publishes
  the first sample).
- Overruns (ticks that served more than one period) and dropped steps are counted in diagnostics.
"""
from __future__ import annotations

import array
import math
import time
from typing import Any

import numpy as np
from diagnostic_msgs.msg import DiagnosticStatus
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool

from shoulder_ros.model.plant import PlantStream
from shoulder_ros.sim.device import SimulatedDevice, format_gaps
from shoulder_ros.sim.device_sync import SYNC_MODES, SyncStepper

from .contract import (CMD_SUB_QOS, DEVICE_APPLIED, LOOP_SUB_QOS, MOTOR_JOINTS, PUB_QOS, NameIndex, hw_topic, s_to_stamp,
                       set_stamp_ns, stamp_to_s)
from .loop import now_ns
from .local_delivery import loop_publisher, loop_subscription
from .loop_node import LoopNode
from .shutdown import run_node

__all__ = ["PlantSim", "DEFAULTS", "main"]


class PlantSim(LoopNode):
    """See the module docstring."""

    NODE_DEFAULTS: dict[str, Any] = {
        "model": "nominal",  # nominal | full | path to a model YAML
        "seed": 0,
        "realtime_factor": 1.0,
        "publish_clock": False,
        "initial_pitch_deg": 0.0,
        "initial_yaw_deg": 0.0,
        "stamp_clock": "device",  # device: start + simulated time | wall: node clock at sampling
        "true_state_every": 10,  # publish plant_sim/true_state every N ticks (100 Hz)
        "setpoint_timeout_s": 0.1,
        "max_catchup_steps": 3,  # more missed periods are dropped (sim time slows) rather than integrated open-loop
        "sync": "command",  # command: a set-point runs the due step at once (device clock slaved to the driver) | clock: own loop only
    }
    # sample: each measurement published (header stamp and system time of arrival of the set-point
    # that triggered it, NaN for a step of the own loop; publish time; steps run)
    TRACE_CHANNELS = {"sample": ("setpoint_stamp_s", "setpoint_arrival_s", "published_s", "steps")}
    DIAGNOSTICS_KIND = "plant"

    def __init__(self, *, context=None, parameter_overrides=None, node_name: str = "plant_sim", **kwargs) -> None:
        super().__init__(node_name, context=context, parameter_overrides=parameter_overrides, **kwargs)
        p = self.params
        if not p["realtime_factor"] > 0:
            raise ValueError("realtime_factor must be positive")
        if p["stamp_clock"] not in ("device", "wall"):
            raise ValueError(f"stamp_clock must be 'device' or 'wall', got {p['stamp_clock']!r}")
        if p["sync"] not in SYNC_MODES + ("lockstep",):
            raise ValueError(f"sync must be one of {SYNC_MODES + ('lockstep',)}, got {p['sync']!r}")
        self._setpoint_stamp_s = self._setpoint_wall_s = math.nan
        self.dt_s = 1.0 / p["rate_hz"]
        self.device = SimulatedDevice(p["model"], self.dt_s, seed=p["seed"],
                                      initial_pitch_rad=math.radians(p["initial_pitch_deg"]),
                                      initial_yaw_rad=math.radians(p["initial_yaw_deg"]))
        self.cfg = self.device.cfg
        self.plant = self.device.plant
        self.sensors = self.device.sensors
        self.kt = self.device.kt
        self._origin_set = False
        # slaving the device clock to set-point arrivals needs a real-time device on wall time: not
        # when plant_sim is the time source (/clock, realtime_factor) or itself follows /clock
        sim_time = bool(self.get_parameter("use_sim_time").value)
        self.sync_mode = ("clock" if p["publish_clock"] or p["realtime_factor"] != 1.0 or sim_time
                          else p["sync"])
        if self.sync_mode != p["sync"]:
            self.get_logger().info("sync: command needs real time on the wall clock (no publish_clock, "
                                   "realtime_factor 1, no use_sim_time); stepping on the own clock")
        self.stepper = SyncStepper(self.dt_s, "clock" if self.sync_mode == "lockstep" else self.sync_mode,
                                   p["max_catchup_steps"])
        self.overrun_ticks = 0
        self.setpoint_timeouts = 0
        self.gaps_total = 0
        self._setpoint_t: float | None = None
        self._link = self.device.link_encoders
        names = list(MOTOR_JOINTS) + (["shoulder_pitch", "shoulder_yaw"] if self._link else [])
        n = len(names)
        self._enc = JointState(name=names, velocity=[math.nan] * n)
        self._setpoint_index = NameIndex(MOTOR_JOINTS)
        self._true = JointState(name=list(self.signals))
        self._true.velocity = [math.nan] * len(self.signals)
        self._true.effort = [math.nan] * len(self.signals)
        self.pub_enc = loop_publisher(self, JointState, hw_topic("hw/encoders"), PUB_QOS)
        self.pub_true = loop_publisher(self, JointState, hw_topic("plant_sim/true_state"), PUB_QOS)
        self._applied = JointState(name=list(MOTOR_JOINTS), position=[math.nan] * 2, velocity=[math.nan] * 2)
        self._prev_stamp_ns: int | None = None  # the stamp of the latest hw/encoders sample (ns)
        self.pub_applied = loop_publisher(self, JointState, DEVICE_APPLIED, PUB_QOS)
        self.pub_clock = self.create_publisher(Clock, "/clock", PUB_QOS) if p["publish_clock"] else None
        loop_subscription(self, JointState, hw_topic("hw/current_setpoint"), self.guarded(self._on_setpoint),
                          LOOP_SUB_QOS)
        loop_subscription(self, Bool, hw_topic("hw/enable"), self.guarded(self._on_enable), CMD_SUB_QOS)
        self.start_loop(self._tick, p["rate_hz"] * p["realtime_factor"])

    # --- the device's state, as views ---------------------------------------------------------------
    @property
    def x(self) -> np.ndarray:
        return self.device.x

    @x.setter
    def x(self, value: np.ndarray) -> None:
        self.device.x = value

    @property
    def current_a(self) -> np.ndarray:
        """The held set-point currents (A, [right, left])."""
        return np.array(self.device.current_a)

    @current_a.setter
    def current_a(self, value) -> None:
        self.device.set_setpoint(value, self.device.enabled)

    @property
    def enabled(self) -> bool:
        return self.device.enabled

    @enabled.setter
    def enabled(self, value: bool) -> None:
        self.device.set_setpoint(self.device.current_a, value)

    @property
    def steps(self) -> int:
        return self.device.steps

    @property
    def sim_time_s(self) -> float:
        return self.device.sim_time_s

    @property
    def dropped_steps(self) -> int:
        return self.stepper.dropped

    @property
    def signals(self) -> dict[str, float]:
        """Every true signal after the latest step (``<body>/<quantity>``, SI units), named on demand."""
        return PlantStream.as_signals(self.device.outputs)

    # --- callbacks and loop -------------------------------------------------------------------------
    def _on_setpoint(self, msg: JointState) -> None:
        try:
            cur = self._setpoint_index(msg, "effort")
        except (KeyError, IndexError):
            return
        if math.isfinite(cur[0]) and math.isfinite(cur[1]):
            self.current_a = cur
            if self.sync_mode == "lockstep":  # every set-point is one step (the lockstep stack)
                self._advance(1)
                return
            self._setpoint_t = t = time.monotonic()
            if self.stepper.on_setpoint(t):  # sync: command, the step was due: run it now
                if self.trace is not None:
                    self._setpoint_wall_s = time.time() - (time.monotonic() - t)  # the arrival
                    self._setpoint_stamp_s = stamp_to_s(msg.header.stamp)
                self._advance(1)
                self._setpoint_stamp_s = self._setpoint_wall_s = math.nan

    def _on_enable(self, msg: Bool) -> None:
        self.enabled = bool(msg.data)

    def prime(self) -> None:
        """Publish the sample of the current state without stepping (the lockstep stack's first
        read: the state at the device clock's origin)."""
        def sample() -> None:
            with self.lock:
                self._advance(0)
        self.as_callback(sample)

    def _tick(self, now_s: float, deadlines: int) -> None:
        if self.sync_mode == "lockstep":
            return
        if deadlines > 1:
            self.overrun_ticks += 1
        t = time.monotonic()
        if self._setpoint_t is not None and t - self._setpoint_t > self.params["setpoint_timeout_s"]:
            self.current_a = np.zeros(2)
            self._setpoint_t = None
            self.setpoint_timeouts += 1
        dropped0 = self.stepper.dropped
        n = self.stepper.on_tick(t, deadlines)
        dropped = self.stepper.dropped - dropped0
        if n or dropped or self.sync_mode == "clock":  # clock: a measurement every tick, as before
            self._advance(n, dropped)

    def _advance(self, n: int, dropped: int = 0) -> None:
        """Run ``n`` steps under the held set-point (``dropped`` periods not run are logged as a
        gap), then sample and publish the measurement."""
        dev = self.device
        if not self._origin_set and self.pub_clock is None:  # the device clock starts at the first step
            if dev.steps == 0:
                dev.set_origin(now_ns(self) * 1e-9)
            self._origin_set = True
        dev.advance(n, dropped)
        m = dev.sample_raw()
        e = self._enc
        if self.pub_clock is not None:
            stamp = s_to_stamp(dev.sim_time_s)
            self.pub_clock.publish(Clock(clock=stamp))
            e.header.stamp = stamp
        elif self.params["stamp_clock"] == "wall":
            set_stamp_ns(e.header.stamp, now_ns(self))
        else:  # the simulated device's clock: wall time at the first step + simulated time
            set_stamp_ns(e.header.stamp, dev.device_time_ns)
        if self._link:  # m: counts of motor_right, motor_left, shoulder_pitch, shoulder_yaw; currents right, left
            e.position = array.array("d", m[:4])
            e.effort = array.array("d", (m[4], m[5], math.nan, math.nan))
        else:  # m: counts of motor_right, motor_left; currents right, left
            e.position = array.array("d", m[:2])
            e.effort = array.array("d", m[2:])
        self.pub_enc.publish(e)
        stamp_ns = e.header.stamp.sec * 1_000_000_000 + e.header.stamp.nanosec
        for ap in dev.take_applied():  # one per advance that ran steps (published after its sample)
            a = self._applied
            if self.pub_clock is None and self.params["stamp_clock"] != "wall":
                set_stamp_ns(a.header.stamp, ap.stamp_ns)  # device time at the steps' start
            elif self.pub_clock is not None:
                set_stamp_ns(a.header.stamp, ap.stamp_ns - dev.origin_ns)  # simulated time
            else:  # wall stamps: the sample the steps started from (now, before the first one)
                set_stamp_ns(a.header.stamp, self._prev_stamp_ns if self._prev_stamp_ns is not None else stamp_ns)
            a.effort = array.array("d", ap.torque_nm)
            self.pub_applied.publish(a)
        self._prev_stamp_ns = stamp_ns
        if self.trace is not None:
            self.trace.add("sample", self._setpoint_stamp_s, self._setpoint_wall_s, time.time(), n)
        if n and dev.steps % max(1, self.params["true_state_every"]) < n:
            t = self._true
            t.header.stamp = e.header.stamp
            t.position = array.array("d", dev.outputs)  # layout.OUTPUT_NAMES order, as the names of self._true
            self.pub_true.publish(t)

    def status(self) -> tuple[int, str, dict[str, Any]]:
        level, msg = DiagnosticStatus.OK, "ok"
        if self.dropped_steps:
            level, msg = DiagnosticStatus.WARN, "simulation fell behind real time (steps dropped)"
        gaps = self.device.take_gaps()
        self.gaps_total += len(gaps)
        dev_t = self.device.device_time_s
        sig = self.signals
        values = {"model": self.cfg.name, "sim_time_s": self.sim_time_s, "steps": self.steps,
                  "overrun_ticks": self.overrun_ticks, "dropped_steps": self.dropped_steps,
                  **self.stepper.stats(), "sync": self.sync_mode,  # the mode in force (lockstep too)
                  "enabled": self.enabled, "setpoint_timeouts": self.setpoint_timeouts,
                  "current_right_a": float(self.current_a[0]), "current_left_a": float(self.current_a[1]),
                  "pitch_deg": math.degrees(sig["shoulder_pitch/position"]),
                  "yaw_deg": math.degrees(sig["shoulder_yaw/position"]),
                  "realtime_factor": self.params["realtime_factor"],
                  "device_time_s": f"{dev_t:.6f}", "lag_s": (now_ns(self) * 1e-9 - dev_t) if self._origin_set else 0.0,
                  "gaps": format_gaps(gaps), "gaps_total": self.gaps_total}
        return level, msg, values


DEFAULTS: dict[str, Any] = PlantSim.defaults()


def main(args=None) -> None:
    run_node(PlantSim, args)


if __name__ == "__main__":
    main()
