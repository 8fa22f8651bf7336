"""The motor driver's hardware interface (no rclpy): lifecycle, named interfaces, lookup by name.

In the spirit of ros2_control's ``hardware_interface::SystemInterface``: a backend is the one piece
of the driver that talks to a device, and the driver's loop (:class:`shoulder_ros.control.driver.DriverCore`)
only calls the methods of :class:`MotorBackend`:

- lifecycle (:attr:`MotorBackend.state`): ``unconfigured`` -> :meth:`~MotorBackend.configure` ->
  ``inactive`` -> :meth:`~MotorBackend.activate` (amplifiers may be enabled) -> ``active`` ->
  :meth:`~MotorBackend.deactivate` (amplifiers disabled, zero current) -> ``inactive``; any
  failure -> :meth:`~MotorBackend.error` -> ``error`` (amplifiers disabled; ``configure`` again to
  recover); :meth:`~MotorBackend.close` -> ``finalized``. A subclass implements the ``on_*``
  hooks; the transitions and their checks are here, once.
- command interfaces (:data:`COMMAND_INTERFACES`): the current set-points
  ``motor_right/current``, ``motor_left/current`` (A), written together by
  :meth:`~MotorBackend.write` with the amplifier enable flag; a write while not ``active`` sends
  zero current, amplifiers disabled.
- state interfaces (:data:`STATE_INTERFACES`): encoder counts and measured currents, read together
  as one :class:`~shoulder_ros.control.state_estimation.EncoderReading` (:meth:`~MotorBackend.read`,
  or pushed through :meth:`~MotorBackend.set_reading_callback`), stamped on the device clock; and
  :meth:`~MotorBackend.device_time_ns`, the device time at which a set-point written now starts to
  act (the driver stamps ``motor_driver/applied`` with it, so measurements and applied torques
  share one clock).

Backends are found by name through the entry-point group :data:`ENTRY_POINT_GROUP`
(``shoulder_ros.backends``): each entry point is a factory ``factory(options, node) -> MotorBackend``
(``options``: the driver's parameters, a mapping; ``node``: the rclpy node, or None when the
driver runs without ROS). A third-party package adds a backend by declaring one in its own
``setup.py``/``pyproject.toml``; :func:`make_backend` finds it without any edit here. The package's
own ``sim`` and ``emulator`` are declared the same way in ``setup.py``.
"""
from __future__ import annotations

import abc
import importlib
from importlib.metadata import entry_points
from typing import Any, Callable, Mapping

import numpy as np

from .state_estimation import EncoderReading

__all__ = ["MotorBackend", "BackendError", "LIFECYCLE_STATES", "COMMAND_INTERFACES", "STATE_INTERFACES",
           "ENTRY_POINT_GROUP", "backend_names", "backend_factory", "make_backend"]

LIFECYCLE_STATES = ("unconfigured", "inactive", "active", "error", "finalized")
COMMAND_INTERFACES = ("motor_right/current", "motor_left/current")
STATE_INTERFACES = ("motor_right/position", "motor_left/position", "shoulder_pitch/position",
                    "shoulder_yaw/position", "motor_right/current", "motor_left/current")
ENTRY_POINT_GROUP = "shoulder_ros.backends"
#: the package's own backends (also declared in setup.py); used only when the installed metadata
#: lacks the entry points (a source tree not installed)
_BUILTIN = {"sim": "shoulder_ros.nodes.backends:make_sim_backend",
            "emulator": "shoulder_ros.sim.emulator:make_emulator_backend"}


class BackendError(RuntimeError):
    """A lifecycle transition that is not allowed, or a device failure."""


