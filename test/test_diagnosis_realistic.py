"""The diagnosis on realistic single-axis recordings made by an independent simulator
(test/realistic.py: exact Karnopp stick-slip, quantised encoders, sensor noise, standstills, 250 Hz
logging of the commanded torque, one-direction runs), truth magnitudes drawn off every grid.

Claims checked against the truth the generator used: the improve loop from inertia + offset finds
the friction terms with values within 10 % and the error falls; clean data and a model already
complete give "no significant missing effect"; a force law outside the library gives
"unexplained residual" well above the floor; a one-direction run does not claim to separate
Coulomb friction from an offset.
"""
from __future__ import annotations

import numpy as np
import pytest

import realistic as R
from shoulder_ros.analysis.diagnose import NO_MISSING, UNEXPLAINED, diagnose, improve
from shoulder_ros.analysis.single_axis import SingleAxisFamily

START = {"inertia": {"mass_or_inertia": 1.0}, "offset": {"offset": 0.0}}


def _final(res, effect, name):
    return {(p["effect"], p["name"]): p["value"] for p in res.steps[-1]["params"]}[(effect, name)]


@pytest.mark.parametrize("seed", [2, 5])
def test_pd_servo_with_standstill_finds_viscous_and_coulomb(seed):
    law = R.random_truth_law(seed, ("viscous", "coulomb", "offset"))
    rec = R.pd_servo(law, 20.0, seed=seed)
    res = improve(SingleAxisFamily(START), rec, fit_base=True)
    added = [s["effect"] for s in res.steps[1:]]
    assert set(added) == {"viscous_friction", "coulomb_friction"}, (added, res.verdict)
    truth = rec.meta["truth"]["law"]
    assert _final(res, "coulomb_friction", "Fc") == pytest.approx(truth["coulomb"]["Fc"], rel=0.1)
    assert _final(res, "viscous_friction", "Fv") == pytest.approx(truth["viscous"]["Fv"], rel=0.1)
    assert _final(res, "inertia", "mass_or_inertia") == pytest.approx(truth["mass_or_inertia"], rel=0.1)
    err = [list(s["metrics"]["channels"].values())[0]["relative_error"] for s in res.steps]
    assert err[-1] < 0.1 * err[0]
    assert res.verdict != UNEXPLAINED or max(res.diagnoses[-1].floor_ratio.values()) >= 3.0


def _true_model(law) -> dict:
    """The single-axis model of a friction law's own terms and values."""
    t = law.describe()
    return {"inertia": {"mass_or_inertia": t["mass_or_inertia"]}, "offset": {"offset": t["offset"]["offset"]},
            "viscous_friction": {"Fv": t["viscous"]["Fv"]}, "coulomb_friction": {"Fc": t["coulomb"]["Fc"]}}


def test_clean_single_axis_data_no_false_positive():
    for seed in (3, 4, 6):
        law = R.random_truth_law(seed, ("viscous", "coulomb", "offset"))
        rec = R.pd_servo(law, 15.0, seed=seed)
        d = diagnose(SingleAxisFamily(_true_model(law)), rec, fit_base=True)
        assert d.verdict == NO_MISSING, (seed, d.verdict, d.floor_ratio, [(c.effect, c.heldout_gain) for c in d.candidates[:3]])
        assert not any(c.found for c in d.candidates)


@pytest.mark.parametrize("seed", [1, 8, 12])
def test_true_model_is_at_the_noise_floor_next_to_standstills(seed):
    # the truth's own law and values: what is left must be noise. The holds between moves stick
    # (exact Karnopp friction), and the band-filtered force within the filter kernel of a hold is
    # made of the held force; scored, it read 5-6x the floor on seeds 1 and 8 and made a zero
    # sensor delay and a Stribeck term look significant
    law = R.random_truth_law(seed, ("viscous", "coulomb", "offset"))
    rec = R.pd_servo(law, 15.0, seed=seed)
    d = diagnose(SingleAxisFamily(_true_model(law)), rec, fit_base=True)
    assert d.verdict == NO_MISSING
    assert max(d.floor_ratio.values()) < 1.5, d.floor_ratio


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_robot_axis_250hz_commanded_torque(seed):
    # seeds 1 and 3 drove the inertia to its lower bound while gravity was missing, where a
    # log-scaled parameter's gradient vanishes: 'unexplained residual' at 20x with the inertia at 0
    law = R.random_truth_law(seed, ("viscous", "coulomb", "offset", "gravity"), kind="rotary")
    rec = R.robot_axis_250hz(law, 30.0, seed=seed)
    res = improve(SingleAxisFamily(START, options={"input_hold": "sample", "id_filter_hz": 10.0}), rec, fit_base=True)
    truth = rec.meta["truth"]["law"]
    assert {s["effect"] for s in res.steps[1:]} >= {"gravity", "viscous_friction", "coulomb_friction"}, res.verdict
    assert _final(res, "gravity", "mgl") == pytest.approx(truth["gravity"]["mgl"], rel=0.05)
    assert _final(res, "coulomb_friction", "Fc") == pytest.approx(truth["coulomb"]["Fc"], rel=0.1)
    assert _final(res, "inertia", "mass_or_inertia") == pytest.approx(truth["mass_or_inertia"], rel=0.15)
    # viscous friction is small next to Coulomb on some seeds (0.3 N m s/rad at 1.5 rad/s against
    # 12.7 N m): its interval is what the data allow
    assert _final(res, "viscous_friction", "Fv") == pytest.approx(truth["viscous"]["Fv"], rel=0.5)
    assert res.verdict == NO_MISSING or res.verdict.startswith("missing: sensor_delay"), res.verdict


