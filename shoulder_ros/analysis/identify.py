"""Fitting the parameters of an effect set to a recording: bounded least squares, confidence
intervals, effective sample size and BIC.

Residual vector: for every scored channel c of the mode, (target_c - predicted_c) / std(target_c)
on the scored samples (finite target and finite initial prediction, every ``stride``-th sample).
Each free parameter is mapped to u in [0, 1] (linearly between its bounds, or in log space when
``ParamSpec.log_scale``) and ``scipy.optimize.least_squares`` (trf, 2-point finite-difference
Jacobian, small ``max_nfev``) solves the bounded problem, so a fit costs a few dozen predictions.

Confidence intervals: the least-squares one, cov = s^2 (J^T J)^-1 (N / N_eff), with J the Jacobian
in physical units, s^2 = RSS / (N - k) and N_eff the effective sample size of the residual
(metrics.effective_sample_size); 95 % interval = value +- 1.96 sqrt(cov_ii), (J^T J)^-1 taken of the
column-normalised Jacobian (a cable stiffness in N beside a payload in kg: columns 1e8 apart, and
the pseudo-inverse of the unscaled product read the stiffness' variance as 0, the interval
3.0255e5 .. 3.0255e5 N while it was 0.9 % off). It assumes the residual is noise: a model bias at
the floor's level, correlated over seconds, makes it too narrow. So each parameter is also
re-estimated on the ``N_FOLDS`` blocked cross-validation folds (significance.fold_estimates_u: one
Gauss-Newton step leaving out a contiguous time fold and a guard band) and the delete-a-group
jackknife half-width t_{0.975, g-1} sqrt((g-1)/g sum_i (theta_i - mean)^2) is formed over the g
folds; the reported interval (``ci_low``, ``ci_high``) is value +- the wider of the two half-widths
(both are kept: ``ci_ls``, ``ci_jackknife``, ``ci_source``). The trust region of the diagnosis'
held-out step and its identifiability rule use the least-squares half-width (``ls_half_width``).
BIC = N_eff ln(RSS / N) + k ln(N_eff) (k = number of free parameters).
"""
from __future__ import annotations

import math
import sys
import time
from dataclasses import dataclass, field
from typing import Callable, Mapping, Sequence

import numpy as np
from scipy.optimize import least_squares, minimize_scalar
from scipy.stats import t as t_dist, wilcoxon

from shoulder_ros.analysis.family import EffectValues, ModelFamily, ParamSpec, Recording
from shoulder_ros.analysis.metrics import effective_sample_size
from shoulder_ros.analysis.parallel import limit_blas
from shoulder_ros.analysis.data_check import unscored_mask
from shoulder_ros.analysis.significance import N_FOLDS, fold_estimates_u, fold_ids, jackknife_half_width

__all__ = ["Scorer", "ParamEstimate", "FitResult", "fit_effects", "free_parameters", "held_fixed", "fit_overrides",
           "bic", "screen_parameter", "linear_screen", "projected_condition",
           "refine_screened", "fold_layout", "SCREEN_GRID_U", "SCREEN_FACTORS"]

Z95 = 1.959963984540054


def targets_of(family: ModelFamily, rec: Recording, mode: str) -> dict[str, np.ndarray]:
    """The measured signals scored in ``mode``: ``family.targets`` if the family defines it (an
    optional extension, e.g. parallel-filtered force), else the recorded channels."""
    chans = family.output_channels(rec, mode)
    fn = getattr(family, "targets", None)
    tg = fn(rec, mode) if fn is not None else {}
    out = {c: np.asarray(tg[c] if c in tg else rec.channels[c], dtype=float) for c in chans}
    hole = unscored_mask(rec)  # measurement rows the bag reader interpolated on a known input
    if hole is not None:
        out = {c: np.where(hole, np.nan, v) for c, v in out.items()}  # NaN: not scored (Scorer, compare)
    return out


