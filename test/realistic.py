"""Realistic test recordings: the data users actually have, made with known truth (issues 8 and 9,
deliverable 6). A test helper module, not part of the package; it builds data with numpy and the
public model API only (no analysis code), so that a test of the diagnosis engine checks the engine
against an independent simulation.

Single axis (``model: single_axis`` channels ``motor_driver/applied/<axis>/effort`` and
``joint_states/<axis>/position``; also ``reference/<axis>/position`` where a reference exists):

- :func:`truth_law` / :func:`random_truth_law`: the truth force law f(q, v) (N or N m) composed of
  physical terms, with magnitudes drawn off any screening grid from plausible ranges;
- :func:`pd_servo`: PD position control of a rigid axis through low-frequency point-to-point moves
  with standstills held by stiction (EMPS-like);
- :func:`robot_axis_250hz`: an industrial-robot-like rotary axis with gravity, PID at 1 kHz,
  trapezoidal velocity moves, the *commanded* torque logged at 250 Hz;
- :func:`open_loop_steps`: a stage pushed by open-loop force steps in one direction only;
- :func:`joined_runs`: two runs concatenated with the time continued and a jump at the seam.

Shoulder (channels of :mod:`shoulder_ros.analysis.shoulder_family`):

- :func:`shoulder_pd_moves`: the joint PD controller with gravity/spring compensation, fed by the
  1000 counts/rev motor encoders, tracking slow point-to-point moves of pitch and yaw with
  standstills, closed loop sample by sample through ``Plant.stream``; the truth is a model plus user
  effects (files written by ``effect_helpers``).

Single-axis physics (all generators): M q'' = F(t) - f(q, q'), F the force actually acting, f the
truth law (the force the actuator must supply against the effects, the convention of
``AxisEffect.force``). Integration at ``internal_hz`` (>= 10 kHz) by a velocity-Verlet step
(Heun for the velocity dependence) with the force held over each control period (zero-order hold)
or following the drive's first-order lag per sub-step. Stick-slip is Karnopp-style and exact: at
v = 0 the axis is stuck (v exactly 0, q constant) while the net force without friction,
F - f(q, 0), lies within [-F_static_neg, F_static_pos], or while the kinetic law at 0+ in the
direction of that net force would decelerate it; a velocity that crosses zero inside a sub-step is
stopped at the crossing (linear interpolation) and the stick test applied there.

Every generator returns a :class:`shoulder_ros.io.recording.Recording` with
``meta["truth"]`` (plain values: generator, parameters, the law's terms) and, for the single axis,
``meta["true_signals"]`` (true position, velocity, acting force, command at the sample times, and
``stuck``: True where the axis is stuck at the sample instant).
"""
from __future__ import annotations

import math
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from shoulder_ros.io.recording import Recording

__all__ = ["TruthLaw", "truth_law", "random_truth_law", "ALL_TERMS", "pd_servo", "robot_axis_250hz", "open_loop_steps",
           "joined_runs", "point_to_point", "trapezoid_moves", "shoulder_pd_moves", "axis_channels"]

ForceLaw = Callable[[Any, Any], Any]


def axis_channels(axis: str = "axis") -> tuple[str, str]:
    """(effort channel, position channel) names of a single axis (the single_axis family's)."""
    return f"motor_driver/applied/{axis}/effort", f"joint_states/{axis}/position"


# ==================================================================================== truth law ==
class TruthLaw:
    """A single-axis truth force law f(q, v) composed of physical terms (SI: N and m, or N m and rad).

    ``f(q, v) = Fv v + C(v) + Fs exp(-|v/v_st|^delta) sign(v) + A sin(2 pi q / period + phase)
    + offset + mgl sin(q + gravity_phase) + extra(q, v)`` with the Coulomb term
    ``C(v) = Fc+ s(v)`` for v > 0 and ``Fc- s(v)`` for v < 0 (s = sign, or tanh(v / v_c) when
    ``coulomb_smoothing`` v_c > 0). Callable on floats (fast ``math`` path, used by the integrators)
    and on arrays. Not in f: ``mass`` (the rigid inertia, kg or kg m^2), ``drive_gain`` (force
    produced / force the drive reports or is commanded: a torque-constant error) and the Karnopp
    break-away forces ``static_pos``/``static_neg`` (default Fc+/- + Fs: continuous with the
    kinetic law at 0+, plus ``stiction`` extra).
    """

    def __init__(self, *, mass: float | None = None, viscous: float = 0.0,
                 coulomb: float | tuple[float, float] = 0.0, coulomb_smoothing: float = 0.0,
                 stribeck: tuple[float, float] | None = None, stribeck_exponent: float = 2.0,
                 stiction: float = 0.0, cogging: tuple[float, float] | tuple[float, float, float] | None = None,
                 offset: float = 0.0, gravity: float = 0.0, gravity_phase: float = 0.0, drive_gain: float = 1.0,
                 extra: ForceLaw | None = None, extra_name: str = "") -> None:
        self.mass = None if mass is None else float(mass)
        self.fv = float(viscous)
        if isinstance(coulomb, (tuple, list)):
            self.fc_pos, self.fc_neg = float(coulomb[0]), float(coulomb[1])
        else:
            self.fc_pos = self.fc_neg = float(coulomb)
        self.v_c = float(coulomb_smoothing)
        self.fs, self.v_st = (0.0, 1.0) if stribeck is None else (float(stribeck[0]), float(stribeck[1]))
        self.delta = float(stribeck_exponent)
        if cogging is None:
            self.cog_a, self.cog_p, self.cog_ph = 0.0, 1.0, 0.0
        else:
            self.cog_a, self.cog_p = float(cogging[0]), float(cogging[1])
            self.cog_ph = float(cogging[2]) if len(cogging) > 2 else 0.0
        self.offset = float(offset)
        self.mgl = float(gravity)
        self.g_ph = float(gravity_phase)
        self.drive_gain = float(drive_gain)
        self.extra = extra
        self.extra_name = extra_name or (getattr(extra, "__name__", "extra") if extra is not None else "")
        self.stiction = float(stiction)
        self.static_pos = self.fc_pos + self.fs + self.stiction
        self.static_neg = self.fc_neg + self.fs + self.stiction

    def __call__(self, q, v):
        if isinstance(q, float) and isinstance(v, float):
            return self._scalar(q, v)
        q = np.asarray(q, dtype=float)
        v = np.asarray(v, dtype=float)
        s = np.tanh(v / self.v_c) if self.v_c > 0 else np.sign(v)
        f = self.fv * v + np.where(v > 0, self.fc_pos, self.fc_neg) * s
        if self.fs:
            f = f + self.fs * np.exp(-np.abs(v / self.v_st) ** self.delta) * np.sign(v)
        if self.cog_a:
            f = f + self.cog_a * np.sin(2 * np.pi * q / self.cog_p + self.cog_ph)
        if self.mgl:
            f = f + self.mgl * np.sin(q + self.g_ph)
        f = f + self.offset
        if self.extra is not None:
            f = f + self.extra(q, v)
        return f

    def _scalar(self, q: float, v: float) -> float:
        if v > 0.0:
            f = self.fv * v + self.fc_pos * (math.tanh(v / self.v_c) if self.v_c > 0 else 1.0)
            if self.fs:
                f += self.fs * math.exp(-abs(v / self.v_st) ** self.delta)
        elif v < 0.0:
            f = self.fv * v + self.fc_neg * (math.tanh(v / self.v_c) if self.v_c > 0 else -1.0)
            if self.fs:
                f -= self.fs * math.exp(-abs(v / self.v_st) ** self.delta)
        else:
            f = 0.0
        if self.cog_a:
            f += self.cog_a * math.sin(2 * math.pi * q / self.cog_p + self.cog_ph)
        if self.mgl:
            f += self.mgl * math.sin(q + self.g_ph)
        f += self.offset
        if self.extra is not None:
            f += float(self.extra(q, v))
        return f

    def potential(self, q):
        """Potential energy V(q) of the conservative terms (cogging, gravity, offset) with
        dV/dq = their force: the energy-balance tests' independent bookkeeping (J)."""
        q = np.asarray(q, dtype=float)
        V = self.offset * q - self.mgl * np.cos(q + self.g_ph)
        if self.cog_a:
            V = V - self.cog_a * self.cog_p / (2 * np.pi) * np.cos(2 * np.pi * q / self.cog_p + self.cog_ph)
        return V

    def describe(self) -> dict[str, Any]:
        """The non-zero terms with their values (plain floats), for ``meta["truth"]``."""
        d: dict[str, Any] = {}
        if self.mass is not None:
            d["mass_or_inertia"] = self.mass
        if self.fv:
            d["viscous"] = {"Fv": self.fv}
        if self.fc_pos or self.fc_neg:
            if self.fc_pos == self.fc_neg:
                d["coulomb"] = {"Fc": self.fc_pos, "v_c": self.v_c}
            else:
                d["coulomb_directional"] = {"Fc_pos": self.fc_pos, "Fc_neg": self.fc_neg, "v_c": self.v_c}
        if self.fs:
            d["stribeck"] = {"Fs": self.fs, "v_st": self.v_st, "exponent": self.delta}
        if self.cog_a:
            d["cogging"] = {"amplitude": self.cog_a, "period": self.cog_p, "phase": self.cog_ph}
        if self.offset:
            d["offset"] = {"offset": self.offset}
        if self.mgl:
            d["gravity"] = {"mgl": self.mgl, "phase": self.g_ph}
        if self.drive_gain != 1.0:
            d["drive_gain"] = {"gain": self.drive_gain}
        if self.extra is not None:
            d["extra"] = self.extra_name
        d["static_friction"] = {"pos": self.static_pos, "neg": self.static_neg, "stiction": self.stiction}
        return d

    def __repr__(self) -> str:
        return f"TruthLaw({self.describe()})"


