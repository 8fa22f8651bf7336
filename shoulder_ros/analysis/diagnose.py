"""Diagnosis (DESIGN.md section 5, steps 4-5): fit every candidate effect not in the model, rank
them, give a verdict, and the improve loop (add the best effect with its fitted values, repeat).

A candidate is *significant* when it passes three tests:

- information: delta BIC = N_eff ln(RSS_c / RSS_0) + k_c ln(N_eff) < -``bic_threshold``, with N_eff
  the effective sample size of the base residual (so 60 000 correlated samples count as the few
  thousand independent ones they are worth);
- practical: it explains at least ``min_fraction`` of the base residual's sum of squares;
- consistency over the ``horizon_s`` blocks (the re-set windows; ``Scorer.block_consistency``):
  the per-block reduction of the sum of squares is positive by a cluster-robust t test (t above
  the t quantile 1 - ``block_alpha`` / 2, n_blocks - 1 dof) or by a one-sided Wilcoxon
  signed-rank test (p < ``block_alpha`` / 2): one-sided level ``block_alpha`` in all (Bonferroni).
  BIC with N_eff trusts the sum of squares; a few badly re-set windows (a biased rate estimate
  in a fast move, a quasi-unstable yaw) can carry most of it, and a spurious parameter that
  shrinks only those windows (8 s of nominal data: a 6 us sensor delay 'explaining' 69 %, a
  0.6 g payload 63 %) makes most windows worse: it improves 5-25 % of the blocks and fails
  both tests, while a real effect improves 60-100 % of them (a 12 V bus that saturates only in
  the fast moves: t 1.1, rank test p 4e-6).

Search: every candidate's principal (first free) parameter is first *screened* on a grid over its
bounds (``identify.SCREEN_GRID_U``, dense near the lower bound) and at multiples of its typical
magnitude (``identify.SCREEN_FACTORS``), a global look that keeps the local fit out of local minima
and saturated regions; the ``refine_top`` best-screened candidates, and any whose screened value
already explains ``min_fraction / 2``, are refined: a 1-D minimisation inside the best grid
point's bracket (``identify.refine_screened``), then the bounded local fit (``max_nfev``); the
others only get the Jacobian at their screened value (confidence intervals) and the note
"screened only". Cost: about (grid + 2) predictions per candidate plus a few 1-D refinements and
local fits, independent of the recording length beyond the family's scored-window cap.

It is *not identifiable* from the recording when its own parameters' Jacobian block, after
projecting out every other free parameter's columns, is rank-deficient (condition > 1e6;
``FitResult.condition_of``), or when it would be significant but its principal parameter's 95 %
CI half-width exceeds the value; the note then names the excitation that would reveal it
(``EffectInfo.reveal``). A poorly determined *secondary* parameter only adds a note. A significant
candidate whose principal parameter has no influence around its fit (a plateau of the screened
RSS: a bus voltage the recording never saturates) is present but its value is not determined: it
stays identifiable as an effect, and the parameter's interval is the plateau, with a note. Identifiable
candidates rank before unidentifiable ones (by explained fraction within each group). A candidate
whose ``requires`` are not in the model is skipped with a note. The verdict is "no significant
missing effect" when every scored channel's residual RMS is within ``floor_factor`` x
``ModelFamily.noise_floor`` or no candidate is significant and identifiable; otherwise
"missing: <effect>" for the candidate explaining the most.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Callable, Sequence

import numpy as np
from scipy.stats import t as t_dist

from shoulder_ros.analysis.compare import compare_mode, default_mode
from shoulder_ros.analysis.family import ModelFamily, Recording

from shoulder_ros.analysis.identify import (FitResult, ParamEstimate, Scorer, fit_effects, free_parameters,
                                            refine_screened, screen_parameter)

__all__ = ["Candidate", "Diagnosis", "diagnose", "improve", "ImproveResult", "metrics_summary", "NO_MISSING"]

NO_MISSING = "no significant missing effect"


@dataclass
class Candidate:
    """One candidate effect's fit and scores."""

    effect: str
    status: str  # "fitted", "skipped", "failed"
    note: str = ""
    explained_fraction: float = float("nan")
    delta_bic: float = float("nan")
    params: list[ParamEstimate] = field(default_factory=list)
    identifiable: bool = True
    significant: bool = False
    block_t: float = float("nan")  # consistency over the re-set blocks (see diagnose)
    block_p: float = float("nan")
    fit: FitResult | None = field(default=None, repr=False)

    def as_dict(self) -> dict:
        def num(x: float):
            return float(x) if x is not None and math.isfinite(x) else None
        return {"effect": self.effect, "status": self.status, "explained_fraction": num(self.explained_fraction),
                "delta_bic": num(self.delta_bic), "block_t": num(self.block_t),
                "block_p": num(self.block_p), "significant": self.significant,
                "identifiable": self.identifiable, "note": self.note,
                "params": [p.as_dict() for p in self.params],
                "evaluations": self.fit.nfev if self.fit else 0,
                "seconds": self.fit.seconds if self.fit else 0.0}


