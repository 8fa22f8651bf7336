"""Red team round 3 (single axis and input checks): recordings the analysis was not built from, made
with realistic.py's simulators. Helpers for test_redteam_round3_*.py."""
from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np

import realistic as R
from shoulder_ros.io.bag_io import BagWriter
from shoulder_ros.io.recording import Recording

F, Q = R.axis_channels()
#: the prismatic stage of the bad-input tests (truth off the model's start: 50 kg, 100, 10)
STAGE = R.truth_law(mass=45.5, viscous=160.0, coulomb=12.2, offset=0.7)
#: a rotary single-axis starting model without gravity or a spring
ROTARY_MODEL = ("model: single_axis\noptions: {gravity_form: rotary}\neffects:\n  inertia: {mass_or_inertia: 0.5}\n"
                "  offset: {offset: 0.0}\n  viscous_friction: {Fv: 1.0}\n  coulomb_friction: {Fc: 1.0}\n")
EPOCH_NS = 1_797_517_220_000_000_000


def switched_at_rest(rec: Recording, where: str, factor: float) -> tuple[Recording, int]:
    """``rec`` (with ``meta["true_signals"]["stuck"]``) with its force column times ``factor`` from
    a row k in the middle of its first standstill (``where="start"``: before any motion) or of its
    last one (``"end"``: after all motion); returns (recording, k)."""
    stuck = np.asarray(rec.meta["true_signals"]["stuck"], dtype=bool)
    n = len(stuck)
    if where == "start":
        k = int(np.argmax(~stuck)) // 2
    elif where == "end":
        k0 = n - int(np.argmax(~stuck[::-1]))
        k = (k0 + n) // 2
    else:
        raise ValueError(where)
    if not stuck[k]:
        raise ValueError(f"row {k} is not at rest")
    ch = {c: np.array(v, dtype=float) for c, v in rec.channels.items()}
    ch[F][k:] *= factor
    return Recording(rec.t.copy(), ch, source=rec.source), k


def step_reference(duration_s: float, seed: int, amplitude: float, hold_s: float, fs_hz: float = 1000.0) -> np.ndarray:
    """A PRBS-like step reference: +-``amplitude`` levels held for 1-4 x ``hold_s``, the sign
    flipped with probability 1/2 at each switch (a stiff servo moves in tens of ms between holds)."""
    rng = np.random.default_rng(seed)
    n = int(round(duration_s * fs_hz))
    ref = np.zeros(n)
    k, lvl = 0, amplitude
    while k < n:
        L = int(hold_s * fs_hz * rng.integers(1, 5))
        ref[k:k + L] = lvl
        lvl = -lvl if rng.random() < 0.5 else lvl
        k += L
    return ref


def spring_axis(seed: int, stroke: float, stiffness: float = 2.0, duration_s: float = 12.0) -> Recording:
    """A rotary PD-servoed axis (0.4 kg m^2, Fv 0.8, Fc 0.6) loaded by a linear spring k q, no gravity."""
    law = R.truth_law(mass=0.4, viscous=0.8, coulomb=0.6, extra=lambda q, v: stiffness * q, extra_name="spring")
    return R.pd_servo(law, duration_s, seed=seed, rotary=True, counts_per_unit=2 ** 18, force_noise_std=0.01,
                      stroke=stroke)


def pendulum_axis(seed: int, stroke: float, mgl: float = 3.0, duration_s: float = 12.0) -> Recording:
    """The same axis with gravity mgl sin q instead of the spring."""
    law = R.truth_law(mass=0.4, viscous=0.8, coulomb=0.6, gravity=mgl)
    return R.pd_servo(law, duration_s, seed=seed, rotary=True, counts_per_unit=2 ** 18, force_noise_std=0.01,
                      stroke=stroke)


def axis_bag(path: Path, rec: Recording, stamp_scale: float = 1.0) -> Path:
    """``rec`` (single axis) as a rosbag2 (joint_states, motor_driver/applied), received at its own
    times; header stamps at ``stamp_scale`` x those times (0.5: a 500 Hz stream stamped as 1 kHz)."""
    shutil.rmtree(path, ignore_errors=True)
    with BagWriter(path) as w:
        for k in range(len(rec.t)):
            tr = EPOCH_NS + int(round(rec.t[k] * 1e9))
            ts = EPOCH_NS + int(round(rec.t[k] * stamp_scale * 1e9))
            w.write_joint_state("joint_states", tr, ["axis"], [rec.channels[Q][k]], [0.0], [np.nan], stamp_ns=ts)
            w.write_joint_state("motor_driver/applied", tr, ["axis"], [np.nan], [np.nan], [rec.channels[F][k]],
                                stamp_ns=ts)
    return path
