"""The real-drive imperfections of the shoulder model (effects/motor_stribeck_friction.py ...
transmission_backlash.py): each contribution against an independent computation, config errors,
and a closed-loop run of the full plant with each effect on, differing from the nominal in the
signal the effect's signature names."""
from __future__ import annotations

import math

import numpy as np
import pytest

from shoulder_ros.model import ConfigError, Plant, load_model
from shoulder_ros.model import layout as L
from shoulder_ros.model.effects import BUILTIN_EFFECTS, DESIGN_EFFECT_NAMES, REAL_DRIVE_EFFECT_NAMES
from shoulder_ros.model.potential import potential_energy_j

NN = 9.0  # motor angle / pulley angle (3:1 x 3:1)


@pytest.fixture(scope="module")
def rigid():
    return load_model("nominal")


@pytest.fixture(scope="module")
def flexible():
    return load_model("nominal").added("cable_compliance")


def _state(plant: Plant, rng: np.random.Generator) -> np.ndarray:
    """A random state inside the limits with random rates (stretched cables when flexible)."""
    x = plant.rest_state(rng.uniform(-0.6, 0.6), rng.uniform(-0.6, 0.6), rng.uniform(-1, 1), rng.uniform(-1, 1))
    if plant.flexible:
        x[:6] += rng.normal(0.0, 1e-3, 6)
        x[8:14] += rng.normal(0.0, 0.5, 6)
    return x


def _motor_torque_change(cfg, effect, values, x, cmd=(0.0, 0.0)):
    """Flexible structure: the change of each motor's shaft torque (N m) an effect makes at state x,
    J_m times the change of the motor accelerations (dx[8], dx[9])."""
    base, eff = Plant(cfg), Plant(cfg.added(effect, values))
    d = eff.derivative(x, cmd) - base.derivative(x, cmd)
    return d[8:10] * cfg.robot.motor.rotor_inertia_kg_m2, d


# ------------------------------------------------------------------ registry and neutral values ---
def test_registered_off_in_shipped_models_and_in_the_family_library():
    assert set(REAL_DRIVE_EFFECT_NAMES) <= set(BUILTIN_EFFECTS)
    assert not set(REAL_DRIVE_EFFECT_NAMES) & set(load_model("full").effects)
    assert set(load_model("full").effects) == set(DESIGN_EFFECT_NAMES)
    from shoulder_ros.analysis.shoulder_family import ShoulderFamily

    lib = ShoulderFamily(load_model("nominal")).library()
    robot = load_model("nominal").robot
    for name in REAL_DRIVE_EFFECT_NAMES:
        eff = BUILTIN_EFFECTS[name]()
        assert name in lib and lib[name].signature and lib[name].reveal
        specs = eff.param_specs(robot)
        for s in specs:
            assert s.lower <= s.default <= s.upper and s.unit
            if s.neutral is not None:
                assert s.lower <= s.neutral <= s.upper, (name, s.name)
        # the amplitudes have a neutral value (shape parameters such as a Stribeck velocity need none)
        assert any(s.neutral is not None and s.fit for s in specs), name


@pytest.mark.parametrize("structure", ["rigid", "flexible"])
def test_neutral_values_are_the_model_without_the_effect(structure, request):
    cfg = request.getfixturevalue(structure)
    base = Plant(cfg)
    rng = np.random.default_rng(3)
    xs = [_state(base, rng) for _ in range(5)]
    for name in REAL_DRIVE_EFFECT_NAMES:
        eff = BUILTIN_EFFECTS[name]()
        specs = eff.param_specs(cfg.robot)
        vals = {s.name: s.neutral for s in specs if s.neutral is not None}
        req = {r: {} for r in eff.requires}
        p0 = Plant(cfg.with_effects({**cfg.effects, **req}))
        p1 = Plant(cfg.with_effects({**cfg.effects, **req, name: vals}))
        for x in xs:
            cmd = rng.uniform(-0.3, 0.3, 2)
            np.testing.assert_array_equal(p1.derivative(x, cmd), p0.derivative(x, cmd), err_msg=name)
            s0, s1 = p0.signals(x, cmd), p1.signals(x, cmd)
            assert s0 == s1, name


