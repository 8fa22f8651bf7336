"""Red team round 3 (single axis): a position-dependent load the model has no term for.

A rotary axis loaded by a linear spring k q (outside the library) with a model holding no spring:
``improve`` adds gravity mgl sin q, the nearest library term. Over narrow angles (a +-0.6 rad
stroke: -0.36..0.51 rad scored) sin q is a straight line within what the noise floor resolves, so
the verdict was "no significant missing effect" with gravity mgl 1.61 (1.30-1.92) and the inertia
0.277 kg m^2 (0.167-0.387) for a truth of 0.4 (seed 11; 1.5x the floor), and no word that a
spring would fit as well. The single-axis family now says so whenever the recording's angles
cannot tell gravity from a spring (the largest difference, |mgl| x the part of sin q no line of q
matches, under 3x the floor), a true pendulum included; over a +-1.2 rad stroke the spring shows
(3.5-10x the floor: 'unexplained residual') and the note is absent, for a true pendulum too.
"""
from __future__ import annotations

import pytest

import redteam3_cases as C
from shoulder_ros.analysis.diagnose import NO_MISSING, UNEXPLAINED, improve
from shoulder_ros.analysis.families import load_family

NOTE = "gravity and a spring (or any smooth load of the angle) cannot be separated here"


def _run(rec):
    fam = load_family({"model": "single_axis", "options": {"gravity_form": "rotary"},
                       "effects": {"inertia": {"mass_or_inertia": 0.5}, "offset": {"offset": 0.0},
                                   "viscous_friction": {"Fv": 1.0}, "coulomb_friction": {"Fc": 1.0}}})
    res = improve(fam, rec, fit_base=True)
    return res, [n for n in res.diagnoses[-1].notes if NOTE in n]


@pytest.mark.parametrize("seed", [11, 13])
def test_spring_over_narrow_angles_is_said_to_be_inseparable_from_gravity(seed):
    res, notes = _run(C.spring_axis(seed, stroke=1.2))
    assert "gravity" in res.family.effects()  # the nearest library term, added
    assert res.verdict in (NO_MISSING, UNEXPLAINED)
    if res.verdict == NO_MISSING:
        assert len(notes) == 1, res.diagnoses[-1].notes  # before: no such note
        assert "hold only if the load is gravity" in notes[0]


def test_true_pendulum_over_narrow_angles_gets_the_same_true_note():
    res, notes = _run(C.pendulum_axis(11, stroke=1.2))
    assert res.verdict == NO_MISSING and len(notes) == 1


@pytest.mark.parametrize("make", [C.spring_axis, C.pendulum_axis])
def test_wide_angles_separate_them(make):
    res, notes = _run(make(11, stroke=2.4))
    assert not notes
    assert res.verdict == (UNEXPLAINED if make is C.spring_axis else NO_MISSING)


def test_suggest_without_fit_does_not_call_an_absorbed_spring_outside_the_library(tmp_path, capsys):
    """A prismatic stage with a spring 400 N/m (outside the model, seed 31): improve ends 'unexplained'
    (69x) with the spring absorbed in part by the inertia and the offset it refits. ``suggest`` on
    that fitted model, its parameters held, proposed nothing and said the missing physics "is not in
    the feature library"; with --fit it finds k = 400.4 (+-0.59) N/m. Without --fit it now says the
    held parameters may hide it and to run with --fit."""
    import numpy as np

    import realistic as R
    from edited_inputs import AXIS_MODEL
    from shoulder_ros.analysis.cli import main
    from shoulder_ros.io.bag_io import write_csv

    law = R.truth_law(mass=45.5, viscous=160.0, coulomb=12.2, offset=0.7, extra=lambda q, v: 400.0 * q,
                      extra_name="spring")
    p = write_csv(R.pd_servo(law, 10.0, seed=31), tmp_path / "spring.csv")
    m = tmp_path / "axis.yaml"
    m.write_text(AXIS_MODEL)
    fitted = tmp_path / "fitted.yaml"
    assert main(["improve", str(p), "--model", str(m), "--fit", "--quiet", "--out-model", str(fitted)]) == 0
    assert "unexplained residual" in capsys.readouterr().out
    main(["suggest", str(p), "--model", str(fitted)])
    out = capsys.readouterr().out
    if "proposed law" not in out:
        line = next(ln for ln in out.splitlines() if "WARNING" in ln)
        assert "run again with --fit" in line, line
    main(["suggest", str(p), "--model", str(m), "--fit"])
    out = capsys.readouterr().out
    law_line = next(ln for ln in out.splitlines() if "axis: f =" in ln)
    k = float(law_line.split("f =")[1].split("N/m")[0])
    assert np.isclose(k, 400.0, rtol=0.01), law_line
