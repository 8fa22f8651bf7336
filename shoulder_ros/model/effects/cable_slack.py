"""``cable_slack``: a cable span whose tension would fall below zero goes slack.

Span tensions T_0 +- (k delta + c delta') clipped at zero; beyond |k delta| > T_0 only the tight span
pulls and the loop stiffness halves. Acts on both stages and (with the linear law) on the
differential circuits. Requires ``cable_compliance``. Parameter: the pretension T_0 (N).
"""
from __future__ import annotations

import numpy as np

from .. import layout as L
from .base import Effect, ParamSpec


class CableSlack(Effect):
    name = "cable_slack"
    requires = ("cable_compliance",)
    signature = "extra deflection at transmitted torques beyond the pretension limit"
    reveal = "high-torque segments (torque near the motors' limit)"
    builtin = True

    def param_specs(self, robot):
        return (ParamSpec("pretension_n", robot.cable.pretension_n, 1.0, 5000.0, "N", log_scale=True),)

    def apply(self, values, P):
        P[L.F_SLACK] = 1.0
        P[L.T0] = values["pretension_n"]

    def correlate(self, signals):
        e = signals["motor_right/effort"] - signals["motor_left/effort"]
        return np.abs(e) ** 3 * np.sign(e)
