"""Model layer: parameters, kinematics (Eqs. 1-10), effects, plant, integrator, sensors, equilibria.

Public surface::

    cfg = load_model("nominal" | "full" | path)   # ModelConfig
    plant = Plant(cfg)
    x = plant.rest_state(pitch_rad, yaw_rad)
    x = plant.step(x, motor_torque_nm, dt_s, enabled=True)
    res = plant.simulate(t_s, motor_torque_nm, x0)  # SimResult with named signals
    m = SensorModel(cfg, seed).measure(t_s, res.signals)
"""
from .config import ConfigError, ModelConfig, load_model, model_from_dict
from .effects import BUILTIN_EFFECTS, Effect, EffectError, ParamSpec, load_effect_file
from .parameters import ParameterError, RobotParameters, load_robot_parameters
from .plant import Plant, SimResult
from .sensors import SensorModel

__all__ = [
    "ConfigError", "ModelConfig", "load_model", "model_from_dict", "BUILTIN_EFFECTS", "Effect",
    "EffectError", "ParamSpec", "load_effect_file", "ParameterError", "RobotParameters",
    "load_robot_parameters", "Plant", "SimResult", "SensorModel",
]