# ------------------------------------------------------------------ contributions ------------------
def test_stribeck_friction_is_the_stribeck_law_at_the_motor(flexible):
    cfg = flexible.added("motor_friction", {"coulomb_friction_nm": 0.01, "viscous_friction_nm_s_per_rad": 0.0})
    fc, fs, vst, oms = 0.01, 0.035, 0.3, cfg.effects["motor_friction"]["friction_velocity_rad_s"]
    x = Plant(cfg).rest_state(0.2, 0.1)
    for w in (-1.0, -0.31, -0.05, 0.02, 0.2, 0.9, 3.0):
        x[8], x[9] = w, -2.0 * w
        dtau, _ = _motor_torque_change(cfg, "motor_stribeck_friction",
                                       {"stiction_excess_nm": fs - fc, "stribeck_velocity_rad_s": vst}, x)
        for j, om in enumerate((w, -2.0 * w)):
            # the whole law minus motor_friction's Coulomb part: (Fs - Fc) exp(-(w/vs)^2) tanh(w/ws)
            law = (fc + (fs - fc) * math.exp(-(om / vst) ** 2)) * math.tanh(om / oms)
            assert dtau[j] == pytest.approx(-(law - fc * math.tanh(om / oms)), rel=1e-9, abs=1e-15)


def test_stribeck_friction_requires_motor_friction(rigid):
    with pytest.raises(ConfigError, match=r"'motor_stribeck_friction' requires \['motor_friction'\]"):
        rigid.added("motor_stribeck_friction")


def test_directional_friction_levels_per_motor_and_direction(flexible):
    vals = {"right_positive_nm": 0.03, "right_negative_nm": 0.004, "left_positive_nm": 0.0,
            "left_negative_nm": 0.02}
    oms = flexible.robot.motor.friction_velocity_rad_s
    x = Plant(flexible).rest_state(0.0, 0.0)
    for wr, wl in ((2.0, 2.0), (-2.0, -2.0), (0.01, -0.03), (-1.0, 1.0)):
        x[8], x[9] = wr, wl
        dtau, _ = _motor_torque_change(flexible, "motor_directional_friction", vals, x)
        sr, sl = math.tanh(wr / oms), math.tanh(wl / oms)
        exp_r = -(vals["right_positive_nm"] if wr > 0 else vals["right_negative_nm"]) * sr
        exp_l = -(vals["left_positive_nm"] if wl > 0 else vals["left_negative_nm"]) * sl
        assert dtau == pytest.approx([exp_r, exp_l], rel=1e-9, abs=1e-15)


def test_cogging_torque_at_the_motor_angle(flexible, rigid):
    vals = {"right_sin_nm": 0.01, "right_cos_nm": -0.004, "left_sin_nm": 0.0, "left_cos_nm": 0.007,
            "periods_per_rev": 6}
    rng = np.random.default_rng(1)
    p = Plant(flexible)
    for _ in range(4):
        x = _state(p, rng)
        dtau, _ = _motor_torque_change(flexible, "motor_cogging_torque", vals, x)
        tr, tl = x[L.X_MR], x[L.X_ML]
        assert dtau == pytest.approx([0.01 * math.sin(6 * tr) - 0.004 * math.cos(6 * tr),
                                      0.007 * math.cos(6 * tl)], rel=1e-9, abs=1e-15)
    # rigid: the motor angle is 9 (pitch +- yaw); the change of the link accelerations is the
    # input matrix B (from two command perturbations of the ideal drive) times the cogging torques
    base, eff = Plant(rigid), Plant(rigid.added("motor_cogging_torque", vals))
    x = base.rest_state(0.31, -0.12, 0.4, 0.2)
    d0 = base.derivative(x, (0.0, 0.0))
    B = np.column_stack([base.derivative(x, (1e-2, 0.0)) - d0, base.derivative(x, (0.0, 1e-2)) - d0])[2:4] / 1e-2
    tr, tl = NN * (0.31 - 0.12), NN * (0.31 + 0.12)
    tau = np.array([0.01 * math.sin(6 * tr) - 0.004 * math.cos(6 * tr), 0.007 * math.cos(6 * tl)])
    np.testing.assert_allclose(eff.derivative(x, (0.0, 0.0))[2:4] - d0[2:4], B @ tau, rtol=1e-7, atol=1e-12)


