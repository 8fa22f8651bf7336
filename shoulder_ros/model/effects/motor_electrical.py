"""``motor_electrical``: armature dynamics and the PI current loop with bus saturation (Fig. 5).

L di/dt = u - R i - K_e omega; the drive sets i_ref = tau_cmd/K_t (clipped at the current limit),
u = K_pi e + K_ii int(e) clipped at +-V_bus with conditional-integration anti-windup. Without this
effect the drive is an ideal current source (torque = command, clipped). Shows as a measured
current lagging the command and falling short at high speed (back-EMF eats the bus voltage).
"""
from __future__ import annotations

import numpy as np

from .. import layout as L
from .base import Effect, ParamSpec


class MotorElectrical(Effect):
    name = "motor_electrical"
    signature = "measured current minus command; motor speed (back-EMF)"
    reveal = "fast multisine or chirp with high motor speeds (voltage headroom)"
    builtin = True

    def param_specs(self, robot):
        m = robot.motor
        return (
            ParamSpec("current_kp_v_per_a", m.current_kp_v_per_a, 1e-3, 1e3, "V/A", log_scale=True),
            ParamSpec("current_ki_v_per_a_s", m.current_ki_v_per_a_s, 0.0, 1e7, "V/(A s)", fit=False),
            ParamSpec("bus_voltage_v", m.bus_voltage_v, 1.0, 1e3, "V"),
            ParamSpec("resistance_ohm", m.resistance_ohm, 1e-3, 1e2, "Ohm", fit=False),
            ParamSpec("inductance_h", m.inductance_h, 1e-7, 1.0, "H", fit=False, log_scale=True),
        )

    def apply(self, values, P):
        P[L.F_ELEC] = 1.0
        P[L.KPI] = values["current_kp_v_per_a"]
        P[L.KII] = values["current_ki_v_per_a_s"]
        P[L.VBUS] = values["bus_voltage_v"]
        P[L.RES] = values["resistance_ohm"]
        P[L.IND] = values["inductance_h"]

    def correlate(self, signals):
        return np.abs(signals["motor_right/velocity"])
