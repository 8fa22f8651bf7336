"""The motor driver's hardware backend interface (pure part, no rclpy) and the device emulator.

The motor driver talks to hardware only through :class:`MotorBackend`. Each loop tick it calls
``write(t_s, current_setpoint_a, enabled)`` with the current set-points it commands (A, order
[motor_right, motor_left], already limited) and ``read()`` for the newest raw sample
(:class:`~shoulder_ros.control.state_estimation.EncoderReading`: encoder counts and measured currents),
or None when nothing new arrived. A backend for a real drive protocol (CAN, EtherCAT, serial ...)
implements these four methods; ``close()`` must leave the amplifiers disabled.

Backends here:

- :class:`EmulatorBackend`: an in-process device emulator that runs the plant model
  (``shoulder_ros.model.Plant`` + ``SensorModel``) on the driver's own clock; each ``write`` advances
  the emulated device by the elapsed time (whole ``dt_s`` steps, at least one, at most
  ``max_steps``) under the held command. The ROS ``sim`` backend (hardware topics to the plant_sim
  node) is in :mod:`shoulder_ros.nodes.backends` because it needs rclpy.
"""
from __future__ import annotations

import abc
import math

import numpy as np

from .state_estimation import EncoderReading

__all__ = ["MotorBackend", "EmulatorBackend"]


class MotorBackend(abc.ABC):
    """Hardware access used by the motor driver."""

    #: human-readable name for diagnostics
    name: str = "abstract"

    @abc.abstractmethod
    def write(self, t_s: float, current_setpoint_a: np.ndarray, enabled: bool) -> None:
        """Send current set-points (A, [right, left]) and the amplifier enable state at time t_s (s)."""

    @abc.abstractmethod
    def read(self) -> EncoderReading | None:
        """Newest raw sample since the last call, or None."""

    def set_reading_callback(self, callback) -> bool:
        """Ask to be called with each new sample as soon as it arrives (``callback(reading)``).

        Returns True when the backend supports it (asynchronous sources such as a topic or a drive's
        receive thread running in the executor); otherwise the driver polls :meth:`read` after each
        ``write``.
        """
        return False

    def status(self) -> dict[str, str]:
        """Backend-specific diagnostics key/values."""
        return {}

    def close(self) -> None:
        """Disable the amplifiers and release the device."""


class EmulatorBackend(MotorBackend):
    """In-process device emulator around the plant model (stepping on the driver's clock)."""

    name = "emulator"

    def __init__(self, model: str = "full", *, dt_s: float = 1e-3, seed: int = 0, max_steps: int = 3,
                 initial_pitch_rad: float = 0.0, initial_yaw_rad: float = 0.0) -> None:
        from shoulder_ros.model import Plant, SensorModel, load_model  # the plant is optional at import

        self.cfg = load_model(model)
        self.plant = Plant(self.cfg)
        self.sensors = SensorModel(self.cfg, seed=seed)
        self.kt = self.cfg.robot.motor.torque_constant_nm_per_a
        self.dt_s = float(dt_s)
        self.max_steps = int(max_steps)
        self.x = self.plant.rest_state(pitch_rad=initial_pitch_rad, yaw_rad=initial_yaw_rad)
        self.t_s: float | None = None  # emulated device time
        self.sim_time_s = 0.0
        self.steps = 0
        self.dropped_steps = 0
        self._current = np.zeros(2)
        self._enabled = False
        self._pending: EncoderReading | None = None
        self._link = bool(self.cfg.robot.sensors.link_encoders == 1)
        self.last_signals: dict[str, float] = {}

    def write(self, t_s: float, current_setpoint_a: np.ndarray, enabled: bool) -> None:
        first = self.t_s is None
        if first:
            self.t_s = self._t0_s = t_s
        n = int(math.floor((t_s - self.t_s) / self.dt_s + 1e-9))  # whole device periods elapsed
        if n > self.max_steps:  # the driver stalled: drop the excess instead of integrating it open-loop
            self.dropped_steps += n - self.max_steps
            self.t_s = t_s - self.max_steps * self.dt_s
            n = self.max_steps
        # the old command was held over the elapsed periods; the new one applies from now on
        for _ in range(n):
            self.x = self.plant.step(self.x, motor_torque_nm=self.kt * self._current, dt_s=self.dt_s,
                                     enabled=self._enabled, t_s=self.sim_time_s)
            self.sim_time_s += self.dt_s
            self.steps += 1
        self.t_s += n * self.dt_s
        self._current = np.asarray(current_setpoint_a, dtype=float).copy()
        self._enabled = bool(enabled)
        if n == 0 and not first:
            return  # no new sample within the same device period
        s = self.plant.signals(self.x, self.kt * self._current, self._enabled)
        self.last_signals = s
        m = self.sensors.sample(self.sim_time_s, s)
        link = None
        if self._link and "shoulder_pitch/counts" in m:
            link = np.array([m["shoulder_pitch/counts"], m["shoulder_yaw/counts"]], dtype=float)
        # stamp on the device clock (start + simulated time): lags the driver's clock when steps are
        # dropped, so velocities from differences stay right
        self._pending = EncoderReading(self._t0_s + self.sim_time_s, np.array([m["motor_right/counts"], m["motor_left/counts"]], dtype=float),
                                       np.array([m["motor_right/current_a"], m["motor_left/current_a"]]), link)

    def read(self) -> EncoderReading | None:
        r, self._pending = self._pending, None
        return r

    def status(self) -> dict[str, str]:
        return {"emulator_model": str(self.cfg.name), "emulator_steps": str(self.steps),
                "emulator_dropped_steps": str(self.dropped_steps)}

    def close(self) -> None:
        self._enabled = False
        self._current = np.zeros(2)
