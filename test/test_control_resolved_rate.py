"""Resolved-rate teleop against finite differences of tip_position."""
import math

import numpy as np
import pytest

from shoulder_ros.control.resolved_rate import ResolvedRateController, damped_least_squares
from shoulder_ros.model.kinematics import tip_position

L = 0.315
LIM = math.radians(65)


def fd_jacobian(p, y, h=1e-7):
    return np.stack([(tip_position(p + h, y, L) - tip_position(p - h, y, L)) / (2 * h),
                     (tip_position(p, y + h, L) - tip_position(p, y - h, L)) / (2 * h)], axis=1)


@pytest.mark.parametrize("q", [(0.0, 0.0), (0.4, 0.3), (-0.7, 0.9), (1.0, -1.0)])
def test_rates_reproduce_a_tangential_tip_velocity(q):
    rr = ResolvedRateController(L, LIM, max_joint_rate_rad_s=100.0)
    jfd = fd_jacobian(*q)
    qd_true = np.array([0.3, -0.2])
    v = jfd @ qd_true  # reachable (tangential) velocity
    qd, smin, lam, limited = rr.joint_rates(np.array(q), v)
    assert qd == pytest.approx(qd_true, abs=1e-6)
    assert smin == pytest.approx(L * min(1.0, math.cos(q[1])), rel=1e-6) and lam == 0.0 and not limited


def test_radial_component_is_dropped_least_squares():
    rr = ResolvedRateController(L, LIM, max_joint_rate_rad_s=100.0)
    q = np.array([0.3, 0.2])
    radial = tip_position(*q, L) / L
    jfd = fd_jacobian(*q)
    v = jfd @ np.array([0.1, 0.2]) + 0.5 * radial
    qd, *_ = rr.joint_rates(q, v)
    ref = np.linalg.lstsq(jfd, v, rcond=None)[0]
    assert qd == pytest.approx(ref, abs=1e-6)


def test_damping_bounds_rates_near_a_singularity():
    jac = fd_jacobian(0.2, math.radians(89.9))  # cos(yaw) ~ 0
    v = jac[:, 0] / np.linalg.norm(jac[:, 0]) * 0.1
    qd_plain = np.linalg.lstsq(jac, v, rcond=None)[0]
    qd, smin, lam = damped_least_squares(jac, v, 0.2 * L, 0.1 * L)
    assert lam > 0 and smin < 0.01
    assert np.abs(qd).max() < 0.1 * np.abs(qd_plain).max()


def test_limits_clamp_target_and_freeze_the_blocked_joint():
    margin = math.radians(3)
    rr = ResolvedRateController(L, LIM, limit_margin_rad=margin, max_joint_rate_rad_s=10.0)
    bound = LIM - margin
    q = np.array([bound, 0.0])
    jfd = fd_jacobian(*q)
    v = jfd @ np.array([1.0, 0.5])  # wants more pitch (blocked) and yaw (free)
    sol = rr.step(q, v, 0.01)
    assert sol.limited and sol.rate_rad_s[0] == 0.0 and sol.rate_rad_s[1] > 0.0
    assert sol.target_rad[0] == pytest.approx(bound)
    # integration up to the bound clamps
    q = np.zeros(2)
    for _ in range(500):
        q = rr.step(q, fd_jacobian(*q) @ np.array([1.0, -1.0]), 0.01).target_rad
    assert q == pytest.approx([bound, -bound])


def test_rate_cap_keeps_direction():
    rr = ResolvedRateController(L, LIM, max_joint_rate_rad_s=0.5)
    v = fd_jacobian(0.0, 0.0) @ np.array([2.0, 1.0])
    qd, _, _, limited = rr.joint_rates(np.zeros(2), v)
    assert limited and qd == pytest.approx([0.5, 0.25])
