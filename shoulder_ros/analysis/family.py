"""The contract between the analysis engine and a model family (shoulder or single-axis drive).

The engine (compare, locate, diagnose, improve, report) only talks to a :class:`ModelFamily`: it
asks for predictions of measured channels under a set of effects, and for the library of effects it
may add. The effect library, the fitting strategy and the residual mode stay independent choices
(STYLE.md, PySINDy-like composition).

Residual modes:

- ``free_run``: replay the recorded inputs from the measured initial state.
- ``short_horizon``: the same, with the state re-set from the measurements every ``horizon_s``.
- ``inverse_dynamics``: predicted input torque/force from the measured motion, compared with the
  recorded input.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Mapping, Protocol

import numpy as np

from ..model.effects.base import ParamSpec  # one definition for model and analysis

__all__ = ["ParamSpec", "EffectInfo", "Recording", "ModelFamily", "MODES", "EffectValues"]

MODES = ("free_run", "short_horizon", "inverse_dynamics")

EffectValues = dict[str, dict[str, float]]  # effect name -> {parameter name: value}


@dataclass(frozen=True)
class EffectInfo:
    """What the analysis needs to know about an effect (built-in or user-loaded)."""

    name: str
    params: tuple[ParamSpec, ...]
    requires: tuple[str, ...] = ()
    signature: str = ""  # the signal its presence correlates with, e.g. "sign(motor velocity)"
    reveal: str = ""  # the excitation that makes it identifiable, e.g. "slow sweeps with reversals"
    builtin: bool = True

    def defaults(self) -> dict[str, float]:
        return {p.name: p.default for p in self.params}

    def fit_params(self) -> tuple[ParamSpec, ...]:
        return tuple(p for p in self.params if p.fit)


@dataclass
class Recording:
    """Measured data on a uniform time grid.

    ``channels`` maps ``<topic>/<joint>/<field>`` (e.g. ``joint_states/motor_right/position``,
    ``motor_driver/applied/motor_right/effort``) to arrays of the same length as ``t`` (s).
    """

    t: np.ndarray
    channels: dict[str, np.ndarray]
    source: str = ""
    meta: dict[str, Any] = field(default_factory=dict)

    @property
    def dt(self) -> float:
        """Median sample period (s), cached per time array (it is asked for on every prediction)."""
        key = (id(self.t), len(self.t))
        hit = self.__dict__.get("_dt_cache")
        if hit is not None and hit[0] == key:
            return hit[1]
        dt = float(np.median(np.diff(self.t))) if len(self.t) > 1 else 0.0
        self.__dict__["_dt_cache"] = (key, dt)
        return dt

    def __len__(self) -> int:
        return len(self.t)

    def slice(self, start: int, stop: int) -> "Recording":
        return Recording(self.t[start:stop], {k: v[start:stop] for k, v in self.channels.items()},
                         self.source, dict(self.meta))


class ModelFamily(Protocol):
    """A configured model (structure + effect values) that can predict a recording."""

    kind: str  # "shoulder" or "single_axis"

    def effects(self) -> EffectValues:
        """Effects present in this model with their parameter values."""

    def library(self) -> Mapping[str, EffectInfo]:
        """Every effect this family knows (built-in and user-loaded), present or not."""

    def with_effects(self, effects: EffectValues) -> "ModelFamily":
        """A copy with exactly these effects (raises ValueError if a requirement is missing)."""

    def output_channels(self, rec: Recording, mode: str) -> list[str]:
        """Measured channels scored in ``mode`` (present in ``rec``)."""

    def predict(self, rec: Recording, mode: str, horizon_s: float = 0.2) -> dict[str, np.ndarray]:
        """Predicted values of ``output_channels(rec, mode)`` on ``rec.t``."""

    def correlate_signal(self, rec: Recording, effect: str) -> np.ndarray:
        """The signal the effect's presence correlates with, computed from the measurements."""

    def noise_floor(self, rec: Recording, channel: str) -> float:
        """Expected RMS of a perfect model's residual on ``channel`` (quantisation, sensor noise)."""

    def to_config(self) -> dict[str, Any]:
        """A YAML-able model configuration (``model:``, ``effects:`` ...) that reloads to this model."""
