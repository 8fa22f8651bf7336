"""Tests of the realistic-recording generators themselves (test/realistic.py): each physical claim is
checked against an independent computation (analytic break-away threshold, energy bookkeeping,
the gravity potential of the model, the encoder quantum)."""
from __future__ import annotations

import math

import numpy as np
import pytest

import effect_helpers as E
import realistic as R
from shoulder_ros.model import load_model
from shoulder_ros.model.potential import potential_gradient_nm

F_CH, Q_CH = R.axis_channels("axis")


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """[start, stop) index spans where ``mask`` is True."""
    d = np.diff(np.r_[0, mask.astype(int), 0])
    return list(zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1)))


# ------------------------------------------------------------------------ stick-slip ------------
@pytest.mark.parametrize("direction", [1.0, -1.0])
def test_stick_holds_then_breaks_away_at_the_analytic_threshold(direction):
    """PD servo held at q = 0, reference ramping away: while stuck the measured position is
    constant, so the PD force is kp (r - 0) exactly and ramps linearly; Karnopp stiction must hold
    the axis (v exactly 0) until F - f(0, 0) first exceeds the break-away force of that direction,
    and not a sample longer."""
    law = R.truth_law(mass=40.0, viscous=120.0, coulomb=(12.0, 7.0), stribeck=(4.0, 0.004), stiction=1.5,
                      offset=-2.3)
    fs, kp, rate, t0 = 1000.0, 2.0e5, 2.0e-4, 0.2  # reference ramp rate (m/s) from t0
    n = int(1.0 * fs)
    t = np.arange(n) / fs
    ref = direction * rate * np.maximum(t - t0, 0.0)
    rec = R.pd_servo(law, 1.0, fs, kp=kp, kv=3000.0, reference=ref, force_noise_std=0.0, counts_per_unit=1e7)
    ts = rec.meta["true_signals"]
    brk = law.static_pos if direction > 0 else law.static_neg
    assert brk == pytest.approx((12.0 if direction > 0 else 7.0) + 4.0 + 1.5)
    # first sample k with direction * (kp r_k - f(0, 0)) > brk, from the analytic ramp
    t_star = t0 + (brk + direction * law(0.0, 0.0)) / (kp * rate)
    k_star = int(np.floor(t_star * fs + 1e-9)) + 1
    moving = np.flatnonzero(ts["velocity"] != 0.0)
    assert moving[0] == k_star + 1  # stuck through sample k*, moving at the next sample instant
    assert np.all(ts["velocity"][:k_star + 1] == 0.0) and np.all(ts["position"][:k_star + 1] == 0.0)
    assert np.all(rec.channels[Q_CH][:k_star + 1] == 0.0)
    f = rec.channels[F_CH]
    assert abs(f[k_star - 1] - law(0.0, 0.0)) <= brk < abs(f[k_star] - law(0.0, 0.0))
    assert direction * ts["velocity"][k_star + 1] > 0  # breaks away in the pushed direction


def test_final_standstill_is_held_by_stiction():
    """Default servo task: the last seconds are a standstill that the axis holds stuck (v exactly 0,
    the recorded position constant to the encoder quantum) with a net force inside the break-away
    band, although the PD force there is not zero (stiction, not zero error, holds it)."""
    law = R.random_truth_law(3, ("viscous", "coulomb", "stribeck", "offset"), kind="prismatic")
    rec = R.pd_servo(law, 12.0, seed=3, final_hold_s=3.0, force_noise_std=0.0)
    ts = rec.meta["true_signals"]
    q_unit = rec.meta["truth"]["quantum"]
    tail = rec.t > rec.t[-1] - 2.0
    assert np.all(ts["stuck"][tail]) and np.all(ts["velocity"][tail] == 0.0)
    qm = rec.channels[Q_CH][tail]
    assert np.ptp(qm) <= q_unit * (1 + 1e-9)
    net = rec.channels[F_CH][tail] - law(ts["position"][tail], np.zeros(int(tail.sum())))
    assert np.all((net <= law.static_pos + 1e-9) & (net >= -law.static_neg - 1e-9))
    spans = _runs(ts["stuck"])
    assert len(spans) >= 3  # standstills between the moves too
    assert np.max(np.abs(rec.channels[F_CH][tail])) > 0.05 * law.static_pos


