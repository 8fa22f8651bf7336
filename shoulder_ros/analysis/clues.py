"""The clues a physicist uses when the library does not hold the answer (DESIGN.md section 5,
steps 3-4; issue 9, deliverable 2): which channel and joint or motor carries the excess residual,
in which regime of the motion, whether it is periodic in a motor or link angle, whether it is
proportional to the command (a drive-gain error), and which spectral peaks of the residual are not
lines of the excitation. Each clue is a number in the JSON and a short sentence.

The residual analysed:

- the diagnosis mode's residual per scored channel gives the channel ratios (residual RMS / noise
  floor, the numbers the verdict uses);
- the *torque residual* carries the other clues: the inverse-dynamics residual (recorded input
  minus the input the model needs for the measured motion, N m or N) whenever the model offers that
  mode, since it is instantaneous (an effect at a reversal shows at the reversal) and in the units
  of a generalised force. It is analysed per input channel (motor) and per linear combination the
  family names (joint torques of the shoulder's differential). A model without that mode (flexible,
  electrical, user torque effects) is analysed on its diagnosis-mode residual instead, and the JSON
  says so (a position residual integrates the missing torque twice over each re-set window, so
  regimes and orders show smeared).

The family provides the signals through ``clue_signals(rec)`` (a
:class:`shoulder_ros.analysis.family.ClueSignals`); without it the recorded ``position`` /
``velocity`` channels and the input channels are used.

Clues (``score``: the share of the torque residual's sum of squares the clue accounts for, 0..1):

- regime: residual RMS inside a mask of the motion of one axis over the RMS outside, the mask's
  share of the samples, and the mask's excess energy share (SS_in - n_in ms_out) / SS (the score).
  Masks: velocity reversals (a zero crossing of a moving axis's velocity, +-``REVERSAL_S``),
  standstill (|v| below ``MOVING_FRACTION`` of the 95th percentile of |v|), high acceleration
  (top ``TOP_FRACTION`` of |a|), high speed (top ``TOP_FRACTION`` of |v|), near the joint stops
  (within ``STOP_FRACTION`` of the span from a limit: the model's limits, else the recorded range)
  and one direction (v > 0 against v < 0 at matched speeds: :func:`direction_split`);
- periodicity: least squares of the residual on [1, q, q^2, q^3, sin(2 pi q / P), cos(2 pi q / P)]
  per angle q, for P = 2 pi / k, k = 1..``MAX_ORDER`` per revolution (rotary axes), else a grid of
  periods; the order is the one explaining most beyond the cubic (a smooth position dependence
  is the position clue's; strong: that increment >= ``STRONG_SCORE``), the score what cubic and
  harmonic explain together; fitted where the axis moves, scored on all samples; only periods with at least ``MIN_CYCLES`` (2) cycles in the recorded span
  count (fewer cannot be told from a smooth position dependence: a joint that moves 60 deg shows
  12 per revolution, not 3).
  At nearly constant speed (the moving samples' |v| within ``CONSTANT_SPEED_CV``) an order k per
  revolution is the time frequency k |v| / (2 pi), and the clue says so; a time-domain sine at that
  frequency that explains as much makes the clue "ambiguous with a time frequency";
- position dependence: least squares on [1, q, q^2, q^3] per axis (a spring or a load that
  depends on the angle);
- speed law: least squares on sign(v) |v|^n, n in ``SPEED_EXPONENTS`` (Coulomb-like 0, viscous 1,
  quadratic drag 2, ...), with one coefficient per direction of motion; "one direction only" when
  one coefficient is ``DIRECTION_RATIO`` (2) x the other in size or of the other sign (the
  friction that acts one way; the speed-matched RMS ratio of the two directions is also reported
  with the regimes: a law of the speed run faster one way is no direction dependence);
- proportionality: residual = g x command per input channel (the command filtered like the
  residual: the inverse-dynamics target), gain g and R^2; in inverse dynamics also against the
  torque the model needs (a gain error is proportional to both; a disturbance the feedback
  fights shows in the command alone), the score the smaller R^2;
- spectral peaks: Welch PSD of the residual; a peak holding at least ``PEAK_SHARE`` of the
  residual's power within +-2 bins is "not an excitation line" when the commands' and the
  positions' normalised spectra hold less than ``EXCITATION_RATIO`` times that share there (a
  short-horizon residual's harmonics of the re-set rate 1 / horizon are marked and never a clue).

A clue is *strong* when the target carries excess residual (its RMS at least
``UNEXPLAINED_FACTOR`` (3) x its noise floor, the verdict's factor) and the clue passes its own
bar: a regime with an RMS ratio >= ``REGIME_RATIO`` (2) covering 1-80 % (``MAX_COVERAGE``) of the samples in at least
``MIN_EVENTS`` separate stretches with a score >= ``STRONG_SCORE``; a periodicity, position
dependence, speed law or proportionality with a score >= ``STRONG_SCORE`` (0.3); a spectral peak holding at
least ``PEAK_SHARE`` (0.2) that is not an excitation line. Strong clues are ranked by score.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Mapping, Sequence

import numpy as np
from scipy.signal import find_peaks, welch

from shoulder_ros.analysis.compare import input_channels_of, targets_of
from shoulder_ros.analysis.family import AxisSignals, ClueSignals, ModelFamily, Recording

__all__ = ["clues", "clue_lines", "clue_signals_of", "torque_residual", "regime_masks", "periodicity", "speed_law",
           "direction_split",
           "proportionality", "position_dependence", "spectral_peaks", "STRONG_SCORE", "UNEXPLAINED_FACTOR"]

UNEXPLAINED_FACTOR = 3.0  # a target below this x its floor gives no strong clue (diagnose's factor)
AT_FLOOR_FACTOR = 1.5  # diagnose's floor_factor: every diagnosis channel within it = no strong clue
STRONG_SCORE = 0.3  # share of the residual's sum of squares a strong clue accounts for
REGIME_RATIO = 2.0  # RMS inside / outside a regime mask for a strong regime clue
MIN_EVENTS = 3  # separate stretches a regime mask needs to be a strong clue
MAX_COVERAGE = 0.8  # a regime covering more of the samples is "everywhere" (the rest is the exception)
REVERSAL_S = 0.05  # half-width of the reversal mask (s)
REVERSAL_GAP_S = 0.2  # a sign change of the moving velocity within this gap is a reversal, longer is a stop
MOVING_FRACTION = 0.05  # |v| below this share of the 95th percentile of |v| is standstill
SPEED_LAW_FRACTION = 0.01  # the speed law's sign(v) is taken where |v| exceeds this share of that percentile
TOP_FRACTION = 0.10  # share of the samples of the high-acceleration and high-speed masks
STOP_FRACTION = 0.10  # share of the span from a limit that counts as "near the stop"
MAX_ORDER = 12  # harmonic orders per revolution searched
MIN_CYCLES = 2.0  # cycles of a period in the recorded span for the order to be resolvable (fewer: a smooth
#                  function of the position fits them as well)
CONSTANT_SPEED_CV = 0.15  # std/mean of |v| over the moving samples below which the speed is "constant"
PEAK_SHARE = 0.2  # share of the residual power a spectral peak must hold to be a clue
MAX_SENTENCES = 4  # clue sentences printed (the JSON has every clue)
EXCITATION_RATIO = 0.3  # an excitation holding less than this x the residual's share there: not its line


def clue_signals_of(family: ModelFamily, rec: Recording) -> ClueSignals:
    """The family's ``clue_signals(rec)``, else the recorded ``joint_states/<j>/position`` and
    ``/velocity`` channels (velocity by a central difference where not recorded) and the input
    channels as commands."""
    fn = getattr(family, "clue_signals", None)
    if fn is not None:
        return fn(rec)
    axes: dict[str, AxisSignals] = {}
    for c, x in rec.channels.items():
        parts = c.split("/")
        if len(parts) == 3 and parts[0] == "joint_states" and parts[2] == "position":
            q = np.asarray(x, float)
            vc = f"joint_states/{parts[1]}/velocity"
            v = np.asarray(rec.channels[vc], float) if vc in rec.channels else np.gradient(q, rec.dt)
            axes[parts[1]] = AxisSignals(q, v)
    cmds = {c: np.asarray(rec.channels[c], float) for c in input_channels_of(family, rec)}
    return ClueSignals(axes=axes, commands=cmds)


def torque_residual(family: ModelFamily, rec: Recording, mode: str,
                    residual: Mapping[str, np.ndarray] | None = None,
                    horizon_s: float = 0.2) -> tuple[str, dict[str, np.ndarray], dict[str, np.ndarray]]:
    """(mode analysed, residual per channel, target per channel): the inverse-dynamics residual
    when the model offers that mode, else ``residual`` (or the ``mode`` residual)."""
    modes = getattr(family, "modes", None)
    offered = tuple(modes()) if callable(modes) else ()
    use = "inverse_dynamics" if "inverse_dynamics" in offered else mode
    if use == mode and residual is not None:
        tg = targets_of(family, rec, mode)
        return use, {c: np.asarray(e, float) for c, e in residual.items()}, tg
    tg = targets_of(family, rec, use)
    pred = family.predict(rec, use, horizon_s)
    res = {c: np.where(np.isfinite(y) & np.isfinite(pred[c]), y - np.asarray(pred[c], float), np.nan)
           for c, y in tg.items()}
    return use, res, tg


# -- the individual clues ------------------------------------------------------------------------
def _runs(mask: np.ndarray) -> int:
    """Number of separate True stretches of ``mask``."""
    m = np.asarray(mask, bool).astype(np.int8)
    return int(np.count_nonzero(np.diff(m) == 1) + (1 if len(m) and m[0] else 0))


def _smooth(x: np.ndarray, n: int) -> np.ndarray:
    if n <= 1:
        return x
    k = np.ones(n) / n
    return np.convolve(np.nan_to_num(x), k, mode="same")


def regime_masks(ax: AxisSignals, dt: float) -> dict[str, np.ndarray]:
    """Boolean masks of the motion regimes of one axis (see the module docstring); ``positive`` /
    ``negative``: moving in each direction."""
    v = np.asarray(ax.velocity, float)
    n = len(v)
    av = np.abs(np.nan_to_num(v))
    p95 = float(np.percentile(av, 95)) if n else 0.0
    moving = av > MOVING_FRACTION * p95 if p95 > 0 else np.zeros(n, bool)
    out: dict[str, np.ndarray] = {"standstill": ~moving,
                                  "creeping or moving": av > SPEED_LAW_FRACTION * p95 if p95 > 0 else np.zeros(n, bool)}
    # reversals: consecutive moving samples of opposite sign separated by less than the gap
    idx = np.nonzero(moving)[0]
    rev = np.zeros(n, bool)
    if len(idx) > 1:
        s = np.sign(v[idx])
        flip = np.nonzero((s[1:] != s[:-1]) & ((idx[1:] - idx[:-1]) * dt <= REVERSAL_GAP_S))[0]
        w = max(1, int(round(REVERSAL_S / dt)))
        for j in flip:
            rev[max(0, idx[j] - w):min(n, idx[j + 1] + w + 1)] = True
    out["velocity reversals"] = rev
    acc = _smooth(np.gradient(np.nan_to_num(v), dt), max(1, int(round(0.02 / dt))))
    aa = np.abs(acc)
    out["high acceleration"] = aa >= np.percentile(aa, 100 * (1 - TOP_FRACTION)) if n else np.zeros(0, bool)
    out["high speed"] = moving & (av >= np.percentile(av, 100 * (1 - TOP_FRACTION))) if n else np.zeros(0, bool)
    q = np.asarray(ax.position, float)
    if ax.limits is not None:
        lo, hi = ax.limits
        span = hi - lo
        out["near the joint stops"] = (q <= lo + STOP_FRACTION * span) | (q >= hi - STOP_FRACTION * span)
    else:
        lo, hi = float(np.nanmin(q)), float(np.nanmax(q))
        span = hi - lo
        out["near the ends of the recorded travel"] = (q <= lo + STOP_FRACTION * span) | (q >= hi - STOP_FRACTION * span)
    out["positive"] = moving & (v > 0)
    out["negative"] = moving & (v < 0)
    return out


def _regime(e: np.ndarray, ok: np.ndarray, mask: np.ndarray) -> dict | None:
    m_in = mask & ok
    m_out = ~mask & ok
    n_in, n_out = int(m_in.sum()), int(m_out.sum())
    if n_in < 20 or n_out < 20:
        return None
    ss_in = float(np.sum(e[m_in] ** 2))
    ms_out = float(np.mean(e[m_out] ** 2))
    ss = float(np.sum(e[ok] ** 2))
    rms_in, rms_out = math.sqrt(ss_in / n_in), math.sqrt(ms_out)
    return {"rms_inside": rms_in, "rms_outside": rms_out, "ratio": rms_in / rms_out if rms_out > 0 else math.inf,
            "coverage": n_in / int(ok.sum()), "events": _runs(m_in),
            "score": max(0.0, (ss_in - n_in * ms_out) / ss) if ss > 0 else 0.0}


def direction_split(e: np.ndarray, ok: np.ndarray, ax: AxisSignals, masks: Mapping[str, np.ndarray],
                    bins: int = 5) -> dict | None:
    """The residual moving one way against the other at the same speeds: the moving samples in
    ``bins`` quantile bins of |v|; per bin the mean square of each direction; pooled over the bins
    both directions visit (10 samples each) with the bins' total counts as weights, so that a law
    of the speed (a drag) run faster one way is not read as a direction dependence. ``ratio``: RMS of
    the larger direction over the other; ``score``: the larger direction's excess over the other's
    level per bin, as a share of sum(e^2)."""
    pos, neg = masks["positive"] & ok, masks["negative"] & ok
    if pos.sum() < 20 or neg.sum() < 20:
        return None
    av = np.abs(np.asarray(ax.velocity, float))
    mv = pos | neg
    edges = np.percentile(av[mv], np.linspace(0, 100, bins + 1))
    idx = np.clip(np.digitize(av, edges[1:-1]), 0, bins - 1)
    rows = []
    for b in range(bins):
        ib = idx == b
        p_, n_ = pos & ib, neg & ib
        if p_.sum() >= 10 and n_.sum() >= 10:
            rows.append((int(p_.sum()), int(n_.sum()), float(np.mean(e[p_] ** 2)), float(np.mean(e[n_] ** 2)),
                         p_, n_))
    if not rows:
        return None
    w = np.array([r[0] + r[1] for r in rows], float)
    ms_p = float(np.sum(w * [r[2] for r in rows]) / w.sum())
    ms_n = float(np.sum(w * [r[3] for r in rows]) / w.sum())
    which = "positive" if ms_p >= ms_n else "negative"
    hi, lo = (ms_p, ms_n) if which == "positive" else (ms_n, ms_p)
    ss = float(np.sum(e[ok] ** 2))
    i_hi, i_lo = (0, 1) if which == "positive" else (1, 0)
    excess = sum(r[i_hi] * max(0.0, r[2 + i_hi] - r[2 + i_lo]) for r in rows)
    m_hi = np.zeros(len(e), bool)
    for r in rows:
        m_hi |= r[4 + i_hi]
    return {"regime": f"one direction ({which} velocity)", "direction": which,
            "ratio": math.sqrt(hi / lo) if lo > 0 else math.inf, "rms_inside": math.sqrt(hi), "rms_outside": math.sqrt(lo),
            "coverage": float(m_hi.sum() / ok.sum()), "events": _runs(m_hi), "score": excess / ss if ss > 0 else 0.0,
            "speed_bins": len(rows)}


SPEED_EXPONENTS = (0.0, 0.5, 1.0, 2.0, 3.0)  # powers of |v| the speed law tries
_LAW_NAMES = {0.0: "sign(v) (Coulomb-like)", 0.5: "sign(v) |v|^0.5", 1.0: "v (viscous-like)",
              2.0: "v |v| (quadratic drag)", 3.0: "v^3"}
DIRECTION_RATIO = 2.0  # one direction's speed-law coefficient over the other's for "one direction only"


def speed_law(e: np.ndarray, ok: np.ndarray, ax: AxisSignals, moving: np.ndarray) -> dict | None:
    """The residual as a power law of one axis's velocity: least squares of ``e`` on
    sign(v) |v|^n (zero where the axis stands still), n in ``SPEED_EXPONENTS``, alone
    (``symmetric``) and split by direction (one coefficient for v > 0, one for v < 0). The exponent
    kept is the one whose split fit explains most; ``score`` is that fit's explained share;
    ``one_direction`` when one direction's coefficient is at least ``DIRECTION_RATIO`` x the
    other's in size (or of the other sign)."""
    v = np.nan_to_num(np.asarray(ax.velocity, float))
    sel = ok & np.isfinite(v)
    if sel.sum() < 50 or (moving & sel).sum() < 20:
        return None
    y = e[sel]
    ss = float(y @ y)
    if ss <= 0:
        return None
    vs = v[sel]
    mv = moving[sel]
    pos, neg = (vs > 0) & mv, (vs < 0) & mv
    best = None
    for n in SPEED_EXPONENTS:
        r = np.where(mv, np.sign(vs) * np.abs(vs) ** n, 0.0)
        rr = float(r @ r)
        if rr <= 0:
            continue
        c = float(r @ y) / rr
        sym = 1.0 - float((y - c * r) @ (y - c * r)) / ss
        X = np.column_stack([r * pos, r * neg])
        G = X.T @ X
        if np.linalg.matrix_rank(G) < 2:
            continue
        cs = np.linalg.solve(G, X.T @ y)
        res = y - X @ cs
        split = 1.0 - float(res @ res) / ss
        row = {"exponent": n, "law": _LAW_NAMES.get(n, f"sign(v) |v|^{n:g}"), "symmetric_score": sym,
               "coefficient": c, "score": split, "coefficient_positive": float(cs[0]),
               "coefficient_negative": float(cs[1])}
        if best is None or split > best["score"]:
            best = row
    if best is None:
        return None
    cp, cn = best["coefficient_positive"], best["coefficient_negative"]
    big, small = (cp, cn) if abs(cp) >= abs(cn) else (cn, cp)
    best["one_direction"] = bool(abs(big) >= DIRECTION_RATIO * abs(small) or big * small < 0)
    best["direction"] = ("positive" if abs(cp) >= abs(cn) else "negative") if best["one_direction"] else "both"
    return best


