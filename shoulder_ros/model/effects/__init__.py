"""The library of physical effects (DESIGN.md section 4): one module per effect.

``BUILTIN_EFFECTS`` maps each effect name to its class; user effects load from files with
:func:`load_effect_file` and take part in the same way.
"""
from __future__ import annotations

from .base import Effect, EffectError, ParamSpec, load_effect_file
from .bearing_friction import BearingFriction
from .cable_compliance import CableCompliance
from .cable_slack import CableSlack
from .cable_stiffness_nonlinear import CableStiffnessNonlinear
from .joint_limits import JointLimits
from .motor_electrical import MotorElectrical
from .motor_friction import MotorFriction
from .payload import Payload
from .rotor_inertia import RotorInertia
from .sensor_delay import SensorDelay
from .spring_initial_tension import SpringInitialTension
from .transmission_loss import TransmissionLoss

__all__ = ["Effect", "EffectError", "ParamSpec", "load_effect_file", "BUILTIN_EFFECTS", "EFFECT_NAMES"]

BUILTIN_EFFECTS: dict[str, type[Effect]] = {
    cls.name: cls
    for cls in (
        RotorInertia, CableCompliance, CableStiffnessNonlinear, CableSlack, TransmissionLoss,
        BearingFriction, MotorFriction, MotorElectrical, SpringInitialTension, Payload, JointLimits,
        SensorDelay,
    )
}
EFFECT_NAMES = tuple(BUILTIN_EFFECTS)
