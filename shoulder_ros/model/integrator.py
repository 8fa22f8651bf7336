"""Compiled fixed-step integrator for the plant: RK4 sub-steps per input sample, with the
current loop integrated exactly (Lawson / integrating-factor RK4).

The stiffest parts of this system are the current loop (real poles near -12,500 1/s and
-2,300 1/s) and the drive-side cable modes (360-530 Hz, |lambda| up to about 3,400 1/s). Classical
RK4 would need about 100 us sub-steps for the current loop. Instead, each motor's (current,
integrator) pair is linear between voltage-saturation events, so the step integrates it exactly:
Lawson RK4 on x' = A (x - x*) + N(x), with A the loop's 2x2 matrix in the current regime (linear or
saturated), x* its fixed point for the held set-point and back-EMF, and N the non-stiff remainder
(mechanics, back-EMF changes). A step in which a loop enters or leaves saturation is redone with
classical RK4 at sub-steps short enough for the loop. The mechanics then set the step:
omega_max h <= 1 with a Gershgorin bound on the cable modes (200 us at the defaults), 1 ms for the
rigid model. Inputs are held per sample (a digital drive's zero-order hold), so every sample
interval is smooth and a one-step method loses no order at sample boundaries. An implicit method
would need a Jacobian factorisation per step and buys nothing at these step sizes.

Accuracy: within 1e-5 rad of DOP853 (rtol 1e-10) over 1 s of a 2-40 Hz multisine for the full and
nominal models (test_model_integrator).
"""
from __future__ import annotations

import numpy as np
from numba import njit

from .dynamics import rhs_flexible, rhs_rigid
from .layout import (EA, GAIN_R, NU, NX_RIGID, R_DPITCH, R_DYAW, R_PITCH, R_YAW, U_CMD_L, U_CMD_R,
                     IA, IMAX, IND, IYY, IZZ, JM, JPL, JW, KII, KPI, KT, LS1, LS2, LSD, NY, R1A, R1B,
                     R2A, R2B,
                     RD, RES, KE, VBUS,
                     U_ENABLED, X_I_FLEX, X_I_RIGID, X_Z_FLEX, X_Z_RIGID)

__all__ = ["simulate_kernel", "substep_s", "inverse_dynamics_kernel"]


def substep_s(flexible: bool, electrical: bool, P: np.ndarray | None = None) -> float:
    """Largest sub-step (s) for a structure (see module docstring).

    Flexible structure: omega_max h <= 1, omega_max a Gershgorin bound on the cable modes from the
    parameter vector ``P`` (stiffer cables get smaller steps), at most 200 us. Rigid: 1 ms. The
    current loop no longer limits the step: it is integrated exactly by the Lawson scheme, and its
    back-EMF coupling (sqrt(K_t K_e / (L J_m)), about 800 rad/s) is slower than the cable modes.
    ``electrical`` is kept for the rigid structure, where 500 us resolves that coupling.
    """
    h = 2.0e-4 if flexible else 1.0e-3
    if P is not None and flexible:
        h = min(h, 1.0 / _omega_bound(P))
    if electrical and not flexible:
        h = min(h, 5.0e-4)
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
    """The structure's right-hand side (a branch, so that one cached kernel serves both); a call."""
    if flex:
        rhs_flexible(x, u, P, tab, dx, y)
    else:
        rhs_rigid(x, u, P, tab, dx, y)


# The same right-hand sides inlined (numba IR) at the one call site of the stepping loop: a call
# boundary costs about a third of a rigid evaluation (argument marshalling of six arrays), and one
# call site per structure keeps the compile time of the inlined kernel moderate (see _kernel_rigid).
_rhs_flexible_inline = njit(cache=True, fastmath=True, error_model="numpy", inline="always")(rhs_flexible.py_func)
_rhs_rigid_inline = njit(cache=True, fastmath=True, error_model="numpy", inline="always")(rhs_rigid.py_func)