class MotorBackend(abc.ABC):
    """Hardware access used by the motor driver (see the module docstring)."""

    #: human-readable name for diagnostics
    name: str = "abstract"

    def __init__(self) -> None:
        self.state = "unconfigured"
        self.error_reason = ""

    # --- lifecycle --------------------------------------------------------------------------------
    def configure(self) -> None:
        """unconfigured/inactive/error -> inactive (open the device, amplifiers off)."""
        if self.state not in ("unconfigured", "inactive", "error"):
            raise BackendError(f"{self.name}: configure from {self.state}")
        self.on_configure()
        self.state, self.error_reason = "inactive", ""

    def activate(self) -> None:
        """inactive -> active: the amplifiers may be enabled by writes."""
        if self.state == "active":
            return
        if self.state != "inactive":
            raise BackendError(f"{self.name}: activate from {self.state}")
        self.on_activate()
        self.state = "active"

    def deactivate(self) -> None:
        """active -> inactive: zero current, amplifiers disabled."""
        if self.state != "active":
            return
        self.state = "inactive"
        self.on_write(np.zeros(2), False)
        self.on_deactivate()

    def error(self, reason: str) -> None:
        """Any state -> error: amplifiers disabled (best effort), reason kept for diagnostics."""
        self.state, self.error_reason = "error", str(reason)
        try:
            self.on_write(np.zeros(2), False)
        finally:
            self.on_error(reason)

    def close(self) -> None:
        """-> finalized: disable the amplifiers and release the device (idempotent)."""
        if self.state == "finalized":
            return
        try:
            if self.state == "active":
                self.deactivate()
        finally:
            self.state = "finalized"
            self.on_close()

    @property
    def active(self) -> bool:
        return self.state == "active"

    # --- command and state interfaces -------------------------------------------------------------
    def write(self, current_setpoint_a: np.ndarray, enabled: bool) -> None:
        """Current set-points (A, [right, left], already limited) and the amplifier enable flag;
        not ``active``: zero current, amplifiers disabled."""
        if self.state == "active":
            self.on_write(current_setpoint_a, bool(enabled))
        elif self.state == "inactive":
            self.on_write(np.zeros(2), False)

    @abc.abstractmethod
    def read(self) -> EncoderReading | None:
        """Newest raw sample since the last call (stamped on the device clock), or None."""

    def device_time_ns(self) -> int | None:
        """Device time (integer ns) at which the set-point last written starts to act; None until known."""
        return None

    def device_time_s(self) -> float | None:
        """:meth:`device_time_ns` in seconds."""
        ns = self.device_time_ns()
        return None if ns is None else ns * 1e-9

    def take_gaps(self) -> list:
        """Spans of device time the device could not run in real time since the last call
        (objects with ``t0_s``, ``t1_s``, ``reason``; a simulated device logs them), for diagnostics."""
        return []

    def set_reading_callback(self, callback: Callable[[EncoderReading], None]) -> bool:
        """Ask to be called with each new sample as soon as it arrives. True when supported
        (asynchronous sources: a topic, a receive thread); otherwise the driver polls :meth:`read`."""
        return False

    def command_interfaces(self) -> tuple[str, ...]:
        return COMMAND_INTERFACES

    def state_interfaces(self) -> tuple[str, ...]:
        return STATE_INTERFACES

    def status(self) -> dict[str, str]:
        """Backend-specific diagnostics key/values (the lifecycle state included)."""
        out = {"backend_state": self.state}
        if self.error_reason:
            out["backend_error"] = self.error_reason
        return out

    # --- hooks of a concrete backend --------------------------------------------------------------
    def on_configure(self) -> None:
        """Open the device (amplifiers stay disabled)."""

    def on_activate(self) -> None:
        """Prepare to enable the amplifiers."""

    def on_deactivate(self) -> None:
        """After a zero, disabled write."""

    def on_error(self, reason: str) -> None:
        """After a zero, disabled write attempt."""

    def on_close(self) -> None:
        """Release the device."""

    @abc.abstractmethod
    def on_write(self, current_setpoint_a: np.ndarray, enabled: bool) -> None:
        """Send the set-points and enable flag to the device."""


Factory = Callable[[Mapping[str, Any], Any], MotorBackend]


def _entry_points() -> dict[str, Any]:
    return {ep.name: ep for ep in entry_points(group=ENTRY_POINT_GROUP)}


def backend_names() -> list[str]:
    """Names of the backends found (entry points of :data:`ENTRY_POINT_GROUP`, plus the built-ins)."""
    return sorted(set(_entry_points()) | set(_BUILTIN))


def backend_factory(name: str) -> Factory:
    """The factory of backend ``name``; ValueError listing the known names when there is none."""
    eps = _entry_points()
    if name in eps:
        return eps[name].load()
    if name in _BUILTIN:
        mod, attr = _BUILTIN[name].split(":")
        return getattr(importlib.import_module(mod), attr)
    raise ValueError(f"unknown backend {name!r}; known: {', '.join(backend_names())} "
                     f"(entry-point group {ENTRY_POINT_GROUP!r})")


def make_backend(name: str, options: Mapping[str, Any], node: Any = None) -> MotorBackend:
    """Create backend ``name`` from the driver's ``options`` (and the node, for ROS backends),
    configured (state ``inactive``)."""
    backend = backend_factory(name)(options, node)
    if not isinstance(backend, MotorBackend):
        raise TypeError(f"backend {name!r} factory returned {type(backend).__name__}, not a MotorBackend")
    if backend.state == "unconfigured":
        backend.configure()
    return backend
