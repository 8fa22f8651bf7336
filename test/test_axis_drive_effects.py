"""Single-axis real-drive effects (analysis/axis_drive_effects.py): the laws against independent
expressions, registration in the family's library, and closed-loop recordings whose inverse
dynamics the effect explains."""
from __future__ import annotations

import subprocess
import sys

import numpy as np

from shoulder_ros.analysis import axis_drive_effects as ade
from shoulder_ros.analysis.single_axis import (SingleAxisFamily, input_channel, simulate_closed_loop)

AXIS = "axis"
M, FV = 2.0, 3.0


def _family(**extra):
    return SingleAxisFamily({"inertia": {"mass_or_inertia": M}, "viscous_friction": {"Fv": FV}, **extra})


def _recording(truth: SingleAxisFamily, reference: np.ndarray, t: np.ndarray, seed: int = 0):
    return simulate_closed_loop(truth, t, reference, kp=400.0, kv=40.0, force_noise_std=0.05, seed=seed)


def _rms_id_residual(model: SingleAxisFamily, rec) -> float:
    ch = input_channel(AXIS)
    pred = model.predict(rec, "inverse_dynamics")[ch]
    tgt = model.targets(rec, "inverse_dynamics")[ch]
    ok = np.isfinite(pred)
    return float(np.sqrt(np.mean((pred[ok] - tgt[ok]) ** 2)))


def test_registered_with_neutral_values_inside_the_bounds():
    lib = SingleAxisFamily().library()
    for name, cls in ade.AXIS_DRIVE_EFFECTS.items():
        assert name in lib and lib[name].signature and lib[name].reveal
        params = cls.info.params
        assert any(p.neutral is not None and p.fit for p in params)
        for p in params:
            assert p.lower <= p.default <= p.upper
            if p.neutral is not None:
                assert p.lower <= p.neutral <= p.upper


def test_importing_the_family_alone_registers_them():
    code = ("from shoulder_ros.analysis.single_axis import SingleAxisFamily as F; "
            "import sys; lib = F().library(); sys.exit(0 if {'axis_cogging', 'directional_coulomb_friction', "
            "'drive_gain_error'} <= set(lib) else 1)")
    assert subprocess.run([sys.executable, "-c", code]).returncode == 0


def test_directional_coulomb_law():
    eff = ade.DirectionalCoulombFriction()
    v = np.array([-2.0, -1e-3, 0.0, 1e-3, 0.5])
    f = eff.force(np.zeros(5), v, {"Fc_pos": 3.0, "Fc_neg": 1.2, "v_s": 0.0})
    np.testing.assert_array_equal(f, [-1.2, -1.2, 0.0, 3.0, 3.0])
    f = eff.force(np.zeros(5), v, {"Fc_pos": 3.0, "Fc_neg": 1.2, "v_s": 0.01})
    np.testing.assert_allclose(f, np.where(v > 0, 3.0, 1.2) * np.tanh(v / 0.01), rtol=1e-12)


def test_cogging_law():
    eff = ade.Cogging()
    q = np.linspace(-1.0, 1.0, 11)
    f = eff.force(q, np.zeros_like(q), {"a_sin": 0.7, "a_cos": -0.2, "period": 0.25})
    np.testing.assert_allclose(f, 0.7 * np.sin(8 * np.pi * q) - 0.2 * np.cos(8 * np.pi * q), rtol=1e-12, atol=1e-14)


def test_directional_friction_explains_a_one_direction_recording():
    """Truth: Fc 6 N forward, 1 N backward. The truth model's inverse-dynamics residual is at the
    noise level; the best symmetric Coulomb level (least squares on sign(q')) leaves far more."""
    t = np.arange(0.0, 8.0, 1e-3)
    ref = 0.05 * np.sin(2 * np.pi * 0.5 * t) + 0.02 * np.sin(2 * np.pi * 1.7 * t)
    # a smoothed law (v_s 0.02 m/s): the recorded force is then smooth enough for the filtered
    # inverse dynamics to resolve the reversals
    truth = _family(directional_coulomb_friction={"Fc_pos": 6.0, "Fc_neg": 1.0, "v_s": 0.02})
    rec = _recording(truth, ref, t)
    r_truth = _rms_id_residual(truth, rec)
    base = _family()
    ch = input_channel(AXIS)
    resid = base.targets(rec, "inverse_dynamics")[ch] - base.predict(rec, "inverse_dynamics")[ch]
    s = np.tanh(base.kinematics(rec)["v"] / 0.02)
    ok = np.isfinite(resid)
    fc = float(resid[ok] @ s[ok] / (s[ok] @ s[ok]))
    r_sym = _rms_id_residual(_family(coulomb_friction={"Fc": fc, "v_s": 0.02}), rec)
    assert 2.5 < fc < 4.5
    assert r_truth < 0.35 * r_sym


def test_cogging_explains_a_constant_speed_recording():
    t = np.arange(0.0, 6.0, 1e-3)
    ref = 0.4 * t  # 0.4 rad/s: 2.3 periods of 1.047 rad
    truth = _family(axis_cogging={"a_sin": 1.5, "a_cos": 0.5})
    rec = _recording(truth, ref, t)
    r_truth = _rms_id_residual(truth, rec)
    r_base = _rms_id_residual(_family(), rec)
    assert r_truth < 0.2 * r_base
    wrong_period = _family(axis_cogging={"a_sin": 1.5, "a_cos": 0.5, "period": 2 * np.pi / 7})
    assert _rms_id_residual(wrong_period, rec) > 0.8 * r_base


def test_gain_input_factor():
    assert ade.DriveGainError().input_gain({"gain": 0.92}) == 0.92


def test_gain_error_scales_the_predicted_force_exactly():
    """Inverse dynamics with a gain g predicts (M q'' + sum f) / g: the same recording's prediction
    with and without the gain differ by exactly that factor."""
    t = np.arange(0.0, 3.0, 1e-3)
    rec = _recording(_family(), 0.05 * np.sin(2 * np.pi * 1.0 * t), t)
    ch = input_channel(AXIS)
    p1 = _family().predict(rec, "inverse_dynamics")[ch]
    pg = _family(drive_gain_error={"gain": 0.8}).predict(rec, "inverse_dynamics")[ch]
    ok = np.isfinite(p1)
    np.testing.assert_allclose(pg[ok], p1[ok] / 0.8, rtol=1e-12)


def test_gain_error_explains_a_drive_that_delivers_less():
    """A drive delivering 0.9 of its command: the recorded (commanded) force is the force the axis
    needed divided by 0.9. The gain model's inverse-dynamics residual is at the noise level, the
    nominal model's about 10 % of the force."""
    t = np.arange(0.0, 4.0, 1e-3)
    rec = _recording(_family(), 0.05 * np.sin(2 * np.pi * 1.0 * t) + 0.02 * np.sin(2 * np.pi * 3.1 * t), t)
    ch = input_channel(AXIS)
    rec.channels[ch] = rec.channels[ch] / 0.9
    r_gain = _rms_id_residual(_family(drive_gain_error={"gain": 0.9}), rec)
    r_base = _rms_id_residual(_family(), rec)
    f_rms = float(np.sqrt(np.mean(rec.channels[ch] ** 2)))
    assert r_base > 0.05 * f_rms and r_gain < 0.1 * r_base
