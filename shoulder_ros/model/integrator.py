"""Compiled fixed-step integrator for the plant: classical RK4 with sub-steps per input sample.

Why RK4 with a fixed sub-step, not an implicit solver: the stiffest parts of this system are the
current loop (real poles near -12,500 1/s and -2,300 1/s) and the drive-side cable modes (360-530 Hz,
|lambda| up to about 3,400 1/s). RK4's stability region reaches -2.78 on the real axis and +-2.83 on
the imaginary axis, so a 100 us sub-step (lambda h = -1.25 for the current loop, 0.34 for the
cable modes) is stable and, the modes being lightly excited, accurate far below the 1e-5 rad target
(see test_integrator_accuracy). The input is held over each sample (zero-order hold, as a digital
drive applies it) so every sample interval is smooth and a one-step method loses no order at the
sample boundaries. An implicit method would need a Jacobian factorisation per step and buys nothing
at these step sizes.

Default sub-steps (see :func:`substep_s`): 1 ms (one step per 1 kHz sample) for the rigid model
with an ideal drive; 200 us for the flexible model with an ideal drive; 100 us whenever the PI
current loop is simulated.
"""
from __future__ import annotations

import numpy as np
from numba import njit

from .dynamics import rhs_flexible, rhs_rigid
from .layout import (EA, IA, IND, IYY, IZZ, JM, JPL, JW, KPI, LS1, LS2, LSD, NY, R1A, R1B, R2A, R2B, RD, RES,
                     U_ENABLED, X_I_FLEX, X_I_RIGID, X_Z_FLEX, X_Z_RIGID)

__all__ = ["simulate_kernel", "substep_s"]


def substep_s(flexible: bool, electrical: bool, P: np.ndarray | None = None) -> float:
    """Largest RK4 sub-step (s) for a structure (see module docstring).

    With the flexible structure the step also honours omega_max h <= 1, omega_max a Gershgorin
    bound on the cable modes from the parameter vector ``P`` (so stiffer cables get smaller steps);
    with the current loop, (R + K_pi)/L h <= 1.5 (RK4 is stable to 2.78 on the real axis).
    """
    h = 2.0e-4 if flexible else 1.0e-3
    if P is not None and flexible:
        h = min(h, 1.0 / _omega_bound(P))
    if electrical:
        lam = 1.0e4 if P is None else (P[RES] + P[KPI]) / P[IND]
        h = min(h, 1.5 / lam)
    return h


def _omega_bound(P: np.ndarray) -> float:
    """Gershgorin bound (rad/s) on the undamped cable-mode frequencies of the flexible plant."""
    k1 = P[EA] / P[LS1]
    k2 = P[EA] / P[LS2]
    kd = P[EA] / P[LSD]
    c1 = 2 * k1 * P[R1A] * P[R1B]
    c2 = 2 * k2 * P[R2A] * P[R2B]
    motor = (2 * k1 * P[R1A] ** 2 + c1) / P[JM]
    winch = (2 * k1 * P[R1B] ** 2 + 2 * k2 * P[R2A] ** 2 + c1 + c2) / P[JW]
    kdiff = 2 * kd * P[RD] ** 2
    pulley = (2 * k2 * P[R2B] ** 2 + kdiff + c2 + 2 * kdiff) / P[JPL]
    link = 4 * kdiff / min(P[IA] + P[IZZ], P[IYY])
    return float(np.sqrt(max(motor, winch, pulley, link)))


@njit(cache=True, error_model="numpy")
def _rhs(flex, x, u, P, tab, dx, y):
    """The structure's right-hand side (a branch, so that one cached kernel serves both)."""
    if flex:
        rhs_flexible(x, u, P, tab, dx, y)
    else:
        rhs_rigid(x, u, P, tab, dx, y)


@njit(cache=True, error_model="numpy")
def simulate_kernel(x0, U, dt, nsub, P, tab, flex, reset_idx, reset_x, Y, Xout):
    """Integrate over the samples of ``U`` (N x NU), writing outputs ``Y`` (N x NY) at each sample.

    Sample k: Y[k] = outputs at the state x_k under input U[k]; then x advances over dt with U[k]
    held, in ``nsub`` RK4 steps. ``reset_idx`` (sorted sample indices) and ``reset_x`` re-set the
    state at those samples (short-horizon prediction). If ``Xout`` has N+1 rows the state after
    each sample is stored there (row 0 = initial state). Returns the final state.
    """
    n = U.shape[0]
    nx = x0.shape[0]
    x = x0.copy()
    k1 = np.empty(nx)
    k2 = np.empty(nx)
    k3 = np.empty(nx)
    k4 = np.empty(nx)
    xt = np.empty(nx)
    noy = np.empty(0)
    h = dt / nsub
    ii = X_I_FLEX if flex else X_I_RIGID
    iz = X_Z_FLEX if flex else X_Z_RIGID
    store = Xout.shape[0] == n + 1
    if store:
        Xout[0, :] = x
    r = 0
    nr = reset_idx.shape[0]
    for k in range(n):
        while r < nr and reset_idx[r] == k:
            # keep the energy accumulators continuous across re-sets
            win, wdiss = x[nx - 2], x[nx - 1]
            x[:] = reset_x[r]
            x[nx - 2] = win
            x[nx - 1] = wdiss
            r += 1
        u = U[k]
        if u[U_ENABLED] < 0.5:
            # a disabled amplifier carries no current and its integrators are cleared
            x[ii] = 0.0
            x[ii + 1] = 0.0
            x[iz] = 0.0
            x[iz + 1] = 0.0
        _rhs(flex, x, u, P, tab, k1, Y[k])
        for s in range(nsub):
            if s > 0:
                _rhs(flex, x, u, P, tab, k1, noy)
            for j in range(nx):
                xt[j] = x[j] + 0.5 * h * k1[j]
            _rhs(flex, xt, u, P, tab, k2, noy)
            for j in range(nx):
                xt[j] = x[j] + 0.5 * h * k2[j]
            _rhs(flex, xt, u, P, tab, k3, noy)
            for j in range(nx):
                xt[j] = x[j] + h * k3[j]
            _rhs(flex, xt, u, P, tab, k4, noy)
            for j in range(nx):
                x[j] += h * (k1[j] + 2.0 * k2[j] + 2.0 * k3[j] + k4[j]) / 6.0
        if store:
            Xout[k + 1, :] = x
    return x


@njit(cache=True, error_model="numpy")
def outputs_kernel(X, U, P, tab, flex, Y):
    """Outputs Y[k] of states X[k] under inputs U[k] (no integration)."""
    nx = X.shape[1]
    dx = np.empty(nx)
    for k in range(X.shape[0]):
        _rhs(flex, X[k], U[k], P, tab, dx, Y[k])


def derivative_kernel(x, u, P, tab, flex):
    """State derivative at one point (for equilibria and tests)."""
    dx = np.empty(x.shape[0])
    (rhs_flexible if flex else rhs_rigid)(x, u, P, tab, dx, np.empty(0))
    return dx


_ = NY  # re-exported size, used by plant.py
