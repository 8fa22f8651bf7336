"""plant_sim: the plant model (``shoulder_ros.model.Plant``) on a fixed-rate loop behind the
hardware-level topics of ``msg_config/contract.yaml``.

- subscribes ``hw/current_setpoint`` (JointState effort, A, names motor_right, motor_left) and
  ``hw/enable`` (Bool). The torque command to the plant is K_t (of this model) times the set-point
  current, held between set-points; a set-point older than ``setpoint_timeout_s`` is dropped to
  zero (the drive's own watchdog).
- the steps (``sync: clock``; in ``command`` mode the same while no set-points arrive, see below):
  every tick advances the plant by ``1/rate_hz`` times the periods it serves (``deadlines_passed``
  of :class:`~shoulder_ros.nodes.common.RateLoop`), up to ``max_catchup_steps``, so simulated time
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
- ``publish_clock``: the simulated time is published on ``/clock`` (rosgraph_msgs/Clock) and used
  as the stamp; ``realtime_factor`` r scales the loop rate (the loop period is 1/(r rate_hz) of
  wall time while each tick still advances 1/rate_hz of simulated time). Nodes that should follow
  it run with ``use_sim_time:=true`` and ``loop_mode:=timer``.
- ``sync`` (:class:`~shoulder_ros.control.device_sync.SyncStepper`, which has the precise rules):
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
- Overruns (ticks that served more than one period) and dropped steps are counted in diagnostics.
"""
from __future__ import annotations

import array
import math
import time
from typing import Any

import numpy as np
from diagnostic_msgs.msg import DiagnosticStatus
from rclpy.node import Node
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool

from shoulder_ros.control.device_sync import SYNC_MODES, SyncStepper
from shoulder_ros.model import Plant, SensorModel, load_model
from shoulder_ros.model.plant import PlantStream

from .common import (LOOP_SUB_QOS, CallbackCpu, MOTOR_JOINTS, PUB_QOS, CMD_SUB_QOS, DiagnosticsPublisher, NameIndex,
                     RateLoop, configure_realtime, declare_parameters, hw_topic, make_status, make_timing_trace,
                     normalize_overrides, now_ns, realtime_values, release_realtime, run_node, s_to_stamp,
                     save_timing_trace, set_stamp_ns, stamp_to_s)

__all__ = ["PlantSim", "DEFAULTS", "main"]

DEFAULTS: dict[str, Any] = {
    "model": "nominal",  # nominal | full | path to a model YAML
    "seed": 0,
    "rate_hz": 1000.0,
    "realtime_factor": 1.0,
    "publish_clock": False,
    "loop_mode": "deadline",  # deadline (absolute monotonic deadlines) | timer (rcl timer, follows /clock), see nodes/common.py
    "loop_max_catch_up": 5,  # deadline mode: a backlog of up to this many periods runs late, back to back; older ones are skipped
    "initial_pitch_deg": 0.0,
    "initial_yaw_deg": 0.0,
    "stamp_clock": "device",  # device: start + simulated time | wall: node clock at sampling
    "true_state_every": 10,  # publish plant_sim/true_state every N ticks (100 Hz)
    "setpoint_timeout_s": 0.1,
    "max_catchup_steps": 3,  # more missed periods are dropped (sim time slows) rather than integrated open-loop
    "sync": "command",  # command: a set-point runs the due step at once (device clock slaved to the driver) | clock: own loop only
    "diagnostics_period_s": 1.0,
    "loop_stats_window_s": 10.0,  # loop rate/period/CPU statistics in diagnostics over this window
    "realtime_priority": 0,  # 1-99: SCHED_FIFO for every thread of the process (nodes/realtime.py); 0 = off
    "cpu_dma_latency_us": -1,  # >= 0: PM QoS CPU wake-up latency request (0 = idle CPUs poll; nodes/realtime.py); -1 = off
    "timing_trace_file": "",  # "" = off; else the loop's event times to this .npz at shutdown (nodes/timing_trace.py)
}