class Scorer:
    """Residual vector of a family on a recording in one mode (fixed scored-sample mask)."""

    def __init__(self, family: ModelFamily, rec: Recording, mode: str, horizon_s: float = 0.2,
                 stride: int = 1) -> None:
        limit_blas()  # small linear algebra in many processes: one BLAS thread each (parallel.py)
        self.rec, self.mode, self.horizon_s = rec, mode, horizon_s
        self.targets = targets_of(family, rec, mode)
        if not self.targets:
            raise ValueError(f"no scored channel of mode {mode!r} in {rec.source or 'the recording'}")
        self.channels = list(self.targets)
        pred = family.predict(rec, mode, horizon_s)
        n = len(rec)
        keep = np.zeros(n, dtype=bool)
        keep[:: max(1, int(stride))] = True
        self.masks = {c: keep & np.isfinite(self.targets[c]) & np.isfinite(pred[c]) for c in self.channels}
        self.scales = {}
        for c in self.channels:
            sd = float(np.std(self.targets[c][self.masks[c]]))
            self.scales[c] = sd if sd > 0 else 1.0
        self.n = int(sum(m.sum() for m in self.masks.values()))
        # block (``horizon_s`` of time) of every element of the residual vector: in short_horizon
        # the prediction windows (re-set every horizon_s from sample 0), elsewhere contiguous time
        # blocks; the unit of the block-consistency test
        h = max(1, int(round(horizon_s / rec.dt))) if rec.dt > 0 else max(1, n)
        self.horizon_samples = h
        sample_block = np.arange(n) // h
        self.blocks = np.concatenate([sample_block[self.masks[c]] for c in self.channels])
        # sample index (time order) of every element of the residual vector, and each channel's
        # slice of it (for the blocked cross-validation and the per-channel checks)
        self.sample_index = np.concatenate([np.nonzero(self.masks[c])[0] for c in self.channels])
        bounds = np.cumsum([0] + [int(self.masks[c].sum()) for c in self.channels])
        self.slices = {c: slice(int(a), int(b)) for c, a, b in zip(self.channels, bounds[:-1], bounds[1:])}
        if self.n == 0:
            raise ValueError(f"no finite sample to score in mode {mode!r} of {rec.source or 'the recording'} "
                             f"(channels {', '.join(self.channels)})")
        self.evaluations = 0  # residuals asked for
        self.simulations = 0  # of which predicted (the others repeated a recent parameter set)
        self._recent: dict[str, np.ndarray] = {}

    # residuals kept by parameter set: a screening's best point is where the refinement and the
    # local fit start, and it is asked for again there
    RECENT = 4

    @staticmethod
    def _param_key(family: ModelFamily) -> str | None:
        """The family's effect values and options, exactly (repr of floats round-trips), or None
        when they are not plain mappings. The families one Scorer sees are the one it was built
        for with other effect values (``with_effects``), so these identify the prediction."""
        try:
            eff = family.effects()
            opts = getattr(family, "options", None)
            return repr((type(family).__qualname__, sorted((k, sorted(v.items())) for k, v in eff.items()),
                         sorted(opts.items()) if isinstance(opts, Mapping) else opts))
        except Exception:  # noqa: BLE001 - an unusual family: no memo
            return None

    def channel_rss(self, r: np.ndarray) -> dict[str, float]:
        """Sum of squares of a residual vector per scored channel."""
        return {c: float(r[s] @ r[s]) for c, s in self.slices.items()}

    def block_consistency(self, r_base: np.ndarray, r_new: np.ndarray) -> tuple[float, float, int]:
        """Is the improvement r_base -> r_new consistent over the blocks? Per block, the reduction
        of the sum of squares d_b; returns (t, p_rank, n_blocks): t = mean(d) / (sd(d) / sqrt(n))
        (a cluster-robust t: residuals are correlated within a block, nearly independent across
        re-sets) and the one-sided p value of the Wilcoxon signed-rank test that d is centred
        above 0. A missing effect lowers the residual wherever it is excited: t is large when the
        improvement is spread evenly, the rank test when it is skewed (a few strongly excited
        blocks, many a little better). A spurious fit that buys a large reduction in one or two
        badly re-set blocks while the others get worse fails both."""
        nb = int(self.blocks.max()) + 1 if len(self.blocks) else 0
        d = np.bincount(self.blocks, weights=r_base ** 2 - r_new ** 2, minlength=nb)
        d = d[np.bincount(self.blocks, minlength=nb) > 0]
        if len(d) < 6:  # too few blocks to judge: no evidence against
            return math.inf, 0.0, len(d)
        sd = float(np.std(d, ddof=1))
        m = float(np.mean(d))
        t = m / (sd / math.sqrt(len(d))) if sd > 0 else (math.inf if m > 0 else 0.0)
        nz = d[d != 0]
        p = float(wilcoxon(nz, alternative="greater").pvalue) if len(nz) >= 6 else (0.0 if m > 0 else 1.0)
        return t, p, len(d)

    # a scored sample whose prediction is not finite (the model diverged) or is further than this
    # many target standard deviations away counts as this error: a diverging candidate must
    # never look like one that explains the data, and the optimiser needs bounded values
    DIVERGED = 10.0

    def residual(self, family: ModelFamily) -> np.ndarray:
        """Concatenated normalised residuals (non-finite or huge predictions count as
        ``DIVERGED`` standard deviations of error)."""
        self.evaluations += 1
        key = self._param_key(family)
        hit = self._recent.get(key) if key is not None else None
        if hit is not None:
            return hit.copy()
        self.simulations += 1
        pred = family.predict(self.rec, self.mode, self.horizon_s)
        parts = []
        big = self.DIVERGED
        for c in self.channels:
            m = self.masks[c]
            with np.errstate(over="ignore", invalid="ignore"):
                r = (self.targets[c][m] - pred[c][m]) / self.scales[c]
            parts.append(np.clip(np.nan_to_num(r, nan=big, posinf=big, neginf=-big), -big, big))
        out = np.concatenate(parts)
        if key is not None:
            self._recent[key] = out.copy()
            while len(self._recent) > self.RECENT:
                del self._recent[next(iter(self._recent))]
        return out

    def residual_series(self, family: ModelFamily) -> dict[str, np.ndarray]:
        """Full-length residual per channel in channel units (NaN where not scored)."""
        pred = family.predict(self.rec, self.mode, self.horizon_s)
        return {c: np.where(self.masks[c], self.targets[c] - pred[c], np.nan) for c in self.channels}


