"""A candidate that passes every test while the residual already sits within the floor factor of
the noise floor: the verdict stays "no significant missing effect" (an effect is not added below
the floor), but it is said, not hidden (diagnose's ``_passing_at_floor`` flag).

Case: a 250 Hz robot-axis log (commanded torque of a 1 kHz loop, no drive lag, gravity, viscous, Coulomb and a
Stribeck hump; test/realistic.py, seed 17). improve adds gravity, viscous and Coulomb friction and
ends at the floor while the Stribeck term passes held out; without it the viscous and Coulomb
intervals exclude the truth. Before the flag the final diagnosis said nothing of it."""
from __future__ import annotations

import realistic as R
from shoulder_ros.analysis.diagnose import NO_MISSING, diagnose, improve
from shoulder_ros.analysis.single_axis import SingleAxisFamily

OPTS = {"input_hold": "sample", "id_filter_hz": 10.0}


def test_stribeck_passing_at_the_floor_is_flagged():
    law = R.random_truth_law(17, ("viscous", "coulomb", "offset", "gravity", "stribeck"), kind="rotary")
    rec = R.robot_axis_250hz(law, 30.0, seed=17, drive_lag_s=0.0)
    res = improve(SingleAxisFamily({"inertia": {"mass_or_inertia": 1.0}, "offset": {"offset": 0.0}}, options=OPTS),
                  rec, fit_base=True)
    d = res.diagnoses[-1]
    assert res.verdict == NO_MISSING
    assert any(f.startswith("stribeck_friction passes the held-out test") for f in d.flags), d.flags


def test_complete_model_carries_no_such_flag():
    law = R.random_truth_law(201, ("viscous", "coulomb", "offset"))
    rec = R.pd_servo(law, 15.0, seed=201)
    t = law.describe()
    fam = SingleAxisFamily({"inertia": {"mass_or_inertia": t["mass_or_inertia"]}, "offset": {"offset": t["offset"]["offset"]},
                            "viscous_friction": {"Fv": t["viscous"]["Fv"]}, "coulomb_friction": {"Fc": t["coulomb"]["Fc"]}})
    d = diagnose(fam, rec, fit_base=True)
    assert d.verdict == NO_MISSING
    assert not any("passes the held-out test" in f for f in d.flags), d.flags
