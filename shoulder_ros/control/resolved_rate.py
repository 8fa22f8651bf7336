"""Resolved-rate teleoperation: desired tip velocity -> joint rates -> joint targets (no rclpy).

The tip moves on a sphere of radius l_o, so a 3-D tip velocity v (m/s, base frame {XYZ}) is
reached in the least-squares sense through the 3x2 joint Jacobian J(q) of Eq. 9
(:func:`shoulder_ros.model.kinematics.joint_jacobian`): qd = argmin |J qd - v|. The component of v
along the link (radial) cannot be produced and is dropped.

Conditioning guard: J's singular values are l_o cos(yaw) and l_o (its columns are orthogonal), so
it degrades only as |yaw| -> 90 deg (outside the +-65 deg limits, but the guard is general). When
the smallest singular value falls below ``sigma_threshold`` the solution is damped
(Maciejewski-Klein): lambda^2 = lambda_max^2 (1 - (sigma_min/sigma_threshold)^2).

Joint limits: rates are capped at ``max_joint_rate_rad_s`` (keeping direction), the integrated target
is clamped to +-(limit - margin), and a joint at its bound whose solved rate points outward is frozen
and the remaining joint re-solved alone, so the tip keeps sliding along the reachable direction.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from shoulder_ros.model.kinematics import joint_jacobian

__all__ = ["RateSolution", "damped_least_squares", "ResolvedRateController"]


@dataclass(frozen=True)
class RateSolution:
    """Result of one resolved-rate step."""

    target_rad: np.ndarray  # new joint target [pitch, yaw]
    rate_rad_s: np.ndarray  # joint rates used [pitch, yaw]
    sigma_min: float  # smallest singular value of J (m/rad)
    damping: float  # lambda used (0 when well conditioned)
    limited: bool  # a joint was frozen at a limit or rates capped


def damped_least_squares(jac: np.ndarray, v: np.ndarray, sigma_threshold: float,
                         lambda_max: float) -> tuple[np.ndarray, float, float]:
    """qd minimising |J qd - v|^2 + lambda^2 |qd|^2 with adaptive lambda; returns (qd, sigma_min, lambda)."""
    u, s, vt = np.linalg.svd(jac, full_matrices=False)
    smin = float(s[-1]) if s.size else 0.0
    lam2 = 0.0
    if smin < sigma_threshold:
        lam2 = lambda_max**2 * (1.0 - (smin / sigma_threshold) ** 2)
    coeff = s / (s**2 + lam2) if lam2 > 0.0 else np.where(s > 0.0, 1.0 / np.where(s > 0, s, 1.0), 0.0)
    qd = vt.T @ (coeff * (u.T @ v))
    return qd, smin, math.sqrt(lam2)


class ResolvedRateController:
    """Integrates tip-velocity commands into joint targets that respect the joint limits."""

    def __init__(self, link_length_m: float, joint_limit_rad: float, *, limit_margin_rad: float = math.radians(3.0),
                 max_joint_rate_rad_s: float = 1.5, sigma_threshold_m: float | None = None,
                 lambda_max_m: float | None = None) -> None:
        if link_length_m <= 0 or joint_limit_rad <= limit_margin_rad:
            raise ValueError("need link_length_m > 0 and joint_limit_rad > limit_margin_rad")
        self.link_length_m = float(link_length_m)
        self.bound_rad = float(joint_limit_rad - limit_margin_rad)
        self.max_joint_rate_rad_s = float(max_joint_rate_rad_s)
        # default guard: damp when cos(yaw) < 0.2 (|yaw| > 78 deg)
        self.sigma_threshold_m = 0.2 * link_length_m if sigma_threshold_m is None else float(sigma_threshold_m)
        self.lambda_max_m = 0.1 * link_length_m if lambda_max_m is None else float(lambda_max_m)

    def joint_rates(self, q_rad: np.ndarray, tip_velocity_m_s: np.ndarray) -> tuple[np.ndarray, float, float, bool]:
        """Joint rates for a tip velocity at q, with limit freezing; (qd, sigma_min, lambda, limited)."""
        q = np.asarray(q_rad, dtype=float)
        v = np.asarray(tip_velocity_m_s, dtype=float)
        jac = joint_jacobian(float(q[0]), float(q[1]), self.link_length_m)
        qd, smin, lam = damped_least_squares(jac, v, self.sigma_threshold_m, self.lambda_max_m)
        limited = False
        blocked = [j for j in range(2) if abs(q[j]) >= self.bound_rad - 1e-12 and qd[j] * np.sign(q[j]) > 0.0]
        if len(blocked) == 2:
            return np.zeros(2), smin, lam, True
        if blocked:
            j = blocked[0]
            free = 1 - j
            col = jac[:, free]
            denom = float(col @ col) + lam**2
            qd = np.zeros(2)
            qd[free] = float(col @ v) / denom if denom > 0.0 else 0.0
            limited = True
        peak = float(np.max(np.abs(qd)))
        if peak > self.max_joint_rate_rad_s:
            qd = qd * (self.max_joint_rate_rad_s / peak)
            limited = True
        return qd, smin, lam, limited

    def step(self, target_rad: np.ndarray, tip_velocity_m_s: np.ndarray, dt_s: float) -> RateSolution:
        """Advance a joint target by one period ``dt_s`` (s) under a tip-velocity command."""
        q = np.clip(np.asarray(target_rad, dtype=float), -self.bound_rad, self.bound_rad)
        qd, smin, lam, limited = self.joint_rates(q, tip_velocity_m_s)
        nxt = q + qd * dt_s
        clipped = np.clip(nxt, -self.bound_rad, self.bound_rad)
        if np.any(clipped != nxt):
            limited = True
            qd = (clipped - q) / dt_s if dt_s > 0 else np.zeros(2)
        return RateSolution(clipped, qd, smin, lam, limited)