def truth_law(**terms: Any) -> TruthLaw:
    """Compose a truth law from physical terms (keyword arguments of :class:`TruthLaw`): ``mass``,
    ``viscous`` Fv, ``coulomb`` Fc or (Fc+, Fc-) (direction-dependent), ``coulomb_smoothing``,
    ``stribeck`` (Fs, v_st) with ``stribeck_exponent``, ``stiction`` (break-away above Fc + Fs),
    ``cogging`` (amplitude, period[, phase]), ``offset``, ``gravity`` mgl (rotary, q from the
    hanging-down vertical), ``drive_gain``, ``extra`` (any callable f(q, v) added to the law)."""
    return TruthLaw(**terms)


_RANGES = {
    # EMPS-class ball-screw stage (N, m): log-uniform unless stated
    "prismatic": {"mass": (20.0, 150.0), "viscous": (30.0, 400.0), "coulomb": (3.0, 40.0),
                  "v_st": (2e-3, 2e-2), "cog_period": (2e-3, 2e-2), "offset": (0.5, 8.0), "gravity": None},
    # robot joint seen at the link (N m, rad)
    "rotary": {"mass": (0.05, 2.0), "viscous": (0.2, 5.0), "coulomb": (0.5, 15.0),
               "v_st": (5e-3, 5e-2), "cog_period": None, "offset": (0.2, 3.0), "gravity": (5.0, 80.0)},
}

ALL_TERMS = ("viscous", "coulomb", "stribeck", "coulomb_directional", "cogging", "offset", "gravity",
             "drive_gain")


def random_truth_law(seed: int, terms: Sequence[str] = ("viscous", "coulomb", "offset"), kind: str = "prismatic",
                     mass: float | None = None) -> TruthLaw:
    """A truth law with the named ``terms`` (see ``ALL_TERMS``), magnitudes drawn with ``seed`` from
    physically plausible ranges of an axis of ``kind`` (``prismatic``: EMPS-class stage, N and m;
    ``rotary``: a robot joint, N m and rad). Continuous log-uniform draws, so never on a screening
    grid. Stribeck: Fs = U(0.2, 0.8) Fc; directional Coulomb: Fc- = Fc x U(0.55, 0.85) or
    U(1.2, 1.8); cogging amplitude U(0.05, 0.3) Fc (at least 0.5 N or 0.1 N m), period 2-20 mm or
    2 pi / N with N = 4..36; drive gain U(0.85, 0.95) or U(1.05, 1.15); offset signed."""
    rng = np.random.default_rng(seed)
    r = _RANGES[kind]

    def logu(lo_hi):
        lo, hi = lo_hi
        return float(np.exp(rng.uniform(np.log(lo), np.log(hi))))

    unknown = set(terms) - set(ALL_TERMS)
    if unknown:
        raise ValueError(f"unknown terms {sorted(unknown)}; known: {ALL_TERMS}")
    kw: dict[str, Any] = {"mass": logu(r["mass"]) if mass is None else float(mass)}
    fc = logu(r["coulomb"])
    if "viscous" in terms:
        kw["viscous"] = logu(r["viscous"])
    if "coulomb" in terms or "coulomb_directional" in terms or "stribeck" in terms:
        kw["coulomb"] = fc
    if "coulomb_directional" in terms:
        k = rng.uniform(0.55, 0.85) if rng.random() < 0.5 else rng.uniform(1.2, 1.8)
        kw["coulomb"] = (fc, fc * float(k))
    if "stribeck" in terms:
        kw["stribeck"] = (fc * float(rng.uniform(0.2, 0.8)), logu(r["v_st"]))
    if "cogging" in terms:
        amp = max(fc * float(rng.uniform(0.05, 0.3)), 0.5 if kind == "prismatic" else 0.1)
        period = logu(r["cog_period"]) if kind == "prismatic" else 2 * math.pi / int(rng.integers(4, 37))
        kw["cogging"] = (amp, period, float(rng.uniform(0, 2 * math.pi)))
    if "offset" in terms:
        kw["offset"] = float(rng.choice([-1.0, 1.0])) * logu(r["offset"])
    if "gravity" in terms:
        if r["gravity"] is None:
            raise ValueError("gravity of a prismatic axis is a constant weight: use 'offset'")
        kw["gravity"] = logu(r["gravity"])
    if "drive_gain" in terms:
        kw["drive_gain"] = float(rng.uniform(0.85, 0.95) if rng.random() < 0.5 else rng.uniform(1.05, 1.15))
    return TruthLaw(**kw)


