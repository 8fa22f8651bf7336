"""Excitation trajectories for identification experiments: pure functions of time (no rclpy).

Every trajectory is a frozen dataclass; ``traj(t)`` with ``t`` a float or array of times (s) returns
``(position_rad, velocity_rad_s)``, each of shape ``t.shape + (2,)`` in the order [pitch, yaw]. Both
are analytic (the velocity is the exact derivative), start at rest at ``center_rad`` and, after
``duration_s``, hold ``center_rad``. ``axis`` is ``"pitch"``, ``"yaw"`` or ``"both"``.

Available (see :data:`EXCITATIONS` and :func:`make_excitation`):

- ``multisine``: random-phase, band-limited multisine (lines k/duration in [f_min, f_max]), seedable,
  scaled to a peak of ``amplitude_rad``; with ``axis="both"`` pitch and yaw get interleaved
  (alternate) lines so their responses separate in frequency.
- ``chirp``: linear-frequency sine sweep f_min -> f_max.
- ``sweep``: slow back-and-forth sweeps at nearly constant velocity with smooth velocity reversals
  (friction, velocity-reversal regions).
- ``pitch_excursion``: large, slow pitch moves centre -> +A -> centre -> -A -> centre with holds
  (gravity, spring, payload regions).
- ``high_torque``: fast minimum-jerk moves between +-A with short holds (transmitted torque, cable
  compliance regions).

All trajectories use a raised-cosine fade (``fade_s``) at start and end or start/end at rest.
:meth:`Excitation.check_limits` raises when a trajectory would leave +-(limit - margin).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Callable, Literal

import numpy as np

__all__ = ["Excitation", "Multisine", "Chirp", "Sweep", "PitchExcursion", "HighTorque", "EXCITATIONS",
           "make_excitation"]

Axis = Literal["pitch", "yaw", "both"]


def _fade_scalar(t: float, duration_s: float, fade_s: float) -> tuple[float, float]:
    """:func:`_fade` at one time (the per-tick case: no array masks)."""
    if t < 0.0 or t > duration_s:
        return 0.0, 0.0
    if fade_s <= 0.0:
        return 1.0, 0.0
    w, dw = 1.0, 0.0
    if t > duration_s - fade_s:
        tb = duration_s - t
        w = 0.5 * (1 - math.cos(math.pi * tb / fade_s))
        dw = -0.5 * math.pi / fade_s * math.sin(math.pi * tb / fade_s)
    if t < fade_s:  # assigned last, as in the array version
        w = 0.5 * (1 - math.cos(math.pi * t / fade_s))
        dw = 0.5 * math.pi / fade_s * math.sin(math.pi * t / fade_s)
    return w, dw


def _fade(t: np.ndarray, duration_s: float, fade_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Raised-cosine envelope w(t) in [0, 1] and dw/dt over [0, duration]."""
    if t.size == 1:
        w1, dw1 = _fade_scalar(float(t.reshape(-1)[0]), duration_s, fade_s)
        return np.full_like(t, w1), np.full_like(t, dw1)
    w = np.ones_like(t)
    dw = np.zeros_like(t)
    if fade_s <= 0.0:
        inside = (t >= 0) & (t <= duration_s)
        return inside.astype(float), dw
    a = t < fade_s
    w[a] = 0.5 * (1 - np.cos(math.pi * t[a] / fade_s))
    dw[a] = 0.5 * math.pi / fade_s * np.sin(math.pi * t[a] / fade_s)
    b = t > duration_s - fade_s
    tb = duration_s - t[b]
    w[b] = 0.5 * (1 - np.cos(math.pi * tb / fade_s))
    dw[b] = -0.5 * math.pi / fade_s * np.sin(math.pi * tb / fade_s)
    out = (t < 0) | (t > duration_s)
    w[out] = 0.0
    dw[out] = 0.0
    return w, dw


