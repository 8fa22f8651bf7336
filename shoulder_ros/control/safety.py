"""Motor-command safety: validation, torque/current limits, command watchdog and enable state;
the joint controller's reference rate limit.

Plain Python (no rclpy). The motor driver node feeds every incoming command through
:func:`validate_named_command` / :func:`validate_array_command` and the accepted ones into a
:class:`SafetySupervisor`; at every loop tick it asks the supervisor for the torque to send. The
supervisor's output is, by construction, the torque that reaches the hardware (the
``motor_driver/applied`` signal the analysis uses as the model input).

Units: torques in N m at the motor shaft, currents in A, times in s.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

__all__ = [
    "MOTOR_NAMES",
    "CommandRejected",
    "validate_named_command",
    "validate_array_command",
    "TorqueLimiter",
    "CommandWatchdog",
    "SafetyStatus",
    "SafetySupervisor",
    "ReferenceRateLimiter",
]

MOTOR_NAMES: tuple[str, str] = ("motor_right", "motor_left")


class CommandRejected(ValueError):
    """A command that must not be passed on; ``str(exc)`` is the reason."""


def _finite_vector(values: Sequence[float], what: str) -> np.ndarray:
    arr = np.asarray(list(values), dtype=float)
    if np.isnan(arr).any():
        raise CommandRejected(f"{what} contains NaN")
    if np.isinf(arr).any():
        raise CommandRejected(f"{what} contains inf")
    return arr


def _floats(values) -> list[float] | None:
    """The values as Python floats, or None when one does not convert (the numpy path decides)."""
    try:
        return [float(v) for v in values]
    except (TypeError, ValueError):
        return None


def validate_named_command(names: Sequence[str], values: Sequence[float],
                           expected: Sequence[str] = MOTOR_NAMES, what: str = "effort") -> np.ndarray:
    """Validate a name/value command (JointState style) and return values ordered as ``expected``.

    Every expected name must appear exactly once; unknown names, duplicates, a size mismatch
    between names and values, and NaN/inf values raise :class:`CommandRejected` with the reason.
    """
    if len(names) == len(expected) == len(values) and all(a == b for a, b in zip(names, expected)):
        # the stream's usual case (names exactly in the expected order): plain float checks, no sets
        vals = _floats(values)
        if vals is not None and all(map(math.isfinite, vals)):
            return np.array(vals)
    names = list(names)
    values = list(values)
    if len(names) != len(values):
        raise CommandRejected(f"{len(names)} names but {len(values)} {what} values")
    unknown = sorted(set(names) - set(expected))
    if unknown:
        raise CommandRejected(f"unknown joint name(s) {unknown}; expected {list(expected)}")
    if len(set(names)) != len(names):
        raise CommandRejected(f"duplicate joint names in {names}")
    missing = [n for n in expected if n not in names]
    if missing:
        raise CommandRejected(f"missing joint name(s) {missing}")
    arr = _finite_vector(values, what)
    index = {n: i for i, n in enumerate(names)}
    return np.array([arr[index[n]] for n in expected], dtype=float)


def validate_array_command(values: Sequence[float], size: int = 2, what: str = "command") -> np.ndarray:
    """Validate a plain array command (Float64MultiArray style, order fixed by the contract)."""
    values = list(values)
    if len(values) != size:
        raise CommandRejected(f"{what} has {len(values)} values, expected {size}")
    vals = _floats(values)
    if vals is not None and all(map(math.isfinite, vals)):
        return np.array(vals)
    return _finite_vector(values, what)


@dataclass(frozen=True)
class TorqueLimiter:
    """Per-motor torque limit: the tighter of ``torque_limit_nm`` and ``K_t * current_limit_a``."""

    torque_limit_nm: float
    current_limit_a: float
    torque_constant_nm_per_a: float

    def __post_init__(self) -> None:
        for name in ("torque_limit_nm", "current_limit_a", "torque_constant_nm_per_a"):
            val = getattr(self, name)
            if not (math.isfinite(val) and val > 0.0):
                raise ValueError(f"{name} must be finite and positive, got {val}")

    @property
    def limit_nm(self) -> float:
        """Effective torque limit (N m)."""
        return min(self.torque_limit_nm, self.current_limit_a * self.torque_constant_nm_per_a)

    def apply(self, torque_nm: np.ndarray) -> tuple[np.ndarray, bool]:
        """Clip each motor torque to +-limit; returns (torque, whether anything was clipped).

        A 1-D command (the per-tick case) is clipped in Python floats: at 1 kHz a numpy call on a
        2-vector costs more than the arithmetic; same values as ``np.clip`` (NaN stays NaN)."""
        lim = self.limit_nm
        arr = np.asarray(torque_nm, dtype=float)
        if arr.ndim != 1:
            out = np.clip(arr, -lim, lim)
            return out, bool(np.any(out != arr))
        vals = arr.tolist()
        clipped = [min(max(v, -lim), lim) for v in vals]
        return np.array(clipped), any(c != v for c, v in zip(clipped, vals))

    def current_a(self, torque_nm: np.ndarray) -> np.ndarray:
        """Current set-point for a (limited) torque: i = tau / K_t."""
        return np.asarray(torque_nm, dtype=float) / self.torque_constant_nm_per_a


@dataclass
class CommandWatchdog:
    """Trips when no valid command arrived for ``timeout_s``; re-arms on the next valid command."""

    timeout_s: float
    last_feed_s: float | None = None
    trips: int = 0
    _tripped: bool = field(default=False, repr=False)

    def feed(self, t_s: float) -> None:
        """A valid command arrived at ``t_s``."""
        self.last_feed_s = t_s
        self._tripped = False

    def expired(self, t_s: float) -> bool:
        """True when the last valid command is older than the timeout (or none ever came)."""
        stale = self.last_feed_s is None or (t_s - self.last_feed_s) > self.timeout_s
        if stale and not self._tripped and self.last_feed_s is not None:
            self.trips += 1
        if stale and self.last_feed_s is not None:
            self._tripped = True
        return stale


@dataclass(frozen=True)
class SafetyStatus:
    """What the supervisor did at one tick (reported in diagnostics)."""

    enabled: bool
    watchdog_expired: bool
    saturated: bool
    requested_nm: np.ndarray
    applied_nm: np.ndarray


class SafetySupervisor:
    """Enable state + watchdog + limits in front of the hardware.

    ``accept(t, torque)`` stores a validated command; ``output(t)`` returns the torque to send now:
    zero when disabled or when the watchdog has expired, else the last command clipped to the limit.
    Rejected commands are counted with their last reason via ``reject(reason)``.
    """

    def __init__(self, limiter: TorqueLimiter, watchdog_timeout_s: float, enabled: bool = False) -> None:
        self.limiter = limiter
        self.watchdog = CommandWatchdog(watchdog_timeout_s)
        self._enabled = bool(enabled)
        self._command = np.zeros(2)
        self.rejected = 0
        self.accepted = 0
        self.saturations = 0
        self.last_reject_reason = ""

    @property
    def enabled(self) -> bool:
        return self._enabled

    def set_enabled(self, enabled: bool) -> None:
        """Enable or disable the output. Disabling also forgets the held command."""
        self._enabled = bool(enabled)
        if not enabled:
            self._command = np.zeros(2)

    def accept(self, t_s: float, torque_nm: np.ndarray) -> None:
        """A validated motor torque command [motor_right, motor_left] (N m) arrived at ``t_s``."""
        torque_nm = np.asarray(torque_nm, dtype=float)
        if torque_nm.shape != (2,) or not (math.isfinite(torque_nm[0]) and math.isfinite(torque_nm[1])):
            raise CommandRejected("supervisor accepts only finite 2-vectors")  # defence in depth
        self._command = torque_nm.copy()
        self.accepted += 1
        self.watchdog.feed(t_s)

    def reject(self, reason: str) -> None:
        """Count a refused command and keep its reason."""
        self.rejected += 1
        self.last_reject_reason = reason

    def output(self, t_s: float) -> SafetyStatus:
        """Torque to send at ``t_s`` with the reasons."""
        expired = self.watchdog.expired(t_s)
        requested = self._command.copy()
        if not self._enabled or expired:
            applied, sat = np.zeros(2), False
        else:
            applied, sat = self.limiter.apply(requested)
        if sat:
            self.saturations += 1
        return SafetyStatus(self._enabled, expired, sat, requested, applied)


class ReferenceRateLimiter:
    """Slew limit on a joint position reference (rad), as ros2_control's joint_limits saturation
    limiter does to position commands: the reference moves towards the commanded target by at most
    ``max_rate_rad_s * dt`` per update, with dt the time since the last update (s) bounded by
    ``max_step_s``, so neither a target far from the posture nor a stalled controller (one long dt)
    makes the reference jump. Targets are clamped to +-``bound_rad`` first.

    ``max_rate_rad_s`` <= 0 disables the limit (the clamped target passes through).
    """

    def __init__(self, max_rate_rad_s: float, bound_rad: float, max_step_s: float = 0.01) -> None:
        if not (math.isfinite(max_rate_rad_s) and bound_rad > 0.0 and max_step_s > 0.0):
            raise ValueError("need a finite max_rate_rad_s, bound_rad > 0 and max_step_s > 0")
        self.max_rate_rad_s = float(max_rate_rad_s)
        self.bound_rad = float(bound_rad)
        self.max_step_s = float(max_step_s)
        self.reference: np.ndarray | None = None
        self.t_s: float | None = None
        self.limited_updates = 0

    @property
    def enabled(self) -> bool:
        return self.max_rate_rad_s > 0.0

    def reset(self, t_s: float, reference_rad: np.ndarray) -> None:
        """Start (or restart) the reference at ``reference_rad`` at time ``t_s``."""
        self.reference = np.clip(np.asarray(reference_rad, dtype=float), -self.bound_rad, self.bound_rad)
        self.t_s = float(t_s)

    def update(self, t_s: float, target_rad, velocity_rad_s, start_rad=None) -> tuple:
        """(reference, velocity feed-forward, limited) at ``t_s`` for a commanded target [pitch, yaw].

        ``start_rad`` (the measured posture) is where the reference starts when it has none. When
        the clamped target is within one step of the reference the commanded target and velocity
        (capped at the rate limit) pass unchanged (the PD clamps and flags them); otherwise the
        reference moves one step and its own rate is the feed-forward. Evaluated in Python floats
        (a 1 kHz call on 2-vectors)."""
        if not self.enabled:
            self.t_s = float(t_s)
            return target_rad, velocity_rad_s, False
        b = self.bound_rad
        if self.reference is None or self.t_s is None:
            if start_rad is None:
                raise ValueError("the first update needs start_rad")
            self.reset(t_s, start_rad)
        dt = float(t_s) - self.t_s
        dt = 0.0 if dt < 0.0 else (self.max_step_s if dt > self.max_step_s else dt)
        self.t_s = max(self.t_s, float(t_s))
        step = self.max_rate_rad_s * dt
        ref = self.reference.tolist()
        new, rate, limited = [0.0, 0.0], [0.0, 0.0], False
        for j in range(2):
            t = float(target_rad[j])
            tc = b if t > b else (-b if t < -b else t)
            d = tc - ref[j]
            if d > step or d < -step:
                limited = True
                d = step if d > 0.0 else -step
                rate[j] = d / dt if dt > 0.0 else 0.0
            new[j] = ref[j] + d
        if limited:
            self.reference = np.array(new)
            self.limited_updates += 1
            return self.reference.copy(), np.array(rate), True
        self.reference = np.array(new)
        if velocity_rad_s is None:
            return target_rad, None, False
        m = self.max_rate_rad_s
        vel = [min(max(float(v), -m), m) for v in velocity_rad_s]
        return target_rad, np.array(vel), False
