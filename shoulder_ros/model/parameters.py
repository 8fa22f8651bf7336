"""Robot parameters: typed dataclasses in SI units loaded from ``msg_config/robot.yaml``.

Every value in the YAML file is written as ``name: {value: <number>, source: "<where it is from>"}``
(``source`` is "Table 1 ..." for values the paper publishes and "assumed ..." for the rest, see
DESIGN.md section 3). Loading validates the file: an unknown key, a missing value, a wrong sign or a
non-physical value raises :class:`ParameterError` naming the key and the file.
"""
from __future__ import annotations

import dataclasses
import math
import os
from dataclasses import dataclass, field, fields
from typing import Any, Mapping

import yaml

from .yamlio import safe_load_file

__all__ = [
    "ParameterError",
    "Geometry",
    "Cable",
    "Motor",
    "Inertia",
    "Spring",
    "Bearings",
    "EndStops",
    "Sensors",
    "RobotParameters",
    "load_robot_parameters",
    "default_robot_yaml",
    "config_dir",
]

GRAVITY_M_S2 = 9.80665


class ParameterError(ValueError):
    """A parameter file is wrong; the message names the file and the key."""


def _p(kind: str = "positive", lo: float | None = None, hi: float | None = None):
    """Field metadata: ``kind`` is positive / nonnegative / any; optional physical range."""
    return field(metadata={"kind": kind, "lo": lo, "hi": hi})


@dataclass(frozen=True)
class Geometry:
    """Drum radii (m), link length (m) and joint limits (rad); Table 1."""

    stage1_driver_radius_m: float = _p(hi=1.0)  # winch#1 drum r, 45 mm diameter
    stage1_driven_radius_m: float = _p(hi=1.0)  # winch#2 big drum R, 135 mm diameter
    stage2_driver_radius_m: float = _p(hi=1.0)  # winch#2 small drum r, 54 mm diameter
    stage2_driven_radius_m: float = _p(hi=1.0)  # pulley#1/#2 drum R, 162 mm diameter
    differential_pitch_radius_m: float = _p(hi=1.0)  # R_1, mating step 114 mm diameter
    differential_yaw_radius_m: float = _p(hi=1.0)  # R_3, mating step 114 mm diameter
    link_length_m: float = _p(hi=5.0)  # l_o, shoulder centre to tip
    joint_limit_rad: float = _p(hi=math.pi / 2)  # +-65 deg


@dataclass(frozen=True)
class Cable:
    """Cable rope: axial stiffness EA (N), pretension (N), span lengths (m), friction, damping."""

    axial_stiffness_n: float = _p()  # EA
    pretension_n: float = _p()  # T_0
    stage1_span_m: float = _p(hi=5.0)
    stage2_span_m: float = _p(hi=5.0)
    differential_span_m: float = _p(hi=5.0)
    groove_friction: float = _p(hi=2.0)  # mu (GF = L mu / R_3), Eqs. 11-12
    effective_friction: float = _p(hi=2.0)  # mu_eff, Eqs. 11-12
    stage_damping_s: float = _p("nonnegative", hi=1.0)  # beta: span damping c = beta EA/L
    differential_damping_s: float = _p("nonnegative", hi=1.0)


@dataclass(frozen=True)
class Motor:
    """Brushed DC motor and its PI current-loop drive (per side)."""

    torque_constant_nm_per_a: float = _p(hi=100.0)  # K_t
    back_emf_v_s_per_rad: float = _p(hi=100.0)  # K_e
    resistance_ohm: float = _p(hi=1e3)
    inductance_h: float = _p(hi=10.0)
    rotor_inertia_kg_m2: float = _p(hi=10.0)  # rotor + winch#1
    coulomb_friction_nm: float = _p("nonnegative", hi=10.0)
    viscous_friction_nm_s_per_rad: float = _p("nonnegative", hi=10.0)
    friction_velocity_rad_s: float = _p(hi=100.0)  # omega_s of tanh(omega/omega_s) at the motor
    bus_voltage_v: float = _p(hi=1e4)
    current_limit_a: float = _p(hi=1e4)
    current_kp_v_per_a: float = _p(hi=1e6)
    current_ki_v_per_a_s: float = _p("nonnegative", hi=1e9)


@dataclass(frozen=True)
class Inertia:
    """Rotational inertias (kg m^2) and link mass properties."""

    winch2_kg_m2: float = _p(hi=10.0)
    pulley_kg_m2: float = _p(hi=10.0)
    pitch_aggregate_kg_m2: float = _p(hi=100.0)  # I_a about X
    link_mass_kg: float = _p(hi=1e3)  # m_l
    link_com_m: float = _p("nonnegative", hi=5.0)  # l_c
    link_ixx_kg_m2: float = _p(hi=100.0)
    link_iyy_kg_m2: float = _p(hi=100.0)
    link_izz_kg_m2: float = _p(hi=100.0)
    payload_kg: float = _p("nonnegative", hi=100.0)  # m_L at the tip (Table 1: up to 10 kg)
    gravity_m_s2: float = _p("nonnegative", hi=100.0)