def _minjerk_path(t: np.ndarray, levels: list[float], move_s: float, hold_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Piecewise minimum-jerk moves between ``levels`` (start at levels[0]), hold after each move."""
    pos = np.full_like(t, levels[0])
    vel = np.zeros_like(t)
    t0 = hold_s
    for a, b in zip(levels[:-1], levels[1:]):
        s = (t - t0) / move_s
        m = (s >= 0) & (s <= 1)
        sm = s[m]
        pos[m] = a + (b - a) * (10 * sm**3 - 15 * sm**4 + 6 * sm**5)
        vel[m] = (b - a) / move_s * (30 * sm**2 - 60 * sm**3 + 30 * sm**4)
        pos[s > 1] = b
        vel[s > 1] = 0.0
        t0 += move_s + hold_s
    return pos, vel


@dataclass(frozen=True)
class Excitation:
    """Base: a scalar profile u(t) (rad) applied along ``axis`` around ``center_rad``."""

    amplitude_rad: float = math.radians(10.0)
    duration_s: float = 20.0
    axis: Axis = "pitch"
    center_rad: tuple[float, float] = (0.0, 0.0)

    def __post_init__(self) -> None:
        if self.axis not in ("pitch", "yaw", "both"):
            raise ValueError(f"axis must be pitch, yaw or both, got {self.axis!r}")
        if not (self.amplitude_rad >= 0.0 and self.duration_s > 0.0):
            raise ValueError("amplitude_rad must be >= 0 and duration_s > 0")

    def profile(self, t: np.ndarray, channel: int) -> tuple[np.ndarray, np.ndarray]:  # pragma: no cover
        """Scalar (u, du/dt) for channel 0 (pitch or the single axis) / 1 (yaw when both)."""
        raise NotImplementedError

    def profile_at(self, t: float, channel: int) -> tuple[float, float]:
        """:meth:`profile` at one time, as floats (subclasses may override it with scalar code)."""
        u, du = self.profile(np.array([t]), channel)
        return float(u[0]), float(du[0])

    def __call__(self, t: Any) -> tuple[np.ndarray, np.ndarray]:
        if isinstance(t, (float, int)) and not isinstance(t, bool):  # one control tick: no array masks
            return self._at(float(t))
        tt = np.asarray(t, dtype=float)
        flat = np.atleast_1d(tt).ravel()
        pos = np.zeros(flat.shape + (2,))
        vel = np.zeros(flat.shape + (2,))
        if self.axis == "both":
            for ch in (0, 1):
                pos[:, ch], vel[:, ch] = self.profile(flat, ch)
        else:
            ch = 0 if self.axis == "pitch" else 1
            pos[:, ch], vel[:, ch] = self.profile(flat, 0)
        pos += np.asarray(self.center_rad, dtype=float)
        shape = tt.shape + (2,)
        return pos.reshape(shape), vel.reshape(shape)

    def _at(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """``self(t)`` for a float ``t`` (shape (2,) each): the same values through :meth:`profile_at`."""
        pos, vel = [0.0, 0.0], [0.0, 0.0]
        if self.axis == "both":
            pos[0], vel[0] = self.profile_at(t, 0)
            pos[1], vel[1] = self.profile_at(t, 1)
        else:
            ch = 0 if self.axis == "pitch" else 1
            pos[ch], vel[ch] = self.profile_at(t, 0)
        c0, c1 = self.center_rad
        return np.array((pos[0] + float(c0), pos[1] + float(c1))), np.array(vel)

    def check_limits(self, limit_rad: float, margin_rad: float = 0.0, samples: int = 20001) -> None:
        """Raise ValueError if the trajectory leaves +-(limit - margin) anywhere in [0, duration]."""
        pos, _ = self(np.linspace(0.0, self.duration_s, samples))
        peak = float(np.max(np.abs(pos)))
        if peak > limit_rad - margin_rad:
            raise ValueError(f"{type(self).__name__} reaches {math.degrees(peak):.1f} deg, beyond the "
                             f"allowed {math.degrees(limit_rad - margin_rad):.1f} deg")


@dataclass(frozen=True)
class Multisine(Excitation):
    """Random-phase multisine on the lines k/duration_s within [f_min_hz, f_max_hz]; peak = amplitude."""

    f_min_hz: float = 0.2
    f_max_hz: float = 5.0
    seed: int = 0
    fade_s: float = 1.0
    _lines: dict = field(default_factory=dict, init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        super().__post_init__()
        if not 0.0 < self.f_min_hz <= self.f_max_hz:
            raise ValueError("need 0 < f_min_hz <= f_max_hz")
        k = np.arange(max(1, math.ceil(self.f_min_hz * self.duration_s)),
                      math.floor(self.f_max_hz * self.duration_s) + 1)
        if k.size == 0:
            raise ValueError("no frequency line k/duration_s inside the band; lengthen duration_s")
        rng = np.random.default_rng(self.seed)
        chans = [k[0::2], k[1::2]] if self.axis == "both" and k.size > 1 else [k, k]
        for ch, kk in enumerate(chans):
            f = kk / self.duration_s
            ph = rng.uniform(0.0, 2 * math.pi, size=f.size)
            grid = np.linspace(0.0, self.duration_s, 20001)
            raw = np.sin(2 * math.pi * np.outer(grid, f) + ph).sum(axis=1)
            self._lines[ch] = (f, ph, self.amplitude_rad / float(np.max(np.abs(raw))))

    @property
    def frequencies_hz(self) -> dict[int, np.ndarray]:
        """Excited lines per channel (Hz)."""
        return {ch: v[0] for ch, v in self._lines.items()}

    def profile_at(self, t, channel):
        # one sample per control tick: dot products instead of (1, lines) matrices
        f, ph, scale = self._lines[channel]
        arg = (2 * math.pi * t) * f + ph
        s0 = scale * float(np.sin(arg).sum())
        ds0 = scale * 2 * math.pi * float(np.dot(f, np.cos(arg)))
        w0, dw0 = _fade_scalar(t, self.duration_s, self.fade_s)
        return w0 * s0, dw0 * s0 + w0 * ds0

    def profile(self, t, channel):
        f, ph, scale = self._lines[channel]
        if t.size == 1:
            u, du = self.profile_at(float(t.reshape(-1)[0]), channel)
            return np.full_like(t, u), np.full_like(t, du)
        arg = 2 * math.pi * np.outer(t, f) + ph
        s = scale * np.sin(arg).sum(axis=1)
        ds = scale * (2 * math.pi * f * np.cos(arg)).sum(axis=1)
        w, dw = _fade(t, self.duration_s, self.fade_s)
        return w * s, dw * s + w * ds


@dataclass(frozen=True)
class Chirp(Excitation):
    """Linear chirp: u = A sin(2 pi (f0 t + (f1 - f0) t^2 / (2 T))); yaw (axis both) phase-shifted 90 deg."""

    f_min_hz: float = 0.1
    f_max_hz: float = 5.0
    fade_s: float = 1.0

    def profile(self, t, channel):
        k = (self.f_max_hz - self.f_min_hz) / self.duration_s
        phase = 2 * math.pi * (self.f_min_hz * t + 0.5 * k * t**2) + (0.5 * math.pi if channel else 0.0)
        s = self.amplitude_rad * np.sin(phase)
        ds = self.amplitude_rad * np.cos(phase) * 2 * math.pi * (self.f_min_hz + k * t)
        w, dw = _fade(t, self.duration_s, self.fade_s)
        return w * s, dw * s + w * ds


@dataclass(frozen=True)
class Sweep(Excitation):
    """Smoothed triangle u = A asin(rho sin(2 pi f t)) / asin(rho): near-constant speed, smooth reversals.

    ``sharpness`` = rho in (0, 1): closer to 1 gives longer constant-velocity stretches and shorter
    reversals. Peak speed about 4 A f for rho -> 1.
    """

    frequency_hz: float = 0.1
    sharpness: float = 0.98
    fade_s: float = 1.0

    def __post_init__(self) -> None:
        super().__post_init__()
        if not 0.0 < self.sharpness < 1.0:
            raise ValueError("sharpness must lie in (0, 1)")

    def profile(self, t, channel):
        rho = self.sharpness
        ph = 2 * math.pi * self.frequency_hz * t + (0.5 * math.pi if channel else 0.0)
        norm = self.amplitude_rad / math.asin(rho)
        s = norm * np.arcsin(rho * np.sin(ph))
        ds = norm * rho * np.cos(ph) * 2 * math.pi * self.frequency_hz / np.sqrt(1 - (rho * np.sin(ph)) ** 2)
        w, dw = _fade(t, self.duration_s, self.fade_s)
        return w * s, dw * s + w * ds


def _minjerk_at(t: float, levels: list[float], move_s: float, hold_s: float) -> tuple[float, float]:
    """:func:`_minjerk_path` at one time (the per-tick case): the move containing ``t`` found by
    division instead of masks over every move; same formulae."""
    period = move_s + hold_s
    i = int(math.floor((t - hold_s) / period)) if t >= hold_s else -1
    if i < 0:
        return float(levels[0]), 0.0
    if i >= len(levels) - 1:
        return float(levels[-1]), 0.0
    a, b = levels[i], levels[i + 1]
    sm = (t - (hold_s + i * period)) / move_s
    if sm > 1.0:
        return float(b), 0.0
    return (a + (b - a) * (10 * sm**3 - 15 * sm**4 + 6 * sm**5),
            (b - a) / move_s * (30 * sm**2 - 60 * sm**3 + 30 * sm**4))


@dataclass(frozen=True)
class PitchExcursion(Excitation):
    """Slow large moves centre -> +A -> centre -> -A -> centre (minimum jerk) with holds.

    ``hold_fraction`` of ``duration_s`` is spent in the five holds, the rest in the four moves.
    """

    amplitude_rad: float = math.radians(55.0)
    duration_s: float = 20.0
    hold_fraction: float = 0.25

    def _timing(self) -> tuple[float, float]:
        return self.duration_s * (1 - self.hold_fraction) / 4, self.duration_s * self.hold_fraction / 5

    def profile(self, t, channel):
        a = self.amplitude_rad * (-1.0 if channel else 1.0)
        move_s, hold_s = self._timing()
        return _minjerk_path(t, [0.0, a, 0.0, -a, 0.0], move_s, hold_s)

    def profile_at(self, t, channel):
        a = self.amplitude_rad * (-1.0 if channel else 1.0)
        move_s, hold_s = self._timing()
        return _minjerk_at(float(t), [0.0, a, 0.0, -a, 0.0], move_s, hold_s)


@dataclass(frozen=True)
class HighTorque(Excitation):
    """Fast minimum-jerk moves between +-A (``move_s`` each, ``hold_s`` holds), repeated to fill the duration.

    Peak acceleration of a minimum-jerk move is 5.77 (2 A) / move_s^2, hence the high torque.
    """

    amplitude_rad: float = math.radians(20.0)
    duration_s: float = 7.0
    move_s: float = 0.25
    hold_s: float = 0.3

    @property
    def cycles(self) -> int:
        """Number of +A/-A pairs that fit in the duration (at least 1)."""
        n = ((self.duration_s - self.hold_s) / (self.move_s + self.hold_s) - 2) / 2
        return max(1, int(math.floor(n)))

    def profile(self, t, channel):
        a = self.amplitude_rad * (-1.0 if channel else 1.0)
        levels = [0.0, a] + [-a, a] * (self.cycles - 1) + [-a, 0.0]
        return _minjerk_path(t, levels, self.move_s, self.hold_s)

    def profile_at(self, t, channel):
        a = self.amplitude_rad * (-1.0 if channel else 1.0)
        levels = [0.0, a] + [-a, a] * (self.cycles - 1) + [-a, 0.0]
        return _minjerk_at(float(t), levels, self.move_s, self.hold_s)


EXCITATIONS: dict[str, Callable[..., Excitation]] = {
    "multisine": Multisine,
    "chirp": Chirp,
    "sweep": Sweep,
    "pitch_excursion": PitchExcursion,
    "high_torque": HighTorque,
}


def make_excitation(name: str, **params: Any) -> Excitation:
    """Build a named excitation; unknown names or parameters raise ValueError."""
    if name not in EXCITATIONS:
        raise ValueError(f"unknown excitation {name!r}; known: {sorted(EXCITATIONS)}")
    try:
        return EXCITATIONS[name](**params)
    except TypeError as exc:
        raise ValueError(f"bad parameters for excitation {name!r}: {exc}") from exc
