"""``spring_initial_tension``: the real counterbalance spring's initial tension F_i (N).

F = k l + F_i, V_s = k l^2/2 + F_i l: with F_i > 0 the spring over-compensates gravity by
a b cos(p) F_i / l (about 0.9 N m up at the defaults), why the unpowered link pitches up (Sec. 4).
"""
from __future__ import annotations

import numpy as np

from .. import layout as L
from .base import Effect, ParamSpec


class SpringInitialTension(Effect):
    name = "spring_initial_tension"
    signature = "cos(pitch)/l(pitch) (pitch torque)"
    reveal = "large pitch excursions, slow"
    builtin = True

    def param_specs(self, robot):
        return (ParamSpec("initial_tension_n", robot.spring.initial_tension_n, 0.0, 1000.0, "N"),)

    def apply(self, values, P):
        P[L.SPFI] = values["initial_tension_n"]

    def correlate(self, signals):
        p = signals["shoulder_pitch/position"]
        return np.cos(p)
