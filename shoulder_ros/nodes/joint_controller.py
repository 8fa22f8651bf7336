"""joint_controller: joint PD + gravity/spring compensation -> ``motor_commands``.

Subscribes ``joint_states`` and ``joint_command`` (JointState targets for shoulder_pitch and/or
shoulder_yaw: position, optional velocity and effort feed-forward, same length as the names when
given). Publishes ``motor_commands`` (JointState effort in N m, names motor_right, motor_left) at
``rate_hz`` with the law of :class:`shoulder_ros.control.joint_pd.JointPDController` (saturation,
target clamping inside the joint limits minus ``limit_margin_deg``, no pushing into a stop).

Until the first ``joint_command`` the target is the first measured posture (hold). The PD follows
the target through a slew limit of ``max_reference_rate_rad_s`` per joint (0 = off), so a target far
from the posture does not produce a violent move. When
``joint_states`` is older than ``state_timeout_s`` no command is published (the driver's watchdog
then zeroes the torque) and diagnostics say so. Bad ``joint_command`` messages (unknown names, NaN,
inf, size mismatch) are refused with a throttled warning.

Identification: ``excitation`` = none | multisine | chirp | sweep | pitch_excursion | high_torque
(see :mod:`shoulder_ros.control.excitation`) runs that trajectory once, centred on the hold posture,
``excitation_delay_s`` after the first joint state; ``joint_command`` is ignored while it runs.

``experiment`` = none | a name of :data:`shoulder_ros.control.experiments.EXPERIMENTS` (the virtual
experiments' trajectories, ``excitation_duration_s`` long, seed ``excitation_seed``) runs that
instead of ``excitation``.

The loop is :class:`shoulder_ros.control.joint_loop.JointControlLoop` (the virtual experiments run
the same object); the node only parses messages and publishes. Each tick computes from the newest
joint state and the loop clock (excitation time included; the lockstep time in ``loop_mode:
stepped``; on :class:`~shoulder_ros.control.closed_loop.ControllerClock`, integer ns since the first
joint state, as the virtual experiments), so it ignores ``deadlines_passed``: ticks a late loop runs
back to back to catch up (see :class:`~shoulder_ros.nodes.loop.RateLoop`) publish the command for
the current time.
"""
from __future__ import annotations

import array
import math
import time
from typing import Any

from diagnostic_msgs.msg import DiagnosticStatus
from sensor_msgs.msg import JointState

from shoulder_ros.control.closed_loop import ControllerClock
from shoulder_ros.control.excitation import make_excitation
from shoulder_ros.control.experiments import make_experiment
from shoulder_ros.control.joint_loop import DEFAULT_MAX_REFERENCE_RATE_RAD_S, JointControlLoop
from shoulder_ros.control.joint_pd import JointFeedback, JointPDController
from shoulder_ros.control.safety import CommandRejected
from shoulder_ros.model.parameters import load_robot_parameters

from .contract import CMD_SUB_QOS, LINK_JOINTS, LOOP_SUB_QOS, MOTOR_JOINTS, PUB_QOS, NameIndex, set_stamp_ns, stamp_to_s, topic
from .diagnostics import ThrottledLog
from .local_delivery import loop_publisher, loop_subscription
from .loop_node import LoopNode
from .shutdown import run_node

__all__ = ["JointController", "DEFAULTS", "parse_joint_command", "main"]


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