def test_cogging_periods_must_be_an_integer(rigid):
    with pytest.raises(ConfigError, match="'periods_per_rev' must be an integer"):
        rigid.added("motor_cogging_torque", {"periods_per_rev": 6.5})


def test_drive_gain_scales_the_steady_state_torque_exactly(rigid):
    """The command that holds the link still at a posture (zero acceleration) is 1/gain times the
    nominal one: the drive delivers gain x command; the measured current stays command / K_t."""
    x = Plant(rigid).rest_state(0.4, 0.25)
    rigid_g = rigid.with_effects({**rigid.effects, "payload": {"payload_kg": 1.0}})  # a real load to hold

    def holding(cfg):
        p = Plant(cfg)
        d0 = p.derivative(x, (0.0, 0.0))[2:4]
        B = np.column_stack([p.derivative(x, e)[2:4] - d0 for e in ((1.0, 0.0), (0.0, 1.0))])
        return np.linalg.solve(B, -d0), p

    tau1, _ = holding(rigid_g)
    taug, pg = holding(rigid_g.added("drive_gain_error", {"gain_right": 0.92, "gain_left": 1.1}))
    assert np.abs(tau1).min() > 0.05
    np.testing.assert_allclose(taug, tau1 / np.array([0.92, 1.1]), rtol=1e-10)
    sig = pg.signals(x, taug)
    assert sig["motor_right/current"] == pytest.approx(taug[0] / rigid.robot.motor.torque_constant_nm_per_a, rel=1e-12)
    assert sig["motor_right/effort"] == pytest.approx(0.92 * taug[0], rel=1e-12)


def test_drive_gain_with_the_current_loop_keeps_the_energy_balance(rigid):
    """PI current loop + gain: the back-EMF scales with the torque constant, so input electrical work
    - dissipated energy = change of the stored (kinetic + potential + magnetic) energy."""
    cfg = rigid.added("motor_electrical").added("drive_gain_error", {"gain_right": 0.8, "gain_left": 1.2})
    _energy_balance(cfg, torque_amp=0.3, electrical=True)


def test_link_viscous_damping_energy_balance(rigid):
    """Dissipated energy = integral of b_p pitch'^2 + b_y yaw'^2 and the stored energy falls by it."""
    cfg = rigid.added("link_viscous_damping", {"pitch_nm_s_per_rad": 0.4, "yaw_nm_s_per_rad": 0.9})
    res, plant = _energy_balance(cfg, torque_amp=0.3, electrical=False)
    X = res.states
    dt = float(res.t[1] - res.t[0])
    pw = 0.4 * X[:, L.R_DPITCH] ** 2 + 0.9 * X[:, L.R_DYAW] ** 2
    w = np.concatenate([[0.0], np.cumsum(0.5 * (pw[1:] + pw[:-1]) * dt)])
    assert X[-1, L.X_WDISS_RIGID] > 0.01
    np.testing.assert_allclose(X[:, L.X_WDISS_RIGID], w, rtol=2e-3, atol=1e-6)


