"""Joint PD + gravity/spring compensation against independent computations."""
import math

import numpy as np
import pytest

from shoulder_ros.control.joint_pd import JointFeedback, JointPDController, joint_to_motor_torque
from shoulder_ros.model.kinematics import joint_to_motor
from shoulder_ros.model.parameters import load_robot_parameters
from shoulder_ros.model.potential import potential_energy_j

ROBOT = load_robot_parameters()


def fb_at(p, y, dp=0.0, dy=0.0):
    mr, ml = joint_to_motor(p, y)
    vr, vl = joint_to_motor(dp, dy)
    return JointFeedback(np.array([mr, ml], float), np.array([vr, vl], float), np.array([p, y]), np.array([dp, dy]))


def test_torque_mapping_is_the_transpose_of_the_ideal_ratios():
    # virtual work: tau_m . dtheta_m == tau_q . dq for any dq
    rng = np.random.default_rng(1)
    for _ in range(20):
        tq = rng.normal(size=2)
        dq = rng.normal(size=2) * 1e-3
        tm = joint_to_motor_torque(tq)
        dm = np.array(joint_to_motor(dq[0], dq[1]))
        assert tm @ dm == pytest.approx(tq @ dq, rel=1e-12)


@pytest.mark.parametrize("p,y", [(0.0, 0.0), (0.3, 0.2), (-0.5, 0.6), (1.0, -0.4)])
def test_compensation_equals_finite_difference_of_the_potential(p, y):
    ctl = JointPDController(ROBOT, kp_nm_per_rad=(0, 0), kd_nm_s_per_rad=(0, 0), motor_torque_limit_nm=1e9)
    out = ctl.compute(fb_at(p, y), np.array([p, y]))
    h = 1e-6
    gp = (potential_energy_j(p + h, y, ROBOT) - potential_energy_j(p - h, y, ROBOT)) / (2 * h)
    gy = (potential_energy_j(p, y + h, ROBOT) - potential_energy_j(p, y - h, ROBOT)) / (2 * h)
    assert out.joint_torque_nm == pytest.approx([gp, gy], abs=1e-6)


def test_analytic_gravity_and_tension_options():
    """Without F_i compensation, the pitch torque at yaw 0 is zero for the design spring (k cancels gravity)."""
    i, s = ROBOT.inertia, ROBOT.spring
    p, y = 0.4, 0.3
    ctl = JointPDController(ROBOT, kp_nm_per_rad=(0, 0), kd_nm_s_per_rad=(0, 0), compensate_spring_tension=False,
                            motor_torque_limit_nm=1e9)
    mgl = i.gravity_m_s2 * i.link_mass_kg * i.link_com_m
    k = s.stiffness_n_per_m
    expect_p = mgl * math.cos(p) * math.cos(y) - s.attach_m * s.anchor_m * math.cos(p) * k
    expect_y = -mgl * math.sin(p) * math.sin(y)
    assert ctl.compute(fb_at(p, y), np.array([p, y])).compensation_nm == pytest.approx([expect_p, expect_y], rel=1e-9)
    assert ctl.compute(fb_at(0.2, 0.0), np.array([0.2, 0.0])).compensation_nm[0] == pytest.approx(
        mgl * math.cos(0.2) * (1 - ROBOT.design_spring_stiffness_n_per_m / mgl * s.attach_m * s.anchor_m / 1) + 0.0,
        abs=0.02)
    off = JointPDController(ROBOT, kp_nm_per_rad=(0, 0), kd_nm_s_per_rad=(0, 0), compensate_gravity=False)
    assert off.compute(fb_at(p, y), np.array([p, y])).motor_torque_nm.tolist() == [0.0, 0.0]


def test_pd_terms_and_feedback_selection():
    ctl = JointPDController(ROBOT, kp_nm_per_rad=(100.0, 50.0), kd_nm_s_per_rad=(2.0, 1.0), compensate_gravity=False,
                            motor_torque_limit_nm=1e9)
    out = ctl.compute(fb_at(0.1, -0.05, 0.5, 0.2), np.array([0.2, 0.05]), np.array([0.0, 0.1]))
    expect_q = np.array([100 * 0.1 + 2 * (-0.5), 50 * 0.1 + 1 * (0.1 - 0.2)])
    assert out.joint_torque_nm == pytest.approx(expect_q)
    assert out.motor_torque_nm == pytest.approx([(expect_q[0] + expect_q[1]) / 18, (expect_q[0] - expect_q[1]) / 18])
    # link feedback reads the link encoders, motor feedback the motors: make them disagree
    fb = JointFeedback(np.array(joint_to_motor(0.1, 0.0)), np.zeros(2), np.array([0.0, 0.0]), np.zeros(2))
    link = JointPDController(ROBOT, kp_nm_per_rad=(100.0, 50.0), kd_nm_s_per_rad=(0, 0), compensate_gravity=False,
                             feedback="link", motor_torque_limit_nm=1e9)
    assert link.compute(fb, np.zeros(2)).joint_torque_nm == pytest.approx([0.0, 0.0])
    assert ctl.compute(fb, np.zeros(2)).joint_torque_nm[0] == pytest.approx(-10.0)
    with pytest.raises(ValueError):
        link.compute(JointFeedback(np.zeros(2), np.zeros(2)), np.zeros(2))


