"""A proposed law for a residual no library effect explains (``shoulder-analyze suggest``).

The residual *generalised force* the model is missing is regressed, sparsely, on a library of
physically named features, in the spirit of SINDy (Brunton, Proctor & Kutz 2016) but with the
selection decided by blocked cross-validation over time folds instead of a hand-set threshold.

Residual (what the model misses, per scored sample, parallel-filtered like the inverse dynamics):

- shoulder (rigid model, ideal drive; a flexible or current-loop model is replaced by its rigid
  counterpart, with a note): the motor torques the model needs for the measured link motion
  (positions low-passed at ``id_filter_hz``, rates and accelerations by central differences,
  solved per sample from the plant's derivative, qdd = a(x) + B(x) tau + E(x) tau_ext) minus the
  applied torques: e = LP(tau_needed) - LP(u), N m at each motor. The model's own user torque
  effects are evaluated on the measured signals and included in a(x). A generalised torque g
  acting on the plant at a *site* (motor_right, motor_left, shoulder_pitch, shoulder_yaw) shows
  in e as B(x)^-1 E(x) g: a motor-side torque one-to-one on its motor, a joint torque through the
  transmission (J^-T, 1/18 (1, +-1) for the ratio of 9, :mod:`shoulder_ros.model.kinematics`).
  The map is taken from the model per sample, not assumed. e is the torque *acting on the plant*
  (the convention of :meth:`Effect.generalized_torque`; a friction law comes out negative).
- shoulder, the method's own error subtracted: the same residual of the model's own *twin* of the
  recording (:func:`_twin_recording`: the model stepped under the recording's applied torque, its
  zero-order-held steps and limits kept, plus the force the data need beyond what the twin's
  first pass leaves, held on the measured motion by a 1 Hz link PD, perfect sensors) is subtracted
  sample by sample. A perfect model leaves a systematic residual with this method where the
  torque changes fast: the held torque acts half a sample before the centred differences see it
  (-dt/2 d(LP u)/dt), 20-30x the noise floor on an identification recording at the +-2 N m
  limit, where it read as a positive ("negative damping") viscous law on nominal data. The
  twin's residual RMS is reported per channel (``method_error_rms``, with ``method_floor`` the
  larger of it and the noise floor: what a perfect model's residual would be without the twin).
  Cost: two passes of a 1 kHz simulation and of the residual, about 1.5 s for 12 s of data.
- single axis: the recorded force (band-filtered) minus the model's inverse-dynamics prediction:
  the force the actuator supplies against effects the model lacks (the convention of
  :meth:`AxisEffect.force`), N or N m; standstill samples are left out as in the family.

Features (per site; q its angle or position, v its rate, u the torque it transmits: a motor's
drive torque, a joint's 9 (u_r +- u_l), the single axis's recorded force; sigma(v) = tanh(v/v_e)
with v_e 1 % of the site's RMS rate for the shoulder, a smooth sign a plant can integrate, 0.1 %
for a single axis, nearly the family's sign(v)):

- ``offset`` 1; ``coulomb`` sigma(v), ``coulomb_pos``/``coulomb_neg`` its v > 0 / v < 0 parts;
- ``viscous`` v and its direction parts; ``drag`` v|v|;
- ``stribeck(v_s)`` exp(-|v|/v_s) sigma(v) and its direction parts, v_s on a geometric grid over
  the site's rate range, refined after selection (one-dimensional least squares per term);
- ``sin(k q)``/``cos(k q)``: harmonics of a motor angle (k = 1..12 per motor revolution) and of a
  joint angle (k = 1..24 per link revolution; single rotary axis 1..24); a prismatic axis's
  period is scanned (:func:`_scan_period`, up to the ripple the band passes on half the samples) and
  the best sin/cos pair added when it explains more than the scan's best pair would of noise
  (:func:`scan_threshold`, 5 % false alarms, at least 2 %);
  so is a revolute joint's (or rotary axis's) whose stroke is less than a revolution (its angle
  can carry a ripple of any period: 7.5 per revolution is found as such, not as orders 7 and 8),
  over the orders of the integer harmonics, the scanned pair dropped when within 1 %
  (``INTEGER_SNAP``) of an integer order and otherwise competing with them in the selection;
- ``spring`` q (joints, single axis); ``command`` u (motors: a torque-constant error; single
  axis only with the inertia fixed, else it scales every force alike); ``load_friction``
  |u| sigma(v) (friction growing with the transmitted load).

Selection (:func:`sparse_fit`): columns standardised; greedy forward selection (the group of
columns that lowers the residual sum of squares most; a group is one column, a harmonic's sin/cos
pair or a joint spring with its rest angle; a column 99.9 % explained by the selected ones is
skipped), each size improved by single exchanges (drop one group, add the best other) so that
two motor-side terms can replace a joint-side first pick, up to ``max_terms``. A feature the
base model's free parameters already span (under ``fit_base`` their sensitivities are projected
out of the regression) is left out. For each of K = 8 contiguous time folds (``significance.fold_ids``)
the path is recomputed on the other folds (a guard band of two filter lengths either side left
out) and scored on the fold. The number of terms is the smallest within one standard error of the
best held-out score (the one-standard-error rule), each further term worth ``MIN_TERM_GAIN``.
The law is proposed when its held-out gain
over "no law" (1 - RSS_cv / RSS_cv(0)) is at least ``min_gain`` and it improves the informative
folds (those where the held-out error changes and the law acts, as in
:func:`shoulder_ros.analysis.significance.compare_cv`; at least 5) with sign test p <= 0.05;
otherwise "nothing significant". Coefficient uncertainties are the
fold jackknife (autocorrelated samples make the ordinary least-squares errors too small).

What the law leaves: per channel the RMS of the residual after the law (no law: the residual)
and its typical window (the median of the per-block RMS over ``TYPICAL_WINDOW_S`` blocks, the
diagnosis' default horizon) over the noise floor (``ModelFamily.noise_floor`` of the channel the
residual is in: the applied motor effort for the shoulder, the recorded force for a single axis,
the floor the diagnosis and the clues use). By the diagnosis' own "unexplained residual" rule
(a typical window >= ``UNEXPLAINED_FACTOR`` (3) x the floor, or an RMS that is and a typical window
>= ``AT_FLOOR_FACTOR`` (1.5) x) the law is *incomplete*: a warning line says so and is in the JSON
(``incomplete``, ``warning``, ``floor_ratio_after``, ``typical_ratio_after``). A law that does
explain the residual leaves it at 1.6-2.4x RMS, 1.0-1.6x typical on the shoulder test cases (a
perfect model's inverse-dynamics residual is 1.9-2.5x RMS, 0.7-1.4x typical: the rates and
accelerations of quantised encoders), about 0.9x on a single axis.

The proposed law is written as a user-effect file (:func:`effect_source`) for the family it came
from (a :class:`shoulder_ros.model.effects.Effect` with ``generalized_torque`` for the shoulder,
an :class:`shoulder_ros.analysis.single_axis.AxisEffect` for a single axis), one fit parameter
per term (default the proposed value, neutral 0, bounds symmetric about 0 so both signs are
searched), which ``shoulder-analyze improve --effect FILE.py`` fits like any effect.
"""
from __future__ import annotations

import math
import textwrap
from dataclasses import dataclass, field
from typing import Any, Callable, Sequence

import numpy as np
from scipy.optimize import minimize_scalar
from scipy.signal import butter, filtfilt

from shoulder_ros.analysis.clues import AT_FLOOR_FACTOR, UNEXPLAINED_FACTOR
from shoulder_ros.analysis.family import ModelFamily, Recording
from shoulder_ros.analysis.significance import EXCITED, INFORMATIVE, MIN_INFORMATIVE, N_FOLDS, fold_ids, sign_test_p

__all__ = ["Feature", "Term", "ResidualData", "Suggestion", "residual_data", "build_features", "sparse_fit",
           "suggest", "effect_source", "write_effect", "MIN_GAIN", "MAX_TERMS"]

MIN_GAIN = 0.05  # least held-out share of the residual's sum of squares a proposed law must explain
ALPHA = 0.05  # sign test over the folds
MAX_TERMS = 8
DUPLICATE_SHARE = 0.1  # a feature whose norm the model's free parameters explain to 99 % is theirs
COLLINEAR = 1e-3  # a column explained to 99.9 % by the selected ones adds nothing
TYPICAL_WINDOW_S = 0.2  # the diagnosis' default horizon: the block of its typical-window RMS
MIN_TERM_GAIN = 0.01  # a further term must lower the held-out sum of squares by this share of "no law"
SIGN_EPS_SHARE = 0.01  # v_e of the smooth sign, share of the site's RMS rate (shoulder: the plant integrates it)
SIGN_EPS_SHARE_AXIS = 1e-3  # single axis: nearly sign(v) like the family's friction (v_eps smooths in simulation)
N_STRIBECK = 10  # Stribeck speeds on the grid (geometric, 2 % to 30 % of the 95th-percentile rate)
MOTOR_HARMONICS = 12  # per motor revolution
LINK_HARMONICS = 24  # per link revolution (and per revolution of a single rotary axis)
MOTORS = ("motor_right", "motor_left")
JOINTS = ("shoulder_pitch", "shoulder_yaw")


# ============================================================================ the feature library ==
_EXPR = {
    "offset": "(0.0 * q + 1.0)",
    "coulomb": "np.tanh(v / ve)",
    "coulomb_pos": "np.maximum(np.tanh(v / ve), 0.0)",
    "coulomb_neg": "np.minimum(np.tanh(v / ve), 0.0)",
    "viscous": "v",
    "viscous_pos": "np.maximum(v, 0.0)",
    "viscous_neg": "np.minimum(v, 0.0)",
    "drag": "v * np.abs(v)",
    "stribeck": "np.exp(-np.abs(v) / vs) * np.tanh(v / ve)",
    "stribeck_pos": "np.exp(-np.abs(v) / vs) * np.maximum(np.tanh(v / ve), 0.0)",
    "stribeck_neg": "np.exp(-np.abs(v) / vs) * np.minimum(np.tanh(v / ve), 0.0)",
    "sin": "np.sin(k * q)",
    "cos": "np.cos(k * q)",
    "spring": "q",
    "command": "u",
    "load_friction": "np.abs(u) * np.tanh(v / ve)",
}
# what each kind reads as, for the terminal
_PRETTY = {
    "offset": "1", "coulomb": "sgn(v)", "coulomb_pos": "sgn(v)[v>0]", "coulomb_neg": "sgn(v)[v<0]",
    "viscous": "v", "viscous_pos": "v[v>0]", "viscous_neg": "v[v<0]", "drag": "v|v|",
    "stribeck": "exp(-|v|/{vs:.3g})sgn(v)", "stribeck_pos": "exp(-|v|/{vs:.3g})[v>0]",
    "stribeck_neg": "exp(-|v|/{vs:.3g})(-1)[v<0]", "sin": "sin({k:g}q)", "cos": "cos({k:g}q)", "spring": "q",
    "command": "u", "load_friction": "|u|sgn(v)",
}