@dataclass(frozen=True)
class Spring:
    """Pitch counterbalance spring: anchor b above the axis, attachment a along the link."""

    attach_m: float = _p(hi=5.0)  # a
    anchor_m: float = _p(hi=5.0)  # b
    stiffness_n_per_m: float = _p("nonnegative", hi=1e7)  # k (design: m_l g l_c / (a b))
    initial_tension_n: float = _p("nonnegative", hi=1e4)  # F_i of the real spring


@dataclass(frozen=True)
class Bearings:
    """Eq. 18 bearing friction: shaft diameters (m); coefficient 35812.5 in the paper's units."""

    winch2_shaft_m: float = _p(hi=1.0)
    pulley_shaft_m: float = _p(hi=1.0)
    link_shaft_m: float = _p(hi=1.0)
    coefficient: float = _p(hi=1.0)  # 0.0358125 = 35812.5 N mm kW^-1 ... converted (Eq. 18)


@dataclass(frozen=True)
class EndStops:
    """Stiff damped end stops at the joint limits."""

    stiffness_nm_per_rad: float = _p(hi=1e8)
    damping_nm_s_per_rad: float = _p("nonnegative", hi=1e6)


@dataclass(frozen=True)
class Sensors:
    """Sensor model: encoders, current sensing, sampling."""

    motor_counts_per_rev: float = _p(hi=1e9)
    link_encoders: float = _p("nonnegative", hi=1.0)  # 1 = link encoders fitted, 0 = none
    link_counts_per_rev: float = _p(hi=1e9)
    current_noise_a: float = _p("nonnegative", hi=100.0)
    position_noise_rad: float = _p("nonnegative", hi=1.0)
    sample_period_s: float = _p(hi=1.0)
    latency_s: float = _p("nonnegative", hi=1.0)


@dataclass(frozen=True)
class RobotParameters:
    """All physical parameters of the shoulder joint (SI units)."""

    geometry: Geometry
    cable: Cable
    motor: Motor
    inertia: Inertia
    spring: Spring
    bearings: Bearings
    end_stops: EndStops
    sensors: Sensors
    sources: Mapping[str, str] = field(default_factory=dict, compare=False)

    def replace(self, **groups: Any) -> "RobotParameters":
        """A copy with whole groups or ``group__field`` values replaced."""
        new: dict[str, Any] = {}
        for key, val in groups.items():
            if "__" in key:
                grp, name = key.split("__", 1)
                base = new.get(grp, getattr(self, grp))
                new[grp] = dataclasses.replace(base, **{name: float(val)})
            else:
                new[key] = val
        return dataclasses.replace(self, **new)

    @property
    def design_spring_stiffness_n_per_m(self) -> float:
        """k = m_l g l_c / (a b): cancels link gravity at zero yaw when F_i = 0 (DESIGN 3)."""
        i, s = self.inertia, self.spring
        return i.link_mass_kg * i.gravity_m_s2 * i.link_com_m / (s.attach_m * s.anchor_m)


_GROUPS = {
    "geometry": Geometry,
    "cable": Cable,
    "motor": Motor,
    "inertia": Inertia,
    "spring": Spring,
    "bearings": Bearings,
    "end_stops": EndStops,
    "sensors": Sensors,
}


def config_dir() -> str:
    """Directory of the shipped YAML (source tree or installed share/shoulder_ros/msg_config)."""
    here = os.path.dirname(os.path.abspath(__file__))
    src = os.path.normpath(os.path.join(here, "..", "..", "msg_config"))
    if os.path.isdir(src):
        return src
    try:  # installed by colcon: share/shoulder_ros/msg_config
        from ament_index_python.packages import get_package_share_directory

        return os.path.join(get_package_share_directory("shoulder_ros"), "msg_config")
    except Exception:  # pragma: no cover - depends on the install
        prefix = os.environ.get("VIRTUAL_ENV", "")
        return os.path.join(prefix, "share", "shoulder_ros", "msg_config")


def default_robot_yaml() -> str:
    """Path of the shipped ``robot.yaml``."""
    return os.path.join(config_dir(), "robot.yaml")


