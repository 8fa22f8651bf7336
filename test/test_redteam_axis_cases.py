"""Red team (single axis, round 2): single-axis truths the library was not built from, made by
realistic.py's independent Karnopp simulator (or its core, ``_run_axis``, for a drive dead time
and a time-varying law), seeds and magnitudes off the other tests' and off any grid. Each case
checks the verdict class the analysis must give (the right effect with the truth in its
interval, or an honest "unexplained residual" / "cannot be separated"), never a confident wrong.

Fix guarded here: a one-direction run (open-loop steps, the velocity never reverses) fitted the
offset as 9.59 N (95 % CI 9.56 .. 9.62) for a truth offset 1.9 N + Coulomb 7.7 N with "no
significant missing effect" and no word that the two are one regressor there; the single-axis
family now notes it (scoring_notes -> every diagnosis' notes, printed by ``improve``/``diagnose``).

Fix guarded here: the effort's noise floor counted the position loop's own force content above
the band (its reaction at every encoder count, real force that M q'' matches) as sensor noise. A
40 Hz servo's floor read 1.9x the true model's residual, so a v|v| drag left at 5x the real noise
was "no significant missing effect"; a 50 um encoder's floor read 12 N for a true-model residual of
0.99 N, so a missing viscous friction (99.7 % held-out gain) was "at the floor" and Coulomb friction
came out 35.1 N (CI 23.9-46.3) for 22.16. The floor is now the force sensor's robust white noise in
band plus the encoder's noise through M q'' and Fv q' (independent check: the truth's own model).
"""
from __future__ import annotations

import math

import numpy as np
import pytest

import realistic as R
from shoulder_ros.analysis.cli import main
from shoulder_ros.analysis.diagnose import NO_MISSING, UNEXPLAINED, improve
from shoulder_ros.analysis.single_axis import SingleAxisFamily
from shoulder_ros.io.bag_io import write_csv
from shoulder_ros.io.recording import Recording

START = {"inertia": {"mass_or_inertia": 50.0}, "offset": {"offset": 0.0}}
PRIS = {"gravity_form": "prismatic"}
SEPARATE = "cannot be separated"


def _params(res) -> dict:
    return {(p["effect"], p["name"]): p for p in res.steps[-1]["params"]}


def _inside(p: dict, truth: float) -> bool:
    lo, hi = p["ci95"]
    return lo <= truth <= hi


# -- one direction: offset and Coulomb friction are one regressor ------------------------------
@pytest.mark.parametrize("direction", [1.0, -1.0])
def test_one_direction_run_says_offset_and_coulomb_cannot_be_separated(direction):
    law = R.truth_law(mass=33.0, viscous=97.0, coulomb=7.7, offset=1.9 * direction)
    rec = R.open_loop_steps(law, 10.0, seed=79, direction=direction)
    res = improve(SingleAxisFamily(START, options=PRIS), rec, fit_base=True)
    p = _params(res)
    # the fitted offset is the sum (what the data hold), and the analysis says so
    assert p[("offset", "offset")]["value"] == pytest.approx(direction * (7.7 + 1.9), rel=0.03)
    notes = [n for n in res.diagnoses[-1].notes if SEPARATE in n]
    assert len(notes) == 1, res.diagnoses[-1].notes
    assert ("positive" if direction > 0 else "negative") in notes[0]


def test_both_directions_carry_no_such_note():
    law = R.truth_law(mass=33.0, viscous=97.0, coulomb=7.7, offset=1.9)
    rec = R.pd_servo(law, 10.0, seed=79)
    fam = SingleAxisFamily(START, options=PRIS)
    notes = fam.scoring_notes(rec, "inverse_dynamics")
    assert not [n for n in notes if "direction only" in n]
    assert [n for n in notes if "(Fc+ - Fc-)/2" in n]  # what no recording separates (below)


def test_direction_dependent_coulomb_beside_an_offset_said_inseparable():
    # truth Fc+ 14.24, Fc- 8.18, offset 5.94 (seed 131): on moving samples that is exactly
    # Fc = 11.21 sign(v) + offset 8.97. Before: offset 8.95 (CI 8.91 .. 9.00) with no word; the
    # force per direction is right, the split is not in the data, and now the notes say so
    law = R.random_truth_law(131, ("viscous", "coulomb_directional", "offset"))
    t = law.describe()
    rec = R.pd_servo(law, 20.0, seed=131)
    res = improve(SingleAxisFamily(START, options=PRIS), rec, fit_base=True)
    p = _params(res)
    off, fc = p[("offset", "offset")]["value"], p[("coulomb_friction", "Fc")]["value"]
    cd = t["coulomb_directional"]
    assert off + fc == pytest.approx(t["offset"]["offset"] + cd["Fc_pos"], rel=0.02)
    assert off - fc == pytest.approx(t["offset"]["offset"] - cd["Fc_neg"], rel=0.05)
    assert [n for n in res.diagnoses[-1].notes if SEPARATE in n and "(Fc+ - Fc-)/2" in n]


def test_one_direction_note_printed_by_improve(tmp_path, capsys):
    law = R.truth_law(mass=33.0, viscous=97.0, coulomb=7.7, offset=1.9)
    p = write_csv(R.open_loop_steps(law, 6.0, seed=97), tmp_path / "oneway.csv")
    m = tmp_path / "m.yaml"
    m.write_text("model: single_axis\noptions: {gravity_form: prismatic}\neffects:\n"
                 "  inertia: {mass_or_inertia: 50.0}\n  offset: {offset: 0.0}\n")
    assert main(["improve", str(p), "--model", str(m), "--fit", "--quiet"]) == 0
    out = capsys.readouterr().out
    assert "note: the axis moves in the positive direction only" in out and SEPARATE in out