@dataclass(frozen=True)
class Feature:
    """One library column: ``kind`` at ``site`` with its fixed arguments (``vs`` Stribeck speed,
    ``k`` harmonic order in 1/rad of the site's angle, ``ve`` smooth-sign speed)."""

    kind: str
    site: str
    ve: float = 0.0
    vs: float = 0.0
    k: float = 0.0

    @property
    def name(self) -> str:
        arg = f"({self.vs:.4g})" if self.kind.startswith("stribeck") else (
            f"({self.k:g})" if self.kind in ("sin", "cos") else "")
        return f"{self.kind}{arg}[{self.site}]"

    def expr(self, ve_symbol: bool = False) -> str:
        """A numpy expression in ``q``, ``v``, ``u`` with the fixed arguments written in (``ve``
        left as a name with ``ve_symbol``)."""
        e = _EXPR[self.kind].replace("vs", repr(float(self.vs))).replace("k *", f"{float(self.k)!r} *")
        return e if ve_symbol else e.replace("ve", repr(float(self.ve)))

    def evaluate(self, q: np.ndarray, v: np.ndarray, u: np.ndarray) -> np.ndarray:
        return np.asarray(eval(self.expr(), {"np": np}, {"q": q, "v": v, "u": u}), dtype=float)  # noqa: S307 - own strings

    def pretty(self) -> str:
        return _PRETTY[self.kind].format(vs=self.vs, k=self.k)

    def unit(self, force_unit: str, q_unit: str, v_unit: str) -> str:
        """SI unit of this feature's coefficient."""
        if self.kind in ("viscous", "viscous_pos", "viscous_neg"):
            return f"{force_unit} s/{q_unit}" if v_unit != "-" else force_unit
        if self.kind == "drag":
            return f"{force_unit} s^2/{q_unit}^2"
        if self.kind == "spring":
            return f"{force_unit}/{q_unit}"
        if self.kind == "command":
            return "1"
        if self.kind == "load_friction":
            return "1"
        return force_unit


@dataclass
class Term:
    """A selected feature with its coefficient (SI), jackknife standard error and unit."""

    feature: Feature
    coef: float
    se: float
    unit: str
    explained: float = 0.0  # share of the residual's sum of squares this term alone explains (in sample)

    def as_dict(self) -> dict:
        f = self.feature
        return {"name": f.name, "kind": f.kind, "site": f.site, "coefficient": self.coef, "se": self.se,
                "unit": self.unit, "v_s": f.vs or None, "k": f.k or None, "v_e": f.ve,
                "expression": f.expr(), "reads": f.pretty(), "explained_alone": self.explained}


# ============================================================================ the residual ==
@dataclass
class ResidualData:
    """The missing generalised force and what features are evaluated on.

    ``r`` (C, N): residual per channel (NaN: not scored); ``sites``: site -> (q, v, u) on the light
    filter (N each); ``maps``: site -> (C, N) map of a unit generalised force at the site into the
    residual channels; ``lowpass``: the band filter applied to every feature (parallel filtering)."""

    family: str
    channels: list[str]
    r: np.ndarray
    sites: dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]]
    maps: dict[str, np.ndarray]
    lowpass: Callable[[np.ndarray], np.ndarray]
    units: dict[str, tuple[str, str, str]]  # site -> (force unit, q unit, v unit)
    dt: float
    guard: int
    rotary: dict[str, bool]
    notes: list[str] = field(default_factory=list)
    floor: dict[str, float] = field(default_factory=dict)

    @property
    def valid(self) -> np.ndarray:
        return np.all(np.isfinite(self.r), axis=0)


def _butter_lp(dt: float, fc: float, order: int = 4) -> tuple[np.ndarray, np.ndarray]:
    return butter(order, min(fc / (0.5 / dt), 0.9))


def _dilate(mask: np.ndarray, w: int) -> np.ndarray:
    if w <= 0 or not mask.any():
        return mask
    return np.convolve(mask.astype(float), np.ones(2 * w + 1), mode="same") > 0


def _shoulder_residual(family: Any, rec: Recording, still: np.ndarray | None = None) -> ResidualData:
    from shoulder_ros.analysis.data_check import check_recording, standstill_mask
    from shoulder_ros.model import layout as L
    from shoulder_ros.model.integrator import derivative_kernel

    from shoulder_ros.analysis.shoulder_family import ShoulderFamily

    notes: list[str] = []
    cfg = family.cfg
    fam = family
    if cfg.flexible or cfg.electrical:
        drop = {"cable_compliance", "cable_slack", "cable_stiffness_nonlinear", "motor_electrical"}
        eff = {k: v for k, v in cfg.effects.items() if k not in drop}
        fam = ShoulderFamily(cfg.with_effects(eff), family.options)
        notes.append("the residual is the rigid inverse dynamics: the model's "
                     + ", ".join(sorted(set(cfg.effects) & drop)) + " left out for it")
    plant = fam.plant
    m = fam._meas(rec)
    dt = rec.dt
    n = len(rec)
    fc = float(fam.options["id_filter_hz"])
    b, a = _butter_lp(dt, fc)
    lp = lambda x: filtfilt(b, a, x, axis=0)  # noqa: E731
    q = np.column_stack([m["p"], m["y"]])
    qf = lp(q)
    d = fam._delay_s()
    if d > 0:
        qf = np.column_stack([np.interp(rec.t + d, rec.t, qf[:, j]) for j in range(2)])
    v = np.gradient(qf, dt, axis=0)
    acc = np.gradient(v, dt, axis=0)
    u = m["u"]
    torque_effects = [(cfg.library[nm], vals) for nm, vals in fam.cfg.effects.items() if cfg.library[nm].has_torque]
    sig = fam._signals(rec) if torque_effects else None
    edge = max(1, int(round(float(fam.options["edge_s"]) / dt)))
    tau = np.full((n, 2), np.nan)
    maps = {s: np.full((2, n), np.nan) for s in JOINTS + MOTORS}
    ext_col = {"shoulder_pitch": L.U_EXT_PITCH, "shoulder_yaw": L.U_EXT_YAW,
               "motor_right": L.U_EXT_MR, "motor_left": L.U_EXT_ML}
    P, tab, flex = plant.P, plant.tab, plant.flexible
    Uall = plant.input_rows(np.asarray(u, dtype=float), True)
    for k in range(edge, n - edge):
        x = plant.rest_state(qf[k, 0], qf[k, 1], v[k, 0], v[k, 1])
        U = Uall[k].copy()
        if torque_effects:
            s = {nm: float(arr[k]) for nm, arr in sig.items()}
            ext = np.zeros(4)
            for e, vals in torque_effects:
                ext += np.asarray(e.generalized_torque(float(rec.t[k]), s, vals), dtype=float)
            U[L.U_EXT_PITCH:L.U_EXT_ML + 1] = ext
        f0 = derivative_kernel(x, U, P, tab, flex)[2:4]
        cols = []
        for j, ci in ((0, L.U_CMD_R), (1, L.U_CMD_L)):
            U2 = U.copy()
            U2[ci] += 1e-3
            cols.append((derivative_kernel(x, U2, P, tab, flex)[2:4] - f0) / 1e-3)
        B = np.column_stack(cols)
        det = B[0, 0] * B[1, 1] - B[0, 1] * B[1, 0]
        if not det:
            continue
        da = acc[k] - f0
        tau[k, 0] = u[k, 0] + (B[1, 1] * da[0] - B[0, 1] * da[1]) / det
        tau[k, 1] = u[k, 1] + (B[0, 0] * da[1] - B[1, 0] * da[0]) / det
        if k == edge or k % 50 == 0:  # the map of site torques into motor torques (smooth in x)
            E = np.empty((2, 4))
            for si, s in enumerate(JOINTS + MOTORS):
                U2 = U.copy()
                U2[ext_col[s]] += 1e-3
                E[:, si] = (derivative_kernel(x, U2, P, tab, flex)[2:4] - f0) / 1e-3
            Mk = np.linalg.solve(B, E)
            for si, s in enumerate(JOINTS + MOTORS):
                maps[s][:, k] = Mk[:, si]
    idx = np.arange(n)
    for s in maps:  # sampled every 50 samples; hold between (the rigid transmission's map is constant)
        for c in range(2):
            ok = np.isfinite(maps[s][c])
            maps[s][c] = np.interp(idx, idx[ok], maps[s][c][ok])
    ok = np.all(np.isfinite(tau), axis=1)
    r = np.full((2, n), np.nan)
    if ok.sum() > 30:
        e = np.zeros((n, 2))
        e[ok] = lp(tau[ok]) - lp(u[ok].astype(float))
        r[:, ok] = e[ok].T
    guard = int(round(2.0 / (fc * dt)))
    # the whole mechanism or one motor at rest: held by static friction, its torque is not a law of the rate
    given_still = still is not None
    if still is None:
        chk = check_recording(rec) if not isinstance((rec.meta or {}).get("check"), dict) else None
        still = chk.standstill.copy() if chk is not None else standstill_mask(rec)
        for mo in MOTORS:
            c = f"joint_states/{mo}/position"
            still = still | (chk.standstill_by_channel.get(c, np.zeros(n, bool)) if chk is not None
                             else standstill_mask(rec, c))
        still = _dilate(still, int(round(0.5 / (fc * dt))))
    else:  # given (a twin: the recording's unscored samples)
        still = np.asarray(still, dtype=bool).copy()
    if still.any():
        r[:, still] = np.nan
        notes.append(f"{still.sum() * dt:.2f} s of standstill of the mechanism or of a motor (and half a filter "
                     f"length around it) not scored: static friction holds it there")
    r[:, :edge] = np.nan
    r[:, n - edge:] = np.nan
    # light filter for the features (4 x the band), then the band filter on each feature column
    bl, al = _butter_lp(dt, 4.0 * fc)
    light = lambda x: filtfilt(bl, al, x, axis=0)  # noqa: E731
    pl, yl = light(m["p"]), light(m["y"])
    mrl, mll = light(m["mr"]), light(m["ml"])
    ratio = 9.0
    try:
        from shoulder_ros.model.kinematics import MOTOR_TO_PULLEY

        ratio = float(MOTOR_TO_PULLEY)
    except ImportError:  # pragma: no cover
        pass
    sites = {"motor_right": (mrl, np.gradient(mrl, dt), u[:, 0].astype(float)),
             "motor_left": (mll, np.gradient(mll, dt), u[:, 1].astype(float)),
             "shoulder_pitch": (pl, np.gradient(pl, dt), ratio * (u[:, 0] + u[:, 1])),
             "shoulder_yaw": (yl, np.gradient(yl, dt), ratio * (u[:, 0] - u[:, 1]))}
    units = {s: ("N m", "rad", "rad/s") for s in list(sites) + ["motors"]}
    floor = {}
    for j, mo in enumerate(MOTORS):
        if given_still:  # a twin: perfect sensors, its floor is not asked
            break
        try:
            floor[mo] = float(fam.noise_floor(rec, f"motor_driver/applied/{mo}/effort"))
        except Exception:  # noqa: BLE001 - informative only
            pass
    return ResidualData("shoulder", list(MOTORS), r, sites, maps, lp, units, dt, guard,
                        {s: True for s in sites}, notes, floor)


