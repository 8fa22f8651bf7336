"""Node parameters: declaration with typed defaults, overrides as dicts, the shipped params files."""
from __future__ import annotations

import os
from typing import Any, Iterable, Mapping

from rclpy.node import Node
from rclpy.parameter import Parameter
from rcl_interfaces.msg import ParameterDescriptor

from shoulder_ros.model.parameters import config_dir

__all__ = ["params_file", "normalize_overrides", "declare_parameters"]


def params_file(node_name: str) -> str:
    """Path of the shipped ``msg_config/<node>.yaml``."""
    return os.path.join(config_dir(), f"{node_name}.yaml")


def normalize_overrides(overrides: Iterable[Parameter] | Mapping[str, Any] | None) -> list[Parameter]:
    """Accept a list of rclpy Parameters or a plain dict {name: value}."""
    if overrides is None:
        return []
    if isinstance(overrides, Mapping):
        return [Parameter(k, value=list(v) if isinstance(v, tuple) else v) for k, v in overrides.items()]
    return list(overrides)


def _coerce(name: str, value: Any, default: Any) -> Any:
    if isinstance(default, bool):
        if isinstance(value, bool):
            return value
        raise ValueError(f"parameter {name!r} must be a bool, got {value!r}")
    if isinstance(default, float):
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            return float(value)
        raise ValueError(f"parameter {name!r} must be a number, got {value!r}")
    if isinstance(default, int):
        if isinstance(value, int) and not isinstance(value, bool):
            return value
        if isinstance(value, float) and value.is_integer():
            return int(value)
        raise ValueError(f"parameter {name!r} must be an integer, got {value!r}")
    if isinstance(default, str):
        return str(value)
    if isinstance(default, (list, tuple)):
        return [float(v) for v in value] if all(isinstance(v, (int, float)) for v in default) else list(value)
    return value


def declare_parameters(node: Node, defaults: Mapping[str, Any]) -> dict[str, Any]:
    """Declare each parameter (dynamic typing, so ``-p rate_hz:=1000`` works for a float) and return
    the values coerced to the type of the default. Unknown types or bad values raise ValueError."""
    desc = ParameterDescriptor(dynamic_typing=True)
    out: dict[str, Any] = {}
    for name, default in defaults.items():
        val = node.declare_parameter(name, default, desc).value
        out[name] = _coerce(name, default if val is None else val, default)
    return out