def test_force_law_outside_the_library_is_unexplained():
    # a hardening spring k3 q^3 (no library term is odd-polynomial in position) on top of viscous
    # and Coulomb friction, the analyst already has the friction
    law = R.truth_law(mass=40.0, viscous=120.0, coulomb=15.0, extra=lambda q, v: 4.0e5 * np.asarray(q) ** 3)
    rec = R.pd_servo(law, 20.0, seed=7, stroke=0.25)
    model = {"inertia": {"mass_or_inertia": 40.0}, "viscous_friction": {"Fv": 120.0},
             "coulomb_friction": {"Fc": 15.0}, "offset": {"offset": 0.0}}
    d = diagnose(SingleAxisFamily(model), rec, fit_base=True)
    ratio = max(d.floor_ratio.values())
    assert ratio > 3.0
    assert d.verdict == UNEXPLAINED or d.verdict.startswith("missing:"), d.verdict
    assert d.verdict != NO_MISSING


def test_one_direction_run_offset_and_coulomb_not_separated():
    law = R.random_truth_law(1, ("viscous", "coulomb"))
    rec = R.open_loop_steps(law, 10.0, seed=1)
    res = improve(SingleAxisFamily(START), rec, fit_base=True)
    truth = rec.meta["truth"]["law"]
    names = [s["effect"] for s in res.steps[1:]]
    assert "coulomb_friction" not in names  # the same regressor as the offset in one direction
    assert _final(res, "offset", "offset") == pytest.approx(truth["coulomb"]["Fc"], rel=0.05)
    assert res.verdict == NO_MISSING


# -- shoulder: the joint PD loop through quantised encoders (test/realistic.py), the real-drive
# effect written as a user effect in the truth only; the analyst has the built-in effect library
@pytest.fixture(scope="module")
def shoulder_tmp(tmp_path_factory):
    return tmp_path_factory.mktemp("shoulder_truth")


def _shoulder_improve(files):
    from shoulder_ros.analysis.shoulder_family import ShoulderFamily
    from shoulder_ros.model import load_model

    rec = R.shoulder_pd_moves("nominal", files, 12.0, 1000.0, seed=2)
    return improve(ShoulderFamily(load_model("nominal")), rec, max_steps=2)


def test_shoulder_drive_gain_in_truth_found_as_builtin(shoulder_tmp):
    import effect_helpers as E

    res = _shoulder_improve([E.write_drive_gain(shoulder_tmp / "gain.py", 0.92)])
    assert [s["effect"] for s in res.steps[1:]] == ["drive_gain_error"], res.verdict
    gains = {p["name"]: p["value"] for p in res.steps[1]["params"]}
    assert gains["gain_right"] == pytest.approx(0.92, abs=0.01) and gains["gain_left"] == pytest.approx(0.92, abs=0.01)
    assert res.verdict == NO_MISSING


def test_shoulder_cogging_in_truth_found_with_its_amplitude(shoulder_tmp):
    import effect_helpers as E

    res = _shoulder_improve([E.write_motor_cogging(shoulder_tmp / "cog.py", 0.01, 6, 0.7)])
    assert [s["effect"] for s in res.steps[1:]] == ["motor_cogging_torque"], res.verdict
    p = {q["name"]: q["value"] for q in res.steps[1]["params"]}
    for side in ("right", "left"):
        assert np.hypot(p[f"{side}_sin_nm"], p[f"{side}_cos_nm"]) == pytest.approx(0.01, rel=0.1)
    assert res.verdict == NO_MISSING


def test_shoulder_nominal_truth_no_false_positive():
    res = _shoulder_improve([])
    assert res.steps[1:] == [] and res.verdict == NO_MISSING
    assert max(res.diagnoses[0].floor_ratio.values()) < 3.0