@njit(cache=True, error_model="numpy")
def _elec_mode(x, u, P, ii, iz, m, omega, xs):
    """Regime of motor m's PI loop (0 linear, 1 voltage-saturated) and its fixed point into ``xs``.

    The Lawson step integrates y = x - x* exactly, x* the fixed point of the current loop for the
    held set-point and the back-EMF at the sub-step's start: linear: i* = i_ref,
    z* = (R i_ref + K_e omega)/K_ii; saturated: i* = (+-V_bus - K_e omega)/R (z held), K_e scaled
    by the motor's drive gain (``drive_gain_error``, 1 otherwise) as in the right-hand side.
    Shifting by x* keeps the large constant forcing out of the explicit remainder.
    """
    ke = P[KE] * P[GAIN_R + m]
    i_ref = min(max(u[m] / P[KT], -P[IMAX]), P[IMAX])
    u_free = P[KPI] * (i_ref - x[ii + m]) + P[KII] * x[iz + m]
    if abs(u_free) > P[VBUS]:
        v = P[VBUS] if u_free > 0 else -P[VBUS]
        xs[ii + m] = (v - ke * omega) / P[RES]
        xs[iz + m] = x[iz + m]
        return 1
    xs[ii + m] = i_ref
    xs[iz + m] = (P[RES] * i_ref + ke * omega) / P[KII] if P[KII] > 0 else x[iz + m]
    return 0


@njit(cache=True, error_model="numpy")
def _elec_mul(EL, w, x, out, ii, iz, modes):
    """out[elec] = M[mode] @ x[elec] with M = EL[w] for both motors' (current, integrator) pairs;
    the other entries of ``out`` are left as they are. (Indexing EL directly, no views: a view is
    a reference-counted object, and these run several times per sub-step.)"""
    for m in range(2):
        a = x[ii + m]
        b = x[iz + m]
        md = modes[m]
        out[ii + m] = EL[w, md, 0, 0] * a + EL[w, md, 0, 1] * b
        out[iz + m] = EL[w, md, 1, 0] * a + EL[w, md, 1, 1] * b


@njit(cache=True, error_model="numpy")
def _elec_mul_state(EL, w, x, out, xs, ii, iz, modes):
    """out[elec] = x*[elec] + M[mode] @ (x - x*)[elec], M = EL[w] (propagate a state)."""
    for m in range(2):
        a = x[ii + m] - xs[ii + m]
        b = x[iz + m] - xs[iz + m]
        md = modes[m]
        out[ii + m] = xs[ii + m] + EL[w, md, 0, 0] * a + EL[w, md, 0, 1] * b
        out[iz + m] = xs[iz + m] + EL[w, md, 1, 0] * a + EL[w, md, 1, 1] * b


@njit(cache=True, error_model="numpy")
def _remainder(k, x, xs, EL, ii, iz, modes):
    """k[elec] -= A[mode] @ (x - x*)[elec], A = EL[0]: the non-stiff remainder N = f(x) - A (x - x*)."""
    for m in range(2):
        a = x[ii + m] - xs[ii + m]
        b = x[iz + m] - xs[iz + m]
        md = modes[m]
        k[ii + m] -= EL[0, md, 0, 0] * a + EL[0, md, 0, 1] * b
        k[iz + m] -= EL[0, md, 1, 0] * a + EL[0, md, 1, 1] * b


@njit(cache=True, error_model="numpy")
def _copy(src, dst):
    for j in range(src.shape[0]):
        dst[j] = src[j]


@njit(cache=True, error_model="numpy")
def _rk4_fine(x, u, P, tab, flex, hf, nfine, K, xt, noy):
    """``nfine`` classical RK4 steps of ``hf`` (the fallback across a current-loop regime change)."""
    nx = x.shape[0]
    for _f in range(nfine):
        for st in range(4):
            if st == 0:
                xt[:] = x
            else:
                c = hf if st == 3 else 0.5 * hf
                for j in range(nx):
                    xt[j] = x[j] + c * K[st - 1, j]
            _rhs(flex, xt, u, P, tab, K[st], noy)
        for j in range(nx):
            x[j] += hf * (K[0, j] + 2.0 * K[1, j] + 2.0 * K[2, j] + K[3, j]) / 6.0