# ================================================================================ trajectories ==
def _min_jerk(tau: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Minimum-jerk shape s(tau) and ds/dtau on tau in [0, 1]."""
    s = tau ** 3 * (10 - 15 * tau + 6 * tau ** 2)
    ds = 30 * tau ** 2 * (1 - tau) ** 2
    return s, ds


def point_to_point(t: np.ndarray, seed: int, stroke: float, center: float = 0.0,
                   move_hz: tuple[float, float] = (0.1, 1.0), hold_s: tuple[float, float] = (0.3, 1.5),
                   final_hold_s: float = 2.0, start: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Servo positioning task on the sample times ``t`` (s): minimum-jerk moves between random
    targets in ``center +- stroke/2``, each move lasting half a period of a frequency drawn in
    ``move_hz`` (0.1-1 Hz: 0.5-5 s moves), holds of ``hold_s`` between, the last
    ``final_hold_s`` a standstill. Returns (position, velocity) arrays (unit of ``stroke``)."""
    rng = np.random.default_rng(seed)
    t = np.asarray(t, dtype=float)
    t0, t_end = float(t[0]), float(t[-1])
    pos = np.empty_like(t)
    vel = np.zeros_like(t)
    cur = center if start is None else float(start)
    tc = t0
    hold_first = float(rng.uniform(*hold_s))
    pos[:] = cur
    tc += hold_first
    move_end = t_end - final_hold_s
    while tc < move_end:
        T = min(0.5 / float(rng.uniform(*move_hz)), move_end - tc)  # the last move fits the run
        if T < 0.5 / move_hz[1]:
            break
        nxt = center + float(rng.uniform(-0.5, 0.5)) * stroke
        if abs(nxt - cur) < 0.1 * stroke:
            nxt = center - np.sign(cur - center + 1e-300) * 0.3 * stroke
        m = (t >= tc) & (t < tc + T)
        s, ds = _min_jerk((t[m] - tc) / T)
        pos[m] = cur + (nxt - cur) * s
        vel[m] = (nxt - cur) * ds / T
        pos[t >= tc + T] = nxt
        cur = nxt
        tc += T + float(rng.uniform(*hold_s))
    return pos, vel


def trapezoid_moves(t: np.ndarray, seed: int, stroke: float, center: float, v_max: float, a_max: float,
                    dwell_s: tuple[float, float] = (0.3, 1.2), final_hold_s: float = 1.0
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Industrial-robot point-to-point moves with trapezoidal velocity profiles (triangular when
    short): accelerate at ``a_max`` to ``v_max``, cruise, decelerate; random targets within
    ``center +- stroke/2`` and dwells between. Returns (position, velocity, acceleration)."""
    rng = np.random.default_rng(seed)
    t = np.asarray(t, dtype=float)
    pos = np.full_like(t, center)
    vel = np.zeros_like(t)
    acc = np.zeros_like(t)
    cur = center
    tc = float(t[0]) + float(rng.uniform(*dwell_s))
    t_end = float(t[-1]) - final_hold_s
    while True:
        nxt = center + float(rng.uniform(-0.5, 0.5)) * stroke
        if abs(nxt - cur) < 0.15 * stroke:
            nxt = center - np.sign(cur - center + 1e-300) * 0.35 * stroke
        D = abs(nxt - cur)
        sgn = 1.0 if nxt > cur else -1.0
        ta = v_max / a_max
        if D < v_max * ta:  # triangular
            ta = math.sqrt(D / a_max)
            tcru, vp = 0.0, a_max * ta
        else:
            tcru, vp = (D - v_max * ta) / v_max, v_max
        T = 2 * ta + tcru
        if tc + T > t_end:
            break
        m = (t >= tc) & (t < tc + T)
        s = t[m] - tc
        v = np.where(s < ta, a_max * s, np.where(s < ta + tcru, vp, vp - a_max * (s - ta - tcru)))
        a = np.where(s < ta, a_max, np.where(s < ta + tcru, 0.0, -a_max))
        d = np.where(s < ta, 0.5 * a_max * s ** 2,
                     np.where(s < ta + tcru, 0.5 * a_max * ta ** 2 + vp * (s - ta),
                              D - 0.5 * a_max * np.maximum(T - s, 0.0) ** 2))
        pos[m] = cur + sgn * d
        vel[m] = sgn * v
        acc[m] = sgn * a
        pos[t >= tc + T] = nxt
        cur = nxt
        tc += T + float(rng.uniform(*dwell_s))
    return pos, vel, acc


# =========================================================================== single-axis core ==
class _Axis:
    """Rigid axis M q'' = F - f(q, v) with exact Karnopp stick-slip (see the module docstring)."""

    def __init__(self, law: ForceLaw, mass: float, h: float, static_pos: float, static_neg: float,
                 q0: float = 0.0, v0: float = 0.0) -> None:
        if not mass > 0:
            raise ValueError("mass (inertia) must be positive")
        self.law, self.m, self.h = law, float(mass), float(h)
        self.sp, self.sn = float(static_pos), float(static_neg)
        self.q, self.v = float(q0), float(v0)
        self.f = float(law(self.q, self.v))

    def _stuck_or_break(self, F: float, dt: float) -> None:
        """At v == 0: stay stuck, or break away over ``dt`` in the direction of the net force."""
        q, law = self.q, self.law
        net0 = F - float(law(q, 0.0))
        if -self.sn <= net0 <= self.sp:
            return  # friction balances: stuck
        sgn = 1.0 if net0 > 0 else -1.0
        a = (F - float(law(q, sgn * 1e-12))) / self.m
        if a * sgn <= 0.0:  # the kinetic law at 0+ holds it: stuck
            return
        self.v = a * dt
        self.q = q + 0.5 * a * dt * dt
        self.f = float(law(self.q, self.v))

    def step(self, F: float) -> None:
        """One sub-step of length h under the force F (held)."""
        h, law, m = self.h, self.law, self.m
        v, q = self.v, self.q
        if v == 0.0:
            self._stuck_or_break(F, h)
            return
        a0 = (F - self.f) / m
        vp = v + a0 * h
        pos = v > 0.0
        if (vp > 0.0) != pos or vp == 0.0:  # the predictor crosses zero: stop there
            v1 = vp
        else:
            q1 = q + v * h + 0.5 * a0 * h * h
            a1 = (F - float(law(q1, vp))) / m
            v1 = v + 0.5 * (a0 + a1) * h
        if (v1 > 0.0) != pos or v1 == 0.0:
            s = v / (v - v1)  # fraction of the step at the zero crossing
            self.q = q + 0.5 * v * s * h
            self.v = 0.0
            self._stuck_or_break(F, (1.0 - s) * h)
            return
        self.q, self.v = q1, v1
        self.f = float(law(q1, v1))


def _quantise(x: np.ndarray | float, quantum: float):
    return quantum * np.rint(np.asarray(x) / quantum) if quantum > 0 else np.asarray(x, dtype=float)


def _static_of(truth: ForceLaw, f_static) -> tuple[float, float]:
    if f_static is None:
        return float(getattr(truth, "static_pos", 0.0)), float(getattr(truth, "static_neg", 0.0))
    if isinstance(f_static, (tuple, list)):
        return float(f_static[0]), float(f_static[1])
    return float(f_static), float(f_static)


def _mass_of(truth: ForceLaw, mass: float | None) -> float:
    m = mass if mass is not None else getattr(truth, "mass", None)
    if m is None:
        raise ValueError("give mass= (the truth law has no .mass)")
    return float(m)


def _describe(truth: ForceLaw) -> Any:
    d = getattr(truth, "describe", None)
    return d() if callable(d) else repr(truth)


def _run_axis(truth: ForceLaw, mass: float, duration_s: float, control_hz: float, internal_hz: float,
              controller: Callable[[int, float, float], float], static: tuple[float, float], drive_gain: float,
              drive_lag_s: float, delay_s: float, quantum: float, q0: float, force_limit: float | None
              ) -> dict[str, np.ndarray]:
    """Closed loop at ``control_hz``: the controller ``u = controller(k, t_k, q_measured_k)`` (the
    measured position is the true one ``delay_s`` earlier, quantised), the drive produces
    F = drive_gain x lag(clip(u)) per sub-step, the axis integrates ``nsub`` sub-steps per period.
    Returns arrays per control sample (state at the sample instant, before its sub-steps)."""
    n = int(round(duration_s * control_hz))
    nsub = max(1, int(math.ceil(internal_hz / control_hz - 1e-9)))
    dt = 1.0 / control_hz
    h = dt / nsub
    ax = _Axis(truth, mass, h, static[0], static[1], q0)
    d_sub = int(round(delay_s / h))
    hist = np.empty(d_sub + 1)  # ring buffer of the true position over the last d_sub sub-steps
    hist[:] = ax.q
    hi = 0
    alpha = 1.0 - math.exp(-h / drive_lag_s) if drive_lag_s > 0 else 1.0
    out = {k: np.empty(n) for k in ("t", "q", "v", "q_meas", "u", "force", "force_mean")}
    stuck = np.zeros(n, dtype=bool)
    F = 0.0
    for k in range(n):
        tk = k * dt
        q_del = hist[(hi + 1) % (d_sub + 1)] if d_sub > 0 else ax.q
        qm = float(_quantise(q_del, quantum))
        u = float(controller(k, tk, qm))
        if force_limit is not None:
            u = min(max(u, -force_limit), force_limit)
        out["t"][k], out["q"][k], out["v"][k], out["q_meas"][k], out["u"][k] = tk, ax.q, ax.v, qm, u
        target = drive_gain * u
        if alpha == 1.0:
            F = target
        out["force"][k] = F if alpha < 1.0 else target
        stuck[k] = ax.v == 0.0
        acc = 0.0
        for _ in range(nsub):
            if alpha < 1.0:
                F += alpha * (target - F)
            ax.step(F)
            acc += F
            if d_sub > 0:
                hi = (hi + 1) % (d_sub + 1)
                hist[hi] = ax.q
        out["force_mean"][k] = acc / nsub
        if not (math.isfinite(ax.q) and math.isfinite(ax.v)):
            raise RuntimeError(f"single-axis simulation diverged at t = {tk:.4f} s")
    out["stuck"] = stuck
    out["final_q"], out["final_v"] = np.array(ax.q), np.array(ax.v)
    return out


def _record(sim: dict[str, np.ndarray], *, record: str, drive_gain: float, force_noise_std: float,
            rng: np.random.Generator, decimate: int = 1) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(t, recorded force, measured position) at every ``decimate``-th control sample."""
    if record == "applied":
        # the drive's current sensor read with the nominal force constant: acting force / gain
        f = sim["force"] / drive_gain
        f = f + (force_noise_std * rng.standard_normal(len(f)) if force_noise_std > 0 else 0.0)
    elif record == "commanded":
        f = sim["u"].copy()
    else:
        raise ValueError(f"record must be 'applied' or 'commanded', got {record!r}")
    sl = slice(None, None, decimate)
    return sim["t"][sl].copy(), f[sl], sim["q_meas"][sl].copy()


def _true_signals(sim: dict[str, np.ndarray], decimate: int = 1) -> dict[str, np.ndarray]:
    sl = slice(None, None, decimate)
    return {"position": sim["q"][sl].copy(), "velocity": sim["v"][sl].copy(), "force": sim["force"][sl].copy(),
            "command": sim["u"][sl].copy(), "stuck": sim["stuck"][sl].copy(),
            "final_position": float(sim["final_q"]), "final_velocity": float(sim["final_v"])}


# ================================================================================= generators ==
def pd_servo(truth: ForceLaw, duration_s: float = 20.0, fs_hz: float = 1000.0, kp: float | None = None,
             kv: float | None = None, reference: np.ndarray | Callable[[np.ndarray], np.ndarray] | None = None, *,
             mass: float | None = None, seed: int = 0, f_static: float | tuple[float, float] | None = None,
             counts_per_unit: float = 2.0e7, rotary: bool = False, force_noise_std: float = 1.0,
             delay_s: float = 0.0, record: str = "applied", drive_gain: float | None = None,
             drive_lag_s: float = 0.0, bandwidth_hz: float = 15.0, zeta: float = 0.7,
             velocity_filter_hz: float = 200.0, stroke: float = 0.2, final_hold_s: float | None = None,
             move_hz: tuple[float, float] = (0.1, 1.0), hold_s: tuple[float, float] = (0.3, 1.5),
             internal_hz: float = 10000.0, axis: str = "axis") -> Recording:
    """PD position servo of a rigid axis (EMPS-like), sampled at ``fs_hz``.

    The controller runs at ``fs_hz`` on the quantised (``counts_per_unit``: counts per metre, or per
    revolution when ``rotary``; quantum 1/counts or 2 pi/counts), optionally delayed (``delay_s``)
    position: u = kp (r - q_m) - kv v_m, v_m the backward difference of q_m through a first-order
    filter at ``velocity_filter_hz``. Default gains from ``mass``: kp = M (2 pi bandwidth)^2,
    kv = 2 zeta M 2 pi bandwidth (N/m, N s/m or N m/rad, N m s/rad). ``reference``: array on the
    sample grid, callable of t, or None (seeded :func:`point_to_point` moves at ``move_hz``
    (0.1-1 Hz) over ``stroke``, holds of ``hold_s`` between, the last ``final_hold_s``
    (default min(3 s, 15 % of the run)) a standstill held by stiction).

    Recorded force (``record``): ``applied`` = acting force / drive gain + white current-sensor
    noise (``force_noise_std``, N or N m); ``commanded`` = the controller output u, while the
    acting force is drive_gain x first-order lag (``drive_lag_s``) of u. ``drive_gain`` defaults
    to ``truth.drive_gain`` (1 for a plain callable), ``f_static`` (break-away, one value or
    (pos, neg)) to ``truth.static_pos/neg`` (0). Realistic: slow moves (narrow band), standstills
    with true stick (position constant to the quantum, v = 0), quantised encoder, sensor noise,
    measurement delay, commanded-vs-applied torque.
    """
    m = _mass_of(truth, mass)
    gain = float(getattr(truth, "drive_gain", 1.0) if drive_gain is None else drive_gain)
    static = _static_of(truth, f_static)
    w = 2 * math.pi * bandwidth_hz
    kp = m * w * w if kp is None else float(kp)
    kv = 2 * zeta * m * w if kv is None else float(kv)
    n = int(round(duration_s * fs_hz))
    t = np.arange(n) / fs_hz
    if final_hold_s is None:
        final_hold_s = min(3.0, 0.15 * duration_s)
    if reference is None:
        ref, _ = point_to_point(t, seed, stroke, center=0.0, move_hz=move_hz, hold_s=hold_s,
                                final_hold_s=final_hold_s)
    elif callable(reference):
        ref = np.asarray(reference(t), dtype=float)
    else:
        ref = np.asarray(reference, dtype=float)
        if ref.shape != t.shape:
            raise ValueError(f"reference has {ref.shape} samples for {n}")
    quantum = (2 * math.pi if rotary else 1.0) / counts_per_unit if counts_per_unit > 0 else 0.0
    dt = 1.0 / fs_hz
    beta = 1.0 - math.exp(-2 * math.pi * velocity_filter_hz * dt)
    st = {"prev": None, "vf": 0.0}

    def ctrl(k: int, tk: float, qm: float) -> float:
        if st["prev"] is not None:
            st["vf"] += beta * ((qm - st["prev"]) / dt - st["vf"])
        st["prev"] = qm
        return kp * (ref[k] - qm) - kv * st["vf"]

    sim = _run_axis(truth, m, duration_s, fs_hz, internal_hz, ctrl, static, gain, drive_lag_s, delay_s,
                    quantum, float(ref[0]), None)
    rng = np.random.default_rng(seed + 7919)
    tt, f, q = _record(sim, record=record, drive_gain=gain, force_noise_std=force_noise_std, rng=rng)
    fch, qch = axis_channels(axis)
    truth_meta = {"generator": "pd_servo", "law": _describe(truth), "mass_or_inertia": m, "kp": kp, "kv": kv,
                  "static_friction": {"pos": static[0], "neg": static[1]}, "drive_gain": gain,
                  "drive_lag_s": drive_lag_s, "record": record, "quantum": quantum,
                  "counts_per_unit": counts_per_unit, "rotary": rotary, "delay_s": delay_s,
                  "force_noise_std": force_noise_std if record == "applied" else 0.0, "fs_hz": fs_hz,
                  "internal_hz": fs_hz * max(1, math.ceil(internal_hz / fs_hz - 1e-9)), "seed": seed,
                  "final_hold_s": final_hold_s if reference is None else None}
    return Recording(tt, {fch: f, qch: q, f"reference/{axis}/position": ref.copy()},
                     source=f"realistic:pd_servo:{seed}",
                     meta={"truth": truth_meta, "true_signals": _true_signals(sim)})


def robot_axis_250hz(truth: ForceLaw | None = None, duration_s: float = 30.0, fs_hz: float = 250.0, *,
                     mass: float | None = None, seed: int = 0, control_hz: float = 1000.0,
                     internal_hz: float = 10000.0, f_static: float | tuple[float, float] | None = None,
                     counts_per_rev: float = 2.0 ** 18, drive_gain: float | None = None, drive_lag_s: float = 1.0e-3,
                     torque_limit: float | None = None, bandwidth_hz: float = 8.0, zeta: float = 0.8,
                     integral_hz: float = 1.0, velocity_filter_hz: float = 150.0, stroke_rad: float = 1.6,
                     center_rad: float = 0.4, v_max: float = 1.5, a_max: float = 6.0,
                     acceleration_feedforward: bool = True, axis: str = "axis") -> Recording:
    """An industrial-robot-like rotary axis logged at ``fs_hz`` (250 Hz), commanded torque recorded.

    Truth: ``truth`` (default :func:`random_truth_law` with viscous, Coulomb, offset and gravity
    mgl sin q, drawn with ``seed``; the caller's law should hold gravity as a robot axis does).
    Controller at ``control_hz`` (1 kHz): PID with velocity and (optional) acceleration
    feed-forward of the nominal inertia, u = J a* + kp e + ki int e + kv (v* - v_m), kp = J w^2,
    kv = 2 zeta J w, ki = kp 2 pi ``integral_hz``; no gravity model (the integrator holds it).
    Trapezoidal velocity moves (``v_max`` rad/s, ``a_max`` rad/s^2) between random targets in
    ``center_rad +- stroke_rad/2`` with dwells. The drive produces drive_gain x first-order lag
    (``drive_lag_s``, the current loop) of the command; the plant integrates at ``internal_hz``;
    the logger takes every (control_hz/fs_hz)-th controller sample exactly: time k/fs_hz, the
    commanded torque and the encoder angle (``counts_per_rev``, quantum 2 pi/counts) of that tick,
    no anti-alias filter. Realistic: 250 Hz logging, commanded not measured torque, gravity,
    integral action hunting around stiction at the dwells, high-resolution encoder.
    """
    if truth is None:
        truth = random_truth_law(seed, ("viscous", "coulomb", "offset", "gravity"), kind="rotary")
    m = _mass_of(truth, mass)
    gain = float(getattr(truth, "drive_gain", 1.0) if drive_gain is None else drive_gain)
    static = _static_of(truth, f_static)
    dec = control_hz / fs_hz
    if abs(dec - round(dec)) > 1e-9 or dec < 1:
        raise ValueError("control_hz must be an integer multiple of fs_hz")
    dec = int(round(dec))
    n = int(round(duration_s * control_hz))
    tc = np.arange(n) / control_hz
    ref, vref, aref = trapezoid_moves(tc, seed, stroke_rad, center_rad, v_max, a_max)
    w = 2 * math.pi * bandwidth_hz
    kp, kv = m * w * w, 2 * zeta * m * w
    ki = kp * 2 * math.pi * integral_hz
    dt = 1.0 / control_hz
    beta = 1.0 - math.exp(-2 * math.pi * velocity_filter_hz * dt)
    quantum = 2 * math.pi / counts_per_rev
    st = {"prev": None, "vf": 0.0, "i": 0.0}

    def ctrl(k: int, tk: float, qm: float) -> float:
        if st["prev"] is not None:
            st["vf"] += beta * ((qm - st["prev"]) / dt - st["vf"])
        st["prev"] = qm
        e = ref[k] - qm
        st["i"] += e * dt
        ff = m * aref[k] if acceleration_feedforward else 0.0
        return ff + kp * e + ki * st["i"] + kv * (vref[k] - st["vf"])

    sim = _run_axis(truth, m, duration_s, control_hz, internal_hz, ctrl, static, gain, drive_lag_s, 0.0,
                    quantum, float(ref[0]), torque_limit)
    rng = np.random.default_rng(seed + 7919)
    tt, f, q = _record(sim, record="commanded", drive_gain=gain, force_noise_std=0.0, rng=rng, decimate=dec)
    tt = np.arange(len(tt)) / fs_hz  # exact grid (k / fs), equal to the controller tick times taken
    fch, qch = axis_channels(axis)
    truth_meta = {"generator": "robot_axis_250hz", "law": _describe(truth), "mass_or_inertia": m,
                  "kp": kp, "kv": kv, "ki": ki, "static_friction": {"pos": static[0], "neg": static[1]},
                  "drive_gain": gain, "drive_lag_s": drive_lag_s, "record": "commanded", "quantum": quantum,
                  "counts_per_rev": counts_per_rev, "fs_hz": fs_hz, "control_hz": control_hz,
                  "internal_hz": control_hz * max(1, math.ceil(internal_hz / control_hz - 1e-9)), "seed": seed,
                  "gravity_form": "rotary"}
    return Recording(tt, {fch: f, qch: q, f"reference/{axis}/position": ref[::dec].copy()},
                     source=f"realistic:robot_axis_250hz:{seed}",
                     meta={"truth": truth_meta, "true_signals": _true_signals(sim, dec)})


def open_loop_steps(truth: ForceLaw, duration_s: float = 10.0, fs_hz: float = 1000.0, *, mass: float | None = None,
                    seed: int = 0, levels: Sequence[float] | None = None, step_s: tuple[float, float] = (0.4, 1.5),
                    initial_hold_s: float = 0.5, direction: float = 1.0,
                    f_static: float | tuple[float, float] | None = None,
                    counts_per_unit: float = 2.0e7, rotary: bool = False, force_noise_std: float = 0.5,
                    record: str = "applied", drive_gain: float | None = None, drive_lag_s: float = 0.0,
                    internal_hz: float = 10000.0, axis: str = "axis") -> Recording:
    """A stage pushed by open-loop force steps in ONE direction (``direction`` +1 or -1), so the
    velocity never reverses and Coulomb friction and an offset are nearly collinear.

    Starts at rest; the first ``initial_hold_s`` the force is below break-away (0.4-0.8 of
    F_static in the push direction; stiction holds the stage), then steps of random length in
    ``step_s`` to levels in 1.1-2.5 x F_static (or the given ``levels``, magnitudes, the first one
    applied after the hold). The truth must not push back (no gravity; cogging below the margin): a
    reversal raises ValueError. Recording as in :func:`pd_servo` (``record``, noise, quantum).
    """
    m = _mass_of(truth, mass)
    gain = float(getattr(truth, "drive_gain", 1.0) if drive_gain is None else drive_gain)
    static = _static_of(truth, f_static)
    sgn = 1.0 if direction >= 0 else -1.0
    brk = static[0] if sgn > 0 else static[1]
    f_rest = float(truth(0.0, 0.0)) * sgn  # conservative load at the start, along the push
    rng = np.random.default_rng(seed)
    n = int(round(duration_s * fs_hz))
    t = np.arange(n) / fs_hz
    hold_level = f_rest + float(rng.uniform(0.4, 0.8)) * brk
    cmd = np.full(n, hold_level)
    tc, i = initial_hold_s, 0
    while tc < t[-1]:
        T = float(rng.uniform(*step_s))
        if levels is not None:
            lev = float(levels[i % len(levels)])
        else:
            lev = f_rest + float(rng.uniform(1.1, 2.5)) * max(brk, 1e-9)
        cmd[t >= tc] = lev
        tc += T
        i += 1
    cmd = sgn * cmd / gain  # commanded so that the acting force has the intended level
    quantum = (2 * math.pi if rotary else 1.0) / counts_per_unit if counts_per_unit > 0 else 0.0
    sim = _run_axis(truth, m, duration_s, fs_hz, internal_hz, lambda k, tk, qm: cmd[k], static, gain,
                    drive_lag_s, 0.0, quantum, 0.0, None)
    if np.any(sgn * sim["v"] < 0) or sgn * sim["final_v"] < 0:
        raise ValueError("open_loop_steps: the velocity reversed (the truth pushes back); use larger levels")
    rng2 = np.random.default_rng(seed + 7919)
    tt, f, q = _record(sim, record=record, drive_gain=gain, force_noise_std=force_noise_std, rng=rng2)
    fch, qch = axis_channels(axis)
    truth_meta = {"generator": "open_loop_steps", "law": _describe(truth), "mass_or_inertia": m,
                  "static_friction": {"pos": static[0], "neg": static[1]}, "drive_gain": gain,
                  "drive_lag_s": drive_lag_s, "record": record, "quantum": quantum, "direction": sgn,
                  "initial_hold_s": initial_hold_s, "force_noise_std": force_noise_std if record == "applied" else 0.0,
                  "fs_hz": fs_hz, "seed": seed}
    return Recording(tt, {fch: f, qch: q}, source=f"realistic:open_loop_steps:{seed}",
                     meta={"truth": truth_meta, "true_signals": _true_signals(sim)})


def joined_runs(rec_a: Recording, rec_b: Recording, position_jump: float = 0.0) -> Recording:
    """Two runs concatenated as a careless user does: the time of ``rec_b`` continues one sample
    period after the end of ``rec_a`` (same rate required), the channels are appended as they are,
    so the positions (and velocities) jump at the seam by whatever separates the end of a from the
    start of b, plus ``position_jump`` (added to every ``*/position`` channel of b). Channels present
    in only one run are dropped. ``meta["truth"]``: the seam index and time and the jump per
    position channel."""
    dt_a, dt_b = rec_a.dt, rec_b.dt
    if abs(dt_a - dt_b) > 1e-9 * max(dt_a, dt_b):
        raise ValueError(f"sample periods differ ({dt_a} s, {dt_b} s)")
    tb = rec_a.t[-1] + dt_a + (rec_b.t - rec_b.t[0])
    t = np.concatenate([rec_a.t, tb])
    common = [c for c in rec_a.channels if c in rec_b.channels]
    ch, jumps = {}, {}
    for c in common:
        b = np.asarray(rec_b.channels[c], dtype=float)
        if c.endswith("/position"):
            b = b + position_jump
            jumps[c] = float(b[0] - rec_a.channels[c][-1])
        ch[c] = np.concatenate([np.asarray(rec_a.channels[c], dtype=float), b])
    seam = len(rec_a)
    truth = {"generator": "joined_runs", "seam_index": seam, "seam_time_s": float(t[seam]),
             "position_jump": jumps, "added_position_jump": position_jump,
             "runs": [rec_a.meta.get("truth"), rec_b.meta.get("truth")]}
    return Recording(t, ch, source=f"joined({rec_a.source}, {rec_b.source})", meta={"truth": truth})


# ==================================================================================== shoulder ==
SHOULDER_JOINTS = ("shoulder_pitch", "shoulder_yaw", "motor_right", "motor_left")
SHOULDER_MOTORS = ("motor_right", "motor_left")


def _truth_config(model: Any, user_effect_files: Sequence[str | Path],
                  user_effect_values: Mapping[str, Mapping[str, float]] | None):
    """The truth ModelConfig: ``model`` (ModelConfig, shipped name, YAML path or model dict) plus
    every effect defined in ``user_effect_files`` switched on (values from ``user_effect_values``,
    else the effect's defaults)."""
    from shoulder_ros.model import ModelConfig, load_effect_file, load_model, model_from_dict

    if isinstance(model, ModelConfig):
        base = model.to_dict()
    elif isinstance(model, Mapping):
        base = dict(model)
    else:
        base = load_model(model).to_dict()
    base = {**base, "effects": dict(base.get("effects") or {})}
    files = [str(Path(p).resolve()) for p in user_effect_files]
    if files:
        base["user_effects"] = list(base.get("user_effects") or []) + files
        vals = dict(user_effect_values or {})
        for p in files:
            for eff in load_effect_file(p):
                base["effects"][eff.name] = dict(vals.get(eff.name, {}))
    return model_from_dict(base, source="<realistic truth>")


def _shoulder_moves(t: np.ndarray, seed: int, amplitude_rad: tuple[float, float], move_hz: tuple[float, float],
                    hold_s: tuple[float, float], final_hold_s: float) -> tuple[np.ndarray, np.ndarray]:
    """(N, 2) target positions and velocities [pitch, yaw]: min-jerk point-to-point moves with
    standstills; each move changes pitch, yaw or both (random), from and to rest."""
    rng = np.random.default_rng(seed)
    n = len(t)
    pos = np.zeros((n, 2))
    vel = np.zeros((n, 2))
    cur = np.zeros(2)
    tc = float(t[0]) + float(rng.uniform(*hold_s))
    t_end = float(t[-1]) - final_hold_s
    amp = np.asarray(amplitude_rad, dtype=float)
    first, i_move = int(rng.integers(0, 3)), 0
    while True:
        T = min(0.5 / float(rng.uniform(*move_hz)), t_end - tc)
        if T < 0.5 / move_hz[1]:
            break
        which = (first + i_move) % 3  # 0 pitch, 1 yaw, 2 both, in turn
        i_move += 1
        nxt = cur.copy()
        for j in range(2):
            if which == 2 or which == j:
                nxt[j] = float(rng.uniform(-1.0, 1.0)) * amp[j]
                if abs(nxt[j] - cur[j]) < 0.2 * amp[j]:
                    nxt[j] = -np.sign(cur[j] + 1e-300) * 0.6 * amp[j]
        m = (t >= tc) & (t < tc + T)
        s, ds = _min_jerk((t[m] - tc) / T)
        pos[m] = cur + np.outer(s, nxt - cur)
        vel[m] = np.outer(ds / T, nxt - cur)
        pos[t >= tc + T] = nxt
        cur = nxt
        tc += T + float(rng.uniform(*hold_s))
    return pos, vel


def shoulder_pd_moves(model: Any = "nominal", user_effect_files: Sequence[str | Path] = (),
                      duration_s: float = 20.0, fs_hz: float = 1000.0, seed: int = 0, *,
                      user_effect_values: Mapping[str, Mapping[str, float]] | None = None,
                      control_hz: float = 1000.0, record: str = "applied",
                      amplitude_deg: tuple[float, float] = (30.0, 25.0), move_hz: tuple[float, float] = (0.1, 1.0),
                      hold_s: tuple[float, float] = (0.5, 2.0), final_hold_s: float = 1.5,
                      kp_nm_per_rad: tuple[float, float] = (200.0, 160.0),
                      kd_nm_s_per_rad: tuple[float, float] = (4.0, 3.0), compensate_spring_tension: bool = True,
                      compensate_payload: bool = True, velocity_filter_hz: float = 100.0) -> Recording:
    """The shoulder under its joint PD controller through slow point-to-point moves, closed loop.

    Truth: ``model`` (ModelConfig, shipped name, YAML path or model dict) plus every effect of
    ``user_effect_files`` switched on (values ``user_effect_values[name]`` or the file's defaults;
    see ``effect_helpers.write_*``). Per control tick (``control_hz``, 1 kHz): the controller
    (:class:`JointPDController`, motor-encoder feedback through the ideal kinematics, gravity + spring
    compensation per the flags) sees the measurements of the previous tick — encoder angles
    quantised at the robot's 1000 counts/rev (and latency) by :class:`SensorModel`, rates as a
    first-order filtered backward difference (``velocity_filter_hz``) — and the min-jerk target
    (moves of pitch, yaw or both lasting 0.5-5 s, i.e. 0.1-1 Hz, within +-``amplitude_deg``, with
    standstills of ``hold_s`` between and ``final_hold_s`` at the end); the driver clips the torque
    to +-K_t I_max (applied); :class:`PlantStream` steps the plant (user torques included). The
    log keeps every (control_hz/fs_hz)-th tick (``fs_hz`` 1000 or 250 Hz; time exactly k/fs_hz).

    Channels: ``joint_states/<joint>/position`` (rad, from counts), ``/velocity`` (rad/s, the
    filtered difference), ``joint_states/motor_*/effort`` (K_t x measured current, N m) and
    ``motor_driver/applied/motor_*/effort``: the applied torque (``record='applied'``: the
    driver's clipped command, the stack's contract), the controller's command before the limit
    (``'commanded'``) or the measured torque K_t x measured current (``'measured'``: noisy, and
    lagging with ``motor_electrical``), N m. With ``fs_hz`` 250 and the default 1 kHz loop the log
    keeps every 4th tick, so the recorded torque misses its changes between logged samples (what a
    250 Hz logger of a 1 kHz loop gives); ``control_hz=250`` runs the loop at the log rate. Output-side user effects
    (``transform_outputs``) are applied to the true signals of the whole run before a second pass
    of the sensor model (same seed); the controller fed back the untransformed encoders
    (``meta["truth"]["output_transforms_in_loop"]`` False). ``meta["truth"]``: the truth model dict,
    the user effect files, the generator settings; ``meta["target"]``: (N, 2) target positions.
    """
    from shoulder_ros.control.joint_pd import JointFeedback, JointPDController
    from shoulder_ros.model import Plant, SensorModel
    from shoulder_ros.model import layout as L

    if record not in ("applied", "commanded", "measured"):
        raise ValueError(f"record must be 'applied', 'commanded' or 'measured', got {record!r}")
    cfg = _truth_config(model, user_effect_files, user_effect_values)
    dec = control_hz / fs_hz
    if abs(dec - round(dec)) > 1e-9 or dec < 1:
        raise ValueError("control_hz must be an integer multiple of fs_hz")
    dec = int(round(dec))
    dt = 1.0 / control_hz
    n = int(round(duration_s * control_hz))
    t = np.arange(n) * dt
    tgt_p, tgt_v = _shoulder_moves(t, seed, (math.radians(amplitude_deg[0]), math.radians(amplitude_deg[1])),
                                   move_hz, hold_s, final_hold_s)
    plant = Plant(cfg)
    stream = plant.stream(dt)
    sensor = SensorModel(cfg, seed)
    robot = cfg.robot
    ctrl = JointPDController(robot, kp_nm_per_rad=kp_nm_per_rad, kd_nm_s_per_rad=kd_nm_s_per_rad, feedback="motor",
                             compensate_spring_tension=compensate_spring_tension, compensate_payload=compensate_payload)
    kt = robot.motor.torque_constant_nm_per_a
    tau_max = kt * robot.motor.current_limit_a
    chans = sensor.channels
    links = sensor.link_encoders
    mres, lres = sensor.motor_rad_per_count, sensor.link_rad_per_count
    alpha = 1.0 - math.exp(-2 * math.pi * velocity_filter_hz * dt)
    pos = np.zeros((n, 4))
    vel = np.zeros((n, 4))
    eff = np.full((n, 4), np.nan)
    cmd = np.zeros((n, 2))
    app = np.zeros((n, 2))
    Y = np.empty((n, L.NY))
    x = plant.rest_state(0.0, 0.0)
    vf = [0.0, 0.0, 0.0, 0.0]
    prev: list[float] | None = None
    fb = JointFeedback(np.zeros(2), np.zeros(2), np.zeros(2), np.zeros(2))
    for k in range(n):
        out = ctrl.compute(fb, tgt_p[k], tgt_v[k])
        c0, c1 = out.motor_torque_nm.tolist()
        cmd[k] = c0, c1
        ar = min(max(c0, -tau_max), tau_max)
        al = min(max(c1, -tau_max), tau_max)
        app[k] = ar, al
        y = stream.outputs(x, ar, al, True)
        Y[k] = y
        meas = sensor.sample_outputs(float(t[k]), y)
        if links:
            p = [meas[2] * lres, meas[3] * lres, meas[0] * mres, meas[1] * mres]
        else:
            mr, ml = meas[0] * mres, meas[1] * mres
            p = [(mr + ml) / 18.0, (mr - ml) / 18.0, mr, ml]
        if prev is not None:
            for j in range(4):
                vf[j] += alpha * ((p[j] - prev[j]) / dt - vf[j])
        prev = p
        pos[k], vel[k] = p, vf
        eff[k, 2], eff[k, 3] = kt * meas[-2], kt * meas[-1]
        # the controller of the next tick sees this tick's measurements (one sample of latency)
        fb = JointFeedback(np.array(p[2:4]), np.array(vf[2:4]), np.array(p[0:2]), np.array(vf[0:2]))
        x = stream.step(x, ar, al, True, float(t[k]))
        if k % 256 == 0 and not np.all(np.isfinite(x)):
            raise RuntimeError(f"shoulder simulation diverged at t = {t[k]:.3f} s")
    if not np.all(np.isfinite(x)):
        raise RuntimeError("shoulder simulation diverged")
    transforms = [(nm, e) for nm, e in cfg.library.items()
                  if nm in cfg.effects and not e.builtin and type(e).transform_outputs is not _base_transform()]
    if transforms:
        sig = {nm: Y[:, i].copy() for i, nm in enumerate(L.OUTPUT_NAMES)}
        for nm, e in transforms:
            sig = e.transform_outputs(t, sig, cfg.effects[nm])
        m2 = SensorModel(cfg, seed).measure(t, sig)
        for j, jn in enumerate(SHOULDER_JOINTS):
            chn = f"{jn}/counts"
            if chn in m2:
                pos[:, j] = sensor.counts_to_rad(chn, m2[chn])
        if not links:
            pos[:, 0], pos[:, 1] = (pos[:, 2] + pos[:, 3]) / 18.0, (pos[:, 2] - pos[:, 3]) / 18.0
        eff[:, 2], eff[:, 3] = kt * m2["motor_right/current_a"], kt * m2["motor_left/current_a"]
        vel = np.zeros_like(pos)
        for k in range(1, n):
            vel[k] = vel[k - 1] + alpha * ((pos[k] - pos[k - 1]) / dt - vel[k - 1])
    if record not in ("applied", "commanded", "measured"):
        raise ValueError(f"record must be 'applied', 'commanded' or 'measured', got {record!r}")
    rec_tau = {"applied": app, "commanded": cmd, "measured": eff[:, 2:4]}[record]
    sl = slice(None, None, dec)
    ch: dict[str, np.ndarray] = {}
    for j, jn in enumerate(SHOULDER_JOINTS):
        ch[f"joint_states/{jn}/position"] = pos[sl, j].copy()
        ch[f"joint_states/{jn}/velocity"] = vel[sl, j].copy()
        if jn in SHOULDER_MOTORS:
            ch[f"joint_states/{jn}/effort"] = eff[sl, j].copy()
    for i, mn in enumerate(SHOULDER_MOTORS):
        ch[f"motor_driver/applied/{mn}/effort"] = rec_tau[sl, i].copy()
    truth = {"generator": "shoulder_pd_moves", "model": cfg.to_dict(),
             "user_effect_files": [str(Path(p).resolve()) for p in user_effect_files],
             "user_effects": {nm: dict(cfg.effects[nm]) for nm in cfg.effects if not cfg.library[nm].builtin},
             "record": record, "fs_hz": fs_hz, "control_hz": control_hz, "seed": seed,
             "controller": {"kp": list(kp_nm_per_rad), "kd": list(kd_nm_s_per_rad), "feedback": "motor",
                            "compensate_spring_tension": compensate_spring_tension,
                            "compensate_payload": compensate_payload},
             "motor_counts_per_rev": robot.sensors.motor_counts_per_rev,
             "output_transforms": [nm for nm, _ in transforms], "output_transforms_in_loop": False,
             "torque_limit_nm": tau_max, "saturated_samples": int(np.sum(np.any(cmd != app, axis=1)))}
    true = {nm: Y[sl, i].copy() for i, nm in enumerate(L.OUTPUT_NAMES)}
    return Recording(np.arange(len(t[sl])) / fs_hz, ch, source=f"realistic:shoulder_pd_moves:{cfg.name}:{seed}",
                     meta={"truth": truth, "target": tgt_p[sl].copy(), "target_velocity": tgt_v[sl].copy(),
                           "true_signals": true})


def _base_transform():
    from shoulder_ros.model.effects import Effect

    return Effect.transform_outputs