def _lstsq_explained(e: np.ndarray, base: np.ndarray, extra: np.ndarray | None) -> tuple[float, np.ndarray]:
    """(share of sum(e^2) explained by the columns ``extra`` beyond those of ``base`` in a joint least
    squares fit, the coefficients of ``extra``): the projection of the base fit's residual on
    ``extra`` made orthogonal to ``base`` (normal equations of a few columns: fast)."""
    ss = float(e @ e)
    if ss <= 0:
        return 0.0, np.zeros(0 if extra is None else extra.shape[1])
    G = base.T @ base
    r0 = e - base @ np.linalg.solve(G, base.T @ e)
    if extra is None:
        return 1.0 - float(r0 @ r0) / ss, np.zeros(0)
    Z = extra - base @ np.linalg.solve(G, base.T @ extra)
    try:
        c = np.linalg.solve(Z.T @ Z, Z.T @ r0)
    except np.linalg.LinAlgError:
        return 0.0, np.zeros(extra.shape[1])
    return float(r0 @ (Z @ c)) / ss, c


def _fit_share(X: np.ndarray, y: np.ndarray, fit: np.ndarray, ss: float) -> tuple[float, np.ndarray]:
    """(share of ``ss`` that X c explains on every row, c) with c the least squares fit on the rows
    ``fit`` (normal equations of a few columns)."""
    Xf = X[fit]
    try:
        c = np.linalg.solve(Xf.T @ Xf, Xf.T @ y[fit])
    except np.linalg.LinAlgError:
        c = np.linalg.lstsq(Xf, y[fit], rcond=None)[0]
    r = y - X @ c
    return (1.0 - float(r @ r) / ss if ss > 0 else 0.0), c