def fold_layout(scorer: Scorer) -> tuple[np.ndarray, np.ndarray, int]:
    """(fold id of each residual element, its sample index, guard band in samples) of the blocked
    cross-validation on ``scorer`` (short_horizon: whole re-set windows per fold)."""
    windowed = scorer.mode == "short_horizon"
    ids = fold_ids(scorer.sample_index, scorer.blocks if windowed else None, N_FOLDS)
    return ids, scorer.sample_index, scorer.horizon_samples


def bic(rss: float, n: int, n_eff: float, k: int) -> float:
    """BIC with an effective sample size: N_eff ln(RSS/N) + k ln(N_eff)."""
    return float(n_eff * math.log(max(rss, 1e-300) / max(n, 1)) + k * math.log(max(n_eff, 1.0)))


CI_LS = "least squares"
CI_JACKKNIFE = "jackknife over time folds"
CI_PLATEAU = "plateau of the screened error"


@dataclass
class ParamEstimate:
    """One fitted parameter with its reported 95 % confidence interval (physical units).

    ``ci_low``/``ci_high``: the reported interval, value +- the wider of the least-squares and
    the time-fold jackknife half-widths (``ci_source`` says which; a plateau of the screened
    error replaces both, see diagnose). ``ci_ls``: the least-squares interval; ``ci_jackknife``:
    the jackknife one (None where no fold estimates exist, ``ci_note`` says why);
    ``jackknife_folds``: the folds that re-estimated it."""

    effect: str
    name: str
    value: float
    ci_low: float
    ci_high: float
    unit: str
    at_bound: bool = False
    bound_value: float | None = None  # the bound (physical units) the fit sits at, when at_bound
    ci_ls: tuple[float, float] | None = None  # None: the reported interval is the least-squares one
    ci_jackknife: tuple[float, float] | None = None
    ci_source: str = CI_LS
    ci_note: str = "no fold estimates (not fitted with the time folds)"
    jackknife_folds: int = 0

    @property
    def half_width(self) -> float:
        """Half-width of the reported interval."""
        return 0.5 * (self.ci_high - self.ci_low)

    @property
    def ls_half_width(self) -> float:
        """Half-width of the least-squares interval (1.96 standard errors)."""
        lo, hi = self.ci_ls if self.ci_ls is not None else (self.ci_low, self.ci_high)
        return 0.5 * (hi - lo)

    @property
    def relative_ci(self) -> float:
        """Reported CI half-width / |value| (inf for a zero estimate)."""
        return self.half_width / abs(self.value) if self.value != 0 else math.inf

    @property
    def ls_relative_ci(self) -> float:
        """Least-squares CI half-width / |value| (inf for a zero estimate)."""
        return self.ls_half_width / abs(self.value) if self.value != 0 else math.inf

    def set_fold_interval(self, fold_values: np.ndarray) -> None:
        """Form the jackknife interval from the leave-one-fold-out values (physical units) and
        report the wider of it and the least-squares one."""
        if self.ci_ls is None:
            self.ci_ls = (self.ci_low, self.ci_high)
        half_j, g = jackknife_half_width(fold_values)
        self.jackknife_folds = g
        if not math.isfinite(half_j):
            self.ci_note = f"no jackknife interval: only {g} fold(s) re-estimated it"
            return
        self.ci_jackknife = (self.value - half_j, self.value + half_j)
        half_ls = self.ls_half_width
        wider = not half_ls >= half_j  # a NaN least-squares width loses
        self.ci_source = CI_JACKKNIFE if wider else CI_LS
        half = half_j if wider else half_ls
        self.ci_low, self.ci_high = self.value - half, self.value + half
        self.ci_note = (f"delete-a-group jackknife over {g} contiguous time folds "
                        f"{'wider' if wider else 'narrower'} than the least-squares interval "
                        f"({half_j / half_ls if half_ls > 0 and math.isfinite(half_ls) else math.inf:.3g}x)")

    def as_dict(self) -> dict:
        def pair(p):
            return None if p is None else [float(p[0]), float(p[1])]
        return {"effect": self.effect, "name": self.name, "value": self.value, "ci95": [self.ci_low, self.ci_high],
                "unit": self.unit, "at_bound": self.at_bound,
                "relative_ci": None if not math.isfinite(self.relative_ci) else self.relative_ci,
                "ci95_least_squares": pair(self.ci_ls) or [self.ci_low, self.ci_high],
                "ci95_jackknife": pair(self.ci_jackknife), "ci95_source": self.ci_source,
                "ci95_note": self.ci_note, "jackknife_folds": self.jackknife_folds}


