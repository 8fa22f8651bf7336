"""EMPS real data (Janot, Gautier, Brunot 2019): the engine reproduces the published identification.

Published: inertia + viscous about 18 % relative force error, + Coulomb 4.08 % (estimation set),
about 6 % on the validation set (PULSES); M 95.1 kg, Fv 203 N s/m, Fc 20.4 N, offset -3.2 N.
Skipped when the shared data folder is absent.
"""
from __future__ import annotations

import json
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SHARED = ROOT.parent / "shared"
EMPS = SHARED / "data" / "emps"
MODEL = ROOT / "msg_config" / "models" / "emps_initial.yaml"
CH = "motor_driver/applied/axis/effort"

pytestmark = pytest.mark.skipif(not (EMPS / "DATA_EMPS.mat").is_file(), reason="EMPS data absent")


@pytest.fixture(scope="module")
def run():
    from shoulder_ros.analysis.diagnose import improve
    from shoulder_ros.analysis.emps import load_emps
    from shoulder_ros.analysis.families import load_family

    rec = load_emps(EMPS / "DATA_EMPS.mat")
    return rec, improve(load_family(MODEL), rec, fit_base=True)


def test_initial_error_verdict_and_final_error(run):
    _rec, res = run
    first = res.diagnoses[0]
    assert first.verdict == "missing: coulomb_friction"
    e0 = res.steps[0]["metrics"]["channels"][CH]["relative_error"]
    e1 = res.steps[-1]["metrics"]["channels"][CH]["relative_error"]
    assert 0.15 <= e0 <= 0.21
    assert 0.035 <= e1 <= 0.065
    assert [s["effect"] for s in res.steps] == [None, "coulomb_friction"]
    # what the published model leaves (1.9 N RMS) is 40x the current-sensor floor (0.047 N, the
    # effort's content above 4x the band); measured from the band's edge the floor read 1.1 N (the
    # PD loop's own force content just above the band) and this said "no significant missing
    # effect" at 1.7x. A smooth position dependence is left: the library's only position law
    # (axis_cogging at its default period, more than the stroke) gains 29 % held out but cannot be
    # called found. Honest answer: unexplained
    final = res.diagnoses[-1]
    assert final.verdict == "unexplained residual"
    assert final.floor_ratio[CH] > 10.0
    cog = next(c for c in final.candidates if c.effect == "axis_cogging")
    assert cog.heldout_gain > 0.1 and not cog.found


def test_parameters_near_published(run):
    _rec, res = run
    eff = res.family.effects()
    assert eff["coulomb_friction"]["Fc"] == pytest.approx(20.4, rel=0.2)
    assert eff["inertia"]["mass_or_inertia"] == pytest.approx(95.1, rel=0.05)
    assert eff["viscous_friction"]["Fv"] == pytest.approx(203.0, rel=0.1)
    assert eff["offset"]["offset"] == pytest.approx(-3.2, rel=0.2)
    fc = next(p for p in res.diagnoses[0].candidates[0].params if p.name == "Fc")
    assert fc.ci_low < 20.4 < fc.ci_high or abs(fc.value - 20.4) < 1.0


def test_validation_without_refit(run):
    from shoulder_ros.analysis.diagnose import metrics_summary
    from shoulder_ros.analysis.emps import load_emps

    _rec, res = run
    val = load_emps(EMPS / "DATA_EMPS_PULSES.mat")
    m = metrics_summary(res.family, val, "inverse_dynamics")
    assert m["channels"][CH]["relative_error"] <= 0.08


def test_cli_compare_with_fit_on_mat(tmp_path):
    from shoulder_ros.analysis.cli import main

    out = tmp_path / "c.json"
    assert main(["compare", str(EMPS / "DATA_EMPS.mat"), "--model", str(MODEL), "--fit",
                 "--mode", "inverse_dynamics", "--json", str(out), "--quiet"]) == 0
    res = json.loads(out.read_text())
    assert 0.15 <= res["metrics"]["after"]["channels"][CH]["relative_error"] <= 0.21