@njit(cache=True, fastmath=True, error_model="numpy", inline="always")
def _kernel_body(rhs, x0, U, dt, nsub, P, tab, flex, reset_idx, reset_x, Yt, Xout, EL):
    """Integrate over the samples of ``U`` (N x NU), writing outputs ``Yt`` (NY x N) at each sample.

    Sample k: Yt[:, k] = outputs at the state x_k under input U[k]; then x advances over dt with
    U[k] held, in ``nsub`` steps. ``reset_idx`` (sorted sample indices) and ``reset_x`` re-set the
    state at those samples (short-horizon prediction). If ``Xout`` has N+1 rows the state after
    each sample is stored there (row 0 = initial state). Returns the final state.

    With ``EL`` empty every step is classical RK4. With the current loop simulated, ``EL`` holds,
    for the linear and the voltage-saturated regime of the PI loop, the 2x2 matrix A of each
    motor's (current, integrator) dynamics and exp(A h/2), exp(A h): the step is then the Lawson
    (integrating-factor) RK4 on x' = A x + N(x), exact for the stiff linear current loop and RK4
    for the rest (for states outside the current loop the formulas are those of RK4).

    The four stages share one (inlined) right-hand-side call site.
    """
    n = U.shape[0]
    nx = x0.shape[0]
    ny = Yt.shape[0]
    x = x0.copy()
    k1 = np.empty(nx)
    k2 = np.empty(nx)
    k3 = np.empty(nx)
    k4 = np.empty(nx)
    K = np.empty((4, nx))
    xt = np.empty(nx)
    ex = np.empty(nx)
    e2x = np.empty(nx)
    tmp = np.empty(nx)
    noy = np.empty(0)
    ybuf = np.empty(ny)
    h = dt / nsub
    ii = X_I_FLEX if flex else X_I_RIGID
    iz = X_Z_FLEX if flex else X_Z_RIGID
    lawson = EL.shape[0] > 0
    modes = np.zeros(2, dtype=np.int64)
    xs = np.zeros(nx)
    xs_end = np.zeros(nx)
    x_start = np.empty(nx)
    nfine = 1
    if lawson:
        lam = (P[RES] + P[KPI]) / P[IND]
        nfine = max(1, int(np.ceil(h * lam / 0.5)))
    nn = (P[R1B] / P[R1A]) * (P[R2B] / P[R2A])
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
        enabled = u[U_ENABLED] >= 0.5
        if not enabled:
            # a disabled amplifier carries no current and its integrators are cleared
            x[ii] = 0.0
            x[ii + 1] = 0.0
            x[iz] = 0.0
            x[iz + 1] = 0.0
        law = lawson and enabled
        for s in range(nsub):
            if law:
                _copy(x, x_start)
                for m in range(2):
                    if flex:
                        om = x[8 + m]
                    else:
                        om = nn * (x[2] + x[3]) if m == 0 else nn * (x[2] - x[3])
                    modes[m] = _elec_mode(x, u, P, ii, iz, m, om, xs)
            for st in range(4):
                # stage point xt
                if st == 0:
                    _copy(x, xt)
                elif not law:
                    c = h if st == 3 else 0.5 * h
                    for j in range(nx):
                        xt[j] = x[j] + c * K[st - 1, j]
                elif st == 1:  # E (x + h/2 k1)
                    for j in range(nx):
                        tmp[j] = x[j] + 0.5 * h * K[0, j]
                    _copy(tmp, xt)
                    _elec_mul_state(EL, 1, tmp, xt, xs, ii, iz, modes)
                elif st == 2:  # E x + h/2 k2
                    _copy(x, ex)
                    _elec_mul_state(EL, 1, x, ex, xs, ii, iz, modes)
                    for j in range(nx):
                        xt[j] = ex[j] + 0.5 * h * K[1, j]
                else:  # E^2 x + h E k3
                    _copy(x, e2x)
                    _elec_mul_state(EL, 2, x, e2x, xs, ii, iz, modes)
                    for j in range(nx):
                        tmp[j] = K[2, j]
                    _elec_mul(EL, 1, k3, tmp, ii, iz, modes)
                    for j in range(nx):
                        xt[j] = e2x[j] + h * tmp[j]
                out_y = s == 0 and st == 0
                rhs(xt, u, P, tab, k1, ybuf if out_y else noy)
                if out_y:
                    for i in range(ny):
                        Yt[i, k] = ybuf[i]
                if law:
                    _remainder(k1, xt, xs, EL, ii, iz, modes)
                    if st == 2:
                        _copy(k1, k3)  # E k3 of stage 4 (an array of its own: a row view costs a refcount)
                for j in range(nx):
                    K[st, j] = k1[j]
            if not law:
                for j in range(nx):
                    x[j] += h * (K[0, j] + 2.0 * K[1, j] + 2.0 * K[2, j] + K[3, j]) / 6.0
                continue
            # x+ = E^2 x + h/6 (E^2 k1 + 2 E (k2 + k3) + k4)
            for j in range(nx):
                k2[j] = K[1, j] + K[2, j]
                k4[j] = K[0, j]
            _copy(k2, tmp)
            _elec_mul(EL, 1, k2, tmp, ii, iz, modes)
            _copy(k4, k3)
            _elec_mul(EL, 2, k4, k3, ii, iz, modes)
            for j in range(nx):
                x[j] = e2x[j] + h * (k3[j] + 2.0 * tmp[j] + K[3, j]) / 6.0
            # a PI loop that entered or left voltage saturation within the step: redo the step with
            # classical RK4 at sub-steps short enough for the stiff loop (|lambda| h_f <= 0.5)
            switched = False
            for m in range(2):
                if flex:
                    om = x[8 + m]
                else:
                    om = nn * (x[2] + x[3]) if m == 0 else nn * (x[2] - x[3])
                if _elec_mode(x, u, P, ii, iz, m, om, xs_end) != modes[m]:
                    switched = True
            if switched:
                _copy(x_start, x)
                _rk4_fine(x, u, P, tab, flex, h / nfine, nfine, K, xt, noy)
        if store:
            Xout[k + 1, :] = x
    return x