TWIN_BANDWIDTH_HZ = 1.0  # the twin's tracking loop (link PD): far below the residual's band (id_filter_hz)


def _twin_recording(family: Any, rec: Recording, correction: np.ndarray | None = None,
                    bandwidth_hz: float = TWIN_BANDWIDTH_HZ) -> Recording:
    """The model's own twin of a shoulder recording (a :class:`Recording` with its channels).

    The family's plant (the full model: flexible, drive, user torques) is stepped at the
    recording's samples (:class:`shoulder_ros.model.plant.PlantStream`) from the state the family
    measures at the first sample (:meth:`ShoulderFamily._state_at`), under the recording's applied
    torque (zero-order held, its steps and limits kept) plus ``correction`` (N x 2, N m: the
    band-limited residual, so that the twin gets the torque the model needs for the measured
    motion; held at its mid-sample value, as a force that acts continuously) plus a weak link PD (``bandwidth_hz``, critically damped on the link's inertia at the
    start) towards the measured positions low-passed like the inverse dynamics': the drift of
    an open-loop simulation (initial rate, noise, a missing force integrated twice) is held off
    without re-sets, whose jumps the inverse dynamics would read as spikes. The twin's applied
    torque is that sum and its positions the plant's (true, no quantisation, no noise; the
    family's sensor delay is applied as an input delay, as the family predicts): the twin is
    exactly the model's with perfect sensors, so its inverse-dynamics residual is the method's
    own systematic error on this input and motion (the half-sample lag of a zero-order-held torque
    against centred differences, the filters' edges and limits, the rigid counterpart of a flexible
    model), not noise."""
    from shoulder_ros.analysis.shoulder_family import input_channel
    from shoulder_ros.model import layout as L

    m = family._meas(rec)
    n = len(rec)
    dt = rec.dt
    plant = family.plant
    u = np.asarray(m["u"], dtype=float)
    if correction is not None:
        # a missing force acts continuously, not held: held over [t_k, t_k+1) at its value of
        # t_k + dt/2 it has no half-sample lag (to second order), as in the data
        c = np.asarray(correction, dtype=float)
        u = u + np.column_stack([np.interp(rec.t + 0.5 * dt, rec.t, c[:, j]) for j in range(c.shape[1])])
    d = family._delay_s()
    b, a = _butter_lp(dt, float(family.options["id_filter_hz"]))
    qm = filtfilt(b, a, np.column_stack([m["p"], m["y"]]), axis=0)
    vm = np.gradient(qm, dt, axis=0)
    ratio = 9.0
    # link inertia (pitch, yaw) at the start: the rigid plant's response to a unit link torque
    x = np.asarray(family._state_at(m, 0), dtype=float)
    from shoulder_ros.model.integrator import derivative_kernel

    U0 = plant.input_rows(np.zeros((1, 2)), True)[0]
    rigid = _rigid_family(family).plant
    xr = rigid.rest_state(float(m["p"][0]), float(m["y"][0]), 0.0, 0.0)
    f0 = derivative_kernel(xr, U0, rigid.P, rigid.tab, rigid.flexible)[2:4]
    inert = []
    for j, col in enumerate((L.U_EXT_PITCH, L.U_EXT_YAW)):
        U2 = U0.copy()
        U2[col] += 1.0
        acc = derivative_kernel(xr, U2, rigid.P, rigid.tab, rigid.flexible)[2:4] - f0
        inert.append(1.0 / max(abs(float(acc[j])), 1e-9))
    w = 2 * math.pi * float(bandwidth_hz)
    kp = np.array([i * w * w for i in inert])
    kd = np.array([2.0 * i * w for i in inert])
    st = plant.stream(dt)
    pos = np.empty((n, 4))
    app = np.empty((n, 2))
    kq = [L.Y_INDEX[f"{j}/position"] for j in ("shoulder_pitch", "shoulder_yaw", "motor_right", "motor_left")]
    kv = [L.Y_INDEX["shoulder_pitch/velocity"], L.Y_INDEX["shoulder_yaw/velocity"]]
    hold = max(0, int(round(d / dt)))
    frac = d / dt - hold if d > 0 else 0.0
    for k in range(n):
        y = st.outputs(x)
        pos[k] = y[kq]
        tl = kp * (qm[k] - y[kq[:2]]) + kd * (vm[k] - y[kv])  # link PD (pitch, yaw), N m
        app[k, 0] = u[k, 0] + (tl[0] + tl[1]) / (2 * ratio)
        app[k, 1] = u[k, 1] + (tl[0] - tl[1]) / (2 * ratio)
        # the input delay d: the torque applied over this sample is the one of t_k - d
        j0 = k - hold
        ua = app[max(j0, 0)] if frac == 0.0 or j0 - 1 < 0 else (1 - frac) * app[j0] + frac * app[j0 - 1]
        x = st.step(x, float(ua[0]), float(ua[1]), True, float(rec.t[k]))
    ch = dict(rec.channels)
    for i, mo in enumerate(MOTORS):
        ch[input_channel(mo)] = app[:, i].copy()
    for i, j in enumerate(("shoulder_pitch", "shoulder_yaw", "motor_right", "motor_left")):
        c = f"joint_states/{j}/position"
        if c in ch or j.startswith("motor"):
            ch[c] = pos[:, i].copy()
    meta = {k: v for k, v in (rec.meta or {}).items() if k != "check"}
    return Recording(rec.t.copy(), ch, source=f"twin:{rec.source}", meta=meta)


def _rigid_family(family: Any) -> Any:
    """The rigid counterpart of a shoulder family (cable and drive effects left out), as the
    residual uses."""
    from shoulder_ros.analysis.shoulder_family import ShoulderFamily

    cfg = family.cfg
    if not (cfg.flexible or cfg.electrical):
        return family
    drop = {"cable_compliance", "cable_slack", "cable_stiffness_nonlinear", "motor_electrical"}
    return ShoulderFamily(cfg.with_effects({k: v for k, v in cfg.effects.items() if k not in drop}), family.options)


def _twin_residual(family: Any, rec: Recording, data: ResidualData) -> np.ndarray:
    """(C, N) the inverse-dynamics residual the model's own twin (:func:`_twin_recording`, driven
    by the recording's input plus ``data``'s residual, bridged across its unscored samples) leaves,
    NaN where ``data`` is not scored."""
    still = ~np.isfinite(data.r).all(axis=0)

    from shoulder_ros.analysis.shoulder_family import _bridge

    def bridged(r: np.ndarray) -> np.ndarray:  # (N, C), linear across the unscored samples
        out = np.zeros((r.shape[1], r.shape[0]))
        for c in range(r.shape[0]):
            ok = np.isfinite(r[c])
            if ok.sum() > 1:
                out[:, c] = _bridge(r[c], ~ok)
        return out

    # pass 1: the recording's input alone gives the method's error to first order (it follows the
    # input's derivative); pass 2 adds what the data need beyond it (the missing force), so the
    # twin follows the measured motion. The data's residual itself is not fed back: its method
    # error part would shift the twin's input by the half sample whose effect is measured
    rt0 = _shoulder_residual(family, _twin_recording(family, rec), still=still).r
    twin = _twin_recording(family, rec, bridged(data.r - rt0))
    return _shoulder_residual(family, twin, still=still).r


def _axis_residual(family: Any, rec: Recording) -> ResidualData:
    from shoulder_ros.analysis.single_axis import input_channel

    ch = input_channel(family.axis)
    kin = family.kinematics(rec)
    pred = family.predict(rec, "inverse_dynamics")[ch]
    tgt = family.targets(rec, "inverse_dynamics")[ch]
    r = (tgt - pred)[None, :]
    dt = rec.dt
    fc = float(family.options["id_filter_hz"])
    b, a = family._filter(rec)
    lp = lambda x: filtfilt(b, a, x, axis=0)  # noqa: E731
    n = len(rec)
    f = np.asarray(kin.get("F", np.zeros(n)), dtype=float)
    rotary = family.options.get("gravity_form", "rotary") == "rotary" and float(np.ptp(kin["q"])) > 0.5
    site = family.axis
    unit = ("N m", "rad", "rad/s") if rotary else ("N", "m", "m/s")
    notes = []
    if family.options.get("fixed") and "inertia.mass_or_inertia" in set(family.options.get("fixed") or ()):
        notes.append("inertia fixed: the command term (a drive gain) is in the library")
    floor = {}
    try:
        floor[site] = float(family.noise_floor(rec, ch))
    except Exception:  # noqa: BLE001
        pass
    return ResidualData("single_axis", [site], r, {site: (kin["q_l"], kin["v_l"], f)},
                        {site: np.ones((1, n))}, lp, {site: unit}, dt, int(round(2.0 / (fc * dt))),
                        {site: rotary}, notes, floor)


def residual_data(family: ModelFamily, rec: Recording) -> ResidualData:
    """The residual generalised force of ``family`` on ``rec`` (see the module docstring)."""
    if family.kind == "shoulder":
        return _shoulder_residual(family, rec)
    if family.kind == "single_axis":
        return _axis_residual(family, rec)
    raise ValueError(f"suggest: no residual for model family {family.kind!r}")


