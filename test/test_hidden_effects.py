"""Hidden-effect tests: data from nominal + one effect (virtual identification experiment through
the sensor model), analyst model = nominal (+ cable_compliance where the effect requires it).

Each case asserts: the hidden effect ranks first and is significant (BIC, explained fraction and
consistency over the re-set windows, see diagnose), its principal fitted parameter is within 25 %
of the truth, and the short-horizon error falls by at least half (or to within 1.5x of the noise
floor). Each case prints its rank, estimate, error before/after and runner-up (``pytest -rA``).
Fast cases (8 s) in the default suite; the full matrix (20 s), the second nominal seed, the long
nominal record, the two-effect improve loop and transmission_loss behind ``-m slow``.
Magnitudes (realistic, stated):

- motor_friction: Coulomb 0.02 N m at each motor (2x the DESIGN assumption);
- bearing_friction: Eq. 18 coefficient 0.0358125 (the paper's formula);
- cable_compliance: EA = 1e5 N (7x19 rope), link encoders fitted;
- cable_stiffness_nonlinear: mu = 0.15 (Eqs. 11-12), analyst model has cable_compliance;
- spring_initial_tension: F_i = 20 N; payload: 1 kg at the tip; sensor_delay: 3 ms;
- motor_electrical: a 12 V bench supply instead of 48 V, so the PI loop's voltage saturates once
  back-EMF K_e omega + R i exceeds 12 V (motor speeds beyond about 60 rad/s in the chirps and fast
  moves). At 16.8 V (seed 11) no scored window saturates: the drive dynamics are still found
  (explained 93 %), the bus voltage is reported as not determined (interval [11, 1000] V: the
  plateau of the screened residual and its lower neighbour), not as a confident value;
- transmission_loss (Eq. 17) at its default magnitude (loss_scale 1): identifiable, but it is the
  weakest effect of the library (see its test for the numbers).
"""
from __future__ import annotations

import numpy as np
import pytest

from shoulder_ros.analysis.diagnose import NO_MISSING, diagnose, improve
from shoulder_ros.analysis.shoulder_family import ShoulderFamily
from shoulder_ros.analysis.virtual_experiment import run_experiment, to_recording
from shoulder_ros.model import load_model

CASES = {
    # effect: (truth values, principal parameter, analyst base effects added to nominal)
    "motor_friction": ({"coulomb_friction_nm": 0.02}, "coulomb_friction_nm", {}),
    "bearing_friction": ({"coefficient": 0.0358125}, "coefficient", {}),
    "cable_compliance": ({"axial_stiffness_n": 1.0e5}, "axial_stiffness_n", {}),
    "cable_stiffness_nonlinear": ({"friction_coefficient": 0.15}, "friction_coefficient",
                                  {"cable_compliance": {"axial_stiffness_n": 1.0e5}}),
    "spring_initial_tension": ({"initial_tension_n": 20.0}, "initial_tension_n", {}),
    "payload": ({"payload_kg": 1.0}, "payload_kg", {}),
    "motor_electrical": ({"bus_voltage_v": 12.0}, "bus_voltage_v", {}),
    "sensor_delay": ({"delay_s": 0.003}, "delay_s", {}),
}
FAST = ("motor_friction", "sensor_delay")


def _models(effect: str, values: dict, base_extra: dict):
    nominal = load_model("nominal")
    base_eff = {**nominal.effects, **base_extra}
    analyst = nominal.with_effects(base_eff)
    truth = analyst.added(effect, values) if effect else analyst
    return analyst, truth


def _check_case(effect: str, duration_s: float, seed: int = 1):
    values, principal, extra = CASES[effect]
    analyst, truth = _models(effect, values, extra)
    rec = to_recording(run_experiment(truth, "identification", duration_s, seed))
    fam = ShoulderFamily(analyst)
    d = diagnose(fam, rec)
    top = d.candidates[0]
    assert top.effect == effect, [(c.effect, c.explained_fraction) for c in d.candidates]
    assert d.verdict == f"missing: {effect}", d.notes
    est = {p.name: p.value for p in top.params}[principal]
    assert abs(est - values[principal]) <= 0.25 * abs(values[principal]), (est, values[principal])
    before = d.base.rss
    after = top.fit.rss
    resid = top.fit.family.predict(rec, d.mode)
    floor_ok = all(float(np.sqrt(np.nanmean((rec.channels[c] - resid[c]) ** 2))) <= 1.5 * fam.noise_floor(rec, c)
                   for c in resid if c.endswith("/position"))
    assert after <= 0.5 * before or floor_ok, (before, after)
    print(f"{effect}: rank 1 of {len(d.candidates)}, {principal} {est:.4g} (truth {values[principal]:.4g}), "
          f"rss {before:.4g} -> {after:.4g} ({after / before:.3g}), explained {top.explained_fraction:.3f}, "
          f"delta BIC {top.delta_bic:.0f}, held-out gain {top.heldout_gain:.3f} folds {top.cv.get('improved_folds')}/{top.cv.get('informative_folds')}; runner-up "
          f"{d.candidates[1].effect} {d.candidates[1].explained_fraction:.3f}")
    return d


@pytest.mark.parametrize("effect", FAST)
def test_hidden_effect_fast(effect):
    _check_case(effect, 8.0)


