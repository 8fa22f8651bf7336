"""The single axis' inverse dynamics while the axis is stuck: the force held by static friction is
undetermined by the law, so the prediction takes the measured force there
(:meth:`SingleAxisFamily.predict`). Evaluated everywhere, the law's mismatch over a hold (up to the
Coulomb level) leaked into the scored samples next to it through the band filter's IIR tails, and
a complete model fed a noise-free commanded force read 3.6-34x its sensor floor ('unexplained
residual' at 34x on seed 207), where the sensors allow ~1x.

Independent reference: the sensor floor (force white noise in band and the encoder quantum through
M q'' and Fv q', :meth:`SingleAxisFamily.noise_floor`), and the leak itself computed directly: the
band filter applied to the law's mismatch on the stuck samples alone."""
from __future__ import annotations

import numpy as np
import pytest
from scipy.signal import filtfilt

import realistic as R
from shoulder_ros.analysis.diagnose import NO_MISSING, diagnose
from shoulder_ros.analysis.single_axis import SingleAxisFamily, input_channel


def _true_family(law) -> SingleAxisFamily:
    t = law.describe()
    return SingleAxisFamily({"inertia": {"mass_or_inertia": t["mass_or_inertia"]}, "offset": {"offset": t["offset"]["offset"]},
                             "viscous_friction": {"Fv": t["viscous"]["Fv"]}, "coulomb_friction": {"Fc": t["coulomb"]["Fc"]}})


def _commanded(seed: int):
    law = R.random_truth_law(seed, ("viscous", "coulomb", "offset"))
    return law, R.pd_servo(law, 15.0, seed=seed, record="commanded")


@pytest.mark.parametrize("seed", [207, 208, 214])
def test_complete_model_with_commanded_force_is_at_the_sensor_floor(seed):
    law, rec = _commanded(seed)
    fam = _true_family(law)
    ch = input_channel(fam.axis)
    r = fam.targets(rec, "inverse_dynamics")[ch] - fam.predict(rec, "inverse_dynamics")[ch]
    rms = float(np.sqrt(np.nanmean(r ** 2)))
    # the truth's values: under the unexplained line (3x; 1.0-2.0x on these seeds, 3.6-34x before)
    assert rms <= 3.0 * fam.noise_floor(rec, ch), (rms, fam.noise_floor(rec, ch))
    d = diagnose(fam, rec, fit_base=True)
    # fitted: within the verdict's floor factor (1.5; 1.0-1.33x on these seeds)
    assert d.verdict == NO_MISSING, (d.verdict, d.floor_ratio)
    assert max(d.floor_ratio.values()) <= 1.5, d.floor_ratio


def test_the_held_force_no_longer_leaks():
    # the residual of the law evaluated on the stuck samples too, minus the leak computed
    # directly, is what the prediction now leaves: the two ways agree
    law, rec = _commanded(207)
    fam = _true_family(law)
    ch = input_channel(fam.axis)
    kin = fam.kinematics(rec)
    b, a = fam._filter(rec)
    f = kin["F"]
    f_zoh = np.concatenate([[f[0]], 0.5 * (f[1:] + f[:-1])])
    m = sum(fam._instances[n].mass(p) for n, p in fam.effects().items())
    law_everywhere = m * kin["a_l"] + fam._forces(kin["q_l"], kin["v_l"])
    old = kin["F_filt"] - filtfilt(b, a, law_everywhere)
    leak = filtfilt(b, a, np.where(kin["stuck"], f_zoh - law_everywhere, 0.0))
    now = fam.targets(rec, "inverse_dynamics")[ch] - fam.predict(rec, "inverse_dynamics")[ch]
    ok = np.isfinite(now)
    assert np.sqrt(np.mean(leak[ok] ** 2)) > 10 * np.sqrt(np.mean(now[ok] ** 2))  # the leak was the residual
    assert np.allclose(now[ok], (old - leak)[ok], atol=1e-9 * np.max(np.abs(f)))
