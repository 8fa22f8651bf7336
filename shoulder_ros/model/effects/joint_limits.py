"""``joint_limits``: stiff damped end stops at +-65 deg (Table 1) on pitch and yaw.

Beyond the limit: tau = -k_stop (q - q_lim) - c_stop q', never pulling the link back into the stop.
"""
from __future__ import annotations

import numpy as np

from .. import layout as L
from .base import Effect, ParamSpec


class JointLimits(Effect):
    name = "joint_limits"
    signature = "|position| near the limit"
    reveal = "motion into the end stops"
    builtin = True

    def param_specs(self, robot):
        return (
            ParamSpec("limit_rad", robot.geometry.joint_limit_rad, 0.1, 1.6, "rad", fit=False),
            ParamSpec("stiffness_nm_per_rad", robot.end_stops.stiffness_nm_per_rad, 1.0, 1e7, "N m/rad", fit=False),
            ParamSpec("damping_nm_s_per_rad", robot.end_stops.damping_nm_s_per_rad, 0.0, 1e5, "N m s/rad", fit=False),
        )

    def apply(self, values, P):
        P[L.F_LIMITS] = 1.0
        P[L.LIMIT] = values["limit_rad"]
        P[L.KSTOP] = values["stiffness_nm_per_rad"]
        P[L.CSTOP] = values["damping_nm_s_per_rad"]

    def correlate(self, signals):
        return np.maximum(np.abs(signals["shoulder_pitch/position"]), np.abs(signals["shoulder_yaw/position"]))
