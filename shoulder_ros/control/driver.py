"""The motor driver's loop, without ROS: safety supervisor + state estimator + backend, written once.

:class:`DriverCore` is what the ``motor_driver`` node runs and what the virtual experiments and the
lockstep stack run (:mod:`shoulder_ros.control.closed_loop`):

- :meth:`DriverCore.command` takes a validated motor torque command (N m, [motor_right,
  motor_left]) into the :class:`~shoulder_ros.control.safety.SafetySupervisor` (feeds its watchdog);
  :meth:`DriverCore.reject` counts a refused one;
- :meth:`DriverCore.write` asks the supervisor for the torque to send now (zero when disabled or
  the watchdog expired, else the command clipped to the torque and current limits), writes it to
  the backend as current set-points tau / K_t and returns it as an :class:`Applied`, stamped with
  the *device* time at which it starts to act (:meth:`MotorBackend.device_time_ns`), so the applied
  torques and the measurements carry one clock; before the device has reported a time, the
  caller's clock;
- :meth:`DriverCore.estimate` turns a raw sample into a
  :class:`~shoulder_ros.control.state_estimation.JointEstimate` (counts -> rad, filtered-difference
  velocities, K_t x current), stamped with the sample's device time; :meth:`DriverCore.poll` reads
  the backend's newest sample and estimates it.
- :meth:`DriverCore.set_enabled` switches the supervisor and the backend's lifecycle
  (``activate`` = amplifiers enabled, ``deactivate``).

Units: torques N m at the motor shaft, currents A, times s.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from shoulder_ros.model.parameters import RobotParameters

from .backend import MotorBackend
from .safety import SafetyStatus, SafetySupervisor, TorqueLimiter
from .state_estimation import EncoderReading, JointEstimate, JointStateEstimator

__all__ = ["DriverSettings", "Applied", "DriverCore"]


@dataclass(frozen=True)
class DriverSettings:
    """The driver's parameters (the ``motor_driver`` node's of the same names)."""

    torque_limit_nm: float = 2.0  # per motor; the effective limit is min(this, K_t * current_limit_a)
    current_limit_a: float = 20.0
    watchdog_timeout_s: float = 0.2
    start_enabled: bool = True
    velocity_cutoff_hz: float = 100.0
    use_link_encoders: bool = True


@dataclass(frozen=True)
class Applied:
    """One hardware write: what the supervisor sent and when it starts to act."""

    stamp_ns: int  # device time at which the torque starts to act (ns); the caller's clock if unknown
    device_clock: bool  # stamp_ns is the device's time (False: the caller's clock, no device time yet)
    torque_nm: np.ndarray  # [motor_right, motor_left] (N m), exactly what was written
    status: SafetyStatus


class DriverCore:
    """See the module docstring."""

    def __init__(self, robot: RobotParameters, backend: MotorBackend, settings: DriverSettings = DriverSettings()) -> None:
        self.robot = robot
        self.settings = settings
        self.backend = backend
        self.kt = robot.motor.torque_constant_nm_per_a
        self.supervisor = SafetySupervisor(TorqueLimiter(settings.torque_limit_nm, settings.current_limit_a, self.kt),
                                           settings.watchdog_timeout_s, enabled=False)
        s = robot.sensors
        self.estimator = JointStateEstimator(s.motor_counts_per_rev, s.link_counts_per_rev, self.kt,
                                             settings.velocity_cutoff_hz, settings.use_link_encoders)
        self.writes = 0
        self.last_applied: Applied | None = None
        self.set_enabled(settings.start_enabled)

    @property
    def enabled(self) -> bool:
        return self.supervisor.enabled

    def set_enabled(self, enabled: bool) -> None:
        """Amplifiers on (backend ``activate``) or off (``deactivate``; the held command is forgotten)."""
        self.supervisor.set_enabled(enabled)
        if enabled:
            self.backend.activate()
        else:
            self.backend.deactivate()

    def command(self, t_s: float, torque_nm: np.ndarray) -> None:
        """A validated motor torque command (N m) at ``t_s`` (s, the driver's clock)."""
        self.supervisor.accept(t_s, torque_nm)

    def reject(self, reason: str) -> None:
        self.supervisor.reject(reason)

    def write(self, t_s: float) -> Applied:
        """Send the supervisor's output at ``t_s`` (s, the driver's clock) to the backend."""
        status = self.supervisor.output(t_s)
        torque = status.applied_nm
        on = status.enabled and not status.watchdog_expired
        self.backend.write(torque / self.kt, on)
        t_dev = self.backend.device_time_ns()
        device = t_dev is not None
        out = Applied(int(t_dev) if device else round(t_s * 1e9), device, torque, status)
        self.last_applied = out
        self.writes += 1
        return out

    def estimate(self, reading: EncoderReading) -> JointEstimate:
        """Counts and currents -> joint state (stamped with the sample's device time)."""
        return self.estimator.update(reading)

    def poll(self) -> JointEstimate | None:
        """The backend's newest sample, estimated; None when nothing new arrived."""
        reading = self.backend.read()
        return None if reading is None else self.estimator.update(reading)