def _check_nominal(duration_s: float, seed: int):
    analyst, truth = _models("", {}, {})
    rec = to_recording(run_experiment(truth, "identification", duration_s, seed))
    d = diagnose(ShoulderFamily(analyst), rec)
    assert d.verdict == NO_MISSING, [(c.effect, c.explained_fraction, c.note) for c in d.candidates[:3]]
    assert not any(c.significant for c in d.candidates)


def test_nominal_short_recording_no_missing_effect():
    """8 s: few windows, so the re-set error is a large share of the residual (the Savitzky-Golay
    rates alone made bearing friction look significant here)."""
    _check_nominal(8.0, 2)


@pytest.mark.slow
@pytest.mark.parametrize("duration_s,seed", [(20.0, 2), (8.0, 7)])
def test_nominal_data_no_missing_effect(duration_s, seed):
    _check_nominal(duration_s, seed)


# The 12 V bus saturates in one of the 8 time folds of this 20 s experiment only: the held-out
# rule (judged where the candidate acts, at least 5 folds) cannot confirm it, and says so (ranked
# first, 99.6 % held-out gain, bus 11.96 V, "acts in only 1 of 8 time folds"). Strict: a fix that
# makes it pass must remove this mark.
_ONE_FOLD = pytest.mark.xfail(strict=True, reason="excited in one time fold only: not confirmable held out")


@pytest.mark.slow
@pytest.mark.parametrize("effect", [pytest.param(e, marks=_ONE_FOLD) if e == "motor_electrical" else e
                                    for e in CASES if e not in FAST])
def test_hidden_effect_full_matrix(effect):
    _check_case(effect, 20.0)


@pytest.mark.slow
def test_two_hidden_effects_found_in_two_steps():
    nominal = load_model("nominal")
    truth = nominal.added("motor_friction", {"coulomb_friction_nm": 0.02}).added("payload", {"payload_kg": 1.0})
    rec = to_recording(run_experiment(truth, "identification", 20.0, 3))
    res = improve(ShoulderFamily(nominal), rec, max_steps=3)
    added = [s["effect"] for s in res.steps[1:]]
    assert set(added[:2]) == {"motor_friction", "payload"}, added
    assert len(added) == 2 and res.diagnoses[-1].verdict == NO_MISSING, (added, res.diagnoses[-1].notes)
    # each step lowers the error; after both, the values are near the truth
    nrmse = [s["metrics"]["nrmse"] for s in res.steps]
    assert nrmse[1] < nrmse[0] and nrmse[2] < nrmse[1], nrmse
    vals = res.family.effects()
    assert abs(vals["motor_friction"]["coulomb_friction_nm"] - 0.02) <= 0.25 * 0.02, vals["motor_friction"]
    assert abs(vals["payload"]["payload_kg"] - 1.0) <= 0.25, vals["payload"]
    print(f"two effects: steps {added}, nrmse {[round(x, 4) for x in nrmse]}, final verdict {res.diagnoses[-1].verdict}, "
          f"coulomb {vals['motor_friction']['coulomb_friction_nm']:.4g}, payload {vals['payload']['payload_kg']:.4g}")


@pytest.mark.slow
def test_transmission_loss_identifiability_at_default_magnitude():
    """Eq. 17 at loss_scale 1 (its default magnitude) IS identifiable from 20 s of the default
    identification experiment, as the weakest effect of the library. Measured (seed 4): the nominal
    model's short-horizon residual is only 4.4x the noise floor (pitch); transmission_loss explains
    54 % of it, delta BIC -952, loss_scale 0.99 (95 % CI 0.94-1.04), improvement consistent over
    the 75 re-set windows (block t 2.54, 72 % of windows better), residual after 1.26x the floor;
    runner-up bearing_friction (the other torque-proportional loss) explains 44 %, so the margin
    of the ranking is ten points. Before the screening grid included multiples of the typical
    magnitude the search never looked below loss_scale 100 in [0, 10000], fitted 0.002 and
    reported "no significant missing effect"."""
    nominal = load_model("nominal")
    truth = nominal.added("transmission_loss", {"loss_scale": 1.0})
    rec = to_recording(run_experiment(truth, "identification", 20.0, 4))
    d = diagnose(ShoulderFamily(nominal), rec)
    assert d.verdict == "missing: transmission_loss", [(c.effect, c.explained_fraction) for c in d.candidates[:3]]
    tl = d.candidates[0]
    est = {p.name: p for p in tl.params}["loss_scale"]
    assert abs(est.value - 1.0) <= 0.25, est
    assert tl.identifiable and tl.explained_fraction > 0.2
    print(f"transmission_loss: loss_scale {est.value:.4g} (95 % CI {est.ci_low:.3g}-{est.ci_high:.3g}), explained "
          f"{tl.explained_fraction:.3f}, delta BIC {tl.delta_bic:.0f}, held-out gain {tl.heldout_gain:.3f}; "
          f"runner-up {d.candidates[1].effect} {d.candidates[1].explained_fraction:.3f}")


def test_perfect_model_with_friction_no_false_unexplained():
    """Truth = analyst = nominal + Coulomb motor friction (8 s): a few re-set windows in saturated
    moves through velocity reversals lie far above the floor (RMS about 14x), the typical window at
    it; the verdict must not call that unexplained physics."""
    truth = load_model("nominal").added("motor_friction", {"coulomb_friction_nm": 0.02})
    rec = to_recording(run_experiment(truth, "identification", 8.0, 1))
    d = diagnose(ShoulderFamily(truth), rec)
    assert d.verdict == NO_MISSING, (d.verdict, d.noise, [(c.effect, c.heldout_gain) for c in d.candidates[:3]])
