"""``motor_directional_friction``: direction-dependent Coulomb friction, per motor.

Motor m's support friction is F+_m sigma(omega_m) while it turns forward (sigma > 0) and
F-_m sigma(omega_m) backward, opposing the motion; sigma = tanh(omega/omega_s) with
``motor_friction``'s smoothing velocity (robot default 0.05 rad/s when that effect is off). The
law is (F+ + F-)/2 sigma + (F+ - F-)/2 |sigma|: a symmetric Coulomb part and a torque offset of
the moving shaft (off at rest), so an asymmetry on one motor is expressible. Levels in N m,
neutral 0. With ``motor_friction`` also on the two Coulomb laws add, and its level is then
collinear with the mean of the four levels (fit one of them).
"""
from __future__ import annotations

import numpy as np

from .. import layout as L
from .base import Effect, ParamSpec


class MotorDirectionalFriction(Effect):
    name = "motor_directional_friction"
    signature = ("a friction step at motor velocity reversals that differs between the two directions "
                 "(and between the motors): residual |sign(omega)| on one motor, one direction only")
    reveal = "slow sweeps with velocity reversals, each motor separately in both directions"
    builtin = True

    def param_specs(self, robot):
        return tuple(ParamSpec(f"{m}_{d}_nm", 0.01, 0.0, 2.0, "N m", neutral=0.0)
                     for m in ("right", "left") for d in ("positive", "negative"))

    def apply(self, values, P):
        P[L.F_REAL] = 1.0
        P[L.F_DIRFR] = 1.0
        P[L.DIR_PR] = values["right_positive_nm"]
        P[L.DIR_NR] = values["right_negative_nm"]
        P[L.DIR_PL] = values["left_positive_nm"]
        P[L.DIR_NL] = values["left_negative_nm"]

    def correlate(self, signals):
        return np.maximum(np.sign(signals["motor_right/velocity"]), 0.0)