# -- the effort's noise floor on a stiff servo --------------------------------------------------
def _stiff_servo(seed: int, drag: float):
    base = R.random_truth_law(seed, ("viscous", "coulomb", "offset")).describe()
    law = R.truth_law(mass=base["mass_or_inertia"], viscous=base["viscous"]["Fv"], coulomb=base["coulomb"]["Fc"],
                      offset=base["offset"]["offset"], extra=(lambda q, v: drag * v * abs(v)) if drag else None)
    # a 40 Hz position loop (EMPS-like gains at 15 Hz elsewhere): its reaction to the encoder's
    # quantisation puts real force content at 40-100 Hz, just above the 20 Hz band
    return base, R.pd_servo(law, 15.0, seed=seed, bandwidth_hz=40.0, move_hz=(0.5, 2.0))


def _true_family(base: dict) -> SingleAxisFamily:
    return SingleAxisFamily({"inertia": {"mass_or_inertia": base["mass_or_inertia"]},
                             "offset": {"offset": base["offset"]["offset"]},
                             "viscous_friction": {"Fv": base["viscous"]["Fv"]},
                             "coulomb_friction": {"Fc": base["coulomb"]["Fc"]}}, options=PRIS)


@pytest.mark.parametrize("seed", [113, 114])
def test_true_model_residual_is_the_noise_floor_on_a_stiff_servo(seed):
    # independent check: the residual the truth's own model leaves is what a perfect model leaves;
    # the floor measured from the force's content above the band read 1.9x it (0.32 vs 0.17 N)
    base, rec = _stiff_servo(seed, 0.0)
    fam = _true_family(base)
    ch = R.axis_channels()[0]
    pred = fam.predict(rec, "inverse_dynamics")[ch]
    r = fam.targets(rec, "inverse_dynamics")[ch] - pred
    rms = float(np.sqrt(np.nanmean(r ** 2)))
    assert 0.7 <= rms / fam.noise_floor(rec, ch) <= 1.3, (rms, fam.noise_floor(rec, ch))


def test_drag_left_well_above_the_real_noise_is_not_called_explained():
    # v|v| drag (outside the built-in library): at 20 N s^2/m^2 the fitted library model had left
    # 0.89 N RMS where the truth's own model leaves 0.17 N (before the sensor floor: floor 0.32 N,
    # 2.8x, "no significant missing effect"). Since the held force no longer leaks out of the
    # standstills (single_axis.predict) a Stribeck term passes there and absorbs it to 2.0x the
    # floor, below the unexplained line; at 40 N s^2/m^2 the library (Stribeck added) leaves
    # 6.7x, concentrated in the fast moves (typical window below 1.5x), which had read "no
    # significant missing effect"; the single axis has no excuse for a local misfit
    base, rec = _stiff_servo(113, 40.0)
    start = {**START, "viscous_friction": {"Fv": 100.0}, "coulomb_friction": {"Fc": 10.0}}
    res = improve(SingleAxisFamily(start, options=PRIS), rec, fit_base=True)
    ratio = max(res.diagnoses[-1].floor_ratio.values())
    assert res.verdict == UNEXPLAINED, (res.verdict, ratio)
    assert ratio > 3.0


# -- a coarse encoder: the servo's force steps at every count are force, not noise --------------
def _coarse(counts_per_m: float):
    law = R.random_truth_law(61, ("viscous", "coulomb", "offset"))
    return law.describe(), R.pd_servo(law, 20.0, seed=61, counts_per_unit=counts_per_m)


@pytest.mark.parametrize("counts_per_m", [2.0e4, 1.0e5])
def test_coarse_encoder_floor_is_what_the_true_model_leaves(counts_per_m):
    # 50 um and 10 um counts: the floor read 12 N and 2.44 N for true-model residuals of 0.99 N
    # and 0.275 N (the PD loop's force jumps kp x quantum at each count were counted as noise)
    base, rec = _coarse(counts_per_m)
    fam = _true_family(base)
    ch = R.axis_channels()[0]
    r = fam.targets(rec, "inverse_dynamics")[ch] - fam.predict(rec, "inverse_dynamics")[ch]
    rms = float(np.sqrt(np.nanmean(r ** 2)))
    assert 0.5 <= rms / fam.noise_floor(rec, ch) <= 1.5, (rms, fam.noise_floor(rec, ch))


def test_coarse_encoder_viscous_friction_not_hidden_under_the_floor():
    # before: 'no significant missing effect' after Coulomb alone (residual 15 N, 'at 1.26x' a
    # 12 N floor) though viscous friction gained 99.7 % held out; Fc 35.1 (CI 23.9-46.3, truth 22.16)
    base, rec = _coarse(2.0e4)
    res = improve(SingleAxisFamily(START, options=PRIS), rec, fit_base=True)
    assert {s["effect"] for s in res.steps[1:]} == {"viscous_friction", "coulomb_friction"}, res.verdict
    assert res.verdict == NO_MISSING
    p = _params(res)
    assert _inside(p[("viscous_friction", "Fv")], base["viscous"]["Fv"])
    assert _inside(p[("coulomb_friction", "Fc")], base["coulomb"]["Fc"])
    assert _inside(p[("inertia", "mass_or_inertia")], base["mass_or_inertia"])
