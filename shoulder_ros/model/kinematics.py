"""Ideal kinematics of the compound joint (paper Eqs. 1-10), vectorised over numpy arrays.

Angles in rad, rates in rad/s, lengths in m. Frames: fixed {XYZ} with Y up and gravity along -Y;
the link points along -Z at pitch = yaw = 0; R = Rx(pitch) Ry(yaw) (Eq. 8).

Right motor drives pulley#1, left motor drives pulley#2; each side has two 3:1 cable stages
(Eqs. 1-4), and the differential gives pitch = (theta_1 + theta_2)/2, yaw = (theta_1 - theta_2)/2
(Eqs. 5-6), so the motor-rate Jacobian carries 1/18 (Eq. 10).
"""
from __future__ import annotations

import math

import numpy as np

__all__ = [
    "STAGE_RATIO",
    "MOTOR_TO_PULLEY",
    "motor_to_winch",
    "winch_to_pulley",
    "pulley_to_joint",
    "joint_to_pulley",
    "motor_to_joint",
    "joint_to_motor",
    "rotation_matrix",
    "tip_position",
    "tip_velocity",
    "joint_jacobian",
    "motor_jacobian",
    "workspace_area_m2",
    "tip_resolution_m",
]

STAGE_RATIO = 3.0  # each cable stage, Eqs. 1-4 (ideal drum ratio R/r)
MOTOR_TO_PULLEY = STAGE_RATIO * STAGE_RATIO  # 9


def motor_to_winch(motor_rad, ratio: float = STAGE_RATIO):
    """Winch#2 angle from the motor (winch#1) angle, Eqs. 1-2: theta_w2 = theta_w1 / 3."""
    return np.asarray(motor_rad) / ratio


def winch_to_pulley(winch_rad, ratio: float = STAGE_RATIO):
    """Pulley angle from the winch#2 angle, Eqs. 3-4: theta_i = theta_w2 / 3."""
    return np.asarray(winch_rad) / ratio


def pulley_to_joint(pulley1_rad, pulley2_rad):
    """(pitch, yaw) from the pulley angles, Eqs. 5-6."""
    p1, p2 = np.asarray(pulley1_rad), np.asarray(pulley2_rad)
    return 0.5 * (p1 + p2), 0.5 * (p1 - p2)


def joint_to_pulley(pitch_rad, yaw_rad):
    """Inverse of Eqs. 5-6: theta_1 = pitch + yaw, theta_2 = pitch - yaw."""
    p, y = np.asarray(pitch_rad), np.asarray(yaw_rad)
    return p + y, p - y


def motor_to_joint(motor_right_rad, motor_left_rad, ratio: float = MOTOR_TO_PULLEY):
    """(pitch, yaw) from the motor angles through both stages and the differential (Eqs. 1-6)."""
    return pulley_to_joint(np.asarray(motor_right_rad) / ratio, np.asarray(motor_left_rad) / ratio)


def joint_to_motor(pitch_rad, yaw_rad, ratio: float = MOTOR_TO_PULLEY):
    """(motor_right, motor_left) angles for a joint posture: theta_m = 9 (pitch +- yaw)."""
    p1, p2 = joint_to_pulley(pitch_rad, yaw_rad)
    return ratio * p1, ratio * p2


def rotation_matrix(pitch_rad: float, yaw_rad: float) -> np.ndarray:
    """Link orientation R = Rx(pitch) Ry(yaw), Eq. 8 (3x3)."""
    sp, cp = math.sin(pitch_rad), math.cos(pitch_rad)
    sy, cy = math.sin(yaw_rad), math.cos(yaw_rad)
    return np.array([[cy, 0.0, sy], [sp * sy, cp, -sp * cy], [-cp * sy, sp, cp * cy]])


def tip_position(pitch_rad, yaw_rad, link_length_m: float) -> np.ndarray:
    """Tip position r = R [0, 0, -l_o] in {XYZ} (m); shape (..., 3)."""
    p, y = np.asarray(pitch_rad, dtype=float), np.asarray(yaw_rad, dtype=float)
    sp, cp, sy, cy = np.sin(p), np.cos(p), np.sin(y), np.cos(y)
    return link_length_m * np.stack([-sy, sp * cy, -cp * cy], axis=-1)


def tip_velocity(pitch_rad, yaw_rad, pitch_rate, yaw_rate, link_length_m: float) -> np.ndarray:
    """Tip velocity in {XYZ} (m/s), Eq. 9; shape (..., 3)."""
    p, y = np.asarray(pitch_rad, dtype=float), np.asarray(yaw_rad, dtype=float)
    dp, dy = np.asarray(pitch_rate, dtype=float), np.asarray(yaw_rate, dtype=float)
    sp, cp, sy, cy = np.sin(p), np.cos(p), np.sin(y), np.cos(y)
    lo = link_length_m
    return np.stack(
        [-lo * dy * cy, lo * dp * cp * cy - lo * dy * sp * sy, lo * dp * sp * cy + lo * dy * cp * sy], axis=-1
    )


def joint_jacobian(pitch_rad: float, yaw_rad: float, link_length_m: float) -> np.ndarray:
    """3x2 Jacobian d(tip velocity)/d(pitch rate, yaw rate) from Eq. 9."""
    sp, cp = math.sin(pitch_rad), math.cos(pitch_rad)
    sy, cy = math.sin(yaw_rad), math.cos(yaw_rad)
    lo = link_length_m
    return np.array([[0.0, -lo * cy], [lo * cp * cy, -lo * sp * sy], [lo * sp * cy, lo * cp * sy]])


def motor_jacobian(pitch_rad: float, yaw_rad: float, link_length_m: float, ratio: float = MOTOR_TO_PULLEY) -> np.ndarray:
    """3x2 motor-rate Jacobian of Eq. 10 (columns motor_right, motor_left; 1/18 for ratio 9)."""
    jq = joint_jacobian(pitch_rad, yaw_rad, link_length_m)
    # pitch_rate = (w_r + w_l)/(2 ratio), yaw_rate = (w_r - w_l)/(2 ratio)
    dq_dm = np.array([[1.0, 1.0], [1.0, -1.0]]) / (2.0 * ratio)
    return jq @ dq_dm


def workspace_area_m2(link_length_m: float, limit_rad: float) -> float:
    """Area swept by the tip on its sphere for |pitch|, |yaw| <= limit.

    With r(p, y) = l R [0,0,-1], |dr/dp x dr/dy| = l^2 cos(y), so
    A = l^2 * (2 limit) * 2 sin(limit).
    """
    return link_length_m**2 * (2.0 * limit_rad) * (2.0 * math.sin(limit_rad))


def tip_resolution_m(link_length_m: float, motor_counts_per_rev: float, ratio: float = MOTOR_TO_PULLEY) -> float:
    """Tip resolution (m): l_o times the link-angle change of one motor encoder count.

    One count of one motor changes pitch and yaw each by (2 pi / counts) / (2 ratio) = 1/18 of the
    count (Eq. 10), so the tip moves l_o 2 pi / (counts 18) along each joint direction: Table 1's
    0.11 mm for 1000 counts/rev. (The diagonal tip motion of that single count is sqrt(1 + cos^2 yaw)
    times larger, 0.155 mm at yaw = 0.)
    """
    return link_length_m * 2.0 * math.pi / (motor_counts_per_rev * 2.0 * ratio)
