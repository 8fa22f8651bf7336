"""Physical checks of the model layer, each against an independent computation."""
from __future__ import annotations

import math

import numpy as np
import pytest

from shoulder_ros.model import Plant, load_model
from shoulder_ros.model import layout as L
from shoulder_ros.model.dynamics import loss_coefficients, shaft_losses
from shoulder_ros.model.effects.cable_stiffness_nonlinear import eq11_stiffness
from shoulder_ros.model.equilibrium import find_equilibria
from shoulder_ros.model.kinematics import (joint_jacobian, motor_jacobian, motor_to_joint, joint_to_motor,
                                           rotation_matrix, tip_position, tip_resolution_m, workspace_area_m2)
from shoulder_ros.model.potential import potential_energy_j, spring_length_m


# ------------------------------------------------------------------ kinematics ----------------
@pytest.mark.parametrize("p,y", [(0.0, 0.0), (0.4, -0.7), (-1.0, 1.1), (1.13, 0.2)])
def test_jacobians_match_finite_differences(p, y):
    lo, h = 0.315, 1e-6
    jq = joint_jacobian(p, y, lo)
    fd = np.column_stack([(tip_position(p + h, y, lo) - tip_position(p - h, y, lo)) / (2 * h),
                          (tip_position(p, y + h, lo) - tip_position(p, y - h, lo)) / (2 * h)])
    np.testing.assert_allclose(jq, fd, atol=1e-8)
    # motor Jacobian (Eq. 10) against differences in motor angles through Eqs. 1-6
    mr, ml = joint_to_motor(p, y)
    cols = []
    for dm in ([h, 0.0], [0.0, h]):
        pp, yp = motor_to_joint(mr + dm[0], ml + dm[1])
        pm, ym = motor_to_joint(mr - dm[0], ml - dm[1])
        cols.append((tip_position(pp, yp, lo) - tip_position(pm, ym, lo)) / (2 * h))
    np.testing.assert_allclose(motor_jacobian(p, y, lo), np.column_stack(cols), atol=1e-9)
    # Eq. 10 written out by hand
    sp, cp, sy, cy = math.sin(p), math.cos(p), math.sin(y), math.cos(y)
    eq10 = np.array([[-lo * cy, lo * cy], [lo * cp * cy - lo * sp * sy, lo * cp * cy + lo * sp * sy],
                     [lo * sp * cy + lo * cp * sy, lo * sp * cy - lo * cp * sy]]) / 18
    np.testing.assert_allclose(motor_jacobian(p, y, lo), eq10, atol=1e-12)


def test_rotation_matrix_is_eq8_and_orthonormal():
    R = rotation_matrix(0.3, -0.5)
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(R @ np.array([0, 0, -0.315]), tip_position(0.3, -0.5, 0.315), atol=1e-12)
    assert tip_position(0.0, 0.0, 1.0)[2] == -1.0  # link along -Z at zero


def test_workspace_and_resolution_against_table1():
    lim = math.radians(65)
    # numerical surface integral of |dr/dp x dr/dy| over the square of limits
    n = 400
    g = np.linspace(-lim, lim, n)
    P, Y = np.meshgrid(g, g, indexing="ij")
    h = 1e-6
    dp = (tip_position(P + h, Y, 0.315) - tip_position(P - h, Y, 0.315)) / (2 * h)
    dy = (tip_position(P, Y + h, 0.315) - tip_position(P, Y - h, 0.315)) / (2 * h)
    dA = np.linalg.norm(np.cross(dp, dy), axis=-1)
    area = np.trapezoid(np.trapezoid(dA, g, axis=1), g)
    assert workspace_area_m2(0.315, lim) == pytest.approx(area, rel=1e-4)
    assert tip_resolution_m(0.315, 1000) == pytest.approx(0.11e-3, rel=0.01)  # Table 1: 0.11 mm


# ------------------------------------------------------------------ Eqs. 11-18 -----------------
def test_eq11_tends_to_eq13_and_softens_as_design_says():
    ea, mu, r, L_ = 1e5, 0.15, 0.057, 0.06
    k13 = 4 * ea * r**2 / L_
    for m in (1e-3, 1e-5, 1e-7):
        k = eq11_stiffness(m, ea, mu, mu, r, r, L_, 200.0, "pitch")
        assert k == pytest.approx(k13, rel=10 * m + 1e-6)
        assert eq11_stiffness(m, ea, mu, mu, r, r, L_, 200.0, "yaw") == pytest.approx(4 * ea * r**2 / L_, rel=10 * m + 1e-6)
    # DESIGN.md: about 40 % of Eq. 13 at 10 N m
    assert eq11_stiffness(10.0, ea, mu, mu, r, r, L_, 200.0) / k13 == pytest.approx(0.40, abs=0.02)
    # monotonic softening
    ks = eq11_stiffness(np.linspace(0.01, 40, 50), ea, mu, mu, r, r, L_, 200.0)
    assert np.all(np.diff(ks) < 0)


