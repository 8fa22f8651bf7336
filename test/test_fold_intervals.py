"""Parameter intervals that do not claim more than the data supports.

The least-squares interval (Jacobian covariance scaled by the residual) assumes the residual is
noise; a floor-level model bias or a residual correlated over seconds makes it too narrow. The
reported interval is the wider of it and the delete-a-group jackknife over the blocked
cross-validation's time folds (identify.ParamEstimate.set_fold_interval,
significance.fold_estimates_u). The red-team's zero-width cable stiffness interval (3.0255e5 ..
3.0255e5 N, 0.9 % off the truth) was numerical: the pseudo-inverse of J^T J in physical units
dropped the stiffness direction (columns 1e8 apart); (c) below checks the covariance against a
direct inverse.

(a) toy linear regression with AR(1) noise: the fold estimates equal a direct leave-fold-out
    least-squares refit (one Gauss-Newton step is exact for a linear model), the jackknife
    half-width equals the formula computed by hand, and over 50 seeds the jackknife covers the
    truth while the least-squares interval does not;
(b) the shoulder: hidden payload / cable_compliance, 6 s, 2 seeds: the reported interval is at
    least the least-squares one, contains the truth, and the JSON states both and which is used;
(c) payload + cable stiffness fitted together: the least-squares half-widths equal the direct
    inverse in the bound-mapped coordinate (the stiffness' read ~4e-13 N before the fix).
"""
from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.stats import t as t_dist

from shoulder_ros.analysis.diagnose import diagnose
from shoulder_ros.analysis.identify import CI_JACKKNIFE, CI_LS, Z95
from shoulder_ros.analysis.metrics import effective_sample_size
from shoulder_ros.analysis.shoulder_family import ShoulderFamily
from shoulder_ros.analysis.significance import fold_estimates_u, fold_ids, jackknife_half_width
from shoulder_ros.analysis.virtual_experiment import run_experiment, to_recording
from shoulder_ros.model import load_model

N_TOY = 2000  # samples of the toy regression
PHI = 0.95  # AR(1) coefficient of its noise: correlation length ~ 1 / (1 - phi) = 20 samples
GUARD = 20  # samples left out on each side of a held-out fold (one correlation length)
BETA = np.array([0.5, 0.4])  # true intercept and slope, inside the [0, 1] box of the u coordinate
N_SEEDS = 50


def _toy(seed: int) -> tuple[np.ndarray, np.ndarray]:
    """(design matrix n x 2, observations): y = b0 + b1 sin(2 pi 3 t) + AR(1) noise, t in [0, 1)."""
    rng = np.random.default_rng(seed)
    t = np.arange(N_TOY) / N_TOY
    x = np.column_stack([np.ones(N_TOY), np.sin(2 * np.pi * 3 * t)])
    e = np.empty(N_TOY)
    w = rng.normal(0.0, 0.01, N_TOY)
    e[0] = w[0] / math.sqrt(1 - PHI ** 2)
    for i in range(1, N_TOY):
        e[i] = PHI * e[i - 1] + w[i]
    return x, x @ BETA + e


def _direct_fold_estimates(x: np.ndarray, y: np.ndarray, ids: np.ndarray, order: np.ndarray) -> np.ndarray:
    """Leave-one-fold-out ordinary least squares, refitted from scratch (guard band GUARD)."""
    out = []
    for f in range(int(ids.max()) + 1):
        test = ids == f
        lo, hi = order[test].min() - GUARD, order[test].max() + GUARD
        train = ~test & ((order < lo) | (order > hi))
        out.append(np.linalg.lstsq(x[train], y[train], rcond=None)[0])
    return np.array(out)


def _jackknife_by_hand(theta: np.ndarray) -> float:
    """95 % half-width t_{0.975, g-1} sqrt((g-1)/g sum (theta_i - mean)^2), written out in loops."""
    g = len(theta)
    mean = sum(theta) / g
    ss = 0.0
    for th in theta:
        ss += (th - mean) ** 2
    return float(t_dist.ppf(0.975, g - 1)) * math.sqrt((g - 1) / g * ss)


