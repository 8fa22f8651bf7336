"""Compiled right-hand sides of the shoulder plant (DESIGN.md section 3; paper Secs. 3.2-3.6).

Two structures share the same building blocks:

- flexible (``cable_compliance`` on): 8 bodies (2 motors, 2 winch#2, 2 pulleys, pitch, yaw) tied by
  cable stages with stiffness, damping and optional slack, and the differential (linear or Eq. 11-12
  moment-dependent stiffness);
- rigid: motor, winch, pulley and link angles tied by the ideal ratios; every inertia reflected into
  a 2x2 mass matrix in (pitch, yaw).

Both carry the drive (ideal current-mode or the PI current loop with bus saturation, Fig. 5),
motor friction, bearing friction (Eq. 18), transmission loss (Eq. 17), the real-drive
imperfections (Stribeck excess, direction-dependent Coulomb friction, cogging, drive gain error,
viscous motor friction, link viscous damping, backlash: :func:`motor_imperfections`,
:func:`dead_band`; one flag ``F_REAL`` gates their block so that a model without them pays one
test per evaluation), the compound-joint
Euler-Lagrange dynamics with gravity, payload and the spring counterbalance, end stops, external
generalised torques (user effects), and two quadrature states: input work and dissipated energy
(J), so that energy balances can be checked exactly.

Each effect's switch is a flag in the parameter vector P (see :mod:`layout`). Units SI.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

from .layout import (
    BCOEF, BD_L, BD_P, BD_W, BETA_D, BETA_S, BL_FLANK, BL_HALF, BVISC, COG_CL, COG_CR, COG_N, COG_SL,
    COG_SR, CSTOP, DIR_NL, DIR_NR, DIR_PL, DIR_PR, EA, F_BACKLASH, F_BEAR, F_COG, F_COMPL, F_DIRFR,
    F_ELEC, F_LIMITS, F_REAL, F_STRIB, GAIN_L, GAIN_R, LVISC_P, LVISC_Y, MVISC, STR_EXC, STR_V,
    F_MFRIC, F_NONLIN, F_ROTOR, F_SLACK, F_TLOSS, G, IA, IMAX, IND, IXX, IYY, IZZ, JM, JPL, JW, KE,
    KII, KPI, KSTOP, KT, LC, LIMIT, LS1, LS2, LSD, LTIP, ML, MPAY, NX_FLEX, NX_RIGID, NY, OMS, R1A,
    R1B, R2A, R2B, RD, RES, SPA, SPB, SPFI, SPK, T0, TAB_DP, TAB_DY, TAUC, TL_SCALE, VBUS,
    U_CMD_L, U_CMD_R, U_ENABLED, U_EXT_ML, U_EXT_MR, U_EXT_PITCH, U_EXT_YAW,
    Y_DML, Y_DMR, Y_DPITCH, Y_DYAW, Y_IL, Y_IR, Y_ML, Y_MR, Y_P1, Y_P2, Y_PITCH, Y_S1L, Y_S1R,
    Y_S2L, Y_S2R, Y_TML, Y_TMR, Y_TPITCH, Y_TYAW, Y_VL, Y_VR, Y_WDISS, Y_WIN, Y_WL, Y_WR, Y_YAW,
)

__all__ = ["rhs_flexible", "rhs_rigid", "shaft_losses", "loss_coefficients", "motor_imperfections", "dead_band"]


# ------------------------------------------------------------------ building blocks -----------
# The building blocks take scalars, never the parameter array: they are inlined (numba IR) into
# the right-hand sides, and an array argument of an inlined function costs a reference-count
# increment and decrement (atomic operations) per call, which was a third of an evaluation.
@njit(cache=True, fastmath=True, error_model="numpy", inline="always")
def drive(i_a, z_as, cmd_nm, enabled, omega, elec_on, kt, imax, kpi, kii, vbus, res, ke, ind):
    """Motor drive (Fig. 5). Returns (shaft torque N m, voltage V, di/dt A/s, dz/dt A).

    Ideal current mode (``elec_on`` < 0.5): torque = clip(cmd, +-K_t I_max). PI current loop:
    i_ref = clip(cmd/K_t), u = clip(K_pi e + K_ii z, +-V_bus), L di/dt = u - R i - K_e omega,
    conditional-integration anti-windup. A disabled amplifier passes no current.
    """
    if enabled < 0.5:
        return 0.0, 0.0, 0.0, 0.0
    if elec_on < 0.5:
        tmax = kt * imax
        return min(max(cmd_nm, -tmax), tmax), 0.0, 0.0, 0.0
    i_ref = min(max(cmd_nm / kt, -imax), imax)
    e = i_ref - i_a
    u_free = kpi * e + kii * z_as
    u = min(max(u_free, -vbus), vbus)
    di = (u - res * i_a - ke * omega) / ind
    dz = e
    if (u_free > vbus and e > 0.0) or (u_free < -vbus and e < 0.0):
        dz = 0.0
    return kt * i_a, u, di, dz


@njit(cache=True, fastmath=True, error_model="numpy", inline="always")
def smooth_sign(omega, omega_s):
    """tanh(omega/omega_s): the smoothed sign of a friction law.

    For |x| > 20, tanh(x) rounds to +-1 in double precision (1 - tanh(20) = 8.5e-18), so the
    libm call is skipped there: exact, and most of the time in motion.
    """
    x = omega / omega_s
    if x > 20.0:
        return 1.0
    if x < -20.0:
        return -1.0
    return math.tanh(x)


@njit(cache=True, fastmath=True, error_model="numpy", inline="always")
def motor_friction(omega, on, tau_c, b_visc, omega_s):
    """Motor support friction tau_c tanh(omega/omega_s) + b omega (N m, opposing omega); 0 when off."""
    if on < 0.5:
        return 0.0
    return -(tau_c * smooth_sign(omega, omega_s) + b_visc * omega)


@njit(cache=True, fastmath=True, error_model="numpy", inline="always")
def motor_imperfections(theta, omega, omega_s, strib_on, strib_excess, strib_v, dir_on, f_pos, f_neg,
                        cog_on, cog_sin, cog_cos, cog_n, b_visc):
    """Real-drive torques on a motor shaft at angle ``theta`` (rad), rate ``omega`` (rad/s):
    (dissipative friction N m, conservative cogging N m).

    Friction (opposing omega; sigma = tanh(omega/omega_s), the smoothed sign of ``motor_friction``):
    Stribeck excess (Fs - Fc) exp(-(omega/v_st)^2) sigma; direction-dependent Coulomb F+ sigma for
    sigma > 0, F- sigma otherwise; viscous b omega. Cogging: a_s sin(n theta) + a_c cos(n theta),
    the force of the potential (a_s cos(n theta) - a_c sin(n theta))/n, so it is neither input
    work nor dissipation.
    """
    fric = -b_visc * omega
    if strib_on > 0.5 or dir_on > 0.5:
        sg = smooth_sign(omega, omega_s)
        if strib_on > 0.5:
            r = omega / strib_v
            fric -= strib_excess * math.exp(-r * r) * sg
        if dir_on > 0.5:
            fric -= (f_pos if sg > 0.0 else f_neg) * sg
    cog = 0.0
    if cog_on > 0.5:
        a = cog_n * theta
        cog = cog_sin * math.sin(a) + cog_cos * math.cos(a)
    return fric, cog


@njit(cache=True, fastmath=True, error_model="numpy", inline="always")
def dead_band(stretch, rate, half_width):
    """Backlash of a cable stage: (effective stretch, effective rate) of a loop with lost motion.

    Inside |stretch| < half_width the loop is not in contact and carries nothing (stretch and rate
    0); outside, the contact stretch is stretch -+ half_width and its rate the stretch rate.
    """
    if stretch > half_width:
        return stretch - half_width, rate
    if stretch < -half_width:
        return stretch + half_width, rate
    return 0.0, 0.0


@njit(cache=True, fastmath=True, error_model="numpy")
def loss_coefficients(P):
    """(bearing coefficient, transmission-loss coefficient 1/N) of :func:`shaft_losses` from P:
    Eq. 18's 0.0358125 (0 when ``bearing_friction`` is off) and TL_SCALE / (2 EA) (0 when
    ``transmission_loss`` is off)."""
    return _loss_coefs(P[F_BEAR], P[BCOEF], P[F_TLOSS], P[TL_SCALE], P[EA])


@njit(cache=True, fastmath=True, error_model="numpy", inline="always")
def _loss_coefs(bear_on, bcoef, tloss_on, tl_scale, ea):
    return (bcoef if bear_on > 0.5 else 0.0), (tl_scale / (2.0 * ea) if tloss_on > 0.5 else 0.0)


@njit(cache=True, fastmath=True, error_model="numpy", inline="always")
def shaft_losses(transmitted_nm, omega, drum_m, shaft_d_m, omega_s, bear_coef, tloss_coef):
    """Bearing friction (Eq. 18) plus transmission loss (Eq. 17) on a driven shaft (N m).

    Eq. 18: M_fr = 0.0358125 |tau| d / r. Eq. 17: eta = 1 - M/(2 R EA), a loss torque
    (1 - eta)|M| = M^2/(2 R EA). Both oppose the shaft rotation (smoothed sign). Coefficients
    from :func:`loss_coefficients`.
    """
    mag = (bear_coef * abs(transmitted_nm) * shaft_d_m + tloss_coef * transmitted_nm * transmitted_nm) / drum_m
    if mag == 0.0:
        return 0.0
    return -mag * smooth_sign(omega, omega_s)


@njit(cache=True, fastmath=True, error_model="numpy", inline="always")
def span_pair(stretch_m, rate_m_s, k_n_m, c_n_s_m, slack_on, t0):
    """A closed cable loop of two spans: (tension difference N, dissipated power W).

    Span tensions T0 +- (k d + c d'); with ``cable_slack`` (``slack_on``) a span whose tension
    would fall below zero goes slack (carries nothing). The dissipated power is the non-elastic
    part of the span forces times their elongation rates, so that stored + dissipated energy is
    exact.
    """
    el = k_n_m * stretch_m
    dm = c_n_s_m * rate_m_s
    if slack_on < 0.5:
        return 2.0 * (el + dm), 2.0 * dm * rate_m_s
    ta = max(0.0, t0 + el + dm)
    tb = max(0.0, t0 - el - dm)
    ea = max(0.0, t0 + el)
    eb = max(0.0, t0 - el)
    # span a elongates at +rate, span b at -rate
    diss = (ta - ea) * rate_m_s - (tb - eb) * rate_m_s
    return ta - tb, diss


@njit(cache=True, fastmath=True, error_model="numpy")
def table_moment(delta, tab, row, step):
    """Moment of the Eq. 11-12 secant-stiffness law at deflection ``delta`` (odd, from row ``row``
    of the table ``tab``; a plain call, used only with ``cable_stiffness_nonlinear``)."""
    a = abs(delta)
    x = a / step
    n = tab.shape[1]
    k = int(x)
    if k >= n - 1:
        slope = (tab[row, n - 1] - tab[row, n - 2]) / step
        m = tab[row, n - 1] + slope * (a - (n - 1) * step)
    else:
        f = x - k
        m = tab[row, k] * (1.0 - f) + tab[row, k + 1] * f
    return m if delta >= 0.0 else -m


@njit(cache=True, fastmath=True, error_model="numpy", inline="always")
def link_dynamics(qp, qy, vp, vy, tau_p, tau_y, ia, ixx0, iyy0, izz, m_link, l_c, m_pay, l_tip, g,
                  sp_a, sp_b, sp_k, sp_fi, limits_on, limit, k_stop, c_stop):
    """Compound joint (Sec. 3.4): (pitch force Q_p, yaw force Q_y, stop power dissipated, M11, M22),
    the accelerations being Q_p / M11 and Q_y / M22 (the rigid structure adds reflected inertia).

    M11 = I_a + I_xx' c_y^2 + I_zz s_y^2, M22 = I_yy' with the tip payload as a point mass
    (I_xx' = I_xx + m_L l_o^2, I_yy' = I_yy + m_L l_o^2);
    pitch: M11 p'' + 2(I_zz - I_xx') s_y c_y p' y' + dV/dp = tau_p
    yaw:   M22 y'' - (I_zz - I_xx') s_y c_y p'^2 + dV/dy = tau_y
    with V = g (m_l l_c + m_L l_o) s_p c_y + k l^2/2 + F_i l and the end stops.
    """
    sp, cp = math.sin(qp), math.cos(qp)
    sy, cy = math.sin(qy), math.cos(qy)
    ml2 = m_pay * l_tip * l_tip
    ixx = ixx0 + ml2
    iyy = iyy0 + ml2
    m11 = ia + ixx * cy * cy + izz * sy * sy
    mgl = g * (m_link * l_c + m_pay * l_tip)
    ell = math.sqrt(sp_a * sp_a + sp_b * sp_b - 2.0 * sp_a * sp_b * sp)
    dv_p = mgl * cp * cy - sp_a * sp_b * cp * (sp_k + sp_fi / ell)
    dv_y = -mgl * sp * sy
    tp = tau_p - 2.0 * (izz - ixx) * sy * cy * vp * vy - dv_p
    ty = tau_y + (izz - ixx) * sy * cy * vp * vp - dv_y
    diss = 0.0
    if limits_on > 0.5:
        s, d = stop_torque(qp, vp, limit, k_stop, c_stop)
        tp += s
        diss += d
        s, d = stop_torque(qy, vy, limit, k_stop, c_stop)
        ty += s
        diss += d
    return tp, ty, diss, m11, iyy


@njit(cache=True, fastmath=True, error_model="numpy", inline="always")
def stop_torque(q, v, limit, k_stop, c_stop):
    """Stiff damped end stop beyond +-limit: (torque N m, dissipated power W). Never pulls."""
    if q > limit:
        pen = q - limit
        t = -k_stop * pen - c_stop * v
        if t > 0.0:
            t = 0.0
        return t, -(t + k_stop * pen) * v
    if q < -limit:
        pen = q + limit
        t = -k_stop * pen - c_stop * v
        if t < 0.0:
            t = 0.0
        return t, -(t + k_stop * pen) * v
    return 0.0, 0.0


# ------------------------------------------------------------------ flexible structure ---------
@njit(cache=True, fastmath=True, error_model="numpy")
def rhs_flexible(x, u, P, tab, dx, y):
    """State derivative of the flexible plant into ``dx``; if ``y`` has NY entries, outputs too.

    x: [theta_mr, theta_ml, theta_wr, theta_wl, theta_1, theta_2, pitch, yaw, (8 rates),
        i_r, i_l, z_r, z_l, W_in, W_diss]. u: input row (layout.U_*).
    """
    en = u[U_ENABLED]
    wmr, wml, wwr, wwl, w1, w2, vp, vy = x[8], x[9], x[10], x[11], x[12], x[13], x[14], x[15]
    # a torque-constant error scales the back-EMF constant too (K_e = K_t in SI): energy balance
    tmr0, volt_r, di_r, dz_r = drive(x[16], x[18], u[U_CMD_R], en, wmr,
                                     P[F_ELEC], P[KT], P[IMAX], P[KPI], P[KII], P[VBUS], P[RES], P[KE] * P[GAIN_R],
                                     P[IND])
    tml0, volt_l, di_l, dz_l = drive(x[17], x[19], u[U_CMD_L], en, wml,
                                     P[F_ELEC], P[KT], P[IMAX], P[KPI], P[KII], P[VBUS], P[RES], P[KE] * P[GAIN_L],
                                     P[IND])
    fr_r = motor_friction(wmr, P[F_MFRIC], P[TAUC], P[BVISC], P[OMS])
    fr_l = motor_friction(wml, P[F_MFRIC], P[TAUC], P[BVISC], P[OMS])
    tmr = tmr0
    tml = tml0
    xf_r = xf_l = cg_r = cg_l = lv_p = lv_y = 0.0
    if P[F_REAL] > 0.5:
        tmr = P[GAIN_R] * tmr0
        tml = P[GAIN_L] * tml0
        xf_r, cg_r = motor_imperfections(x[0], wmr, P[OMS], P[F_STRIB], P[STR_EXC], P[STR_V], P[F_DIRFR],
                                         P[DIR_PR], P[DIR_NR], P[F_COG], P[COG_SR], P[COG_CR], P[COG_N], P[MVISC])
        xf_l, cg_l = motor_imperfections(x[1], wml, P[OMS], P[F_STRIB], P[STR_EXC], P[STR_V], P[F_DIRFR],
                                         P[DIR_PL], P[DIR_NL], P[F_COG], P[COG_SL], P[COG_CL], P[COG_N], P[MVISC])
        lv_p = -P[LVISC_P] * vp
        lv_y = -P[LVISC_Y] * vy
    slack = P[F_SLACK]
    t0 = P[T0]
    ea = P[EA]
    # stage 1: winch#1 drum r = R1A on the motor, R1B on winch#2
    k1 = ea / P[LS1]
    c1 = P[BETA_S] * k1
    st_r = P[R1A] * x[0] - P[R1B] * x[2]
    rt_r = P[R1A] * wmr - P[R1B] * wwr
    st_l = P[R1A] * x[1] - P[R1B] * x[3]
    rt_l = P[R1A] * wml - P[R1B] * wwl
    if P[F_BACKLASH] > 0.5:  # lost motion in stage 1 (transmission_backlash)
        hw = P[R1A] * P[BL_HALF]  # the motor's half play (rad) as cable stretch (m)
        st_r, rt_r = dead_band(st_r, rt_r, hw)
        st_l, rt_l = dead_band(st_l, rt_l, hw)
    s1r, d1r = span_pair(st_r, rt_r, k1, c1, slack, t0)
    s1l, d1l = span_pair(st_l, rt_l, k1, c1, slack, t0)
    # stage 2: winch#2 small drum R2A, pulley drum R2B
    k2 = ea / P[LS2]
    c2 = P[BETA_S] * k2
    s2r, d2r = span_pair(P[R2A] * x[2] - P[R2B] * x[4], P[R2A] * wwr - P[R2B] * w1, k2, c2, slack, t0)
    s2l, d2l = span_pair(P[R2A] * x[3] - P[R2B] * x[5], P[R2A] * wwl - P[R2B] * w2, k2, c2, slack, t0)
    # differential: delta_1 = theta_1 - (p + y), delta_2 = theta_2 - (p - y)
    rd = P[RD]
    dl1 = x[4] - (x[6] + x[7])
    dl2 = x[5] - (x[6] - x[7])
    rl1 = w1 - (vp + vy)
    rl2 = w2 - (vp - vy)
    kd = ea / P[LSD]
    cd = P[BETA_D] * kd
    if P[F_NONLIN] > 0.5:
        # Eqs. 11-12: moment-dependent secant stiffness, K -> 4 EA R^2 / L as M -> 0 (Eqs. 13-14)
        dp = 0.5 * (dl1 + dl2)
        dyw = 0.5 * (dl1 - dl2)
        rp = 0.5 * (rl1 + rl2)
        ry = 0.5 * (rl1 - rl2)
        cdiff = 4.0 * cd * rd * rd
        tau_p = table_moment(dp, tab, 0, P[TAB_DP]) + cdiff * rp
        tau_y = table_moment(dyw, tab, 1, P[TAB_DY]) + cdiff * ry
        diss_d = cdiff * (rp * rp + ry * ry)
        t1 = 0.5 * (tau_p + tau_y)
        t2 = 0.5 * (tau_p - tau_y)
    else:
        sd1, dd1 = span_pair(rd * dl1, rd * rl1, kd, cd, slack, t0)
        sd2, dd2 = span_pair(rd * dl2, rd * rl2, kd, cd, slack, t0)
        t1 = rd * sd1
        t2 = rd * sd2
        tau_p = t1 + t2
        tau_y = t1 - t2
        diss_d = dd1 + dd2
    m1r = P[R1B] * s1r
    m1l = P[R1B] * s1l
    m2r = P[R2B] * s2r
    m2l = P[R2B] * s2l
    bc, tc = _loss_coefs(P[F_BEAR], P[BCOEF], P[F_TLOSS], P[TL_SCALE], P[EA])
    oms_w = P[OMS] * P[R1A] / P[R1B]
    oms_p = oms_w * P[R2A] / P[R2B]
    lw_r = shaft_losses(m1r, wwr, P[R1B], P[BD_W], oms_w, bc, tc)
    lw_l = shaft_losses(m1l, wwl, P[R1B], P[BD_W], oms_w, bc, tc)
    lp_1 = shaft_losses(m2r, w1, P[R2B], P[BD_P], oms_p, bc, tc)
    lp_2 = shaft_losses(m2l, w2, P[R2B], P[BD_P], oms_p, bc, tc)
    ll_p = shaft_losses(tau_p, vp, rd, P[BD_L], oms_p, bc, tc)
    ll_y = shaft_losses(tau_y, vy, rd, P[BD_L], oms_p, bc, tc)
    ext_mr = u[U_EXT_MR]
    ext_ml = u[U_EXT_ML]
    for i in range(8):
        dx[i] = x[8 + i]
    dx[8] = (tmr + fr_r + xf_r + cg_r + ext_mr - P[R1A] * s1r) / P[JM]
    dx[9] = (tml + fr_l + xf_l + cg_l + ext_ml - P[R1A] * s1l) / P[JM]
    dx[10] = (m1r - P[R2A] * s2r + lw_r) / P[JW]
    dx[11] = (m1l - P[R2A] * s2l + lw_l) / P[JW]
    dx[12] = (m2r - t1 + lp_1) / P[JPL]
    dx[13] = (m2l - t2 + lp_2) / P[JPL]
    qf_p, qf_y, diss_stop, m11, m22 = link_dynamics(x[6], x[7], vp, vy, tau_p + ll_p + lv_p + u[U_EXT_PITCH],
                                                    tau_y + ll_y + lv_y + u[U_EXT_YAW],
                                                    P[IA], P[IXX], P[IYY], P[IZZ], P[ML], P[LC], P[MPAY], P[LTIP], P[G],
                                                    P[SPA], P[SPB], P[SPK], P[SPFI], P[F_LIMITS], P[LIMIT], P[KSTOP], P[CSTOP])
    dx[14] = qf_p / m11
    dx[15] = qf_y / m22
    dx[16] = di_r
    dx[17] = di_l
    dx[18] = dz_r
    dx[19] = dz_l
    ext_power = ext_mr * wmr + ext_ml * wml + u[U_EXT_PITCH] * vp + u[U_EXT_YAW] * vy
    if P[F_ELEC] > 0.5:
        p_in = volt_r * x[16] + volt_l * x[17]
        diss_el = P[RES] * (x[16] * x[16] + x[17] * x[17])
    else:
        p_in = tmr * wmr + tml * wml
        diss_el = 0.0
    dx[20] = p_in + ext_power
    dx[21] = (diss_el + d1r + d1l + d2r + d2l + diss_d + diss_stop
              - (fr_r + xf_r) * wmr - (fr_l + xf_l) * wml - lv_p * vp - lv_y * vy
              - lw_r * wwr - lw_l * wwl - lp_1 * w1 - lp_2 * w2 - ll_p * vp - ll_y * vy)
    if y.shape[0] == NY:
        y[Y_PITCH] = x[6]
        y[Y_DPITCH] = vp
        y[Y_TPITCH] = tau_p
        y[Y_YAW] = x[7]
        y[Y_DYAW] = vy
        y[Y_TYAW] = tau_y
        y[Y_MR] = x[0]
        y[Y_DMR] = wmr
        y[Y_TMR] = tmr
        y[Y_ML] = x[1]
        y[Y_DML] = wml
        y[Y_TML] = tml
        y[Y_IR] = x[16] if P[F_ELEC] > 0.5 else tmr0 / P[KT]
        y[Y_IL] = x[17] if P[F_ELEC] > 0.5 else tml0 / P[KT]
        y[Y_VR] = volt_r
        y[Y_VL] = volt_l
        y[Y_WR] = x[2]
        y[Y_WL] = x[3]
        y[Y_P1] = x[4]
        y[Y_P2] = x[5]
        y[Y_S1R] = s1r
        y[Y_S1L] = s1l
        y[Y_S2R] = s2r
        y[Y_S2L] = s2l
        y[Y_WIN] = x[20]
        y[Y_WDISS] = x[21]


# ------------------------------------------------------------------ rigid structure ------------
@njit(cache=True, fastmath=True, error_model="numpy")
def rhs_rigid(x, u, P, tab, dx, y):
    """State derivative of the rigid-transmission plant (2x2 reflected mass matrix).

    x: [pitch, yaw, pitch rate, yaw rate, i_r, i_l, z_r, z_l, W_in, W_diss]. Transmitted torques
    for the Eq. 17-18 losses come from one pass of the loss-free accelerations through each body
    (the losses are a few per cent of the transmitted torque, so the second-order error is small).
    """
    en = u[U_ENABLED]
    n1 = P[R1B] / P[R1A]
    n2 = P[R2B] / P[R2A]
    nn = n1 * n2
    qp, qy, vp, vy = x[0], x[1], x[2], x[3]
    w1 = vp + vy
    w2 = vp - vy
    wmr = nn * w1
    wml = nn * w2
    tmr0, volt_r, di_r, dz_r = drive(x[4], x[6], u[U_CMD_R], en, wmr,
                                     P[F_ELEC], P[KT], P[IMAX], P[KPI], P[KII], P[VBUS], P[RES], P[KE] * P[GAIN_R],
                                     P[IND])
    tml0, volt_l, di_l, dz_l = drive(x[5], x[7], u[U_CMD_L], en, wml,
                                     P[F_ELEC], P[KT], P[IMAX], P[KPI], P[KII], P[VBUS], P[RES], P[KE] * P[GAIN_L],
                                     P[IND])
    fr_r = motor_friction(wmr, P[F_MFRIC], P[TAUC], P[BVISC], P[OMS])
    fr_l = motor_friction(wml, P[F_MFRIC], P[TAUC], P[BVISC], P[OMS])
    tmr = tmr0
    tml = tml0
    lv_p = lv_y = cg_r = cg_l = 0.0
    if P[F_REAL] > 0.5:
        tmr = P[GAIN_R] * tmr0
        tml = P[GAIN_L] * tml0
        xf_r, cg_r = motor_imperfections(nn * (qp + qy), wmr, P[OMS], P[F_STRIB], P[STR_EXC], P[STR_V], P[F_DIRFR],
                                         P[DIR_PR], P[DIR_NR], P[F_COG], P[COG_SR], P[COG_CR], P[COG_N], P[MVISC])
        xf_l, cg_l = motor_imperfections(nn * (qp - qy), wml, P[OMS], P[F_STRIB], P[STR_EXC], P[STR_V], P[F_DIRFR],
                                         P[DIR_PL], P[DIR_NL], P[F_COG], P[COG_SL], P[COG_CL], P[COG_N], P[MVISC])
        fr_r += xf_r  # every motor-side friction, dissipative
        fr_l += xf_l
        lv_p = -P[LVISC_P] * vp
        lv_y = -P[LVISC_Y] * vy
    jm = P[JM] if P[F_ROTOR] > 0.5 else 0.0
    jd = 2.0 * (nn * nn * jm + n2 * n2 * P[JW] + P[JPL])
    net_r = tmr + fr_r + cg_r + u[U_EXT_MR]
    net_l = tml + fr_l + cg_l + u[U_EXT_ML]
    qd_p = nn * (net_r + net_l) + u[U_EXT_PITCH] + lv_p
    qd_y = nn * (net_r - net_l) + u[U_EXT_YAW] + lv_y
    # loss-free pass: the link sees tau = drive torque minus the reflected drive inertia; the link's
    # generalised forces at zero drive torque, then superposed (the dynamics are affine in tau) and
    # divided by M + J_d (diagonal)
    q0p, q0y, _d0, m11, m22 = link_dynamics(qp, qy, vp, vy, 0.0, 0.0,
                                            P[IA], P[IXX], P[IYY], P[IZZ], P[ML], P[LC], P[MPAY], P[LTIP], P[G],
                                            P[SPA], P[SPB], P[SPK], P[SPFI], P[F_LIMITS], P[LIMIT], P[KSTOP], P[CSTOP])
    inv_p = 1.0 / (m11 + jd)
    inv_y = 1.0 / (m22 + jd)
    ap = (q0p + qd_p) * inv_p
    ay = (q0y + qd_y) * inv_y
    q_loss_p = 0.0
    q_loss_y = 0.0
    lw_r = lw_l = lp_1 = lp_2 = ll_p = ll_y = 0.0
    if P[F_BEAR] > 0.5 or P[F_TLOSS] > 0.5:
        # transmitted torques through each body on each side
        a1 = ap + ay
        a2 = ap - ay
        m1r = n1 * (net_r - jm * nn * a1)
        m1l = n1 * (net_l - jm * nn * a2)
        m2r = n2 * (m1r - P[JW] * n2 * a1)
        m2l = n2 * (m1l - P[JW] * n2 * a2)
        t1 = m2r - P[JPL] * a1
        t2 = m2l - P[JPL] * a2
        tau_p = t1 + t2
        tau_y = t1 - t2
        bc, tc = _loss_coefs(P[F_BEAR], P[BCOEF], P[F_TLOSS], P[TL_SCALE], P[EA])
        oms_w = P[OMS] / n1
        oms_p = oms_w / n2
        lw_r = shaft_losses(m1r, n2 * w1, P[R1B], P[BD_W], oms_w, bc, tc)
        lw_l = shaft_losses(m1l, n2 * w2, P[R1B], P[BD_W], oms_w, bc, tc)
        lp_1 = shaft_losses(m2r, w1, P[R2B], P[BD_P], oms_p, bc, tc)
        lp_2 = shaft_losses(m2l, w2, P[R2B], P[BD_P], oms_p, bc, tc)
        ll_p = shaft_losses(tau_p, vp, P[RD], P[BD_L], oms_p, bc, tc)
        ll_y = shaft_losses(tau_y, vy, P[RD], P[BD_L], oms_p, bc, tc)
        q_loss_p = n2 * (lw_r + lw_l) + (lp_1 + lp_2) + ll_p
        q_loss_y = n2 * (lw_r - lw_l) + (lp_1 - lp_2) + ll_y
        # full pass with the losses (the link terms, stops included, are those of the first pass)
        ap = (q0p + qd_p + q_loss_p) * inv_p
        ay = (q0y + qd_y + q_loss_y) * inv_y
    diss_stop = _d0
    dx[0] = vp
    dx[1] = vy
    dx[2] = ap
    dx[3] = ay
    dx[4] = di_r
    dx[5] = di_l
    dx[6] = dz_r
    dx[7] = dz_l
    ext_power = u[U_EXT_MR] * wmr + u[U_EXT_ML] * wml + u[U_EXT_PITCH] * vp + u[U_EXT_YAW] * vy
    if P[F_ELEC] > 0.5:
        p_in = volt_r * x[4] + volt_l * x[5]
        diss_el = P[RES] * (x[4] * x[4] + x[5] * x[5])
    else:
        p_in = tmr * wmr + tml * wml
        diss_el = 0.0
    dx[8] = p_in + ext_power
    dx[9] = (diss_el + diss_stop - fr_r * wmr - fr_l * wml - q_loss_p * vp - q_loss_y * vy - lv_p * vp - lv_y * vy)
    if y.shape[0] == NY:
        # transmitted link torques of the final pass
        a1 = ap + ay
        a2 = ap - ay
        m1r = n1 * (net_r - jm * nn * a1)
        m1l = n1 * (net_l - jm * nn * a2)
        m2r = n2 * (m1r - P[JW] * n2 * a1)
        m2l = n2 * (m1l - P[JW] * n2 * a2)
        y[Y_PITCH] = qp
        y[Y_DPITCH] = vp
        y[Y_TPITCH] = (m2r - P[JPL] * a1) + (m2l - P[JPL] * a2)
        y[Y_YAW] = qy
        y[Y_DYAW] = vy
        y[Y_TYAW] = (m2r - P[JPL] * a1) - (m2l - P[JPL] * a2)
        off_r = off_l = 0.0
        if P[F_BACKLASH] > 0.5:
            # lost motion (transmission_backlash): the motor leads the rigid angle by the half play
            # on the flank its stage-1 cable torque m1 / n1 pushes (smoothed over BL_FLANK N m)
            off_r = P[BL_HALF] * smooth_sign(m1r / n1, P[BL_FLANK])
            off_l = P[BL_HALF] * smooth_sign(m1l / n1, P[BL_FLANK])
        y[Y_MR] = nn * (qp + qy) + off_r
        y[Y_DMR] = wmr
        y[Y_TMR] = tmr
        y[Y_ML] = nn * (qp - qy) + off_l
        y[Y_DML] = wml
        y[Y_TML] = tml
        y[Y_IR] = x[4] if P[F_ELEC] > 0.5 else tmr0 / P[KT]
        y[Y_IL] = x[5] if P[F_ELEC] > 0.5 else tml0 / P[KT]
        y[Y_VR] = volt_r
        y[Y_VL] = volt_l
        y[Y_WR] = n2 * (qp + qy)
        y[Y_WL] = n2 * (qp - qy)
        y[Y_P1] = qp + qy
        y[Y_P2] = qp - qy
        y[Y_S1R] = m1r / P[R1B]
        y[Y_S1L] = m1l / P[R1B]
        y[Y_S2R] = m2r / P[R2B]
        y[Y_S2L] = m2l / P[R2B]
        y[Y_WIN] = x[8]
        y[Y_WDISS] = x[9]