def build_features(data: ResidualData, command: bool | None = None) -> list[Feature]:
    """The library of features for every site of ``data`` (see the module docstring)."""
    feats: list[Feature] = []
    valid = data.valid
    for site, (q, v, u) in data.sites.items():
        vv = v[valid] if valid.any() else v
        vrms = float(np.sqrt(np.mean(vv ** 2))) if len(vv) else 1.0
        ve = max((SIGN_EPS_SHARE if data.family == "shoulder" else SIGN_EPS_SHARE_AXIS) * vrms, 1e-12)
        vmax = float(np.percentile(np.abs(vv), 95)) if len(vv) else 1.0
        if site in MOTORS or data.family != "shoulder":
            feats.append(Feature("offset", site))
        for kd in ("coulomb", "coulomb_pos", "coulomb_neg"):
            feats.append(Feature(kd, site, ve=ve))
        for kd in ("viscous", "viscous_pos", "viscous_neg", "drag"):
            feats.append(Feature(kd, site))
        for vs in np.geomspace(max(0.02 * vmax, 2 * ve), 0.3 * vmax, N_STRIBECK):
            for kd in ("stribeck", "stribeck_pos", "stribeck_neg"):
                feats.append(Feature(kd, site, ve=ve, vs=float(vs)))
        is_motor = site in MOTORS
        if data.rotary.get(site, False):
            kmax = MOTOR_HARMONICS if is_motor else LINK_HARMONICS
            span = float(np.ptp(q[valid])) if valid.any() else 0.0
            for k in range(1, kmax + 1):
                if k * span < math.pi:  # less than half a period over the stroke: a smooth trend, not a harmonic
                    continue
                feats.append(Feature("sin", site, k=float(k)))
                feats.append(Feature("cos", site, k=float(k)))
        if not is_motor:
            feats.append(Feature("spring", site))
            if data.family == "shoulder":  # a joint spring with its rest angle: -k (q - q0) = -k q + k q0
                feats.append(Feature("offset", site))
        want_cmd = is_motor if command is None else command
        if data.family == "single_axis" and command is None:
            want_cmd = any("inertia fixed" in nt for nt in data.notes)
        if want_cmd:
            feats.append(Feature("command", site))
        if data.family == "shoulder":  # an AxisEffect's force does not see the recorded force
            feats.append(Feature("load_friction", site, ve=ve))
    if all(m in data.sites for m in MOTORS):  # identical drives: one law on both motors
        per = [f for f in feats if f.site == MOTORS[0] and f.kind not in ("sin", "cos")]
        ve_m = float(np.mean([f.ve for f in feats if f.site in MOTORS and f.ve > 0]))
        for f in per:
            feats.append(Feature(f.kind, "motors", ve=ve_m if f.ve > 0 else 0.0, vs=f.vs, k=f.k))
    return feats


def _site_raw(data: ResidualData, f: Feature) -> np.ndarray:
    """(C, N) the feature at its site mapped into the residual channels, before the band filter.
    Site ``motors``: the same law on both motors (identical drives), one coefficient."""
    sites = MOTORS if f.site == "motors" else (f.site,)
    out = 0.0
    for s in sites:
        q, v, u = data.sites[s]
        out = out + f.evaluate(q, v, u)[None, :] * data.maps[s]
    return np.asarray(out, dtype=float)


def _columns(data: ResidualData, feats: Sequence[Feature], rows: np.ndarray) -> np.ndarray:
    """(len(rows) * C, len(feats)) design matrix: each feature at its site, mapped into the
    residual channels, band-filtered, on the scored samples ``rows`` (channels stacked)."""
    C = len(data.channels)
    n = len(rows)
    X = np.empty((C * n, len(feats)))
    chunk = 64
    for a in range(0, len(feats), chunk):
        ids = range(a, min(a + chunk, len(feats)))
        raw = np.stack([_site_raw(data, feats[i]) for i in ids], axis=-1)  # (C, N, m)
        for c in range(C):
            X[c * n:(c + 1) * n, a:a + len(ids)] = data.lowpass(raw[c])[rows]
    return X


# ============================================================================ sparse regression ==
def _cols(groups: Sequence[tuple[int, ...]], S: Sequence[int]) -> list[int]:
    return [c for g in S for c in groups[g]]


class _Groups:
    """Column groups (one column, or a sin/cos pair: a harmonic with its phase) with the index
    arrays the vectorised search needs."""

    def __init__(self, groups: Sequence[tuple[int, ...]]) -> None:
        self.groups = [tuple(g) for g in groups]
        self.i1 = np.array([k for k, g in enumerate(self.groups) if len(g) == 1], dtype=int)
        self.c1 = np.array([self.groups[k][0] for k in self.i1], dtype=int)
        self.i2 = np.array([k for k, g in enumerate(self.groups) if len(g) == 2], dtype=int)
        self.a2 = np.array([self.groups[k][0] for k in self.i2], dtype=int)
        self.b2 = np.array([self.groups[k][1] for k in self.i2], dtype=int)

    def __getitem__(self, k: int) -> tuple[int, ...]:
        return self.groups[k]


def _best_addition(G: np.ndarray, bvec: np.ndarray, groups: _Groups, S: list[int],
                   tol: float = COLLINEAR) -> tuple[int, float]:
    """(group, RSS decrease) of the best group of columns to add to the groups ``S`` (-1 if none)."""
    cols = _cols(groups, S)
    diag = np.diag(G)
    if cols:
        try:
            Ginv = np.linalg.inv(G[np.ix_(cols, cols)])
        except np.linalg.LinAlgError:
            return -1, 0.0
        GjS = G[:, cols]
        W = GjS @ Ginv
        num = bvec - W @ bvec[cols]
        rdiag = diag - np.einsum("ij,ij->i", W, GjS)

        def rcross(a: np.ndarray, c: np.ndarray) -> np.ndarray:
            return G[a, c] - np.einsum("ij,ij->i", W[a], GjS[c])
    else:
        num, rdiag = bvec.copy(), diag.copy()

        def rcross(a: np.ndarray, c: np.ndarray) -> np.ndarray:
            return G[a, c]
    taken = np.zeros(len(groups.groups), dtype=bool)
    taken[list(S)] = True
    best, gain = -1, 0.0
    if len(groups.i1):
        c1 = groups.c1
        den = rdiag[c1]
        ok = (den > tol * np.maximum(diag[c1], 1e-300)) & ~taken[groups.i1]
        sc = np.where(ok, num[c1] ** 2 / np.where(ok, den, 1.0), -1.0)
        j = int(np.argmax(sc))
        if sc[j] > gain:
            best, gain = int(groups.i1[j]), float(sc[j])
    if len(groups.i2):
        a, c = groups.a2, groups.b2
        raa, rcc, rac = rdiag[a], rdiag[c], rcross(a, c)
        det = raa * rcc - rac ** 2
        ok = (det > tol * np.maximum(diag[a] * diag[c], 1e-300)) & (raa > 0) & (rcc > 0) & ~taken[groups.i2]
        sdet = np.where(ok, det, 1.0)
        sc = np.where(ok, (rcc * num[a] ** 2 - 2 * rac * num[a] * num[c] + raa * num[c] ** 2) / sdet, -1.0)
        j = int(np.argmax(sc))
        if sc[j] > gain:
            best, gain = int(groups.i2[j]), float(sc[j])
    return best, gain


def _exchange(G: np.ndarray, bvec: np.ndarray, rr: float, groups, S: list[int], sweeps: int = 4) -> list[int]:
    """Improve a support of fixed size by single exchanges (drop one group, add the best other)
    while the residual sum of squares falls (greedy forward selection alone keeps a first pick
    that two later terms would replace, e.g. a joint-side law for two motor-side terms)."""
    S = list(S)
    if not S:
        return S
    cur = _rss_groups(G, bvec, rr, groups, S)
    for _ in range(sweeps):
        changed = False
        for pos in range(len(S)):
            rest = S[:pos] + S[pos + 1:]
            j, _dec = _best_addition(G, bvec, groups, rest)
            if j < 0 or j == S[pos]:
                continue
            cand = rest[:pos] + [j] + rest[pos:]
            new = _rss_groups(G, bvec, rr, groups, cand)
            if new < cur * (1.0 - 1e-9):
                S, cur, changed = cand, new, True
        if not changed:
            break
    return S


def _rss_groups(G, bvec, rr, groups, S) -> float:
    cols = _cols(groups, S)
    return _rss(G, bvec, rr, cols, _solve(G, bvec, cols))


def _path(G: np.ndarray, bvec: np.ndarray, rr: float, groups, max_terms: int) -> list[list[int]]:
    """Supports (lists of groups) of size 1..max_terms: forward selection, each size improved by
    exchanges (so not nested; the next size starts from the exchanged support)."""
    out: list[list[int]] = []
    S: list[int] = []
    for _ in range(max_terms):
        j, _dec = _best_addition(G, bvec, groups, S)
        if j < 0:
            break
        S = _exchange(G, bvec, rr, groups, S + [j])
        out.append(list(S))
    return out


def _solve(G: np.ndarray, bvec: np.ndarray, S: Sequence[int]) -> np.ndarray:
    if not S:
        return np.zeros(0)
    return np.linalg.lstsq(G[np.ix_(S, S)], bvec[list(S)], rcond=None)[0]


def _rss(G: np.ndarray, bvec: np.ndarray, rr: float, S: Sequence[int], beta: np.ndarray) -> float:
    if not len(S):
        return rr
    S = list(S)
    return float(rr - 2 * beta @ bvec[S] + beta @ G[np.ix_(S, S)] @ beta)


@dataclass
class SparseFit:
    support: list[int]
    coef: np.ndarray  # on the standardised columns
    se: np.ndarray
    cv_curve: np.ndarray  # held-out RSS for 0..max_terms terms (NaN where a fold's path stopped)
    fold_rss: np.ndarray  # (K, max_terms + 1)
    chosen: int
    path: list[list[int]]