@dataclass
class FitResult:
    """Outcome of :func:`fit_effects`."""

    family: ModelFamily
    params: list[ParamEstimate]
    rss: float
    n: int
    n_eff: float
    k: int
    bic: float
    rank_deficient: bool
    condition: float
    nfev: int
    seconds: float
    residual: np.ndarray = field(repr=False, default_factory=lambda: np.zeros(0))
    dead: list[str] = field(default_factory=list)  # "effect.param" with no influence at the fit
    jacobian_u: np.ndarray = field(repr=False, default_factory=lambda: np.zeros((0, 0)))  # d r / d u at the fit
    free: list[tuple[str, ParamSpec]] = field(default_factory=list)
    u_hat: np.ndarray = field(repr=False, default_factory=lambda: np.zeros(0))  # the fit in bound-mapped units

    def values(self) -> EffectValues:
        return self.family.effects()

    def condition_of(self, effect: str, skip: Sequence[str] = ()) -> float:
        """Identifiability of ``effect``'s parameters: 1 / (smallest singular value of their
        column-normalised Jacobian block after projecting out every other free parameter's
        columns). Large when the effect's parameters are collinear with each other or with the
        other free parameters; a poorly determined *other* parameter does not count against it.
        inf when one of its parameters has no influence. ``skip``: "effect.param" names of own
        parameters left out (absent parts of the effect, see diagnose)."""
        cols = [i for i, (e, sp) in enumerate(self.free) if e == effect and f"{e}.{sp.name}" not in skip]
        if not cols or self.jacobian_u.size == 0:
            return math.inf
        others = [i for i in range(self.jacobian_u.shape[1]) if i not in cols]
        return projected_condition(self.jacobian_u[:, cols], self.jacobian_u[:, others])


def projected_condition(j_own: np.ndarray, j_others: np.ndarray) -> float:
    """1 / (smallest singular value of the column-normalised ``j_own`` after projecting out the
    column space of the (normalised, non-zero) ``j_others``); inf when an own column is zero."""
    norms = np.linalg.norm(j_own, axis=0)
    if j_own.shape[1] == 0 or np.any(norms <= 0):
        return math.inf
    own = j_own / norms
    on = np.linalg.norm(j_others, axis=0) if j_others.size else np.zeros(0)
    if np.any(on > 0):
        q, _ = np.linalg.qr(j_others[:, on > 0] / on[on > 0])
        own = own - q @ (q.T @ own)
    sv = np.linalg.svd(own, compute_uv=False)
    return float(1.0 / sv[-1]) if sv[-1] > 0 else math.inf