def _cubic(x: np.ndarray, center: float, half: float) -> np.ndarray:
    xc = (x - center) / half
    return np.column_stack([np.ones_like(xc), xc, xc ** 2, xc ** 3])


def periodicity(e: np.ndarray, ok: np.ndarray, ax: AxisSignals, t: np.ndarray,
                moving: np.ndarray | None = None) -> dict | None:
    """The period in the axis's position that explains most of ``e`` beyond a cubic in the position
    (see the module docstring): ``order`` per revolution (rotary) or ``period``, ``score``,
    ``amplitude`` (of the harmonic, residual units), ``cycles`` in the span, the ``orders`` table,
    and the constant-speed guard. Fitted on the samples where the axis moves (``moving``: where it
    sweeps the angle; a hold at a few angles is fitted by any smooth function), scored on all."""
    q = np.asarray(ax.position, float)
    sel = ok & np.isfinite(q)
    fit = sel & (moving if moving is not None else True)
    if fit.sum() < 50:
        return None
    x, y = q[sel], e[sel]
    fx = fit[sel]
    span = float(np.ptp(x[fx]))
    if span <= 0:
        return None
    ss = float(y @ y)
    base = _cubic(x, float(np.mean(x[fx])), 0.5 * span)  # a smooth function of q is not a period
    s0, _ = _fit_share(base, y, fx, ss)
    if ax.rotary:
        periods = [(k, 2 * math.pi / k) for k in range(1, MAX_ORDER + 1)]
    else:
        periods = [(None, float(p)) for p in np.geomspace(span / MIN_CYCLES, span / 200.0, 160)]
    rows = []
    for k, per in periods:
        ph = 2 * math.pi * x / per
        s1, c = _fit_share(np.column_stack([base, np.sin(ph), np.cos(ph)]), y, fx, ss)
        rows.append({"order": k, "period": per, "cycles": span / per, "beyond_smooth": max(0.0, s1 - s0),
                     "score": max(0.0, s1), "amplitude": float(math.hypot(c[-2], c[-1]))})
    resolvable = [r for r in rows if r["cycles"] >= MIN_CYCLES]
    if not resolvable:
        return {"score": 0.0, "beyond_smooth": 0.0, "resolvable": False, "span": span, "orders": rows}
    best = max(resolvable, key=lambda r: r["beyond_smooth"])
    # two periods whose phases drift apart by one cycle over the span cannot be told apart: the
    # resolution is one cycle per span (2 pi / span in orders per revolution)
    out = {**best, "resolvable": True, "span": span,
           "resolution": (2 * math.pi / span) if ax.rotary else best["period"] ** 2 / span,
           "orders": [{"order": r["order"], "period": r["period"], "cycles": r["cycles"],
                       "beyond_smooth": r["beyond_smooth"]} for r in rows] if ax.rotary else []}
    # constant speed: the order is a time frequency too
    av = np.abs(np.asarray(ax.velocity, float)[sel])[fx]
    cv = float(np.std(av) / np.mean(av)) if len(av) > 10 and np.mean(av) > 0 else math.inf
    f_eq = float(np.mean(av)) / best["period"] if len(av) > 10 else math.nan
    out["speed_cv"] = cv
    out["equivalent_hz"] = f_eq
    out["constant_speed"] = bool(cv < CONSTANT_SPEED_CV)
    out["time_score"] = math.nan
    if math.isfinite(f_eq) and f_eq > 0:
        ph = 2 * math.pi * f_eq * np.asarray(t, float)[sel]
        s1, _ = _fit_share(np.column_stack([base, np.sin(ph), np.cos(ph)]), y, fx, ss)
        out["time_score"] = max(0.0, s1 - s0)
    out["ambiguous_with_time"] = bool(out["constant_speed"] or (math.isfinite(out["time_score"]) and
                                                                out["time_score"] >= 0.8 * best["beyond_smooth"]))
    return out