def _energy_balance(cfg, torque_amp: float, electrical: bool):
    """The balance is a property of the model: a 100 us sub-step (10 us with the stiff current loop)
    keeps the integrator's error out of it."""
    plant = Plant(cfg, max_substep_s=1e-5 if electrical else 1e-4)
    r = cfg.robot
    t = np.arange(0.0, 1.5, 1e-3)
    # about the balanced posture (the counterbalanced pitch, yaw neutral at pitch 0); cosines, so
    # that the rates have zero mean and the link stays away from the stops
    tau = torque_amp * np.column_stack([np.cos(2 * np.pi * 3.1 * t), np.cos(2 * np.pi * 2.3 * t)])
    res = plant.simulate(t, tau, plant.rest_state(0.0, 0.0), store_states=True)
    X = res.states
    p, y, vp, vy = X[:, 0], X[:, 1], X[:, 2], X[:, 3]
    assert np.abs(p).max() < r.geometry.joint_limit_rad and np.abs(y).max() < r.geometry.joint_limit_rad
    i = r.inertia
    n1 = r.geometry.stage1_driven_radius_m / r.geometry.stage1_driver_radius_m
    n2 = r.geometry.stage2_driven_radius_m / r.geometry.stage2_driver_radius_m
    jd = 2.0 * ((n1 * n2) ** 2 * r.motor.rotor_inertia_kg_m2 + n2**2 * i.winch2_kg_m2 + i.pulley_kg_m2)
    m11 = i.pitch_aggregate_kg_m2 + i.link_ixx_kg_m2 * np.cos(y) ** 2 + i.link_izz_kg_m2 * np.sin(y) ** 2
    e = 0.5 * (m11 + jd) * vp**2 + 0.5 * (i.link_iyy_kg_m2 + jd) * vy**2
    e = e + potential_energy_j(p, y, r, payload_kg=0.0, initial_tension_n=0.0)
    if electrical:
        e = e + 0.5 * r.motor.inductance_h * (X[:, L.X_I_RIGID] ** 2 + X[:, L.X_I_RIGID + 1] ** 2)
    balance = (X[:, L.X_WIN_RIGID] - X[:, L.X_WDISS_RIGID]) - (e - e[0])
    scale = np.abs(e - e[0]).max()
    assert scale > 0.05
    assert np.abs(balance).max() < 1e-5 * scale, np.abs(balance).max() / scale
    return res, plant


def test_motor_viscous_friction_is_b_omega_on_both_motors(flexible):
    x = Plant(flexible).rest_state(0.1, 0.2)
    x[8], x[9] = 3.0, -7.0
    dtau, _ = _motor_torque_change(flexible, "motor_viscous_friction", {"viscous_friction_nm_s_per_rad": 2e-4}, x)
    assert dtau == pytest.approx([-6e-4, 14e-4], rel=1e-9)
    # with motor_friction on the coefficients add
    cfg = flexible.added("motor_friction", {"viscous_friction_nm_s_per_rad": 1e-4})
    dtau2, _ = _motor_torque_change(cfg, "motor_viscous_friction", {"viscous_friction_nm_s_per_rad": 2e-4}, x)
    assert dtau2 == pytest.approx(dtau, rel=1e-9)


def test_backlash_dead_band_step_response(flexible):
    """A motor torque step inside the play: the motor turns freely (theta = tau t^2 / (2 J_m), no
    cable tension) until its stage-1 stretch reaches the half play, then the stage takes up."""
    play = 0.01  # rad at the pulley -> half play 0.045 rad at the motor
    cfg = flexible.added("transmission_backlash", {"play_rad": play})
    plant = Plant(cfg)
    jm = cfg.robot.motor.rotor_inertia_kg_m2
    tau = 0.005
    t = np.arange(0.0, 0.08, 1e-4)
    res = plant.simulate(t, np.tile([tau, 0.0], (len(t), 1)), plant.rest_state(0.0, 0.0))
    th = res.signals["motor_right/position"]
    t_contact = math.sqrt(2.0 * 0.5 * NN * play * jm / tau)  # 0.0520 s
    free = t < 0.95 * t_contact
    np.testing.assert_allclose(th[free], tau * t[free] ** 2 / (2 * jm), rtol=1e-6, atol=1e-12)
    assert np.all(res.signals["stage1_right/tension_difference"][free] == 0.0)
    assert np.all(res.signals["motor_left/position"] == 0.0)
    engaged = t > t_contact + 2e-3
    assert np.abs(res.signals["stage1_right/tension_difference"][engaged]).max() > 1.0
    # without the play the stage pulls from the start
    res0 = Plant(flexible).simulate(t[:200], np.tile([tau, 0.0], (200, 1)), plant.rest_state(0.0, 0.0))
    assert np.abs(res0.signals["stage1_right/tension_difference"][5:]).min() > 0.0


