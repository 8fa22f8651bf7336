"""Named identification experiments: sequences of excitations (pure functions of time, no rclpy).

An :class:`Experiment` is a trajectory like an :class:`~shoulder_ros.control.excitation.Excitation`
(``duration_s``, ``traj(t) -> (position_rad, velocity_rad_s)`` in [pitch, yaw] about the centre):
its segments run one after the other, segment i on [T_i, T_i + d_i) at its own time t - T_i. The
joint controller runs one (:class:`~shoulder_ros.control.joint_loop.JointControlLoop`, parameter
``experiment`` of the node), the virtual experiments too.

:data:`EXPERIMENTS` (every target within +-50 deg): ``multisine`` (pitch and yaw interleaved
lines), ``chirp_pitch``, ``chirp_yaw``, ``sweep_pitch`` / ``sweep_yaw`` (slow sweeps with
reversals), ``high_torque`` (fast minimum-jerk moves), ``large_pitch`` (+-45 deg pitch excursions)
and ``identification`` (all of them concatenated, each a fixed share of the duration).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from .excitation import Excitation, make_excitation

__all__ = ["EXPERIMENTS", "MAX_TARGET_RAD", "Experiment", "make_experiment"]

EXPERIMENTS = ("identification", "multisine", "chirp_pitch", "chirp_yaw", "sweep_pitch", "sweep_yaw",
               "high_torque", "large_pitch")
MAX_TARGET_RAD = math.radians(50.0)
_D = math.radians
_SHARES = {"multisine": 0.25, "chirp_pitch": 0.1, "chirp_yaw": 0.1, "sweep_pitch": 0.1, "sweep_yaw": 0.1,
           "high_torque": 0.15, "large_pitch": 0.2}


def _one(name: str, d: float, seed: int) -> Excitation:
    fade = min(1.0, d / 8)
    if name == "multisine":
        return make_excitation("multisine", amplitude_rad=_D(12), duration_s=d, axis="both", f_min_hz=0.2,
                               f_max_hz=4.0, seed=seed, fade_s=fade)
    if name in ("chirp_pitch", "chirp_yaw"):
        return make_excitation("chirp", amplitude_rad=_D(8), duration_s=d, axis=name.split("_")[1], f_min_hz=0.2,
                               f_max_hz=5.0, fade_s=fade)
    if name in ("sweep_pitch", "sweep_yaw"):
        return make_excitation("sweep", amplitude_rad=_D(30), duration_s=d, axis=name.split("_")[1],
                               frequency_hz=max(0.1, 2.0 / d), sharpness=0.95, fade_s=fade)
    if name == "high_torque":
        return make_excitation("high_torque", amplitude_rad=_D(20), duration_s=d, axis="both", move_s=0.25,
                               hold_s=0.3)
    if name == "large_pitch":
        return make_excitation("pitch_excursion", amplitude_rad=_D(45), duration_s=d, axis="pitch",
                               hold_fraction=0.25)
    raise ValueError(f"unknown experiment {name!r}; known: {sorted(EXPERIMENTS)}")


@dataclass(frozen=True)
class Experiment:
    """Segments run back to back (see the module docstring)."""

    name: str
    segments: tuple[Excitation, ...]

    @property
    def duration_s(self) -> float:
        return float(sum(s.duration_s for s in self.segments))

    def __call__(self, t: Any) -> tuple[np.ndarray, np.ndarray]:
        if isinstance(t, (float, int)) and not isinstance(t, bool):  # one control tick
            t0 = 0.0
            for seg in self.segments:
                if t < t0 + seg.duration_s:
                    return seg(float(t) - t0) if t >= t0 else (np.zeros(2), np.zeros(2))
                t0 += seg.duration_s
            return np.zeros(2), np.zeros(2)
        tt = np.atleast_1d(np.asarray(t, dtype=float))
        pos, vel = np.zeros(tt.shape + (2,)), np.zeros(tt.shape + (2,))
        t0 = 0.0
        for seg in self.segments:
            m = (tt >= t0) & (tt < t0 + seg.duration_s)
            if m.any():
                pos[m], vel[m] = seg(tt[m] - t0)
            t0 += seg.duration_s
        return pos, vel

    def check_limits(self, limit_rad: float = MAX_TARGET_RAD) -> None:
        for seg in self.segments:
            seg.check_limits(limit_rad + 1e-9)


def make_experiment(name: str, duration_s: float, seed: int = 0) -> Experiment:
    """Experiment ``name`` filling ``duration_s`` (s); ValueError for an unknown name or a target
    beyond +-50 deg."""
    T = float(duration_s)
    if not T > 0:
        raise ValueError("duration_s must be positive")
    if name == "identification":
        segs = tuple(_one(k, T * f, seed) for k, f in _SHARES.items())
    else:
        segs = (_one(name, T, seed),)
    exp = Experiment(name, segs)
    exp.check_limits()
    return exp
