"""``motor_friction``: motor support friction tau_c tanh(omega/omega_s) + b omega (Fig. 5 S_e)."""
from __future__ import annotations

import numpy as np

from .. import layout as L
from .base import Effect, ParamSpec


class MotorFriction(Effect):
    name = "motor_friction"
    signature = "sign(motor velocity)"
    reveal = "slow sweeps with velocity reversals"
    builtin = True

    def param_specs(self, robot):
        m = robot.motor
        return (
            ParamSpec("coulomb_friction_nm", m.coulomb_friction_nm, 0.0, 2.0, "N m"),
            ParamSpec("viscous_friction_nm_s_per_rad", m.viscous_friction_nm_s_per_rad, 0.0, 0.1, "N m s/rad"),
            ParamSpec("friction_velocity_rad_s", m.friction_velocity_rad_s, 1e-4, 10.0, "rad/s", fit=False),
        )

    def apply(self, values, P):
        P[L.F_MFRIC] = 1.0
        P[L.TAUC] = values["coulomb_friction_nm"]
        P[L.BVISC] = values["viscous_friction_nm_s_per_rad"]
        P[L.OMS] = values["friction_velocity_rad_s"]

    def correlate(self, signals):
        return np.sign(signals["motor_right/velocity"])
