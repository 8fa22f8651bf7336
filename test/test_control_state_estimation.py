"""Counts -> rad, link angles from motor encoders, filtered-difference velocities."""
import math

import numpy as np
import pytest

from shoulder_ros.control.state_estimation import EncoderReading, JointStateEstimator, counts_to_rad
from shoulder_ros.model.kinematics import joint_to_motor


def test_counts_and_kinematic_link_angles_and_velocity():
    est = JointStateEstimator(1000.0, 65536.0, 0.123, velocity_cutoff_hz=50.0, use_link_encoders=False)
    wp, wy = 0.5, -0.3  # link rates (rad/s)
    for k in range(400):
        t = k * 1e-3
        mr, ml = joint_to_motor(wp * t, wy * t)
        cr, cl = np.round(np.array([mr, ml]) * 1000 / (2 * math.pi))
        e = est.update(EncoderReading(t, np.array([cr, cl]), np.array([1.0, -2.0]), np.array([1, 2])))
    assert counts_to_rad(250, 1000.0) == pytest.approx(math.pi / 2)
    assert not e.link_from_link_encoders
    assert e.link_position_rad == pytest.approx([wp * t, wy * t], abs=2 * math.pi / 1000 / 9)
    assert e.link_velocity_rad_s == pytest.approx([wp, wy], abs=0.05)
    assert e.motor_effort_nm == pytest.approx([0.123, -0.246])


def test_link_encoders_preferred_when_present():
    est = JointStateEstimator(1000.0, 65536.0, 0.123)
    e = est.update(EncoderReading(0.0, np.array([0, 0]), np.zeros(2), np.array([16384, -8192])))
    assert e.link_from_link_encoders and e.link_position_rad == pytest.approx([math.pi / 2, -math.pi / 4])