# ------------------------------------------------------------------------ one direction ---------
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_one_direction_runs_never_reverse(seed):
    terms = ("viscous", "coulomb", "stribeck", "offset") if seed != 1 else ("viscous", "coulomb_directional", "cogging")
    law = R.random_truth_law(seed, terms, kind="prismatic")
    direction = -1.0 if seed == 2 else 1.0
    rec = R.open_loop_steps(law, 6.0, seed=seed, direction=direction, initial_hold_s=0.5)
    v = rec.meta["true_signals"]["velocity"]
    q = rec.channels[Q_CH]
    assert np.all(direction * v >= 0.0)
    assert np.all(direction * np.diff(q) >= 0.0)
    hold = rec.t < 0.5
    assert np.all(v[hold] == 0.0) and np.ptp(q[hold]) == 0.0  # stiction at the start
    assert direction * (q[-1] - q[0]) > 1000 * rec.meta["truth"]["quantum"]  # it did move
    assert np.all(direction * rec.meta["true_signals"]["command"] > 0.0)


# ------------------------------------------------------------------------ 250 Hz robot axis ----
def test_robot_axis_samples_exactly_at_250_hz_and_records_the_command():
    rec = R.robot_axis_250hz(None, 8.0, seed=4)
    n = len(rec.t)
    assert n == 2000
    assert np.array_equal(rec.t, np.arange(n) / 250.0)
    assert np.max(np.abs(np.diff(rec.t) - 0.004)) < 1e-12
    ts = rec.meta["true_signals"]
    tr = rec.meta["truth"]
    assert "gravity" in tr["law"] and tr["record"] == "commanded"
    # the logged encoder angle is the quantised true angle at exactly the logged instant
    qu = 2 * math.pi / tr["counts_per_rev"]
    assert np.array_equal(rec.channels[Q_CH], qu * np.rint(ts["position"] / qu))
    # commanded, not applied: the drive lag makes the acting torque differ from the record
    cmd = rec.channels[F_CH]
    assert np.array_equal(cmd, ts["command"])
    assert np.max(np.abs(ts["force"] - tr["drive_gain"] * cmd)) > 0.01 * np.max(np.abs(cmd))
    # it moves and it holds gravity: a large rotary excursion tracked within a few degrees
    ref = rec.channels["reference/axis/position"]
    assert np.ptp(ref) > 0.5
    assert np.max(np.abs(ts["position"] - ref)) < math.radians(5.0)


# ------------------------------------------------------------------------ quantisation ---------
def test_rotary_encoder_quantum_is_two_pi_over_counts():
    counts = 4096
    law = R.truth_law(mass=0.02, viscous=0.05, coulomb=0.02)
    rec = R.pd_servo(law, 3.0, seed=5, rotary=True, counts_per_unit=counts, stroke=0.5, force_noise_std=0.0,
                   final_hold_s=0.5)
    q = rec.channels[Q_CH]
    step = 2 * math.pi / counts
    assert rec.meta["truth"]["quantum"] == pytest.approx(step, rel=1e-15)
    c = q / step
    assert np.max(np.abs(c - np.rint(c))) < 1e-9
    assert np.min(np.diff(np.unique(np.rint(c)))) == 1.0  # consecutive counts occur: the step is one count
    assert len(np.unique(np.rint(c))) > 50


