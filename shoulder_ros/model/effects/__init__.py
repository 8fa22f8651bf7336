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
from .drive_gain_error import DriveGainError
from .joint_limits import JointLimits
from .link_viscous_damping import LinkViscousDamping
from .motor_cogging_torque import MotorCoggingTorque
from .motor_directional_friction import MotorDirectionalFriction
from .motor_electrical import MotorElectrical
from .motor_friction import MotorFriction
from .motor_stribeck_friction import MotorStribeckFriction
from .motor_viscous_friction import MotorViscousFriction
from .payload import Payload
from .rotor_inertia import RotorInertia
from .sensor_delay import SensorDelay
from .spring_initial_tension import SpringInitialTension
from .transmission_backlash import TransmissionBacklash
from .transmission_loss import TransmissionLoss

__all__ = ["Effect", "EffectError", "ParamSpec", "load_effect_file", "BUILTIN_EFFECTS", "EFFECT_NAMES",
           "DESIGN_EFFECT_NAMES", "REAL_DRIVE_EFFECT_NAMES"]

_DESIGN = (
    RotorInertia, CableCompliance, CableStiffnessNonlinear, CableSlack, TransmissionLoss,
    BearingFriction, MotorFriction, MotorElectrical, SpringInitialTension, Payload, JointLimits,
    SensorDelay,
)
# the imperfections real drives have: deviations of a built drive from its design, with no DESIGN
# default value (their neutral values are "off"), so not in the ``full`` model
_REAL_DRIVE = (
    MotorStribeckFriction, MotorDirectionalFriction, MotorCoggingTorque, DriveGainError, MotorViscousFriction,
    LinkViscousDamping, TransmissionBacklash,
)
BUILTIN_EFFECTS: dict[str, type[Effect]] = {cls.name: cls for cls in _DESIGN + _REAL_DRIVE}
EFFECT_NAMES = tuple(BUILTIN_EFFECTS)
#: the effects of DESIGN.md section 4 (every one on in ``full``)
DESIGN_EFFECT_NAMES = tuple(cls.name for cls in _DESIGN)
#: the real-drive imperfections (off in every shipped model)
REAL_DRIVE_EFFECT_NAMES = tuple(cls.name for cls in _REAL_DRIVE)
