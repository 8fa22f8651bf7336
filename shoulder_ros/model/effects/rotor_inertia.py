"""``rotor_inertia``: motor rotor + winch#1 inertia J_m (kg m^2), Fig. 5 I_m.

Flexible model: the motor shaft's own inertia. Rigid model: reflected as 2 N^2 J_m (N = 9) into both
diagonal entries of the joint mass matrix (162 J_m). Shows as torque correlated with motor
acceleration.
"""
from __future__ import annotations

import numpy as np

from .. import layout as L
from .base import Effect, ParamSpec


class RotorInertia(Effect):
    name = "rotor_inertia"
    signature = "motor acceleration"
    reveal = "multisine or chirp in pitch and yaw up to 10-20 Hz"
    builtin = True

    def param_specs(self, robot):
        return (ParamSpec("rotor_inertia_kg_m2", robot.motor.rotor_inertia_kg_m2, 1e-6, 1e-1, "kg m^2", log_scale=True),)

    def apply(self, values, P):
        P[L.F_ROTOR] = 1.0
        P[L.JM] = values["rotor_inertia_kg_m2"]

    def correlate(self, signals):
        v = signals["motor_right/velocity"] + signals["motor_left/velocity"]
        return np.gradient(v)
