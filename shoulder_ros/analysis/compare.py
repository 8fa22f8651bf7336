"""Compare a model with a recording: replay in each residual mode, per-channel error metrics,
residual whiteness and residual-input cross-correlation (DESIGN.md section 5, step 2)."""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

from shoulder_ros.analysis.family import MODES, ModelFamily, Recording
from shoulder_ros.analysis.identify import targets_of
from shoulder_ros.analysis.metrics import channel_metrics, cross_correlation, whiteness

__all__ = ["ModeComparison", "compare_mode", "compare", "supported_modes", "skipped_modes", "mode_refusal", "input_channels_of",
           "default_mode"]

# why a model may not offer a mode (the family's ``modes()`` leaves it out)
_WHY_NOT = {
    "inverse_dynamics": ("inverse dynamics needs a rigid model with an ideal drive and no user torque effect "
                         "(with cable compliance, a drive model or a user torque effect the motor torque depends "
                         "on states that are not measured); short-horizon prediction and free run score this model"),
}


def supported_modes(family: ModelFamily, rec: Recording) -> list[str]:
    """Modes the family offers (optional ``modes()``, default all) that score a channel of ``rec``."""
    fn = getattr(family, "modes", None)
    modes = list(fn()) if fn is not None else list(MODES)
    return [m for m in modes if family.output_channels(rec, m)]


def skipped_modes(family: ModelFamily, rec: Recording) -> dict[str, str]:
    """Modes of :data:`MODES` that are not scored for ``family`` on ``rec``, each with a one-line reason."""
    fn = getattr(family, "modes", None)
    offered = list(fn()) if fn is not None else list(MODES)
    out = {}
    for m in MODES:
        if m not in offered:
            out[m] = _WHY_NOT.get(m, "the model does not offer this mode")
        elif not family.output_channels(rec, m):
            out[m] = "the recording has none of the channels this mode scores"
    return out


def mode_refusal(family: ModelFamily, mode: str | None) -> str | None:
    """None when ``mode`` is None or the family offers it, else the one-line reason it does not."""
    if mode is None:
        return None
    fn = getattr(family, "modes", None)
    offered = list(fn()) if fn is not None else list(MODES)
    if mode in offered:
        return None
    return f"--mode {mode} is not available for this model: {_WHY_NOT.get(mode, 'the model does not offer it')}"


def default_mode(family: ModelFamily, rec: Recording) -> str:
    """The family's preferred diagnosis mode (optional attribute ``default_mode``), else the first
    supported of inverse_dynamics, short_horizon, free_run."""
    modes = supported_modes(family, rec)
    pref = getattr(family, "default_mode", None)
    if pref in modes:
        return pref
    for m in ("inverse_dynamics", "short_horizon", "free_run"):
        if m in modes:
            return m
    raise ValueError("the model scores no channel of this recording")


def input_channels_of(family: ModelFamily, rec: Recording) -> list[str]:
    """Input channels (optional ``input_channels(rec)``, default the ``motor_driver/applied/*/effort``)."""
    fn = getattr(family, "input_channels", None)
    if fn is not None:
        return [c for c in fn(rec) if c in rec.channels]
    return [c for c in rec.channels if c.startswith("motor_driver/applied/") and c.endswith("/effort")]


@dataclass
class ModeComparison:
    """One mode's replay: targets, predictions, residuals (NaN where not scored) and metrics."""

    mode: str
    targets: dict[str, np.ndarray]
    predicted: dict[str, np.ndarray]
    residual: dict[str, np.ndarray]
    metrics: dict[str, dict[str, float]]
    overall_nrmse: float
    whiteness: dict[str, dict] = field(default_factory=dict)
    cross: dict[str, dict] = field(default_factory=dict)

    def summary(self) -> dict:
        return {"channels": self.metrics, "nrmse": self.overall_nrmse,
                "whiteness": {c: {"fraction_inside": w["fraction_inside"], "band": w["band"]}
                              for c, w in self.whiteness.items()},
                "max_cross_correlation": {c: float(np.max(np.abs(x["r"]))) for c, x in self.cross.items()}}


def overall(metrics: dict[str, dict[str, float]]) -> float:
    """Overall NRMSE: RMS over channels of the per-channel NRMSE."""
    vals = [m["nrmse"] for m in metrics.values() if np.isfinite(m["nrmse"])]
    return float(np.sqrt(np.mean(np.square(vals)))) if vals else float("nan")


def compare_mode(family: ModelFamily, rec: Recording, mode: str, horizon_s: float = 0.2,
                 max_lag: int = 50, tests: bool = True) -> ModeComparison:
    """Replay ``rec`` through ``family`` in ``mode`` and score every output channel."""
    tg = targets_of(family, rec, mode)
    pred = family.predict(rec, mode, horizon_s)
    res, met, wh, cr = {}, {}, {}, {}
    inputs = input_channels_of(family, rec) if tests else []
    for c, y in tg.items():
        p = np.asarray(pred[c], dtype=float)
        e = np.where(np.isfinite(y) & np.isfinite(p), y - p, np.nan)
        res[c] = e
        met[c] = channel_metrics(y, p)
        if tests and int(np.isfinite(e).sum()) > 2 * max_lag + 2:  # the tests need more samples than lags
            w = whiteness(e, max_lag)
            wh[c] = {"lags": w.lags, "rho": w.rho, "band": w.band, "fraction_inside": w.fraction_inside}
            for u in inputs:
                lags, r = cross_correlation(e, rec.channels[u], max_lag)
                cr[f"{c} x {u}"] = {"lags": lags, "r": r, "band": w.band}
    return ModeComparison(mode, tg, {c: np.asarray(pred[c], dtype=float) for c in tg}, res, met, overall(met), wh, cr)


def compare(family: ModelFamily, rec: Recording, modes: Sequence[str] | None = None,
            horizon_s: float = 0.2, max_lag: int = 50) -> dict[str, ModeComparison]:
    """:func:`compare_mode` for every supported mode (or the given ones; ValueError with the reason
    when a given mode is not supported by the model: see :func:`skipped_modes`)."""
    if modes:
        modes = list(modes)
        bad = {m: why for m, why in skipped_modes(family, rec).items() if m in modes}
        if bad:
            raise ValueError("; ".join(f"{m} not available: {why}" for m, why in bad.items()))
    else:
        modes = supported_modes(family, rec)
    return {m: compare_mode(family, rec, m, horizon_s, max_lag) for m in modes}