class PlantSim(Node):
    """See the module docstring."""

    def __init__(self, *, context=None, parameter_overrides=None, node_name: str = "plant_sim", **kwargs) -> None:
        super().__init__(node_name, context=context, parameter_overrides=normalize_overrides(parameter_overrides),
                         **kwargs)
        p = self.params = declare_parameters(self, DEFAULTS)
        if not p["realtime_factor"] > 0:
            raise ValueError("realtime_factor must be positive")
        # sample: each measurement published (header stamp and system time of arrival of the set-point
        # that triggered it, NaN for a step of the own loop; publish time; steps run)
        self.trace = make_timing_trace(self, p["timing_trace_file"], {
            "sample": ("setpoint_stamp_s", "setpoint_arrival_s", "published_s", "steps")})
        self._setpoint_stamp_s = self._setpoint_wall_s = math.nan
        self.cfg = load_model(p["model"])
        self.plant = Plant(self.cfg)
        self.sensors = SensorModel(self.cfg, seed=p["seed"])
        self.kt = self.cfg.robot.motor.torque_constant_nm_per_a
        self.dt_s = 1.0 / p["rate_hz"]
        self.x = self.plant.rest_state(pitch_rad=math.radians(p["initial_pitch_deg"]),
                                       yaw_rad=math.radians(p["initial_yaw_deg"]))
        self.sim_time_s = 0.0
        self._t0_ns: int | None = None  # device clock origin (system time at the first tick, ns)
        if p["stamp_clock"] not in ("device", "wall"):
            raise ValueError(f"stamp_clock must be 'device' or 'wall', got {p['stamp_clock']!r}")
        if p["sync"] not in SYNC_MODES:
            raise ValueError(f"sync must be one of {SYNC_MODES}, got {p['sync']!r}")
        # slaving the device clock to set-point arrivals needs a real-time device on wall time: not
        # when plant_sim is the time source (/clock, realtime_factor) or itself follows /clock
        sim_time = bool(self.get_parameter("use_sim_time").value)
        self.sync_mode = ("clock" if p["publish_clock"] or p["realtime_factor"] != 1.0 or sim_time
                          else p["sync"])
        if self.sync_mode != p["sync"]:
            self.get_logger().info("sync: command needs real time on the wall clock (no publish_clock, "
                                   "realtime_factor 1, no use_sim_time); stepping on the own clock")
        self.stepper = SyncStepper(self.dt_s, self.sync_mode, p["max_catchup_steps"])
        self.steps = 0
        self.overrun_ticks = 0
        self.setpoint_timeouts = 0
        self.current_a = np.zeros(2)
        self.enabled = False
        self._setpoint_t: float | None = None
        # the per-sample path: fixed-dt stepping with preallocated buffers; the true signals of the
        # latest step are kept as a row (layout.OUTPUT_NAMES order) and named only on demand
        self._stream = self.plant.stream(self.dt_s)
        self._y: list[float] = self._stream.outputs(self.x, 0.0, 0.0, False).tolist()
        self._link = bool(self.sensors.link_encoders)
        names = list(MOTOR_JOINTS) + (["shoulder_pitch", "shoulder_yaw"] if self._link else [])
        n = len(names)
        self._enc = JointState(name=names, velocity=[math.nan] * n)
        self._setpoint_index = NameIndex(MOTOR_JOINTS)
        self._true = JointState(name=list(self.signals))
        self._true.velocity = [math.nan] * len(self.signals)
        self._true.effort = [math.nan] * len(self.signals)
        self.pub_enc = self.create_publisher(JointState, hw_topic("hw/encoders"), PUB_QOS)
        self.pub_true = self.create_publisher(JointState, hw_topic("plant_sim/true_state"), PUB_QOS)
        self.pub_clock = self.create_publisher(Clock, "/clock", PUB_QOS) if p["publish_clock"] else None
        self.callback_cpu = CallbackCpu()
        self.create_subscription(JointState, hw_topic("hw/current_setpoint"), self.callback_cpu.wrap(self._on_setpoint),
                                 LOOP_SUB_QOS)
        self.create_subscription(Bool, hw_topic("hw/enable"), self._on_enable, CMD_SUB_QOS)
        self.loop = RateLoop(self, p["rate_hz"] * p["realtime_factor"], self._tick, p["loop_mode"],
                             p["loop_max_catch_up"])
        self.diagnostics = DiagnosticsPublisher(self, self._diagnostics, p["diagnostics_period_s"])
        # last, so a constructor that fails leaves the process's scheduling alone (threads started
        # later by these threads inherit SCHED_FIFO; in one process it applies to every node in it)
        self.realtime_setup, self._cpu_latency = configure_realtime(self, p["realtime_priority"],
                                                                    p["cpu_dma_latency_us"])

    def _on_setpoint(self, msg: JointState) -> None:
        try:
            cur = self._setpoint_index(msg, "effort")
        except (KeyError, IndexError):
            return
        if math.isfinite(cur[0]) and math.isfinite(cur[1]):
            self.current_a = cur
            self._setpoint_t = t = time.monotonic()
            if self.stepper.on_setpoint(t):  # sync: command, the step was due: run it now
                if self.trace is not None:
                    self._setpoint_wall_s = time.time() - (time.monotonic() - t)  # the arrival
                    self._setpoint_stamp_s = stamp_to_s(msg.header.stamp)
                self._advance(1)
                self._setpoint_stamp_s = self._setpoint_wall_s = math.nan

    def _on_enable(self, msg: Bool) -> None:
        self.enabled = bool(msg.data)

    @property
    def dropped_steps(self) -> int:
        return self.stepper.dropped

    @property
    def signals(self) -> dict[str, float]:
        """Every true signal after the latest step (``<body>/<quantity>``, SI units), named on demand
        (the values of ``Plant.signals`` at the state and command of that step)."""
        return PlantStream.as_signals(self._y)

    def _tick(self, now_s: float, deadlines: int) -> None:
        if deadlines > 1:
            self.overrun_ticks += 1
        t = time.monotonic()
        if self._setpoint_t is not None and t - self._setpoint_t > self.params["setpoint_timeout_s"]:
            self.current_a = np.zeros(2)
            self._setpoint_t = None
            self.setpoint_timeouts += 1
        n = self.stepper.on_tick(t, deadlines)
        if n or self.sync_mode == "clock":  # clock: a measurement every tick, as before
            self._advance(n)

    def _advance(self, n: int) -> None:
        """Run ``n`` steps under the held set-point, then sample and publish the measurement."""
        kt = self.kt
        tau_r, tau_l = kt * float(self.current_a[0]), kt * float(self.current_a[1])
        enabled = self.enabled
        stream = self._stream
        for _ in range(n):
            self.x = stream.step(self.x, tau_r, tau_l, enabled, self.sim_time_s)
            self.sim_time_s += self.dt_s
            self.steps += 1
        y = self._y = stream.outputs(self.x, tau_r, tau_l, enabled).tolist()
        m = self.sensors.sample_outputs(self.sim_time_s, y)
        e = self._enc
        if self.pub_clock is not None:
            stamp = s_to_stamp(self.sim_time_s)
            self.pub_clock.publish(Clock(clock=stamp))
            e.header.stamp = stamp
        elif self.params["stamp_clock"] == "wall":
            set_stamp_ns(e.header.stamp, now_ns(self))
        else:  # the simulated device's clock: wall time at the first tick + simulated time (lags wall
            if self._t0_ns is None:  # time when steps are dropped, so velocities from differences stay right)
                self._t0_ns = now_ns(self) - round(self.sim_time_s * 1e9)
            set_stamp_ns(e.header.stamp, self._t0_ns + round(self.sim_time_s * 1e9))
        if self._link:  # m: counts of motor_right, motor_left, shoulder_pitch, shoulder_yaw; currents right, left
            e.position = array.array("d", m[:4])
            e.effort = array.array("d", (m[4], m[5], math.nan, math.nan))
        else:  # m: counts of motor_right, motor_left; currents right, left
            e.position = array.array("d", m[:2])
            e.effort = array.array("d", m[2:])
        self.pub_enc.publish(e)
        if self.trace is not None:
            self.trace.add("sample", self._setpoint_stamp_s, self._setpoint_wall_s, time.time(), n)
        if self.steps % max(1, self.params["true_state_every"]) < n:
            t = self._true
            t.header.stamp = e.header.stamp
            t.position = array.array("d", y)  # layout.OUTPUT_NAMES order, as the names of self._true
            self.pub_true.publish(t)

    def _diagnostics(self) -> list[DiagnosticStatus]:
        level, msg = DiagnosticStatus.OK, "ok"
        if self.dropped_steps:
            level, msg = DiagnosticStatus.WARN, "simulation fell behind real time (steps dropped)"
        values = {"model": self.cfg.name, "sim_time_s": self.sim_time_s, "steps": self.steps,
                  "overrun_ticks": self.overrun_ticks, "dropped_steps": self.dropped_steps,
                  **self.stepper.stats(),
                  "enabled": self.enabled, "setpoint_timeouts": self.setpoint_timeouts,
                  "current_right_a": float(self.current_a[0]), "current_left_a": float(self.current_a[1]),
                  "pitch_deg": math.degrees(self.signals["shoulder_pitch/position"]),
                  "yaw_deg": math.degrees(self.signals["shoulder_yaw/position"]),
                  "realtime_factor": self.params["realtime_factor"]}
        values.update(self.loop.stats())
        values.update(realtime_values(self.realtime_setup, self.callback_cpu))
        values.update({f"window_{k}": v for k, v in self.loop.window_stats(self.params["loop_stats_window_s"]).items()})
        return [make_status(f"{self.get_name()}: plant", level, msg, values)]

    def destroy_node(self) -> None:
        self.loop.stop()
        try:
            save_timing_trace(self, self.trace)
        finally:
            release_realtime(self._cpu_latency)
            super().destroy_node()


def main(args=None) -> None:
    run_node(PlantSim, args)


if __name__ == "__main__":
    main()