def test_eq17_eq18_loss_torques_at_hand_computed_points():
    P = np.zeros(L.NP)
    P[L.EA] = 1e5
    P[L.BCOEF] = 0.0358125
    P[L.TL_SCALE] = 1.0
    tau, d, r = 10.0, 0.020, 0.057
    # Eq. 18 in the paper's units: M_fr [N mm] = 35812.5 H d / (n r), H [kW] = tau n / 1000
    n = 2.0
    m_fr_nmm = 35812.5 * (tau * n / 1000.0) * (d * 1e3) / (n * r * 1e3)
    P[L.F_BEAR] = 1.0
    got = shaft_losses(tau, 50.0, r, d, 1e-3, *loss_coefficients(P))  # fast rotation: tanh = 1
    assert -got == pytest.approx(m_fr_nmm / 1000.0, rel=1e-9)
    assert -got == pytest.approx(0.12566, rel=1e-4)
    # Eq. 17: eta = 1 - M/(2 R EA) -> loss (1 - eta) M
    P[L.F_BEAR] = 0.0
    P[L.F_TLOSS] = 1.0
    eta = 1.0 - tau / (2 * r * 1e5)
    got = shaft_losses(tau, -50.0, r, d, 1e-3, *loss_coefficients(P))  # opposes a negative rotation: positive torque
    assert got == pytest.approx((1 - eta) * tau, rel=1e-9)


# ------------------------------------------------------------------ energy ---------------------
def stored_energy(plant: Plant, X: np.ndarray) -> np.ndarray:
    """Kinetic + gravity/spring + cable + stop + magnetic energy (J), written independently."""
    cfg = plant.cfg
    r = cfg.robot
    g, c, i, m = r.geometry, r.cable, r.inertia, r.motor
    mpay = cfg.effects.get("payload", {}).get("payload_kg", 0.0)
    f_i = cfg.effects.get("spring_initial_tension", {}).get("initial_tension_n", 0.0)
    jm = cfg.effects["rotor_inertia"]["rotor_inertia_kg_m2"]
    ea = cfg.effects.get("cable_compliance", {}).get("axial_stiffness_n", c.axial_stiffness_n)
    if plant.flexible:
        q, v = X[:, :8], X[:, 8:16]
        p, y, dp, dy = q[:, 6], q[:, 7], v[:, 6], v[:, 7]
        ke_drive = 0.5 * (jm * (v[:, 0] ** 2 + v[:, 1] ** 2) + i.winch2_kg_m2 * (v[:, 2] ** 2 + v[:, 3] ** 2)
                          + i.pulley_kg_m2 * (v[:, 4] ** 2 + v[:, 5] ** 2))
        k1, k2, kd = ea / c.stage1_span_m, ea / c.stage2_span_m, ea / c.differential_span_m
        d1 = g.stage1_driver_radius_m * q[:, :2] - g.stage1_driven_radius_m * q[:, 2:4]
        d2 = g.stage2_driver_radius_m * q[:, 2:4] - g.stage2_driven_radius_m * q[:, 4:6]
        R = g.differential_pitch_radius_m
        dd = np.column_stack([R * (q[:, 4] - p - y), R * (q[:, 5] - p + y)])
        slack = "cable_slack" in cfg.effects
        t0 = cfg.effects["cable_slack"]["pretension_n"] if slack else c.pretension_n

        def loop_energy(k, d):
            """Two spans elongated +-d: sum of int T dx with T = T0 + k x (clipped at zero when slack)."""
            if not slack:
                return (k * d**2).sum(1)  # 2 * (k d^2 / 2)
            def span(x):
                return np.where(x > -t0 / k, t0 * x + 0.5 * k * x**2, -t0**2 / (2 * k))
            return (span(d) + span(-d)).sum(1)

        cable = loop_energy(k1, d1) + loop_energy(k2, d2)
        if "cable_stiffness_nonlinear" in cfg.effects:
            nl = cfg.effects["cable_stiffness_nonlinear"]
            dpitch = (dd[:, 0] + dd[:, 1]) / (2 * R)
            dyaw = (dd[:, 0] - dd[:, 1]) / (2 * R)
            for axis, dl in (("pitch", dpitch), ("yaw", dyaw)):
                # U(delta) = M delta - int_0^M m/K(m) dm with delta(M) = M/K(M) (Eq. 11 secant law)
                Mg = np.linspace(1e-9, 400.0, 400001)
                dg = Mg / eq11_stiffness(Mg, ea, nl["friction_coefficient"], nl["friction_coefficient"], R, R,
                                         c.differential_span_m, nl["pretension_n"], axis)
                Ug = Mg * dg - np.concatenate([[0.0], np.cumsum(0.5 * (dg[1:] + dg[:-1]) * np.diff(Mg))])
                cable = cable + np.interp(np.abs(dl), dg, Ug)
        else:
            cable = cable + loop_energy(kd, dd)
        i_a = X[:, 16:18]
    else:
        p, y, dp, dy = X[:, 0], X[:, 1], X[:, 2], X[:, 3]
        ke_drive = 0.5 * (2 * 81 * jm + 2 * 9 * i.winch2_kg_m2 + 2 * i.pulley_kg_m2) * (dp**2 + dy**2)
        cable = 0.0
        i_a = X[:, 4:6]
    lo = g.link_length_m
    ixx, iyy = i.link_ixx_kg_m2 + mpay * lo**2, i.link_iyy_kg_m2 + mpay * lo**2
    cy, sy = np.cos(y), np.sin(y)
    ke_link = 0.5 * ((i.pitch_aggregate_kg_m2 + ixx * cy**2 + i.link_izz_kg_m2 * sy**2) * dp**2 + iyy * dy**2)
    pe = potential_energy_j(p, y, r, payload_kg=mpay, initial_tension_n=f_i)
    if "joint_limits" in cfg.effects:
        jl = cfg.effects["joint_limits"]
        pen = np.maximum(np.abs(np.column_stack([p, y])) - jl["limit_rad"], 0.0)
        pe = pe + 0.5 * jl["stiffness_nm_per_rad"] * (pen**2).sum(1)
    mag = 0.5 * m.inductance_h * (i_a**2).sum(1) if cfg.electrical else 0.0
    return ke_drive + ke_link + pe + cable + mag


