"""The unit of a physical effect: parameters with bounds, contribution, residual signature.

A built-in effect writes its switch and values into the compiled parameter vector (``apply``); the
dynamics themselves are small compiled functions in :mod:`shoulder_ros.model.dynamics` that the
effect's module documents. A user effect (a file outside the package, loaded by path) adds a
generalised torque computed from the plant's signals (``generalized_torque``), evaluated once per
input sample and held over it, or transforms the measured outputs (``transform_outputs``).
"""
from __future__ import annotations

import importlib.util
import inspect
import os
from dataclasses import dataclass
from typing import Any, Mapping

import numpy as np

from ..parameters import RobotParameters

__all__ = ["ParamSpec", "Effect", "EffectError", "load_effect_file"]


class EffectError(ValueError):
    """An effect configuration is wrong (unknown effect or parameter, value out of bounds...)."""


@dataclass(frozen=True)
class ParamSpec:
    """One effect parameter: default, physical bounds, SI unit; ``fit`` marks it free in a fit."""

    name: str
    default: float
    lower: float
    upper: float
    unit: str
    fit: bool = True
    log_scale: bool = False  # fit in log space (positive parameters spanning decades)
    # the value at which the parameter has no effect ("off": a scale 1, a signed amplitude 0, a
    # friction level 0), inside [lower, upper]; None: not declared
    neutral: float | None = None


class Effect:
    """Base class of every physical effect (built-in or user-written).

    Subclasses set the class attributes and implement :meth:`param_specs` and either
    :meth:`apply` (built-in: compiled contribution) or :meth:`generalized_torque` /
    :meth:`transform_outputs` (user effects and output-side effects).
    """

    name: str = ""
    requires: tuple[str, ...] = ()
    signature: str = ""  # the signal the effect's presence correlates with
    reveal: str = ""  # the excitation that makes it identifiable
    builtin: bool = False

    def param_specs(self, robot: RobotParameters) -> tuple[ParamSpec, ...]:
        """Parameters with defaults taken from the robot parameters where they exist there."""
        return ()

    # -- built-in contribution -----------------------------------------------------------------
    def apply(self, values: Mapping[str, float], P: np.ndarray) -> None:
        """Write the switch and values into the compiled parameter vector ``P``."""

    # -- user contribution (held over each input sample) ---------------------------------------
    has_torque: bool = False

    def generalized_torque(self, t_s: float, signals: Mapping[str, float],
                           values: Mapping[str, float]) -> tuple[float, float, float, float]:
        """Extra generalised torques (pitch, yaw, motor_right, motor_left) in N m."""
        return 0.0, 0.0, 0.0, 0.0

    # -- output side (e.g. a measurement delay) -------------------------------------------------
    #: seconds of past true signals the transformed output at t reads (a causal transform): 0 for
    #: a memoryless one (an encoder offset or scale), d for a delay of d s. None (not declared): it
    #: may read the whole record, and a streaming path (the closed loop of ``shoulder-sim record``,
    #: the ``plant_sim`` node) refuses it; see :mod:`shoulder_ros.model.effects.outputs`.
    output_memory_s: float | None = None

    def transform_outputs(self, t_s: np.ndarray, signals: dict[str, np.ndarray],
                          values: Mapping[str, float]) -> dict[str, np.ndarray]:
        """Return the outputs as the sensors would see them (default: unchanged).

        ``t_s``: sample times (s); ``signals``: true signals (``layout.OUTPUT_NAMES``, SI units) on
        them; the returned dict replaces the signals it names. An override may add a keyword
        argument ``context=None`` to receive an :class:`~shoulder_ros.model.effects.outputs.OutputContext`
        (the re-set windows and the measured signals); every caller goes through
        :func:`~shoulder_ros.model.effects.outputs.apply_output_transforms`.
        """
        return signals

    # -- analysis -------------------------------------------------------------------------------
    def correlate(self, signals: Mapping[str, np.ndarray]) -> np.ndarray:
        """The signal the effect's presence correlates with, from measured/predicted signals."""
        return np.zeros_like(next(iter(signals.values())))

    # -- helpers --------------------------------------------------------------------------------
    def resolve(self, robot: RobotParameters, values: Mapping[str, Any] | None, where: str = "") -> dict[str, float]:
        """Defaults filled in and every value checked against its bounds."""
        specs = {s.name: s for s in self.param_specs(robot)}
        values = dict(values or {})
        unknown = sorted(set(values) - set(specs))
        if unknown:
            raise EffectError(f"{where}effect '{self.name}': unknown parameter(s) {unknown}; known: {sorted(specs)}")
        out: dict[str, float] = {}
        for n, s in specs.items():
            v = values.get(n, s.default)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v):
                raise EffectError(f"{where}effect '{self.name}': parameter '{n}' must be a finite number, got {v!r}")
            v = float(v)
            if v < s.lower or v > s.upper:
                raise EffectError(f"{where}effect '{self.name}': parameter '{n}' = {v} outside [{s.lower}, {s.upper}] {s.unit}")
            out[n] = v
        return out


def load_effect_file(path: str) -> list[Effect]:
    """Load every :class:`Effect` subclass defined in a Python file outside the package."""
    path = os.path.abspath(path)
    if not os.path.isfile(path):
        raise EffectError(f"user effect file not found: {path}")
    mod_name = "shoulder_user_effect_" + os.path.splitext(os.path.basename(path))[0]
    spec = importlib.util.spec_from_file_location(mod_name, path)
    if spec is None or spec.loader is None:
        raise EffectError(f"cannot import user effect file {path}")
    module = importlib.util.module_from_spec(spec)
    try:
        spec.loader.exec_module(module)
    except Exception as exc:  # report the user's error with the file name
        raise EffectError(f"user effect file {path} failed to import: {exc}") from exc
    found = []
    for _, obj in inspect.getmembers(module, inspect.isclass):
        if issubclass(obj, Effect) and obj is not Effect and obj.__module__ == mod_name:
            inst = obj()
            if not inst.name:
                raise EffectError(f"{path}: effect class {obj.__name__} has no 'name'")
            inst.builtin = False
            found.append(inst)
    if not found:
        raise EffectError(f"{path}: no Effect subclass found (subclass shoulder_ros.model.effects.Effect)")
    return found
