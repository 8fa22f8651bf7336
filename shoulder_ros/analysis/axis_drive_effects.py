"""The imperfections real drives have, for the single-axis family (``model: single_axis``).

:class:`AxisEffect` subclasses, registered into :data:`shoulder_ros.analysis.single_axis.BUILTIN_EFFECTS`
when this module is imported (``single_axis`` imports it after defining that dict; importing this
module first works too). Forces in N (prismatic) or N m (rotary), the axis position q in m or rad:

- ``directional_coulomb_friction``: Fc_pos sigma(q') for q' > 0, Fc_neg sigma(q') for q' < 0
  (separate levels per direction; neutral 0 each; sigma = sign, or tanh(q'/v_s)).
- ``axis_cogging``: a_sin sin(2 pi q / period) + a_cos cos(2 pi q / period), position-periodic (signed
  amplitudes, neutral 0, linear; ``period`` fixed in fits: 2 pi/6 rad is 6 detents per revolution
  of a direct-drive rotary axis, a geared or prismatic axis needs its own period in axis units).
- ``drive_gain_error``: the axis receives ``gain`` x the recorded (commanded) force (neutral 1).
  Not an additive force: the family applies :meth:`DriveGainError.input_gain` (inverse dynamics
  predicts (M q'' + sum f) / gain, a simulation drives the axis with gain x F).

The others of the shoulder's list are already in the single-axis library or not expressible:
Stribeck friction is ``coulomb_friction`` + ``stribeck_friction`` ((Fc + Fs exp(-(q'/v_st)^2)) sign(q'),
the law as is in inverse dynamics); viscous friction of the drive and of the load are one
``viscous_friction`` on one rigid axis; a backlash between motor and load needs two bodies, and a
measurement-side play (the position read on one side of the play) would need an output transform of
the measured position by the force direction, which the family's interface (``mass``, ``force``,
``delay``) does not have: not provided.
"""
from __future__ import annotations

from typing import Any, Mapping

import numpy as np

from shoulder_ros.analysis import single_axis as _single_axis
from shoulder_ros.analysis.family import EffectInfo, ParamSpec
from shoulder_ros.analysis.single_axis import AxisEffect

__all__ = ["DirectionalCoulombFriction", "Cogging", "DriveGainError", "AXIS_DRIVE_EFFECTS"]


def _sigma(v: np.ndarray, v_s: float) -> np.ndarray:
    return np.tanh(v / v_s) if v_s > 0 else np.sign(v)


class DirectionalCoulombFriction(AxisEffect):
    """Coulomb friction with a level per direction of motion (a worn or preloaded guide, gravity
    acting on a belt's one side): (Fc_pos + Fc_neg)/2 sign(q') + (Fc_pos - Fc_neg)/2 |sign(q')|."""

    info = EffectInfo(
        "directional_coulomb_friction",
        (ParamSpec("Fc_pos", 1.0, 0.0, 1e4, "N or N m", neutral=0.0),
         ParamSpec("Fc_neg", 1.0, 0.0, 1e4, "N or N m", neutral=0.0),
         ParamSpec("v_s", 0.0, 0.0, 1.0, "m/s or rad/s", fit=False)),
        signature="a friction step at velocity reversals whose size differs between the two directions "
                  "(residual ~ |sign(q')| or sign(q') in one direction only)",
        reveal="slow back-and-forth moves, equally long in both directions")

    def force(self, q, v, p, *, v_eps=0.0, **kw):
        s = _sigma(np.asarray(v, dtype=float), max(float(p.get("v_s", 0.0)), v_eps))
        return p["Fc_pos"] * np.maximum(s, 0.0) + p["Fc_neg"] * np.minimum(s, 0.0)

    def correlate(self, q, v, a, p):
        return np.maximum(np.sign(v), 0.0)


class Cogging(AxisEffect):
    """Position-periodic detent force/torque (cogging of a permanent-magnet motor, screw ripple)."""

    info = EffectInfo(
        "axis_cogging",
        (ParamSpec("a_sin", 1.0, -1e4, 1e4, "N or N m", neutral=0.0),
         ParamSpec("a_cos", 1.0, -1e4, 1e4, "N or N m", neutral=0.0),
         ParamSpec("period", 2.0 * np.pi / 6.0, 1e-6, 1e3, "m or rad", fit=False)),
        signature="a residual periodic in the position (period ``period``), independent of the velocity sign",
        reveal="slow constant-speed moves over several periods")

    def force(self, q, v, p, **kw):
        ph = 2.0 * np.pi * np.asarray(q, dtype=float) / p["period"]
        return p["a_sin"] * np.sin(ph) + p["a_cos"] * np.cos(ph)

    def correlate(self, q, v, a, p):
        return np.sin(2.0 * np.pi * np.asarray(q, dtype=float) / p["period"])


class DriveGainError(AxisEffect):
    """The drive delivers ``gain`` x the commanded force (torque-constant or current-gain error)."""

    info = EffectInfo(
        "drive_gain_error",
        (ParamSpec("gain", 1.0, 0.5, 1.5, "-", neutral=1.0),),
        signature="an inverse-dynamics residual proportional to the recorded force, (1/gain - 1) F "
                  "(regresses on the command with R^2 near 1)",
        reveal="large, varied forces (accelerations and loads) in both directions")

    def input_gain(self, p: Mapping[str, float]) -> float:
        """Factor between the force the axis receives and the recorded (commanded) force."""
        return float(p["gain"])

    def correlate(self, q, v, a, p):
        return np.asarray(a, dtype=float)  # the inertial force dominates the recorded force

    def force(self, q: np.ndarray, v: np.ndarray, p: Mapping[str, float], **kw: Any) -> np.ndarray:
        return np.zeros_like(np.asarray(q, dtype=float))


AXIS_DRIVE_EFFECTS: dict[str, type[AxisEffect]] = {
    cls.info.name: cls for cls in (DirectionalCoulombFriction, Cogging, DriveGainError)
}

# register (a name the family already has is left alone)
for _name, _cls in AXIS_DRIVE_EFFECTS.items():
    _single_axis.BUILTIN_EFFECTS.setdefault(_name, _cls)
