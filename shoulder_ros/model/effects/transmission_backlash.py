"""``transmission_backlash``: lost motion (backlash / dead zone) between each motor and its winch#2.

``play_rad`` is the total lost motion referred to the pulley (link-coordinate) angle: with the
motor held, the pulley turns through ``play_rad`` before the transmission takes up; at the motor
that is a half play h = n1 n2 play/2 (n1 n2 = 9). A cable drive has no gear teeth: the play stands
for a loose motor coupling or keyed drum, or a loop that has lost its pretension. It sits in
stage 1 (motor -> winch#2), where such a play is most likely.

- Flexible models (``cable_compliance``): a dead band of the stage-1 stretch. Inside
  |r theta_m - R theta_w| < r h the stage carries no tension (no stiffness, no damping: the motor
  turns freely, against its own friction); outside, the contact stretch is the stretch -+ r h.
  Exact energy bookkeeping (the span damping dissipates only in contact).
- Rigid models: the motor and link stay rigidly geared, so the play can only be a lost motion of
  the motor angle against the link: the motor leads the rigid angle 9 q_pulley by +-h on the flank
  its stage-1 cable torque pushes, h tanh(tau_1 / ``flank_torque_nm``) (the flank changes over
  that torque, an instantaneous crossing of the play; ``flank_torque_nm`` is not used by the
  flexible structure). The link motion and every torque are those of the rigid model: only the
  motor position channels see it.

The residual shows in the motor positions against the link positions (a step of the play at every
reversal of the transmitted torque, i.e. of the motor-side torque, not of the velocity).
"""
from __future__ import annotations

import numpy as np

from .. import layout as L
from .base import Effect, ParamSpec


class TransmissionBacklash(Effect):
    name = "transmission_backlash"
    signature = ("motor angle minus 9 x link angle jumps by the play at every reversal of the "
                 "transmitted torque; motor position channels only (rigid), link ringing at take-up (flexible)")
    reveal = "torque reversals at low speed (slow back-and-forth moves, gravity load changes) with link encoders"
    builtin = True

    def param_specs(self, robot):
        return (ParamSpec("play_rad", 0.25 * np.pi / 180.0, 0.0, 0.05, "rad", neutral=0.0),
                ParamSpec("flank_torque_nm", 1.0e-3, 1.0e-6, 1.0, "N m", fit=False))

    def apply(self, values, P):
        nn = (P[L.R1B] / P[L.R1A]) * (P[L.R2B] / P[L.R2A])
        P[L.F_BACKLASH] = 1.0
        P[L.BL_HALF] = 0.5 * nn * values["play_rad"]
        P[L.BL_FLANK] = values["flank_torque_nm"]

    def correlate(self, signals):
        return np.sign(signals["motor_right/effort"])
