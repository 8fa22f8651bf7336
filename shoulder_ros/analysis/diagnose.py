"""Diagnosis (DESIGN.md section 5, steps 4-5): fit every candidate effect not in the model jointly
with the model's free parameters, decide on held-out data whether it is really there, give one of
three verdicts, and the improve loop (add the effect found, refit everything, repeat).

Verdicts:

- ``no significant missing effect``: only when every scored channel's residual RMS is within
  ``floor_factor`` (1.5) x its noise floor (``ModelFamily.noise_floor``): the model explains the
  data as well as the sensors allow;
- ``missing: <effect>``: a candidate passes the significance rule below and every check;
  ``ambiguous: <a> or <b>`` when a second passing candidate leaves a held-out error within
  ``AMBIGUITY_RATIO`` of the first (the report names the excitations that would separate them;
  ``improve`` adds the first and says so);
- ``unexplained residual``: no candidate passes and a channel's typical window (the median over
  the re-set windows, or horizon blocks, of the per-window RMS) is at or above
  ``UNEXPLAINED_FACTOR`` (3) x its floor, or its RMS is and the typical window is above 1.5x (a
  perfect model with a sharp friction law leaves a few windows far off, where a re-set falls on
  a velocity reversal in a saturated move: 14x in RMS, about 1x typical, on 8 s of data; a family
  whose perfect model leaves no such windows says so with ``local_misfit_expected = False``, and
  there an RMS at or above 3x is unexplained whatever the typical window). The per-channel residual-to-floor ratios say how far from
  the floor the model is. Between 1.5x and 3x with nothing passing the verdict stays "no significant
  missing effect", with the ratios: a perfect model's residual measured on simulated data with the
  reference sensors is 0.9-2.0x the sensor floor at 500 Hz-1 kHz (the re-set state estimates add
  to the quantisation), so "near the floor" cannot be told from "at the floor" below 3x.

Significance (``significance.py``): blocked cross-validation over ``N_FOLDS`` (8) contiguous time
folds with guard bands of one horizon; a candidate must lower the held-out error by at least
``min_fraction`` (5 %) of the base model's held-out error, in nearly every informative fold (sign
test, p <= ``alpha`` = 0.05: 7 of 8), where the base model is refitted on the same folds. The base
and every candidate have the same free parameters but the candidate's: the effects already added
(joint refit) and, under ``--fit``, the starting model's parameters.

Checks before an effect is called found (each gives a note and a flag): its parameters are
identifiable (the Jacobian block of its parameters after projecting out the others is not
rank-deficient, and the principal parameter's least-squares 95 % interval is narrower than its
value; the reported interval, the wider of it and the time-fold jackknife one, only adds a note); no
fitted value lies at a bound of the fit or outside its plausible range (``plausibility.py``);
no scored channel gets clearly worse (its sum of squares up by more than ``WORSE_CHANNEL``, 10 %,
and by more than 10 % of the fit's total gain: a trade between channels), and no channel within
``floor_factor`` of its noise floor in the base model is pushed beyond ``unexplained_factor`` x
its floor (a channel that was right, spoiled).

Search: a candidate with several parameters first takes the first-order step of all of them
together (``identify.linear_screen``: a sin/cos pair whatever its phase); then its principal
(first free) parameter is *screened* on a grid over its
bounds (``identify.SCREEN_GRID_U``) and at multiples of its typical magnitude
(``identify.SCREEN_FACTORS``), on both sides of a neutral value inside the bounds; the
``refine_top`` best-screened candidates, and any whose screened value already explains
``min_fraction / 2``, are refined (1-D minimisation in the best bracket, then the joint bounded
local fit); the others keep their screened value and the note "screened only".

A significant candidate whose principal parameter has no influence around its fit (a plateau of
the screened RSS: a bus voltage the recording never saturates) is present but its value is not
determined: the parameter's interval is the plateau, with a note.

Clues (``clues.py``): every diagnosis also describes its base model's residual (the channel that
carries the excess, regime, periodicity, proportionality to the command, spectral lines), in
``Diagnosis.clues``; ``improve`` keeps them per step (``steps[i]["clues"]``).
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Callable, Sequence

import numpy as np

from shoulder_ros.analysis.compare import compare_mode, default_mode
from shoulder_ros.analysis.family import ModelFamily, Recording
from shoulder_ros.analysis.identify import (CI_PLATEAU, Z95, FitResult, ParamEstimate, Scorer, _dx_du, fit_effects,
                                            fit_overrides, fold_layout,
                                            free_parameters, held_fixed, linear_screen, projected_condition,
                                            refine_screened, screen_parameter)
from shoulder_ros.analysis.parallel import in_background, map_tasks
from shoulder_ros.analysis.plausibility import flag_params, plausible_ranges
from shoulder_ros.analysis.significance import (EXCITED, N_FOLDS, MIN_INFORMATIVE, TRUST_SE, CvResult, blocked_cv,
                                                compare_cv, fold_change, fold_ids)

__all__ = ["Candidate", "Diagnosis", "diagnose", "improve", "ImproveResult", "metrics_summary", "NO_MISSING",
           "UNEXPLAINED", "significance_rule"]

NO_MISSING = "no significant missing effect"
UNEXPLAINED = "unexplained residual"
AMBIGUITY_RATIO = 1.25  # a runner-up leaving a held-out error within this factor of the best is a rival
UNEXPLAINED_FACTOR = 3.0  # residual RMS / noise floor beyond which "nothing passes" means "unexplained"
WORSE_CHANNEL = 0.10  # a channel whose sum of squares rises by more than this share makes the effect suspect
WORSENED_RMS = 2.0  # a channel left >= 3x its floor and this many times its base RMS: the effect is suspect


def significance_rule(min_fraction: float, alpha: float, floor_factor: float,
                      unexplained_factor: float = 3.0) -> dict:
    """The decision rule and its numbers, as stated in the JSON and the README."""
    return {"method": "blocked cross-validation over contiguous time folds (approximate leave-one-fold-out, "
                      "one Gauss-Newton step from the joint fit, guard band of one horizon each side)",
            "folds": N_FOLDS, "min_heldout_gain": min_fraction, "sign_test_alpha": alpha,
            "min_informative_folds": MIN_INFORMATIVE, "fold_judged_where_candidate_acts_share": EXCITED,
            "trust_region_standard_errors": TRUST_SE, "ambiguity_ratio": AMBIGUITY_RATIO,
            "worse_channel_limit": WORSE_CHANNEL, "floor_factor": floor_factor,
            "unexplained_factor": unexplained_factor,
            "parameter_interval": "95 %: value +- the wider of the least-squares half-width (1.96 standard errors, "
                                  "N_eff-scaled) and the delete-a-group jackknife half-width over the time folds "
                                  "(t_0.975,g-1 sqrt((g-1)/g sum (theta_i - mean)^2)); identifiability and the "
                                  "held-out step's trust region use the least-squares one",
            "verdicts": {NO_MISSING: f"every channel's residual RMS <= {floor_factor:g} x its noise floor, or no "
                                     f"candidate passes and every channel is below {unexplained_factor:g} x",
                         "missing: <effect>": "held-out gain >= min_heldout_gain, sign test p <= alpha, "
                                              "identifiable, plausible, no channel worse",
                         UNEXPLAINED: f"no candidate passes and a channel's typical window (median of the "
                                      f"per-window RMS) is at or above {unexplained_factor:g} x its noise floor, or "
                                      f"its RMS is and its typical window is above {floor_factor:g} x"}}


@dataclass
class Candidate:
    """One candidate effect's fit and scores."""

    effect: str
    status: str  # "fitted", "skipped", "failed"
    note: str = ""
    explained_fraction: float = float("nan")  # in-sample share of the base RSS removed
    heldout_gain: float = float("nan")  # held-out share (blocked cross-validation)
    cv: dict = field(default_factory=dict)
    delta_bic: float = float("nan")  # information only (N_eff from the candidate's own residual)
    params: list[ParamEstimate] = field(default_factory=list)
    identifiable: bool = True
    significant: bool = False  # passes the held-out rule
    found: bool = False  # significant and every check passed
    flags: list[str] = field(default_factory=list)
    channel_change: dict[str, float] = field(default_factory=dict)  # relative change of each channel's RSS
    refined: bool = False
    cv_result: CvResult | None = field(default=None, repr=False)
    fit: FitResult | None = field(default=None, repr=False)
    fit_values: dict = field(default_factory=dict, repr=False)  # the fit's effect values

    def as_dict(self) -> dict:
        def num(x: float):
            return float(x) if x is not None and math.isfinite(x) else None
        return {"effect": self.effect, "status": self.status, "explained_fraction": num(self.explained_fraction),
                "heldout_gain": num(self.heldout_gain), "cv": self.cv, "delta_bic": num(self.delta_bic),
                "significant": self.significant, "found": self.found, "identifiable": self.identifiable,
                "refined": self.refined, "flags": list(self.flags), "note": self.note,
                "channel_change": {c: num(v) for c, v in self.channel_change.items()},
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
    held: list[dict] = field(default_factory=list)
    rule: dict = field(default_factory=dict)
    rival: Candidate | None = None
    flags: list[str] = field(default_factory=list)
    clues: dict = field(default_factory=dict)  # clues.clues() of the base model (empty if not computed)

    @property
    def base_family(self) -> ModelFamily:
        return self.base.family

    @property
    def improved_family(self) -> ModelFamily:
        return self.best.fit.family if self.best is not None and self.best.fit is not None else self.base.family

    @property
    def floor_ratio(self) -> dict[str, float]:
        """Residual RMS / noise floor per scored channel (NaN where the floor is unknown)."""
        return {c: (v["residual_rms"] / v["noise_floor"] if v["noise_floor"] > 0 else math.nan)
                for c, v in self.noise.items()}

    def as_dict(self, rec: Recording | None = None, horizon_s: float = 0.2) -> dict:
        out = {"verdict": self.verdict, "mode": self.mode,
               "ranking": [c.as_dict() for c in self.candidates],
               "base_params": [p.as_dict() for p in self.base.params],
               "held_fixed": self.held, "significance": self.rule, "flags": list(self.flags),
               "noise_floor": self.noise, "floor_ratio": self.floor_ratio, "at_noise_floor": self.at_noise_floor,
               "notes": self.notes, "n_samples": self.base.n, "seconds": self.seconds,
               "ambiguous_with": self.rival.effect if self.rival is not None else None,
               "clues": self.clues}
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
        if not math.isfinite(rms):
            raise ValueError(f"residual of {c} is not finite: no verdict over undefined metrics "
                             f"(check the recording: shoulder-analyze check)")
        try:
            floor = float(family.noise_floor(scorer.rec, c))
        except Exception:  # a family may not know a floor for some channel
            floor = float("nan")
        # the typical block (re-set window, or horizon of time): the median of the per-block RMS
        h = scorer.horizon_samples
        nb = -(-len(e) // h)
        blocks = np.pad(e, (0, nb * h - len(e)), constant_values=np.nan).reshape(nb, h)
        scored = np.isfinite(blocks)
        count = scored.sum(axis=1)
        per_block = np.sqrt(np.where(scored, blocks, 0.0) ** 2 @ np.ones(h) / np.maximum(count, 1))[count > 0]
        typical = float(np.median(per_block)) if len(per_block) else rms
        info[c] = {"residual_rms": rms, "typical_block_rms": typical, "noise_floor": floor}
        ok_all = ok_all and math.isfinite(floor) and floor > 0 and rms <= factor * floor
    return ok_all, info


class _Folds:
    """The blocked cross-validation's folds for one scorer (shared by the base and every candidate)."""

    def __init__(self, scorer: Scorer) -> None:
        self.ids, self.order, self.guard = fold_layout(scorer)  # the folds of identify's jackknife too

    def cv(self, fit: FitResult) -> CvResult:
        return blocked_cv(fit.residual, fit.jacobian_u, fit.u_hat, self.ids, self.order, self.guard,
                          max_step_u=_trust_u(fit))


def _trust_u(fit: FitResult) -> np.ndarray | None:
    """``TRUST_SE`` standard errors (least squares) of each free parameter of ``fit`` in the
    bound-mapped coordinate (inf where the interval is unbounded)."""
    if not fit.params:
        return None
    out = []
    for p, (_e, spec) in zip(fit.params, fit.free):
        se_x = p.ls_half_width / Z95  # the least-squares standard error (not the reported interval)
        out.append(TRUST_SE * se_x / _dx_du(p.value, spec) if math.isfinite(se_x) else math.inf)
    return np.array(out)


def _neutral(lib, effects) -> dict[str, float]:
    """"effect.param" -> the value at which the effect does nothing, for the named effects: the
    parameter's declared ``ParamSpec.neutral`` (a scale's 1, a signed amplitude's 0), else 0 when
    that is the lower bound (an additive magnitude)."""
    out = {}
    for name in effects:
        for s in lib[name].params:
            if s.neutral is not None:
                out[f"{name}.{s.name}"] = float(s.neutral)
            elif s.lower == 0.0:
                out[f"{name}.{s.name}"] = 0.0
    return out


def diagnose(family: ModelFamily, rec: Recording, mode: str | None = None, *, fit_base: bool = False,
             refit: Sequence[str] = (), candidates: Sequence[str] | None = None, horizon_s: float = 0.2,
             stride: int = 1, max_nfev: int = 12, min_fraction: float = 0.05, alpha: float = 0.05,
             floor_factor: float = 1.5, unexplained_factor: float = UNEXPLAINED_FACTOR, screen: bool = True,
             refine_top: int = 3, with_clues: bool = True,
             progress: Callable[[str], None] | None = None, **_ignored) -> Diagnosis:
    """Rank the candidate effects (default: every library effect not in the model) and decide.

    ``fit_base``: the starting model's own parameters are free (in the base fit and jointly with
    each candidate). ``refit``: effects whose parameters are free together with every candidate
    (``improve`` passes the effects it added). ``stride`` scores every stride-th sample.
    """
    t0 = time.perf_counter()
    mode = mode or default_mode(family, rec)
    scorer = Scorer(family, rec, mode, horizon_s, stride)
    say = progress or (lambda _m: None)
    say(f"diagnose: mode {mode}, {scorer.n} scored samples, channels {scorer.channels}")
    scoring_notes = getattr(family, "scoring_notes", None)
    pre_notes = list(scoring_notes(rec, mode)) if scoring_notes is not None else []
    lib = family.library()
    over = fit_overrides(family)
    present = family.effects()
    joint = [e for e in refit if e in present]
    base_free = free_parameters(present, lib, only=None if fit_base else joint, overrides=over)
    base = fit_effects(family, rec, mode, base_free, scorer=scorer, max_nfev=max_nfev, progress=progress,
                       label="base model (joint refit)" if base_free else "base model")
    held = held_fixed(base.family.effects(), lib, base_free, over, fit_base, joint)
    at_floor, noise = _noise_check(family, scorer, base, floor_factor)
    folds = _Folds(scorer)
    base_cv = folds.cv(base)
    base_ch = scorer.channel_rss(base.residual)
    # each channel's noise floor as a sum of squares in the scorer's units (per-channel scale)
    floor_ss = {c: float(scorer.masks[c].sum()) * (noise[c]["noise_floor"] / scorer.scales[c]) ** 2
                for c in scorer.channels
                if c in noise and math.isfinite(noise[c]["noise_floor"]) and noise[c]["noise_floor"] > 0}
    ranges = plausible_ranges(family)
    base_neutral = _neutral(lib, {e for e, _ in base_free})
    base_bad = {f"{p.effect}.{p.name}": lines for p in base.params
                if (lines := flag_params([p], ranges, base_neutral))}
    present = base.family.effects()
    names = [n for n in (candidates if candidates is not None else lib) if n not in present]
    out: list[Candidate] = []
    notes: list[str] = list(pre_notes)
    # the clues of the base model need nothing of the candidates: computed beside them
    clue_result = in_background(lambda: _clues(base.family, rec, mode, scorer, noise, horizon_s)) if with_clues else None
    # 1. screen: each candidate's parameters to first order and its principal on a grid (cheap, global)
    def screen_one(name: str):
        if name not in lib:
            return Candidate(name, "skipped", note="not in the effect library")
        info = lib[name]
        missing = [r for r in info.requires if r not in present]
        if missing:
            return Candidate(name, "skipped", note=f"requires {', '.join(missing)}, not in the model: add it first")
        try:
            trial = base.family.with_effects({**present, name: info.defaults()})
        except ValueError as exc:
            return Candidate(name, "skipped", note=str(exc))
        own_specs = free_parameters({name: {}}, lib, overrides=over)
        rss_s, table = math.inf, []
        if own_specs and screen:
            try:  # all own parameters together to first order (a sin/cos pair), then the principal's grid
                if len(own_specs) > 1:
                    trial, _ = linear_screen(trial, name, [sp for _e, sp in own_specs], scorer)
                trial, rss_s, table = screen_parameter(trial, name, own_specs[0][1], scorer, refine_steps=0)
            except Exception as exc:  # a user effect may fail; report it, keep going
                return Candidate(name, "failed", note=f"evaluation failed: {exc!r}")
        return name, trial.effects(), base_free + own_specs, rss_s, table

    screened = []
    for r in map_tasks(screen_one, names):
        if isinstance(r, Candidate):
            out.append(r)
        else:
            screened.append(r)
    # 2. refine: the joint fit of the most promising candidates; the others keep their screened value
    order = sorted(range(len(screened)), key=lambda i: screened[i][3])
    refine_set = set(order[:max(0, int(refine_top))]) if screen else set(order)
    for i in order:
        frac_s = 1.0 - screened[i][3] / base.rss if base.rss > 0 and math.isfinite(screened[i][3]) else 1.0
        if frac_s >= 0.5 * min_fraction:
            refine_set.add(i)

    def fit_one(i: int) -> Candidate:
        name, values, free, rss_s, table = screened[i]
        info = lib[name]
        trial = base.family.with_effects(values)
        refined = i in refine_set
        own_free = [(e, sp) for e, sp in free if e == name]
        if refined and table:  # 1-D refinement of the screened value
            try:
                trial, rss_s, table = refine_screened(trial, name, own_free[0][1], scorer, table)
            except Exception as exc:  # a user effect may fail; report it, keep going
                return Candidate(name, "failed", note=f"evaluation failed: {exc!r}")
        try:
            fit = fit_effects(trial, rec, mode, free if refined else own_free, scorer=scorer, progress=progress,
                              label=name, max_nfev=max_nfev if refined else 1)
        except Exception as exc:  # a user effect may fail; report it, keep going
            return Candidate(name, "failed", note=f"fit failed: {exc!r}")
        cand = _score(name, info, fit, base, base_cv, base_ch, base_bad, scorer, folds, table, refined, ranges, lib,
                      min_fraction, alpha, floor_ss, floor_factor, unexplained_factor)
        cand.fit_values = fit.family.effects()
        fit.family = None  # rebuilt in the parent (a family holds compiled plant objects)
        return cand

    for cand in map_tasks(fit_one, list(range(len(screened)))):
        if cand.fit is not None:
            cand.fit.family = base.family.with_effects(cand.fit_values)
        out.append(cand)
    # 3. rank by held-out gain (identifiable first); the best candidate that passes every check
    fitted = sorted([c for c in out if c.status == "fitted"],
                    key=lambda c: (not c.identifiable, -(c.heldout_gain if math.isfinite(c.heldout_gain) else -1e300)))
    ranking = fitted + [c for c in out if c.status != "fitted"]
    passing = [c for c in fitted if c.found]
    best, rival = _choose(passing, min_fraction)
    flags: list[str] = []
    if at_floor:
        notes.append("the model explains the data to the noise floor")
        if best is not None:  # said, not hidden: the floor may be read too high, the values hang on it
            flags.append(_passing_at_floor(base, best))
        verdict, best, rival = NO_MISSING, None, None
    elif best is None:
        def ratio(v: dict, key: str) -> float:
            return v[key] / v["noise_floor"] if v["noise_floor"] > 0 else math.inf

        text = ", ".join(f"{c} {ratio(v, 'residual_rms'):.3g}x (typical window {ratio(v, 'typical_block_rms'):.3g}x)"
                         if v["noise_floor"] > 0 else f"{c} (floor unknown)" for c, v in noise.items())
        # a family whose perfect model leaves no local misfit (local_misfit_expected False: the
        # single axis, whose held force no longer leaks out of its standstills) has no excuse for
        # a few windows far off: its RMS alone decides
        local_ok = bool(getattr(family, "local_misfit_expected", True))
        well_above = [c for c, v in noise.items() if ratio(v, "typical_block_rms") >= unexplained_factor
                      or (ratio(v, "residual_rms") >= unexplained_factor
                          and (ratio(v, "typical_block_rms") >= floor_factor or not local_ok))]
        if well_above:
            verdict = UNEXPLAINED
            notes.append(f"the residual stays well above the noise floor ({text}) and no candidate of the library "
                         f"passes: the missing physics is not in the library (see the clues)")
            flags.extend(_conditional_values(base, fitted, min_fraction))
        else:
            verdict = NO_MISSING
            notes.append(f"residual near the noise floor ({text}; the typical window below {floor_factor:g}x, or all "
                         f"below {unexplained_factor:g}x: the accuracy of the state estimates a perfect model's "
                         f"residual also carries) and no candidate passes"
                         + ("; a few windows lie far above it: the misfit is local (see where it fails)"
                            if any(ratio(v, "residual_rms") >= unexplained_factor for v in noise.values()) else ""))
    elif rival is not None:
        verdict = f"ambiguous: {best.effect} or {rival.effect}"
        flags.append(f"{best.effect} and {rival.effect} explain nearly the same (held-out error "
                     f"{best.cv_result.rss:.4g} vs {rival.cv_result.rss:.4g}); to separate them: "
                     f"{lib[best.effect].reveal or 'unknown'} ({best.effect}) / "
                     f"{lib[rival.effect].reveal or 'unknown'} ({rival.effect})")
    else:
        verdict = f"missing: {best.effect}"
    if best is not None:
        flags.extend(best.flags)
    flags.extend(f"starting model: {f}" for lines in base_bad.values() for f in lines)
    for c in ranking:
        if c.note:
            notes.append(f"{c.effect}: {c.note}")
    found_clues, clue_note = clue_result() if clue_result is not None else ({}, "")
    if clue_note:
        notes.append(clue_note)
    say(f"diagnose: {verdict} ({time.perf_counter() - t0:.2f} s)")
    return Diagnosis(mode, base, ranking, verdict, best, at_floor, noise, notes, time.perf_counter() - t0,
                     held, significance_rule(min_fraction, alpha, floor_factor, unexplained_factor), rival, flags,
                     found_clues)


def _moved_values(base: FitResult, c: Candidate) -> list[str]:
    """The base fit's parameters that candidate ``c``'s joint fit moves beyond their 95 % interval
    by the interval's width at least (a value at the edge is what the interval says already)."""
    base_p = {(p.effect, p.name): p for p in base.params}
    moved = []
    for q in (c.fit.params if c.fit is not None else ()):
        b = base_p.get((q.effect, q.name))
        if b is None or not (math.isfinite(b.ci_low) and math.isfinite(b.ci_high)):
            continue
        if abs(q.value - b.value) >= (b.ci_high - b.ci_low):
            moved.append(f"{q.effect}.{q.name} = {b.value:.4g} ({b.ci_low:.4g} .. {b.ci_high:.4g}) reads "
                         f"{q.value:.4g} {q.unit}")
    return moved


def _passing_at_floor(base: FitResult, c: Candidate) -> str:
    """The flag of a candidate that passes every test while the residual is within the floor
    factor of the noise floor (the verdict stays "no significant missing effect": an effect is not
    added below the floor). A Stribeck hump in a 250 Hz robot log (seed 17) passed held out (7 %)
    at 0.97x the floor; without it the viscous and Coulomb intervals excluded the truth."""
    moved = _moved_values(base, c)
    return (f"{c.effect} passes the held-out test (gain {100 * c.heldout_gain:.0f} %) though the residual is "
            f"within the noise floor: a floor read too high would hide it"
            + (f"; fitted with it {'; '.join(moved)}: the intervals assume nothing is missing" if moved else ""))


def _conditional_values(base: FitResult, fitted: Sequence[Candidate], min_fraction: float) -> list[str]:
    """When the residual stays unexplained: the model's free parameters whose value depends on what
    is missing. For each candidate that gains at least ``min_fraction`` held out but is not
    confirmed (too few folds where it acts, inconsistent, flagged), the parameters of the base fit
    that its joint fit moves beyond their 95 % interval by its width: their intervals hold only if nothing
    else is missing, and the value beside that candidate is said. A payload + motor friction fit
    read 0.131 kg (0.115 .. 0.147) while the truth held 0.35 kg and a 15 N spring tension, which
    gained 76 % held out but acted in 4 of 8 folds; fitted with it the payload read 0.35 kg."""
    out = []
    for c in fitted:
        if c.found or c.fit is None or not c.refined or not (c.heldout_gain >= min_fraction):
            continue
        moved = _moved_values(base, c)
        if moved:
            out.append(f"values conditional on nothing else missing: fitted jointly with {c.effect} (held-out gain "
                       f"{100 * c.heldout_gain:.0f} %, not confirmed) {'; '.join(moved)}: their intervals do not "
                       f"cover what the missing physics may be")
    return out


def _clues(family: ModelFamily, rec: Recording, mode: str, scorer: Scorer, noise: dict,
           horizon_s: float) -> tuple[dict, str]:
    """The clues of the base model's residual (``clues.py``) and a note; a failure is a note, not
    an error."""
    from shoulder_ros.analysis.clues import clues

    try:
        return clues(family, rec, mode, scorer.residual_series(family),
                     {c: v["noise_floor"] for c, v in noise.items()}, horizon_s), ""
    except Exception as exc:  # noqa: BLE001 - the clues inform, the verdict stands without them
        return {}, f"clues not computed: {exc!r}"


def _n_own(c: Candidate) -> int:
    return len([1 for e, _ in c.fit.free if e == c.effect]) if c.fit is not None else 0


def _choose(passing: list[Candidate], min_fraction: float = 0.05) -> tuple[Candidate | None, Candidate | None]:
    """(the effect found, a rival or None) among the candidates that pass, ranked by held-out gain.

    Candidates whose held-out error is within ``AMBIGUITY_RATIO`` of the best are equivalent on
    this recording; of those the one with the fewest own parameters is chosen (a symmetric
    Coulomb friction over a direction-dependent one that fits the same), and a second equivalent
    with no more parameters than the chosen one is its rival (the verdict is ambiguous).

    A candidate whose held-out gain is within ``min_fraction`` of the best's (of the base model's
    held-out error) is equivalent too for the choice: the best's extra parameters buy less than
    an effect must gain to be added at all. The ratio alone fails when both take the error near
    the floor: a delay + Coulomb truth left 0.3 % and 0.6 % of the base error to a four-parameter
    directional friction and to the symmetric one (a few windows re-set on a reversal), 2x apart,
    and the directional one was added, then a spurious backlash, ending 'unexplained residual'.
    The rival (ambiguity) keeps the ratio rule."""
    if not passing:
        return None, None
    top = passing[0]
    close = [c for c in passing if c.cv_result.rss <= AMBIGUITY_RATIO * top.cv_result.rss]
    equal = [c for c in passing if c in close or top.heldout_gain - c.heldout_gain < min_fraction]
    best = min(equal, key=lambda c: (_n_own(c), c.cv_result.rss))
    rivals = [c for c in close if c is not best and _n_own(c) <= _n_own(best)]
    return best, (rivals[0] if rivals else None)


def _score(name, info, fit: FitResult, base: FitResult, base_cv: CvResult, base_ch: dict,
           base_bad: dict[str, list[str]], scorer: Scorer,
           folds: _Folds, table, refined: bool, ranges, lib, min_fraction: float, alpha: float,
           floor_ss: dict[str, float] | None = None, floor_factor: float = 1.5,
           unexplained_factor: float = UNEXPLAINED_FACTOR) -> Candidate:
    """Scores, checks and notes of one fitted candidate."""
    frac = 1.0 - fit.rss / base.rss if base.rss > 0 else 0.0
    k_c = len([1 for e, _ in fit.free if e == name])
    n_eff = fit.n_eff
    dbic = n_eff * math.log(max(fit.rss, 1e-300) / max(base.rss, 1e-300)) + k_c * math.log(max(n_eff, 1.0))
    own = [p for p in fit.params if p.effect == name]
    cand = Candidate(name, "fitted", explained_fraction=frac, delta_bic=dbic, params=own, fit=fit, refined=refined)
    cvr = folds.cv(fit)
    cv = compare_cv(base_cv, cvr, fold_change(base.residual, fit.residual, folds.ids, len(base_cv.fold_rss)))
    cand.cv, cand.cv_result, cand.heldout_gain = cv, cvr, cv["gain"]
    ch = scorer.channel_rss(fit.residual)
    cand.channel_change = {c: (ch[c] / base_ch[c] - 1.0) if base_ch[c] > 0 else 0.0 for c in ch}
    own_dead = [d for d in fit.dead if d.startswith(name + ".")]
    # a candidate whose own parameters have no influence cannot be credited with what the joint
    # refit of the other parameters gained
    passes = (cv["gain"] >= min_fraction and cv["sign_p"] <= alpha and cv["informative_folds"] >= MIN_INFORMATIVE
              and len(own_dead) < len([1 for e, _ in fit.free if e == name]))
    cand.significant = bool(passes)
    notes = []
    if not refined:
        notes.append("screened only (explains little on the parameter grid); not refined")
    elif cv["gain"] >= min_fraction and cv["informative_folds"] < MIN_INFORMATIVE:
        notes.append(f"held-out gain {100 * cv['gain']:.1f} %, but it acts in only {cv['informative_folds']} of "
                     f"{cv['folds']} time folds: held-out confirmation needs it excited in at least "
                     f"{MIN_INFORMATIVE}; excitation that would: {info.reveal or 'unknown'}")
    elif cv["gain"] >= min_fraction and not passes:
        notes.append(f"held-out gain {100 * cv['gain']:.1f} % but not consistent over the time folds "
                     f"({cv['improved_folds']} of {cv['informative_folds']} informative folds improve, sign test "
                     f"p {cv['sign_p']:.2g}): it comes from part of the recording, not from an effect acting throughout")
    elif frac >= min_fraction and cv["gain"] < min_fraction:
        notes.append(f"explains {100 * frac:.1f} % in sample but only {100 * cv['gain']:.1f} % on held-out folds: "
                     f"it fits the noise or one stretch of the recording")
    principal = own[0] if own else None
    # a parameter the fit left at its neutral value, at the bound where the effect is absent, is
    # an absent part of the effect (the other motor's levels of a one-motor directional friction,
    # a yaw damping when yaw never moves): it is held there, and the identifiability is judged on
    # the effect's other parameters. Judged with them, a one-motor directional friction truth
    # fitted to 0.1 % (0.01998 / 0.00599 / 0 / 0 N m, held-out gain 75 % on 7 of 7 folds) was
    # 'cannot be identified': the absent levels' columns read 0 (the fit's finite-difference
    # step is relative to the bound-mapped value, 1e-21 at 1e-15: condition inf), or the
    # principal was the absent level, its interval wider than its value 4e-11 N m (left motor)
    neutral_own = _neutral(lib, {name})

    def _at_neutral(p: ParamEstimate) -> bool:
        nv = neutral_own.get(f"{name}.{p.name}")
        return nv is not None and (math.isclose(p.value, nv, rel_tol=1e-9, abs_tol=1e-12)
                                   or (p.at_bound and p.bound_value == nv))

    absent = [f"{name}.{p.name}" for p in own if _at_neutral(p)]
    live_own = [p for p in own if f"{name}.{p.name}" not in absent]
    # the effect's magnitude is determined when one of the parameters that are there is (its
    # interval narrower than its value); the others get a note. The first parameter alone read a
    # left-motor-only truth (0.009 / 0.017 N m, to 0.1 %) as 'not identifiable' through the
    # right motor's 2e-5 +- 6e-4 N m
    judged = min(live_own, key=lambda p: p.ls_relative_ci) if live_own else principal
    cond_own = fit.condition_of(name, skip=absent) if live_own else math.inf
    if not refined and base.jacobian_u.size and fit.jacobian_u.size:
        # a screened-only fit has its own columns only: judge its collinearity with the model's
        # free parameters against the base fit's Jacobian (the same residual, nearby parameters)
        cond_own = max(cond_own, projected_condition(fit.jacobian_u, base.jacobian_u))
    plateau = _plateau(table, fit.rss) if principal is not None and passes and \
        f"{name}.{principal.name}" in fit.dead else None
    if plateau is not None:
        spec = next(sp for e, sp in fit.free if e == name)
        lo_p, hi_p = plateau
        principal.ci_low, principal.ci_high = lo_p, (spec.upper if hi_p >= spec.upper else hi_p)
        principal.ci_source, principal.ci_note = CI_PLATEAU, "the screened error is flat over this interval"
        notes.append(f"{principal.name} not determined by this recording: values in "
                     f"[{principal.ci_low:.4g}, {principal.ci_high:.4g}] fit equally (no influence there); "
                     f"the effect itself is significant; excitation that would reveal the value: "
                     f"{info.reveal or 'unknown'}")
    elif not passes and any(d.startswith(name + ".") for d in fit.dead):
        notes.append(f"no detectable contribution at the fitted values ({', '.join(fit.dead)} without influence)")
    elif cond_own > 1e6 or principal is None:
        cand.identifiable = False
        notes.append(f"cannot be identified from this recording (its parameters' Jacobian is rank-deficient "
                     f"or collinear with the model's, condition {cond_own:.3g}); excitation that would "
                     f"reveal it: {info.reveal or 'unknown'}")
    elif passes and not judged.ls_relative_ci <= 1.0:
        cand.identifiable = False
        notes.append(f"cannot be identified from this recording (95 % CI of {judged.name} wider than "
                     f"the estimate); excitation that would reveal it: {info.reveal or 'unknown'}")
    elif passes:
        if absent:
            notes.append(f"{', '.join(a.split('.', 1)[1] for a in absent)} at the neutral value, the bound where "
                         f"that part of the effect is absent (or not excited): held there")
        wide = [p.name for p in live_own if p is not judged and p.ls_relative_ci > 1.0]
        if wide:
            notes.append(f"secondary parameter(s) {', '.join(wide)} poorly determined (95 % CI wider than the value)")
    # identifiability above is the least-squares (local information) rule the verdicts were
    # validated with; a value that moves more than itself between time folds is said, not judged
    if passes and principal is not None and plateau is None:
        unstable = [p.name for p in own if p.ls_relative_ci <= 1.0 < p.relative_ci]
        if unstable:
            notes.append(f"{', '.join(unstable)}: 95 % interval over the time folds (jackknife) wider than the "
                         f"value: the value moves that much between stretches of the recording")
    # a parameter of the base model already at a bound or implausible before this candidate is the
    # base model's problem (something is still missing), not this candidate's
    neutral = _neutral(lib, {e for e, _ in fit.free})
    flags = flag_params([p for p in fit.params if f"{p.effect}.{p.name}" not in base_bad], ranges, neutral) \
        if passes else []
    # clearly worse: up by more than WORSE_CHANNEL of its own sum of squares, and by a material share
    # (WORSE_CHANNEL) of what the fit gains in total: a trade, not a channel near its floor moving
    total_gain = max(base.rss - fit.rss, 0.0)
    worse = {c: v for c, v in cand.channel_change.items()
             if v > WORSE_CHANNEL and ch[c] - base_ch[c] > WORSE_CHANNEL * total_gain}
    if passes and worse:
        flags.append("makes " + ", ".join(f"{c} worse by {100 * v:.0f} %" for c, v in worse.items())
                     + ": it trades one channel against another, so it is not the missing physics")
    # a channel the base model explains to its noise floor (within floor_factor) that the candidate
    # pushes beyond unexplained_factor x its floor: whatever it gains elsewhere, the added physics
    # contradicts a channel that was right (a perfect model reads 0.9-2.0x the floor, so 3x is the
    # same line the verdict draws for "something is there"). The share-of-gain rule above misses it
    # when the channel's own scale makes its sum of squares small: a drive-gain drift outside the
    # library was 'missing: motor_electrical' (18 V) with the efforts pushed from 0.95x to 18x
    # their floor, 1.25 of a 14.8 total gain in the scorer's units
    spoiled = {c: (math.sqrt(base_ch[c] / floor_ss[c]), math.sqrt(ch[c] / floor_ss[c]))
               for c in ch if c not in worse and (floor_ss or {}).get(c, 0.0) > 0
               and base_ch[c] <= floor_factor ** 2 * floor_ss[c] and ch[c] > unexplained_factor ** 2 * floor_ss[c]}
    if passes and spoiled:
        flags.append("makes " + ", ".join(f"{c} read {b:.1f}x -> {a:.1f}x its noise floor" for c, (b, a) in spoiled.items())
                     + ": a channel the model already explained to the noise is spoiled, so it is not the missing physics")
    # the same in general: a channel the candidate leaves at or beyond unexplained_factor x its floor
    # with WORSENED_RMS x the base model's residual RMS or more. The share-of-gain rule above
    # weighs the channel by its own scale (std of its target): a torque ripple in the pitch angle
    # (0.3 N m, sin 9 q, outside the library) was 'missing: motor_friction' (0.0125 N m, held out
    # 81 % on 8 of 8 folds, all of it on pitch) with the yaw position pushed from 7.2x to 26.5x
    # its floor, a small sum of squares beside pitch's. A missing effect, added, explains what it
    # does and leaves the rest; it does not double another channel's distance from its floor
    worsened = {c: (math.sqrt(base_ch[c] / floor_ss[c]), math.sqrt(ch[c] / floor_ss[c]))
                for c in ch if c not in worse and c not in spoiled and (floor_ss or {}).get(c, 0.0) > 0
                and ch[c] >= unexplained_factor ** 2 * floor_ss[c] and ch[c] >= WORSENED_RMS ** 2 * base_ch[c]}
    if passes and worsened:
        flags.append("makes " + ", ".join(f"{c} read {b:.1f}x -> {a:.1f}x its noise floor" for c, (b, a) in worsened.items())
                     + f": it leaves a channel {WORSENED_RMS:g}x or more further from its floor, so it is not the "
                       f"missing physics")
    check = getattr(base.family, "check_candidate", None)
    if passes and check is not None:
        flags.extend(check(scorer.rec, name, fit.family.effects().get(name, {})))
    cand.flags = flags
    cand.found = bool(passes and cand.identifiable and not flags)
    if passes and flags:
        notes.append("significant, but not called found: " + "; ".join(flags))
    cand.note = "; ".join(notes)
    return cand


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

    @property
    def verdict(self) -> str:
        """The final verdict (the last diagnosis)."""
        return self.diagnoses[-1].verdict if self.diagnoses else ""

    @property
    def clues(self) -> dict:
        """The final model's clues (the last diagnosis's; each step's are in ``steps[i]["clues"]``)."""
        return self.diagnoses[-1].clues if self.diagnoses else {}


def improve(family: ModelFamily, rec: Recording, mode: str | None = None, *, fit_base: bool = False,
            max_steps: int = 6, horizon_s: float = 0.2, progress: Callable[[str], None] | None = None,
            **kw) -> ImproveResult:
    """Diagnose, add the effect found with its fitted values, refit every added effect (and the
    starting model's parameters under ``fit_base``) jointly with the next candidate, repeat until
    the verdict is not "missing"/"ambiguous" (or ``max_steps``). ``steps[0]`` is the starting
    (fitted) model; each step lists its parameters, the parameters held fixed and the flags."""
    mode = mode or default_mode(family, rec)
    diags: list[Diagnosis] = []
    steps: list[dict] = []
    current = family
    added: list[str] = []
    for i in range(max_steps + 1):
        d = diagnose(current, rec, mode, fit_base=fit_base, refit=added, horizon_s=horizon_s,
                     progress=progress, **kw)
        diags.append(d)
        if i == 0:
            steps.append({"step": 0, "effect": None, "params": [p.as_dict() for p in d.base.params],
                          "held_fixed": d.held, "verdict": d.verdict,
                          "metrics": metrics_summary(d.base_family, rec, mode, horizon_s),
                          "floor_ratio": d.floor_ratio, "clues": d.clues})
        else:  # this diagnosis's base is the previous step's model, refitted
            steps[-1]["verdict_after"] = d.verdict
            steps[-1]["floor_ratio"] = d.floor_ratio
            steps[-1]["clues"] = d.clues  # the clues of the model this step made (refitted)
        if d.best is None or i == max_steps:
            current = d.base_family
            break
        current = d.improved_family
        added.append(d.best.effect)
        fit = d.best.fit
        held = held_fixed(current.effects(), current.library(), fit.free, fit_overrides(current), fit_base, added)
        steps.append({"step": i + 1, "effect": d.best.effect, "verdict": d.verdict,
                      "params": [p.as_dict() for p in fit.params], "held_fixed": held,
                      "explained_fraction": d.best.explained_fraction, "heldout_gain": d.best.heldout_gain,
                      "cv": d.best.cv, "flags": list(d.flags),
                      "ambiguous_with": d.rival.effect if d.rival is not None else None,
                      "metrics": metrics_summary(current, rec, mode, horizon_s)})
        if progress:
            progress(f"improve: step {i + 1} added {d.best.effect}: nrmse {steps[-1]['metrics']['nrmse']:.4f}")
    return ImproveResult(current, steps, diags)
