"""motor_driver: the only node that touches hardware (through a backend).

Each loop tick (``rate_hz``, default 1 kHz, see :class:`~shoulder_ros.nodes.common.RateLoop`):

1. ask the :class:`~shoulder_ros.control.safety.SafetySupervisor` for the torque to send (zero when
   disabled or when the command watchdog expired, else the last command clipped to the torque and
   current limits), write it to the backend as a current set-point tau/K_t, and publish exactly
   that torque on ``motor_driver/applied`` (effort; position/velocity NaN; stamp = send time);
   With ``write_on_command`` (default) a valid command is applied the moment it arrives, which
   removes up to one period of latency, and the tick writes only when no command was written on
   arrival within the last 1.5 periods (commands stopped: the watchdog's zero torque still goes
   out at the loop rate); a tick write of the old command just before the new one arrives would
   otherwise take a synchronous device's step. ``motor_driver/applied`` is published for every
   write. The tick ignores ``deadlines_passed`` (see :class:`~shoulder_ros.nodes.common.RateLoop`).
2. a raw sample (counts, currents) is turned into ``joint_states`` as soon as it is available:
   on arrival for the ``sim`` backend, right after the write for the emulator (counts -> rad,
   current -> torque with K_t; shoulder_pitch, shoulder_yaw, motor_right, motor_left; link
   positions from the link encoders when fitted, else from the motor encoders through the ideal
   kinematics; velocities by filtered differences; link effort NaN; header stamp = sample time).

Commands: ``motor_commands`` (JointState effort, names motor_right, motor_left in any order) and
``effort_controller/commands`` (Float64MultiArray [motor_right, motor_left]). NaN/inf, unknown or
missing names and wrong sizes are refused with a throttled warning and counted; they never reach
the hardware and do not feed the watchdog. Service ``motor_driver/enable`` (std_srvs/SetBool).

Backends (parameter ``backend``): ``sim`` (hardware topics to plant_sim) or ``emulator`` (an
in-process device running the plant model ``emulator_model``, default ``full``).
"""
from __future__ import annotations

import array
import math
import time
from typing import Any

import numpy as np
from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray
from std_srvs.srv import SetBool
from diagnostic_msgs.msg import DiagnosticStatus

from shoulder_ros.control.safety import (CommandRejected, SafetySupervisor, TorqueLimiter, validate_array_command,
                                         validate_named_command)
from shoulder_ros.control.state_estimation import JointStateEstimator
from shoulder_ros.model.parameters import load_robot_parameters

from .backends import make_backend
from .common import (LATEST_SUB_QOS, CallbackCpu, JOINT_STATE_NAMES, MOTOR_JOINTS, PUB_QOS, DiagnosticsPublisher,
                     RateLoop, ThrottledLog, configure_realtime, declare_parameters, make_status, make_timing_trace,
                     normalize_overrides, now_ns, realtime_values, release_realtime, run_node, save_timing_trace,
                     set_stamp_ns, stamp_to_s, topic)

__all__ = ["MotorDriver", "DEFAULTS", "main"]

DEFAULTS: dict[str, Any] = {
    "backend": "sim",  # sim | emulator
    "emulator_model": "full",  # nominal | full | path to a model YAML
    "emulator_seed": 0,
    "robot_yaml": "",  # the driver's own parameters (K_t, counts/rev); "" = shipped robot.yaml
    "rate_hz": 1000.0,
    "loop_mode": "deadline",  # deadline (absolute monotonic deadlines) | timer (rcl timer, follows /clock), see nodes/common.py
    "loop_max_catch_up": 5,  # deadline mode: a backlog of up to this many periods runs late, back to back; older ones are skipped
    "torque_limit_nm": 2.0,  # per motor; the effective limit is min(this, K_t * current_limit_a)
    "current_limit_a": 20.0,
    "watchdog_timeout_s": 0.2,
    "start_enabled": True,
    "velocity_cutoff_hz": 100.0,
    "use_link_encoders": True,
    "write_on_command": True,  # apply a valid command at once (the next tick then skips its write)
    "hardware_timeout_s": 0.1,  # no sample for this long -> diagnostics ERROR
    "diagnostics_period_s": 1.0,
    "loop_stats_window_s": 10.0,  # loop rate/period/CPU statistics in diagnostics over this window
    "realtime_priority": 0,  # 1-99: SCHED_FIFO for every thread of the process (nodes/realtime.py); 0 = off
    "cpu_dma_latency_us": -1,  # >= 0: PM QoS CPU wake-up latency request (0 = idle CPUs poll; nodes/realtime.py); -1 = off
    "timing_trace_file": "",  # "" = off; else the loop's event times to this .npz at shutdown (nodes/timing_trace.py)
}


