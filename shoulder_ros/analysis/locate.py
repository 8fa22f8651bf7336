"""Where and when a model fails (DESIGN.md section 5, step 3): worst time windows, the residual
binned against state signals (velocity: reversals; transmitted torque/force; position: pitch, yaw),
and the residual spectrum with its peaks."""
from __future__ import annotations

import warnings
from typing import Mapping

import numpy as np
from scipy.signal import find_peaks, welch

from shoulder_ros.analysis.family import ModelFamily, Recording

__all__ = ["worst_windows", "binned", "spectrum", "locate_signals_of", "locate"]


def worst_windows(t: np.ndarray, e: np.ndarray, window_s: float = 0.5, top: int = 5) -> list[dict]:
    """The ``top`` non-overlapping windows with the largest residual RMS: start/stop (s), rms."""
    t = np.asarray(t, float)
    e = np.asarray(e, float)
    dt = float(np.median(np.diff(t))) if len(t) > 1 else 1.0
    w = max(1, int(round(window_s / dt)))
    n = len(e) // w
    if n == 0:
        return []
    blocks = np.where(np.isfinite(e[: n * w]), e[: n * w], np.nan).reshape(n, w)
    with np.errstate(all="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # a window with no scored sample (standstill)
        rms = np.sqrt(np.nanmean(blocks ** 2, axis=1))
    rms = np.nan_to_num(rms, nan=-1.0)
    order = np.argsort(rms)[::-1][:top]
    total = float(np.sqrt(np.nanmean(e ** 2))) if np.isfinite(e).any() else float("nan")
    return [{"start_s": float(t[i * w]), "stop_s": float(t[min((i + 1) * w, len(t) - 1)]),
             "rms": float(rms[i]), "ratio_to_overall": float(rms[i] / total) if total else float("nan")}
            for i in order if rms[i] >= 0]


def binned(x: np.ndarray, e: np.ndarray, bins: int = 21, symmetric: bool = False) -> dict:
    """Residual mean and RMS in quantile bins of ``x`` (``symmetric``: equal-width bins about 0,
    which shows a step at x = 0, the mark of friction at velocity reversals)."""
    x = np.asarray(x, float)
    e = np.asarray(e, float)
    ok = np.isfinite(x) & np.isfinite(e)
    x, e = x[ok], e[ok]
    if len(x) < bins:
        return {"centers": [], "mean": [], "rms": [], "count": []}
    if symmetric:
        lim = float(np.percentile(np.abs(x), 99))
        edges = np.linspace(-lim, lim, bins + 1)
    else:
        edges = np.unique(np.percentile(x, np.linspace(0, 100, bins + 1)))
    idx = np.clip(np.digitize(x, edges) - 1, 0, len(edges) - 2)
    centers, mean, rms, count = [], [], [], []
    for b in range(len(edges) - 1):
        sel = idx == b
        if sel.sum() == 0:
            continue
        centers.append(float(0.5 * (edges[b] + edges[b + 1])))
        mean.append(float(e[sel].mean()))
        rms.append(float(np.sqrt(np.mean(e[sel] ** 2))))
        count.append(int(sel.sum()))
    return {"centers": centers, "mean": mean, "rms": rms, "count": count}


def spectrum(e: np.ndarray, dt: float, n_peaks: int = 5) -> dict:
    """Welch PSD of the residual and its largest peaks (frequency in Hz, PSD in unit^2/Hz)."""
    e = np.asarray(e, float)
    e = np.nan_to_num(e - np.nanmean(e), nan=0.0)
    nper = int(min(len(e), max(256, 2 ** int(np.log2(max(len(e) // 8, 2))))))
    f, p = welch(e, fs=1.0 / dt, nperseg=nper)
    pk, _ = find_peaks(p, prominence=np.max(p) * 0.05 if len(p) else 0.0)
    pk = pk[np.argsort(p[pk])[::-1][:n_peaks]]
    return {"freq_hz": f, "psd": p, "peaks_hz": [float(f[i]) for i in pk], "peak_psd": [float(p[i]) for i in pk]}


def locate_signals_of(family: ModelFamily, rec: Recording) -> dict[str, np.ndarray]:
    """Signals to bin against: the family's optional ``locate_signals(rec)``, else every recorded
    velocity, effort and position channel."""
    fn = getattr(family, "locate_signals", None)
    if fn is not None:
        return {k: np.asarray(v, float) for k, v in fn(rec).items()}
    out = {}
    for c, v in rec.channels.items():
        if c.rsplit("/", 1)[-1] in ("velocity", "effort", "position"):
            out[c] = np.asarray(v, float)
    return out


def locate(family: ModelFamily, rec: Recording, residual: Mapping[str, np.ndarray],
           window_s: float = 0.5) -> dict[str, dict]:
    """Worst windows, binned residuals and spectrum per residual channel."""
    sig = locate_signals_of(family, rec)
    out = {}
    for c, e in residual.items():
        out[c] = {"worst_windows": worst_windows(rec.t, e, window_s),
                  "binned": {name: binned(x, e, symmetric=("velocity" in name)) for name, x in sig.items()},
                  "spectrum": spectrum(e, rec.dt)}
    return out
