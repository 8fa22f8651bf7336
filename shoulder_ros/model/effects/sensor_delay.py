"""``sensor_delay``: the measurements arrive ``delay_s`` late (transport + filtering latency).

An output-side effect: every measured channel y(t) is replaced by y(t - delay) (linear
interpolation between samples, the first value held before the record starts). Shows as a position
residual proportional to velocity (y(t - d) - y(t) = -d y'(t)).
"""
from __future__ import annotations

import numpy as np

from .base import Effect, ParamSpec


def delay_signal(t_s: np.ndarray, values: np.ndarray, delay_s: float) -> np.ndarray:
    """values(t - delay) by linear interpolation; held at the first sample before t[0]."""
    return np.interp(t_s - delay_s, t_s, values, left=values[0], right=values[-1])


class SensorDelay(Effect):
    name = "sensor_delay"
    signature = "velocity (position residual = -delay * velocity)"
    reveal = "multisine with high velocities"
    builtin = True

    def param_specs(self, robot):
        return (ParamSpec("delay_s", max(robot.sensors.latency_s, 1e-3), 0.0, 0.1, "s"),)

    def transform_outputs(self, t_s, signals, values):
        d = values["delay_s"]
        if d == 0.0:
            return signals
        return {k: delay_signal(t_s, v, d) for k, v in signals.items()}

    def correlate(self, signals):
        return signals["shoulder_pitch/velocity"]