def _toy_intervals(seed: int) -> dict:
    x, y = _toy(seed)
    beta = np.linalg.lstsq(x, y, rcond=None)[0]
    r = x @ beta - y  # residual = model - data, so d r / d beta = x (the fit's Jacobian)
    order = np.arange(N_TOY)
    ids = fold_ids(order, None, 8)
    fold_b = fold_estimates_u(r, x, beta, ids, order, GUARD)
    direct = _direct_fold_estimates(x, y, ids, order)
    n, k = x.shape
    s2 = float(r @ r) / (n - k)
    se_ols = np.sqrt(np.diag(np.linalg.inv(x.T @ x)) * s2)
    ne = effective_sample_size(r)
    half_jk = np.array([jackknife_half_width(fold_b[:, i])[0] for i in range(k)])
    return {"beta": beta, "fold": fold_b, "direct": direct, "half_ols": Z95 * se_ols,
            "half_neff": Z95 * se_ols * math.sqrt(n / max(ne, 1.0)), "half_jk": half_jk}


def test_jackknife_formula_and_coverage_on_ar1_regression():
    covered = {"ols": 0, "neff": 0, "jackknife": 0, "reported": 0}
    ratio = []
    for seed in range(N_SEEDS):
        v = _toy_intervals(seed)
        # the fold estimates are the exact leave-fold-out refits (linear model: one step is exact;
        # the 1e-9 ridge moves them by far less than 1e-6 of their spread)
        spread = np.ptp(v["direct"], axis=0)
        assert np.all(np.abs(v["fold"] - v["direct"]) <= 1e-6 * spread + 1e-12), (v["fold"], v["direct"])
        for i in range(2):
            assert v["half_jk"][i] == pytest.approx(_jackknife_by_hand(list(v["direct"][:, i])), rel=1e-6)
        err = abs(v["beta"][1] - BETA[1])  # the slope: the parameter with a smooth regressor
        covered["ols"] += err <= v["half_ols"][1]
        covered["neff"] += err <= v["half_neff"][1]
        covered["jackknife"] += err <= v["half_jk"][1]
        covered["reported"] += err <= max(v["half_neff"][1], v["half_jk"][1])
        ratio.append(v["half_jk"][1] / v["half_ols"][1])
    cov = {key: c / N_SEEDS for key, c in covered.items()}
    print(f"AR(1) phi {PHI}, n {N_TOY}, 8 folds, {N_SEEDS} seeds: coverage of the slope's 95 % interval "
          f"OLS {cov['ols']:.2f}, N_eff-scaled LS {cov['neff']:.2f}, jackknife {cov['jackknife']:.2f}, "
          f"reported (wider) {cov['reported']:.2f}; jackknife / OLS half-width median {np.median(ratio):.2f}")
    # The plain LS half-width is ~sqrt((1 + phi) / (1 - phi)) = 6x too narrow for a smooth
    # regressor under AR(1) noise: its coverage is P(|Z| < 1.96 / 6) ~ 0.25; at true coverage 0.5
    # 50 seeds would exceed 0.7 with probability < 0.002 (binomial). The jackknife with 8 nearly
    # independent folds of 250 samples (12x the correlation length) should cover ~0.95; at a true
    # 0.9 the chance of 40 or fewer of 50 is < 0.05.
    assert cov["ols"] <= 0.7, cov
    assert cov["jackknife"] >= 0.8, cov
    assert cov["reported"] >= cov["jackknife"]


def test_jackknife_needs_two_folds():
    assert math.isnan(jackknife_half_width(np.array([1.0, math.nan]))[0])
    half, g = jackknife_half_width(np.array([1.0, 3.0, math.nan]))
    assert g == 2 and half == pytest.approx(t_dist.ppf(0.975, 1) * math.sqrt(0.5 * 2.0))