# points in the unit (bound-mapped) coordinate where a parameter is screened before the local fit:
# dense near the lower bound (realistic magnitudes are usually small against physical bounds)
SCREEN_GRID_U = (0.0, 0.01, 0.03, 0.07, 0.15, 0.3, 0.5, 0.75, 1.0)
# and multiples of the parameter's typical magnitude (its candidate starting value), half a
# decade apart: physical bounds are often decades wider than realistic values (a loss scale of 1
# in [0, 10000] lies below the first bound-mapped grid point)
SCREEN_FACTORS = (0.01, 0.03, 0.1, 0.3, 1.0, 3.0, 10.0)
# and around the first-order (Gauss-Newton) optimum from the starting value, in the bound-mapped
# coordinate: a finite-difference step of LINEAR_STEP_U, then LINEAR_FACTORS x the step
LINEAR_STEP_U = 1e-4
LINEAR_FACTORS = (0.3, 1.0, 3.0)


def screen_parameter(family: ModelFamily, effect: str, spec: ParamSpec, scorer: "Scorer",
                     grid_u: Sequence[float] = SCREEN_GRID_U, factors: Sequence[float] = SCREEN_FACTORS,
                     refine_steps: int = 10, rtol: float = 2e-3) -> tuple[ModelFamily, float, list[tuple[float, float]]]:
    """Evaluate the residual with ``effect.spec`` at the grid points (``grid_u`` in the
    bound-mapped coordinate, and ``factors`` x the typical magnitude ``|spec.default|``, else the
    current value; other values as in ``family``) and return (the family at the best point, its
    RSS, [(value, rss)]).

    A global look at one parameter costs len(grid) predictions and keeps the local fit out of
    local minima and saturated regions (a start far from the optimum, a flat residual). Then
    :func:`refine_screened` (``refine_steps`` > 0): the grid is half a decade coarse near the
    typical magnitude.
    """
    base = family.effects()
    x0 = float(base[effect][spec.name])
    u0 = float(np.clip(_to_u(x0, spec), 0.0, 1.0))
    best: tuple[float, ModelFamily | None, float] = (math.inf, None, math.nan)
    table: list[tuple[float, float]] = []
    done: set[float] = set()

    def evaluate(u: float) -> np.ndarray:
        nonlocal best
        x = _from_u(u, spec)
        fam = _with_value(family, base, effect, spec, x)
        r = scorer.residual(fam)
        done.add(u)
        table.append((x, float(r @ r)))
        if table[-1][1] < best[0]:
            best = (table[-1][1], fam, x)
        return r

    # the first-order optimum from the starting value, on both sides of it: a neutral value
    # inside the bounds (a scale of 1, a signed amplitude of 0) and a magnitude decades below the
    # bounds are both found, whatever the grid
    pts = {*(float(u) for u in grid_u)}
    r0 = evaluate(u0)
    du = LINEAR_STEP_U if u0 + LINEAR_STEP_U <= 1.0 else -LINEAR_STEP_U
    j = (evaluate(u0 + du) - r0) / du
    jj = float(j @ j)
    if jj > 0:
        step = -float(j @ r0) / jj
        for f in LINEAR_FACTORS:
            pts.add(float(np.clip(u0 + f * step, 0.0, 1.0)))
    typical = abs(spec.default) or abs(x0)
    if typical > 0:
        for f in factors:
            for x in (typical * f, -typical * f) if spec.lower < 0 else (typical * f,):
                if spec.lower <= x <= spec.upper:
                    pts.add(float(np.clip(_to_u(x, spec), 0.0, 1.0)))
    # values the family reads off the data for this parameter (a delay the measured currents imply)
    hint = getattr(family, "screen_points", None)
    if hint is not None:
        for x in hint(scorer.rec, effect, spec.name):
            if spec.lower <= x <= spec.upper:
                pts.add(float(np.clip(_to_u(float(x), spec), 0.0, 1.0)))
    for u in sorted(pts - done):
        evaluate(u)
    if refine_steps > 0 and best[1] is not None:
        return refine_screened(best[1], effect, spec, scorer, table, refine_steps, rtol)
    return (best[1] if best[1] is not None else family), best[0], table