class JointController(LoopNode):
    """See the module docstring."""

    NODE_DEFAULTS: dict[str, Any] = {
        "robot_yaml": "",
        "kp_nm_per_rad": [200.0, 160.0],
        "kd_nm_s_per_rad": [4.0, 3.0],  # higher kd excites the cable modes of the full model (measured: 8.0 limit-cycles)
        "feedback": "motor",  # motor | link
        "compensate_gravity": True,
        "compensate_spring_tension": True,
        "compensate_payload": True,
        "motor_torque_limit_nm": 0.0,  # 0 = K_t * current limit of robot.yaml
        "limit_margin_deg": 3.0,
        "state_timeout_s": 0.05,
        "max_reference_rate_rad_s": DEFAULT_MAX_REFERENCE_RATE_RAD_S,  # slew limit of the target per joint; 0 = off
        "reference_max_step_s": 0.01,  # the slew's dt per update is capped at this (a stalled loop does not jump)
        "excitation": "none",
        "experiment": "none",  # none | a virtual experiment's trajectory (control/experiments.py), overrides excitation
        "excitation_amplitude_deg": 10.0,
        "excitation_duration_s": 20.0,
        "excitation_f_min_hz": 0.2,
        "excitation_f_max_hz": 5.0,
        "excitation_axis": "pitch",
        "excitation_seed": 0,
        "excitation_delay_s": 1.0,
    }
    # command: its stamp and motor torques; state: arrival of joint_states in the callback, its
    # sample stamp and motor efforts (the closed loop's latency, benchmarks/ros_loop.py)
    TRACE_CHANNELS = {"command": ("stamp_s", "effort_right_nm", "effort_left_nm"),
                      "state": ("arrival_s", "stamp_s", "effort_right_nm", "effort_left_nm")}
    DIAGNOSTICS_KIND = "controller"

    def __init__(self, *, context=None, parameter_overrides=None, node_name: str = "joint_controller", **kwargs) -> None:
        super().__init__(node_name, context=context, parameter_overrides=parameter_overrides, **kwargs)
        p = self.params
        self.robot = load_robot_parameters(p["robot_yaml"] or None)
        self.pd = JointPDController(
            self.robot, kp_nm_per_rad=tuple(p["kp_nm_per_rad"]), kd_nm_s_per_rad=tuple(p["kd_nm_s_per_rad"]),
            feedback=p["feedback"], compensate_gravity=p["compensate_gravity"],
            compensate_spring_tension=p["compensate_spring_tension"], compensate_payload=p["compensate_payload"],
            motor_torque_limit_nm=p["motor_torque_limit_nm"] or None, limit_margin_rad=math.radians(p["limit_margin_deg"]))
        excitation = None
        if p["experiment"] != "none":
            excitation = make_experiment(p["experiment"], p["excitation_duration_s"], p["excitation_seed"])
        elif p["excitation"] != "none":
            kw: dict[str, Any] = {"amplitude_rad": math.radians(p["excitation_amplitude_deg"]),
                                  "duration_s": p["excitation_duration_s"], "axis": p["excitation_axis"]}
            if p["excitation"] in ("multisine", "chirp"):
                kw.update(f_min_hz=p["excitation_f_min_hz"], f_max_hz=p["excitation_f_max_hz"])
            if p["excitation"] == "multisine":
                kw["seed"] = p["excitation_seed"]
            excitation = make_excitation(p["excitation"], **kw)
        self.excitation = excitation
        self.core = JointControlLoop(self.pd, excitation=excitation, excitation_delay_s=p["excitation_delay_s"],
                                     state_timeout_s=p["state_timeout_s"],
                                     max_reference_rate_rad_s=p["max_reference_rate_rad_s"],
                                     reference_max_step_s=p["reference_max_step_s"])
        self.ctl_clock = ControllerClock()  # the core's time base: loop clock_ns since the first joint_states
        self._warn = ThrottledLog(self)
        self.pub = loop_publisher(self, JointState, topic("motor_commands"), PUB_QOS)
        loop_subscription(self, JointState, topic("joint_states"), self.guarded(self._on_states), LOOP_SUB_QOS)
        self.create_subscription(JointState, topic("joint_command"), self.guarded(self._on_command), CMD_SUB_QOS)
        self._cmd = JointState(name=list(MOTOR_JOINTS), position=[math.nan] * 2, velocity=[math.nan] * 2)
        self._motor_index = NameIndex(MOTOR_JOINTS)
        self._link_index = NameIndex(LINK_JOINTS)
        self.commands_rejected = 0
        self.last_reject_reason = ""
        self.published = 0
        self.states_received = 0
        self.stepped = p["loop_mode"] == "stepped"
        self.start_loop(self._tick)

    # --- views of the loop's state --------------------------------------------------------------
    @property
    def feedback(self) -> JointFeedback | None:
        return self.core.feedback

    @property
    def target(self):
        return self.core.target

    @property
    def excitation_state(self) -> str:
        return self.core.excitation_state

    @property
    def excitation_start_s(self) -> float | None:
        """When the excitation starts (s, loop clock): the first joint_states plus
        ``excitation_delay_s``; None before the first joint_states or without an excitation."""
        return self.ctl_clock.loop_s(self.core.excitation_start_s)

    @property
    def excitation_center(self):
        return self.core.excitation_center

    @property
    def last_output(self):
        return self.core.last_output

    # --- callbacks and loop ---------------------------------------------------------------------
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
        self.core.on_state(self.ctl_clock.state_s(self.loop.clock_ns()), JointFeedback(mp, mv, lp, lv))
        self.states_received += 1

    def _on_command(self, msg: JointState) -> None:
        try:
            cmd = parse_joint_command(msg)
        except CommandRejected as exc:
            self.commands_rejected += 1
            self.last_reject_reason = str(exc)
            self._warn.warn(f"refused joint_command: {exc}")
            return
        self.core.on_command(cmd)

    def _tick(self, now_s: float, deadlines: int) -> None:
        t_ns = self.loop.clock_ns()  # the lockstep clock in stepped mode, else the node clock
        out = self.core.update(self.ctl_clock.seconds(t_ns))
        if out is None:
            return
        c = self._cmd
        set_stamp_ns(c.header.stamp, t_ns)
        c.effort = array.array("d", (out.motor_torque_nm[0], out.motor_torque_nm[1]))
        self.pub.publish(c)
        self.published += 1
        if self.trace is not None:
            self.trace.add("command", stamp_to_s(c.header.stamp), c.effort[0], c.effort[1])

    def status(self) -> tuple[int, str, dict[str, Any]]:
        level, msg = DiagnosticStatus.OK, "ok"
        if self.core.stale(self.ctl_clock.seconds(self.loop.clock_ns())):
            level, msg = DiagnosticStatus.WARN, "no fresh joint_states: not commanding"
        out = self.last_output
        values: dict[str, Any] = {"feedback": self.pd.feedback, "commands_published": self.published,
                                  "joint_commands_rejected": self.commands_rejected,
                                  "last_reject_reason": self.last_reject_reason,
                                  "saturated_ticks": self.core.saturated_ticks, "stale_state_ticks": self.core.stale_ticks,
                                  "reference_limited_ticks": self.core.limiter.limited_updates,
                                  "excitation": self.params["experiment"] if self.params["experiment"] != "none"
                                  else self.params["excitation"], "excitation_state": self.excitation_state}
        if out is not None:
            values.update({"target_pitch_deg": math.degrees(out.target_rad[0]),
                           "target_yaw_deg": math.degrees(out.target_rad[1]),
                           "pitch_deg": math.degrees(out.position_rad[0]), "yaw_deg": math.degrees(out.position_rad[1]),
                           "target_clamped": out.target_clamped, "end_stop_guard": out.stop_guard})
        return level, msg, values


DEFAULTS: dict[str, Any] = JointController.defaults()


def main(args=None) -> None:
    run_node(JointController, args)


if __name__ == "__main__":
    main()
