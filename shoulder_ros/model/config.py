"""Model configurations: which effects are on, with which values (``msg_config/models/*.yaml``).

A model YAML::

    model: shoulder            # the family (shoulder; single_axis is the analysis' test-rig model)
    description: ...
    robot: robot.yaml          # optional, relative to this file; default the shipped robot.yaml
    user_effects: [my_effect.py]   # optional files outside the package, relative to this file
    effects:                   # effect name -> parameter values; an absent effect is off
      rotor_inertia: {}
      cable_compliance: {axial_stiffness_n: 1.0e5}

Loading checks every name and value and that each effect's requirements are present.
"""
from __future__ import annotations

import copy
import os
from dataclasses import dataclass, field
from typing import Any, Mapping

import numpy as np

from . import layout as L
from .effects import BUILTIN_EFFECTS, Effect, EffectError, load_effect_file
from .parameters import ParameterError, RobotParameters, config_dir, load_robot_parameters
from .yamlio import safe_load_file

__all__ = ["ModelConfig", "load_model", "model_from_dict", "parameter_vector", "ConfigError"]


class ConfigError(ValueError):
    """A model configuration is wrong; the message names the file and the problem."""


@dataclass
class ModelConfig:
    """A configured shoulder model: robot parameters + enabled effects with resolved values."""

    robot: RobotParameters
    effects: dict[str, dict[str, float]]
    library: dict[str, Effect]
    name: str = "custom"
    description: str = ""
    source: str = ""
    user_effect_files: list[str] = field(default_factory=list)
    robot_file: str | None = None

    @property
    def flexible(self) -> bool:
        return "cable_compliance" in self.effects

    @property
    def electrical(self) -> bool:
        return "motor_electrical" in self.effects

    def has(self, effect: str) -> bool:
        return effect in self.effects

    def with_effects(self, effects: Mapping[str, Mapping[str, float] | None], name: str | None = None) -> "ModelConfig":
        """A copy with exactly ``effects`` (values resolved and checked)."""
        resolved = _resolve_effects(self.robot, self.library, effects, self.source or "<model>")
        return ModelConfig(self.robot, resolved, self.library, name or self.name, self.description, self.source,
                           list(self.user_effect_files), self.robot_file)

    def added(self, effect: str, values: Mapping[str, float] | None = None) -> "ModelConfig":
        eff = copy.deepcopy(self.effects)
        eff[effect] = dict(values or {})
        return self.with_effects(eff)

    def to_dict(self) -> dict[str, Any]:
        """YAML-able form that :func:`model_from_dict` reloads to the same model."""
        d: dict[str, Any] = {"model": "shoulder", "name": self.name}
        if self.description:
            d["description"] = self.description
        if self.robot_file:
            d["robot"] = os.path.abspath(self.robot_file)
        if self.user_effect_files:
            d["user_effects"] = [os.path.abspath(p) for p in self.user_effect_files]
        d["effects"] = {k: {n: float(v) for n, v in vals.items()} for k, vals in self.effects.items()}
        return d


def _resolve_effects(robot, library, effects, where) -> dict[str, dict[str, float]]:
    if not isinstance(effects, Mapping):
        raise ConfigError(f"{where}: 'effects' must be a mapping of effect name -> parameter values")
    out: dict[str, dict[str, float]] = {}
    for name, vals in effects.items():
        if name not in library:
            raise ConfigError(f"{where}: unknown effect '{name}'; known: {sorted(library)}")
        if vals is not None and not isinstance(vals, Mapping):
            raise ConfigError(f"{where}: effect '{name}' must map parameter names to values, got {vals!r}")
        try:
            out[name] = library[name].resolve(robot, vals, f"{where}: ")
        except EffectError as exc:
            raise ConfigError(str(exc)) from exc
    for name in out:
        missing = [r for r in library[name].requires if r not in out]
        if missing:
            raise ConfigError(f"{where}: effect '{name}' requires {missing} (add it to 'effects')")
    return out


def model_from_dict(data: Mapping[str, Any], source: str = "<model>", base_dir: str | None = None) -> ModelConfig:
    """Build a :class:`ModelConfig` from a parsed model YAML mapping."""
    if not isinstance(data, Mapping):
        raise ConfigError(f"{source}: top level must be a mapping")
    allowed = {"model", "name", "description", "robot", "user_effects", "effects"}
    unknown = sorted(set(data) - allowed)
    if unknown:
        raise ConfigError(f"{source}: unknown key(s) {unknown}; allowed: {sorted(allowed)}")
    family = data.get("model", "shoulder")
    if family != "shoulder":
        raise ConfigError(f"{source}: model '{family}' is not the shoulder model (single_axis models are "
                          "loaded by shoulder_ros.analysis.families.load_family)")
    base_dir = base_dir or os.getcwd()
    robot_file = data.get("robot")
    if robot_file:
        robot_file = robot_file if os.path.isabs(robot_file) else os.path.join(base_dir, robot_file)
    try:
        robot = load_robot_parameters(robot_file)
    except ParameterError as exc:
        raise ConfigError(str(exc)) from exc
    library: dict[str, Effect] = {n: cls() for n, cls in BUILTIN_EFFECTS.items()}
    files = []
    for p in data.get("user_effects") or []:
        path = p if os.path.isabs(p) else os.path.join(base_dir, p)
        try:
            for eff in load_effect_file(path):
                if eff.name in library:
                    raise ConfigError(f"{source}: user effect '{eff.name}' in {path} clashes with an existing effect")
                library[eff.name] = eff
        except EffectError as exc:
            raise ConfigError(f"{source}: {exc}") from exc
        files.append(path)
    if "effects" not in data:
        raise ConfigError(f"{source}: missing 'effects' mapping (an empty mapping means every effect off)")
    effects = _resolve_effects(robot, library, data.get("effects") or {}, source)
    return ModelConfig(robot, effects, library, str(data.get("name", os.path.splitext(os.path.basename(source))[0])),
                       str(data.get("description", "")), source, files, robot_file)