@dataclass
class Diagnosis:
    """Outcome of :func:`diagnose`."""

    mode: str
    base: FitResult
    candidates: list[Candidate]
    verdict: str
    best: Candidate | None
    at_noise_floor: bool
    noise: dict[str, dict[str, float]]
    notes: list[str]
    seconds: float

    @property
    def base_family(self) -> ModelFamily:
        return self.base.family

    @property
    def improved_family(self) -> ModelFamily:
        return self.best.fit.family if self.best is not None and self.best.fit is not None else self.base.family

    def as_dict(self, rec: Recording | None = None, horizon_s: float = 0.2) -> dict:
        out = {"verdict": self.verdict, "mode": self.mode,
               "ranking": [c.as_dict() for c in self.candidates],
               "base_params": [p.as_dict() for p in self.base.params],
               "noise_floor": self.noise, "at_noise_floor": self.at_noise_floor, "notes": self.notes,
               "n_samples": self.base.n, "n_eff": self.base.n_eff, "seconds": self.seconds}
        if rec is not None:
            out["metrics"] = {"before": metrics_summary(self.base_family, rec, self.mode, horizon_s),
                              "after": metrics_summary(self.improved_family, rec, self.mode, horizon_s)}
        return out


def metrics_summary(family: ModelFamily, rec: Recording, mode: str, horizon_s: float = 0.2) -> dict:
    """Per-channel and overall NRMSE (plus fit % and relative error) of ``family`` in ``mode``."""
    cmp = compare_mode(family, rec, mode, horizon_s, tests=False)
    return {"mode": mode, "channels": cmp.metrics, "nrmse": cmp.overall_nrmse}


def _noise_check(family: ModelFamily, scorer: Scorer, base: FitResult, factor: float) -> tuple[bool, dict]:
    series = scorer.residual_series(base.family)
    info, ok_all = {}, True
    for c, e in series.items():
        rms = float(np.sqrt(np.nanmean(e ** 2)))
        try:
            floor = float(family.noise_floor(scorer.rec, c))
        except Exception:  # a family may not know a floor for some channel
            floor = float("nan")
        info[c] = {"residual_rms": rms, "noise_floor": floor}
        ok_all = ok_all and math.isfinite(floor) and rms <= factor * floor
    return ok_all, info


