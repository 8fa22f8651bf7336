"""Error metrics and residual tests (no model knowledge; plain arrays).

Definitions (e = y - y_hat, over finite samples only):

- ``nrmse``: RMS(e) / std(y), dimensionless; 0 is perfect, 1 is as bad as predicting the mean.
- ``fit_percent``: 100 (1 - ||e|| / ||y - mean(y)||)  (the System Identification Toolbox "fit").
- ``relative_error``: ||e|| / ||y||  (the EMPS benchmark's relative force error).
- ``autocorrelation`` / ``whiteness``: normalised autocorrelation of e for lags 1..L, compared with
  the band +-z/sqrt(N) that holds 95 % (z = 1.96) of the lags of white noise.
- ``cross_correlation``: normalised cross-correlation of e with an input u for lags -L..L.
- ``effective_sample_size``: N / (1 + 2 sum_k rho_k), the number of independent samples a correlated
  residual is worth (sum over the initial positive sequence of the autocorrelation).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["nrmse", "fit_percent", "relative_error", "autocorrelation", "whiteness",
           "cross_correlation", "effective_sample_size", "Whiteness", "channel_metrics"]


def _pair(y: np.ndarray, y_hat: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    y = np.asarray(y, dtype=float)
    y_hat = np.asarray(y_hat, dtype=float)
    ok = np.isfinite(y) & np.isfinite(y_hat)
    return y[ok], y_hat[ok]


def nrmse(y: np.ndarray, y_hat: np.ndarray) -> float:
    """RMS(y - y_hat) / std(y) over finite samples (dimensionless)."""
    y, y_hat = _pair(y, y_hat)
    sd = float(np.std(y))
    if len(y) == 0 or sd == 0.0:
        return float("nan")
    return float(np.sqrt(np.mean((y - y_hat) ** 2)) / sd)


def fit_percent(y: np.ndarray, y_hat: np.ndarray) -> float:
    """100 (1 - ||y - y_hat|| / ||y - mean y||), percent."""
    y, y_hat = _pair(y, y_hat)
    den = float(np.linalg.norm(y - np.mean(y))) if len(y) else 0.0
    if den == 0.0:
        return float("nan")
    return float(100.0 * (1.0 - np.linalg.norm(y - y_hat) / den))


def relative_error(y: np.ndarray, y_hat: np.ndarray) -> float:
    """||y - y_hat|| / ||y|| (dimensionless)."""
    y, y_hat = _pair(y, y_hat)
    den = float(np.linalg.norm(y))
    if den == 0.0:
        return float("nan")
    return float(np.linalg.norm(y - y_hat) / den)


def autocorrelation(e: np.ndarray, max_lag: int) -> np.ndarray:
    """Normalised autocorrelation rho_k, k = 0..max_lag (rho_0 = 1), of the finite samples of e."""
    e = np.asarray(e, dtype=float)
    e = e[np.isfinite(e)]
    e = e - e.mean()
    n = len(e)
    max_lag = int(min(max_lag, n - 1))
    if n < 2:
        return np.ones(1)
    nfft = 1 << int(np.ceil(np.log2(2 * n)))
    f = np.fft.rfft(e, nfft)
    acov = np.fft.irfft(f * np.conj(f), nfft)[: max_lag + 1]
    if acov[0] <= 0:
        return np.concatenate([[1.0], np.zeros(max_lag)])
    return acov / acov[0]


@dataclass(frozen=True)
class Whiteness:
    """Result of the whiteness test: lags 1..L, their rho, the band and the fraction inside it."""

    lags: np.ndarray
    rho: np.ndarray
    band: float
    fraction_inside: float

    @property
    def white(self) -> bool:
        """True if at least 95 % of the lags lie in the band (allowing a small sampling margin)."""
        return self.fraction_inside >= 0.9


def whiteness(e: np.ndarray, max_lag: int = 50, z: float = 1.96) -> Whiteness:
    """Autocorrelation of e for lags 1..max_lag with its +-z/sqrt(N) band."""
    e = np.asarray(e, dtype=float)
    n = int(np.isfinite(e).sum())
    rho = autocorrelation(e, max_lag)[1:]
    band = z / np.sqrt(max(n, 1))
    inside = float(np.mean(np.abs(rho) <= band)) if len(rho) else float("nan")
    return Whiteness(np.arange(1, len(rho) + 1), rho, float(band), inside)


def cross_correlation(e: np.ndarray, u: np.ndarray, max_lag: int = 50) -> tuple[np.ndarray, np.ndarray]:
    """Normalised cross-correlation r_eu(k) = sum e(t) u(t-k) / (N sd_e sd_u) for k = -L..L.

    Positive k: the residual follows the input by k samples. Returns (lags, r). Band: +-1.96/sqrt(N).
    """
    e = np.asarray(e, dtype=float)
    u = np.asarray(u, dtype=float)
    ok = np.isfinite(e) & np.isfinite(u)
    e = e[ok] - e[ok].mean()
    u = u[ok] - u[ok].mean()
    n = len(e)
    lags = np.arange(-max_lag, max_lag + 1)
    den = n * e.std() * u.std()
    if n < 2 or den == 0.0:
        return lags, np.zeros(len(lags))
    r = np.empty(len(lags))
    for i, k in enumerate(lags):
        if k >= 0:
            r[i] = np.dot(e[k:], u[: n - k])
        else:
            r[i] = np.dot(e[: n + k], u[-k:])
    return lags, r / den


def effective_sample_size(e: np.ndarray, max_lag: int | None = None) -> float:
    """N / (1 + 2 sum_{k>=1} rho_k), summing rho_k while it stays positive (Geyer's initial
    positive sequence); clipped to [1, N]. White noise gives about N, an AR(1) with coefficient a
    about N (1 - a)/(1 + a)."""
    e = np.asarray(e, dtype=float)
    n = int(np.isfinite(e).sum())
    if n < 3:
        return float(max(n, 1))
    max_lag = int(max_lag or min(n - 1, max(100, n // 10)))
    rho = autocorrelation(e, max_lag)[1:]
    neg = np.nonzero(rho <= 0.0)[0]
    stop = int(neg[0]) if len(neg) else len(rho)
    tau = 1.0 + 2.0 * float(np.sum(rho[:stop]))
    return float(np.clip(n / max(tau, 1e-12), 1.0, n))


def channel_metrics(y: np.ndarray, y_hat: np.ndarray) -> dict[str, float]:
    """nrmse, fit %, relative error and RMS error (channel units) of one channel."""
    yy, yh = _pair(y, y_hat)
    return {"nrmse": nrmse(yy, yh), "fit_percent": fit_percent(yy, yh),
            "relative_error": relative_error(yy, yh),
            "rms": float(np.sqrt(np.mean((yy - yh) ** 2))) if len(yy) else float("nan")}