def test_measurement_delay_and_commanded_versus_applied_force():
    """Delay 3 ms at 1 kHz: the recorded position is the quantised true position 3 samples earlier.
    ``record='commanded'``: the channel holds the controller output u while the acting force is
    g x a first-order lag of u, which the recursion F_k+1 = g u_k + (F_k - g u_k) exp(-dt/tau)
    reproduces from the record alone. ``record='applied'``: acting force / g + sensor noise."""
    law = R.truth_law(mass=20.0, viscous=60.0, coulomb=4.0)
    rec = R.pd_servo(law, 3.0, seed=9, delay_s=3e-3, record="commanded", drive_gain=0.9, drive_lag_s=2e-3,
                     final_hold_s=0.5, stroke=0.05)
    ts = rec.meta["true_signals"]
    qu = rec.meta["truth"]["quantum"]
    assert np.array_equal(rec.channels[Q_CH][3:], qu * np.rint(ts["position"][:-3] / qu))
    u = rec.channels[F_CH]
    assert np.array_equal(u, ts["command"])
    F = np.zeros(len(u))
    for k in range(len(u) - 1):
        F[k + 1] = 0.9 * u[k] + (F[k] - 0.9 * u[k]) * math.exp(-1e-3 / 2e-3)
    assert np.max(np.abs(F - ts["force"])) < 1e-9 * np.max(np.abs(F))
    app = R.pd_servo(law, 3.0, seed=9, record="applied", drive_gain=0.9, force_noise_std=0.3, final_hold_s=0.5,
                     stroke=0.05)
    noise = app.channels[F_CH] - app.meta["true_signals"]["force"] / 0.9
    assert np.std(noise) == pytest.approx(0.3, rel=0.05) and abs(np.mean(noise)) < 0.03


# ------------------------------------------------------------------------ energy ---------------
def _work_and_energy(rec, law, mass):
    ts = rec.meta["true_signals"]
    q = np.r_[ts["position"], ts["final_position"]]
    v = np.r_[ts["velocity"], ts["final_velocity"]]
    work = np.cumsum(ts["force"] * np.diff(q))  # force held over each sample (zero-order hold)
    mech = 0.5 * mass * v ** 2 + law.potential(q)
    return work, mech[1:] - mech[0], 0.5 * mass * v[1:] ** 2


def test_energy_balance_of_the_integrator_on_frictionless_runs():
    """Work of the applied force = change of kinetic (+ potential) energy: exactly for pure inertia
    (constant acceleration per sub-step), within 0.5 % of the peak kinetic energy with conservative
    cogging and gravity (the Verlet step) under a PD loop with reversals, and over open-loop steps."""
    mass = 0.05
    inert = R.truth_law(mass=mass)
    rec = R.pd_servo(inert, 4.0, seed=6, rotary=True, counts_per_unit=2 ** 16, stroke=1.0, force_noise_std=0.0)
    w, de, ke = _work_and_energy(rec, inert, mass)
    assert np.max(np.abs(w - de)) < 1e-9 * ke.max()
    assert np.sum(np.diff(np.sign(rec.meta["true_signals"]["velocity"])) != 0) >= 4  # reversals happened
    cons = R.truth_law(mass=mass, cogging=(0.05, 2 * math.pi / 12, 0.4), gravity=0.3)
    rec = R.pd_servo(cons, 4.0, seed=6, rotary=True, counts_per_unit=2 ** 16, stroke=1.0, force_noise_std=0.0)
    w, de, ke = _work_and_energy(rec, cons, mass)
    assert np.max(np.abs(w - de)) < 0.005 * ke.max()
    steps = R.open_loop_steps(R.truth_law(mass=2.0, cogging=(0.3, 0.01)), 2.0, seed=6, f_static=0.0,
                              levels=[1.0, 0.5, 2.0], force_noise_std=0.0)
    w, de, ke = _work_and_energy(steps, R.truth_law(mass=2.0, cogging=(0.3, 0.01)), 2.0)
    assert abs(w[-1] - de[-1]) < 0.005 * ke[-1]