def diagnose(family: ModelFamily, rec: Recording, mode: str | None = None, *, fit_base: bool = False,
             candidates: Sequence[str] | None = None, horizon_s: float = 0.2, stride: int = 1,
             max_nfev: int = 12, bic_threshold: float = 10.0, min_fraction: float = 0.05,
             floor_factor: float = 1.5, screen: bool = True, refine_top: int = 3, block_alpha: float = 0.05,
             progress: Callable[[str], None] | None = None) -> Diagnosis:
    """Rank the candidate effects (default: every library effect not in the model).

    ``fit_base``: fit the model's own parameters first, and refit them jointly with each candidate's
    (otherwise only the candidate's parameters are free). ``stride`` scores every stride-th sample.
    """
    t0 = time.perf_counter()
    mode = mode or default_mode(family, rec)
    scorer = Scorer(family, rec, mode, horizon_s, stride)
    say = progress or (lambda _m: None)
    say(f"diagnose: mode {mode}, {scorer.n} scored samples, channels {scorer.channels}")
    base = fit_effects(family, rec, mode, None if fit_base else [], scorer=scorer, max_nfev=max_nfev,
                       progress=progress, label="base model")
    at_floor, noise = _noise_check(family, scorer, base, floor_factor)
    n_eff = base.n_eff
    lib = family.library()
    present = base.family.effects()
    names = [n for n in (candidates if candidates is not None else lib) if n not in present]
    out: list[Candidate] = []
    notes: list[str] = []
    # 1. screen: each candidate's principal parameter on a grid over its bounds (cheap, global)
    screened: list[tuple[str, ModelFamily, list, float]] = []
    for name in names:
        if name not in lib:
            out.append(Candidate(name, "skipped", note="not in the effect library"))
            continue
        info = lib[name]
        missing = [r for r in info.requires if r not in present]
        if missing:
            out.append(Candidate(name, "skipped", note=f"requires {', '.join(missing)}, not in the model: add it first"))
            continue
        try:
            trial = base.family.with_effects({**present, name: info.defaults()})
        except ValueError as exc:
            out.append(Candidate(name, "skipped", note=str(exc)))
            continue
        eff = trial.effects()
        free = free_parameters(eff, lib, only=None if fit_base else [name])
        own_specs = [s for e, s in free if e == name]
        rss_s, table = math.inf, []
        if own_specs and screen:
            try:
                trial, rss_s, table = screen_parameter(trial, name, own_specs[0], scorer, refine_steps=0)
            except Exception as exc:  # a user effect may fail; report it, keep going
                out.append(Candidate(name, "failed", note=f"evaluation failed: {exc!r}"))
                continue
        screened.append((name, trial, free, rss_s, table))
    # 2. refine: a local fit of the most promising candidates; the others get a Jacobian at their
    # screened value (confidence intervals) only
    order = sorted(range(len(screened)), key=lambda i: screened[i][3])
    refine_set = set(order[:max(0, int(refine_top))]) if screen else set(order)
    for i in order:
        frac_s = 1.0 - screened[i][3] / base.rss if base.rss > 0 and math.isfinite(screened[i][3]) else 1.0
        if frac_s >= 0.5 * min_fraction:
            refine_set.add(i)
    for i, (name, trial, free, rss_s, table) in enumerate(screened):
        info = lib[name]
        if i in refine_set and table:  # 1-D refinement of the screened value (the others stay on the grid)
            spec0 = next(sp for e, sp in free if e == name)
            try:
                trial, rss_s, table = refine_screened(trial, name, spec0, scorer, table)
            except Exception as exc:  # a user effect may fail; report it, keep going
                out.append(Candidate(name, "failed", note=f"evaluation failed: {exc!r}"))
                continue
        try:
            fit = fit_effects(trial, rec, mode, free, scorer=scorer, n_eff=n_eff, progress=progress, label=name,
                              max_nfev=max_nfev if i in refine_set else 1)
        except Exception as exc:  # a user effect may fail; report it, keep going
            out.append(Candidate(name, "failed", note=f"fit failed: {exc!r}"))
            continue
        frac = 1.0 - fit.rss / base.rss if base.rss > 0 else 0.0
        k_c = len([1 for e, _ in free if e == name])
        dbic = n_eff * math.log(max(fit.rss, 1e-300) / max(base.rss, 1e-300)) + k_c * math.log(max(n_eff, 1.0))
        own = [p for p in fit.params if p.effect == name]
        bt, bp, nb = scorer.block_consistency(base.residual, fit.residual)
        consistent = bt >= t_dist.ppf(1.0 - block_alpha / 2, max(nb - 1, 1)) or bp < block_alpha / 2
        passes = dbic < -bic_threshold and frac >= min_fraction and consistent
        cand = Candidate(name, "fitted", explained_fraction=frac, delta_bic=dbic, params=own, fit=fit,
                         block_t=bt, block_p=bp)
        cond_own = fit.condition_of(name)
        principal = own[0] if own else None
        if i not in refine_set:
            cand.note = "screened only (explains little on the parameter grid); not refined"
        if dbic < -bic_threshold and frac >= min_fraction and not consistent:
            cand.note = (f"improvement not consistent over the {nb} re-set blocks (t {bt:.2f}, rank-test p "
                         f"{bp:.2g}): it comes from a few windows, not from an effect acting throughout")
        plateau = _plateau(table, fit.rss) if principal is not None and passes and \
            f"{name}.{principal.name}" in fit.dead else None
        if plateau is not None:
            # the effect is present (nested test: off is the base model) but its principal parameter
            # has no influence around the fit: every value of the plateau fits equally (a saturation
            # limit the recording never reaches); report the plateau as its interval
            spec = next(sp for e, sp in free if e == name)
            lo_p, hi_p = plateau
            principal.ci_low, principal.ci_high = lo_p, (spec.upper if hi_p >= spec.upper else hi_p)
            cand.note = (f"{principal.name} not determined by this recording: values in "
                         f"[{principal.ci_low:.4g}, {principal.ci_high:.4g}] fit equally (no influence there); "
                         f"the effect itself is significant; excitation that would reveal the value: "
                         f"{info.reveal or 'unknown'}")
        elif not passes and any(d.startswith(name + ".") for d in fit.dead):
            cand.note = (f"no detectable contribution at the fitted values ({', '.join(fit.dead)} "
                         f"without influence)")
        elif cond_own > 1e6 or principal is None:
            cand.identifiable = False
            cand.note = (f"cannot be identified from this recording (its parameters' Jacobian is rank-deficient "
                         f"or collinear with the model's, condition {cond_own:.3g}); excitation that would "
                         f"reveal it: {info.reveal or 'unknown'}")
        elif passes and not principal.relative_ci <= 1.0:
            cand.identifiable = False
            cand.note = (f"cannot be identified from this recording (95 % CI of {principal.name} wider than "
                         f"the estimate); excitation that would reveal it: {info.reveal or 'unknown'}")
        elif passes:
            wide = [p.name for p in own[1:] if p.relative_ci > 1.0]
            if wide:
                cand.note = f"secondary parameter(s) {', '.join(wide)} poorly determined (95 % CI wider than the value)"
        cand.significant = bool(passes and cand.identifiable)
        out.append(cand)
    # identifiable candidates first (an unidentifiable fit's explained fraction is not evidence)
    fitted = sorted([c for c in out if c.status == "fitted"], key=lambda c: (not c.identifiable, -c.explained_fraction))
    ranking = fitted + [c for c in out if c.status != "fitted"]
    best = next((c for c in fitted if c.significant), None)
    if at_floor:
        notes.append("the model explains the data to the noise floor")
        best_out = None
    else:
        best_out = best
    for c in ranking:
        if c.note:
            notes.append(f"{c.effect}: {c.note}")
    verdict = f"missing: {best_out.effect}" if best_out is not None else NO_MISSING
    say(f"diagnose: {verdict} ({time.perf_counter() - t0:.2f} s)")
    return Diagnosis(mode, base, ranking, verdict, best_out, at_floor, noise, notes, time.perf_counter() - t0)


