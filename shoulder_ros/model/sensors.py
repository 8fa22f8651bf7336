"""Sensor model: encoder quantisation, current-sensor noise (seeded), measurement latency.

Measured channels (what a drive reports): motor encoder counts (1000/rev, Table 1), link encoder
counts when fitted, motor currents (A). Latency = ``sensors.latency_s`` of the robot plus the
``sensor_delay`` effect's ``delay_s`` when that effect is on. Counts are rounded to the nearest
count (unbiased); angle = counts * 2 pi / counts_per_rev.
"""
from __future__ import annotations

import math
from collections import deque
from typing import Mapping

import numpy as np

from .config import ModelConfig

__all__ = ["SensorModel", "MEASURED_SOURCES"]

# measured channel -> true signal it samples
MEASURED_SOURCES = {
    "motor_right/counts": "motor_right/position",
    "motor_left/counts": "motor_left/position",
    "shoulder_pitch/counts": "shoulder_pitch/position",
    "shoulder_yaw/counts": "shoulder_yaw/position",
    "motor_right/current_a": "motor_right/current",
    "motor_left/current_a": "motor_left/current",
}


class SensorModel:
    """Turns true signals into measurements, batch (:meth:`measure`) or step-wise (:meth:`sample`)."""

    def __init__(self, cfg: ModelConfig, seed: int | None = 0):
        s = cfg.robot.sensors
        self.motor_rad_per_count = 2.0 * math.pi / s.motor_counts_per_rev
        self.link_rad_per_count = 2.0 * math.pi / s.link_counts_per_rev
        self.link_encoders = s.link_encoders >= 0.5
        self.current_noise_a = s.current_noise_a
        self.position_noise_rad = s.position_noise_rad
        self.delay_s = s.latency_s + (cfg.effects["sensor_delay"]["delay_s"] if "sensor_delay" in cfg.effects else 0.0)
        self.rng = np.random.default_rng(seed)
        self._hist: deque[tuple[float, dict[str, float]]] = deque()

    @property
    def channels(self) -> tuple[str, ...]:
        ch = ["motor_right/counts", "motor_left/counts"]
        if self.link_encoders:
            ch += ["shoulder_pitch/counts", "shoulder_yaw/counts"]
        return tuple(ch + ["motor_right/current_a", "motor_left/current_a"])

    def _quantise(self, name: str, value):
        res = self.link_rad_per_count if name.startswith("shoulder") else self.motor_rad_per_count
        if self.position_noise_rad > 0:
            value = value + self.rng.normal(0.0, self.position_noise_rad, np.shape(value))
        return np.rint(np.asarray(value) / res).astype(np.int64)

    def measure(self, t_s: np.ndarray, signals: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
        """Measurements at the sample times ``t_s`` from true signals sampled at the same times."""
        t = np.asarray(t_s, dtype=float)
        out: dict[str, np.ndarray] = {}
        for ch in self.channels:
            src = np.asarray(signals[MEASURED_SOURCES[ch]], dtype=float)
            if self.delay_s > 0:
                src = np.interp(t - self.delay_s, t, src, left=src[0], right=src[-1])
            if ch.endswith("/counts"):
                out[ch] = self._quantise(ch, src)
            else:
                out[ch] = src + (self.rng.normal(0.0, self.current_noise_a, src.shape) if self.current_noise_a > 0 else 0.0)
        return out

    def sample(self, t_s: float, signals: Mapping[str, float]) -> dict[str, float]:
        """One measurement at time ``t_s`` (step-wise use by the simulator node; keeps a history)."""
        self._hist.append((float(t_s), {k: float(signals[v]) for k, v in MEASURED_SOURCES.items()}))
        target = t_s - self.delay_s
        while len(self._hist) > 2 and self._hist[1][0] <= target:
            self._hist.popleft()
        (t0, a), = [self._hist[0]]
        if target <= t0 or len(self._hist) == 1:
            vals = a
        else:
            t1, b = self._hist[1]
            f = 0.0 if t1 == t0 else min(1.0, (target - t0) / (t1 - t0))
            vals = {k: a[k] + f * (b[k] - a[k]) for k in a}
        out: dict[str, float] = {}
        for ch in self.channels:
            v = vals[ch]
            if ch.endswith("/counts"):
                out[ch] = int(self._quantise(ch, v))
            else:
                out[ch] = v + (float(self.rng.normal(0.0, self.current_noise_a)) if self.current_noise_a > 0 else 0.0)
        return out

    def counts_to_rad(self, name: str, counts):
        """Angle (rad) of a count value on channel ``name``."""
        res = self.link_rad_per_count if name.startswith("shoulder") else self.motor_rad_per_count
        return np.asarray(counts, dtype=float) * res
