"""Keyboard teleop logic without a terminal or ROS: key -> command mapping and the held-key state.

Keys (base frame {XYZ}: Y up, the link hangs along -Z at rest):

====  =======================================  ====  ==================================
key   tip velocity (m/s, times ``speed``)       key   joint jog (rad, times ``jog_step``)
====  =======================================  ====  ==================================
w/s   +Y / -Y (up / down)                       i/k   pitch + / -
a/d   -X / +X (left / right)                    j/l   yaw + / -
q/e   +Z / -Z (towards / away along Z)
====  =======================================  ====  ==================================

``space`` stops (zero twist), ``+``/``-`` scale the speed by 1.25 / 0.8, ``x`` or Ctrl-C (``\\x03``)
quits. A terminal repeats a held key every ~30-50 ms; :class:`TeleopState` keeps the last twist for
``hold_s`` after the last key so the motion is continuous while held and stops when released.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["KeyAction", "map_key", "TeleopState", "HELP", "jog_target"]

_TWIST = {"w": np.array([0.0, 1.0, 0.0]), "s": np.array([0.0, -1.0, 0.0]), "a": np.array([-1.0, 0.0, 0.0]),
          "d": np.array([1.0, 0.0, 0.0]), "q": np.array([0.0, 0.0, 1.0]), "e": np.array([0.0, 0.0, -1.0])}
_JOG = {"i": np.array([1.0, 0.0]), "k": np.array([-1.0, 0.0]), "j": np.array([0.0, 1.0]), "l": np.array([0.0, -1.0])}

HELP = ("shoulder teleop: w/s up/down, a/d left/right, q/e +Z/-Z (tip velocity); i/k pitch, j/l yaw (jog); "
        "space stop; +/- speed; x quit")


@dataclass(frozen=True)
class KeyAction:
    """What one key asks for: a tip direction (unit, base frame), a joint jog direction, or control."""

    kind: str  # twist | jog | stop | faster | slower | quit | none
    direction: np.ndarray | None = None


def map_key(key: str) -> KeyAction:
    """Pure key -> action mapping (case-insensitive letters)."""
    k = key.lower() if len(key) == 1 else key
    if k in _TWIST:
        return KeyAction("twist", _TWIST[k].copy())
    if k in _JOG:
        return KeyAction("jog", _JOG[k].copy())
    if k == " ":
        return KeyAction("stop")
    if k in ("+", "="):
        return KeyAction("faster")
    if k in ("-", "_"):
        return KeyAction("slower")
    if k in ("x", "\x03", "\x04"):
        return KeyAction("quit")
    return KeyAction("none")


def jog_target(base_rad: np.ndarray, jog_rad: np.ndarray, bound_rad: float) -> np.ndarray:
    """The next jog target [pitch, yaw] (rad): base + jog, clamped to +-``bound_rad`` (the joint
    limit minus its margin), so repeated jogs never run a target past a stop (nor make the way
    back start from beyond it)."""
    return np.clip(np.asarray(base_rad, dtype=float) + np.asarray(jog_rad, dtype=float), -bound_rad, bound_rad)


class TeleopState:
    """Held-key state: the current tip twist (m/s) and pending joint jogs (rad)."""

    def __init__(self, speed_m_s: float = 0.05, jog_step_rad: float = 0.02, hold_s: float = 0.25,
                 max_speed_m_s: float = 0.5) -> None:
        self.speed_m_s = speed_m_s
        self.jog_step_rad = jog_step_rad
        self.hold_s = hold_s
        self.max_speed_m_s = max_speed_m_s
        self._dir = np.zeros(3)
        self._t = -np.inf
        self.quit = False

    def on_key(self, key: str, t_s: float) -> np.ndarray | None:
        """Apply a key at time t_s; returns a joint jog increment (rad, [pitch, yaw]) for jog keys."""
        a = map_key(key)
        if a.kind == "twist":
            self._dir, self._t = a.direction, t_s
        elif a.kind == "stop":
            self._dir = np.zeros(3)
        elif a.kind == "faster":
            self.speed_m_s = min(self.max_speed_m_s, self.speed_m_s * 1.25)
        elif a.kind == "slower":
            self.speed_m_s *= 0.8
        elif a.kind == "quit":
            self._dir = np.zeros(3)
            self.quit = True
        elif a.kind == "jog":
            return a.direction * self.jog_step_rad
        return None

    def twist(self, t_s: float) -> np.ndarray:
        """Tip velocity (m/s) to command at t_s: zero once the key has not repeated for hold_s."""
        if t_s - self._t > self.hold_s:
            return np.zeros(3)
        return self._dir * self.speed_m_s
