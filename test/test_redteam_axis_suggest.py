"""Red team (single axis, round 2): ``suggest`` on a prismatic axis with a position-periodic force
of a short, non-integer period (a screw or magnet ripple of a few millimetres), data made by
realistic.py's independent Karnopp simulator (PD moves with stiction holds, quantised encoder,
current-sensor noise), magnitudes and phases off any grid.

Before: the period scan of a prismatic axis stopped at the wavenumber the band filter passes at
the 95th-percentile speed over half the cut-off (17.6 mm at the most on seed 67), so a 4.7-9.1 mm
ripple was outside it: no law (7.96x / 4.30x / 9.99x the floor left) or a wrong Stribeck law
(seed 79). The diagnosis' clue had the period (0.00727 +- 0.00015 on seed 67). After: the scan
reaches 2 pi fc / median |v| (the ripple in band on half the samples) and its acceptance share
holds the false-alarm rate of the wider scan (``scan_threshold``: with the wider scan and the
flat 2 % share, nominal seed 43 got a spurious sin(1620 q) pair; 0 of 12 other nominal seeds
propose anything either way).
"""
from __future__ import annotations

import math

import numpy as np
import pytest

import realistic as R
from shoulder_ros.analysis.diagnose import NO_MISSING, improve
from shoulder_ros.analysis.families import load_family
from shoulder_ros.analysis.single_axis import SingleAxisFamily
from shoulder_ros.analysis.suggest import suggest, write_effect

START = {"inertia": {"mass_or_inertia": 50.0}, "viscous_friction": {"Fv": 100.0},
         "coulomb_friction": {"Fc": 10.0}, "offset": {"offset": 0.0}}
OPTIONS = {"gravity_form": "prismatic"}


def _ripple_recording(seed: int, amp: float, period: float, phase: float):
    rng = np.random.default_rng(900 + seed)
    law = R.truth_law(mass=float(rng.uniform(30, 90)), viscous=float(rng.uniform(80, 250)),
                      coulomb=float(rng.uniform(6, 16)), offset=float(rng.uniform(-3, 3)),
                      cogging=(amp, period, phase))
    return R.pd_servo(law, 20.0, seed=seed)


def _ripple_terms(sug):
    t = {tt.feature.kind: tt for tt in sug.terms if tt.feature.kind in ("sin", "cos")}
    assert set(t) == {"sin", "cos"}, sug.law_text()
    return t["sin"], t["cos"]


@pytest.mark.parametrize("seed,amp,period,phase", [(67, 2.7, 7.3e-3, 0.4), (79, 1.2, 6.1e-3, 2.6)])
def test_short_period_ripple_of_a_prismatic_axis_found(seed, amp, period, phase):
    rec = _ripple_recording(seed, amp, period, phase)
    sug = suggest(SingleAxisFamily(START, options=OPTIONS), rec, fit_base=True)
    s, c = _ripple_terms(sug)
    assert 2 * math.pi / s.feature.k == pytest.approx(period, rel=0.005), sug.law_text()
    # the truth's force is amp sin(k q + phase) = amp cos(phase) sin(k q) + amp sin(phase) cos(k q)
    assert math.hypot(s.coef, c.coef) == pytest.approx(amp, rel=0.1), sug.law_text()
    assert math.atan2(c.coef, s.coef) == pytest.approx(phase, abs=0.1), sug.law_text()
    d = sug.as_dict()
    assert not d["incomplete"] and d["floor_ratio_after"][rec_axis(sug)] < 1.5, d


def rec_axis(sug) -> str:
    return next(iter(sug.as_dict()["floor_ratio_after"]))


def test_suggested_ripple_fitted_by_improve_to_the_floor(tmp_path):
    rec = _ripple_recording(67, 2.7, 7.3e-3, 0.4)
    sug = suggest(SingleAxisFamily(START, options=OPTIONS), rec, fit_base=True)
    path = write_effect(sug, str(tmp_path / "law.py"))
    fam = load_family({"model": "single_axis", "effects": START, "options": OPTIONS}, extra_effects=[path])
    res = improve(fam, rec, fit_base=True)
    assert [s["effect"] for s in res.steps[1:]] == ["suggested_law"], res.verdict
    assert res.verdict == NO_MISSING
    assert max(res.diagnoses[-1].floor_ratio.values()) < 1.5
    p = {(q["effect"], q["name"]): q for q in res.steps[-1]["params"]}
    truth = rec.meta["truth"]["law"]
    lo, hi = p[("inertia", "mass_or_inertia")]["ci95"]
    assert lo <= truth["mass_or_inertia"] <= hi
    assert p[("coulomb_friction", "Fc")]["value"] == pytest.approx(truth["coulomb"]["Fc"], rel=0.02)


@pytest.mark.parametrize("seed", [43, 31])
def test_wider_period_scan_proposes_nothing_on_a_complete_model(seed):
    # the truth's own terms (viscous, Coulomb, offset): whatever the scan finds is noise
    law = R.random_truth_law(seed, ("viscous", "coulomb", "offset"))
    rec = R.pd_servo(law, 15.0, seed=seed)
    sug = suggest(SingleAxisFamily(START, options=OPTIONS), rec, fit_base=True)
    assert not sug.terms, sug.law_text()


def test_stribeck_terms_not_refined_onto_one_speed():
    # random truth seed 137: viscous, Coulomb, a Gaussian Stribeck hump (Fs 3.52 N, v_st 5.9 mm/s),
    # a 7.41 mm ripple (1.03 N), offset. Two exponential Stribeck terms were selected and the
    # refinement moved both onto 6.38/6.40 mm/s: +579 N and -573.6 N, a difference quotient. Now
    # kept a grid step apart: coefficients of the hump's size; the ripple as before
    law = R.random_truth_law(137, ("viscous", "coulomb", "stribeck", "cogging", "offset"))
    t = law.describe()
    rec = R.pd_servo(law, 20.0, seed=137)
    sug = suggest(SingleAxisFamily(START, options=OPTIONS), rec, fit_base=True)
    s, c = _ripple_terms(sug)
    assert 2 * math.pi / s.feature.k == pytest.approx(t["cogging"]["period"], rel=0.005)
    assert math.hypot(s.coef, c.coef) == pytest.approx(t["cogging"]["amplitude"], rel=0.1)
    st = [tt for tt in sug.terms if tt.feature.kind.startswith("stribeck")]
    assert st, sug.law_text()
    assert all(abs(tt.coef) < 10 * t["stribeck"]["Fs"] for tt in st), sug.law_text()
    speeds = sorted(tt.feature.vs for tt in st)
    assert all(b / a > 1.05 for a, b in zip(speeds, speeds[1:])), speeds
    assert max(sug.as_dict()["floor_ratio_after"].values()) < 1.5
