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

from ..io.recording import Recording  # one container for io and analysis
from ..model.effects.base import ParamSpec  # one definition for model and analysis

__all__ = ["ParamSpec", "EffectInfo", "Recording", "ModelFamily", "MODES", "EffectValues", "AxisSignals",
           "ClueSignals"]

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
class AxisSignals:
    """One joint or motor as the clues see it (:mod:`shoulder_ros.analysis.clues`): measured
    ``position`` (rad or m) and ``velocity`` (rad/s or m/s) on the recording's samples; ``rotary``
    (periodicity searched per revolution); ``limits`` (lo, hi) of the position where the model
    knows them (joint stops), else None (the recorded range is used)."""

    position: np.ndarray
    velocity: np.ndarray
    rotary: bool = True
    limits: tuple[float, float] | None = None


@dataclass
class ClueSignals:
    """What a family gives the clues (optional ``ModelFamily.clue_signals(rec)``): ``axes`` by name
    (joints and motors), ``commands`` by input channel (N m or N, as recorded), and
    ``combinations``: label -> {input channel: weight}, linear combinations of the input channels'
    torque residuals worth analysing on their own (the shoulder's joint torques
    9 (tau_right +- tau_left))."""

    axes: dict[str, AxisSignals]
    commands: dict[str, np.ndarray]
    combinations: dict[str, dict[str, float]] = field(default_factory=dict)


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

    # optional: ``clue_signals(rec) -> ClueSignals`` (the clues' axes, commands and combinations);
    # ``locate_signals(rec)`` (signals to bin the residual against); ``modes()``

    def to_config(self) -> dict[str, Any]:
        """A YAML-able model configuration (``model:``, ``effects:`` ...) that reloads to this model."""
