"""The joint controller's loop, without ROS: targets, excitation and the PD law, written once.

:class:`JointControlLoop` is what the ``joint_controller`` node runs and what the virtual
experiments and the lockstep stack run (:mod:`shoulder_ros.control.closed_loop`):

- :meth:`~JointControlLoop.on_state` takes the newest measured state
  (:class:`~shoulder_ros.control.joint_pd.JointFeedback`) and the time it arrived (s, the
  controller's clock);
- :meth:`~JointControlLoop.on_command` takes joint targets (name -> (position, velocity or None,
  effort feed-forward or None), as :func:`shoulder_ros.nodes.joint_controller.parse_joint_command`
  gives); ignored while an excitation runs; joints not named keep the measured posture;
- :meth:`~JointControlLoop.update` computes the motor torques at time ``t_s`` from the newest
  state: None (nothing to send) before the first state or when it is older than
  ``state_timeout_s``; until the first command the target is the first measured posture (hold).

Reference rate limit: the PD follows a reference that slews towards the commanded target at most
``max_reference_rate_rad_s`` per joint (:class:`~shoulder_ros.control.safety.ReferenceRateLimiter`,
starting at the measured posture, dt per update bounded by ``reference_max_step_s``), so a
``joint_command`` far from the posture, or a stalled controller, does not produce a violent move;
:attr:`JointControlLoop.target` stays the commanded target. Excitations are not limited (they are
designed trajectories); the reference restarts from their last sample.

Excitation (identification): a trajectory (any object with ``duration_s`` and
``traj(t) -> (position, velocity)``, e.g. :func:`shoulder_ros.control.excitation.make_excitation` or
:func:`shoulder_ros.control.experiments.make_experiment`) runs once, centred on the hold posture,
``excitation_delay_s`` after the first state; then the centre is held. Excitation targets have no
effort feed-forward.
"""
from __future__ import annotations

import math
from typing import Any, Mapping

import numpy as np

from .joint_pd import JointFeedback, JointPDController, PDOutput
from .safety import ReferenceRateLimiter

__all__ = ["JointControlLoop", "LINK_NAMES", "DEFAULT_MAX_REFERENCE_RATE_RAD_S"]

#: default reference slew limit (rad/s per joint): above the teleop's 1.5 rad/s joint-rate cap
#: (msg_config/kinematics.yaml) so teleop passes unchanged; a 20 deg step takes 0.17 s
DEFAULT_MAX_REFERENCE_RATE_RAD_S = 2.0

LINK_NAMES = ("shoulder_pitch", "shoulder_yaw")


class JointControlLoop:
    """See the module docstring."""

    def __init__(self, pd: JointPDController, *, excitation: Any = None, excitation_delay_s: float = 1.0,
                 state_timeout_s: float = 0.05,
                 max_reference_rate_rad_s: float = DEFAULT_MAX_REFERENCE_RATE_RAD_S,
                 reference_max_step_s: float = 0.01) -> None:
        self.pd = pd
        self.limiter = ReferenceRateLimiter(max_reference_rate_rad_s, pd.target_bound_rad, reference_max_step_s)
        self.excitation = excitation
        self.excitation_delay_s = float(excitation_delay_s)
        self.state_timeout_s = float(state_timeout_s)
        self.feedback: JointFeedback | None = None
        self.state_t: float | None = None
        self.first_state_t: float | None = None
        self.target: np.ndarray | None = None  # [pitch, yaw] (rad)
        self.target_velocity = np.zeros(2)
        self.feedforward = np.zeros(2)
        self.excitation_center: np.ndarray | None = None
        self.excitation_state = "off" if excitation is None else "waiting"
        self.saturated_ticks = 0
        self.stale_ticks = 0
        self.last_output: PDOutput | None = None
        #: the target and target velocity of the latest update ([pitch, yaw], rad, rad/s; velocity
        #: None = none); the PD clamps the position within the joint limits (``last_output.target_rad``)
        self.last_target: tuple[np.ndarray, np.ndarray | None] = (np.zeros(2), None)

    @property
    def excitation_start_s(self) -> float | None:
        """When the excitation starts (s, controller clock); None before the first state or without one."""
        if self.excitation is None or self.first_state_t is None:
            return None
        return self.first_state_t + self.excitation_delay_s

    def on_state(self, t_s: float, feedback: JointFeedback) -> None:
        self.feedback = feedback
        self.state_t = t_s
        if self.first_state_t is None:
            self.first_state_t = t_s

    def on_command(self, cmd: Mapping[str, tuple[float, float | None, float | None]]) -> bool:
        """Joint targets; False (ignored) while the excitation runs."""
        if self.excitation_state == "running":
            return False
        if self.target is None:  # joints not named keep the measured posture (filled at the first update)
            self.target = np.full(2, math.nan) if self.feedback is None else self.pd.measured(self.feedback)[0].copy()
        for j, name in enumerate(LINK_NAMES):
            if name in cmd:
                pos, vel, eff = cmd[name]
                self.target[j] = pos
                self.target_velocity[j] = 0.0 if vel is None else vel
                self.feedforward[j] = 0.0 if eff is None else eff
        return True

    def stale(self, t_s: float) -> bool:
        return self.state_t is None or t_s - self.state_t > self.state_timeout_s

    def update(self, t_s: float) -> PDOutput | None:
        """Motor torques at ``t_s`` (s) from the newest state; None when there is none fresh."""
        if self.feedback is None:
            return None
        if self.stale(t_s):
            self.stale_ticks += 1
            return None
        if self.target is None or math.isnan(self.target[0]) or math.isnan(self.target[1]):
            q = self.pd.measured(self.feedback)[0]
            self.target = q.copy() if self.target is None else np.where(np.isnan(self.target), q, self.target)
        tgt, vel, ff = self.target, self.target_velocity, self.feedforward
        designed = False  # an excitation sample: not rate limited
        if self.excitation is not None and self.excitation_state != "done":
            t_rel = t_s - self.first_state_t - self.excitation_delay_s
            if t_rel >= 0.0:
                if self.excitation_center is None:
                    self.excitation_center = self.target.copy()
                    self.excitation_state = "running"
                if t_rel <= self.excitation.duration_s:
                    pos, v = self.excitation(t_rel)
                    tgt, vel, ff = self.excitation_center + pos, v, None
                    designed = True
                else:
                    self.excitation_state = "done"
                    self.target = self.excitation_center.copy()
                    tgt, vel, ff = self.target, None, None
        if designed:
            self.limiter.reset(t_s, tgt)
        else:
            start = self.pd.measured(self.feedback)[0] if self.limiter.reference is None else None
            tgt, vel, _ = self.limiter.update(t_s, tgt, vel, start)
        out = self.pd.compute(self.feedback, tgt, vel, ff)
        self.last_output = out
        self.last_target = (np.asarray(tgt, dtype=float).copy(), None if vel is None else np.asarray(vel, dtype=float).copy())
        if out.saturated:
            self.saturated_ticks += 1
        return out
