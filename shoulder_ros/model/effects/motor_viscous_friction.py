"""``motor_viscous_friction``: viscous friction b omega at each motor shaft, as a free parameter.

The same law as ``motor_friction``'s viscous part (which the analysis holds fixed there), as its own
effect so that it can be fitted; with ``motor_friction`` on the two coefficients add. N m s/rad at
the motor, neutral 0. Seen at the link (rigid, ratio 9 per motor and both motors on each joint
coordinate): 2 x 81 b on pitch and on yaw.
"""
from __future__ import annotations

from .. import layout as L
from .base import Effect, ParamSpec


class MotorViscousFriction(Effect):
    name = "motor_viscous_friction"
    signature = "a residual motor torque proportional to the motor rate omega, on both motors"
    reveal = "moves at several motor speeds (fast multisines); separated from Coulomb friction by speed"
    builtin = True

    def param_specs(self, robot):
        return (ParamSpec("viscous_friction_nm_s_per_rad", 1.0e-4, 0.0, 0.1, "N m s/rad", neutral=0.0),)

    def apply(self, values, P):
        P[L.F_REAL] = 1.0
        P[L.MVISC] = values["viscous_friction_nm_s_per_rad"]

    def correlate(self, signals):
        return signals["motor_right/velocity"]
