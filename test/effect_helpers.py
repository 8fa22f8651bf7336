"""Helpers for the model tests: user effects written to files outside the package."""
from __future__ import annotations

import math
import textwrap
from pathlib import Path

PITCH_BRAKE_SOURCE = textwrap.dedent('''
    import math
    from shoulder_ros.model.effects import Effect, ParamSpec

    class PitchBrake(Effect):
        name = "pitch_brake"
        signature = "pitch velocity"
        has_torque = True

        def param_specs(self, robot):
            return (ParamSpec("damping_nm_s", 2.0, 0.0, 100.0, "N m s/rad"),)

        def generalized_torque(self, t_s, signals, values):
            return {torque}
''')


def write_pitch_brake(path: Path, torque: str) -> Path:
    """Write the user effect ``pitch_brake`` (parameter ``damping_nm_s``, default 2 N m s/rad) to
    ``path``; ``torque``: the Python expression of its generalised torque (pitch, yaw, right and
    left motor, N m) in ``t_s``, ``signals``, ``values`` and ``math``. Returns ``path``."""
    path.write_text(PITCH_BRAKE_SOURCE.format(torque=torque))
    return path


# ------------------------------------------------------------------------------------------------
# Effects real drives have, as user effects (files outside the package) for realistic truths.
# Each writer puts the given magnitudes in as the parameters' DEFAULTS (what a truth model that
# lists the effect with ``{}`` gets); write a second copy with neutral arguments (amplitude 0,
# gain 1) for an analyst's candidate. Motor angles and rates are the motor shafts' (rad, rad/s);
# torques are generalised torques (pitch, yaw, motor_right, motor_left) in N m that act on the
# plant (a friction torque opposes the motor velocity).

_HEADER = textwrap.dedent('''
    import math
    import numpy as np
    from shoulder_ros.model.effects import Effect, ParamSpec
''')


def write_motor_cogging(path: Path, amplitude_nm: float = 0.01, per_rev: float = 6.0, phase_rad: float = 0.0,
                        name: str = "motor_cogging") -> Path:
    """Cogging torque on both motor shafts, periodic in the motor angle theta:
    tau = -(a sin(n theta) + b cos(n theta)) with a = A cos(phase), b = A sin(phase) (signed
    amplitudes centred on 0, bounds +-0.2 N m; ``per_rev`` n fixed). Default A = 0.01 N m, 6/rev."""
    a = amplitude_nm * math.cos(phase_rad)
    b = amplitude_nm * math.sin(phase_rad)
    path.write_text(_HEADER + textwrap.dedent(f'''
        class MotorCogging(Effect):
            name = {name!r}
            signature = "periodic in the motor angle ({per_rev:g} per revolution)"
            reveal = "slow constant-speed moves"
            has_torque = True

            def param_specs(self, robot):
                return (ParamSpec("sin_amplitude_nm", {a!r}, -0.2, 0.2, "N m"),
                        ParamSpec("cos_amplitude_nm", {b!r}, -0.2, 0.2, "N m"),
                        ParamSpec("per_rev", {float(per_rev)!r}, 1.0, 1000.0, "1/rev", fit=False))

            def generalized_torque(self, t_s, signals, values):
                n = values["per_rev"]
                a, b = values["sin_amplitude_nm"], values["cos_amplitude_nm"]
                r = n * signals["motor_right/position"]
                l = n * signals["motor_left/position"]
                return (0.0, 0.0, -(a * math.sin(r) + b * math.cos(r)), -(a * math.sin(l) + b * math.cos(l)))
    '''))
    return path


def write_drive_gain(path: Path, gain: float = 0.92, motors: tuple[str, ...] = ("motor_right", "motor_left"),
                     name: str = "drive_gain") -> Path:
    """The drives deliver ``gain`` x the torque they report (a torque-constant error; the current
    is measured right): extra motor torque (gain - 1) x drive torque on ``motors``. Parameter
    ``gain`` (neutral 1, bounds 0.5..1.5)."""
    path.write_text(_HEADER + textwrap.dedent(f'''
        class DriveGain(Effect):
            name = {name!r}
            signature = "residual proportional to the command"
            reveal = "any torque; separate from inertia by holding loads"
            has_torque = True

            def param_specs(self, robot):
                return (ParamSpec("gain", {float(gain)!r}, 0.5, 1.5, "1"),)

            def generalized_torque(self, t_s, signals, values):
                g = values["gain"] - 1.0
                mr = g * signals["motor_right/effort"] if {"motor_right" in motors} else 0.0
                ml = g * signals["motor_left/effort"] if {"motor_left" in motors} else 0.0
                return (0.0, 0.0, mr, ml)
    '''))
    return path


