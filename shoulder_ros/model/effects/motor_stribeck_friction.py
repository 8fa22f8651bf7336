"""``motor_stribeck_friction``: Stribeck friction with stiction at the motors (with ``motor_friction``).

Together with ``motor_friction``'s Coulomb level F_c the motor support friction is the Stribeck law

    tau = -(F_c + (F_s - F_c) exp(-(omega/v_st)^2)) sigma(omega) - b omega,

this effect adding the excess (F_s - F_c) exp(-(omega/v_st)^2) sigma(omega), omega the motor
rate. ``sigma`` is ``motor_friction``'s smoothed sign tanh(omega/omega_s) (``friction_velocity_rad_s``,
0.05 rad/s at the defaults), a regularisation of the stick phase: below the break-away torque F_s
the shaft does not stop exactly but creeps at omega = omega_s artanh(tau_applied / F_s) (at half the
break-away torque 0.027 rad/s at the motor, 0.003 rad/s at the link). A smaller omega_s holds the
standstill more tightly but stiffens the equations: a fixed-step RK4 needs
F_s h / (omega_s J) < 2.8 with J the inertia on the motor shaft (1.5e-4 kg m^2 in a flexible model
at h = 200 us: F_s / omega_s < 2 N m s/rad; reflected link inertia about 1.4e-3 kg m^2 in a rigid
one at 1 ms: F_s / omega_s < 4 N m s/rad).

Parameters: ``stiction_excess_nm`` F_s - F_c (N m, neutral 0), ``stribeck_velocity_rad_s`` v_st at
the motor (rad/s). Requires ``motor_friction`` (its Coulomb level is F_c).
"""
from __future__ import annotations

import numpy as np

from .. import layout as L
from .base import Effect, ParamSpec


class MotorStribeckFriction(Effect):
    name = "motor_stribeck_friction"
    requires = ("motor_friction",)
    signature = ("friction above the Coulomb level near zero motor speed, decaying as "
                 "exp(-(omega/v_st)^2) sign(omega); break-away spikes after standstill")
    reveal = "very slow motor moves (|omega| ~ v_st) and starts from rest in both directions"
    builtin = True

    def param_specs(self, robot):
        return (
            ParamSpec("stiction_excess_nm", 0.01, 0.0, 1.0, "N m", neutral=0.0),
            ParamSpec("stribeck_velocity_rad_s", 0.5, 0.01, 20.0, "rad/s", log_scale=True),
        )

    def apply(self, values, P):
        P[L.F_REAL] = 1.0
        P[L.F_STRIB] = 1.0
        P[L.STR_EXC] = values["stiction_excess_nm"]
        P[L.STR_V] = values["stribeck_velocity_rad_s"]

    def correlate(self, signals):
        w = signals["motor_right/velocity"]
        return np.exp(-(w / 0.5) ** 2) * np.sign(w)
