"""``cable_compliance``: elastic cable stages and differential (Secs. 3.2, Eqs. 13-14).

Each stage is a closed loop of two spans of stiffness EA/L with span damping c = beta EA/L: tension
difference 2(EA/L) delta (+ damping), torque -r dT on the driver and +R dT on the driven member. The
differential has K_p = 4 EA R_1^2 / L and K_y = 4 EA R_3^2 / L. Switches the plant to the flexible
structure (8 bodies); requires ``rotor_inertia`` (a massless motor node is singular). Shows as a
residual correlated with the transmitted torque (link angle minus motor angle / 18).
"""
from __future__ import annotations

from .. import layout as L
from .base import Effect, ParamSpec


class CableCompliance(Effect):
    name = "cable_compliance"
    requires = ("rotor_inertia",)
    signature = "transmitted torque (link-side deflection)"
    reveal = "multisine in pitch and yaw with link encoders; high-torque segments"
    builtin = True

    def param_specs(self, robot):
        c = robot.cable
        return (
            ParamSpec("axial_stiffness_n", c.axial_stiffness_n, 1e3, 1e8, "N", log_scale=True),
            ParamSpec("stage_damping_s", c.stage_damping_s, 0.0, 1e-2, "s", fit=False),
            ParamSpec("differential_damping_s", c.differential_damping_s, 0.0, 1e-2, "s", fit=False),
        )

    def apply(self, values, P):
        P[L.F_COMPL] = 1.0
        P[L.EA] = values["axial_stiffness_n"]
        P[L.BETA_S] = values["stage_damping_s"]
        P[L.BETA_D] = values["differential_damping_s"]

    def correlate(self, signals):
        from ..kinematics import motor_to_joint
        p_m, _ = motor_to_joint(signals["motor_right/position"], signals["motor_left/position"])
        return signals["shoulder_pitch/position"] - p_m