def _lossless(flexible: bool):
    eff = {"rotor_inertia": {}, "spring_initial_tension": {}, "payload": {"payload_kg": 1.0}}
    if flexible:
        eff["cable_compliance"] = {"stage_damping_s": 0.0, "differential_damping_s": 0.0}
    return load_model("nominal").with_effects(eff)


@pytest.mark.parametrize("flexible", [False, True])
def test_energy_conserved_without_losses_drives_off(flexible):
    """The model's forces derive from its potential: no energy appears or vanishes.

    A 10 us sub-step keeps RK4's own (sixth-order) amplitude error on the 500 Hz cable modes below
    the 1e-6 target; the default step's accuracy is checked against a reference solution in
    test_integrator_accuracy.
    """
    plant = Plant(_lossless(flexible), max_substep_s=1e-5 if flexible else 1e-4)
    x0 = plant.rest_state(0.3, -0.4, 1.0, 2.0)
    if flexible:  # start with the cables stretched so that the stiff modes carry energy too
        x0[0] += 0.02
        x0[8] += 3.0
    t = np.arange(0, 1.0, 1e-3)
    res = plant.simulate(t, np.zeros((len(t), 2)), x0, enabled=False, store_states=True)
    E = stored_energy(plant, res.states)
    drift = np.max(np.abs(E - E[0])) / abs(E[0])
    assert drift < 1e-6, drift


@pytest.mark.parametrize("model", ["nominal_losses", "full"])
def test_energy_balance_with_losses(model):
    """Input work - dissipated energy = change of stored energy, every loss on.

    "full": every effect but the end stops and the (output-side) sensor delay, with a low cable
    pretension so that spans go slack and the Eq. 11 softening acts at high torque. The balance is
    a property of the model, so a 10 us sub-step keeps RK4's error at the slack kinks out of it.
    """
    if model == "full":
        full = load_model("full")
        eff = {k: v for k, v in full.effects.items() if k not in ("sensor_delay", "joint_limits")}
        eff["cable_slack"] = {"pretension_n": 30.0}
        eff["payload"] = {"payload_kg": 2.0}
        cfg = full.with_effects(eff)
        t = np.arange(0, 1.0, 1e-3)
        tau = np.column_stack([1.5 * np.sin(2 * np.pi * 13 * t) + 0.2 * np.sin(2 * np.pi * 1.1 * t),
                               1.2 * np.sin(2 * np.pi * 17 * t + 1.0)])
        plant = Plant(cfg, max_substep_s=1e-5)
    else:
        cfg = load_model("nominal").with_effects({"rotor_inertia": {}, "motor_friction": {}, "bearing_friction": {},
                                                  "transmission_loss": {}, "spring_initial_tension": {}})
        t = np.arange(0, 1.0, 1e-3)
        tau = np.column_stack([0.6 * np.sin(2 * np.pi * 1.1 * t) + 0.2 * np.sin(2 * np.pi * 9 * t),
                               0.5 * np.sin(2 * np.pi * 0.7 * t + 1.0)])
        plant = Plant(cfg, max_substep_s=1e-4)
    res = plant.simulate(t, tau, plant.rest_state(0.1, 0.05), store_states=True)
    if model == "full":  # the slack and softening regimes were really visited
        assert np.max(np.abs(res.signals["stage2_right/tension_difference"])) > 2 * 30.0
    E = stored_energy(plant, res.states)
    nx = plant.nx
    w_in = res.states[:, nx - 2]
    w_diss = res.states[:, nx - 1]
    assert w_diss[-1] > 0.0
    balance = (w_in - w_diss) - (E - E[0])
    scale = max(np.max(np.abs(w_in)), np.max(np.abs(E - E[0])))
    assert np.max(np.abs(balance)) / scale < 1e-5, np.max(np.abs(balance)) / scale