def sparse_fit(X: np.ndarray, y: np.ndarray, folds: np.ndarray, guard_rows: list[np.ndarray],
               max_terms: int = MAX_TERMS, groups: Sequence[tuple[int, ...]] | None = None) -> SparseFit:
    """Greedy forward selection with the size chosen by blocked cross-validation (one-SE rule).

    ``X`` (n, p) standardised design, ``y`` (n,), ``folds`` (n,) fold id, ``guard_rows[f]`` a
    boolean mask of rows left out of training when fold f is held out (the guard band);
    ``groups``: columns selected together (default: each alone). ``support`` lists columns."""
    groups = _Groups(groups if groups is not None else [(i,) for i in range(X.shape[1])])
    K = int(folds.max()) + 1
    order = np.argsort(folds, kind="stable")
    Xo, yo = X[order], y[order]
    cut = np.searchsorted(folds[order], np.arange(K + 1))
    Gf = np.stack([Xo[cut[f]:cut[f + 1]].T @ Xo[cut[f]:cut[f + 1]] for f in range(K)])
    bf = np.stack([Xo[cut[f]:cut[f + 1]].T @ yo[cut[f]:cut[f + 1]] for f in range(K)])
    rf = np.array([float(yo[cut[f]:cut[f + 1]] @ yo[cut[f]:cut[f + 1]]) for f in range(K)])
    del Xo, yo
    G, bvec, rr = Gf.sum(0), bf.sum(0), float(rf.sum())
    fold_rss = np.full((K, max_terms + 1), np.nan)
    for f in range(K):
        gr = guard_rows[f] & (folds != f)
        Gg, bg, rg = X[gr].T @ X[gr], X[gr].T @ y[gr], float(y[gr] @ y[gr])
        Gt, bt = G - Gf[f] - Gg, bvec - bf[f] - bg
        path = _path(Gt, bt, rf.sum() - rf[f] - rg, groups, max_terms)
        fold_rss[f, 0] = rf[f]
        for kk, Sg in enumerate(path, start=1):
            S = _cols(groups, Sg)
            beta = _solve(Gt, bt, S)
            fold_rss[f, kk] = _rss(Gf[f], bf[f], rf[f], S, beta)
        # a path that stopped early keeps its last model
        for kk in range(len(path) + 1, max_terms + 1):
            fold_rss[f, kk] = fold_rss[f, kk - 1]
    cv = fold_rss.sum(0)
    best = int(np.nanargmin(cv))
    diff = fold_rss - fold_rss[:, [best]]
    se = np.nanstd(diff, axis=0, ddof=1) * math.sqrt(K)
    chosen = best
    for kk in range(best + 1):  # one standard error, and a term must be worth MIN_TERM_GAIN of the residual
        if cv[kk] <= cv[best] + max(se[kk], MIN_TERM_GAIN * cv[0]):
            chosen = kk
            break
    path = _path(G, bvec, rr, groups, max_terms)
    chosen = min(chosen, len(path))
    S = _cols(groups, path[chosen - 1]) if chosen > 0 else []
    coef = _solve(G, bvec, S)
    # jackknife over folds on the chosen support (training sets of the folds)
    jk = []
    for f in range(K):
        gr = guard_rows[f] & (folds != f)
        Gt = G - Gf[f] - X[gr].T @ X[gr]
        bt = bvec - bf[f] - X[gr].T @ y[gr]
        jk.append(_solve(Gt, bt, S))
    jk = np.array(jk) if S else np.zeros((K, 0))
    se_c = np.sqrt((K - 1) / K * np.sum((jk - jk.mean(0)) ** 2, axis=0)) if S else np.zeros(0)
    return SparseFit(list(S), coef, se_c, cv, fold_rss, chosen, path)


# ============================================================================ the suggestion ==
@dataclass
class Suggestion:
    """A proposed law (possibly empty) with its scores."""

    family: str
    channels: list[str]
    terms: list[Term]
    significant: bool
    explained_fraction: float  # in sample: 1 - RSS(law) / RSS(0)
    heldout_gain: float  # blocked CV: 1 - RSS_cv(law) / RSS_cv(0)
    folds: int
    informative_folds: int
    improved_folds: int
    sign_p: float
    n_samples: int
    residual_rms: dict[str, float]
    residual_rms_after: dict[str, float]
    noise_floor: dict[str, float]
    cv_curve: list[float]
    notes: list[str]
    convention: str
    verdict: str = ""
    # what the law leaves (no law: the residual) over the noise floor per channel, RMS and typical
    # TYPICAL_WINDOW_S window; ``incomplete`` by the diagnosis' "unexplained residual" rule
    floor_ratio_after: dict[str, float] = field(default_factory=dict)
    typical_ratio_after: dict[str, float] = field(default_factory=dict)
    incomplete: bool = False
    warning: str = ""
    # shoulder: RMS of the residual the model's own twin leaves (the method's systematic error on
    # this input, subtracted from the residual before the selection) and the method floor, the
    # larger of it and the noise floor: what a perfect model's residual would be without the twin
    method_error_rms: dict[str, float] = field(default_factory=dict)
    method_floor: dict[str, float] = field(default_factory=dict)

    def law_text(self) -> str:
        """The law, one line per site: ``site: tau = c1 f1 + c2 f2 ...`` with units."""
        if not self.terms:
            return "(no term)"
        by: dict[str, list[str]] = {}
        for t in self.terms:
            by.setdefault(t.feature.site, []).append(
                f"{t.coef:+.4g} {t.unit} (+-{t.se:.2g}) * {t.feature.pretty()}")
        sym = "tau" if self.family == "shoulder" else "f"
        return "\n".join(f"{s}: {sym} = " + "  ".join(v) for s, v in by.items())

    def as_dict(self) -> dict:
        return {"family": self.family, "verdict": self.verdict, "significant": self.significant,
                "law": self.law_text(), "convention": self.convention,
                "terms": [t.as_dict() for t in self.terms], "explained_fraction": self.explained_fraction,
                "heldout_gain": self.heldout_gain, "folds": self.folds,
                "informative_folds": self.informative_folds, "improved_folds": self.improved_folds,
                "sign_p": self.sign_p, "n_samples": self.n_samples, "residual_rms": self.residual_rms,
                "residual_rms_after": self.residual_rms_after, "noise_floor": self.noise_floor,
                "cv_curve": self.cv_curve, "notes": self.notes,
                "floor_ratio_after": self.floor_ratio_after, "typical_ratio_after": self.typical_ratio_after,
                "incomplete": self.incomplete, "warning": self.warning or None,
                "method_error_rms": self.method_error_rms, "method_floor": self.method_floor,
                "rule": {"selection": "greedy forward selection on standardised features, size by blocked "
                                      "cross-validation (one-standard-error rule)", "folds": N_FOLDS,
                         "min_heldout_gain": MIN_GAIN, "sign_test_alpha": ALPHA, "max_terms": MAX_TERMS,
                         "incomplete": f"what the law leaves (no law: the residual) has a channel whose typical "
                                       f"{TYPICAL_WINDOW_S:g} s window is >= {UNEXPLAINED_FACTOR:g} x its noise floor, "
                                       f"or whose RMS is and whose typical window is >= {AT_FLOOR_FACTOR:g} x (the "
                                       f"diagnosis' 'unexplained residual' rule)",
                         "method_floor": "shoulder: the residual of the model's own twin of the recording (the "
                                         "method's error on this input) is subtracted before the selection and "
                                         "the floor ratios; method_floor = max(noise floor, its RMS)"}}


def _refine_stribeck(data: ResidualData, feats: list[Feature], S: list[int], rows: np.ndarray,
                     y: np.ndarray, X: np.ndarray, project: Callable[[np.ndarray], np.ndarray]
                     ) -> tuple[list[Feature], np.ndarray]:
    """Refine the Stribeck speed of each selected Stribeck term (bounded 1-D least squares in
    log v_s, within a factor 3 of the grid value and inside the grid), the other terms refitted
    with it."""
    feats = list(feats)
    Xs = X[:, S].copy()
    for pos, i in enumerate(S):
        f = feats[i]
        if not f.kind.startswith("stribeck"):
            continue

        def rss_of(lv: float, pos=pos, f=f) -> float:
            col = project(_columns(data, [Feature(f.kind, f.site, ve=f.ve, vs=float(math.exp(lv)))], rows))[:, 0]
            Z = Xs.copy()
            Z[:, pos] = col
            beta, *_ = np.linalg.lstsq(Z, y, rcond=None)
            e = y - Z @ beta
            return float(e @ e)

        lv0 = math.log(f.vs)
        grid = [g.vs for g in feats if g.kind == f.kind and g.site == f.site and g.vs > 0]
        # within a factor 3 of the grid value and inside the grid: a Stribeck speed near the
        # highest rates seen is a slope, not a Stribeck effect (Coulomb and viscous tell that apart)
        lo = max(lv0 - math.log(3.0), math.log(min(grid)))
        hi = min(lv0 + math.log(3.0), math.log(max(grid)))
        # and at least one grid step from another selected Stribeck term of the same kind and site
        # (half a step each): two such terms refined onto one speed make a difference quotient,
        # d/dv_s of one exponential with huge opposite coefficients (+579 / -573.6 N at v_s 6.38 /
        # 6.40 mm/s for a 3.5 N Gaussian hump), a law no one can read; the selection itself never
        # resolved them closer than its grid
        gs = sorted(set(grid))
        half = 0.5 * math.log(gs[1] / gs[0]) if len(gs) > 1 else 0.0
        for j in S:
            g = feats[j]
            if j == i or g.kind != f.kind or g.site != f.site or g.vs <= 0:
                continue
            lg = math.log(g.vs)
            if lg < lv0:
                lo = max(lo, lg + half)
            elif lg > lv0:
                hi = min(hi, lg - half)
        if hi - lo < 1e-6:
            continue
        res = minimize_scalar(rss_of, bounds=(lo, hi), method="bounded",
                              options={"xatol": 0.01})
        if res.fun < rss_of(lv0):
            nf = Feature(f.kind, f.site, ve=f.ve, vs=float(math.exp(res.x)))
            feats[i] = nf
            Xs[:, pos] = project(_columns(data, [nf], rows))[:, 0]
    return feats, Xs


SCAN_MIN_SHARE = 0.02  # a scanned period must explain this share of the residual to enter the library
SCAN_ALPHA = 0.05  # false-alarm probability of the period scan on a residual of noise (scan_threshold)
INTEGER_SNAP = 0.01  # a scanned order within this share of an integer harmonic of the library is that harmonic