def position_dependence(e: np.ndarray, ok: np.ndarray, ax: AxisSignals,
                        moving: np.ndarray | None = None) -> dict | None:
    """Share of ``e`` a cubic in the axis position explains (fitted where the axis moves, scored on
    all samples, like :func:`periodicity`), and the slope of a straight line (residual per unit
    position: a spring stiffness with its sign)."""
    q = np.asarray(ax.position, float)
    sel = ok & np.isfinite(q)
    fit = sel & (moving if moving is not None else True)
    if fit.sum() < 50 or np.ptp(q[fit]) <= 0:
        return None
    x, y = q[sel], e[sel]
    fx = fit[sel]
    ss = float(y @ y)
    X = _cubic(x, float(np.mean(x[fx])), 1.0)
    score, c = _fit_share(X, y, fx, ss)
    _, lin = _fit_share(X[:, :2], y, fx, ss)
    return {"score": max(0.0, score), "slope": float(lin[1]), "coefficients": [float(v) for v in c]}


def _through_origin(e: np.ndarray, u: np.ndarray, sel: np.ndarray) -> tuple[float, float]:
    uu = float(u[sel] @ u[sel])
    ss = float(e[sel] @ e[sel])
    if uu <= 0 or ss <= 0:
        return 0.0, 0.0
    g = float(e[sel] @ u[sel]) / uu
    r = e[sel] - g * u[sel]
    return g, 1.0 - float(r @ r) / ss


