"""``motor_cogging_torque``: motor-angle-periodic cogging torque (permanent-magnet detent), per motor.

tau_m = a_s,m sin(n theta_m) + a_c,m cos(n theta_m) on motor m's shaft, theta_m its angle (rad), n
``periods_per_rev`` (integer, the number of detents per revolution; fixed in fits, default 6).
Signed sin/cos amplitudes (N m, neutral 0) instead of amplitude and phase: the torque is linear in
them, the phase free per motor (each encoder's zero is arbitrary). A conservative torque, the force
of the potential V = (a_s cos(n theta) - a_c sin(n theta))/n: it is neither input work nor
dissipated energy in the plant's energy accumulators.
"""
from __future__ import annotations

import numpy as np

from .. import layout as L
from .base import Effect, EffectError, ParamSpec


class MotorCoggingTorque(Effect):
    name = "motor_cogging_torque"
    signature = ("a residual periodic in the motor angle, n per revolution (spectral line at n x the "
                 "motor rotation frequency), independent of the velocity sign")
    reveal = "slow constant-speed moves over several motor revolutions (several link degrees)"
    builtin = True

    def param_specs(self, robot):
        return (
            ParamSpec("right_sin_nm", 0.002, -0.5, 0.5, "N m", neutral=0.0),
            ParamSpec("right_cos_nm", 0.002, -0.5, 0.5, "N m", neutral=0.0),
            ParamSpec("left_sin_nm", 0.002, -0.5, 0.5, "N m", neutral=0.0),
            ParamSpec("left_cos_nm", 0.002, -0.5, 0.5, "N m", neutral=0.0),
            ParamSpec("periods_per_rev", 6.0, 1.0, 1000.0, "1/rev", fit=False),
        )

    def resolve(self, robot, values, where=""):
        out = super().resolve(robot, values, where)
        n = out["periods_per_rev"]
        if n != round(n):
            raise EffectError(f"{where}effect '{self.name}': parameter 'periods_per_rev' must be an integer "
                              f"(detents per revolution), got {n}")
        return out

    def apply(self, values, P):
        P[L.F_REAL] = 1.0
        P[L.F_COG] = 1.0
        P[L.COG_SR] = values["right_sin_nm"]
        P[L.COG_CR] = values["right_cos_nm"]
        P[L.COG_SL] = values["left_sin_nm"]
        P[L.COG_CL] = values["left_cos_nm"]
        P[L.COG_N] = values["periods_per_rev"]

    def correlate(self, signals):
        return np.sin(6.0 * signals["motor_right/position"])