def load_model(name_or_path: str | os.PathLike[str]) -> ModelConfig:
    """Load a model configuration: a shipped name (``nominal``, ``full``...) or a YAML path."""
    s = os.fspath(name_or_path)
    if not os.path.exists(s) and not s.endswith((".yaml", ".yml")):
        s = os.path.join(config_dir(), "models", s + ".yaml")
    if not os.path.isfile(s):
        raise ConfigError(f"{s}: model file not found (shipped: nominal, full)")
    try:
        data = safe_load_file(s)
    except Exception as exc:
        raise ConfigError(f"{s}: not valid YAML: {exc}") from exc
    return model_from_dict(data, s, os.path.dirname(os.path.abspath(s)))


def parameter_vector(cfg: ModelConfig) -> tuple[np.ndarray, np.ndarray]:
    """The compiled parameter vector P and the Eq. 11 moment tables of a configuration."""
    r = cfg.robot
    g, c, m, i, s, b, e = r.geometry, r.cable, r.motor, r.inertia, r.spring, r.bearings, r.end_stops
    if abs(g.differential_pitch_radius_m - g.differential_yaw_radius_m) > 1e-12:
        raise ConfigError(f"{cfg.source}: the model assumes equal mating steps R_1 = R_3 (paper Sec. 2.2)")
    P = np.zeros(L.NP)
    vals = {
        "R1A": g.stage1_driver_radius_m, "R1B": g.stage1_driven_radius_m,
        "R2A": g.stage2_driver_radius_m, "R2B": g.stage2_driven_radius_m,
        "RD": g.differential_pitch_radius_m, "LTIP": g.link_length_m, "LIMIT": g.joint_limit_rad,
        "EA": c.axial_stiffness_n, "T0": c.pretension_n, "LS1": c.stage1_span_m, "LS2": c.stage2_span_m,
        "LSD": c.differential_span_m, "BETA_S": c.stage_damping_s, "BETA_D": c.differential_damping_s,
        "KT": m.torque_constant_nm_per_a, "KE": m.back_emf_v_s_per_rad, "RES": m.resistance_ohm,
        "IND": m.inductance_h, "JM": m.rotor_inertia_kg_m2, "TAUC": m.coulomb_friction_nm,
        "BVISC": m.viscous_friction_nm_s_per_rad, "OMS": m.friction_velocity_rad_s, "VBUS": m.bus_voltage_v,
        "IMAX": m.current_limit_a, "KPI": m.current_kp_v_per_a, "KII": m.current_ki_v_per_a_s,
        "JW": i.winch2_kg_m2, "JPL": i.pulley_kg_m2, "IA": i.pitch_aggregate_kg_m2, "ML": i.link_mass_kg,
        "LC": i.link_com_m, "IXX": i.link_ixx_kg_m2, "IYY": i.link_iyy_kg_m2, "IZZ": i.link_izz_kg_m2,
        "MPAY": 0.0, "G": i.gravity_m_s2,
        "SPA": s.attach_m, "SPB": s.anchor_m, "SPK": s.stiffness_n_per_m, "SPFI": 0.0,
        "BD_W": b.winch2_shaft_m, "BD_P": b.pulley_shaft_m, "BD_L": b.link_shaft_m, "BCOEF": b.coefficient,
        "TL_SCALE": 1.0, "KSTOP": e.stiffness_nm_per_rad, "CSTOP": e.damping_nm_s_per_rad,
        "TAB_DP": 1.0, "TAB_DY": 1.0,
        # real-drive imperfections off: unit drive gains, zero amplitudes (scales that are never
        # divided by zero even when their effect is off)
        "GAIN_R": 1.0, "GAIN_L": 1.0, "STR_V": 1.0, "COG_N": 6.0, "BL_FLANK": 1.0e-3,
    }
    for k, v in vals.items():
        P[L.P_INDEX[k]] = v
    tab = np.zeros((2, 2))
    for name, values in cfg.effects.items():
        eff = cfg.library[name]
        eff.apply(values, P)
    if "cable_stiffness_nonlinear" in cfg.effects:
        eff = cfg.library["cable_stiffness_nonlinear"]
        tab, sp, sy = eff.tables(cfg.effects["cable_stiffness_nonlinear"], r, P[L.EA])
        P[L.TAB_DP], P[L.TAB_DY] = sp, sy
    return P, tab
