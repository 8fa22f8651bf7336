"""Joint-space PD with model-based gravity and spring compensation (plain Python, no rclpy).

Control law per link joint j in (pitch, yaw), angles in rad, torques in N m:

    tau_j = Kp_j (q*_j - q_j) + Kd_j (qd*_j - qd_j) + dV/dq_j(q) + tau_ff_j

with V the gravity + counterbalance-spring potential of DESIGN.md section 3
(:func:`shoulder_ros.model.potential.potential_gradient_nm`); whether the spring's initial tension
F_i and the tip payload are part of the compensation is a parameter (a controller that assumes the
ideal design spring leaves the F_i torque, about 0.9 N m at 11 deg, to the PD term).

Feedback is selectable: ``"motor"`` derives (q, qd) from the motor encoders through the ideal
kinematics (Eqs. 1-6: pitch = (theta_mr + theta_ml)/18, yaw = (theta_mr - theta_ml)/18), which is
collocated with the actuators; ``"link"`` uses the link encoders.

Joint torques map to motor torques through the transpose of the ideal ratios: with
theta_mr = 9 (p + y), theta_ml = 9 (p - y), virtual work gives tau_p = 9 (tau_mr + tau_ml),
tau_y = 9 (tau_mr - tau_ml), so tau_mr = (tau_p + tau_y)/18, tau_ml = (tau_p - tau_y)/18.

Saturation scales both motor torques by one factor so the joint-torque direction is kept. End stops:
targets are clamped to +-(limit - margin), and near a stop the PD + feed-forward part may not push
further into it (the gravity/spring hold remains).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np

from shoulder_ros.model.kinematics import MOTOR_TO_PULLEY, motor_to_joint
from shoulder_ros.model.parameters import RobotParameters
from shoulder_ros.model.potential import potential_gradient_nm

__all__ = ["joint_to_motor_torque", "motor_to_joint_torque", "JointFeedback", "PDOutput", "JointPDController"]

Feedback = Literal["motor", "link"]


def _joint_to_motor(tp: float, ty: float, ratio: float) -> tuple[float, float]:
    two_ratio = 2.0 * ratio
    return (tp + ty) / two_ratio, (tp - ty) / two_ratio


def _motor_to_joint(tr: float, tl: float, ratio: float) -> tuple[float, float]:
    return ratio * (tr + tl), ratio * (tr - tl)


def joint_to_motor_torque(joint_torque_nm: np.ndarray, ratio: float = MOTOR_TO_PULLEY) -> np.ndarray:
    """[tau_mr, tau_ml] (N m) producing joint torques [tau_p, tau_y] through ideal ratios."""
    return np.array(_joint_to_motor(float(joint_torque_nm[0]), float(joint_torque_nm[1]), ratio))


def motor_to_joint_torque(motor_torque_nm: np.ndarray, ratio: float = MOTOR_TO_PULLEY) -> np.ndarray:
    """[tau_p, tau_y] = ratio [tau_mr + tau_ml, tau_mr - tau_ml] (transpose of the ideal ratios)."""
    return np.array(_motor_to_joint(float(motor_torque_nm[0]), float(motor_torque_nm[1]), ratio))


@dataclass(frozen=True)
class JointFeedback:
    """Measured state: link (pitch, yaw) and motor (right, left) angles (rad) and rates (rad/s).

    ``link_*`` may be None when no link encoders are fitted.
    """

    motor_position_rad: np.ndarray
    motor_velocity_rad_s: np.ndarray
    link_position_rad: np.ndarray | None = None
    link_velocity_rad_s: np.ndarray | None = None


@dataclass(frozen=True)
class PDOutput:
    """One controller evaluation."""

    motor_torque_nm: np.ndarray  # [motor_right, motor_left], after saturation
    joint_torque_nm: np.ndarray  # [pitch, yaw] realised by motor_torque_nm
    compensation_nm: np.ndarray  # gravity + spring part [pitch, yaw]
    position_rad: np.ndarray  # feedback position used
    target_rad: np.ndarray  # clamped target used
    saturated: bool
    target_clamped: bool
    stop_guard: bool  # PD torque into an end stop was removed


class JointPDController:
    """PD + gravity/spring compensation for the two link joints, output as motor torques."""

    def __init__(self, robot: RobotParameters, *, kp_nm_per_rad: tuple[float, float] = (200.0, 160.0),
                 kd_nm_s_per_rad: tuple[float, float] = (4.0, 3.0), feedback: Feedback = "motor",
                 compensate_gravity: bool = True, compensate_spring_tension: bool = True,
                 compensate_payload: bool = True, motor_torque_limit_nm: float | None = None,
                 limit_margin_rad: float = math.radians(3.0), ratio: float = MOTOR_TO_PULLEY) -> None:
        if feedback not in ("motor", "link"):
            raise ValueError(f"feedback must be 'motor' or 'link', got {feedback!r}")
        self.robot = robot
        self.kp = np.asarray(kp_nm_per_rad, dtype=float)
        self.kd = np.asarray(kd_nm_s_per_rad, dtype=float)
        if self.kp.shape != (2,) or self.kd.shape != (2,) or np.any(self.kp < 0) or np.any(self.kd < 0):
            raise ValueError("kp and kd must be two non-negative gains [pitch, yaw]")
        self.feedback: Feedback = feedback
        self.compensate_gravity = compensate_gravity
        self.compensate_spring_tension = compensate_spring_tension
        self.compensate_payload = compensate_payload
        m = robot.motor
        self.motor_torque_limit_nm = (m.torque_constant_nm_per_a * m.current_limit_a
                                      if motor_torque_limit_nm is None else float(motor_torque_limit_nm))
        self.limit_rad = robot.geometry.joint_limit_rad
        if not 0.0 <= limit_margin_rad < self.limit_rad:
            raise ValueError("limit_margin_rad must lie in [0, joint limit)")
        self.limit_margin_rad = float(limit_margin_rad)
        self.ratio = ratio

    @property
    def target_bound_rad(self) -> float:
        """Targets are clamped to +- this (rad)."""
        return self.limit_rad - self.limit_margin_rad

    def measured(self, fb: JointFeedback) -> tuple[np.ndarray, np.ndarray]:
        """(q, qd) of the selected feedback side."""
        if self.feedback == "link":
            if fb.link_position_rad is None or fb.link_velocity_rad_s is None:
                raise ValueError("link feedback selected but no link encoder data")
            return np.asarray(fb.link_position_rad, float), np.asarray(fb.link_velocity_rad_s, float)
        mp, mv = fb.motor_position_rad, fb.motor_velocity_rad_s
        q = np.array(motor_to_joint(mp[0], mp[1], self.ratio), dtype=float)
        qd = np.array(motor_to_joint(mv[0], mv[1], self.ratio), dtype=float)
        return q, qd

    def compensation(self, q: np.ndarray) -> np.ndarray:
        """Gravity + spring holding torque dV/dq at q (N m), per the compensation options."""
        if not self.compensate_gravity:
            return np.zeros(2)
        kw = {}
        if not self.compensate_spring_tension:
            kw["initial_tension_n"] = 0.0
        if not self.compensate_payload:
            kw["payload_kg"] = 0.0
        dp, dy = potential_gradient_nm(float(q[0]), float(q[1]), self.robot, **kw)
        return np.array([float(dp), float(dy)])

    def compute(self, fb: JointFeedback, target_rad: np.ndarray, target_velocity_rad_s: np.ndarray | None = None,
                feedforward_nm: np.ndarray | None = None) -> PDOutput:
        """Motor torques [right, left] (N m) for a joint target [pitch, yaw].

        Evaluated per joint in Python floats (at 1 kHz a numpy call on a 2-vector costs more than
        the arithmetic); same operations, in the same order, as the vector form of the law."""
        q_arr, qd_arr = self.measured(fb)
        q, qd = q_arr.tolist(), qd_arr.tolist()
        bound = self.target_bound_rad
        kp, kd = self.kp.tolist(), self.kd.tolist()
        tgt_c, active = [0.0, 0.0], [0.0, 0.0]
        clamped = guard = False
        for j in range(2):
            t = float(target_rad[j])
            tc = bound if t > bound else (-bound if t < -bound else t)  # np.clip (NaN stays NaN)
            v = 0.0 if target_velocity_rad_s is None else float(target_velocity_rad_s[j])
            if tc != t:  # no velocity feed-forward along a clamped axis
                clamped, v = True, 0.0
            ff = 0.0 if feedforward_nm is None else float(feedforward_nm[j])
            a = kp[j] * (tc - q[j]) + kd[j] * (v - qd[j]) + ff
            # End-stop guard: inside the margin band near a stop, no active torque further outward.
            if abs(q[j]) >= bound and a != 0.0 and (a > 0.0) == (q[j] > 0.0) and a == a:
                a, guard = 0.0, True
            tgt_c[j], active[j] = tc, a
        comp = self.compensation(q_arr)
        tp, ty = active[0] + float(comp[0]), active[1] + float(comp[1])
        mr, ml = _joint_to_motor(tp, ty, self.ratio)
        ar, al = abs(mr), abs(ml)
        peak = (ar if ar >= al else al) if (ar == ar and al == al) else math.nan
        saturated = peak > self.motor_torque_limit_nm
        if saturated:
            scale = self.motor_torque_limit_nm / peak
            mr, ml = mr * scale, ml * scale
        joint = _motor_to_joint(mr, ml, self.ratio)
        return PDOutput(np.array((mr, ml)), np.array(joint), comp, q_arr, np.array(tgt_c),
                        saturated, clamped, guard)
