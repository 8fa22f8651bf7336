"""joint_controller: joint PD + gravity/spring compensation -> ``motor_commands``.

Subscribes ``joint_states`` and ``joint_command`` (JointState targets for shoulder_pitch and/or
shoulder_yaw: position, optional velocity and effort feed-forward, same length as the names when
given). Publishes ``motor_commands`` (JointState effort in N m, names motor_right, motor_left) at
``rate_hz`` with the law of :class:`shoulder_ros.control.joint_pd.JointPDController` (saturation,
target clamping inside the joint limits minus ``limit_margin_deg``, no pushing into a stop).

Until the first ``joint_command`` the target is the first measured posture (hold). When
``joint_states`` is older than ``state_timeout_s`` no command is published (the driver's watchdog
then zeroes the torque) and diagnostics say so. Bad ``joint_command`` messages (unknown names, NaN,
inf, size mismatch) are refused with a throttled warning.

Identification: ``excitation`` = none | multisine | chirp | sweep | pitch_excursion | high_torque
(see :mod:`shoulder_ros.control.excitation`) runs that trajectory once, centred on the hold posture,
``excitation_delay_s`` after the first joint state; ``joint_command`` is ignored while it runs.

Each tick computes from the newest joint state and the node clock (excitation time included), so
it ignores ``deadlines_passed``: ticks a late loop runs back to back to catch up (see
:class:`~shoulder_ros.nodes.common.RateLoop`) publish the command for the current time.
"""
from __future__ import annotations

import array
import math
import time
from typing import Any

import numpy as np
from diagnostic_msgs.msg import DiagnosticStatus
from rclpy.node import Node
from sensor_msgs.msg import JointState

from shoulder_ros.control.excitation import make_excitation
from shoulder_ros.control.joint_pd import JointFeedback, JointPDController
from shoulder_ros.control.safety import CommandRejected
from shoulder_ros.model.parameters import load_robot_parameters

from .common import (CMD_SUB_QOS, CallbackCpu, LINK_JOINTS, LOOP_SUB_QOS, MOTOR_JOINTS, PUB_QOS, DiagnosticsPublisher,
                     NameIndex, RateLoop, ThrottledLog, clock_s, configure_realtime, declare_parameters, make_status,
                     make_timing_trace, normalize_overrides, now_ns, realtime_values, release_realtime, run_node,
                     save_timing_trace, set_stamp_ns, stamp_to_s, topic)

__all__ = ["JointController", "DEFAULTS", "parse_joint_command", "main"]

DEFAULTS: dict[str, Any] = {
    "robot_yaml": "",
    "rate_hz": 1000.0,
    "loop_mode": "deadline",  # deadline (absolute monotonic deadlines) | timer (rcl timer, follows /clock), see nodes/common.py
    "loop_max_catch_up": 5,  # deadline mode: a backlog of up to this many periods runs late, back to back; older ones are skipped
    "kp_nm_per_rad": [200.0, 160.0],
    "kd_nm_s_per_rad": [4.0, 3.0],  # higher kd excites the cable modes of the full model (measured: 8.0 limit-cycles)
    "feedback": "motor",  # motor | link
    "compensate_gravity": True,
    "compensate_spring_tension": True,
    "compensate_payload": True,
    "motor_torque_limit_nm": 0.0,  # 0 = K_t * current limit of robot.yaml
    "limit_margin_deg": 3.0,
    "state_timeout_s": 0.05,
    "excitation": "none",
    "excitation_amplitude_deg": 10.0,
    "excitation_duration_s": 20.0,
    "excitation_f_min_hz": 0.2,
    "excitation_f_max_hz": 5.0,
    "excitation_axis": "pitch",
    "excitation_seed": 0,
    "excitation_delay_s": 1.0,
    "diagnostics_period_s": 1.0,
    "loop_stats_window_s": 10.0,  # loop rate/period/CPU statistics in diagnostics over this window
    "realtime_priority": 0,  # 1-99: SCHED_FIFO for every thread of the process (nodes/realtime.py); 0 = off
    "cpu_dma_latency_us": -1,  # >= 0: PM QoS CPU wake-up latency request (0 = idle CPUs poll; nodes/realtime.py); -1 = off
    "timing_trace_file": "",  # "" = off; else the loop's event times to this .npz at shutdown (nodes/timing_trace.py)
}