def proportionality(e: np.ndarray, ok: np.ndarray, u: np.ndarray, predicted: np.ndarray | None = None) -> dict | None:
    """Residual = g x command (no intercept): gain g and R^2 = 1 - SS(e - g u) / SS(e).

    ``predicted``: the input the model needs (inverse dynamics). A drive delivering k x the command
    leaves e = (1 - k) u = ((1 - k) / k) x predicted, proportional to both; a disturbance the
    feedback fights leaves e ~ u too wherever the model needs little torque, but not ~ predicted.
    The score is then the smaller of the two R^2 (``r2_predicted`` the second)."""
    u = np.asarray(u, float)
    sel = ok & np.isfinite(u)
    if sel.sum() < 50:
        return None
    g, r2 = _through_origin(e, u, sel)
    out = {"gain": g, "r2": r2, "score": max(0.0, r2)}
    if predicted is not None:
        p = np.asarray(predicted, float)
        sp = sel & np.isfinite(p)
        gp, r2p = _through_origin(e, p, sp)
        out.update(gain_predicted=gp, r2_predicted=r2p, score=max(0.0, min(r2, r2p)))
    return out


def _psd(x: np.ndarray, dt: float, nper: int) -> tuple[np.ndarray, np.ndarray]:
    x = np.nan_to_num(np.asarray(x, float) - np.nanmean(x), nan=0.0)
    return welch(x, fs=1.0 / dt, nperseg=nper)