SHOULDER_CASES = [("payload", "payload_kg", 0.4), ("cable_compliance", "axial_stiffness_n", 3.0e5)]


@pytest.mark.parametrize("seed", [1, 2])
@pytest.mark.parametrize("effect,param,truth_value", SHOULDER_CASES)
def test_shoulder_reported_interval_covers_hidden_effect(effect, param, truth_value, seed):
    nominal = load_model("nominal")
    truth = nominal.added(effect, {param: truth_value})
    rec = to_recording(run_experiment(truth, "identification", 6.0, seed))
    d = diagnose(ShoulderFamily(nominal), rec, candidates=[effect], with_clues=False)
    assert d.verdict == f"missing: {effect}", d.notes
    p = next(q for q in d.candidates[0].params if q.name == param)
    lo_ls, hi_ls = p.ci_ls
    assert p.ci_low <= lo_ls and p.ci_high >= hi_ls
    assert p.ci_low <= truth_value <= p.ci_high, (p.value, p.ci_low, p.ci_high)
    assert p.jackknife_folds == 8
    jd = p.as_dict()
    assert jd["ci95"] == [p.ci_low, p.ci_high] and jd["ci95_least_squares"] == [lo_ls, hi_ls]
    assert jd["ci95_source"] in (CI_LS, CI_JACKKNIFE) and jd["ci95_jackknife"] is not None
    wider = (jd["ci95_jackknife"][1] - jd["ci95_jackknife"][0]) > (hi_ls - lo_ls)
    assert jd["ci95_source"] == (CI_JACKKNIFE if wider else CI_LS)
    print(f"{effect} seed {seed}: {param} {p.value:.5g} (truth {truth_value:.5g}), LS {lo_ls:.5g} .. {hi_ls:.5g} "
          f"({'covers' if lo_ls <= truth_value <= hi_ls else 'misses'}), reported {p.ci_low:.5g} .. {p.ci_high:.5g} "
          f"({jd['ci95_source']}, {jd['ci95_note']})")


def test_least_squares_interval_survives_mixed_units():
    """The least-squares interval of a cable stiffness (N, ~3e5) fitted beside a payload (kg):
    their Jacobian columns in physical units differ by ~1e8, so the pseudo-inverse of the
    unscaled J^T J (rcond 1e-15) dropped the stiffness direction and its half-width read ~4e-13 N
    (the zero-width interval of the red-team case). It must equal the direct inverse in the
    bound-mapped coordinate, mapped to physical units."""
    nominal = load_model("nominal")
    analyst = nominal.added("payload", {"payload_kg": 0.4})
    truth = analyst.added("cable_compliance", {"axial_stiffness_n": 3.0e5})
    rec = to_recording(run_experiment(truth, "identification", 6.0, 1))
    d = diagnose(ShoulderFamily(analyst), rec, refit=["payload"], candidates=["cable_compliance"], with_clues=False)
    fit = d.candidates[0].fit
    from shoulder_ros.analysis.identify import _dx_du

    s2 = fit.rss / (fit.n - fit.k) * fit.n / fit.n_eff
    inv_u = np.linalg.inv(fit.jacobian_u.T @ fit.jacobian_u)
    for i, (p, (_e, spec)) in enumerate(zip(fit.params, fit.free)):
        direct = Z95 * math.sqrt(s2 * inv_u[i, i]) * _dx_du(p.value, spec)
        assert p.ls_half_width == pytest.approx(direct, rel=1e-6), (p.name, p.ls_half_width, direct)
        assert p.half_width >= p.ls_half_width
    stiff = next(p for p in fit.params if p.name == "axial_stiffness_n")
    assert stiff.ls_relative_ci > 1e-3, stiff  # ~4.5 % here, not 1e-18
    assert stiff.ci_low <= 3.0e5 <= stiff.ci_high, stiff
