"""``transmission_loss``: cable-groove slip loss of Eq. 17, eta = 1 - M/(2 R EA).

Each stage output and the differential carry a loss torque (1 - eta)|M| = M^2/(2 R EA) opposing the
driven member's rotation (smoothed sign). ``loss_scale`` multiplies the paper's formula (1 = Eq. 17).
At the default EA this is about 0.009 N m at 10 N m of link torque (0.09 %), far below the bearing
friction: see the README on its identifiability.
"""
from __future__ import annotations

import numpy as np

from .. import layout as L
from .base import Effect, ParamSpec


class TransmissionLoss(Effect):
    name = "transmission_loss"
    signature = "transmitted torque squared times sign(velocity)"
    reveal = "high-torque segments at steady velocity, both directions"
    builtin = True

    def param_specs(self, robot):
        return (ParamSpec("loss_scale", 1.0, 0.0, 1e4, "-"),)

    def apply(self, values, P):
        P[L.F_TLOSS] = 1.0
        P[L.TL_SCALE] = values["loss_scale"]

    def correlate(self, signals):
        t = signals["motor_right/effort"]
        return t * t * np.sign(signals["motor_right/velocity"])