def _plateau(table: Sequence[tuple[float, float]], rss: float, rtol: float = 1e-6) -> tuple[float, float] | None:
    """Interval of a flat stretch of the screened RSS: the screened values whose RSS equals
    ``rss`` (the fit's) within ``rtol``, contiguous in value, widened to the neighbouring screened
    values outside it (the edge of the plateau lies somewhere between), or None if fewer than two
    values are flat."""
    if not table or not math.isfinite(rss):
        return None
    pts = sorted(table)
    flat = [abs(r - rss) <= rtol * max(abs(rss), 1e-300) for _, r in pts]
    if sum(flat) < 2:
        return None
    k = flat.index(True)
    j = k
    while j + 1 < len(pts) and flat[j + 1]:
        j += 1
    if j == k:
        return None
    return pts[max(k - 1, 0)][0], pts[min(j + 1, len(pts) - 1)][0]


@dataclass
class ImproveResult:
    """Outcome of :func:`improve`: the steps, the diagnoses and the final model."""

    family: ModelFamily
    steps: list[dict]
    diagnoses: list[Diagnosis]


def improve(family: ModelFamily, rec: Recording, mode: str | None = None, *, fit_base: bool = False,
            max_steps: int = 6, horizon_s: float = 0.2, progress: Callable[[str], None] | None = None,
            **kw) -> ImproveResult:
    """Diagnose, add the best effect with its fitted values, repeat until the verdict is
    "no significant missing effect" (or ``max_steps``). ``steps[0]`` is the starting (fitted) model."""
    mode = mode or default_mode(family, rec)
    diags: list[Diagnosis] = []
    steps: list[dict] = []
    current = family
    for i in range(max_steps + 1):
        d = diagnose(current, rec, mode, fit_base=fit_base if i == 0 else fit_base, horizon_s=horizon_s,
                     progress=progress, **kw)
        diags.append(d)
        if i == 0:
            steps.append({"step": 0, "effect": None, "params": [p.as_dict() for p in d.base.params],
                          "metrics": metrics_summary(d.base_family, rec, mode, horizon_s)})
        if d.best is None or i == max_steps:
            current = d.base_family
            break
        current = d.improved_family
        steps.append({"step": i + 1, "effect": d.best.effect,
                      "params": [p.as_dict() for p in d.best.fit.params],
                      "explained_fraction": d.best.explained_fraction, "delta_bic": d.best.delta_bic,
                      "metrics": metrics_summary(current, rec, mode, horizon_s)})
        if progress:
            progress(f"improve: step {i + 1} added {d.best.effect}: nrmse {steps[-1]['metrics']['nrmse']:.4f}")
    return ImproveResult(current, steps, diags)