# One kernel per structure, each with only its own right-hand side inlined at the stage loop's call
# site: with both behind a runtime branch the rigid model ran 1.75x slower (30 vs 17 ms for 60 s,
# measured in one process), the unused flexible body costing the rigid path. ``rhs`` is a function
# argument of the inlined body, resolved to the global dispatcher and inlined in turn; a constant
# ``flex`` selecting inside one body did not remove the dead branch, and a closure factory missed
# numba's disk cache on every process.
@njit(cache=True, fastmath=True, error_model="numpy")
def _kernel_rigid(x0, U, dt, nsub, P, tab, reset_idx, reset_x, Yt, Xout, EL):
    return _kernel_body(_rhs_rigid_inline, x0, U, dt, nsub, P, tab, False, reset_idx, reset_x, Yt, Xout, EL)


@njit(cache=True, fastmath=True, error_model="numpy")
def _kernel_flexible(x0, U, dt, nsub, P, tab, reset_idx, reset_x, Yt, Xout, EL):
    return _kernel_body(_rhs_flexible_inline, x0, U, dt, nsub, P, tab, True, reset_idx, reset_x, Yt, Xout, EL)


def simulate_kernel(x0, U, dt, nsub, P, tab, flex, reset_idx, reset_x, Yt, Xout, EL):
    """Integrate over the samples of ``U`` with the structure's compiled kernel (arguments and
    method: :func:`_kernel_body`)."""
    return (_kernel_flexible if flex else _kernel_rigid)(x0, U, dt, nsub, P, tab, reset_idx, reset_x, Yt, Xout, EL)