def linear_screen(family: ModelFamily, effect: str, specs: Sequence[ParamSpec], scorer: "Scorer",
                  factors: Sequence[float] = LINEAR_FACTORS) -> tuple[ModelFamily, float]:
    """The first-order (Gauss-Newton) step of all ``specs`` of ``effect`` together from their
    current values (finite differences of ``LINEAR_STEP_U`` in the bound-mapped coordinate), tried
    at ``factors`` x the step; returns the family at the best point (the start included) and its
    RSS. Costs len(specs) + 1 + len(factors) predictions; a sin/cos pair or a pair of direction
    levels moves together, whatever the phase or the asymmetry."""
    base = family.effects()
    u0 = np.array([float(np.clip(_to_u(float(base[effect][sp.name]), sp), 0.0, 1.0)) for sp in specs])

    def build(u: np.ndarray) -> ModelFamily:
        eff = {k: dict(v) for k, v in base.items()}
        for ui, sp in zip(u, specs):
            eff[effect][sp.name] = _from_u(float(np.clip(ui, 0.0, 1.0)), sp)
        return family.with_effects(eff)

    r0 = scorer.residual(family)
    cols = []
    for i in range(len(specs)):
        du = LINEAR_STEP_U if u0[i] + LINEAR_STEP_U <= 1.0 else -LINEAR_STEP_U
        u = u0.copy()
        u[i] += du
        cols.append((scorer.residual(build(u)) - r0) / du)
    j = np.column_stack(cols)
    best = (float(r0 @ r0), family)
    if not np.any(j):
        return best[1], best[0]
    step = np.linalg.lstsq(j, -r0, rcond=None)[0]
    for f in factors:
        fam = build(u0 + f * step)
        r = scorer.residual(fam)
        if float(r @ r) < best[0]:
            best = (float(r @ r), fam)
    return best[1], best[0]


def _with_value(family: ModelFamily, base: EffectValues, effect: str, spec: ParamSpec, x: float) -> ModelFamily:
    eff = {k: dict(v) for k, v in base.items()}
    eff[effect][spec.name] = x
    return family.with_effects(eff)


def refine_screened(family: ModelFamily, effect: str, spec: ParamSpec, scorer: "Scorer",
                    table: list[tuple[float, float]], refine_steps: int = 10,
                    rtol: float = 2e-3) -> tuple[ModelFamily, float, list[tuple[float, float]]]:
    """Bounded 1-D minimisation (Brent: parabolic steps with golden-section safeguards) of the RSS
    in ``effect.spec`` inside the bracket of the best screened point's neighbours in ``table``
    ([(value, rss)], extended in place), at most ``refine_steps`` predictions, to ``rtol`` x the
    bracket width (in the bound-mapped coordinate). The local fit's finite-difference Jacobian
    cannot see past a kink (a Coulomb or saturation onset) or a flat stretch; this can. Returns
    (the family at the best point, its RSS, table)."""
    base = family.effects()
    scores = {float(np.clip(_to_u(x, spec), 0.0, 1.0)): r for x, r in table}
    fams: dict[float, ModelFamily] = {}

    def evaluate(u: float) -> float:
        u = float(u)
        if u not in scores:
            fam = _with_value(family, base, effect, spec, _from_u(u, spec))
            r = scorer.residual(fam)
            fams[u], scores[u] = fam, float(r @ r)
            table.append((_from_u(u, spec), scores[u]))
        return scores[u]

    us = sorted(scores)
    i = min(range(len(us)), key=lambda j: scores[us[j]])
    lo, hi = us[max(i - 1, 0)], us[min(i + 1, len(us) - 1)]
    if refine_steps > 0 and hi > lo and math.isfinite(scores[us[i]]):
        try:
            minimize_scalar(evaluate, bounds=(lo, hi), method="bounded",
                            options={"xatol": rtol * (hi - lo), "maxiter": int(refine_steps)})
        except Exception:  # keep the grid's best point
            pass
    u_best = min(scores, key=scores.get)
    if u_best in fams:
        return fams[u_best], scores[u_best], table
    return family, scores[us[i]], table  # the screened best (``family`` is at it)


def fit_overrides(family: ModelFamily) -> tuple[set[str], set[str]]:
    """("effect.param" freed, "effect.param" fixed) by the model YAML's ``options: {free: [...],
    fixed: [...]}``."""
    opts = getattr(family, "options", {}) or {}
    return {str(x) for x in opts.get("free") or ()}, {str(x) for x in opts.get("fixed") or ()}