def test_backlash_rigid_is_a_lost_motion_of_the_motor_angle(rigid):
    play = 0.004
    cfg = rigid.added("transmission_backlash", {"play_rad": play, "flank_torque_nm": 1e-3})
    p, p0 = Plant(cfg), Plant(rigid)
    x = p.rest_state(0.2, 0.1, 0.3, -0.2)
    for cmd, sign in (((0.2, 0.15), 1.0), ((-0.2, -0.3), -1.0)):
        s, s0 = p.signals(x, cmd), p0.signals(x, cmd)
        assert s["motor_right/position"] - NN * 0.3 == pytest.approx(sign * NN * play / 2, rel=1e-6)
        assert s["motor_left/position"] - NN * 0.1 == pytest.approx(sign * NN * play / 2, rel=1e-6)
        for k in ("shoulder_pitch/position", "shoulder_yaw/position", "motor_right/effort", "pulley_1/position"):
            assert s[k] == s0[k]
        np.testing.assert_array_equal(p.derivative(x, cmd), p0.derivative(x, cmd))


@pytest.mark.parametrize("effect,values,message", [
    ("drive_gain_error", {"gain_right": 2.0}, r"'gain_right' = 2.0 outside \[0.5, 1.5\]"),
    ("motor_cogging_torque", {"right_sin_nm": 1.0}, r"'right_sin_nm' = 1.0 outside"),
    ("motor_directional_friction", {"left_negative_nm": -0.01}, r"'left_negative_nm' = -0.01 outside"),
    ("link_viscous_damping", {"pitch": 0.1}, r"unknown parameter\(s\) \['pitch'\]"),
    ("transmission_backlash", {"play_rad": float("nan")}, "must be a finite number"),
    ("motor_viscous_friction", {"viscous_friction_nm_s_per_rad": -1e-4}, "outside"),
])
def test_bad_values_are_refused(rigid, effect, values, message):
    with pytest.raises(ConfigError, match=message):
        rigid.added(effect, values)


def test_switchable_from_a_model_yaml(tmp_path):
    path = tmp_path / "drive.yaml"
    path.write_text("model: shoulder\neffects:\n  rotor_inertia: {}\n  motor_friction: {}\n"
                    "  motor_stribeck_friction: {stiction_excess_nm: 0.02}\n"
                    "  motor_cogging_torque: {right_sin_nm: 0.01, periods_per_rev: 8}\n"
                    "  drive_gain_error: {gain_left: 0.9}\n  transmission_backlash: {}\n")
    cfg = load_model(str(path))
    assert cfg.effects["motor_cogging_torque"]["periods_per_rev"] == 8.0
    assert cfg.effects["drive_gain_error"] == {"gain_right": 1.0, "gain_left": 0.9}
    P = Plant(cfg).P
    assert P[L.F_REAL] == 1.0 and P[L.COG_N] == 8.0 and P[L.GAIN_L] == 0.9 and P[L.STR_EXC] == 0.02
    assert P[L.BL_HALF] == pytest.approx(NN * math.radians(0.25) / 2)


# ------------------------------------------------------------------ closed-loop runs of `full` -----
KP, KD = 0.5, 0.03  # motor-angle PD (N m/rad, N m s/rad)
DT = 1e-3