def spectral_peaks(e: np.ndarray, dt: float, excitation: Mapping[str, np.ndarray], n_peaks: int = 5,
                   reset_hz: float | None = None) -> list[dict]:
    """The residual's largest spectral peaks with their share of its power (+-2 bins) and the
    largest share any excitation signal has there; ``excitation_line`` when that is at least
    ``EXCITATION_RATIO`` x the residual's share. Frequencies below two cycles per record are left
    out (the mean and drift). ``reset_hz``: the re-set rate of a short-horizon residual, whose
    harmonics every such residual carries (``reset_line``: within 1.5 bins of one)."""
    n = len(e)
    if n < 256:
        return []
    nper = int(min(n, max(256, 2 ** int(np.log2(max(n // 8, 2))))))
    f, p = _psd(e, dt, nper)
    tot = float(p.sum())
    if tot <= 0:
        return []
    exc = []
    for x in excitation.values():
        _, px = _psd(x, dt, nper)
        s = float(px.sum())
        if s > 0:
            exc.append(px / s)
    f_min = 2.0 / (n * dt)
    pk, _ = find_peaks(p, prominence=0.05 * float(p.max()))
    pk = [i for i in pk if f[i] >= f_min]
    pk = sorted(pk, key=lambda i: -p[i])[:n_peaks]
    out = []
    x = np.nan_to_num(np.asarray(e, float) - np.nanmean(e), nan=0.0)
    tt = np.arange(n) * dt
    df = float(f[1] - f[0]) if len(f) > 1 else 0.0
    for i in pk:
        band = slice(max(0, i - 2), i + 3)
        share = float(p[band].sum()) / tot
        ex = max((float(px[band].sum()) for px in exc), default=0.0)
        # the line's frequency to a fraction of the Welch bin: the full record's periodogram near it
        fz = np.linspace(max(f[i] - df, 0.0), f[i] + df, 41)
        amp = np.abs(np.exp(-2j * np.pi * np.outer(fz, tt)) @ x) * 2.0 / n
        k = int(np.argmax(amp))
        reset = bool(reset_hz and reset_hz > 0 and
                     abs(fz[k] - reset_hz * round(fz[k] / reset_hz)) <= 1.5 * df and round(fz[k] / reset_hz) >= 1)
        out.append({"freq_hz": float(fz[k]), "amplitude": float(amp[k]), "share": share, "excitation_share": ex,
                    "excitation_line": bool(ex >= EXCITATION_RATIO * share), "reset_line": reset, "score": share})
    return out


# -- assembly ------------------------------------------------------------------------------------
def _short(ch: str) -> str:
    parts = ch.split("/")
    return "/".join(parts[-2:]) if len(parts) >= 2 else ch


def _target_label(ch: str, effort_word: str = "effort") -> str:
    parts = ch.split("/")
    if len(parts) == 4 and parts[0] == "motor_driver":
        return f"{parts[2]} {effort_word if parts[3] == 'effort' else parts[3]}"
    return _short(ch)


def _fmt(x: float, d: int = 2) -> str:
    if x is None or not math.isfinite(x):
        return "-"
    return f"{x:.{d}g}" if abs(x) < 10 ** d else f"{x:.0f}"


@dataclass
class _Target:
    name: str
    e: np.ndarray
    floor: float
    command: np.ndarray | None
    torque_mode: bool = False  # the residual is the inverse-dynamics one: command - residual is what the model needs


def clues(family: ModelFamily, rec: Recording, mode: str, residual: Mapping[str, np.ndarray] | None = None,
          floors: Mapping[str, float] | None = None, horizon_s: float = 0.2) -> dict[str, Any]:
    """Every clue of the model's residual on ``rec`` (see the module docstring), as plain data.

    ``mode``: the diagnosis mode; ``residual``: its residual per channel (computed when None);
    ``floors``: its noise floor per channel (``family.noise_floor`` when None).
    Keys: ``mode``, ``channels`` (the diagnosis mode's per-channel residual RMS, floor and ratio,
    largest ratio first), ``analysed`` (the torque residual's mode and note), ``targets`` (each
    torque-residual channel or combination with its clues), ``strong`` (the strong clues ranked by
    score, each with its ``sentence``), ``main`` (the best strong clue of the target with the
    largest ratio to its floor: the channel that carries the excess, then what it looks like; None
    without a strong clue), ``sentences`` (the lines to print), ``criteria``."""
    if residual is None:
        tg = targets_of(family, rec, mode)
        pred = family.predict(rec, mode, horizon_s)
        residual = {c: np.where(np.isfinite(y) & np.isfinite(pred[c]), y - pred[c], np.nan) for c, y in tg.items()}
    chans = []
    for c, e in residual.items():
        e = np.asarray(e, float)
        rms = float(np.sqrt(np.nanmean(e ** 2))) if np.isfinite(e).any() else math.nan
        fl = float(floors[c]) if floors is not None and c in floors else _floor(family, rec, c)
        chans.append({"channel": c, "rms": rms, "noise_floor": fl,
                      "ratio": rms / fl if fl and fl > 0 and math.isfinite(fl) else math.nan})
    chans.sort(key=lambda d: -(d["ratio"] if math.isfinite(d["ratio"]) else -1.0))
    used, tres, ttg = torque_residual(family, rec, mode, residual if mode else None, horizon_s)
    sig = clue_signals_of(family, rec)
    note = ("inverse-dynamics torque residual (recorded input minus the input the model needs for the measured "
            "motion)" if used == "inverse_dynamics" else
            f"{used} residual (the model offers no inverse-dynamics mode: regimes and orders show smeared over "
            f"each re-set window)")
    targets: list[_Target] = []
    is_input = set(input_channels_of(family, rec))
    word = "torque" if getattr(family, "kind", "") == "shoulder" else "effort"
    for c, e in tres.items():
        fl = _floor(family, rec, c)
        cmd = None
        if c in is_input:  # the command as the residual sees it: the (filtered) target of the input channel
            cmd = np.asarray(ttg[c], float) if used == "inverse_dynamics" else np.asarray(rec.channels[c], float)
        targets.append(_Target(_target_label(c, word), np.asarray(e, float), fl, cmd, used == "inverse_dynamics"))
    for label, weights in (sig.combinations or {}).items():
        if not all(c in tres for c in weights):
            continue
        e = sum(w * tres[c] for c, w in weights.items())
        fl2 = [(w * _floor(family, rec, c)) ** 2 for c, w in weights.items()]
        cmd = None
        if all(t.command is not None for t in targets if t.name in {_target_label(c, word) for c in weights}):
            cmds = {_target_label(c, word): w for c, w in weights.items()}
            cmd = sum(w * next(t.command for t in targets if t.name == nm) for nm, w in cmds.items())
        targets.append(_Target(label, np.asarray(e, float), math.sqrt(sum(fl2)) if all(map(math.isfinite, fl2))
                               else math.nan, cmd, used == "inverse_dynamics"))
    excitation = {**{f"command {k}": v for k, v in sig.commands.items()},
                  **{f"{a} position": ax.position for a, ax in sig.axes.items()}}
    masks = {a: regime_masks(ax, rec.dt) for a, ax in sig.axes.items()}
    out_t, strong = [], []
    for tg_ in targets:
        d = _analyse(tg_, sig, masks, rec, excitation, 1.0 / horizon_s if used == "short_horizon" else None)
        out_t.append(d)
        strong.extend(d.pop("_strong"))
    sentences = []
    top = chans[0] if chans else None
    if top is not None and math.isfinite(top["ratio"]):
        sentences.append("residual / noise floor: " + ", ".join(f"{_short(c['channel'])} {_fmt(c['ratio'])}x"
                                                               for c in chans if math.isfinite(c["ratio"])))
    carriers = sorted([t for t in out_t if math.isfinite(t["ratio"])], key=lambda t: -t["ratio"])
    if carriers:
        sentences.append(f"{used.replace('_', ' ')} residual / floor: "
                         + ", ".join(f"{t['target']} {_fmt(t['ratio'])}x" for t in carriers))
    ratio_of = {t["target"]: t["ratio"] for t in carriers}
    # a model at its noise floor in the diagnosis's own mode gives no strong clue from another
    # residual: the inverse-dynamics torque of differentiated encoders carries the derivative
    # filter's bias at speed (a nominal live bag: 1.0-1.2x in the diagnosis, 19-21x in torque)
    at_floor = (used != mode and bool(chans) and all(math.isfinite(c["ratio"]) for c in chans)
                and max(c["ratio"] for c in chans) <= AT_FLOOR_FACTOR)
    suppressed = strong if at_floor else []
    if at_floor:
        strong = []
        sentences.append(f"the {mode.replace('_', ' ')} residual is within {AT_FLOOR_FACTOR:g}x its noise floor on "
                         f"every channel: the {used.replace('_', ' ')} residual's excess is not evidence of a "
                         f"missing effect here (encoder differentiation, filter bias)")
    strong.sort(key=lambda s: -s["score"])
    for s in strong:
        s["target_ratio"] = ratio_of.get(s["target"], math.nan)
    # the main clue: the best clue of the target that carries the largest excess (ratio to its floor)
    main = next((s for t in carriers for s in strong if s["target"] == t["target"]), None)
    shown: set[tuple] = set()
    for t in carriers:  # each target's best clue, the largest excess first, a clue said once
        best = next((s for s in strong if s["target"] == t["target"]), None)
        if best is None:
            continue
        key = (best["kind"], best.get("axis"), best.get("regime"), best.get("order"))
        if key in shown:
            continue
        shown.add(key)
        sentences.append(best["sentence"])
        if len(shown) >= MAX_SENTENCES:
            break
    if not strong:
        above = [t for t in carriers if t["ratio"] >= UNEXPLAINED_FACTOR]
        sentences.append("no strong clue" + ("" if above else
                                             f" (no {used.replace('_', ' ')} residual is {UNEXPLAINED_FACTOR:g}x "
                                             f"its floor: nothing stands out of the noise)"))
    return {"mode": mode, "channels": chans, "analysed": {"mode": used, "note": note}, "targets": out_t,
            "strong": strong, "main": main, "sentences": sentences, "suppressed_at_floor": suppressed,
            "criteria": {"unexplained_factor": UNEXPLAINED_FACTOR, "strong_score": STRONG_SCORE,
                         "regime_ratio": REGIME_RATIO, "min_events": MIN_EVENTS, "min_cycles": MIN_CYCLES,
                         "peak_share": PEAK_SHARE, "excitation_ratio": EXCITATION_RATIO,
                         "score": "share of the residual's sum of squares the clue accounts for"}}


def _floor(family: ModelFamily, rec: Recording, channel: str) -> float:
    try:
        return float(family.noise_floor(rec, channel))
    except Exception:  # noqa: BLE001 - a family may not know a floor for some channel
        return math.nan


def _analyse(tg: _Target, sig: ClueSignals, masks: Mapping[str, Mapping[str, np.ndarray]], rec: Recording,
             excitation: Mapping[str, np.ndarray], reset_hz: float | None = None) -> dict:
    e = np.nan_to_num(tg.e, nan=0.0)
    ok = np.isfinite(tg.e)
    rms = float(np.sqrt(np.mean(tg.e[ok] ** 2))) if ok.any() else math.nan
    ratio = rms / tg.floor if tg.floor and math.isfinite(tg.floor) and tg.floor > 0 else math.nan
    above = math.isfinite(ratio) and ratio >= UNEXPLAINED_FACTOR
    head = f"{tg.name}: {_fmt(ratio)}x floor"
    strong: list[dict] = []
    regimes, laws = [], []
    for a, ms in masks.items():
        for name, m in ms.items():
            if name in ("positive", "negative", "creeping or moving"):
                continue
            r = _regime(e, ok, m)
            if r is None:
                continue
            r.update(axis=a, regime=name)
            regimes.append(r)
            if above and r["ratio"] >= REGIME_RATIO and 0.01 <= r["coverage"] <= MAX_COVERAGE and r["events"] >= MIN_EVENTS \
                    and r["score"] >= STRONG_SCORE:
                strong.append({"kind": "regime", "target": tg.name, "axis": a, "regime": name, "score": r["score"],
                               "ratio": r["ratio"], "coverage": r["coverage"],
                               "sentence": f"{head}; residual {_fmt(r['ratio'])}x larger at {a} {name} "
                                           f"({100 * r['coverage']:.0f} % of samples, {100 * r['score']:.0f} % of "
                                           f"its square sum in excess)"})
        r = direction_split(e, ok, sig.axes[a], ms)
        if r is not None:
            r["axis"] = a
            regimes.append(r)
        law = speed_law(e, ok, sig.axes[a], ms["creeping or moving"])
        if law is not None:
            law["axis"] = a
            laws.append(law)
            if above and law["score"] >= STRONG_SCORE:
                if law["one_direction"]:
                    what = (f"residual ~ {law['law']} of {a} velocity, {law['direction']} direction only "
                            f"(coefficients {_fmt(law['coefficient_positive'], 3)} for v > 0, "
                            f"{_fmt(law['coefficient_negative'], 3)} for v < 0)")
                else:
                    what = f"residual ~ {law['law']} of {a} velocity (coefficient {_fmt(law['coefficient'], 3)})"
                strong.append({"kind": "speed_law", "target": tg.name, "axis": a, "exponent": law["exponent"],
                               "one_direction": law["one_direction"], "direction": law["direction"],
                               "coefficient": law["coefficient"], "coefficient_positive": law["coefficient_positive"],
                               "coefficient_negative": law["coefficient_negative"], "score": law["score"],
                               "sentence": f"{head}; {what} explains {100 * law['score']:.0f} %"})
    regimes.sort(key=lambda r: -r["score"])
    per = []
    for a, ax in sig.axes.items():
        p = periodicity(e, ok, ax, rec.t, ~masks[a]["standstill"])
        if p is None:
            continue
        p["axis"] = a
        per.append(p)
        if above and p.get("resolvable") and p["beyond_smooth"] >= STRONG_SCORE:
            what = (f"{p['order']} (+-{p['resolution'] / 2:.1g}) per {a} revolution" if p.get("order") else
                    f"a period of {_fmt(p['period'], 3)} (+-{_fmt(p['resolution'] / 2, 2)}) in {a} position")
            guard = ""
            if p["constant_speed"]:
                guard = (f" (nearly constant speed: the same as {_fmt(p['equivalent_hz'], 3)} Hz in time; an "
                         f"excitation at that frequency would look the same)")
            elif p["ambiguous_with_time"]:
                guard = f" (a sine at {_fmt(p['equivalent_hz'], 3)} Hz in time explains {100 * p['time_score']:.0f} % too)"
            strong.append({"kind": "periodicity", "target": tg.name, "axis": a, "order": p.get("order"),
                           "period": p["period"], "score": p["score"], "cycles": p["cycles"],
                           "resolution": p["resolution"],
                           "amplitude": p["amplitude"], "ambiguous_with_time": p["ambiguous_with_time"],
                           "constant_speed": p["constant_speed"], "equivalent_hz": p["equivalent_hz"],
                           "beyond_smooth": p["beyond_smooth"],
                           "sentence": f"{head}; {what} explains {100 * p['beyond_smooth']:.0f} % beyond a smooth "
                                       f"function of {a} ({100 * p['score']:.0f} % with it; amplitude "
                                       f"{_fmt(p['amplitude'], 3)}, {p['cycles']:.1f} cycles recorded)" + guard})
    per.sort(key=lambda p: -p["score"])
    posd = []
    for a, ax in sig.axes.items():
        p = position_dependence(e, ok, ax, ~masks[a]["standstill"])
        if p is None:
            continue
        p["axis"] = a
        posd.append(p)
    posd.sort(key=lambda p: -p["score"])
    if posd and above and posd[0]["score"] >= STRONG_SCORE:
        p = posd[0]
        strong.append({"kind": "position", "target": tg.name, "axis": p["axis"], "score": p["score"],
                       "slope": p["slope"],
                       "sentence": f"{head}; a smooth function of {p['axis']} position (cubic) explains "
                                   f"{100 * p['score']:.0f} % (slope {_fmt(p['slope'], 3)} per unit position: "
                                   f"a spring or an angle-dependent load)"})
    prop = None
    if tg.command is not None:
        prop = proportionality(e, ok, tg.command, tg.command - tg.e if tg.torque_mode else None)
        if prop is not None and above and prop["score"] >= STRONG_SCORE:
            strong.append({"kind": "proportionality", "target": tg.name, "score": prop["score"], "gain": prop["gain"],
                           "r2": prop["r2"], "r2_predicted": prop.get("r2_predicted"),
                           "sentence": f"{head}; residual = {prop['gain']:.3f} x command (R^2 {prop['r2']:.2f}"
                                       + (f", {prop['r2_predicted']:.2f} against the model's torque"
                                          if prop.get("r2_predicted") is not None else "")
                                       + "): a drive-gain (torque-constant) error clue"})
    peaks = spectral_peaks(e, rec.dt, excitation, reset_hz=reset_hz)
    for pk in peaks:
        if above and pk["share"] >= PEAK_SHARE and not pk["excitation_line"] and not pk["reset_line"]:
            strong.append({"kind": "spectral", "target": tg.name, "freq_hz": pk["freq_hz"], "score": pk["share"],
                           "amplitude": pk["amplitude"], "excitation_share": pk["excitation_share"],
                           "sentence": f"{head}; spectral peak at {_fmt(pk['freq_hz'], 3)} Hz (amplitude "
                                       f"{_fmt(pk['amplitude'], 3)}) holds {100 * pk['share']:.0f} % of the residual "
                                       f"power, not a line of the command or the motion"})
    return {"target": tg.name, "rms": rms, "noise_floor": tg.floor, "ratio": ratio, "above_floor": above,
            "regimes": regimes[:8], "speed_law": sorted(laws, key=lambda x: -x["score"]), "periodicity": [{k: v for k, v in p.items() if k != "orders"} for p in per],
            "orders": {p["axis"]: p.get("orders", []) for p in per}, "position": posd,
            "proportionality": prop, "spectral_peaks": peaks, "_strong": strong}


def clue_lines(c: Mapping[str, Any], indent: str = "  ") -> list[str]:
    """The clue sentences of :func:`clues` as terminal lines."""
    return [f"{indent}{s}" for s in c.get("sentences", [])]
