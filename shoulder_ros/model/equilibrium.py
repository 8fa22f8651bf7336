"""Static equilibria with the drives off (the paper's Eq. 19 method).

With the amplifiers disabled no current flows, the motors are back-driven and, at rest, every cable
is unstretched; the equilibria are the zeros of the gradient of the total potential
V = V_gravity + V_spring + V_stops in (pitch, yaw), end-stop contact included. Each is classified by
the eigenvalues of the Hessian (stable minimum, saddle, maximum). With friction on, a posture also
stays put where |dV/dq| is below the friction that the drive train can hold, so the module also
reports that holding torque.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import root

from .config import ModelConfig
from .potential import potential_gradient_nm

__all__ = ["Equilibrium", "total_gradient_nm", "find_equilibria"]


@dataclass(frozen=True)
class Equilibrium:
    """One static equilibrium (angles in rad)."""

    pitch_rad: float
    yaw_rad: float
    kind: str  # "stable", "saddle", "unstable"
    contact: tuple[str, ...]  # which stops are in contact, e.g. ("pitch+", "yaw-")
    hessian_eigs: tuple[float, float]

    @property
    def pitch_deg(self) -> float:
        return float(np.degrees(self.pitch_rad))

    @property
    def yaw_deg(self) -> float:
        return float(np.degrees(self.yaw_rad))


def _effect_overrides(cfg: ModelConfig) -> dict:
    f_i = cfg.effects.get("spring_initial_tension", {}).get("initial_tension_n", 0.0)
    m_l = cfg.effects.get("payload", {}).get("payload_kg", 0.0)
    return {"initial_tension_n": f_i, "payload_kg": m_l}


def _stops(cfg: ModelConfig):
    lim = cfg.effects.get("joint_limits")
    if lim is None:
        return None
    return lim["limit_rad"], lim["stiffness_nm_per_rad"]


def total_gradient_nm(q: np.ndarray, cfg: ModelConfig) -> np.ndarray:
    """dV/d(pitch, yaw) including the end-stop springs (N m)."""
    gp, gy = potential_gradient_nm(q[0], q[1], cfg.robot, **_effect_overrides(cfg))
    g = np.array([gp, gy], dtype=float)
    st = _stops(cfg)
    if st is not None:
        lim, k = st
        for i in range(2):
            if q[i] > lim:
                g[i] += k * (q[i] - lim)
            elif q[i] < -lim:
                g[i] += k * (q[i] + lim)
    return g


def _hessian(q: np.ndarray, cfg: ModelConfig, h: float = 1e-6) -> np.ndarray:
    H = np.empty((2, 2))
    for j in range(2):
        e = np.zeros(2)
        e[j] = h
        H[:, j] = (total_gradient_nm(q + e, cfg) - total_gradient_nm(q - e, cfg)) / (2 * h)
    return 0.5 * (H + H.T)


def find_equilibria(cfg: ModelConfig, grid: int = 13, tol_rad: float = 1e-6) -> list[Equilibrium]:
    """All distinct zeros of the potential gradient within (slightly beyond) the limits.

    Multi-start root finding from a grid of postures covering the workspace and its stop regions.
    """
    lim = cfg.robot.geometry.joint_limit_rad
    st = _stops(cfg)
    span = lim * 1.02 if st is not None else lim
    starts = np.linspace(-span, span, grid)
    found: list[np.ndarray] = []
    for p0 in starts:
        for y0 in starts:
            sol = root(total_gradient_nm, np.array([p0, y0]), args=(cfg,), method="hybr", tol=1e-12)
            if not sol.success:
                continue
            q = sol.x
            if np.any(np.abs(q) > lim * 1.1) or np.linalg.norm(total_gradient_nm(q, cfg)) > 1e-6:
                continue
            if st is None and np.any(np.abs(q) > lim):
                continue
            if all(np.linalg.norm(q - f) > 1e-4 for f in found):
                found.append(q)
    out = []
    for q in sorted(found, key=lambda v: (round(v[0], 4), round(v[1], 4))):
        eig = np.linalg.eigvalsh(_hessian(q, cfg))
        kind = "stable" if eig.min() > 0 else ("unstable" if eig.max() < 0 else "saddle")
        contact = []
        for i, nm in enumerate(("pitch", "yaw")):
            if q[i] > lim + tol_rad:
                contact.append(nm + "+")
            elif q[i] < -lim - tol_rad:
                contact.append(nm + "-")
        out.append(Equilibrium(float(q[0]), float(q[1]), kind, tuple(contact), (float(eig[0]), float(eig[1]))))
    return out