def _check_value(path: str, key: str, raw: Any, meta: Mapping[str, Any]) -> float:
    if isinstance(raw, bool) or not isinstance(raw, (int, float)):
        raise ParameterError(f"{path}: '{key}' must be a number, got {raw!r}")
    val = float(raw)
    if not math.isfinite(val):
        raise ParameterError(f"{path}: '{key}' must be finite, got {raw!r}")
    kind = meta.get("kind", "positive")
    if kind == "positive" and val <= 0.0:
        raise ParameterError(f"{path}: '{key}' must be positive, got {val}")
    if kind == "nonnegative" and val < 0.0:
        raise ParameterError(f"{path}: '{key}' must not be negative, got {val}")
    lo, hi = meta.get("lo"), meta.get("hi")
    if lo is not None and val < lo:
        raise ParameterError(f"{path}: '{key}' = {val} is below the physical range (>= {lo})")
    if hi is not None and val > hi:
        raise ParameterError(f"{path}: '{key}' = {val} is not physical (expected <= {hi})")
    return val


def parse_robot_parameters(data: Any, path: str = "<robot parameters>") -> RobotParameters:
    """Build :class:`RobotParameters` from a parsed YAML mapping; ``path`` names it in errors."""
    if not isinstance(data, Mapping):
        raise ParameterError(f"{path}: top level must be a mapping of parameter groups")
    unknown = sorted(set(data) - set(_GROUPS))
    if unknown:
        raise ParameterError(f"{path}: unknown parameter group(s) {unknown}; known: {sorted(_GROUPS)}")
    groups: dict[str, Any] = {}
    sources: dict[str, str] = {}
    for gname, cls in _GROUPS.items():
        if gname not in data:
            raise ParameterError(f"{path}: missing parameter group '{gname}'")
        gdata = data[gname]
        if not isinstance(gdata, Mapping):
            raise ParameterError(f"{path}: group '{gname}' must be a mapping")
        names = {f.name: f for f in fields(cls)}
        extra = sorted(set(gdata) - set(names))
        if extra:
            raise ParameterError(f"{path}: unknown key(s) {[gname + '.' + e for e in extra]}")
        values = {}
        for name, f in names.items():
            key = f"{gname}.{name}"
            if name not in gdata:
                raise ParameterError(f"{path}: missing value '{key}'")
            entry = gdata[name]
            if isinstance(entry, Mapping):
                bad = sorted(set(entry) - {"value", "source"})
                if bad:
                    raise ParameterError(f"{path}: '{key}' has unknown field(s) {bad}")
                if "value" not in entry or entry["value"] is None:
                    raise ParameterError(f"{path}: missing value '{key}'")
                if not entry.get("source"):
                    raise ParameterError(f"{path}: '{key}' has no 'source' (Table 1 or assumed)")
                raw, sources[key] = entry["value"], str(entry["source"])
            else:
                raw = entry
                if raw is None:
                    raise ParameterError(f"{path}: missing value '{key}'")
                sources[key] = "unspecified"
            values[name] = _check_value(path, key, raw, f.metadata)
        groups[gname] = cls(**values)
    params = RobotParameters(**groups, sources=sources)
    _check_consistency(params, path)
    return params


def _check_consistency(p: RobotParameters, path: str) -> None:
    """Cross-field checks that single-value bounds cannot express."""
    g = p.geometry
    if g.stage1_driven_radius_m <= g.stage1_driver_radius_m:
        raise ParameterError(f"{path}: 'geometry.stage1_driven_radius_m' must exceed the driver radius (a reduction)")
    if g.stage2_driven_radius_m <= g.stage2_driver_radius_m:
        raise ParameterError(f"{path}: 'geometry.stage2_driven_radius_m' must exceed the driver radius (a reduction)")
    if p.spring.anchor_m == p.spring.attach_m:
        raise ParameterError(f"{path}: 'spring.anchor_m' equal to 'spring.attach_m' lets the spring length reach zero")
    i = p.inertia
    # body inertia triangle inequality (a physical rigid body)
    a, b, c = i.link_ixx_kg_m2, i.link_iyy_kg_m2, i.link_izz_kg_m2
    if a + b < c or a + c < b or b + c < a:
        raise ParameterError(f"{path}: 'inertia.link_i**' violate the triangle inequality of a rigid body")
    if p.sensors.link_encoders not in (0.0, 1.0):
        raise ParameterError(f"{path}: 'sensors.link_encoders' must be 0 or 1")


def load_robot_parameters(path: str | None = None) -> RobotParameters:
    """Load and validate robot parameters from ``path`` (default: the shipped robot.yaml)."""
    path = path or default_robot_yaml()
    try:
        data = safe_load_file(path)
    except FileNotFoundError as exc:
        raise ParameterError(f"{path}: file not found") from exc
    except yaml.YAMLError as exc:
        raise ParameterError(f"{path}: not valid YAML: {exc}") from exc
    return parse_robot_parameters(data, path)