def test_flexible_approaches_rigid_as_cables_stiffen():
    base = {"rotor_inertia": {}, "spring_initial_tension": {}}
    rigid = Plant(load_model("nominal").with_effects(base))
    t = np.arange(0, 0.5, 1e-3)
    tau = np.column_stack([0.4 * np.sin(2 * np.pi * 2 * t), 0.3 * np.sin(2 * np.pi * 3 * t + 0.5)])
    ref = rigid.simulate(t, tau, rigid.rest_state(0.2, 0.1)).signals
    errs = []
    for ea in (1e5, 1e6, 1e7):
        fl = Plant(load_model("nominal").with_effects({**base, "cable_compliance": {"axial_stiffness_n": ea}}))
        s = fl.simulate(t, tau, fl.rest_state(0.2, 0.1)).signals
        errs.append(max(np.max(np.abs(s["shoulder_pitch/position"] - ref["shoulder_pitch/position"])),
                        np.max(np.abs(s["shoulder_yaw/position"] - ref["shoulder_yaw/position"]))))
    assert errs[0] > errs[1] > errs[2]
    assert errs[2] < 0.02 * errs[0] + 1e-6
    # compliance scales as 1/EA: a tenfold stiffer cable, about a tenfold smaller deviation
    assert errs[1] / errs[2] == pytest.approx(10.0, rel=0.5)


# ------------------------------------------------------------------ equilibria -----------------
def test_equilibria_are_rest_points_and_free_responses_end_there():
    cfg = load_model("full")
    eqs = find_equilibria(cfg)
    stable = [e for e in eqs if e.kind == "stable"]
    assert stable, eqs
    plant = Plant(cfg)
    for e in eqs:
        # at rest at the equilibrium with drives off the link accelerations vanish
        x = plant.rest_state(e.pitch_rad, e.yaw_rad)
        dx = plant.derivative(x, enabled=False)
        assert abs(dx[8 + L.X_PITCH]) < 1e-6 and abs(dx[8 + L.X_YAW]) < 1e-6
        # and a state slightly off the analysis' point is not at rest (the test can fail)
        x2 = plant.rest_state(e.pitch_rad - 0.02, e.yaw_rad)
        assert abs(plant.derivative(x2, enabled=False)[8 + L.X_PITCH]) > 1e-3
    # the paper's second free response from (0, 20 deg) ends at a stable equilibrium found above
    t = np.arange(0, 5.0, 1e-3)
    res = plant.simulate(t, np.zeros((len(t), 2)), plant.rest_state(0.0, math.radians(20)), enabled=False)
    end = np.array([res.signals["shoulder_pitch/position"][-1], res.signals["shoulder_yaw/position"][-1]])
    d = min(np.linalg.norm(end - [e.pitch_rad, e.yaw_rad]) for e in stable)
    assert d < math.radians(0.5)


def test_spring_counterbalance_cancels_gravity_without_initial_tension():
    r = load_model("nominal").robot
    # dV/dp = 0 at yaw 0 for every pitch when F_i = 0 (design k), by differences of V
    for p in np.linspace(-1.1, 1.1, 9):
        h = 1e-6
        dv = (potential_energy_j(p + h, 0.0, r, initial_tension_n=0.0)
              - potential_energy_j(p - h, 0.0, r, initial_tension_n=0.0)) / (2 * h)
        assert abs(dv) < 1e-6
    # with F_i = 20 N: about 0.9 N m up at pitch 0 (DESIGN.md)
    h = 1e-6
    dv = (potential_energy_j(h, 0.0, r) - potential_energy_j(-h, 0.0, r)) / (2 * h)
    a, b = r.spring.attach_m, r.spring.anchor_m
    assert -dv == pytest.approx(a * b * 20.0 / spring_length_m(0.0, a, b), rel=1e-6)
    assert -dv == pytest.approx(0.9, abs=0.01)
