"""Gravity and spring-counterbalance potential of the compound joint (DESIGN.md section 3).

V_g = g (m_l l_c + m_L l_o) sin(pitch) cos(yaw)
V_s = k l^2 / 2 + F_i l,   l = sqrt(a^2 + b^2 - 2 a b sin(pitch))
Units: J for energies, N m for the generalised forces dV/dq, rad for angles. Vectorised.
"""
from __future__ import annotations

import numpy as np

from .parameters import RobotParameters

__all__ = ["spring_length_m", "potential_energy_j", "potential_gradient_nm"]


def spring_length_m(pitch_rad, attach_m: float, anchor_m: float):
    """Counterbalance spring length l(pitch) (m)."""
    return np.sqrt(attach_m**2 + anchor_m**2 - 2.0 * attach_m * anchor_m * np.sin(pitch_rad))


def _terms(robot: RobotParameters, payload_kg: float | None, initial_tension_n: float | None):
    i, s = robot.inertia, robot.spring
    m_l = i.payload_kg if payload_kg is None else payload_kg
    f_i = s.initial_tension_n if initial_tension_n is None else initial_tension_n
    mgl = i.gravity_m_s2 * (i.link_mass_kg * i.link_com_m + m_l * robot.geometry.link_length_m)
    return mgl, s.stiffness_n_per_m, f_i, s.attach_m, s.anchor_m


def potential_energy_j(pitch_rad, yaw_rad, robot: RobotParameters, *, payload_kg: float | None = None,
                       initial_tension_n: float | None = None):
    """Gravity + spring potential (J). ``payload_kg``/``initial_tension_n`` override the robot's."""
    mgl, k, f_i, a, b = _terms(robot, payload_kg, initial_tension_n)
    ell = spring_length_m(pitch_rad, a, b)
    return mgl * np.sin(pitch_rad) * np.cos(yaw_rad) + 0.5 * k * ell**2 + f_i * ell


def potential_gradient_nm(pitch_rad, yaw_rad, robot: RobotParameters, *, payload_kg: float | None = None,
                          initial_tension_n: float | None = None):
    """(dV/dpitch, dV/dyaw) in N m: the joint torques that hold the link still against V."""
    mgl, k, f_i, a, b = _terms(robot, payload_kg, initial_tension_n)
    sp, cp = np.sin(pitch_rad), np.cos(pitch_rad)
    sy, cy = np.sin(yaw_rad), np.cos(yaw_rad)
    ell = spring_length_m(pitch_rad, a, b)
    d_pitch = mgl * cp * cy - a * b * cp * (k + f_i / ell)
    d_yaw = -mgl * sp * sy
    return d_pitch, d_yaw
