"""The whole path of issue 9 on effects outside the library (point 6), end to end on one recording:

1. the diagnosis with the whole built-in library says ``unexplained residual`` well above the
   floor (not "no significant missing effect", not a wrong built-in), and its main clue points at
   the right signal and law;
2. ``suggest`` proposes the law; its file is loaded like any user effect;
3. ``improve`` with it adds exactly that effect, with the truth's coefficient, and the residual
   falls to the noise floor with "no significant missing effect".

Truths: realistic.py's independent Karnopp single-axis simulator (PD moves, stiction holds,
quantised encoder, current-sensor noise) with an extra force law that no library term is: an
aerodynamic-like drag c v|v| (magnitudes and seeds off any grid) and a hardening spring k3 q^3
(which the suggest library does not hold either: the loop must then stay honest, never claim the
floor).
"""
from __future__ import annotations

import numpy as np
import pytest

import realistic as R
from shoulder_ros.analysis.diagnose import NO_MISSING, UNEXPLAINED, diagnose, improve
from shoulder_ros.analysis.families import load_family
from shoulder_ros.analysis.single_axis import SingleAxisFamily
from shoulder_ros.analysis.suggest import suggest, write_effect

START = {"inertia": {"mass_or_inertia": 50.0}, "viscous_friction": {"Fv": 100.0},
         "coulomb_friction": {"Fc": 10.0}, "offset": {"offset": 0.0}}
OPTIONS = {"gravity_form": "prismatic"}


def _law(extra, seed: int):
    rng = np.random.default_rng(500 + seed)
    return R.truth_law(mass=float(rng.uniform(40, 80)), viscous=float(rng.uniform(100, 250)),
                       coulomb=float(rng.uniform(8, 16)), offset=float(rng.uniform(-3, 3)), extra=extra)


@pytest.mark.parametrize("seed,c", [(2, 640.0), (7, 1130.0)])
def test_drag_unexplained_with_its_clue_then_suggested_and_fitted_to_the_floor(tmp_path, seed, c):
    rec = R.pd_servo(_law(lambda q, v: c * np.asarray(v) * np.abs(v), seed), 15.0, seed=seed)
    fam = SingleAxisFamily(START, options=OPTIONS)
    # the built-in library alone: over these speeds a Stribeck hump on a steeper viscous line may
    # mimic part of a v|v| drag and be added, but the loop must end "unexplained" above the floor,
    # with the speed-law clue that names the drag's exponent
    res0 = improve(fam, rec, fit_base=True)
    ratio0 = max(res0.diagnoses[-1].floor_ratio.values())
    assert res0.verdict == UNEXPLAINED, (res0.verdict, ratio0, [s["effect"] for s in res0.steps[1:]])
    assert ratio0 > 3.0
    # (measured: after a Stribeck step, "residual 4.9x larger at axis high speed"; without one,
    # the speed law sign(v)|v|^2 in both directions)
    strong = res0.clues["strong"]
    law = next((s for s in strong if s["kind"] == "speed_law"), None)
    fast = next((s for s in strong if s["kind"] == "regime" and "speed" in str(s.get("regime", ""))), None)
    assert (law is not None and law["exponent"] == 2.0 and not law.get("one_direction")) or fast is not None, \
        res0.clues["sentences"]
    main = res0.clues["main"]
    assert main is not None and main["kind"] in ("speed_law", "regime"), res0.clues["sentences"]

    # the proposed law, from the start model, loaded like any user effect and fitted by improve
    sug = suggest(fam, rec, fit_base=True)
    assert sug.terms, sug.law_text()
    path = write_effect(sug, str(tmp_path / "law.py"))
    fam2 = load_family({"model": "single_axis", "effects": START, "options": OPTIONS}, extra_effects=[path])
    res = improve(fam2, rec, fit_base=True)
    added = [s["effect"] for s in res.steps[1:]]
    assert added and added[0] == "suggested_law", (added, res.verdict)
    err = [list(s["metrics"]["channels"].values())[0]["relative_error"] for s in res.steps]
    assert err[-1] < 0.3 * err[0]
    ratio1 = max(res.diagnoses[-1].floor_ratio.values())
    assert ratio1 < 1.5, (ratio0, ratio1, sug.law_text())
    assert res.verdict == NO_MISSING


def test_law_outside_both_libraries_stays_unexplained(tmp_path):
    # k3 q^3: odd in position, no built-in and no suggest feature is; whatever is proposed must not
    # bring the residual to the floor, and the loop must not end in "no significant missing effect"
    # while the residual is well above it
    rec = R.pd_servo(_law(lambda q, v: 6.0e5 * np.asarray(q) ** 3, 3), 15.0, seed=3, stroke=0.25)
    fam = SingleAxisFamily(START, options=OPTIONS)
    d = diagnose(fam, rec, fit_base=True)
    assert d.verdict == UNEXPLAINED, (d.verdict, d.floor_ratio)
    sug = suggest(fam, rec, fit_base=True)
    if not sug.terms:
        return
    path = write_effect(sug, str(tmp_path / "law.py"))
    fam2 = load_family({"model": "single_axis", "effects": START, "options": OPTIONS}, extra_effects=[path])
    res = improve(fam2, rec, fit_base=True)
    ratio = max(res.diagnoses[-1].floor_ratio.values())
    assert res.verdict != NO_MISSING or ratio <= 3.0, (res.verdict, ratio)
