"""Red-team round 2 of the shoulder analysis: cases the analysis was not built from, each once
confidently wrong or needlessly unknown, made with test/realistic.py's shoulder_pd_moves (the joint
PD loop through 1000-count encoders, slow point-to-point moves with standstills; the user effect
written by effect_helpers in the truth only) with seeds and magnitudes off the suite's.

1. a direction-dependent Coulomb friction on ONE motor (library: ``motor_directional_friction``,
   four levels): fitted to the truth's levels, yet 'cannot be identified (condition inf)' because
   the absent motor's levels sat at 0 with a zero Jacobian column; the verdict was 'unexplained
   residual' with a 75 % held-out gain on 7 of 7 folds;
2. a sensor delay between one and two samples (1.5 ms at 1 kHz): the efforts cannot tell d from
   d - 1 sample (the drive's 0-or-1 lag is decided anew for each delay), the generic screening
   grid bracketed the wrong period and the fit read 0.496-0.508 ms, "no significant missing effect";
3. a Stribeck friction on one motor (outside the library): 'missing: motor_directional_friction'
   at 0.33 N m and 0.16 N m (33x and 16x the assumed motor Coulomb level), no flag.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

import effect_helpers as E
import realistic as R
from shoulder_ros.analysis.diagnose import diagnose
from shoulder_ros.analysis.identify import ParamEstimate
from shoulder_ros.analysis.plausibility import flag_params, plausible_ranges
from shoulder_ros.analysis.shoulder_family import ShoulderFamily
from shoulder_ros.model import load_model


@pytest.fixture(scope="module")
def fx(tmp_path_factory):
    return tmp_path_factory.mktemp("redteam2")


def _params(cand) -> dict[str, ParamEstimate]:
    return {p.name: p for p in cand.params}


@pytest.mark.parametrize("motor,pos,neg,seed", [("motor_right", 0.02, 0.006, 33), ("motor_left", 0.009, 0.017, 47)])
def test_one_motor_directional_friction_is_found_with_the_other_motor_absent(fx, motor, pos, neg, seed):
    f = E.write_directional_coulomb(fx / f"dc_{motor}_{seed}.py", motor, pos, neg)
    rec = R.shoulder_pd_moves("nominal", [f], 10.0, 1000.0, seed=seed)
    d = diagnose(ShoulderFamily(load_model("nominal")), rec, with_clues=False)
    assert d.verdict == "missing: motor_directional_friction", (d.verdict, [(c.effect, c.note) for c in d.candidates[:3]])
    p = _params(d.best)
    side, other = ("right", "left") if motor == "motor_right" else ("left", "right")
    for name, truth in ((f"{side}_positive_nm", pos), (f"{side}_negative_nm", neg)):
        assert p[name].ci_low <= truth <= p[name].ci_high, (name, p[name].value, p[name].ci_low, p[name].ci_high)
        assert p[name].value == pytest.approx(truth, rel=0.1)
    for d_side in ("positive", "negative"):  # the other motor has none: left at (or next to) 0
        assert p[f"{other}_{d_side}_nm"].value < 0.1 * min(pos, neg)


@pytest.mark.parametrize("delay_s,seed", [(1.5e-3, 44), (1.3e-3, 71)])
def test_sensor_delay_between_one_and_two_samples_is_not_read_one_sample_short(delay_s, seed):
    truth = load_model("nominal").to_dict()
    truth["effects"] = {**truth["effects"], "sensor_delay": {"delay_s": delay_s}}
    rec = R.shoulder_pd_moves(truth, [], 8.0, 1000.0, seed=seed)
    d = diagnose(ShoulderFamily(load_model("nominal")), rec, with_clues=False)
    assert d.verdict == "missing: sensor_delay", d.verdict
    p = _params(d.best)["delay_s"]
    assert p.ci_low <= delay_s <= p.ci_high, (p.value, p.ci_low, p.ci_high)


def test_drive_friction_refinements_have_the_motor_frictions_plausible_range():
    ranges = plausible_ranges(ShoulderFamily(load_model("nominal")))
    big = ParamEstimate("motor_directional_friction", "right_positive_nm", 0.33, 0.326, 0.333, "N m")
    ok = ParamEstimate("motor_directional_friction", "right_negative_nm", 0.02, 0.019, 0.021, "N m")
    assert any("plausible range" in f for f in flag_params([big], ranges))
    assert flag_params([ok], ranges) == []
    assert any("plausible range" in f for f in flag_params(
        [ParamEstimate("motor_stribeck_friction", "stiction_excess_nm", 0.5, 0.4, 0.6, "N m")], ranges))
    assert any("plausible range" in f for f in flag_params(
        [ParamEstimate("motor_viscous_friction", "viscous_friction_nm_s_per_rad", 3e-3, 2e-3, 4e-3, "N m s/rad")], ranges))


def test_a_level_at_its_neutral_bound_is_not_flagged_as_at_a_bound():
    # u = 1e-6 of a 0..2 N m range is 2e-6 N m: at the bound that is the effect's neutral value,
    # the part of the effect simply absent (not an optimum outside the physical bounds)
    p = ParamEstimate("motor_directional_friction", "left_positive_nm", 1.9e-6, -3e-4, 3e-4, "N m", True, 0.0)
    assert flag_params([p], {}, {"motor_directional_friction.left_positive_nm": 0.0}) == []
    q = ParamEstimate("motor_directional_friction", "left_positive_nm", 2.0, 1.9, 2.0, "N m", True, 2.0)
    assert flag_params([q], {}, {"motor_directional_friction.left_positive_nm": 0.0})


def test_one_motor_stribeck_is_not_called_a_large_directional_friction(fx):
    f = E.write_pitch_brake(fx / "stribeck_right.py",
                            "(0.0, 0.0, -(0.006 + 0.012 * math.exp(-(signals['motor_right/velocity'] / 0.8) ** 2))"
                            " * math.tanh(signals['motor_right/velocity'] / 0.02), 0.0)")
    rec = R.shoulder_pd_moves("nominal", [f], 10.0, 1000.0, seed=26)
    d = diagnose(ShoulderFamily(load_model("nominal")), rec, with_clues=False)
    # the truth's friction is at most 0.018 N m: a level of 0.1 N m or more is the fit soaking up
    # something else, never a finding
    if d.best is not None:
        big = [(p.name, p.value) for p in d.best.params if p.unit == "N m" and abs(p.value) > 0.1]
        assert not big, (d.verdict, big)


def _payload_friction_spring_recording():
    """Realistic PD moves (10 s, seed 67) of nominal + payload 0.35 kg + symmetric motor Coulomb
    0.012 N m + spring initial tension 15 N."""
    truth = load_model("nominal").to_dict()
    truth["effects"] = {**truth["effects"], "payload": {"payload_kg": 0.35},
                        "motor_friction": {"coulomb_friction_nm": 0.012, "viscous_friction_nm_s_per_rad": 0.0,
                                           "friction_velocity_rad_s": 0.05},
                        "spring_initial_tension": {"initial_tension_n": 15.0}}
    return R.shoulder_pd_moves(truth, [], 10.0, 1000.0, seed=67)


def test_a_friction_acting_one_way_only_is_not_found():
    # symmetric motor Coulomb 0.012 N m + payload 0.35 kg + spring tension 15 N (seed 67): from
    # the nominal model a direction-dependent friction soaked up the missing gravity-like torques
    # of the moves as 0.035 / 0.032 N m forward and 0 backward on both motors (held-out gain 91 %)
    # and was called found; a friction 10x weaker one way is a load acting while the shaft turns,
    # so the flag keeps it out and the payload (the largest physical term) is found first
    rec = _payload_friction_spring_recording()
    d = diagnose(ShoulderFamily(load_model("nominal")), rec, with_clues=False)
    by = {c.effect: c for c in d.candidates}
    dirf = by["motor_directional_friction"]
    assert not dirf.found and any("not a friction" in f for f in dirf.flags), (dirf.flags, dirf.note)
    assert d.verdict == "missing: payload", d.verdict


def test_check_candidate_one_way_rule():
    fam = ShoulderFamily(load_model("nominal"))
    rec = None  # the rule reads the values only
    one_way = {"right_positive_nm": 0.035, "right_negative_nm": 0.0, "left_positive_nm": 0.03, "left_negative_nm": 0.002}
    assert len(fam.check_candidate(rec, "motor_directional_friction", one_way)) == 2
    # one motor absent (both levels next to 0) and the other asymmetric by 3.3x: a friction
    absent = {"right_positive_nm": 0.02, "right_negative_nm": 0.006, "left_positive_nm": 3e-6, "left_negative_nm": 0.0}
    assert fam.check_candidate(rec, "motor_directional_friction", absent) == []
    assert fam.check_candidate(rec, "payload", {"payload_kg": 0.3}) == []


def test_unexplained_residual_says_which_values_hang_on_the_missing_physics():
    # the same truth (seed 67) after the loop's two steps: payload + motor friction fitted, the
    # 15 N spring tension gains 76 % held out but acts in only 4 of 8 folds (not confirmed), and
    # the payload reads 0.13 kg with an interval that excludes the truth's 0.35 kg. The verdict
    # must say that interval holds only if nothing else is missing, and give the value beside
    # the unconfirmed candidate (the truth's)
    rec = _payload_friction_spring_recording()
    start = load_model("nominal").to_dict()
    start["effects"] = {**start["effects"], "payload": {"payload_kg": 0.13},
                        "motor_friction": {"coulomb_friction_nm": 0.0134, "viscous_friction_nm_s_per_rad": 0.0,
                                           "friction_velocity_rad_s": 0.05}}
    from shoulder_ros.model import model_from_dict

    d = diagnose(ShoulderFamily(model_from_dict(start, source="test")), rec, refit=["payload", "motor_friction"],
                 with_clues=False)
    assert d.verdict == "unexplained residual", d.verdict
    pay = {(p.effect, p.name): p for p in d.base.params}[("payload", "payload_kg")]
    assert not pay.ci_low <= 0.35 <= pay.ci_high  # the conditional interval (what the flag is about)
    cond = [f for f in d.flags if f.startswith("values conditional") and "spring_initial_tension" in f]
    assert cond and "payload.payload_kg" in cond[0], d.flags
    alt = float(cond[0].split("payload.payload_kg = ")[1].split(" reads ")[1].split()[0])
    assert alt == pytest.approx(0.35, rel=0.05)


@pytest.mark.parametrize("amp,order,phase,seed", [(0.3, 9.0, 1.0, 37), (0.25, 11.0, 0.3, 83)])
def test_pitch_angle_ripple_is_not_called_motor_friction(fx, amp, order, phase, seed):
    # a torque ripple periodic in the pitch angle (outside the library) on pitch only: a motor
    # Coulomb friction takes most of the pitch residual held out, on every fold, and was called
    # found while it pushed the yaw position from 7x to 26x its floor (seed 37)
    f = E.write_pitch_brake(fx / f"ripple_{seed}.py",
                            f"(-{amp} * math.sin({order} * signals['shoulder_pitch/position'] + {phase}), 0.0, 0.0, 0.0)")
    rec = R.shoulder_pd_moves("nominal", [f], 10.0, 1000.0, seed=seed, amplitude_deg=(40.0, 25.0))
    d = diagnose(ShoulderFamily(load_model("nominal")), rec, with_clues=False)
    assert d.verdict == "unexplained residual", (d.verdict, [(c.effect, c.flags) for c in d.candidates[:3]])