class MotorDriver(Node):
    """See the module docstring."""

    def __init__(self, *, context=None, parameter_overrides=None, node_name: str = "motor_driver", **kwargs) -> None:
        super().__init__(node_name, context=context, parameter_overrides=normalize_overrides(parameter_overrides),
                         **kwargs)
        p = self.params = declare_parameters(self, DEFAULTS)
        # applied: each hardware write (send stamp, torques); reading: each raw sample (arrival,
        # sample stamp, publish time of its joint_states)
        self.trace = make_timing_trace(self, p["timing_trace_file"], {
            "applied": ("stamp_s", "effort_right_nm", "effort_left_nm"),
            "reading": ("arrival_s", "stamp_s", "published_s")})
        self.robot = load_robot_parameters(p["robot_yaml"] or None)
        self.kt = self.robot.motor.torque_constant_nm_per_a
        self.supervisor = SafetySupervisor(TorqueLimiter(p["torque_limit_nm"], p["current_limit_a"], self.kt),
                                           p["watchdog_timeout_s"], enabled=p["start_enabled"])
        s = self.robot.sensors
        self.estimator = JointStateEstimator(s.motor_counts_per_rev, s.link_counts_per_rev, self.kt,
                                             p["velocity_cutoff_hz"], p["use_link_encoders"])
        self.backend = make_backend(p["backend"], self, emulator_model=p["emulator_model"],
                                    emulator_seed=p["emulator_seed"], dt_s=1.0 / p["rate_hz"])
        self._warn = ThrottledLog(self)
        self.callback_cpu = CallbackCpu()
        self._push = self.backend.set_reading_callback(self.callback_cpu.wrap(self._publish_reading))
        self.pub_states = self.create_publisher(JointState, topic("joint_states"), PUB_QOS)
        self.pub_applied = self.create_publisher(JointState, topic("motor_driver/applied"), PUB_QOS)
        self.create_subscription(JointState, topic("motor_commands"), self.callback_cpu.wrap(self._on_motor_commands),
                                 LATEST_SUB_QOS)
        self.create_subscription(Float64MultiArray, topic("effort_controller/commands"),
                                 self.callback_cpu.wrap(self._on_array_commands), LATEST_SUB_QOS)
        self.create_service(SetBool, "motor_driver/enable", self._on_enable)
        self._states_msg = JointState(name=list(JOINT_STATE_NAMES))
        self._applied_msg = JointState(name=list(MOTOR_JOINTS), position=[math.nan] * 2, velocity=[math.nan] * 2)
        self.last_reading_t: float | None = None
        self.last_applied = np.zeros(2)
        self.states_published = 0
        self.writes = 0
        self._last_command_write = -math.inf  # monotonic s of the last write on command arrival
        self._now = 0.0
        self.loop = RateLoop(self, p["rate_hz"], self._tick, p["loop_mode"],
                             p["loop_max_catch_up"])
        self.diagnostics = DiagnosticsPublisher(self, self._diagnostics, p["diagnostics_period_s"])
        # last, so a constructor that fails leaves the process's scheduling alone (threads started
        # later by these threads inherit SCHED_FIFO; in one process it applies to every node in it)
        self.realtime_setup, self._cpu_latency = configure_realtime(self, p["realtime_priority"],
                                                                    p["cpu_dma_latency_us"])

    # --- commands -------------------------------------------------------------------------------
    def _accept(self, make) -> None:
        try:
            torque = make()
        except CommandRejected as exc:
            self.supervisor.reject(str(exc))
            self._warn.warn(f"refused motor command: {exc}")
            return
        now = now_ns(self) * 1e-9
        self.supervisor.accept(now, torque)
        if self.params["write_on_command"]:
            self._write(now)
            self._last_command_write = time.monotonic()

    def _on_motor_commands(self, msg: JointState) -> None:
        self._accept(lambda: validate_named_command(msg.name, msg.effort, MOTOR_JOINTS))

    def _on_array_commands(self, msg: Float64MultiArray) -> None:
        self._accept(lambda: validate_array_command(msg.data, 2, "effort_controller/commands"))

    def _on_enable(self, request: SetBool.Request, response: SetBool.Response) -> SetBool.Response:
        self.supervisor.set_enabled(request.data)
        response.success = True
        response.message = "enabled" if request.data else "disabled"
        self.get_logger().info(f"amplifiers {response.message}")
        return response

    # --- loop -----------------------------------------------------------------------------------
    def _publish_reading(self, reading) -> None:
        """Counts/currents -> joint_states, published as soon as the sample is available."""
        arrival = time.time() if self.trace is not None else 0.0
        est = self.estimator.update(reading)
        self.last_reading_t = now_ns(self) * 1e-9
        m = self._states_msg
        set_stamp_ns(m.header.stamp, round(reading.stamp_s * 1e9))  # sample time on the device clock
        lp, lv, mp, mv = est.link_position_rad, est.link_velocity_rad_s, est.motor_position_rad, est.motor_velocity_rad_s
        m.position = array.array("d", (lp[0], lp[1], mp[0], mp[1]))
        m.velocity = array.array("d", (lv[0], lv[1], mv[0], mv[1]))
        m.effort = array.array("d", (math.nan, math.nan, est.motor_effort_nm[0], est.motor_effort_nm[1]))
        self.pub_states.publish(m)
        self.states_published += 1
        if self.trace is not None:
            self.trace.add("reading", arrival, reading.stamp_s, time.time())

    def _write(self, now_s: float) -> None:
        """Send the supervisor's output to the backend and publish exactly that on motor_driver/applied."""
        status = self.supervisor.output(now_s)
        applied = status.applied_nm
        enabled = status.enabled and not status.watchdog_expired
        self.backend.write(now_s, applied / self.kt, enabled)
        self.last_applied = applied
        a = self._applied_msg
        set_stamp_ns(a.header.stamp, now_ns(self))
        a.effort = array.array("d", (applied[0], applied[1]))
        self.pub_applied.publish(a)
        if self.trace is not None:
            self.trace.add("applied", stamp_to_s(a.header.stamp), applied[0], applied[1])
        self.last_status = status
        self.writes += 1

    def _tick(self, now_s: float, deadlines: int) -> None:
        self._now = now_s
        # While commands arrive (written on arrival within the last 1.5 periods) the tick does not
        # write: a tick write of the previous command just before the new one arrives would take a
        # synchronous device's step (plant_sim sync: command) and delay the new one by a period.
        # When commands stop, the tick writes the supervisor's output (the watchdog's zero torque).
        if time.monotonic() - self._last_command_write > 1.5 * self.loop.period_s:
            self._write(now_s)
        if not self._push:
            reading = self.backend.read()
            if reading is not None:
                self._publish_reading(reading)

    # --- diagnostics ----------------------------------------------------------------------------
    def _diagnostics(self) -> list[DiagnosticStatus]:
        sup = self.supervisor
        st = getattr(self, "last_status", None)
        level, msg = DiagnosticStatus.OK, "ok"
        stale_hw = self.last_reading_t is None or (self._now - self.last_reading_t) > self.params["hardware_timeout_s"]
        if not sup.enabled:
            level, msg = DiagnosticStatus.WARN, "disabled"
        elif st is not None and st.watchdog_expired:
            level, msg = DiagnosticStatus.WARN, "watchdog: no valid command, zero torque"
        if stale_hw:
            level, msg = DiagnosticStatus.ERROR, "no encoder data from the hardware"
        values = {"backend": self.backend.name, "enabled": sup.enabled,
                  "watchdog_expired": bool(st.watchdog_expired) if st else True,
                  "watchdog_trips": sup.watchdog.trips, "commands_accepted": sup.accepted,
                  "commands_rejected": sup.rejected, "last_reject_reason": sup.last_reject_reason,
                  "saturated_ticks": sup.saturations, "torque_limit_nm": sup.limiter.limit_nm,
                  "applied_right_nm": float(self.last_applied[0]), "applied_left_nm": float(self.last_applied[1]),
                  "joint_states_published": self.states_published, "hardware_writes": self.writes, "rate_hz": self.params["rate_hz"],
                  "watchdog_timeout_s": self.params["watchdog_timeout_s"]}
        values.update(self.loop.stats())
        values.update(realtime_values(self.realtime_setup, self.callback_cpu))
        values.update({f"window_{k}": v for k, v in self.loop.window_stats(self.params["loop_stats_window_s"]).items()})
        values.update(self.backend.status())
        return [make_status(f"{self.get_name()}: driver", level, msg, values)]

    def destroy_node(self) -> None:
        self.loop.stop()
        try:
            save_timing_trace(self, self.trace)
            self.backend.close()
        finally:
            release_realtime(self._cpu_latency)
            super().destroy_node()


def main(args=None) -> None:
    run_node(MotorDriver, args)


if __name__ == "__main__":
    main()