def _scan_range(data: ResidualData, site: str, rows: np.ndarray) -> tuple[float, float, list[float]] | None:
    """(k_min, k_max, integer orders) of the period scan at ``site``, None where no scan is made.

    A prismatic axis: from two periods over the stroke up to the wavenumber whose ripple the band
    filter (cut-off fc) still passes on half the scored samples: k_max = 2 pi fc / median |v| (a
    ripple of wavenumber k is at |v| k / 2 pi Hz, so in band where |v| < 2 pi fc / k); no integer
    orders. (The limit was 2 pi (fc/2) / the 95th percentile |v|, the ripple in band on nearly
    every sample: a 7.3 mm screw ripple of a stage moving at 0.06 m/s median, 0.18 m/s p95, was
    outside the scan, 17.6 mm at the most, though in band on 90 % of the samples.) A revolute joint
    (or single rotary axis) whose stroke is less than a revolution: its angle can carry a ripple
    of any period, so the scan covers the range of the integer harmonics of the library (from
    half a period over the stroke, at least 1 per revolution, up to ``LINK_HARMONICS`` and the
    filter's limit) and the integer orders of that range are returned for comparison. A motor, or
    a joint turning a full revolution or more: integer harmonics only (a law of a full revolution
    angle repeats every revolution)."""
    q, v, _u = data.sites[site]
    span = float(np.ptp(q[rows]))
    v50 = float(np.median(np.abs(v[rows])))
    if span <= 0 or v50 <= 0:
        return None
    fc = 2.0 / (data.guard * data.dt)  # the band filter's cut-off (guard = two filter lengths)
    k_filter = 2 * math.pi * fc / v50
    if not data.rotary.get(site, False):
        return 4.0 * math.pi / span, k_filter, []
    if site in MOTORS or span >= 2 * math.pi:
        return None
    kmin, kmax = max(1.0, math.pi / span), min(float(LINK_HARMONICS), k_filter)
    if kmax <= kmin:
        return None
    return kmin, kmax, [float(k) for k in range(1, LINK_HARMONICS + 1) if kmin <= k <= kmax]


def _pair_gains(data: ResidualData, site: str, rows: np.ndarray, y: np.ndarray,
                project: Callable[[np.ndarray], np.ndarray], ks: np.ndarray) -> np.ndarray:
    """Share of ``y @ y`` the least-squares sin/cos pair of wavenumber k explains, for each k of ``ks``."""
    yy = float(y @ y)
    g = np.zeros(len(ks))
    if yy <= 0:
        return g
    for a in range(0, len(ks), 64):  # in batches: one filter call per batch of pairs
        kb = ks[a:a + 64]
        Z = project(_columns(data, [Feature(kd, site, k=float(k)) for k in kb for kd in ("sin", "cos")], rows))
        S_, C_ = Z[:, 0::2], Z[:, 1::2]
        bs, bc = S_.T @ y, C_.T @ y
        gss, gcc, gsc = np.einsum("ij,ij->j", S_, S_), np.einsum("ij,ij->j", C_, C_), np.einsum("ij,ij->j", S_, C_)
        det = gss * gcc - gsc ** 2
        ok = det > 1e-12 * np.maximum(gss * gcc, 1e-300)
        g[a:a + len(kb)] = np.where(ok, (gcc * bs ** 2 - 2 * gsc * bs * bc + gss * bc ** 2)
                                    / np.where(ok, det, 1.0), 0.0) / yy
    return g


def scan_threshold(data: ResidualData, rows: np.ndarray, kmin: float, kmax: float, span: float,
                   alpha: float = SCAN_ALPHA) -> float:
    """Least share of the residual the best scanned sin/cos pair must explain to enter the library:
    ``SCAN_MIN_SHARE``, or what the best of the scan's pairs explains of pure noise with
    probability ``alpha``, whichever is larger. On white residual in band the share one pair
    explains is chi^2_2 / N_eff (exponential, mean 2 / N_eff; N_eff = scored samples x 2 fc dt,
    the independent samples of the band); pairs further apart than the scan's resolution 2 pi /
    stroke are nearly independent, M = (k_max - k_min) stroke / 2 pi of them, so
    P(max share > x) ~ M exp(-x N_eff / 2) and x = 2 ln(M / alpha) / N_eff. The pair is chosen
    on every sample, before the cross-validation, which does not see that choice: the scan itself
    must hold the false-alarm rate."""
    fc = 2.0 / (data.guard * data.dt)
    n_eff = max(len(rows) * 2.0 * fc * data.dt, 1.0)
    m = max((kmax - kmin) * span / (2 * math.pi), 1.0)
    return max(SCAN_MIN_SHARE, 2.0 * math.log(m / alpha) / n_eff)


def _scan_period(data: ResidualData, site: str, rows: np.ndarray, y: np.ndarray,
                 project: Callable[[np.ndarray], np.ndarray]) -> float | None:
    """Wavenumber k (rad per unit of q) of the sin/cos pair that explains most of the residual,
    scanned over :func:`_scan_range` spaced so that neighbours drift by an eighth of a period
    over the stroke, then refined; None when the best explains less than :func:`scan_threshold`, or,
    on a revolute joint, when it lies within ``INTEGER_SNAP`` (1 %) of an integer order of the
    library (which then stands: a scanned 10.03 per revolution is the 10th harmonic). Otherwise
    the scanned pair competes with the integer harmonics in the same selection."""
    rng = _scan_range(data, site, rows)
    if rng is None:
        return None
    kmin, kmax, integers = rng
    q = data.sites[site][0]
    span = float(np.ptp(q[rows]))
    dk = math.pi / (4.0 * span)
    ks = np.arange(kmin, kmax, dk)[:800]
    yy = float(y @ y)
    if yy <= 0 or not len(ks):
        return None

    def gain(k: float) -> float:
        Z = project(_columns(data, [Feature("sin", site, k=k), Feature("cos", site, k=k)], rows))
        beta, *_ = np.linalg.lstsq(Z, y, rcond=None)
        e = y - Z @ beta
        return 1.0 - float(e @ e) / yy

    g = _pair_gains(data, site, rows, y, project, ks)
    j = int(np.argmax(g))
    lo, hi = max(ks[j] - dk, 0.5 * kmin), ks[j] + dk
    res = minimize_scalar(lambda k: -gain(k), bounds=(lo, hi), method="bounded",
                          options={"xatol": 1e-4 * dk})
    k_best, g_best = (float(res.x), -float(res.fun)) if -res.fun > g[j] else (float(ks[j]), float(g[j]))
    if g_best < scan_threshold(data, rows, float(ks[0]), float(ks[-1]), span):
        return None
    if any(abs(k_best - h) < INTEGER_SNAP * h for h in integers):
        return None  # the integer harmonic of the library stands (a scanned 10.0003 is the 10th)
    return k_best


def _nuisance(family: ModelFamily, rec: Recording, data: ResidualData, free) -> list[np.ndarray]:
    """d residual / d theta (C, N) of each free parameter of the fitted base model (central
    differences, step 1e-3 of the value, at least 1e-6 of the bound range: a parameter at a bound,
    a Coulomb level fitted to 0, stays free beside the law)."""
    out = []
    eff = family.effects()
    for name, spec in free:
        val = float(eff[name][spec.name])
        h = max(1e-3 * abs(val), 1e-6 * (spec.upper - spec.lower), 1e-12)
        lo, hi = max(spec.lower, val - h), min(spec.upper, val + h)
        if hi <= lo:
            continue
        cols = []
        for x in (lo, hi):
            e2 = {k: dict(v) for k, v in eff.items()}
            e2[name][spec.name] = x
            cols.append(residual_data(family.with_effects(e2), rec).r)
        out.append((cols[1] - cols[0]) / (hi - lo))
    return out


