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

Starved schedules: :class:`TeleopIntegrator` is the teleop session a node runs at a fixed tick
period P (s) on its own receiving clock. A twist is in force from its publication (receive time
minus its stamp's age, when stamped) until ``twist_timeout_s`` later, or until a zero twist
arrives; a twist already older than the timeout is refused. Each tick integrates one nominal period
P only from a credit of in-force wall time (capped at 2 P, starting at one P), so late ticks, a
burst of queued ticks or a stall never integrate more than the twist was in force plus one P, and a
lost stop message ends the motion at the timeout. The session starts from the measured posture
only when that posture is fresher than ``state_timeout_s``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from shoulder_ros.model.kinematics import joint_jacobian

__all__ = ["RateSolution", "damped_least_squares", "ResolvedRateController", "TeleopCommand", "TeleopIntegrator"]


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


@dataclass(frozen=True)
class TeleopCommand:
    """What a teleop tick asks the node to publish on ``joint_command``."""

    position_rad: np.ndarray  # joint target [pitch, yaw]
    velocity_rad_s: np.ndarray  # the target's mean rate over the nominal period (zero for a hold)
    hold: bool  # the session ended: hold the last target, no rate feed-forward
    limited: bool  # a joint was frozen at a limit or the rate capped


class TeleopIntegrator:
    """A resolved-rate teleop session on a starved schedule; see the module docstring.

    All times are on the receiving node's clock (s, e.g. ``time.monotonic()``). ``on_state`` takes
    the measured posture, ``on_twist`` a tip velocity (m/s) with the age of its stamp (s, 0 when
    unstamped), ``tick`` returns the command to publish or None (publish nothing).
    """

    def __init__(self, rr: ResolvedRateController, period_s: float, *, twist_timeout_s: float = 0.3,
                 state_timeout_s: float = 0.1) -> None:
        if not (period_s > 0.0 and twist_timeout_s > 0.0 and state_timeout_s > 0.0):
            raise ValueError("period_s, twist_timeout_s and state_timeout_s must be positive")
        self.rr = rr
        self.period_s = float(period_s)
        self.twist_timeout_s = float(twist_timeout_s)
        self.state_timeout_s = float(state_timeout_s)
        self.max_credit_s = 2.0 * self.period_s
        self.q: np.ndarray | None = None
        self.state_t = -math.inf
        self.twist = np.zeros(3)
        self.force_from = math.inf  # in-force window of the current twist session (receiving clock)
        self.force_until = -math.inf
        self.stop_stamp = -math.inf  # publication of the last zero twist (receiving clock)
        self.target: np.ndarray | None = None
        self._credit = 0.0
        self._acc_t = -math.inf  # wall time up to which the in-force time is credited
        self.refused_old = 0  # twists older than the timeout on arrival, or than the last stop
        self.stale_state_starts = 0  # ticks that could not start: the measured posture too old
        self.limited_steps = 0
        self.integrated_s = 0.0  # motion time integrated (s, all sessions)

    def on_state(self, t_s: float, q_rad: np.ndarray) -> None:
        """Measured posture [pitch, yaw] (rad) received at ``t_s``."""
        self.q = np.asarray(q_rad, dtype=float).copy()
        self.state_t = float(t_s)

    def on_twist(self, t_s: float, v_m_s: np.ndarray, age_s: float = 0.0) -> bool:
        """A tip velocity received at ``t_s``, published ``age_s`` earlier; False when refused."""
        v = np.asarray(v_m_s, dtype=float)
        if v.shape != (3,) or not np.all(np.isfinite(v)):
            return False
        age = max(0.0, float(age_s)) if math.isfinite(age_s) else math.inf
        start = t_s - age
        if not np.any(v):  # stop now
            self.twist = np.zeros(3)
            self.force_until = min(self.force_until, t_s)
            self.stop_stamp = max(self.stop_stamp, start)
            return True
        if age > self.twist_timeout_s or start < self.stop_stamp:  # too old, or published before a stop
            self.refused_old += 1
            return False
        if start > self.force_until:  # a gap: a new in-force span begins
            self.force_from = start
        self.force_until = max(self.force_until, start + self.twist_timeout_s)
        self.twist = v.copy()
        return True

    def in_force(self, t_s: float) -> bool:
        """Whether a non-zero twist is in force at ``t_s``."""
        return bool(np.any(self.twist)) and self.force_from <= t_s < self.force_until

    def _accrue(self, t_s: float) -> None:
        lo, hi = max(self._acc_t, self.force_from), min(t_s, self.force_until)
        if hi > lo:
            self._credit = min(self.max_credit_s, self._credit + (hi - lo))
        self._acc_t = max(self._acc_t, t_s)

    def tick(self, t_s: float) -> TeleopCommand | None:
        """The command at tick time ``t_s``: a move, one hold when the session ends, else None."""
        if not self.in_force(t_s):
            if self.target is None:
                return None
            hold, self.target = self.target, None  # the session ended: hold where it is, once
            return TeleopCommand(hold.copy(), np.zeros(2), True, False)
        if self.target is None:  # (re)start from the measured posture, only a fresh one
            if self.q is None or t_s - self.state_t > self.state_timeout_s:
                self.stale_state_starts += 1
                return None
            self.target = self.q.copy()
            self._credit = self.period_s  # the one-step slack
            self._acc_t = self.force_from  # in-force time before this tick counts (capped at 2 P)
        self._accrue(t_s)
        dt = min(self.period_s, self._credit)
        self._credit -= dt
        prev = self.target
        if dt <= 0.0:
            return TeleopCommand(prev.copy(), np.zeros(2), False, False)
        sol = self.rr.step(prev, self.twist, dt)
        self.target = sol.target_rad
        self.integrated_s += dt
        if sol.limited:
            self.limited_steps += 1
        return TeleopCommand(sol.target_rad.copy(), (sol.target_rad - np.clip(prev, -self.rr.bound_rad, self.rr.bound_rad))
                             / self.period_s, False, sol.limited)
