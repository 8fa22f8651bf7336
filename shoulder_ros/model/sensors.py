"""Sensor model: encoder quantisation, current-sensor noise (seeded), measurement latency.

Measured channels (what a drive reports): motor encoder counts (1000/rev, Table 1), link encoder
counts when fitted, motor currents (A). Latency = ``sensors.latency_s`` of the robot plus the
``sensor_delay`` effect's ``delay_s`` when that effect is on. Counts are rounded to the nearest
count (unbiased); angle = counts * 2 pi / counts_per_rev.
"""
from __future__ import annotations

import math
from collections import deque
from typing import Mapping, Sequence

import numpy as np

from .config import ModelConfig
from .layout import Y_INDEX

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
# their rows in the plant's output vector (layout.OUTPUT_NAMES), in MEASURED_SOURCES order
_SOURCE_ROWS = tuple(Y_INDEX[v] for v in MEASURED_SOURCES.values())
_INT64_BOUND = 9.2e18  # |counts| below this round in Python ints as numpy's int64 cast does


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
        self._hist: deque[tuple[float, tuple[float, ...]]] = deque()  # (t, sources) for the delay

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
        """One measurement at time ``t_s`` (step-wise use; keeps a history for the delay):
        channel name -> value (counts as int, currents in A), from the named true signals."""
        return dict(zip(self.channels, self._sample(t_s, tuple(float(signals[v]) for v in MEASURED_SOURCES.values()))))

    def sample_outputs(self, t_s: float, y: Sequence[float]) -> list[float]:
        """:meth:`sample` from the plant's output row instead of a dict of named signals.

        ``y``: the true signals at ``t_s`` (s) in ``layout.OUTPUT_NAMES`` order (e.g.
        ``PlantStream.y`` or its ``tolist()``); only the measured sources are read, by index.
        Returns the measurements in :attr:`channels` order: counts (int) then currents (A). The
        same mechanism and history as :meth:`sample`, which only names the values.
        """
        r = _SOURCE_ROWS
        return self._sample(t_s, (float(y[r[0]]), float(y[r[1]]), float(y[r[2]]), float(y[r[3]]),
                                  float(y[r[4]]), float(y[r[5]])))

    def _sample(self, t_s: float, src: tuple[float, ...]) -> list[float]:
        """The step-wise measurement from the six sources in MEASURED_SOURCES order: the delay
        (linear interpolation in the kept history), quantised counts with position noise, currents
        with noise; :attr:`channels` order."""
        hist = self._hist
        hist.append((float(t_s), src))
        target = t_s - self.delay_s
        while len(hist) > 2 and hist[1][0] <= target:
            hist.popleft()
        t0, a = hist[0]
        if target <= t0 or len(hist) == 1:
            vals = a
        else:
            t1, b = hist[1]
            f = 0.0 if t1 == t0 else min(1.0, (target - t0) / (t1 - t0))
            vals = [a[k] + f * (b[k] - a[k]) for k in range(6)]
        pos_noise = self.position_noise_rad
        cur_noise = self.current_noise_a
        rng = self.rng
        mres = self.motor_rad_per_count
        lres = self.link_rad_per_count
        out: list[float] = []
        for k in ((0, 1, 2, 3) if self.link_encoders else (0, 1)):
            v = vals[k]
            if pos_noise > 0:
                v = v + float(rng.normal(0.0, pos_noise))
            q = v / (lres if k >= 2 else mres)
            # np.rint rounds half to even as round() does; beyond int64 (or NaN) keep numpy's cast
            out.append(round(q) if -_INT64_BOUND < q < _INT64_BOUND else int(np.rint(np.asarray(q)).astype(np.int64)))
        for k in (4, 5):
            out.append(vals[k] + (float(rng.normal(0.0, cur_noise)) if cur_noise > 0 else 0.0))
        return out

    def counts_to_rad(self, name: str, counts):
        """Angle (rad) of a count value on channel ``name``."""
        res = self.link_rad_per_count if name.startswith("shoulder") else self.motor_rad_per_count
        return np.asarray(counts, dtype=float) * res