def _reference(kind: str, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Link references (rad): ``sine`` slow sinusoids in pitch and yaw (velocity reversals);
    ``ramp`` pitch at a constant 0.2 rad/s (1.8 rad/s at the motors: cogging below the loop's
    bandwidth); ``fast`` a 1 Hz pitch sinusoid whose inertial torque reverses the transmitted torque
    against the spring's 0.9 N m (backlash is crossed only where the torque changes sign)."""
    if kind == "ramp":
        return -0.4 + 0.2 * t, 0.1 + 0.0 * t
    if kind == "fast":
        return 0.3 * np.sin(2 * np.pi * 1.0 * t), 0.0 * t
    return 0.35 * np.sin(2 * np.pi * 0.4 * t), 0.25 * np.sin(2 * np.pi * 0.25 * t + 0.3)


def _closed_loop(cfg, kind: str = "sine", seconds: float = 4.0):
    """PD on the motor angles tracking link references: (t, commands N x 2, signals dict)."""
    plant = Plant(cfg)
    st = plant.stream(DT)
    t = np.arange(0.0, seconds, DT)
    pr, yr = _reference(kind, t)
    ref = np.column_stack([NN * (pr + yr), NN * (pr - yr)])
    x = plant.rest_state(pr[0], yr[0])
    names = ("motor_right/position", "motor_left/position", "motor_right/velocity", "motor_left/velocity",
             "shoulder_pitch/position", "shoulder_yaw/position", "shoulder_pitch/velocity", "pulley_1/position",
             "pulley_2/position", "motor_right/current")
    idx = [L.Y_INDEX[n] for n in names]
    out = np.empty((len(t), len(names)))
    cmd = np.zeros((len(t), 2))
    c = np.zeros(2)
    for k in range(len(t)):
        y = st.outputs(x, c[0], c[1])
        out[k] = y[idx]
        m = y[[L.Y_MR, L.Y_ML]]
        w = y[[L.Y_DMR, L.Y_DML]]
        c = KP * (ref[k] - m) - KD * w
        cmd[k] = c
        x = st.step(x, c[0], c[1])
    return t, cmd, dict(zip(names, out.T))


@pytest.fixture(scope="module")
def full_runs():
    full = load_model("full")
    runs = {"base": _closed_loop(full), "base_ramp": _closed_loop(full, "ramp"),
            "base_fast": _closed_loop(full, "fast")}
    runs["motor_stribeck_friction"] = _closed_loop(full.added(
        "motor_stribeck_friction", {"stiction_excess_nm": 0.03, "stribeck_velocity_rad_s": 0.5}))
    runs["motor_directional_friction"] = _closed_loop(full.added("motor_directional_friction", {
        "right_positive_nm": 0.03, "right_negative_nm": 0.0, "left_positive_nm": 0.0, "left_negative_nm": 0.0}))
    runs["motor_cogging_torque"] = _closed_loop(full.added("motor_cogging_torque", {
        "right_sin_nm": 0.01, "right_cos_nm": 0.0, "left_sin_nm": 0.0, "left_cos_nm": 0.0}), "ramp")
    runs["drive_gain_error"] = _closed_loop(full.added("drive_gain_error", {"gain_right": 0.85, "gain_left": 1.0}))
    runs["link_viscous_damping"] = _closed_loop(full.added("link_viscous_damping", {"pitch_nm_s_per_rad": 1.0,
                                                                                    "yaw_nm_s_per_rad": 0.0}))
    runs["motor_viscous_friction"] = _closed_loop(full.added("motor_viscous_friction",
                                                             {"viscous_friction_nm_s_per_rad": 2e-3}))
    runs["transmission_backlash"] = _closed_loop(full.added("transmission_backlash", {"play_rad": 0.005}), "fast")
    return runs


def _dcmd(full_runs, name, base="base"):
    t, c1, s1 = full_runs[name]
    _, c0, s0 = full_runs[base]
    assert np.all(np.isfinite(c1)) and np.all(np.isfinite(s1["shoulder_pitch/position"]))
    return t, c1 - c0, s1, s0


def _explained(y, *regressors):
    A = np.column_stack(regressors)
    coef, *_ = np.linalg.lstsq(A, y, rcond=None)
    return 1.0 - np.sum((y - A @ coef) ** 2) / np.sum(y**2), coef


SETTLED = slice(1000, None)  # after the start transient


def test_full_run_stribeck_shows_near_zero_motor_speed(full_runs):
    t, dc, s1, _ = _dcmd(full_runs, "motor_stribeck_friction")
    w = np.abs(s1["motor_right/velocity"])[SETTLED]
    d = np.abs(dc[SETTLED, 0])
    assert d[w < 0.5].mean() > 3.0 * d[w > 2.0].mean()
    assert d[w < 0.5].mean() > 0.005


def test_full_run_directional_friction_one_motor_one_direction(full_runs):
    t, dc, s1, _ = _dcmd(full_runs, "motor_directional_friction")
    wr = s1["motor_right/velocity"][SETTLED]
    d = dc[SETTLED]
    fwd, back = d[wr > 1.0, 0].mean(), d[wr < -1.0, 0].mean()
    assert fwd == pytest.approx(0.03, rel=0.35) and abs(back) < 0.3 * fwd
    assert np.abs(d[:, 1]).mean() < 0.3 * np.abs(d[:, 0]).mean()


def test_full_run_cogging_is_periodic_six_per_motor_revolution(full_runs):
    t, dc, s1, _ = _dcmd(full_runs, "motor_cogging_torque", "base_ramp")
    th = s1["motor_right/position"][SETTLED]
    d = dc[SETTLED, 0] - dc[SETTLED, 0].mean()
    r6, _ = _explained(d, np.sin(6 * th), np.cos(6 * th))
    others = [_explained(d, np.sin(k * th), np.cos(k * th))[0] for k in (3, 4, 5, 7, 8, 9, 12)]
    assert r6 > 0.5 and r6 > 5 * max(others)
    assert np.abs(dc[SETTLED, 1]).mean() < 0.3 * np.abs(d).mean()


def test_full_run_gain_error_scales_the_right_command(full_runs):
    t, dc, s1, s0 = _dcmd(full_runs, "drive_gain_error")
    c1 = full_runs["drive_gain_error"][1][SETTLED, 0]
    c0 = full_runs["base"][1][SETTLED, 0]
    r2, coef = _explained(c1, c0)
    assert r2 > 0.95 and coef[0] == pytest.approx(1 / 0.85, rel=0.1)
    # the measured current still says command / K_t
    kt = load_model("full").robot.motor.torque_constant_nm_per_a
    assert s1["motor_right/current"][SETTLED] == pytest.approx(c1 / kt, rel=0.05, abs=0.05)


def test_full_run_link_damping_follows_the_pitch_rate(full_runs):
    t, dc, s1, _ = _dcmd(full_runs, "link_viscous_damping")
    pitch_cmd = NN * (dc[SETTLED, 0] + dc[SETTLED, 1])  # generalised pitch torque of the commands
    r2, coef = _explained(pitch_cmd, s1["shoulder_pitch/velocity"][SETTLED])
    assert r2 > 0.8 and coef[0] == pytest.approx(1.0, rel=0.3)


def test_full_run_motor_viscous_friction_follows_the_motor_rate(full_runs):
    t, dc, s1, _ = _dcmd(full_runs, "motor_viscous_friction")
    for j, m in enumerate(("motor_right", "motor_left")):
        r2, coef = _explained(dc[SETTLED, j], s1[f"{m}/velocity"][SETTLED])
        assert r2 > 0.8 and coef[0] == pytest.approx(2e-3, rel=0.3)


def test_full_run_backlash_shows_as_motor_to_pulley_lost_motion(full_runs):
    t, dc, s1, s0 = _dcmd(full_runs, "transmission_backlash", "base_fast")
    gap1 = (s1["motor_right/position"] - NN * s1["pulley_1/position"])[SETTLED]
    gap0 = (s0["motor_right/position"] - NN * s0["pulley_1/position"])[SETTLED]
    dg = gap1 - gap0
    half = NN * 0.005 / 2
    assert np.ptp(dg) == pytest.approx(2 * half, rel=0.3)
    assert np.ptp(gap0) < 0.3 * np.ptp(dg)