# ------------------------------------------------------------------------ truth laws -----------
def test_truth_law_terms_and_random_draws():
    law = R.truth_law(mass=1.0, viscous=2.0, coulomb=(3.0, 1.0), stribeck=(0.5, 0.01), cogging=(0.2, 0.5),
                      offset=0.7, gravity=1.5, drive_gain=0.9)
    q = np.array([0.3, -0.2, 0.1])
    v = np.array([0.02, -0.05, 0.0])
    manual = (2.0 * v + np.where(v > 0, 3.0, 1.0) * np.sign(v) + 0.5 * np.exp(-(v / 0.01) ** 2) * np.sign(v)
              + 0.2 * np.sin(2 * np.pi * q / 0.5) + 0.7 + 1.5 * np.sin(q))
    assert np.allclose(law(q, v), manual, rtol=1e-13, atol=1e-13)
    assert [law(float(a), float(b)) for a, b in zip(q, v)] == pytest.approx(manual, rel=1e-12)
    assert (law.static_pos, law.static_neg, law.drive_gain) == (3.5, 1.5, 0.9)
    a = R.random_truth_law(11, R.ALL_TERMS, kind="rotary")
    b = R.random_truth_law(11, R.ALL_TERMS, kind="rotary")
    c = R.random_truth_law(12, R.ALL_TERMS, kind="rotary")
    assert a.describe() == b.describe() != c.describe()
    assert abs(a.drive_gain - 1.0) >= 0.05 and a.fc_pos != a.fc_neg and a.mgl > 0
    with pytest.raises(ValueError, match="gravity of a prismatic axis"):
        R.random_truth_law(0, ("gravity",), kind="prismatic")


# ------------------------------------------------------------------------ joined runs ----------
def test_joined_runs_continue_the_time_with_a_jump_at_the_seam():
    law = R.truth_law(mass=30.0, viscous=80.0, coulomb=6.0)
    a = R.pd_servo(law, 2.0, seed=7, stroke=0.1, final_hold_s=0.5)
    b = R.pd_servo(law, 1.5, seed=8, stroke=0.1, final_hold_s=0.5)
    j = R.joined_runs(a, b, position_jump=0.03)
    assert len(j) == len(a) + len(b)
    assert np.max(np.abs(np.diff(j.t) - a.dt)) < 1e-9
    seam = j.meta["truth"]["seam_index"]
    assert seam == len(a) and j.t[seam] == pytest.approx(a.t[-1] + a.dt)
    q = j.channels[Q_CH]
    assert q[seam] - q[seam - 1] == pytest.approx(b.channels[Q_CH][0] + 0.03 - a.channels[Q_CH][-1])
    assert j.meta["truth"]["position_jump"][Q_CH] == pytest.approx(q[seam] - q[seam - 1])
    assert np.array_equal(j.channels[F_CH][seam:], b.channels[F_CH])


# ------------------------------------------------------------------------ shoulder -------------
def _standstill(rec, settle_s=0.5, min_s=0.15):
    """Samples at least ``settle_s`` into a standstill of the target (both joints at rest), in
    spans of at least ``min_s`` after the settling."""
    tv = np.abs(rec.meta["target_velocity"]).sum(axis=1) == 0.0
    out = np.zeros(len(tv), dtype=bool)
    k, kmin = int(round(settle_s / rec.dt)), int(round(min_s / rec.dt))
    for s, e in _runs(tv):
        if e - (s + k) >= kmin:
            out[s + k:e] = True
    return out


def _shoulder_err_deg(rec):
    pos = np.c_[rec.channels["joint_states/shoulder_pitch/position"],
                rec.channels["joint_states/shoulder_yaw/position"]]
    return np.degrees(np.max(np.abs(pos - rec.meta["target"]), axis=0))


