"""``payload``: a point mass m_L at the tip (l_o): gravity g m_L l_o s_p c_y and inertia m_L l_o^2."""
from __future__ import annotations

import numpy as np

from .. import layout as L
from .base import Effect, ParamSpec


class Payload(Effect):
    name = "payload"
    signature = "cos(pitch) cos(yaw) (gravity torque) and joint acceleration"
    reveal = "large pitch excursions"
    builtin = True

    def param_specs(self, robot):
        return (ParamSpec("payload_kg", robot.inertia.payload_kg, 0.0, 20.0, "kg"),)

    def apply(self, values, P):
        P[L.MPAY] = values["payload_kg"]

    def correlate(self, signals):
        return np.cos(signals["shoulder_pitch/position"]) * np.cos(signals["shoulder_yaw/position"])
