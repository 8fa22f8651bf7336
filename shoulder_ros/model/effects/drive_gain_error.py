"""``drive_gain_error``: the drives deliver ``gain`` x the commanded torque (torque-constant error).

Motor m's shaft torque is gain_m K_t i with the current i regulated to the command / K_t as
designed, so the measured current (and the effort channel K_t i) shows the command while the
shaft gets gain_m times it. In the PI current-loop model (``motor_electrical``) the back-EMF
constant is scaled alike (K_e = K_t in SI), so the energy balance stays exact. Neutral 1 (a
dimensionless scale, searched on both sides of 1).
"""
from __future__ import annotations

from .. import layout as L
from .base import Effect, ParamSpec


class DriveGainError(Effect):
    name = "drive_gain_error"
    signature = ("a residual torque proportional to the applied command, (gain - 1) x tau_cmd, on each "
                 "motor (an inverse-dynamics residual that regresses on the command with R^2 near 1)")
    reveal = "large, varied torque commands on each motor (fast multisines, steps); not low-torque holds"
    builtin = True

    def param_specs(self, robot):
        return (ParamSpec("gain_right", 1.0, 0.5, 1.5, "-", neutral=1.0),
                ParamSpec("gain_left", 1.0, 0.5, 1.5, "-", neutral=1.0))

    def apply(self, values, P):
        P[L.F_REAL] = 1.0
        P[L.GAIN_R] = values["gain_right"]
        P[L.GAIN_L] = values["gain_left"]

    def correlate(self, signals):
        return signals["motor_right/effort"]