def suggest(family: ModelFamily, rec: Recording, *, fit_base: bool = False, max_terms: int = MAX_TERMS,
            min_gain: float = MIN_GAIN, alpha: float = ALPHA, stride: int = 1,
            progress: Callable[[str], None] | None = None) -> Suggestion:
    """Propose a sparse law for what ``family`` misses on ``rec`` (see the module docstring).

    ``fit_base``: fit the model's own free parameters first (``identify.fit_effects`` in inverse
    dynamics where the family offers it, else in its default mode); ``stride`` keeps every n-th
    scored sample in the regression (speed)."""
    say = progress or (lambda _m: None)
    notes: list[str] = []
    base_fit = None
    if fit_base:
        from shoulder_ros.analysis.compare import default_mode
        from shoulder_ros.analysis.identify import fit_effects

        modes = getattr(family, "modes", lambda: ())()
        mode = "inverse_dynamics" if "inverse_dynamics" in modes else default_mode(family, rec)
        base_fit = fit_effects(family, rec, mode)
        family = base_fit.family
        notes.append(f"model parameters fitted first ({mode}); they stay free beside the law (their "
                     f"sensitivities are projected out of the regression), so refit them with the law (--fit)")
    data = residual_data(family, rec)
    notes += data.notes
    method_error: dict[str, float] = {}
    if data.family == "shoulder":  # what a perfect model leaves with this method: subtracted
        say("suggest: simulating the model's own twin of the recording")
        rt = _twin_residual(family, rec, data)
        ok = np.all(np.isfinite(rt), axis=0) & data.valid
        lost = int(data.valid.sum() - ok.sum())
        method_error = {c: float(np.sqrt(np.mean(rt[i, ok] ** 2))) if ok.any() else math.nan
                        for i, c in enumerate(data.channels)}
        raw_ss = float(np.sum(data.r[:, ok] ** 2))
        share = math.sqrt(float(np.sum(rt[:, ok] ** 2)) / raw_ss) if raw_ss > 0 else 0.0
        data.r = data.r - rt
        worst = max(method_error, key=lambda c: method_error[c])
        fl = data.floor.get(worst)
        notes.append(f"the model's own twin (the model stepped under this recording's torque plus the force the data "
                     f"need beyond it, held on the measured motion by a {TWIN_BANDWIDTH_HZ:g} Hz link PD, perfect "
                     f"sensors) leaves an inverse-dynamics residual of "
                     f"{method_error[worst]:.3g} N m RMS on {worst}"
                     + (f" ({method_error[worst] / fl:.3g} x the noise floor)" if fl else "")
                     + f": the method's own error on this input (an RMS {100 * share:.3g} % of the residual's), "
                     f"subtracted sample by sample before the selection"
                     + (f" ({lost * data.dt:.2f} s not scored in the twin)" if lost else ""))
    nuisance = _nuisance(family, rec, data, base_fit.free) if fit_base else []
    valid = data.valid
    for col in nuisance:
        valid = valid & np.all(np.isfinite(col), axis=0)
    rows = np.nonzero(valid)[0][::max(1, int(stride))]
    C = len(data.channels)
    y = np.concatenate([data.r[c, rows] for c in range(C)])
    feats = build_features(data)
    say(f"suggest: {len(rows)} scored samples x {C} channel(s), {len(feats)} features"
        + (f", {len(nuisance)} model parameter(s) free beside them" if nuisance else ""))
    X = _columns(data, feats, rows)
    raw_scale = np.sqrt(np.mean(X ** 2, axis=0))
    project: Callable[[np.ndarray], np.ndarray] = lambda Z: Z  # noqa: E731
    if nuisance:  # the base model's own parameters re-adjust with the law: project their columns out
        F = np.column_stack([np.concatenate([col[c, rows] for c in range(C)]) for col in nuisance])
        Q, _ = np.linalg.qr(F / np.maximum(np.linalg.norm(F, axis=0), 1e-300))
        project = lambda Z: Z - Q @ (Q.T @ Z)  # noqa: E731
        y = project(y)
        X = project(X)
    scanned: dict[tuple[str, float], str] = {}  # (site, k) of a scanned sin/cos pair -> how it was found
    for site in data.sites:  # a position-periodic law of unknown period (prismatic axis, revolute joint)
        k = _scan_period(data, site, rows, y, project)
        if k is not None:
            extra = [Feature("sin", site, k=k), Feature("cos", site, k=k)]
            Xe = _columns(data, extra, rows)
            raw_scale = np.concatenate([raw_scale, np.sqrt(np.mean(Xe ** 2, axis=0))])
            X = np.column_stack([X, project(Xe)])
            feats = feats + extra
            scanned[(site, k)] = "a scan of the residual"
    scale = np.sqrt(np.mean(X ** 2, axis=0))
    # a feature the model's own free parameters already span (its projected norm below
    # DUPLICATE_SHARE of its own) is that model effect again, not a new term
    keep = (scale > DUPLICATE_SHARE * raw_scale) & (raw_scale > 1e-12 * max(float(raw_scale.max()), 1e-300))
    dup = [f.name for f, k, r in zip(feats, keep, raw_scale) if not k and r > 0 and nuisance]
    if dup:
        notes.append(f"{len(dup)} feature(s) left out as the model's own free parameters: " + ", ".join(dup[:6])
                     + (" ..." if len(dup) > 6 else ""))
    feats = [f for f, k in zip(feats, keep) if k]
    X, scale = X[:, keep], scale[keep]
    Xs = X / scale
    fold_of_sample = fold_ids(rows, None, N_FOLDS)
    folds = np.tile(fold_of_sample, C)
    guard = []
    for f in range(N_FOLDS):
        sel = rows[fold_of_sample == f]
        lo, hi = sel.min() - data.guard, sel.max() + data.guard
        g = (rows >= lo) & (rows <= hi) & (fold_of_sample != f)
        guard.append(np.tile(g, C))
    pair: dict[tuple, list[int]] = {}
    for i, f in enumerate(feats):
        # a harmonic with its phase, a joint spring with its rest angle: selected as one term
        key = (f.site, "harmonic", f.k) if f.kind in ("sin", "cos") else (
            (f.site, "spring") if data.family == "shoulder" and f.site in JOINTS and f.kind in ("spring", "offset")
            else (i,))
        pair.setdefault(key, []).append(i)
    groups = [tuple(g) for g in pair.values()]
    fit = sparse_fit(Xs, y, folds, guard, max_terms, groups)
    # a periodic law under a stronger one: scan again what the selected law leaves, once
    for site in data.sites:
        if not fit.support or _scan_range(data, site, rows) is None:
            continue
        e = y - Xs[:, fit.support] @ fit.coef
        k = _scan_period(data, site, rows, e, project)
        have = [f.k for f in feats if f.site == site and f.kind == "sin"]
        if k is None or any(abs(k - h) < INTEGER_SNAP * h for h in have):
            continue
        extra = [Feature("sin", site, k=k), Feature("cos", site, k=k)]
        Xe = project(_columns(data, extra, rows))
        se_ = np.sqrt(np.mean(Xe ** 2, axis=0))
        if not np.all(se_ > 0):
            continue
        groups.append((len(feats), len(feats) + 1))
        feats = feats + extra
        X = np.column_stack([X, Xe])
        scale = np.concatenate([scale, se_])
        Xs = X / scale
        scanned[(site, k)] = "a scan of the residual the first law left"
        fit = sparse_fit(Xs, y, folds, guard, max_terms, groups)
    S = fit.support
    for (site, k), how in scanned.items():  # said of the scanned pairs the law keeps
        if any(feats[i].site == site and feats[i].kind == "sin" and feats[i].k == k for i in S):
            per = (f" ({k:.5g} per revolution)" if data.rotary.get(site, False) else "")
            notes.append(f"{site}: a position period of {2 * math.pi / k:.5g} {data.units[site][1]}{per} found by {how}")
    rss0 = float(y @ y)
    cv0 = float(fit.cv_curve[0])
    cvk = float(fit.cv_curve[fit.chosen])
    gain = 1.0 - cvk / cv0 if cv0 > 0 else 0.0
    # sign test over the informative folds (as in the diagnosis, significance.compare_cv): a fold
    # is judged where the held-out error changes materially and the law acts (its prediction
    # carries EXCITED of the mean per-fold share); a fold without the law's excitation is a tie
    improved = n_inf = 0
    if fit.chosen:
        d = fit.fold_rss[:, 0] - fit.fold_rss[:, fit.chosen]
        pred = Xs[:, S] @ fit.coef
        act = np.bincount(folds, weights=pred ** 2, minlength=N_FOLDS)
        inf = (np.abs(d) > INFORMATIVE * float(np.mean(fit.fold_rss[:, 0]))) & (act >= EXCITED * float(np.mean(act)))
        n_inf, improved = int(inf.sum()), int((d[inf] > 0).sum())
    p = sign_test_p(improved, n_inf) if fit.chosen else 1.0
    significant = bool(S) and gain >= min_gain and p <= alpha and n_inf >= MIN_INFORMATIVE
    terms: list[Term] = []
    after = dict.fromkeys(data.channels, 0.0)
    explained = 0.0
    if S:
        feats_r, Xsel = _refine_stribeck(data, feats, S, rows, y, X, project)
        coef, *_ = np.linalg.lstsq(Xsel, y, rcond=None)
        e = y - Xsel @ coef
        explained = 1.0 - float(e @ e) / rss0 if rss0 > 0 else 0.0
        se = fit.se / scale[S]
        for pos, i in enumerate(S):
            f = feats_r[i]
            col = Xsel[:, pos]
            alone = 1.0 - float(np.sum((y - col * (col @ y) / (col @ col)) ** 2)) / rss0 if rss0 > 0 else 0.0
            terms.append(Term(f, float(coef[pos]), float(se[pos]), f.unit(*data.units[f.site]), alone))
        n = len(rows)
        after = {c: float(np.sqrt(np.mean(e[i * n:(i + 1) * n] ** 2))) for i, c in enumerate(data.channels)}
    before = {c: float(np.sqrt(np.mean(data.r[i, rows] ** 2))) for i, c in enumerate(data.channels)}
    if not S:
        after = before
    conv = ("generalised torque acting on the plant (N m; the sign of Effect.generalized_torque: friction is "
            "negative), per site" if data.family == "shoulder" else
            "force the actuator supplies against the effect (the sign of AxisEffect.force: friction is positive)")
    if significant:
        verdict = f"proposed law: {len(terms)} term(s), held-out gain {100 * gain:.1f} %"
    else:
        verdict = ("nothing significant to propose: " +
                   (f"the best law ({fit.chosen} term(s)) gains {100 * gain:.1f} % held out, improving "
                    f"{improved} of {n_inf} informative folds" if S else "no feature improves the held-out folds"))
    # what the proposed law leaves (no law: the residual itself), against the noise floor, by the
    # diagnosis' own rule ("unexplained residual")
    left = e if (S and significant) else y
    rms_ratio, typ_ratio = _floor_ratios(data, rows, left)
    above = [c for c in rms_ratio if typ_ratio[c] >= UNEXPLAINED_FACTOR
             or (rms_ratio[c] >= UNEXPLAINED_FACTOR and typ_ratio[c] >= AT_FLOOR_FACTOR)]
    warning = ""
    if above:
        worst = max(above, key=lambda c: rms_ratio[c])
        at = (f"{rms_ratio[worst]:.3g} x the noise floor on {worst} (typical {TYPICAL_WINDOW_S:g} s window "
              f"{typ_ratio[worst]:.3g} x"
              + (f"; also {', '.join(f'{c} {rms_ratio[c]:.3g} x' for c in above if c != worst)}" if len(above) > 1
                 else "") + ")")
        if significant:
            warning = (f"the proposed law leaves the residual at {at}: it is incomplete; what it leaves is not in "
                       f"the feature library (see shoulder-analyze diagnose and its clues): take the law as part "
                       f"of the missing physics, not all of it")
        else:
            warning = (f"no law proposed and the residual stays at {at}: what the model misses is not in the "
                       f"feature library (see shoulder-analyze diagnose and its clues)")
        if not fit_base:
            # the model's parameters were held at their values: a law they absorbed in part when fitted
            # without it (a spring k q into the inertia and the offset of a PD-servoed stage: 'nothing
            # significant' held, k = 400.4 (+-0.59) N/m for 400 with them free) is only seen with them free
            warning = warning.replace(
                "not in the feature library" if not significant else "what it leaves is not in the feature library",
                ("not in the feature library with the model's parameters held at their values (no --fit); "
                 "a law those values absorbed in part when they were fitted without it shows only with them "
                 "free: run again with --fit before taking it as outside the library") if not significant else
                ("what it leaves, with the model's parameters held at their values (no --fit), may be a law those "
                 "values absorbed in part; run again with --fit; otherwise it is not in the feature library"))
    return Suggestion(data.family, data.channels, terms if significant else [], significant, explained, gain,
                      N_FOLDS, n_inf, improved, p, int(len(rows)), before, after if significant else before,
                      data.floor, [float(x) for x in fit.cv_curve / cv0] if cv0 > 0 else [], notes, conv,
                      verdict, rms_ratio, typ_ratio, bool(above), warning, method_error,
                      {c: max(float(data.floor.get(c, 0.0) or 0.0), method_error.get(c, 0.0))
                       for c in data.channels if c in data.floor or c in method_error})


