"""The shoulder's short-horizon re-set rates are re-estimated through the simulation where the
model's motion is not linear in them (``ShoulderFamily._resimulate_nonlinear_windows``).

Case (the last session's open false unknown): realistic PD moves (test/realistic.py
``shoulder_pd_moves``, 1 kHz, quantised encoders, standstills between moves) of the nominal model
plus a motor Coulomb friction of 0.0025 N m (``motor_friction``, tanh at 0.05 rad/s of motor
speed). With the friction fitted right (0.00249 N m), improve ended 'unexplained residual' at 3.2x
the pitch position floor (seed 52): each window's rate was fitted from its own positions as a
rigid shift dv t, but a re-set near standstill from a Savitzky-Golay rate whose noise is larger
than the friction's smoothing velocity makes the model's friction push the way of that noise for
the whole window, which no shift undoes. The true model itself read 2.2-5.0x its pitch floor on
seeds 50-57 at 0.001-0.01 N m (one pass); re-simulated from the fitted rates, 0.87-2.3x, and the
nominal model on nominal data is unchanged (0.79-1.5x).

The floor's threshold here is the documented band of a perfect model's state estimates (diagnose:
0.9-2.0x the sensor floor at 500 Hz-1 kHz); every value is an independent truth run, not a grid.
"""
from __future__ import annotations

import numpy as np
import pytest

import realistic as R
from shoulder_ros.analysis.diagnose import NO_MISSING, UNEXPLAINED, improve
from shoulder_ros.analysis.identify import Scorer
from shoulder_ros.analysis.shoulder_family import ShoulderFamily
from shoulder_ros.model import load_model, model_from_dict

PERFECT_BAND = 2.0  # a perfect model's residual at 1 kHz reads up to 2x its floor (diagnose's docstring)


def _truth(coulomb_nm: float) -> dict:
    t = load_model("nominal").to_dict()
    if coulomb_nm > 0:
        t["effects"] = {**t["effects"], "motor_friction": {"coulomb_friction_nm": coulomb_nm,
                                                           "viscous_friction_nm_s_per_rad": 0.0,
                                                           "friction_velocity_rad_s": 0.05}}
    return t


def _position_floor_ratios(family: ShoulderFamily, rec) -> dict[str, float]:
    """Short-horizon residual RMS / noise floor of the link and motor position channels."""
    sc = Scorer(family, rec, "short_horizon")
    out = {}
    for c, e in sc.residual_series(family).items():
        if c.endswith("/position"):
            out[c.split("/")[1]] = float(np.sqrt(np.nanmean(e ** 2))) / family.noise_floor(rec, c)
    return out


@pytest.mark.parametrize("coulomb_nm,seed", [(0.0025, 52), (0.0025, 53), (0.01, 55)])
def test_true_friction_model_reads_within_the_perfect_model_band(coulomb_nm, seed):
    # before: pitch 3.16x (seed 52), 4.34x (53), 3.48x (0.01 N m, 55); after 1.35x, 1.63x, 1.61x
    rec = R.shoulder_pd_moves(_truth(coulomb_nm), [], 10.0, 1000.0, seed=seed)
    fam = ShoulderFamily(model_from_dict(_truth(coulomb_nm), source="truth"))
    ratios = _position_floor_ratios(fam, rec)
    assert max(ratios.values()) < PERFECT_BAND, ratios


@pytest.mark.parametrize("seed", [52, 53])
def test_the_nominal_model_on_nominal_data_stays_in_the_band(seed):
    # the guard beside it: the windows a model without a velocity-dependent law re-simulates (a few,
    # in fast moves) do not move it out of the band (one pass: 1.25/1.80x and 1.51/1.32x pitch/yaw;
    # re-estimated: 1.18/1.47x and 1.50/1.16x)
    rec = R.shoulder_pd_moves(_truth(0.0), [], 10.0, 1000.0, seed=seed)
    ratios = _position_floor_ratios(ShoulderFamily(load_model("nominal")), rec)
    assert max(ratios.values()) < PERFECT_BAND, ratios


def test_friction_found_and_not_left_unexplained_seed_52():
    # the case itself: improve from the nominal model adds motor_friction (0.00249 N m) and, before,
    # ended 'unexplained residual' at 3.22x / 3.98x (pitch / yaw) of the floor
    rec = R.shoulder_pd_moves(_truth(0.0025), [], 10.0, 1000.0, seed=52)
    res = improve(ShoulderFamily(load_model("nominal")), rec, max_steps=2)
    assert [s["effect"] for s in res.steps[1:]] == ["motor_friction"], res.verdict
    est = {p["name"]: p["value"] for p in res.steps[-1]["params"]}["coulomb_friction_nm"]
    assert est == pytest.approx(0.0025, rel=0.1)
    assert res.verdict == NO_MISSING, (res.verdict, res.diagnoses[-1].floor_ratio)
    assert res.verdict != UNEXPLAINED


@pytest.mark.slow
@pytest.mark.parametrize("coulomb_nm,seed", [(0.0025, 51), (0.0025, 53), (0.005, 52), (0.005, 53)])
def test_friction_found_and_not_left_unexplained_more_seeds(coulomb_nm, seed):
    # before: 'unexplained residual' after motor_friction was added at its value (pitch 3.8x, 4.4x,
    # 3.1x, 4.3x the floor); after: "no significant missing effect" (1.5x, 1.7x, 1.8x, 2.4x)
    rec = R.shoulder_pd_moves(_truth(coulomb_nm), [], 10.0, 1000.0, seed=seed)
    res = improve(ShoulderFamily(load_model("nominal")), rec, max_steps=2)
    assert [s["effect"] for s in res.steps[1:]] == ["motor_friction"], res.verdict
    est = {p["name"]: p["value"] for p in res.steps[-1]["params"]}["coulomb_friction_nm"]
    assert est == pytest.approx(coulomb_nm, rel=0.1)
    assert res.verdict == NO_MISSING, (res.verdict, res.diagnoses[-1].floor_ratio)


@pytest.mark.parametrize("seed", [51, 56])
def test_a_friction_too_small_to_pass_is_not_called_absent(seed):
    # a motor Coulomb friction of 0.001 N m: fitted right but gaining under 5 % held out, so no
    # candidate passes. The residual is 6-9x the floor in RMS with the typical window under 1.5x;
    # the shoulder had excused that as "a few windows far off" (a perfect model's re-set rates near
    # zero speed), read "no significant missing effect". With the rates re-simulated a perfect
    # model no longer leaves such windows (local_misfit_expected False), so: 'unexplained residual'
    rec = R.shoulder_pd_moves(_truth(0.001), [], 10.0, 1000.0, seed=seed)
    fam = ShoulderFamily(load_model("nominal"))
    assert fam.local_misfit_expected is False
    res = improve(fam, rec, max_steps=2)
    assert res.verdict != NO_MISSING, (res.verdict, res.diagnoses[-1].floor_ratio)
    assert max(res.diagnoses[-1].floor_ratio.values()) >= 3.0  # the residual it must not hide