def test_shoulder_pd_moves_track_and_sample_exactly():
    rec = R.shoulder_pd_moves("nominal", (), 6.0, 250.0, seed=2)
    assert len(rec.t) == 1500 and np.array_equal(rec.t, np.arange(1500) / 250.0)
    for jn in ("shoulder_pitch", "shoulder_yaw", "motor_right", "motor_left"):
        assert f"joint_states/{jn}/position" in rec.channels
    for mn in ("motor_right", "motor_left"):
        assert f"motor_driver/applied/{mn}/effort" in rec.channels and f"joint_states/{mn}/effort" in rec.channels
    tgt = np.degrees(rec.meta["target"])
    assert np.ptp(tgt[:, 0]) > 10 and np.ptp(tgt[:, 1]) > 10  # both joints move
    assert np.all(_shoulder_err_deg(rec) < 3.0)
    cmd = R.shoulder_pd_moves("nominal", (), 1.0, 250.0, seed=2, record="measured")
    assert np.array_equal(cmd.channels["motor_driver/applied/motor_left/effort"],
                          cmd.channels["joint_states/motor_left/effort"])
    # the controller saw 1000 counts/rev motor encoders: recorded motor angles on that grid
    c = rec.channels["joint_states/motor_right/position"] / (2 * math.pi / 1000)
    assert np.max(np.abs(c - np.rint(c))) < 1e-9


def _load_nm(cfg, pitch, yaw):
    """Joint torques (pitch, yaw) holding the link still in the truth ``cfg``: dV/dq of the model
    potential with the truth's payload and spring initial tension (0 when the effect is off)."""
    return potential_gradient_nm(pitch, yaw, cfg.robot,
                                 payload_kg=cfg.effects.get("payload", {}).get("payload_kg", 0.0),
                                 initial_tension_n=cfg.effects.get("spring_initial_tension", {}).get(
                                     "initial_tension_n", 0.0))


def _gravity_gain(rec, cfg):
    """g in g x (recorded joint torque) = dV/dq (model potential at the measured pose) over the
    settled standstills, pitch and yaw stacked: g = (G.G)/(G.tau), unbiased by the torque dither of
    the quantised loop (about 0.3 N m at the joint) that a regression on tau would be biased by."""
    m = _standstill(rec)
    tr, tl = (rec.channels[f"motor_driver/applied/{mn}/effort"][m] for mn in ("motor_right", "motor_left"))
    tau = np.r_[9 * (tr + tl), 9 * (tr - tl)]
    gp, gy = _load_nm(cfg, rec.channels["joint_states/shoulder_pitch/position"][m],
                      rec.channels["joint_states/shoulder_yaw/position"][m])
    g = np.r_[gp, gy]
    return float(g @ g / (g @ tau)), int(m.sum()), float(np.sqrt(np.mean(g ** 2)))


def _cogging_residual(rec, cfg, per_rev=6.0, phase=0.0):
    """Per settled standstill: the mean of the right motor's recorded torque minus its share
    (G_p + G_y)/18 of the holding load, and the mean of sin(per_rev theta + phase) at the measured
    motor angle (means over the standstill: the quantised loop dithers by ~0.02 N m per sample)."""
    m = _standstill(rec)
    gp, gy = _load_nm(cfg, rec.channels["joint_states/shoulder_pitch/position"],
                      rec.channels["joint_states/shoulder_yaw/position"])
    res = rec.channels["motor_driver/applied/motor_right/effort"] - (gp + gy) / 18.0
    shape = np.sin(per_rev * rec.channels["joint_states/motor_right/position"] + phase)
    spans = _runs(m)
    return np.array([res[s:e].mean() for s, e in spans]), np.array([shape[s:e].mean() for s, e in spans])