def _floor_ratios(data: ResidualData, rows: np.ndarray, left: np.ndarray) -> tuple[dict[str, float], dict[str, float]]:
    """Per channel with a known noise floor: the RMS of ``left`` (channels stacked on ``rows``)
    and the median over ``TYPICAL_WINDOW_S`` blocks of time of its per-block RMS (the typical
    window, as the diagnosis computes it in a mode without re-set windows), each over the floor."""
    n = len(rows)
    h = max(1, int(round(TYPICAL_WINDOW_S / data.dt))) if data.dt > 0 else max(1, n)
    blk = rows // h
    cnt = np.bincount(blk)
    rms_ratio: dict[str, float] = {}
    typ_ratio: dict[str, float] = {}
    for i, c in enumerate(data.channels):
        fl = data.floor.get(c)
        if fl is None or not math.isfinite(fl) or fl <= 0 or n == 0:
            continue
        ec = np.asarray(left[i * n:(i + 1) * n], dtype=float)
        ss = np.bincount(blk, weights=ec ** 2, minlength=len(cnt))
        per = np.sqrt(ss[cnt > 0] / cnt[cnt > 0])
        rms_ratio[c] = float(np.sqrt(np.mean(ec ** 2))) / fl
        typ_ratio[c] = float(np.median(per)) / fl
    return rms_ratio, typ_ratio


# ============================================================================ the effect file ==
def _param_name(t: Term, i: int) -> str:
    base = t.feature.kind + (f"_{int(t.feature.k)}" if t.feature.kind in ("sin", "cos") else "")
    return f"c{i}_{base}_{t.feature.site}"


def _bounds(t: Term) -> tuple[float, float]:
    b = 3.0 * abs(t.coef) + 5.0 * abs(t.se)
    b = b if b > 0 else 1.0
    return -b, b


def effect_source(sug: Suggestion, name: str = "suggested_law") -> str:
    """Python source of a user effect implementing the suggestion (shoulder: an ``Effect`` with
    ``generalized_torque``; single axis: an ``AxisEffect`` with ``force`` and, for a command term,
    ``input_gain``). One fit parameter per term, default the proposed value, neutral 0."""
    if not sug.terms:
        raise ValueError("suggest: nothing to write (no significant law)")
    cls = "".join(w.capitalize() for w in name.split("_")) or "SuggestedLaw"
    law = textwrap.indent(sug.law_text(), "    ")
    params = []
    for i, t in enumerate(sug.terms):
        lo, hi = _bounds(t)
        params.append((_param_name(t, i), t, lo, hi))
    sites = sorted({t.feature.site for t in sug.terms})
    head = (f'"""Suggested by shoulder-analyze suggest ({sug.family}): a sparse law fitted to the residual\n'
            f'generalised force, held-out gain {100 * sug.heldout_gain:.1f} % ({sug.improved_folds} of {sug.informative_folds} folds),\n'
            f'in-sample explained fraction {100 * sug.explained_fraction:.1f} %.\n\n'
            + (textwrap.fill(f"WARNING: {sug.warning}.", 100) + "\n\n" if sug.warning else "") +
            f'{sug.convention}:\n{law}\n\n'
            f'q, v, u: the site\'s angle or position, its rate and the torque it transmits. Each coefficient\n'
            f'is a fit parameter (default the proposed value, neutral 0, bounds symmetric about 0).\n"""\n')
    if sug.family == "shoulder":
        lines = [head, "import numpy as np", "", "from shoulder_ros.model.effects import Effect, ParamSpec", "",
                 f"RATIO = 9.0  # motor turns per joint turn (shoulder_ros.model.kinematics.MOTOR_TO_PULLEY)", "", "",
                 f"class {cls}(Effect):", f"    name = {name!r}",
                 f"    signature = {('residual ~ ' + '; '.join(t.feature.name for t in sug.terms))!r}",
                 "    reveal = 'the recording it was suggested from'", "    has_torque = True", "",
                 "    def param_specs(self, robot):", "        return ("]
        for pn, t, lo, hi in params:
            lines.append(f"            ParamSpec({pn!r}, {t.coef!r}, {lo!r}, {hi!r}, {t.unit!r}, neutral=0.0),")
        lines += ["        )", "", "    def generalized_torque(self, t_s, signals, values):",
                  "        er, el = signals['motor_right/effort'], signals['motor_left/effort']",
                  "        site = {",
                  "            'motor_right': (signals['motor_right/position'], signals['motor_right/velocity'], er),",
                  "            'motor_left': (signals['motor_left/position'], signals['motor_left/velocity'], el),",
                  "            'shoulder_pitch': (signals['shoulder_pitch/position'], signals['shoulder_pitch/velocity'], RATIO * (er + el)),",
                  "            'shoulder_yaw': (signals['shoulder_yaw/position'], signals['shoulder_yaw/velocity'], RATIO * (er - el)),",
                  "        }",
                  "        tau = {'shoulder_pitch': 0.0, 'shoulder_yaw': 0.0, 'motor_right': 0.0, 'motor_left': 0.0}"]
        for pn, t, _lo, _hi in params:
            for s in (MOTORS if t.feature.site == "motors" else (t.feature.site,)):
                lines.append(f"        q, v, u = site[{s!r}]")
                lines.append(f"        tau[{s!r}] += values[{pn!r}] * float({t.feature.expr()})")
        lines += ["        return (tau['shoulder_pitch'], tau['shoulder_yaw'], tau['motor_right'], tau['motor_left'])", ""]
        return "\n".join(lines)
    # single axis
    force_terms = [(pn, t) for pn, t, _, _ in params if t.feature.kind != "command"]
    cmd = [(pn, t) for pn, t, _, _ in params if t.feature.kind == "command"]
    lines = [head, "import numpy as np", "", "from shoulder_ros.analysis.family import EffectInfo, ParamSpec",
             "from shoulder_ros.analysis.single_axis import AxisEffect", "", "",
             f"class {cls}(AxisEffect):", "    info = EffectInfo(", f"        {name!r},", "        ("]
    for pn, t, lo, hi in params:
        lines.append(f"            ParamSpec({pn!r}, {t.coef!r}, {lo!r}, {hi!r}, {t.unit!r}, neutral=0.0),")
    lines += ["        ),", f"        signature={('residual ~ ' + '; '.join(t.feature.name for t in sug.terms))!r},",
              "        reveal='the recording it was suggested from', builtin=False)", "",
              "    def force(self, q, v, p, **kw):", "        q = np.asarray(q, dtype=float)",
              "        v = np.asarray(v, dtype=float)", "        u = np.zeros_like(q)", "        f = np.zeros_like(q)"]
    for pn, t in force_terms:
        if "ve" in _EXPR[t.feature.kind]:  # the family's smoothing speed for simulation, if larger
            lines.append(f"        ve = max({float(t.feature.ve)!r}, float(kw.get('v_eps', 0.0) or 0.0))")
        lines.append(f"        f = f + p[{pn!r}] * ({t.feature.expr(ve_symbol=True)})")
    lines.append("        return f")
    if cmd:
        pn = cmd[0][0]
        lines += ["", "    def input_gain(self, p):",
                  "        # residual c F: the axis receives (1 - c) x the recorded force",
                  f"        return 1.0 - p[{pn!r}]"]
    lines.append("")
    return "\n".join(lines)


def write_effect(sug: Suggestion, path: str, name: str = "suggested_law") -> str:
    """Write :func:`effect_source` to ``path``; returns the path."""
    from pathlib import Path

    Path(path).write_text(effect_source(sug, name), encoding="utf-8")
    return str(path)


# ============================================================================ command line ==
def print_suggestion(sug: Suggestion) -> None:
    """The law and its scores, for the terminal."""
    print(f"suggest: {sug.verdict}")
    print(f"  {sug.family}, {sug.n_samples} scored samples; residual: {sug.convention}")
    if sug.terms:
        for line in sug.law_text().splitlines():
            print(f"  {line}")
        print(f"  explained fraction {100 * sug.explained_fraction:.1f} % in sample, held-out gain "
              f"{100 * sug.heldout_gain:.1f} % ({sug.improved_folds} of {sug.informative_folds} informative time folds of "
              f"{sug.folds} improved, "
              f"sign test p {sug.sign_p:.3g})")
        for t in sug.terms:
            print(f"    {t.feature.name:36s} {t.coef:+.5g} {t.unit} (+-{t.se:.2g}), alone explains "
                  f"{100 * t.explained:.1f} %")
    for ch in sug.residual_rms:
        fl = sug.noise_floor.get(ch)
        rr, tr = sug.floor_ratio_after.get(ch), sug.typical_ratio_after.get(ch)
        print(f"  {ch}: residual RMS {sug.residual_rms[ch]:.4g} -> {sug.residual_rms_after[ch]:.4g}"
              + (f" (noise floor estimate {fl:.3g}" if fl else "")
              + (f"; left {rr:.3g} x the floor, typical {TYPICAL_WINDOW_S:g} s window {tr:.3g} x" if fl and rr is not None
                 else "") + (")" if fl else ""))
        me, mf = sug.method_error_rms.get(ch), sug.method_floor.get(ch)
        if me is not None and mf:
            print(f"    method floor {mf:.3g} (the model's own twin leaves {me:.3g} RMS with this method"
                  + (f", {me / fl:.3g} x the noise floor" if fl else "") + "; subtracted: the figures above are beyond it)")
    if sug.warning:
        print(f"  WARNING: {sug.warning}")
    for n in sug.notes:
        print(f"  note: {n}")


def run_cli(args: Any, setup: Callable[[Any], tuple], write_json: Callable[[str | None, dict], None]) -> int:
    """``shoulder-analyze suggest``: ``setup(args)`` gives (family, recording, mode) as for the other
    subcommands; prints the law, writes ``--json`` and, with ``-o FILE.py``, the user effect."""
    fam, rec, _mode = setup(args)
    prog = None if getattr(args, "quiet", False) else (lambda m: print(m, file=__import__("sys").stderr))
    sug = suggest(fam, rec, fit_base=bool(args.fit), max_terms=args.max_terms, min_gain=args.min_gain,
                  stride=args.stride, progress=prog)
    print_suggestion(sug)
    out = sug.as_dict()
    if args.out:
        if sug.terms:
            write_effect(sug, args.out, args.name)
            out["effect_file"] = str(args.out)
            print(f"user effect {args.name!r} written to {args.out}; fit it with: shoulder-analyze improve "
                  f"{args.data} --model {args.model}{' --fit' if args.fit else ''} --effect {args.out}")
        else:
            print(f"no effect file written ({args.out}): nothing significant to propose")
    write_json(args.json, out)
    return 0