def test_saturation_keeps_direction_and_targets_are_clamped():
    ctl = JointPDController(ROBOT, kp_nm_per_rad=(500.0, 500.0), kd_nm_s_per_rad=(0, 0), compensate_gravity=False,
                            motor_torque_limit_nm=1.0, limit_margin_rad=math.radians(5))
    out = ctl.compute(fb_at(0.0, 0.0), np.array([0.8, 0.2]))
    assert out.saturated and max(abs(out.motor_torque_nm)) == pytest.approx(1.0)
    unsat = joint_to_motor_torque(np.array([400.0, 100.0]))
    assert out.motor_torque_nm / np.linalg.norm(out.motor_torque_nm) == pytest.approx(unsat / np.linalg.norm(unsat))
    out = ctl.compute(fb_at(0.0, 0.0), np.array([2.0, -2.0]))
    bound = ROBOT.geometry.joint_limit_rad - math.radians(5)
    assert out.target_clamped and out.target_rad == pytest.approx([bound, -bound])


def test_no_pushing_into_an_end_stop():
    ctl = JointPDController(ROBOT, kp_nm_per_rad=(100.0, 100.0), kd_nm_s_per_rad=(0, 0), compensate_gravity=False,
                            motor_torque_limit_nm=1e9, limit_margin_rad=math.radians(3))
    lim = ROBOT.geometry.joint_limit_rad
    # measured beyond the target band: the outward target is clamped, so PD pulls inward
    out = ctl.compute(fb_at(lim - math.radians(1), 0.0), np.array([lim, 0.0]))
    assert out.target_clamped and out.joint_torque_nm[0] == pytest.approx(-100 * math.radians(2))
    # an outward feed-forward there would push into the stop: removed
    out = ctl.compute(fb_at(lim - math.radians(1), 0.0), np.array([lim, 0.0]), feedforward_nm=np.array([10.0, 0.0]))
    assert out.stop_guard and out.joint_torque_nm[0] == pytest.approx(0.0)
    out = ctl.compute(fb_at(lim - math.radians(1), 0.0), np.array([0.0, 0.0]))
    assert not out.stop_guard and out.joint_torque_nm[0] < 0.0


def test_closed_loop_step_on_an_independent_rigid_model():
    """Rigid 2-DOF link (M from DESIGN section 3, no Coriolis at small rates) with the true potential."""
    i = ROBOT.inertia
    jm, jw, jp = ROBOT.motor.rotor_inertia_kg_m2, i.winch2_kg_m2, i.pulley_kg_m2
    refl = 2 * (81 * jm + 9 * jw + jp)
    ctl = JointPDController(ROBOT)
    q, qd = np.array([0.0, 0.0]), np.zeros(2)
    tgt = np.array([0.3, -0.2])
    dt = 1e-4
    for _ in range(int(1.5 / dt)):
        sy, cy = math.sin(q[1]), math.cos(q[1])
        m = np.array([i.pitch_aggregate_kg_m2 + i.link_ixx_kg_m2 * cy**2 + i.link_izz_kg_m2 * sy**2 + refl,
                      i.link_iyy_kg_m2 + refl])
        out = ctl.compute(fb_at(q[0], q[1], qd[0], qd[1]), tgt)
        h = 1e-6
        grad = np.array([(potential_energy_j(q[0] + h, q[1], ROBOT) - potential_energy_j(q[0] - h, q[1], ROBOT)) / (2 * h),
                         (potential_energy_j(q[0], q[1] + h, ROBOT) - potential_energy_j(q[0], q[1] - h, ROBOT)) / (2 * h)])
        qdd = (out.joint_torque_nm - grad) / m
        qd = qd + qdd * dt
        q = q + qd * dt
    assert q == pytest.approx(tgt, abs=1e-3)
    assert np.abs(qd).max() < 1e-2