def free_parameters(effects: EffectValues, library, only: Sequence[str] | None = None,
                    overrides: tuple[set[str], set[str]] = (set(), set())) -> list[tuple[str, ParamSpec]]:
    """(effect, ParamSpec) of every parameter with ``fit=True`` of the effects (or of ``only``),
    with the user's ``overrides`` (freed, fixed "effect.param" names) applied."""
    freed, fixed = overrides
    out = []
    for name in effects:
        if only is not None and name not in only:
            continue
        for spec in library[name].params:
            key = f"{name}.{spec.name}"
            if key in fixed or not (spec.fit or key in freed):
                continue
            out.append((name, spec))
    return out


def held_fixed(effects: EffectValues, library, free: Sequence[tuple[str, ParamSpec]],
               overrides: tuple[set[str], set[str]] = (set(), set()), fit_base: bool = True,
               joint: Sequence[str] = ()) -> list[dict]:
    """Every parameter of ``effects`` not in ``free``, with its value and why it is held.

    Reasons: the user fixed it (``options.fixed``); the effect (or the family) defines it as not
    fitted; it belongs to the starting model and ``--fit`` was not given. Each entry says how to
    free it (``options.free`` in the model YAML)."""
    freed, fixed = overrides
    free_keys = {f"{e}.{s.name}" for e, s in free}
    out = []
    for name, vals in effects.items():
        if name not in library:
            continue
        for spec in library[name].params:
            key = f"{name}.{spec.name}"
            if key in free_keys:
                continue
            if key in fixed:
                why = "fixed by options.fixed in the model YAML"
            elif not spec.fit and key not in freed:
                why = "held fixed by the effect's definition (not separable from the other parameters by typical excitation)"
            elif not fit_base and name not in joint:
                why = "parameter of the starting model, held because --fit was not given"
            else:
                why = "not free in this fit"
            out.append({"effect": name, "name": spec.name, "value": float(vals.get(spec.name, spec.default)),
                        "unit": spec.unit, "why": why,
                        "free_it": f"options: {{free: [{key}]}} in the model YAML" if key not in freed else ""})
    return out


def _to_u(x: float, s: ParamSpec) -> float:
    if s.log_scale:
        lo, hi = math.log(s.lower), math.log(s.upper)
        return (math.log(max(x, s.lower)) - lo) / (hi - lo)
    return (x - s.lower) / (s.upper - s.lower)


def _from_u(u: float, s: ParamSpec) -> float:
    if s.log_scale:
        lo, hi = math.log(s.lower), math.log(s.upper)
        x = math.exp(lo + u * (hi - lo))
    else:
        x = s.lower + u * (s.upper - s.lower)
    return min(max(x, s.lower), s.upper)  # no round-off outside the bounds


def _dx_du(x: float, s: ParamSpec) -> float:
    if s.log_scale:
        return x * (math.log(s.upper) - math.log(s.lower))
    return s.upper - s.lower


