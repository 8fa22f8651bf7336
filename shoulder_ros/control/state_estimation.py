"""Joint-state estimation from raw encoder counts and measured currents (no rclpy).

Counts convention (shared with the sensor model): angle_rad = counts * 2 pi / counts_per_rev.
Link angles come from the link encoders when fitted, else from the motor encoders through the ideal
kinematics (Eqs. 1-6). Velocities are filtered differences: a first-order low-pass (cut-off
``velocity_cutoff_hz``) applied to the backward difference of each position, discretised exactly
for the actual sample interval (so irregular sample times are handled). Motor effort is K_t times
the measured current (N m).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from shoulder_ros.model.kinematics import motor_to_joint

__all__ = ["EncoderReading", "JointEstimate", "counts_to_rad", "FilteredDifference", "JointStateEstimator"]


@dataclass(frozen=True)
class EncoderReading:
    """One raw hardware sample: time (s), counts, measured currents (A); ``stamp_ns``: the same time
    in integer ns when the device gives it (stamps and sample intervals then stay exact; a float of
    seconds near 1.8e9 s resolves 0.24 us)."""

    stamp_s: float
    motor_counts: np.ndarray  # [right, left]
    current_a: np.ndarray  # [right, left]
    link_counts: np.ndarray | None = None  # [pitch, yaw] when link encoders are fitted
    stamp_ns: int | None = None


@dataclass(frozen=True)
class JointEstimate:
    """Estimated state in SI units, joint_states order pieces."""

    stamp_s: float
    link_position_rad: np.ndarray
    link_velocity_rad_s: np.ndarray
    motor_position_rad: np.ndarray
    motor_velocity_rad_s: np.ndarray
    motor_effort_nm: np.ndarray
    link_from_link_encoders: bool


def rad_per_count(counts_per_rev: float) -> float:
    """Encoder resolution (rad per count)."""
    return 2.0 * math.pi / counts_per_rev


def counts_to_rad(counts, counts_per_rev: float) -> np.ndarray:
    """Encoder counts -> angle (rad)."""
    return np.asarray(counts, dtype=float) * rad_per_count(counts_per_rev)


class FilteredDifference:
    """Velocity by backward difference through a first-order low-pass (cut-off in Hz).

    The state is kept in Python floats (a few joints: scalar arithmetic is several times cheaper
    than numpy calls on 2-element arrays); :attr:`value` is the filtered velocity as an array."""

    def __init__(self, cutoff_hz: float, size: int = 2) -> None:
        if cutoff_hz <= 0:
            raise ValueError("cutoff_hz must be positive")
        self.tau_s = 1.0 / (2.0 * math.pi * cutoff_hz)
        self._last_t: float | None = None
        self._last_x = [0.0] * size
        self._value = [0.0] * size

    @property
    def value(self) -> np.ndarray:
        """The filtered velocity (a new array)."""
        return np.array(self._value)

    def update_values(self, t_s: float, x) -> list[float]:
        """:meth:`update` returning a list of floats (the filter state itself: do not modify it)."""
        if self._last_t is None:
            self._last_t, self._last_x = t_s, [float(v) for v in x]
            return self._value
        dt = t_s - self._last_t
        if dt <= 0.0:
            return self._value
        alpha = 1.0 - math.exp(-dt / self.tau_s)
        xs = [float(v) for v in x]
        if len(xs) != len(self._value):
            raise ValueError(f"expected {len(self._value)} values, got {len(xs)}")
        self._value = [v + alpha * ((xi - xl) / dt - v) for v, xi, xl in zip(self._value, xs, self._last_x)]
        self._last_t, self._last_x = t_s, xs
        return self._value

    def update(self, t_s: float, x: np.ndarray) -> np.ndarray:
        return np.array(self.update_values(t_s, x))


class JointStateEstimator:
    """Counts + currents -> :class:`JointEstimate`."""

    def __init__(self, motor_counts_per_rev: float, link_counts_per_rev: float, torque_constant_nm_per_a: float,
                 velocity_cutoff_hz: float = 100.0, use_link_encoders: bool = True) -> None:
        self.motor_cpr = float(motor_counts_per_rev)
        self.link_cpr = float(link_counts_per_rev)
        self.kt = float(torque_constant_nm_per_a)
        self.use_link_encoders = use_link_encoders
        self._motor_vel = FilteredDifference(velocity_cutoff_hz)
        self._link_vel = FilteredDifference(velocity_cutoff_hz)
        self._ns0: int | None = None  # the first integer-ns stamp: filter times are taken relative to it

    def update(self, r: EncoderReading) -> JointEstimate:
        k = rad_per_count(self.motor_cpr)  # counts_to_rad, in scalars
        mr, ml = float(r.motor_counts[0]) * k, float(r.motor_counts[1]) * k
        if r.stamp_ns is not None:  # exact sample intervals from the integer stamps
            if self._ns0 is None:
                self._ns0 = r.stamp_ns
            t_f = (r.stamp_ns - self._ns0) * 1e-9
        else:
            t_f = r.stamp_s
        mv = self._motor_vel.update_values(t_f, (mr, ml))
        from_link = self.use_link_encoders and r.link_counts is not None
        if from_link:
            kl = rad_per_count(self.link_cpr)
            lp = (float(r.link_counts[0]) * kl, float(r.link_counts[1]) * kl)
        else:
            lp = tuple(float(v) for v in motor_to_joint(mr, ml))
        lv = self._link_vel.update_values(t_f, lp)
        return JointEstimate(r.stamp_s, np.array(lp), np.array(lv), np.array((mr, ml)), np.array(mv),
                             np.array((self.kt * float(r.current_a[0]), self.kt * float(r.current_a[1]))), from_link)
