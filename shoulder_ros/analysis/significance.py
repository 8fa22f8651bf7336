"""Is a candidate effect really there? Blocked cross-validation over time segments.

A fit always lowers the in-sample error; whether the effect is present is decided by what survives
on data the fit did not see. Real recordings are autocorrelated and narrow-band, so neither a
sample count nor an effective sample size computed from one residual can be trusted to make an
information criterion honest (a smooth missing effect drives N_eff of the base residual to a few,
an alternating residual drives it to N). Cross-validation over contiguous time blocks needs
neither.

Rule (:func:`blocked_cv`, used by :mod:`shoulder_ros.analysis.diagnose`):

- the scored samples are cut into ``K`` (default 8) contiguous folds in time (for re-set windows,
  whole windows per fold);
- for fold f the free parameters of a fitted model are re-estimated on the other folds, leaving
  out a guard band of ``guard`` samples on each side of f (the residual's correlation across the
  fold edge must not leak into the estimate), and the error is measured on f. The re-estimate is
  one Gauss-Newton step from the joint fit on all data, with the Jacobian of that fit
  (approximate leave-block-out; no extra predictions), kept inside the parameter bounds and
  within ``TRUST_SE`` standard errors of the joint fit (the linearisation's trust region: across
  a saturation or a kink a long linear step means nothing; a 12 V bus found to 0.4 % scored
  -63 % held out without it);
- the same is done for the base model (the current model with its own free parameters): a
  candidate is compared with the base model refitted on the same folds;
- held-out gain G = 1 - RSS_cv(candidate) / RSS_cv(base); the candidate improves fold f when its
  held-out RSS on f is lower. A fold is informative when the two differ by more than
  ``INFORMATIVE`` of the mean fold RSS and the candidate acts there: its change of the residual
  on the fold carries at least ``EXCITED`` of the mean per-fold change (an effect excited in part
  of the recording only, a bus voltage that saturates in the fast moves, is judged where it
  acts; a delay or a friction law acts everywhere). One-sided sign test over the informative
  folds: p = P(X >= improved | n_informative, 1/2).

A candidate is significant when G >= ``min_gain`` (practical: it explains a worthwhile share of
the held-out error), p <= ``alpha`` (with K = 8 at least 7 of 8 informative folds must improve)
and at least ``MIN_INFORMATIVE`` folds are informative. A spurious parameter that fits the noise or
a few badly re-set windows helps only the folds it was fitted on and fails; a real effect helps
wherever it is excited.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.stats import binom, t as t_dist

__all__ = ["CvResult", "blocked_cv", "compare_cv", "fold_change", "fold_estimates_u", "fold_ids", "jackknife_half_width",
           "sign_test_p", "EXCITED", "TRUST_SE", "INFORMATIVE", "MIN_INFORMATIVE", "N_FOLDS"]

N_FOLDS = 8
INFORMATIVE = 1e-3  # a fold whose held-out RSS changes by less than this share of the mean fold RSS is a tie
EXCITED = 0.1  # a fold where the candidate changes the residual by less than this share of its mean is not judged
TRUST_SE = 3.0  # the cross-validation step is kept within this many standard errors of the joint fit
MIN_INFORMATIVE = 5  # fewer informative folds than this: no decision possible (not significant)


@dataclass(frozen=True)
class CvResult:
    """Held-out residual sum of squares per fold of one fitted model."""

    fold_rss: np.ndarray  # (K,) held-out RSS of each fold
    in_sample_rss: float

    @property
    def rss(self) -> float:
        return float(np.sum(self.fold_rss))


def fold_ids(order_key: np.ndarray, block: np.ndarray | None, n_folds: int = N_FOLDS) -> np.ndarray:
    """Fold index (0..K-1) of every element of a residual vector.

    ``order_key``: the sample index (time order) of each element; ``block``: optional block id
    (re-set window) of each element, so that a window is never split between folds. Folds hold
    about equal numbers of elements and are contiguous in time."""
    order_key = np.asarray(order_key)
    unit = np.asarray(block) if block is not None else order_key
    units, inv = np.unique(unit, return_inverse=True)
    counts = np.bincount(inv, minlength=len(units)).astype(float)
    cum = np.cumsum(counts) - 0.5 * counts
    k = max(1, int(n_folds))
    unit_fold = np.minimum((cum / max(cum[-1] + 0.5 * counts[-1], 1.0) * k).astype(int), k - 1)
    return unit_fold[inv]


def _fold_steps(r: np.ndarray, j: np.ndarray, folds: np.ndarray, order_key: np.ndarray, guard: int,
                ridge: float):
    """For each non-empty fold f: (f, its test mask, the Gauss-Newton step in u from the joint fit
    on the other folds minus ``guard`` samples either side, ridge-regularised, unclipped). ``j``
    has k >= 1 columns; the normal equations are solved on the column-normalised Jacobian."""
    k = j.shape[1]
    nf = int(folds.max()) + 1 if len(folds) else 0
    order_key = np.asarray(order_key)
    scale = np.linalg.norm(j, axis=0)
    scale[scale == 0] = 1.0
    js = j / scale
    for f in range(nf):
        test = folds == f
        if not test.any():
            continue
        lo, hi = order_key[test].min() - guard, order_key[test].max() + guard
        train = ~test & ((order_key < lo) | (order_key > hi))
        jt, rt = js[train], r[train]
        a = jt.T @ jt
        a[np.diag_indices_from(a)] += ridge * max(float(np.trace(a)) / k, 1e-300)
        try:
            step = -np.linalg.solve(a, jt.T @ rt)
        except np.linalg.LinAlgError:
            step = -np.linalg.lstsq(a, jt.T @ rt, rcond=None)[0]
        yield f, test, step / scale


def blocked_cv(residual: np.ndarray, jacobian_u: np.ndarray, u_hat: np.ndarray, folds: np.ndarray,
               order_key: np.ndarray, guard: int, ridge: float = 1e-9,
               max_step_u: np.ndarray | None = None) -> CvResult:
    """Approximate leave-one-fold-out residuals of a fitted model (see the module docstring).

    ``residual``: the normalised residual vector at the fit (length n); ``jacobian_u``: d residual /
    d u (n x k) at the fit, u the bound-mapped parameters in [0, 1]; ``u_hat`` (k,) the fit;
    ``folds``: fold id of each element; ``order_key``: sample index of each element (time);
    ``guard``: samples left out of the training set on each side of the held-out fold."""
    r = np.asarray(residual, dtype=float)
    j = np.asarray(jacobian_u, dtype=float).reshape(len(r), -1)
    k = j.shape[1]
    nf = int(folds.max()) + 1 if len(folds) else 0
    out = np.zeros(nf)
    if k == 0:
        np.add.at(out, folds, r ** 2)
        return CvResult(out, float(r @ r))
    for f, test, du in _fold_steps(r, j, folds, order_key, guard, ridge):
        if max_step_u is not None:  # the linearisation is trusted within a few standard errors
            du = np.clip(du, -max_step_u, max_step_u)
        du = np.clip(u_hat + du, 0.0, 1.0) - u_hat  # stay inside the bounds
        e = r[test] + j[test] @ du
        out[f] = float(e @ e)
    return CvResult(out, float(r @ r))


def fold_estimates_u(residual: np.ndarray, jacobian_u: np.ndarray, u_hat: np.ndarray, folds: np.ndarray,
                     order_key: np.ndarray, guard: int, ridge: float = 1e-9) -> np.ndarray:
    """Leave-one-fold-out re-estimates of the parameters, (K, k) in the bound-mapped coordinate u.

    The same one Gauss-Newton step from the joint fit as :func:`blocked_cv` (training set: every
    other fold minus the guard band), kept inside the bounds but *without* the ``TRUST_SE`` trust
    region: the trust region is scaled by the least-squares interval, so clipping to it would cap
    an interval built from these estimates at a few least-squares widths. Rows of folds with no
    element are NaN. Used for the delete-a-group jackknife interval (``identify.fit_effects``)."""
    r = np.asarray(residual, dtype=float)
    j = np.asarray(jacobian_u, dtype=float).reshape(len(r), -1)
    k = j.shape[1]
    folds = np.asarray(folds)
    nf = int(folds.max()) + 1 if len(folds) else 0
    out = np.full((nf, k), np.nan)
    if k == 0:
        return out
    u_hat = np.asarray(u_hat, dtype=float)
    for f, _test, du in _fold_steps(r, j, folds, order_key, guard, ridge):
        out[f] = np.clip(u_hat + du, 0.0, 1.0)
    return out


def jackknife_half_width(estimates: np.ndarray, level: float = 0.95) -> tuple[float, int]:
    """(half-width, g) of the delete-a-group jackknife interval from the leave-one-group-out
    ``estimates`` of one parameter (non-finite entries dropped, g the groups left):
    var_J = (g - 1) / g * sum_i (theta_i - mean)^2, half-width t_{(1+level)/2, g-1} sqrt(var_J).
    (nan, g) when fewer than two groups re-estimated it."""
    x = np.asarray(estimates, dtype=float)
    x = x[np.isfinite(x)]
    g = int(len(x))
    if g < 2:
        return math.nan, g
    var_j = (g - 1) / g * float(np.sum((x - x.mean()) ** 2))
    return float(t_dist.ppf(0.5 + 0.5 * level, g - 1) * math.sqrt(var_j)), g


def sign_test_p(improved: int, n: int) -> float:
    """One-sided sign test: P(X >= improved) for X ~ Binomial(n, 1/2) (1.0 for n = 0)."""
    if n <= 0:
        return 1.0
    return float(binom.sf(improved - 1, n, 0.5))


def fold_change(r_base: np.ndarray, r_cand: np.ndarray, folds: np.ndarray, n_folds: int) -> np.ndarray:
    """Per fold, the sum of squares of the change of the residual from the base fit to the
    candidate's (where the candidate acts)."""
    return np.bincount(folds, weights=(np.asarray(r_base) - np.asarray(r_cand)) ** 2, minlength=n_folds)


def compare_cv(base: CvResult, cand: CvResult, change: np.ndarray | None = None) -> dict:
    """Held-out gain, fold counts and the sign test of ``cand`` against ``base``; ``change``
    (:func:`fold_change`) restricts the judged folds to those where the candidate acts."""
    d = base.fold_rss - cand.fold_rss
    mean_fold = float(np.mean(base.fold_rss)) if len(base.fold_rss) else 0.0
    informative = np.abs(d) > INFORMATIVE * max(mean_fold, 1e-300)
    if change is not None and len(change) == len(d) and np.mean(change) > 0:
        informative &= change >= EXCITED * float(np.mean(change))
    n_inf = int(informative.sum())
    improved = int((d[informative] > 0).sum())
    gain = 1.0 - cand.rss / base.rss if base.rss > 0 else 0.0
    return {"gain": float(gain) if math.isfinite(gain) else -math.inf, "folds": int(len(d)),
            "informative_folds": n_inf, "improved_folds": improved, "sign_p": sign_test_p(improved, n_inf),
            "fold_gain": [float(1.0 - c / b) if b > 0 else 0.0 for b, c in zip(base.fold_rss, cand.fold_rss)]}