def parse_joint_command(msg: JointState) -> dict[str, tuple[float, float | None, float | None]]:
    """name -> (position, velocity or None, effort or None); raises CommandRejected with the reason."""
    names = list(msg.name)
    n = len(names)
    if n == 0:
        raise CommandRejected("joint_command without names")
    unknown = sorted(set(names) - set(LINK_JOINTS))
    if unknown:
        raise CommandRejected(f"unknown joint name(s) {unknown}; expected a subset of {list(LINK_JOINTS)}")
    if len(set(names)) != n:
        raise CommandRejected(f"duplicate joint names {names}")
    if len(msg.position) != n:
        raise CommandRejected(f"{n} names but {len(msg.position)} positions")
    for field in ("velocity", "effort"):
        k = len(getattr(msg, field))
        if k not in (0, n):
            raise CommandRejected(f"{n} names but {k} {field} values")
    out = {}
    for i, name in enumerate(names):
        vals = [msg.position[i], msg.velocity[i] if len(msg.velocity) else None,
                msg.effort[i] if len(msg.effort) else None]
        for v in vals:
            if v is not None and not math.isfinite(v):
                raise CommandRejected(f"non-finite value {v} for {name}")
        out[name] = (float(vals[0]), vals[1], vals[2])
    return out


class JointController(Node):
    """See the module docstring."""

    def __init__(self, *, context=None, parameter_overrides=None, node_name: str = "joint_controller", **kwargs) -> None:
        super().__init__(node_name, context=context, parameter_overrides=normalize_overrides(parameter_overrides),
                         **kwargs)
        p = self.params = declare_parameters(self, DEFAULTS)
        # command: its stamp and motor torques; state: arrival of joint_states in the callback, its
        # sample stamp and motor efforts (the closed loop's latency, benchmarks/ros_loop.py)
        self.trace = make_timing_trace(self, p["timing_trace_file"], {
            "command": ("stamp_s", "effort_right_nm", "effort_left_nm"),
            "state": ("arrival_s", "stamp_s", "effort_right_nm", "effort_left_nm")})
        self.robot = load_robot_parameters(p["robot_yaml"] or None)
        self.pd = JointPDController(
            self.robot, kp_nm_per_rad=tuple(p["kp_nm_per_rad"]), kd_nm_s_per_rad=tuple(p["kd_nm_s_per_rad"]),
            feedback=p["feedback"], compensate_gravity=p["compensate_gravity"],
            compensate_spring_tension=p["compensate_spring_tension"], compensate_payload=p["compensate_payload"],
            motor_torque_limit_nm=p["motor_torque_limit_nm"] or None, limit_margin_rad=math.radians(p["limit_margin_deg"]))
        self.excitation = None
        if p["excitation"] != "none":
            kw: dict[str, Any] = {"amplitude_rad": math.radians(p["excitation_amplitude_deg"]),
                                  "duration_s": p["excitation_duration_s"], "axis": p["excitation_axis"]}
            if p["excitation"] in ("multisine", "chirp"):
                kw.update(f_min_hz=p["excitation_f_min_hz"], f_max_hz=p["excitation_f_max_hz"])
            if p["excitation"] == "multisine":
                kw["seed"] = p["excitation_seed"]
            self.excitation = make_excitation(p["excitation"], **kw)
        self._warn = ThrottledLog(self)
        self.pub = self.create_publisher(JointState, topic("motor_commands"), PUB_QOS)
        self.callback_cpu = CallbackCpu()
        self.create_subscription(JointState, topic("joint_states"), self.callback_cpu.wrap(self._on_states),
                                 LOOP_SUB_QOS)
        self.create_subscription(JointState, topic("joint_command"), self.callback_cpu.wrap(self._on_command),
                                 CMD_SUB_QOS)
        self._cmd = JointState(name=list(MOTOR_JOINTS), position=[math.nan] * 2, velocity=[math.nan] * 2)
        self._motor_index = NameIndex(MOTOR_JOINTS)
        self._link_index = NameIndex(LINK_JOINTS)
        self.feedback: JointFeedback | None = None
        self._state_t: float | None = None
        self._first_state_t: float | None = None
        self.target = None  # np.ndarray [pitch, yaw]
        self.target_velocity = np.zeros(2)
        self.feedforward = np.zeros(2)
        self.excitation_center: np.ndarray | None = None
        self.excitation_state = "off" if self.excitation is None else "waiting"
        self.commands_rejected = 0
        self.last_reject_reason = ""
        self.published = 0
        self.saturated_ticks = 0
        self.stale_ticks = 0
        self.last_output = None
        self.loop = RateLoop(self, p["rate_hz"], self._tick, p["loop_mode"],
                             p["loop_max_catch_up"])
        self.diagnostics = DiagnosticsPublisher(self, self._diagnostics, p["diagnostics_period_s"])
        # last, so a constructor that fails leaves the process's scheduling alone (threads started
        # later by these threads inherit SCHED_FIFO; in one process it applies to every node in it)
        self.realtime_setup, self._cpu_latency = configure_realtime(self, p["realtime_priority"],
                                                                    p["cpu_dma_latency_us"])

    def _on_states(self, msg: JointState) -> None:
        arrival = time.time() if self.trace is not None else 0.0
        try:
            mi, li = self._motor_index, self._link_index
            mp, mv, lp, lv = mi(msg, "position"), mi(msg, "velocity"), li(msg, "position"), li(msg, "velocity")
        except (KeyError, IndexError):
            self._warn.warn("joint_states without the contract joints")
            return
        if self.trace is not None:
            eff = mi(msg, "effort") if len(msg.effort) == len(msg.name) else (math.nan, math.nan)
            self.trace.add("state", arrival, stamp_to_s(msg.header.stamp), eff[0], eff[1])
        self.feedback = JointFeedback(mp, mv, lp, lv)
        self._state_t = clock_s(self)
        if self._first_state_t is None:
            self._first_state_t = self._state_t

    @property
    def excitation_start_s(self) -> float | None:
        """When the built-in excitation starts (s, node clock): the first joint_states plus
        ``excitation_delay_s``; None before the first joint_states or without an excitation."""
        if self.excitation is None or self._first_state_t is None:
            return None
        return self._first_state_t + self.params["excitation_delay_s"]

    def _on_command(self, msg: JointState) -> None:
        try:
            cmd = parse_joint_command(msg)
        except CommandRejected as exc:
            self.commands_rejected += 1
            self.last_reject_reason = str(exc)
            self._warn.warn(f"refused joint_command: {exc}")
            return
        if self.excitation_state == "running":
            return
        if self.target is None:  # joints not named keep the measured posture (filled at the first tick)
            self.target = np.full(2, math.nan) if self.feedback is None else self.pd.measured(self.feedback)[0].copy()
        for j, name in enumerate(LINK_JOINTS):
            if name in cmd:
                pos, vel, eff = cmd[name]
                self.target[j] = pos
                self.target_velocity[j] = 0.0 if vel is None else vel
                self.feedforward[j] = 0.0 if eff is None else eff

    def _tick(self, now_s: float, deadlines: int) -> None:
        if self.feedback is None:
            return
        if now_s - self._state_t > self.params["state_timeout_s"]:
            self.stale_ticks += 1
            return
        if self.target is None or math.isnan(self.target[0]) or math.isnan(self.target[1]):
            q = self.pd.measured(self.feedback)[0]
            self.target = q.copy() if self.target is None else np.where(np.isnan(self.target), q, self.target)
        tgt, vel, ff = self.target, self.target_velocity, self.feedforward
        if self.excitation is not None and self.excitation_state != "done":
            t_rel = now_s - self._first_state_t - self.params["excitation_delay_s"]
            if t_rel >= 0.0:
                if self.excitation_center is None:
                    self.excitation_center = self.target.copy()
                    self.excitation_state = "running"
                if t_rel <= self.excitation.duration_s:
                    pos, v = self.excitation(t_rel)
                    tgt, vel, ff = self.excitation_center + pos, v, None  # None: no feed-forward
                else:
                    self.excitation_state = "done"
                    self.target = self.excitation_center.copy()
                    tgt, vel, ff = self.target, None, None
        out = self.pd.compute(self.feedback, tgt, vel, ff)
        self.last_output = out
        if out.saturated:
            self.saturated_ticks += 1
        c = self._cmd
        set_stamp_ns(c.header.stamp, now_ns(self))
        c.effort = array.array("d", (out.motor_torque_nm[0], out.motor_torque_nm[1]))
        self.pub.publish(c)
        self.published += 1
        if self.trace is not None:
            self.trace.add("command", stamp_to_s(c.header.stamp), c.effort[0], c.effort[1])

    def _diagnostics(self) -> list[DiagnosticStatus]:
        level, msg = DiagnosticStatus.OK, "ok"
        stale = self._state_t is None or (clock_s(self) - self._state_t) > self.params["state_timeout_s"]
        if stale:
            level, msg = DiagnosticStatus.WARN, "no fresh joint_states: not commanding"
        out = self.last_output
        values: dict[str, Any] = {"feedback": self.pd.feedback, "commands_published": self.published,
                                  "joint_commands_rejected": self.commands_rejected,
                                  "last_reject_reason": self.last_reject_reason, "saturated_ticks": self.saturated_ticks,
                                  "stale_state_ticks": self.stale_ticks, "excitation": self.params["excitation"],
                                  "excitation_state": self.excitation_state}
        if out is not None:
            values.update({"target_pitch_deg": math.degrees(out.target_rad[0]),
                           "target_yaw_deg": math.degrees(out.target_rad[1]),
                           "pitch_deg": math.degrees(out.position_rad[0]), "yaw_deg": math.degrees(out.position_rad[1]),
                           "target_clamped": out.target_clamped, "end_stop_guard": out.stop_guard})
        values.update(self.loop.stats())
        values.update(realtime_values(self.realtime_setup, self.callback_cpu))
        values.update({f"window_{k}": v for k, v in self.loop.window_stats(self.params["loop_stats_window_s"]).items()})
        return [make_status(f"{self.get_name()}: controller", level, msg, values)]

    def destroy_node(self) -> None:
        self.loop.stop()
        try:
            save_timing_trace(self, self.trace)
        finally:
            release_realtime(self._cpu_latency)
            super().destroy_node()


def main(args=None) -> None:
    run_node(JointController, args)


if __name__ == "__main__":
    main()