def fit_effects(family: ModelFamily, rec: Recording, mode: str,
                free: Sequence[tuple[str, ParamSpec]] | None = None, *, horizon_s: float = 0.2,
                stride: int = 1, max_nfev: int = 12, n_eff: float | None = None,
                scorer: Scorer | None = None, progress: Callable[[str], None] | None = None,
                label: str = "") -> FitResult:
    """Fit the ``free`` parameters (default: every ``fit`` parameter of the family's effects).

    ``n_eff`` fixes the effective sample size used for BIC and CIs (pass the base model's so
    candidates are compared on one scale); by default it is computed from the fitted residual.
    """
    t0 = time.perf_counter()
    lib = family.library()
    base = family.effects()
    if free is None:
        free = free_parameters(base, lib, overrides=fit_overrides(family))
    free = list(free)
    scorer = scorer or Scorer(family, rec, mode, horizon_s, stride)
    ev0 = scorer.evaluations

    def build(u: np.ndarray) -> ModelFamily:
        eff = {k: dict(v) for k, v in base.items()}
        for ui, (name, spec) in zip(u, free):
            eff[name][spec.name] = _from_u(float(np.clip(ui, 0.0, 1.0)), spec)
        return family.with_effects(eff)

    if free:
        u0 = np.clip([_to_u(base[name][s.name], s) for name, s in free], 0.0, 1.0)
        def solve(u_start: np.ndarray):
            return least_squares(lambda u: scorer.residual(build(u)), u_start, bounds=(0.0, 1.0), method="trf",
                                 jac="2-point", diff_step=1e-6, x_scale="jac", max_nfev=max_nfev)

        sol = solve(u0)
        # a log-scaled parameter at its lower bound has a vanishing gradient in u (the prediction
        # moves by x du): the fit can never leave it, e.g. an inertia driven there while gravity
        # was missing. Restart those from the log centre of their bounds, keep the better fit
        trapped = [i for i, (ui, (_, sp)) in enumerate(zip(sol.x, free)) if sp.log_scale and ui <= 1e-6]
        if trapped:
            u1 = np.array(sol.x, dtype=float)
            u1[trapped] = 0.5
            sol1 = solve(u1)
            if float(sol1.fun @ sol1.fun) < float(sol.fun @ sol.fun):
                sol = sol1
        u_hat, r, ju = sol.x, sol.fun, sol.jac
        fitted = build(u_hat)
    else:
        u_hat, fitted = np.zeros(0), family
        r = scorer.residual(family)
        ju = np.zeros((len(r), 0))
    n, k = len(r), len(free)
    rss = float(r @ r)
    ne = float(n_eff) if n_eff is not None else effective_sample_size(r)
    params: list[ParamEstimate] = []
    rank_def, cond, dead = False, 1.0, []
    if k:
        x = np.array([_from_u(float(u), s) for u, (_, s) in zip(u_hat, free)])
        norms = np.linalg.norm(ju, axis=0)
        live = norms > 0
        dead = [f"{free[i][0]}.{free[i][1].name}" for i in np.nonzero(~live)[0]]
        if live.any():
            sv = np.linalg.svd(ju[:, live] / norms[live], compute_uv=False)
            cond = float(sv[0] / sv[-1]) if sv[-1] > 0 else math.inf
        rank_def = bool(cond > 1e6)
        s2 = rss / max(n - k, 1)
        try:
            # (J_x^T J_x)^-1 = D (J_n^T J_n)^-1 D with J_n the column-normalised Jacobian and D =
            # diag(dx/du / |J_u col|): the pseudo-inverse of the unscaled J_x^T J_x drops the
            # direction of a parameter whose unit makes its column 1e-10 x another's (a cable
            # stiffness in N beside a viscous friction in N m s/rad: its variance read exactly 0)
            d = np.array([_dx_du(xi, s) for xi, (_, s) in zip(x, free)]) / np.where(live, norms, 1.0)
            jn = ju / np.where(live, norms, 1.0)
            cov = d[:, None] * np.linalg.pinv(jn.T @ jn) * d[None, :] * s2 * (n / max(ne, 1.0))
            se = np.sqrt(np.clip(np.diag(cov), 0.0, None))
        except np.linalg.LinAlgError:
            se = np.full(k, math.inf)
        se = np.where(live, se, math.inf)
        for xi, sei, ui, (name, spec) in zip(x, se, u_hat, free):
            half = Z95 * float(sei) if math.isfinite(sei) else math.inf
            at_lo, at_hi = bool(ui <= 1e-6), bool(ui >= 1 - 1e-6)
            params.append(ParamEstimate(name, spec.name, float(xi), float(xi - half), float(xi + half), spec.unit,
                                        at_lo or at_hi,
                                        float(spec.lower) if at_lo else float(spec.upper) if at_hi else None))
        # the same parameters re-estimated leaving out each contiguous time fold: the jackknife
        ids, order, guard = fold_layout(scorer)
        fold_u = fold_estimates_u(r, ju, u_hat, ids, order, guard)
        for i, (p, (_e, spec)) in enumerate(zip(params, free)):
            p.set_fold_interval(np.array([_from_u(float(u), spec) if math.isfinite(u) else math.nan
                                          for u in fold_u[:, i]]))
    result = FitResult(fitted, params, rss, n, ne, k, bic(rss, n, ne, k), rank_def, cond,
                       scorer.evaluations - ev0, time.perf_counter() - t0, r, dead, ju, free,
                       np.asarray(u_hat, dtype=float))
    if progress is not None:
        progress(f"  fit {label or '+'.join(sorted({e for e, _ in free})) or 'model'}: k={k} "
                 f"evals={result.nfev} rss={rss:.4g} ({result.seconds:.2f} s)")
    return result


def stderr_progress(msg: str) -> None:
    """Progress printer for long fits (stderr)."""
    print(msg, file=sys.stderr, flush=True)
