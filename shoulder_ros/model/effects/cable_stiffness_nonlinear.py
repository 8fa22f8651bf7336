"""``cable_stiffness_nonlinear``: the moment-dependent differential stiffness of Eqs. 11-12.

K_p(M) = 2 EA mu_eff R_1^2/R_3 f(m) (1 + GF - g(m))^-1,  m = M/(T_0 R_1),  GF = L mu / R_3,
f(m) = (e^{m/2}-1)^2 / (e^{m/2}(e^{m/2} - m/2 - 1)),  g(m) = (e^{m/2}-1)/(m e^{m/2}/2);
K_y the same with R_3 and m = M/(T_0 R_3) (Eq. 12). Both tend to Eqs. 13-14 as M -> 0.

The paper gives K as the ratio of applied moment to deflection (a secant stiffness): delta = M/K(M).
delta(M) is monotonic, so the plant uses its inverse M(delta), tabulated once per parameter set and
interpolated in the compiled right-hand side. Requires ``cable_compliance``.
"""
from __future__ import annotations

import numpy as np

from .. import layout as L
from .base import Effect, ParamSpec

TABLE_POINTS = 4096
MAX_DIMENSIONLESS_MOMENT = 12.0


def eq11_stiffness(moment_nm, ea_n, mu, mu_eff, r_driver_m, r_out_m, span_m, pretension_n, axis="pitch"):
    """Secant stiffness (N m/rad) of Eq. 11 (axis='pitch') or Eq. 12 (axis='yaw'); vectorised.

    Uses expm1 so that the small-moment limit (Eqs. 13-14) is computed without cancellation.
    """
    M = np.abs(np.asarray(moment_nm, dtype=float))
    r_ref = r_driver_m if axis == "pitch" else r_out_m
    m = M / (pretension_n * r_ref)
    x = np.maximum(m / 2.0, 1e-12)
    em1 = np.expm1(x)
    f = em1**2 / ((em1 + 1.0) * (em1 - x))
    one_minus_g = 1.0 - em1 / (x * (em1 + 1.0))
    gf = span_m * mu / r_out_m
    lead = 2.0 * ea_n * mu_eff * (r_driver_m**2 / r_out_m if axis == "pitch" else r_out_m)
    return lead * f / (gf + one_minus_g)


def moment_table(ea_n, mu, mu_eff, r_driver_m, r_out_m, span_m, pretension_n, axis="pitch"):
    """(M values on a uniform deflection grid, grid step rad) for the compiled M(delta) lookup."""
    r_ref = r_driver_m if axis == "pitch" else r_out_m
    m_max = MAX_DIMENSIONLESS_MOMENT * pretension_n * r_ref
    M = np.linspace(0.0, m_max, 20001)
    K = eq11_stiffness(np.maximum(M, 1e-9), ea_n, mu, mu_eff, r_driver_m, r_out_m, span_m, pretension_n, axis)
    delta = M / K
    delta[0] = 0.0
    grid = np.linspace(0.0, delta[-1], TABLE_POINTS)
    return np.interp(grid, delta, M), float(grid[1] - grid[0])


class CableStiffnessNonlinear(Effect):
    name = "cable_stiffness_nonlinear"
    requires = ("cable_compliance",)
    signature = "deflection growing faster than linear with the transmitted torque"
    reveal = "high-torque segments (large link torques, both signs) with link encoders"
    builtin = True

    def param_specs(self, robot):
        c = robot.cable
        return (
            ParamSpec("friction_coefficient", c.groove_friction, 0.01, 1.0, "-"),
            ParamSpec("pretension_n", c.pretension_n, 1.0, 5000.0, "N", fit=False),
        )

    def apply(self, values, P):
        P[L.F_NONLIN] = 1.0

    def tables(self, values, robot, ea_n):
        """Pitch and yaw moment tables for the compiled plant."""
        mu = values["friction_coefficient"]
        g, c = robot.geometry, robot.cable
        tp, sp = moment_table(ea_n, mu, mu, g.differential_pitch_radius_m, g.differential_yaw_radius_m,
                              c.differential_span_m, values["pretension_n"], "pitch")
        ty, sy = moment_table(ea_n, mu, mu, g.differential_pitch_radius_m, g.differential_yaw_radius_m,
                              c.differential_span_m, values["pretension_n"], "yaw")
        return np.vstack([tp, ty]), sp, sy

    def correlate(self, signals):
        e = signals["shoulder_pitch/effort"] if "shoulder_pitch/effort" in signals else signals["motor_right/effort"]
        return np.abs(e) * e
