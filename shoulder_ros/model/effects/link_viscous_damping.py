"""``link_viscous_damping``: viscous damping at the link axes, -b_p pitch' and -b_y yaw' (N m).

Lubricated link bearings and seals; acts on the link directly, not through the transmission (so
it is not in the transmitted torques of the stages). Dissipates b_p pitch'^2 + b_y yaw'^2 (W).
Coefficients in N m s/rad, neutral 0.
"""
from __future__ import annotations

from .. import layout as L
from .base import Effect, ParamSpec


class LinkViscousDamping(Effect):
    name = "link_viscous_damping"
    signature = "a residual link torque proportional to the link rate (pitch', yaw'), largest in fast moves"
    reveal = "moves at several link speeds in both directions (multisines with large velocity)"
    builtin = True

    def param_specs(self, robot):
        return (ParamSpec("pitch_nm_s_per_rad", 0.05, 0.0, 50.0, "N m s/rad", neutral=0.0),
                ParamSpec("yaw_nm_s_per_rad", 0.05, 0.0, 50.0, "N m s/rad", neutral=0.0))

    def apply(self, values, P):
        P[L.F_REAL] = 1.0
        P[L.LVISC_P] = values["pitch_nm_s_per_rad"]
        P[L.LVISC_Y] = values["yaw_nm_s_per_rad"]

    def correlate(self, signals):
        return signals["shoulder_pitch/velocity"]
