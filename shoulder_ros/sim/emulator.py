"""The in-process device emulator: a :class:`~shoulder_ros.sim.device.SimulatedDevice` behind the
:class:`~shoulder_ros.control.backend.MotorBackend` interface (no rclpy).

Stepping (``stepping``):

- ``clock`` (the driver node's default): the device runs on a clock (``clock()``, s; default the
  system clock, as the node's stamps). Each write advances the device by the whole periods elapsed
  since its last step under the *previous* set-point (at most ``max_steps``; the excess is dropped
  and logged as a gap, so the device clock slows down rather than integrating a stall open-loop),
  then the new set-point is held. A write within the same period only replaces the held set-point
  (no step, no new sample).
- ``lockstep``: every write runs exactly one step with the set-point just written, then a sample
  is ready (deterministic: the virtual experiments and the stepped stack use it).

The device clock starts at the first write (``clock``) or at ``origin_s`` (``lockstep``). A new
sample is available from :meth:`read` after each step; :meth:`device_time_s` is the device time at
which the set-point last written started to act.
"""
from __future__ import annotations

import time
from typing import Any, Callable, Mapping

import numpy as np

from shoulder_ros.control.backend import MotorBackend
from shoulder_ros.control.state_estimation import EncoderReading

from .device import SimulatedDevice, whole_periods

__all__ = ["EmulatorBackend", "STEPPING_MODES", "make_emulator_backend"]

STEPPING_MODES = ("clock", "lockstep")


class EmulatorBackend(MotorBackend):
    """See the module docstring."""

    name = "emulator"

    def __init__(self, model: Any = "full", *, dt_s: float = 1e-3, seed: int = 0, max_steps: int = 3,
                 stepping: str = "clock", origin_s: float = 0.0, initial_pitch_rad: float = 0.0,
                 initial_yaw_rad: float = 0.0, clock: Callable[[], float] = time.time,
                 origin_ns: int | None = None) -> None:
        super().__init__()
        if stepping not in STEPPING_MODES:
            raise ValueError(f"stepping must be one of {STEPPING_MODES}, got {stepping!r}")
        self.device = SimulatedDevice(model, dt_s, seed=seed, initial_pitch_rad=initial_pitch_rad,
                                      initial_yaw_rad=initial_yaw_rad, origin_s=origin_s, origin_ns=origin_ns)
        self.cfg = self.device.cfg
        self.dt_s = self.device.dt_s
        self.max_steps = int(max_steps)
        self.stepping = stepping
        self._clock = clock
        self._next_step_s: float | None = None  # clock mode: clock time at which the next step is due
        self._pending: EncoderReading | None = None
        self._applied_from_ns: int | None = None

    def on_configure(self) -> None:
        if self.stepping == "lockstep" and self._pending is None and self.device.steps == 0:
            self._pending = self.device.sample()  # the state at the origin, before any write

    def on_write(self, current_setpoint_a: np.ndarray, enabled: bool) -> None:
        dev = self.device
        if self.stepping == "lockstep":
            dev.set_setpoint(current_setpoint_a, enabled)
            self._applied_from_ns = dev.device_time_ns
            dev.advance(1)
            self._pending = dev.sample()
            return
        now = self._clock()
        if self._next_step_s is None:  # the first write starts the device clock
            dev.set_origin(now)
            self._next_step_s = now
            dev.set_setpoint(current_setpoint_a, enabled)
            self._applied_from_ns = dev.device_time_ns
            self._pending = dev.sample()
            return
        n = whole_periods(now - self._next_step_s, self.dt_s)
        dropped = max(0, n - self.max_steps)
        if n > 0:  # the held set-point acted over the elapsed periods; the new one from now on
            dev.advance(n - dropped, dropped)
            self._next_step_s += n * self.dt_s
        dev.set_setpoint(current_setpoint_a, enabled)
        self._applied_from_ns = dev.device_time_ns
        if n > 0:
            self._pending = dev.sample()

    def read(self) -> EncoderReading | None:
        r, self._pending = self._pending, None
        return r

    def device_time_ns(self) -> int | None:
        return self._applied_from_ns

    def take_gaps(self) -> list:
        return self.device.take_gaps()

    # --- views kept for diagnostics and tests -----------------------------------------------------
    @property
    def steps(self) -> int:
        return self.device.steps

    @property
    def dropped_steps(self) -> int:
        return self.device.dropped_steps

    @property
    def last_signals(self) -> dict[str, float]:
        return self.device.signals

    def status(self) -> dict[str, str]:
        out = super().status()
        out.update({"emulator_model": str(self.cfg.name), "emulator_stepping": self.stepping,
                    "emulator_steps": str(self.steps), "emulator_dropped_steps": str(self.dropped_steps)})
        return out

    def on_close(self) -> None:
        self.device.set_setpoint((0.0, 0.0), False)


def make_emulator_backend(options: Mapping[str, Any], node: Any = None) -> EmulatorBackend:
    """Entry point ``emulator``: options ``emulator_model``, ``emulator_seed``, ``rate_hz``,
    ``emulator_stepping`` (clock | lockstep), ``emulator_max_steps``. A lockstep device's clock
    starts at the system time of its creation (``clock``: at the first write)."""
    return EmulatorBackend(options.get("emulator_model", "full"), dt_s=1.0 / float(options.get("rate_hz", 1000.0)),
                           seed=int(options.get("emulator_seed", 0)),
                           max_steps=int(options.get("emulator_max_steps", 3)),
                           stepping=str(options.get("emulator_stepping", "clock")), origin_s=time.time())