def test_shoulder_truth_user_effects_change_the_recorded_torque(tmp_path):
    """Truth: nominal + a 0.6 kg payload the controller does not compensate. Drive gain 0.92 in the
    truth: at standstill the drives deliver 0.92 of the recorded torque, which then equals the
    holding load of the model potential (computed independently of the simulation), so the
    recorded torque is 1/0.92 of the load. Motor cogging 0.01 N m, 6/rev: at standstill each
    motor's recorded torque minus its share of the load is the cogging torque A sin(6 theta + phi)
    at the measured motor angle. Directional Coulomb friction: extra torque by direction."""
    truth = load_model("nominal").added("payload", {"payload_kg": 0.6})
    nominal = R.shoulder_pd_moves(truth, (), 8.0, 1000.0, seed=3)
    g_nom, n_nom, load = _gravity_gain(nominal, truth)
    assert n_nom > 1500 and load > 0.5 and g_nom == pytest.approx(1.0, abs=0.005)
    gained = R.shoulder_pd_moves(truth, [E.write_drive_gain(tmp_path / "gain.py", 0.92)], 8.0, 1000.0, seed=3)
    assert gained.meta["truth"]["user_effects"] == {"drive_gain": {"gain": 0.92}}
    g_hat, _, _ = _gravity_gain(gained, truth)
    assert g_hat == pytest.approx(0.92, abs=0.005)
    cog = R.shoulder_pd_moves(truth, [E.write_motor_cogging(tmp_path / "cog.py", 0.01, 6.0, 0.7)], 10.0,
                              1000.0, seed=5, hold_s=(0.9, 1.4), move_hz=(0.5, 1.0))
    res, shape = _cogging_residual(cog, truth, 6.0, 0.7)
    assert len(res) >= 4 and np.ptp(shape) > 1.0  # the standstills sample several cogging phases
    assert np.max(np.abs(res - 0.01 * shape)) < 0.15 * 0.01
    res_n, _ = _cogging_residual(nominal, truth)  # and the run without it has no such component
    assert np.max(np.abs(res_n)) < 0.15 * 0.01
    # direction-dependent Coulomb friction on the right motor (0.02 N m forward, 0.006 N m back):
    # the same moves need that much more right-motor torque in motion, by direction (the loop
    # re-distributes a few mN m to the other motor through the joint-space PD)
    dc = R.shoulder_pd_moves(truth, [E.write_directional_coulomb(tmp_path / "dc.py", "motor_right", 0.02, 0.006)],
                             8.0, 1000.0, seed=3)
    w = nominal.meta["true_signals"]["motor_right/velocity"]
    extra = (dc.channels["motor_driver/applied/motor_right/effort"]
             - nominal.channels["motor_driver/applied/motor_right/effort"])
    fwd, back = w > 3.0, w < -3.0
    assert fwd.sum() > 200 and back.sum() > 200
    assert np.median(extra[fwd]) == pytest.approx(0.02, abs=0.004)
    assert np.median(extra[back]) == pytest.approx(-0.006, abs=0.004)


def test_shoulder_backlash_output_transform_shows_in_the_motor_angles(tmp_path):
    """A 0.25 deg backlash (output transform): the recorded motor angle leads 9 (pitch + yaw) by up
    to +-h = 9 x 0.25 deg / 2, flipping with the direction of motion; without it only the encoder
    quanta separate them."""
    f = E.write_backlash(tmp_path / "bl.py", 0.25)
    rec = R.shoulder_pd_moves("nominal", [f], 4.0, 1000.0, seed=4)
    nom = R.shoulder_pd_moves("nominal", (), 4.0, 1000.0, seed=4)
    assert rec.meta["truth"]["output_transforms"] == ["backlash"]
    h = math.radians(9 * 0.25 / 2)

    def gap(r):
        link = 9 * (r.channels["joint_states/shoulder_pitch/position"]
                    + r.channels["joint_states/shoulder_yaw/position"])
        return r.channels["joint_states/motor_right/position"] - link

    q = 2 * math.pi / 1000
    g_bl, g_nom = gap(rec), gap(nom)
    assert np.max(np.abs(g_nom)) < q
    assert np.max(g_bl) == pytest.approx(h, abs=q) and np.min(g_bl) == pytest.approx(-h, abs=q)
    # once the motor has moved more than the play 2h since its last reversal, the gap is +-h
    w = rec.meta["true_signals"]["motor_right/velocity"]
    th = rec.meta["true_signals"]["motor_right/position"]
    sgn = np.sign(w)
    travel = np.zeros(len(w))
    start = 0
    for k in range(1, len(w)):
        if sgn[k] != 0 and sgn[k] != sgn[start]:
            start = k
        travel[k] = abs(th[k] - th[start])
    engaged = (travel > 2 * h + 2 * q) & (sgn != 0)
    assert engaged.sum() > 300
    assert np.max(np.abs(g_bl[engaged] - sgn[engaged] * h)) < 1.5 * q