def write_directional_coulomb(path: Path, motor: str = "motor_right", positive_nm: float = 0.02,
                              negative_nm: float = 0.006, omega_s: float = 0.05,
                              name: str = "directional_coulomb") -> Path:
    """Direction-dependent Coulomb friction on one motor: -F+ tanh(w/w_s) for w > 0, -F- tanh(w/w_s)
    for w < 0 (w the motor rate; ``omega_s`` rad/s smoothing, fixed). Parameters ``positive_nm``,
    ``negative_nm`` (0..1 N m)."""
    path.write_text(_HEADER + textwrap.dedent(f'''
        class DirectionalCoulomb(Effect):
            name = {name!r}
            signature = "sign(motor velocity), different per direction, on {motor}"
            reveal = "slow moves in both directions"
            has_torque = True

            def param_specs(self, robot):
                return (ParamSpec("positive_nm", {float(positive_nm)!r}, 0.0, 1.0, "N m"),
                        ParamSpec("negative_nm", {float(negative_nm)!r}, 0.0, 1.0, "N m"),
                        ParamSpec("omega_s", {float(omega_s)!r}, 1e-4, 10.0, "rad/s", fit=False))

            def generalized_torque(self, t_s, signals, values):
                w = signals["{motor}/velocity"]
                f = values["positive_nm"] if w > 0 else values["negative_nm"]
                tau = -f * math.tanh(w / values["omega_s"])
                return (0.0, 0.0, tau, 0.0) if {motor == "motor_right"} else (0.0, 0.0, 0.0, tau)
    '''))
    return path


def write_motor_stribeck(path: Path, coulomb_nm: float = 0.008, stribeck_nm: float = 0.012, v_st: float = 0.8,
                         omega_s: float = 0.02, name: str = "motor_stribeck") -> Path:
    """Stribeck friction on both motors: -(Fc + Fs exp(-(w/v_st)^2)) tanh(w/w_s), w the motor rate
    (rad/s); ``omega_s`` fixed. Parameters ``coulomb_nm``, ``stribeck_nm`` (0..1 N m), ``v_st``."""
    path.write_text(_HEADER + textwrap.dedent(f'''
        class MotorStribeck(Effect):
            name = {name!r}
            signature = "extra friction at low motor speed"
            reveal = "very slow moves and break-away"
            has_torque = True

            def param_specs(self, robot):
                return (ParamSpec("coulomb_nm", {float(coulomb_nm)!r}, 0.0, 1.0, "N m"),
                        ParamSpec("stribeck_nm", {float(stribeck_nm)!r}, 0.0, 1.0, "N m"),
                        ParamSpec("v_st", {float(v_st)!r}, 1e-3, 100.0, "rad/s", log_scale=True),
                        ParamSpec("omega_s", {float(omega_s)!r}, 1e-4, 10.0, "rad/s", fit=False))

            def generalized_torque(self, t_s, signals, values):
                out = []
                for m in ("motor_right", "motor_left"):
                    w = signals[m + "/velocity"]
                    f = values["coulomb_nm"] + values["stribeck_nm"] * math.exp(-(w / values["v_st"]) ** 2)
                    out.append(-f * math.tanh(w / values["omega_s"]))
                return (0.0, 0.0, out[0], out[1])
    '''))
    return path


def write_backlash(path: Path, width_deg: float = 0.25, ratio: float = 9.0, name: str = "backlash") -> Path:
    """Backlash of total width ``width_deg`` (link side) between each motor and the link, as an
    output transform of the motor angles (kinematic play, massless motor side): with L the motor
    angle the link implies and h = ratio x width / 2 the half-play at the motor, the play operator
    P_k = clip(P_k-1, L_k - h, L_k + h) (P_0 = L_0) and the measured motor angle L + (L - P), which
    leads the link by up to h in the direction of motion. Parameter ``width_rad`` (link side)."""
    width = math.radians(width_deg)
    path.write_text(_HEADER + textwrap.dedent(f'''
        class Backlash(Effect):
            name = {name!r}
            signature = "motor-link angle offset that flips with the direction of motion"
            reveal = "slow reversals"

            def param_specs(self, robot):
                return (ParamSpec("width_rad", {width!r}, 0.0, 0.05, "rad"),)

            def transform_outputs(self, t_s, signals, values):
                h = {float(ratio)!r} * values["width_rad"] / 2.0
                out = dict(signals)
                for m in ("motor_right", "motor_left"):
                    L = np.asarray(signals[m + "/position"], dtype=float)
                    P = np.empty_like(L)
                    p = L[0] if len(L) else 0.0
                    for k in range(len(L)):
                        p = min(max(p, L[k] - h), L[k] + h)
                        P[k] = p
                    out[m + "/position"] = 2.0 * L - P
                return out
    '''))
    return path
