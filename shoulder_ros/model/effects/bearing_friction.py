"""``bearing_friction``: load-dependent bearing friction of Eq. 18 at winch#2, pulley and link axes.

M_fr = 35812.5 H d/(n r) [N mm] with H = tau n [kW] gives M_fr = 0.0358125 |tau| d / r [N m] with
tau the torque the shaft transmits, d the shaft diameter and r the drum that carries the
transmitted tension (67.5, 81, 57 mm); it opposes rotation (smoothed sign). ``coefficient`` is the
0.0358125 of the conversion (the paper calls the formula conservative).
"""
from __future__ import annotations

import numpy as np

from .. import layout as L
from .base import Effect, ParamSpec


class BearingFriction(Effect):
    name = "bearing_friction"
    signature = "|transmitted torque| times sign(velocity)"
    reveal = "slow sweeps with velocity reversals under load (large pitch)"
    builtin = True

    def param_specs(self, robot):
        return (ParamSpec("coefficient", robot.bearings.coefficient, 0.0, 1.0, "-"),)

    def apply(self, values, P):
        P[L.F_BEAR] = 1.0
        P[L.BCOEF] = values["coefficient"]

    def correlate(self, signals):
        t = signals["motor_right/effort"]
        return np.abs(t) * np.sign(signals["motor_right/velocity"])