def lawson_matrices(P: np.ndarray, h: float) -> np.ndarray:
    """EL[0] = A, EL[1] = exp(A h/2), EL[2] = exp(A h) for the linear (0) and saturated (1) loop.

    Linear: i' = (-(R + K_pi) i + K_ii z)/L + ..., z' = -i + ...; saturated (u = +-V_bus,
    integration held): i' = -R i / L + ....
    """
    from scipy.linalg import expm

    lin = np.array([[-(P[RES] + P[KPI]) / P[IND], P[KII] / P[IND]], [-1.0, 0.0]])
    sat = np.array([[-P[RES] / P[IND], 0.0], [0.0, 0.0]])
    EL = np.empty((3, 2, 2, 2))
    for m, A in enumerate((lin, sat)):
        EL[0, m] = A
        EL[1, m] = expm(A * h / 2.0)
        EL[2, m] = expm(A * h)
    return EL


@njit(cache=True, error_model="numpy")
def outputs_kernel(X, U, P, tab, flex, Y):
    """Outputs Y[k] (N x NY) of states X[k] under inputs U[k] (no integration)."""
    nx = X.shape[1]
    dx = np.empty(nx)
    for k in range(X.shape[0]):
        _rhs(flex, X[k], U[k], P, tab, dx, Y[k])


def derivative_kernel(x, u, P, tab, flex):
    """State derivative at one point (for equilibria and tests)."""
    dx = np.empty(x.shape[0])
    (rhs_flexible if flex else rhs_rigid)(x, u, P, tab, dx, np.empty(0))
    return dx


@njit(cache=True, error_model="numpy")
def inverse_dynamics_kernel(Q, V, A, U, P, tab, k0, k1, du, tau):
    """Motor torques the rigid plant needs for the link motion, per sample (rigid structure only).

    For samples k0 <= k < k1: the rigid state at link angles ``Q[k]`` (rad) and rates ``V[k]``
    (rad/s) with no current (``Plant.rest_state``), the plant's derivative qdd = a(x) + B(x) tau
    linearised at the guess ``U[k]`` (N m, right/left) by forward differences of ``du`` (N m),
    and tau[k] = U[k] + B^-1 (A[k] - qdd(U[k])) for the link accelerations ``A[k]`` (rad/s^2).
    A singular B leaves tau[k] as it is (NaN from the caller). The per-sample loop of
    ``ShoulderFamily._inverse_dynamics`` compiled: the same three derivative evaluations.
    """
    x = np.zeros(NX_RIGID)
    u = np.zeros(NU)
    f0 = np.empty(NX_RIGID)
    f1 = np.empty(NX_RIGID)
    f2 = np.empty(NX_RIGID)
    noy = np.empty(0)
    for k in range(k0, k1):
        for j in range(NX_RIGID):
            x[j] = 0.0
        x[R_PITCH] = Q[k, 0]
        x[R_YAW] = Q[k, 1]
        x[R_DPITCH] = V[k, 0]
        x[R_DYAW] = V[k, 1]
        for j in range(NU):
            u[j] = 0.0
        u[U_ENABLED] = 1.0
        g0 = U[k, 0]
        g1 = U[k, 1]
        u[U_CMD_R] = g0
        u[U_CMD_L] = g1
        rhs_rigid(x, u, P, tab, f0, noy)
        u[U_CMD_R] = g0 + du
        rhs_rigid(x, u, P, tab, f1, noy)
        u[U_CMD_R] = g0
        u[U_CMD_L] = g1 + du
        rhs_rigid(x, u, P, tab, f2, noy)
        b00 = (f1[2] - f0[2]) / du
        b10 = (f1[3] - f0[3]) / du
        b01 = (f2[2] - f0[2]) / du
        b11 = (f2[3] - f0[3]) / du
        det = b00 * b11 - b01 * b10
        if det == 0.0 or not np.isfinite(det):
            continue
        r0 = A[k, 0] - f0[2]
        r1 = A[k, 1] - f0[3]
        tau[k, 0] = g0 + (b11 * r0 - b01 * r1) / det
        tau[k, 1] = g1 + (b00 * r1 - b10 * r0) / det


_ = NY  # re-exported size, used by plant.py
