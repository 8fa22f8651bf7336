"""The shoulder model family (``model: shoulder``): the 2-DOF cable-driven plant of
:mod:`shoulder_ros.model` as a :class:`shoulder_ros.analysis.family.ModelFamily`.

Channels (rosbag2 contract, DESIGN.md section 2):

- input ``motor_driver/applied/motor_{right,left}/effort`` (N m, zero-order held);
- outputs ``joint_states/{shoulder_pitch,shoulder_yaw,motor_right,motor_left}/position`` (rad) and
  ``joint_states/motor_{right,left}/effort`` (K_t x measured current, N m).

Modes:

- ``short_horizon`` (default): the state is re-set from the measurements every ``horizon_s``
  (link angles and rates; rates from a Savitzky-Golay first derivative of the measured positions,
  ``SG_WINDOW_S`` (41 ms) of samples, polynomial order 5; a flexible model gets
  :meth:`Plant.state_from_bodies` with the measured motor angles; a drive model gets the measured,
  smoothed current and the PI integrator that holds it). All windows run in ONE
  ``Plant.simulate`` call with ``reset_index``/``reset_states``. The rates are then re-estimated
  per window from the window's own measurements (:meth:`ShoulderFamily._rate_slopes`:
  dv t + c t^2 fitted to the link-position error, dv t applied as a rigid-body shift): the
  Savitzky-Golay rate is biased in fast moves and its drift dv t dominated the residual of short
  recordings (8 s of nominal data read as "missing: bearing_friction"). Where a velocity-dependent
  torque makes the motion depend on the rate otherwise than by that shift (a 10 ms probe
  simulation tells), the window is simulated again from the fitted rate and the fit repeated
  (:meth:`ShoulderFamily._resimulate_nonlinear_windows`, option ``rate_resimulate``). For speed at most
  ``max_scored_s`` seconds of windows (evenly spread over the record) are simulated and scored;
  the others are NaN (the engine does not score them).
- ``free_run``: one simulation from the measured initial state.
- ``inverse_dynamics``: rigid models only. The motor torques the rigid model needs for the measured
  link motion (positions low-passed, zero-phase Butterworth ``id_motion_filter_hz``, by default twice
  ``id_filter_hz``, order 4; rates and accelerations by central differences), solved per sample from
  the plant's derivative (qdd = a(x) + B(x) tau), low-passed at ``id_filter_hz`` and compared with the
  applied torque passed through the same two filters (its kernel's support beside the record's
  solved ends not scored). A flexible or
  drive-model candidate raises ValueError in this mode (the motor angle is not a function of the
  link angle there), which the diagnosis reports as a failed candidate.

Motor effort channels are compared after the same zero-phase low-pass (``effort_filter_hz``) on
target and prediction (parallel filtering): the current-sensor noise would otherwise dominate the
residual and hide effects that show in the positions.

``sensor_delay`` (and the robot's ``sensors.latency_s``): a measurement delay d is applied as an
input delay (the plant is driven by u(t - d) from the re-set state measured at t_k, which is the
true state at t_k - d), equivalent to delaying every output and exact across the re-sets. Other
output-side user effects transform the predicted true signals (``Effect.transform_outputs``, through
:func:`shoulder_ros.model.effects.outputs.apply_output_transforms`, as the recording's devices do), with
the re-set windows and the measured signals in their context.

Candidate starting values (``library()``) override the model defaults where those are degenerate or
equal to the DESIGN value (see ``CANDIDATE_DEFAULTS``); secondary parameters the test excitation
cannot separate are held fixed (``CANDIDATE_FIXED``).
"""
from __future__ import annotations

import copy
import functools
import math
from dataclasses import replace
from typing import Any, Mapping

import numpy as np
from scipy.signal import butter, filtfilt, savgol_coeffs, savgol_filter

from shoulder_ros.analysis.data_check import _runs, unscored_mask
from shoulder_ros.analysis.family import MODES, AxisSignals, ClueSignals, EffectInfo, EffectValues, Recording
from shoulder_ros.analysis.single_axis import dilate_mask, filter_support_samples
from shoulder_ros.io.bag_io import STAMP_GAP_PERIODS
from shoulder_ros.model import ModelConfig, Plant, load_model, model_from_dict
from shoulder_ros.model import layout as L
from shoulder_ros.model.kinematics import MOTOR_TO_PULLEY
from shoulder_ros.model.effects.outputs import OutputContext, apply_output_transforms, output_transforms

__all__ = ["ShoulderFamily", "CANDIDATE_DEFAULTS", "CANDIDATE_FIXED",
           "JOINTS", "position_channel", "effort_channel", "input_channel"]

JOINTS = ("shoulder_pitch", "shoulder_yaw", "motor_right", "motor_left")
MOTORS = ("motor_right", "motor_left")
SG_WINDOW_S = 0.041  # Savitzky-Golay rate window (s): 41 samples at 1 kHz
# re-set rates re-estimated through the simulation (ShoulderFamily._resimulate_nonlinear_windows): the
# probe's length (s) and the change of a window's positions (RMS, in link quantum sigmas) from which a
# window is simulated again (RESIM_FULL) or below which it is not (RESIM_NONE); blended in between
RESIM_PROBE_S = 0.01
RESIM_NONE, RESIM_FULL = 0.1, 0.2


def sg_window(dt: float, n: int) -> int:
    """Odd Savitzky-Golay window of about ``SG_WINDOW_S`` at sample period ``dt`` (at least 7
    samples for the order-5 fit, at most the record)."""
    w = max(7, int(round(SG_WINDOW_S / dt)) if dt > 0 else 7)
    w = min(w, n - (1 - n % 2))
    return w if w % 2 else w - 1

# starting values of candidates (inside the bounds, non-degenerate, not the DESIGN "truth")
CANDIDATE_DEFAULTS: dict[str, dict[str, float]] = {
    "payload": {"payload_kg": 0.5},
    "cable_compliance": {"axial_stiffness_n": 1.0e5},
    "spring_initial_tension": {"initial_tension_n": 5.0},
    "motor_friction": {"coulomb_friction_nm": 0.005},
    "bearing_friction": {"coefficient": 0.01},
    "sensor_delay": {"delay_s": 1.0e-3},
    "transmission_loss": {"loss_scale": 10.0},
    "motor_electrical": {"bus_voltage_v": 6.0},
    "cable_stiffness_nonlinear": {"friction_coefficient": 0.1},
    "cable_slack": {"pretension_n": 100.0},
}
# parameters held at their value in a fit (not separable by the shipped experiments, or known)
CANDIDATE_FIXED: dict[str, tuple[str, ...]] = {
    "motor_friction": ("viscous_friction_nm_s_per_rad",),
    "motor_electrical": ("current_kp_v_per_a",),
}

_DEFAULT_OPTIONS = {"max_scored_s": 15.0, "effort_filter_hz": 20.0, "id_filter_hz": 20.0, "id_motion_filter_hz": None,
                    "edge_s": 0.05,
                    "rate_fit_s": 1.0, "rate_fit_quadratic": True, "rate_resimulate": 1}


def _bridge(x: np.ndarray, hole: np.ndarray | None) -> np.ndarray:
    """``x`` with the rows of ``hole`` replaced by the line between the nearest rows outside
    (``np.interp``; the ends held); ``x`` itself when there is no hole."""
    if hole is None or not hole.any() or hole.all():
        return x
    k = np.arange(len(x))
    out = np.array(x, dtype=float)
    out[hole] = np.interp(k[hole], k[~hole], out[~hole])
    return out


def _long_runs(mask: np.ndarray, longer_than: int) -> np.ndarray:
    """The runs of ``mask`` (consecutive True rows) longer than ``longer_than`` rows; the rest False."""
    out = np.zeros(len(mask), dtype=bool)
    for a, b in _runs(mask):
        if b - a > longer_than:
            out[a:b] = True
    return out


def _second_difference_spread(e: np.ndarray) -> float:
    """Robust spread (median absolute deviation) of the second differences of the finite samples
    of ``e``: small when ``e`` is the sensor's noise alone, larger when it still carries a
    set-point's steps (how the drive's current alignment is decided); 0 for fewer than 3."""
    d2 = np.diff(e[np.isfinite(e)], 2)
    return float(np.median(np.abs(d2 - np.median(d2)))) if len(d2) else 0.0


@functools.lru_cache(maxsize=32)
def _butter4(wn: float) -> tuple[np.ndarray, np.ndarray]:
    """Order-4 Butterworth low-pass coefficients (normalised cut-off ``wn``), designed once."""
    return butter(4, wn)


def position_channel(joint: str) -> str:
    return f"joint_states/{joint}/position"


def effort_channel(motor: str) -> str:
    return f"joint_states/{motor}/effort"


def input_channel(motor: str) -> str:
    return f"motor_driver/applied/{motor}/effort"


class _Cache:
    """Per-recording derived signals shared by copies of a family (keyed by recording identity).

    ``get``/``put``: the recording's derived signals (a few per recording and mode). ``memo_get``/
    ``memo_put``: items that also depend on the parameter vector (the windows' re-set states),
    many per recording, kept apart (at most ``MEMO_SIZE``, oldest first out) so that they never
    evict the derived signals."""

    MEMO_SIZE = 64

    def __init__(self) -> None:
        self.items: list[tuple[Recording, tuple, Any]] = []
        self.memo: dict[tuple, tuple[Recording, Any]] = {}

    def get(self, rec: Recording, key: tuple) -> Any:
        for r, k, v in self.items:
            if r is rec and k == key:
                return v
        return None

    def put(self, rec: Recording, key: tuple, value: Any) -> Any:
        self.items.append((rec, key, value))
        del self.items[:-32]
        return value

    def memo_get(self, rec: Recording, key: tuple) -> Any:
        hit = self.memo.get((id(rec),) + key)
        return hit[1] if hit is not None and hit[0] is rec else None

    def memo_put(self, rec: Recording, key: tuple, value: Any) -> Any:
        self.memo[(id(rec),) + key] = (rec, value)
        while len(self.memo) > self.MEMO_SIZE:
            del self.memo[next(iter(self.memo))]
        return value


class ShoulderFamily:
    """ModelFamily of the shoulder plant (see the module docstring)."""

    kind = "shoulder"
    default_mode = "short_horizon"

    def __init__(self, cfg: ModelConfig | str, options: Mapping[str, Any] | None = None,
                 _cache: _Cache | None = None) -> None:
        self.cfg = load_model(cfg) if isinstance(cfg, str) else cfg
        self.options = {**_DEFAULT_OPTIONS, **dict(options or {})}
        self._cache = _cache or _Cache()
        self._plant: Plant | None = None

    # -- construction ---------------------------------------------------------------------------
    @classmethod
    def from_config(cls, cfg: Mapping[str, Any]) -> "ShoulderFamily":
        """From a model YAML mapping (``options:`` optional, the rest as in ``model_from_dict``)."""
        d = dict(cfg)
        options = d.pop("options", None)
        eff = d.get("effects")
        if isinstance(eff, (list, tuple)):
            d["effects"] = {n: {} for n in eff}
        return cls(model_from_dict(d, str(d.get("name", "<config>"))), options)

    @property
    def plant(self) -> Plant:
        if self._plant is None:
            self._plant = Plant(self.cfg)
        return self._plant

    @property
    def local_misfit_expected(self) -> bool:
        """Whether a perfect model may leave a few windows far above the floor (diagnose's
        unexplained rule: with True a residual whose typical window is within 1.5x the floor is
        excused at any RMS). Not with the re-set rates re-estimated through the simulation
        (``rate_resimulate``, default): the true model's residual over 32 realistic PD-move
        recordings with motor Coulomb friction 0.001-0.01 N m (seeds 50-57) fell from 2.2-5.0x the
        floor (a few windows whose straight-line rate correction near zero motor speed was wrong)
        to 0.87-2.3x, and perfect payload, bearing-friction, delay and directional-friction models
        read 1.1-1.9x, so the excuse only hid real misfits (a 0.001 N m Coulomb friction, not
        passing the held-out test, read "no significant missing effect" at 6-9x in RMS). With
        ``rate_resimulate`` 0 the windows can be far off and the excuse stays."""
        return not int(self.options.get("rate_resimulate", 1))

    # -- ModelFamily ----------------------------------------------------------------------------
    def effects(self) -> EffectValues:
        return copy.deepcopy(self.cfg.effects)

    def library(self) -> Mapping[str, EffectInfo]:
        out = {}
        robot = self.cfg.robot
        for name, eff in self.cfg.library.items():
            specs = []
            over = CANDIDATE_DEFAULTS.get(name, {})
            fixed = CANDIDATE_FIXED.get(name, ())
            for s in eff.param_specs(robot):
                if s.name in over:
                    s = replace(s, default=float(np.clip(over[s.name], s.lower, s.upper)))
                if s.name in fixed:
                    s = replace(s, fit=False)
                specs.append(s)
            out[name] = EffectInfo(name, tuple(specs), tuple(eff.requires), eff.signature, eff.reveal,
                                   bool(getattr(eff, "builtin", False)))
        return out

    def with_effects(self, effects: EffectValues) -> "ShoulderFamily":
        try:
            cfg = self.cfg.with_effects(effects)
        except ValueError as exc:
            raise ValueError(str(exc)) from exc
        return ShoulderFamily(cfg, self.options, self._cache)

    def modes(self) -> tuple[str, ...]:
        """Residual modes this model supports: inverse dynamics only for a rigid model with an ideal
        drive and no user torque effect (the condition ``_inverse_dynamics`` enforces)."""
        if (self.cfg.flexible or self.cfg.electrical
                or any(self.cfg.library[e].has_torque for e in self.cfg.effects)):
            return tuple(m for m in MODES if m != "inverse_dynamics")
        return MODES

    def input_channels(self, rec: Recording) -> list[str]:
        return [input_channel(m) for m in MOTORS]

    def output_channels(self, rec: Recording, mode: str) -> list[str]:
        hit = self._cache.get(rec, ("outputs", mode))
        if hit is not None:
            return list(hit)
        if mode == "inverse_dynamics":
            ch = [input_channel(m) for m in MOTORS]
        else:
            ch = [position_channel(j) for j in JOINTS] + [effort_channel(m) for m in MOTORS]
        out = [c for c in ch if c in rec.channels and np.isfinite(rec.channels[c]).any()]
        return list(self._cache.put(rec, ("outputs", mode), out))

    # -- measured quantities (cached) -------------------------------------------------------------
    def _meas(self, rec: Recording) -> dict[str, np.ndarray]:
        hit = self._cache.get(rec, ("meas",))
        if hit is not None:
            return hit
        dt = rec.dt
        ch = rec.channels
        u = np.column_stack([np.asarray(ch[input_channel(m)], float) for m in MOTORS])
        have_link = all(position_channel(j) in ch and np.isfinite(ch[position_channel(j)]).all()
                        for j in JOINTS[:2])
        mr = np.asarray(ch[position_channel("motor_right")], float)
        ml = np.asarray(ch[position_channel("motor_left")], float)
        if have_link:
            p = np.asarray(ch[position_channel("shoulder_pitch")], float)
            y = np.asarray(ch[position_channel("shoulder_yaw")], float)
        else:
            p, y = (mr + ml) / 18.0, (mr - ml) / 18.0
        w = sg_window(dt, len(p))
        dp = savgol_filter(p, w, 5, deriv=1, delta=dt)
        dy = savgol_filter(y, w, 5, deriv=1, delta=dt)
        kt = self.cfg.robot.motor.torque_constant_nm_per_a
        cur = None
        if all(effort_channel(m) in ch for m in MOTORS):
            e = np.column_stack([np.asarray(ch[effort_channel(m)], float) for m in MOTORS])
            cur = savgol_filter(e / kt, min(11, w), 2, axis=0)
        out = {"u": u, "p": p, "y": y, "dp": dp, "dy": dy, "mr": mr, "ml": ml, "cur": cur,
               "have_link": np.array(have_link)}
        return self._cache.put(rec, ("meas",), out)

    def _windows(self, rec: Recording, mode: str, horizon_s: float) -> tuple[np.ndarray, np.ndarray]:
        """(sample indices simulated, positions of the window starts in that index array)."""
        key = ("win", mode, round(horizon_s, 9), float(self.options["max_scored_s"]))
        hit = self._cache.get(rec, key)
        if hit is not None:
            return hit
        n = len(rec)
        if mode == "free_run":
            res = (np.arange(n), np.array([0]))
        else:
            h = max(2, int(round(horizon_s / rec.dt)))
            starts = np.arange(0, n, h)
            cap = max(1, int(float(self.options["max_scored_s"]) / (h * rec.dt)))
            if len(starts) > cap:
                starts = starts[np.unique(np.round(np.linspace(0, len(starts) - 1, cap)).astype(int))]
            ends = np.minimum(starts + h, n)
            hole = unscored_mask(rec)
            if hole is not None:
                # a window re-set from interpolated measurements (a re-set row in a hole, or within
                # half the Savitzky-Golay rate window of a stall: a hole of more than
                # STAMP_GAP_PERIODS rows) starts at the first clean row instead; the rows it skips
                # are not simulated (NaN: not scored). A short skip (a few rows, ~1,000 of them in
                # a loaded live bag) bends the rate fit by less than the encoders' quantum does
                # (see inverse dynamics below), so only its own rows are avoided.
                half = sg_window(rec.dt, n) // 2
                near = hole | (np.convolve(_long_runs(hole, int(STAMP_GAP_PERIODS)).astype(float),
                                           np.ones(2 * half + 1), mode="same") > 0)
                clean = np.flatnonzero(~near)
                nxt = np.searchsorted(clean, starts)
                shifted = np.where(nxt < len(clean), clean[np.minimum(nxt, len(clean) - 1)], n)
                starts = np.where(near[starts], shifted, starts)
                keep = starts < ends - 1
                starts, ends = starts[keep], ends[keep]
            idx = [np.arange(s, e) for s, e in zip(starts, ends)]
            pos = np.cumsum([0] + [len(i) for i in idx[:-1]])
            res = (np.concatenate(idx), np.asarray(pos, dtype=np.int64))
        return self._cache.put(rec, key, res)

    def _id_motion_hz(self) -> float:
        """Cut-off (Hz) of the measured motion's low-pass in inverse dynamics: ``id_motion_filter_hz``
        (at least ``id_filter_hz``), by default twice ``id_filter_hz``."""
        fc = float(self.options["id_filter_hz"])
        given = self.options.get("id_motion_filter_hz")
        return max(fc, float(given)) if given else 2.0 * fc

    def _delay_s(self) -> float:
        d = float(self.cfg.robot.sensors.latency_s)
        if "sensor_delay" in self.cfg.effects:
            d += float(self.cfg.effects["sensor_delay"]["delay_s"])
        return d

    def _state_at(self, m: dict, k: int) -> np.ndarray:
        plant = self.plant
        p, y, dp, dy = float(m["p"][k]), float(m["y"][k]), float(m["dp"][k]), float(m["dy"][k])
        if plant.flexible:
            x = plant.state_from_bodies(p, y, dp, dy, motor_rad=[float(m["mr"][k]), float(m["ml"][k])])
        else:
            x = plant.rest_state(p, y, dp, dy)
        if self.cfg.electrical and m["cur"] is not None:
            P = plant.P
            ii = L.X_I_FLEX if plant.flexible else L.X_I_RIGID
            iz = L.X_Z_FLEX if plant.flexible else L.X_Z_RIGID
            i = m["cur"][k]
            i_ref = np.clip(m["u"][k] / P[L.KT], -P[L.IMAX], P[L.IMAX])
            omega = np.array([MOTOR_TO_PULLEY * (dp + dy), MOTOR_TO_PULLEY * (dp - dy)])
            x[ii:ii + 2] = i
            if P[L.KII] > 0:
                v = np.clip(P[L.RES] * i + P[L.KE] * omega, -P[L.VBUS], P[L.VBUS])
                x[iz:iz + 2] = (v - P[L.KPI] * (i_ref - i)) / P[L.KII]
        return x

    def _lowpass(self, rec: Recording, x: np.ndarray, fc: float, axis: int = 0) -> np.ndarray:
        b, a = _butter4(min(fc / (0.5 / rec.dt), 0.99))
        return filtfilt(b, a, x, axis=axis)

    def targets(self, rec: Recording, mode: str) -> dict[str, np.ndarray]:
        """Scored measurements: positions raw, motor efforts and (inverse dynamics) applied torques
        low-passed like the prediction (parallel filtering)."""
        key = ("targets", mode, float(self.options["effort_filter_hz"]), float(self.options["id_filter_hz"]),
               self._id_motion_hz())
        hit = self._cache.get(rec, key)
        if hit is not None:
            return hit
        out = {}
        # measurement rows the bag reader interpolated (data_check.unscored_mask): not scored
        # (identify.targets_of); here the measured - applied departure is bridged across them, so
        # the low-pass does not spread the interpolated current (a line between the currents at
        # the hole's ends, across the input's steps inside it) into the scored neighbours
        hole = unscored_mask(rec)
        for c in self.output_channels(rec, mode):
            v = np.asarray(rec.channels[c], float)
            if c.endswith("/effort") and mode == "inverse_dynamics":
                # the applied torque is held over each period and the motion's (zero-phase) second
                # difference at t_k weighs the periods before and after t_k equally: the torque the
                # measured motion answers at t_k is the mean of the set-points held either side of it
                # (a perfect model otherwise leaves -dt/2 d(LP u)/dt, 24-25x the floor where the
                # command switches at its limits: helper-25's twin in analysis/suggest.py)
                # The prediction is the torque of the motion low-passed at id_motion_filter_hz, low-passed
                # again at id_filter_hz: its part linear in the torque (inertia, damping) has passed both
                # filters, so the target does too (parallel filtering). Filtered once, the complete
                # nominal model read 35-39x its floor on the 8 s identification recording (seeds 3, 4:
                # 0.0177/0.0192 N m, 96 % of its power the once-versus-twice mismatch; helper-34).
                fc = float(self.options["id_filter_hz"])
                mid = np.concatenate([v[:1], 0.5 * (v[1:] + v[:-1])])
                v = self._lowpass(rec, self._lowpass(rec, mid, self._id_motion_hz()), fc)
            elif c.endswith("/effort"):  # applied + low-passed (measured - applied)
                ua = self._effort_baseline(rec)[:, MOTORS.index(c.split("/")[1])]
                d = _bridge(v - ua, hole)
                v = ua + self._lowpass(rec, d, float(self.options["effort_filter_hz"]))
            out[c] = v
        return self._cache.put(rec, key, out)

    # -- prediction -------------------------------------------------------------------------------
    def predict(self, rec: Recording, mode: str, horizon_s: float = 0.2) -> dict[str, np.ndarray]:
        if mode not in MODES:
            raise ValueError(f"unknown mode {mode!r}; known: {MODES}")
        if mode == "inverse_dynamics":
            return self._inverse_dynamics(rec)
        m = self._meas(rec)
        idx, starts = self._windows(rec, mode, horizon_s)
        u = m["u"]
        d = self._delay_s()
        if d > 0:
            tt = rec.t
            u = np.column_stack([np.interp(tt - d, tt, u[:, j], left=u[0, j]) for j in range(2)])
        X = self._reset_states(rec, m, idx, starts, (mode, round(horizon_s, 9)))
        out, sig = self._simulate_windows(rec, m, idx, starts, X, u, d, mode)
        if mode == "short_horizon":
            dv = self._rate_slopes(rec, m, out, idx, starts)
            if dv is not None and bool(self.options.get("rate_resimulate", 1)):
                # the windows whose motion does not shift rigidly with the re-set rate are simulated
                # again from the fitted rates (``rate_resimulate`` Gauss-Newton steps; 0: none)
                out, dv = self._resimulate_nonlinear_windows(rec, m, idx, starts, u, d, mode, out, sig, dv)
            if dv is not None:
                self._apply_rate_shift(out, idx, starts, dv, rec.dt)
        # parallel filtering of the effort prediction's departure from the applied torque, window
        # by window (zero-phase, like the target)
        fc = float(self.options["effort_filter_hz"])
        bounds = np.append(starts, len(idx))
        lens = np.diff(bounds)
        sensed = self._effort_baseline(rec)
        for j, mo in enumerate(MOTORS):
            c = effort_channel(mo)
            if c not in out:
                continue
            ua = sensed[idx, j]
            dev = out[c][idx] - ua
            filt = dev.copy()
            for ln in np.unique(lens[lens > 30]):  # windows of one length filtered in one call
                sel = np.nonzero(lens == ln)[0]
                rows = bounds[sel][:, None] + np.arange(ln)[None, :]
                filt[rows] = self._lowpass(rec, dev[rows], fc, axis=1)
            out[c][idx] = ua + filt
        return out

    def _simulate_windows(self, rec: Recording, m: dict, idx: np.ndarray, starts: np.ndarray, X: np.ndarray,
                          u: np.ndarray, d: float, mode: str, channels: list[str] | None = None
                          ) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
        """(the predicted output channels, full length, NaN off the simulated samples ``idx``; the
        true signals on ``idx``) of one ``Plant.simulate`` call over the windows re-set to ``X``
        (rows: the windows at ``starts``), driven by the (delayed) input ``u``; efforts before the
        parallel filter. ``channels``: only these (default: every output channel of ``mode``)."""
        n = len(rec)
        dt = rec.dt
        tsim = np.arange(len(idx)) * dt
        res = self.plant.simulate(tsim, u[idx], X[0], reset_index=starts[1:], reset_states=X[1:])
        sig = res.signals
        transforms = output_transforms(self.cfg)
        if transforms:  # the same application as the recording's devices (effects.outputs)
            sig = apply_output_transforms(transforms, rec.t[idx], sig,
                                          OutputContext(np.asarray(starts, dtype=np.int64),
                                                        self._measured_signals(rec, m, idx)))
        kt = self.cfg.robot.motor.torque_constant_nm_per_a
        out = {}
        for c in (self.output_channels(rec, mode) if channels is None else channels):
            full = np.full(n, np.nan)
            joint = c.split("/")[1]
            if c.endswith("/position"):
                full[idx] = sig[f"{joint}/position"]
            elif self.cfg.electrical:
                full[idx] = kt * sig[f"{joint}/current"]  # a state: sampled before the new set-point acts
            else:
                # ideal current-mode drive: the current follows the set-point within the period, so the
                # current sensed at t_k is the one of the set-point held over [t_k-1, t_k); a
                # measurement delay d delays this sampled current like every other output
                # (SensorModel: linear interpolation at t_k - d), not only the positions
                full[idx] = self._sensed_setpoint(rec, d)[idx, MOTORS.index(joint)]
            out[c] = full
        return out, res.signals

    def _resimulate_nonlinear_windows(self, rec: Recording, m: dict, idx: np.ndarray, starts: np.ndarray,
                                      u: np.ndarray, d: float, mode: str, out: dict[str, np.ndarray],
                                      sig: dict[str, np.ndarray], dv: tuple[np.ndarray, np.ndarray]
                                      ) -> tuple[dict[str, np.ndarray], tuple[np.ndarray, np.ndarray]]:
        """The re-set rates re-estimated through the simulation where the model's motion does not shift
        rigidly with them: (the predicted channels before the rate shift, the per-window rate shift dv).

        The shift dv t that :meth:`_rate_slopes`' fit adds is what a rate error does to a model whose
        motion shifts rigidly with its initial rate (no torque depends on the rate). A
        velocity-dependent torque breaks that, and a sharp one badly: a motor Coulomb friction (tanh at 0.05 rad/s of motor speed,
        0.006 rad/s of link rate) re-set near standstill from a Savitzky-Golay rate whose error is
        ~0.01 rad/s (the 16-bit link quantum through the 41-sample derivative) pushes the whole window
        the way of the rate's noise, which no shift undoes (nominal + 0.0025 N m motor Coulomb, seed
        52: the true model read 3.2x its position floor; with the true rates 1.16x). So each window is
        probed: simulated for ``RESIM_PROBE_S`` from the re-set rates plus dv, its link rates at the
        end compared with the first simulation's plus dv; the difference over the probe, an
        acceleration Delta a, would change the window's positions by RMS Delta a h^2 / (2 sqrt 5)
        over its h seconds. Where that is at least ``RESIM_FULL`` x the link position quantum's
        sigma (q / sqrt 12) the window is simulated again from the shifted rates and dv fitted again
        on it (a Gauss-Newton step of the rate fit); below ``RESIM_NONE`` x the first simulation is
        kept (skipping a change of RMS 0.1 sigma adds 1 % to that window's floor variance), and in
        between the two are blended linearly (the prediction stays continuous in the parameters,
        which the fits' finite differences need). Where no torque depends on the rate every window
        falls below and the prediction is the first one; the nominal model's few (rate products
        in fast moves) move its residual by a few per cent of the floor."""
        dt = rec.dt
        nw = len(idx)
        lens = np.diff(np.append(starts, nw))
        m2 = self._rates_shifted(m, idx, starts, dv)
        X2 = np.array([self._state_at(m2, int(idx[s])) for s in starts])
        k = np.minimum(max(2, int(round(RESIM_PROBE_S / dt)) + 1), lens)  # probe samples per window
        ok = np.flatnonzero(k >= 2)
        if not len(ok):
            return out, dv
        pk = k[ok]
        pstart = np.concatenate([[0], np.cumsum(pk)[:-1]]).astype(np.int64)
        prow = np.concatenate([starts[w] + np.arange(kk) for w, kk in zip(ok, pk)])  # positions in idx
        probe = self.plant.simulate(np.arange(len(prow)) * dt, u[idx[prow]], X2[ok[0]],
                                    reset_index=pstart[1:], reset_states=X2[ok[1:]]).signals
        last_p, last_1 = pstart + pk - 1, starts[ok] + pk - 1
        dacc = np.zeros(len(starts))
        for name, dvj in (("shoulder_pitch/velocity", dv[0]), ("shoulder_yaw/velocity", dv[1])):
            diff = probe[name][last_p] - sig[name][last_1] - dvj[ok]
            dacc[ok] = np.maximum(dacc[ok], np.abs(diff) / ((pk - 1) * dt))
        h = lens * dt
        r = dacc * h**2 / (2.0 * math.sqrt(5.0)) / self._link_position_sigma(rec)
        w = np.clip((r - RESIM_NONE) / (RESIM_FULL - RESIM_NONE), 0.0, 1.0)
        sel = np.flatnonzero(w > 0)
        if not len(sel):
            return out, dv
        slen = lens[sel]
        sstart = np.concatenate([[0], np.cumsum(slen)[:-1]]).astype(np.int64)
        srow = np.concatenate([starts[j] + np.arange(ln) for j, ln in zip(sel, slen)])
        # the second simulation's channels: the positions, and the efforts where they are a state
        # (a simulated drive); an ideal drive's effort is the sensed set-point, the same in both
        redo = [c for c in out if c.endswith("/position") or self.cfg.electrical]
        rows = idx[srow]
        dv2 = dv
        for it in range(max(1, int(self.options.get("rate_resimulate", 1)))):
            if it:  # a further Gauss-Newton step from the last fit, on the same windows
                m2 = self._rates_shifted(m2, idx, starts, dv2)
                Xs = np.array([self._state_at(m2, int(idx[starts[j]])) for j in sel])
            else:
                Xs = X2[sel]
            sub, _ = self._simulate_windows(rec, m2, rows, sstart, Xs, u, d, mode, redo)
            out2 = dict(out)
            for c in redo:
                out2[c] = out[c].copy()
                out2[c][rows] = sub[c][rows]
            dv2 = self._rate_slopes(rec, m, out2, idx, starts)
            if dv2 is None:
                return out, dv
        # (1 - w) (out + dv t) + w (out2 + dv2 t) = [(1 - w) out + w out2] + [(1 - w) dv + w dv2] t,
        # in place on the first simulation's channels (w = 0 off the windows simulated again)
        wr = w[np.repeat(sel, slen)]
        for c in redo:
            out[c][rows] = (1.0 - wr) * out[c][rows] + wr * out2[c][rows]
        return out, ((1.0 - w) * dv[0] + w * dv2[0], (1.0 - w) * dv[1] + w * dv2[1])

    def _link_position_sigma(self, rec: Recording) -> float:
        """The link position measurement's quantisation sigma (rad): the link encoder's quantum / sqrt 12,
        or the motor encoder's through the 9:1 transmission without link encoders."""
        s = self.cfg.robot.sensors
        if bool(self._meas(rec)["have_link"]):
            return 2 * math.pi / s.link_counts_per_rev / math.sqrt(12)
        return 2 * math.pi / s.motor_counts_per_rev / math.sqrt(12) / MOTOR_TO_PULLEY

    @staticmethod
    def _rates_shifted(m: dict, idx: np.ndarray, starts: np.ndarray, dv: tuple[np.ndarray, np.ndarray]) -> dict:
        """A copy of the measured quantities ``m`` whose link rates at the windows' re-set rows are
        increased by the fitted (dv_pitch, dv_yaw) (rad/s; one per window)."""
        m2 = dict(m)
        rows = idx[starts]
        for key, add in zip(("dp", "dy"), dv):
            r = np.array(m[key], dtype=float)
            r[rows] += add
            m2[key] = r
        return m2

    def _reset_states(self, rec: Recording, m: dict, idx: np.ndarray, starts: np.ndarray, wkey: tuple) -> np.ndarray:
        """(windows, nx) the state each window is re-set to (``_state_at`` at its first sample).

        Memoised per recording and windowing (``wkey``): a rigid model with an ideal drive re-sets
        from the measured angles and rates alone; a flexible model (stage compliances) or a
        simulated drive (loop gains, bus) also from the parameter vector, which is then part of the
        key. The kernel copies the re-set rows, so the memoised array is shared read-only."""
        plant = self.plant
        uses_p = plant.flexible or (self.cfg.electrical and m["cur"] is not None)
        key = ("reset_states", wkey, float(self.options["max_scored_s"]), plant.flexible,
               bool(self.cfg.electrical), plant.P.tobytes() if uses_p else b"")
        X = self._cache.memo_get(rec, key)
        if X is None:
            X = self._cache.memo_put(rec, key, np.array([self._state_at(m, int(idx[s])) for s in starts]))
        return X

    def _measured_signals(self, rec: Recording, m: dict, idx: np.ndarray) -> dict[str, np.ndarray]:
        """The measured signals on the samples ``idx``, named like the true signals, for an output
        transform's context: positions (rad), the link rates the re-sets use (Savitzky-Golay, rad/s),
        the measured velocity channels of the motors (rad/s) and the motor currents (effort / K_t, A)."""
        out = {"shoulder_pitch/position": m["p"][idx], "shoulder_yaw/position": m["y"][idx],
               "motor_right/position": m["mr"][idx], "motor_left/position": m["ml"][idx],
               "shoulder_pitch/velocity": m["dp"][idx], "shoulder_yaw/velocity": m["dy"][idx]}
        kt = self.cfg.robot.motor.torque_constant_nm_per_a
        for mo in MOTORS:
            c = f"joint_states/{mo}/velocity"
            if c in rec.channels:
                out[f"{mo}/velocity"] = np.asarray(rec.channels[c], float)[idx]
            c = effort_channel(mo)
            if c in rec.channels:
                out[f"{mo}/current"] = np.asarray(rec.channels[c], float)[idx] / kt
        return out

    def _rate_slopes(self, rec: Recording, m: dict, out: dict[str, np.ndarray], idx: np.ndarray,
                     starts: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
        """Model-based re-estimate of each window's initial link rates: (dv_pitch, dv_yaw) per window
        (rad/s), to be added to the re-set rates; None when there is nothing to fit.

        The Savitzky-Golay rate at a re-set sample is biased where the motion is not polynomial over
        its 41 ms (torque steps, fast moves); a rate error dv makes the prediction drift as dv t.
        Per window and link coordinate (pitch, yaw), (measured - predicted) position over the
        window's first ``rate_fit_s`` seconds (default: the whole window) is fitted by least
        squares as dv t + c t^2 (``rate_fit_quadratic``; else dv t); :meth:`predict` re-simulates
        the windows from the re-set rates plus dv (``rate_resimulate`` times, default once) and adds
        the last fit's dv t to the prediction over the whole window (:meth:`_apply_rate_shift`). A missing effect acts through a force, so its
        position error starts as t^2: the curvature term keeps it out of dv (and it stays in
        the residual). Fitting over the whole window also averages out the cable-mode ringing
        of a flexible model's quasi-static re-set (a 50 ms slope-only fit biased mu of
        cable_stiffness_nonlinear by +55 %). Without link encoders the slopes come from the motor
        channels ((mr +- ml) / 18).
        """
        fit_s = float(self.options.get("rate_fit_s", 0.0) or 0.0)
        n_fit = int(round(fit_s / rec.dt))
        if n_fit < 3:
            return None
        ch = rec.channels
        nw = len(idx)
        nwin = len(starts)
        # the windows' time bases and the sums over them that do not depend on the prediction
        # (the same arrays every call for one windowing: computed once per recording)
        gkey = ("rate_fit", nw, starts.tobytes(), n_fit)
        geo = self._cache.memo_get(rec, gkey)
        if geo is None:
            bounds = np.append(starts, nw)
            win = np.repeat(np.arange(nwin), np.diff(bounds))
            tau = (np.arange(nw) - starts[win]) * rec.dt  # time since the window's re-set (s)
            early = (np.arange(nw) - starts[win]) < n_fit
            full = {p: np.bincount(win, weights=np.where(early, tau**p, 0.0), minlength=nwin) for p in (2, 3, 4)}
            geo = self._cache.memo_put(rec, gkey, (win, tau, early, full, {}))
        win, tau, early, full, measured = geo
        pc, yc = position_channel("shoulder_pitch"), position_channel("shoulder_yaw")
        mrc, mlc = position_channel("motor_right"), position_channel("motor_left")
        have_link = bool(m["have_link"]) and pc in out and yc in out

        quad = bool(self.options.get("rate_fit_quadratic", True))

        def wsum(x: np.ndarray, w: np.ndarray) -> np.ndarray:
            return np.bincount(win, weights=np.where(w, x, 0.0), minlength=nwin)

        def moment(p: int, w: np.ndarray, all_early: bool) -> np.ndarray:
            return full[p] if all_early else wsum(tau**p, w)

        def slopes(c: str, pred: np.ndarray) -> np.ndarray:
            if c not in measured:
                meas = np.asarray(ch[c], float)
                hole = unscored_mask(rec)
                measured[c] = (np.where(hole, np.nan, meas) if hole is not None else meas)[idx]
            e = measured[c] - pred[idx]
            fin = np.isfinite(e)
            all_early = bool(fin[early].all())  # every early sample scored: the sums of the windowing
            w = early if all_early else early & fin
            s2, et = moment(2, w, all_early), wsum(e * tau, w)
            if not quad:
                return np.where(s2 > 0, et / np.where(s2 > 0, s2, 1.0), 0.0)
            # e ~ dv t + c t^2: the slope is estimated jointly with a curvature term, so the
            # t^2 start of a missing effect's error does not leak into the rate
            s3, s4, et2 = moment(3, w, all_early), moment(4, w, all_early), wsum(e * tau * tau, w)
            det = s2 * s4 - s3 * s3
            ok = det > 0
            return np.where(ok, (et * s4 - et2 * s3) / np.where(ok, det, 1.0), 0.0)

        if have_link:
            return slopes(pc, out[pc]), slopes(yc, out[yc])
        if mrc in out and mlc in out:
            dr = slopes(mrc, out[mrc])
            dl = slopes(mlc, out[mlc])
            return (dr + dl) / 18.0, (dr - dl) / 18.0
        return None

    def _apply_rate_shift(self, out: dict[str, np.ndarray], idx: np.ndarray, starts: np.ndarray,
                          dv: tuple[np.ndarray, np.ndarray], dt: float) -> None:
        """Add the rigid-body drift of a re-set rate error (dv_pitch, dv_yaw per window, rad/s) to the
        predicted positions in place: links dv t, motors 9 (dv_p +- dv_y) t (Eqs. 1-6), which leaves
        the cable stretch alone; t the time since the window's re-set (s)."""
        nw, nwin = len(idx), len(starts)
        win = np.repeat(np.arange(nwin), np.diff(np.append(starts, nw)))
        tau = (np.arange(nw) - starts[win]) * dt
        dvp, dvy = dv
        pc, yc = position_channel("shoulder_pitch"), position_channel("shoulder_yaw")
        mrc, mlc = position_channel("motor_right"), position_channel("motor_left")
        add = {pc: dvp, yc: dvy, mrc: MOTOR_TO_PULLEY * (dvp + dvy), mlc: MOTOR_TO_PULLEY * (dvp - dvy)}
        for c, d in add.items():
            if c in out:
                out[c][idx] += d[win] * tau

    def _inverse_dynamics(self, rec: Recording) -> dict[str, np.ndarray]:
        plant = self.plant
        if plant.flexible or self.cfg.electrical or any(self.cfg.library[e].has_torque for e in self.cfg.effects):
            raise ValueError("inverse_dynamics applies to rigid models with an ideal drive and no user torque "
                             "effects only (use short_horizon for this candidate)")
        key = ("id_kin", self._id_motion_hz(), self._delay_s())
        kin = self._cache.get(rec, key)
        m = self._meas(rec)
        dt = rec.dt
        if kin is None:
            q = np.column_stack([m["p"], m["y"]])
            # the motion is low-passed wider than the torque (id_motion_filter_hz): the nonlinear terms
            # (M(q) qdd, the velocity products, gravity) of the band-limited motion are not the band-
            # limited torque; at the torque's own 20 Hz that non-commutation was 0.0016 N m of a
            # complete model's 0.0018 (seeds 3, 4), at 40 Hz 0.0006, while the encoder quantum through
            # the differences (re-quantised smooth motion) grows only 0.00036 -> 0.00048 N m: the
            # torque's low-pass bounds the noise band either way.
            qf = self._lowpass(rec, q, self._id_motion_hz())
            d = self._delay_s()
            if d > 0:
                qf = np.column_stack([np.interp(rec.t + d, rec.t, qf[:, j]) for j in range(2)])
            v = np.gradient(qf, dt, axis=0)
            a = np.gradient(v, dt, axis=0)
            kin = self._cache.put(rec, key, (qf, v, a))
        qf, v, a = kin
        n = len(rec)
        edge = int(round(float(self.options["edge_s"]) / dt))
        # per sample: qdd = a(x) + B(x) tau linearised at the applied torque, solved for tau (one
        # compiled loop; a singular B leaves NaN)
        tau = plant.inverse_dynamics(qf, v, a, m["u"], edge, n - edge, du_nm=1e-3)
        out = {}
        hole = unscored_mask(rec)
        if hole is not None:
            # the measured motion in a measurement hole is a line between its ends; the position
            # low-pass and the torque low-pass (95 % kernel half-width each) carry it into the
            # torques around, which are not predicted there (NaN: not scored)
            # Only stalls are widened (holes of more than STAMP_GAP_PERIODS rows): the line through a
            # skip of m <= 4 samples misses the motion by at most (m + 1)^2 dt^2 / 8 |qdd|, 3e-5 rad
            # at 1 kHz and 10 rad/s^2, under the encoders' quantum; widening each of the ~1,000 skips
            # of a loaded live bag by the kernels' 100 ms would leave nothing scored. Their own rows
            # are not scored either way.
            fc = float(self.options["id_filter_hz"])
            b, a = _butter4(min(fc / (0.5 / dt), 0.99))
            hole = hole | dilate_mask(_long_runs(hole, int(STAMP_GAP_PERIODS)), 2 * filter_support_samples(b, a))
        fc_id = float(self.options["id_filter_hz"])
        bb, ab = _butter4(min(fc_id / (0.5 / dt), 0.99))
        sup = filter_support_samples(bb, ab)
        for j, mo in enumerate(MOTORS):
            c = input_channel(mo)
            col = tau[:, j]
            ok = np.isfinite(col)
            f = np.full(n, np.nan)
            if ok.sum() > 30:
                f[ok] = self._lowpass(rec, col[ok], fc_id)
                # the torque is filtered over the solved samples only (the target over the record):
                # the filter's start-up at the two truncations is not the target's, so the kernel's
                # support beside each end is not scored (this leak was 81 % of the complete nominal
                # model's residual power once the target was filtered like the prediction; seeds 3, 4)
                sol = np.flatnonzero(ok)
                f[sol[:sup]] = np.nan
                f[sol[len(sol) - sup:]] = np.nan
            if hole is not None:
                f[hole] = np.nan
            out[c] = f
        return out

    # -- analysis helpers -------------------------------------------------------------------------
    def _signals(self, rec: Recording) -> dict[str, np.ndarray]:
        """Measured signals under the plant's true-signal names (for Effect.correlate)."""
        m = self._meas(rec)
        u = m["u"]
        dmr = MOTOR_TO_PULLEY * (m["dp"] + m["dy"])
        dml = MOTOR_TO_PULLEY * (m["dp"] - m["dy"])
        return {"shoulder_pitch/position": m["p"], "shoulder_yaw/position": m["y"],
                "shoulder_pitch/velocity": m["dp"], "shoulder_yaw/velocity": m["dy"],
                "motor_right/position": m["mr"], "motor_left/position": m["ml"],
                "motor_right/velocity": dmr, "motor_left/velocity": dml,
                "motor_right/effort": u[:, 0], "motor_left/effort": u[:, 1],
                "shoulder_pitch/effort": MOTOR_TO_PULLEY * (u[:, 0] + u[:, 1]),
                "shoulder_yaw/effort": MOTOR_TO_PULLEY * (u[:, 0] - u[:, 1])}

    def correlate_signal(self, rec: Recording, effect: str) -> np.ndarray:
        return np.asarray(self.cfg.library[effect].correlate(self._signals(rec)), dtype=float)

    def locate_signals(self, rec: Recording) -> dict[str, np.ndarray]:
        s = self._signals(rec)
        return {"pitch": s["shoulder_pitch/position"], "yaw": s["shoulder_yaw/position"],
                "pitch_velocity": s["shoulder_pitch/velocity"], "yaw_velocity": s["shoulder_yaw/velocity"],
                "motor_right_velocity": s["motor_right/velocity"], "motor_left_velocity": s["motor_left/velocity"],
                "pitch_transmitted_torque": s["shoulder_pitch/effort"],
                "yaw_transmitted_torque": s["shoulder_yaw/effort"]}

    def clue_signals(self, rec: Recording) -> ClueSignals:
        """The clues' axes (pitch and yaw with the joint stops +-``joint_limit_rad``, the two motor
        shafts), the applied motor torques as commands, and the joint torques
        9 (tau_right + tau_left) (pitch) and 9 (tau_right - tau_left) (yaw) as combinations."""
        s = self._signals(rec)
        lim = float(self.cfg.robot.geometry.joint_limit_rad)
        axes = {"pitch": AxisSignals(s["shoulder_pitch/position"], s["shoulder_pitch/velocity"], True, (-lim, lim)),
                "yaw": AxisSignals(s["shoulder_yaw/position"], s["shoulder_yaw/velocity"], True, (-lim, lim)),
                "motor_right": AxisSignals(s["motor_right/position"], s["motor_right/velocity"], True),
                "motor_left": AxisSignals(s["motor_left/position"], s["motor_left/velocity"], True)}
        cr, cl = input_channel("motor_right"), input_channel("motor_left")
        return ClueSignals(axes, {cr: s["motor_right/effort"], cl: s["motor_left/effort"]},
                           {"pitch joint torque": {cr: MOTOR_TO_PULLEY, cl: MOTOR_TO_PULLEY}, "yaw joint torque": {cr: MOTOR_TO_PULLEY, cl: -MOTOR_TO_PULLEY}})

    def effort_lag(self, rec: Recording) -> int:
        """0 or 1: whether the sensed motor current at t_k follows the set-point of sample k or of
        sample k-1 (a drive that samples its current before the new set-point acts). Decided from
        the data: the alignment whose (measured - set-point) has the smaller second-difference
        spread; the other one carries the set-point's own differences."""
        hit = self._cache.get(rec, ("effort_lag",))
        if hit is not None:
            return hit
        score = [0.0, 0.0]
        for mo in MOTORS:
            c = effort_channel(mo)
            if c not in rec.channels:
                continue
            meas = np.asarray(rec.channels[c], float)
            ua = np.asarray(rec.channels[input_channel(mo)], float)
            for lag, e in enumerate((meas - ua, meas[1:] - ua[:-1])):
                score[lag] += _second_difference_spread(e)
        return self._cache.put(rec, ("effort_lag",), int(score[1] < score[0]))

    def _sensed_setpoint(self, rec: Recording, delay_s: float = 0.0) -> np.ndarray:
        """(N, 2) the set-point torque (N m) the sensed current follows at each sample (see
        effort_lag), seen through a measurement delay ``delay_s`` (s): the sampled current read at
        t_k - delay_s by linear interpolation, as :class:`shoulder_ros.model.sensors.SensorModel`
        delays every measured channel. With a delay the drive's own lag (0 or 1 sample) is decided
        on the delayed set-point (:meth:`_delayed_effort_lag`): the measured current then lags the
        set-point by lag + delay_s / dt samples, and an undelayed 0-or-1 choice may pick the wrong
        alignment (1.2 ms at 1 kHz read as lag 0)."""
        key = ("sensed_setpoint", round(float(delay_s), 12))
        hit = self._cache.get(rec, key)
        if hit is not None:
            return hit
        u = self._meas(rec)["u"]
        lagged = np.concatenate([u[:1], u[:-1]])
        if delay_s <= 0.0:
            lag = self.effort_lag(rec)
            out = lagged if lag else u
        else:
            t = np.asarray(rec.t, float)
            cands = [np.column_stack([np.interp(t - delay_s, t, x[:, j], left=x[0, j]) for j in range(x.shape[1])])
                     for x in (u, lagged)]
            lag = self._delayed_effort_lag(rec, cands)
            out = cands[lag]
        # the first lag + ceil(delay / dt) rows sense set-points from before the record, which it
        # does not hold (a recording cut mid-move: the first set-point's step read 0.07 N m at row
        # 0 and the low-pass spread it, 3.1x the floor on nominal data): the measured current
        # stands in for those few rows (no information about the model either way)
        n0 = min(len(u), lag + int(math.ceil(max(float(delay_s), 0.0) / float(rec.dt) - 1e-9)))
        if n0 > 0:
            out = np.array(out, dtype=float)
            for j, mo in enumerate(MOTORS):
                c = effort_channel(mo)
                if c in rec.channels:
                    m0 = np.asarray(rec.channels[c][:n0], float)
                    out[:n0, j] = np.where(np.isfinite(m0), m0, out[:n0, j])
        return self._cache.put(rec, key, out)

    def _effort_baseline(self, rec: Recording) -> np.ndarray:
        """(N, 2) the model-independent torque (N m) the effort channels are compared about: the
        target and the prediction are both this baseline + the low-passed departure from it
        (parallel filtering; the prediction's low-pass runs window by window), and the current
        noise is estimated on the measured departure from it. It must follow the measured current
        closely, or the windows' filter edges leave a residual of the departure itself: the
        sensed set-point (:meth:`_sensed_setpoint`, a lag of 0 or 1 sample), unless the
        set-point read at a fractional lag tau (:meth:`_effort_shift`) leaves less than half its
        RMS departure (a measurement delay: 1.2 ms made the 0/1 choice leave 0.07 N m RMS against
        0.0024 N m of sensor noise)."""
        hit = self._cache.get(rec, ("effort_baseline",))
        if hit is not None:
            return hit
        base = self._sensed_setpoint(rec)
        shift = self._effort_shift(rec)
        if shift is None:
            return self._cache.put(rec, ("effort_baseline",), base)
        tau, best_rms = shift
        best = self._set_point_shifted(rec, tau)
        return self._cache.put(rec, ("effort_baseline",),
                               best if best_rms < 0.5 * self._effort_rms(rec, base) else base)

    def _set_point_shifted(self, rec: Recording, tau: float) -> np.ndarray:
        """(N, 2) the applied torque (N m) read ``tau`` samples late (linear interpolation)."""
        u = self._meas(rec)["u"]
        t = np.asarray(rec.t, float)
        return np.column_stack([np.interp(t - tau * float(rec.dt), t, u[:, j], left=u[0, j]) for j in range(2)])

    def _effort_rms(self, rec: Recording, x: np.ndarray) -> float:
        """RMS (N m) of the measured efforts minus ``x`` (N, 2) over the finite samples."""
        tot, cnt = 0.0, 0
        for j, mo in enumerate(MOTORS):
            c = effort_channel(mo)
            if c not in rec.channels:
                continue
            e = np.asarray(rec.channels[c], float) - x[:, j]
            ok = np.isfinite(e)
            tot += float(e[ok] @ e[ok])
            cnt += int(ok.sum())
        return math.sqrt(tot / cnt) if cnt else 0.0

    def _effort_shift(self, rec: Recording) -> tuple[float, float] | None:
        """(tau, RMS): the fractional lag tau (samples, 0-20, to 0.01) at which the applied torque
        best matches the measured currents (least squares: a 0.25-sample grid, then 0.01 about its
        best) and the RMS departure (N m) left there; None without effort channels."""
        hit = self._cache.get(rec, ("effort_shift",))
        if hit is not None:
            return hit[0]
        if not any(effort_channel(mo) in rec.channels for mo in MOTORS):
            return self._cache.put(rec, ("effort_shift",), (None,))[0]
        grid = np.arange(0.0, 20.0 + 1e-9, 0.25)
        scores = [self._effort_rms(rec, self._set_point_shifted(rec, g)) for g in grid]
        g0 = float(grid[int(np.argmin(scores))])
        fine = np.arange(max(0.0, g0 - 0.25), g0 + 0.25 + 1e-9, 0.01)
        fs = [self._effort_rms(rec, self._set_point_shifted(rec, g)) for g in fine]
        k = int(np.argmin(fs))
        return self._cache.put(rec, ("effort_shift",), ((float(fine[k]), float(fs[k])),))[0]

    ONE_WAY_RATIO = 0.1  # a motor's friction this many times weaker one way than the other is not friction
    MATERIAL_SHARE = 0.1  # a motor whose larger level is below this share of the effect's largest is absent

    def check_candidate(self, rec: Recording, name: str, values: Mapping[str, float]) -> list[str]:
        """Flags that keep a candidate from being called found (diagnose's checks).

        ``motor_directional_friction``: a motor whose friction is material (its larger level at
        least ``MATERIAL_SHARE`` of the effect's largest) but ``ONE_WAY_RATIO`` times weaker, or
        absent, in the other direction. The law is (F+ + F-)/2 sigma + (F+ - F-)/2 |sigma|: with F-
        near 0 the second term, a torque offset whenever the shaft turns one way, is as large as
        the friction itself: a load the model lacks, acting while the shaft moves, not a friction
        (motor and gearbox Coulomb levels differ between directions by tens of per cent, a factor
        2-3 at most). A symmetric friction + payload + spring tension truth was 'missing:
        motor_directional_friction' at F+ = 0.035 / 0.032 N m, F- = 0 on both motors (0.012 N m
        symmetric in the truth): the missing gravity-like torques during the moves, soaked up."""
        if name != "motor_directional_friction":
            return []
        levels = {m: (float(values.get(f"{m}_positive_nm", 0.0)), float(values.get(f"{m}_negative_nm", 0.0)))
                  for m in ("right", "left")}
        top = max(max(v) for v in levels.values())
        out = []
        for m, (fp, fn) in levels.items():
            hi, lo = max(fp, fn), min(fp, fn)
            if top > 0 and hi >= self.MATERIAL_SHARE * top and lo < self.ONE_WAY_RATIO * hi:
                out.append(f"{name}: the {m} motor's friction is {fp:.3g} N m forward and {fn:.3g} N m backward, "
                           f"less than {self.ONE_WAY_RATIO:g}x in one direction: a torque acting while the shaft "
                           f"turns one way (a load the model lacks), not a friction")
        return out

    def screen_points(self, rec: Recording, effect: str, param: str) -> list[float]:
        """Values of ``effect.param`` the data single out, screened beside the generic grid
        (``identify.screen_parameter``). ``sensor_delay.delay_s``: the delays (s) the measured
        currents are consistent with, tau dt - latency and (tau - 1) dt - latency, tau the fractional
        lag (samples) of the measured current behind the set-point (least squares, as the effort
        baseline) and 1 the drive's own 0-or-1 sample lag, which the effort model decides anew for
        each delay (:meth:`_sensed_setpoint`). The efforts cannot tell those two delays apart, so
        the screened error is periodic in the delay with period dt, and the positions (which can)
        decide by a few tenths of a per cent: with the generic grid (0, 0.32, 1, 3 ms ...) a 1.5 ms
        truth was bracketed at 0.5 ms, and fitted 0.496-0.508 ms. Empty for other parameters."""
        if (effect, param) != ("sensor_delay", "delay_s"):
            return []
        shift = self._effort_shift(rec)
        if shift is None:
            return []
        tau = shift[0]
        lat = float(self.cfg.robot.sensors.latency_s)
        dt = float(rec.dt)
        return [d for d in (tau * dt - lat, (tau - 1.0) * dt - lat) if d >= 0.0]

    def _delayed_effort_lag(self, rec: Recording, cands: list[np.ndarray]) -> int:
        """0 or 1: which delayed set-point of ``cands`` (lag 0, lag 1) the measured currents follow,
        by the same robust second-difference spread as :meth:`effort_lag`."""
        score = [0.0, 0.0]
        for j, mo in enumerate(MOTORS):
            c = effort_channel(mo)
            if c not in rec.channels:
                continue
            meas = np.asarray(rec.channels[c], float)
            for lag, cand in enumerate(cands):
                score[lag] += _second_difference_spread(meas - cand[:, j])
        return int(score[1] < score[0])

    def current_noise_nm(self, rec: Recording) -> float:
        """Current-sensor noise (1 sigma) in N m, from the data: robust second difference of the
        measured effort minus the applied torque (white noise: var(diff2) = 6 sigma^2)."""
        vals = []
        for mo in MOTORS:
            c = effort_channel(mo)
            if c not in rec.channels:
                continue
            e = np.asarray(rec.channels[c], float) - self._effort_baseline(rec)[:, MOTORS.index(mo)]
            d2 = np.diff(e[np.isfinite(e)], 2)
            if len(d2):
                vals.append(1.4826 * float(np.median(np.abs(d2 - np.median(d2)))) / math.sqrt(6.0))
        return float(np.mean(vals)) if vals else 0.0

    def _filter_gain(self, rec: Recording, fc: float) -> float:
        w = np.random.default_rng(0).standard_normal(8192)
        return float(np.std(self._lowpass(rec, w, fc)[200:-200]))

    def noise_floor(self, rec: Recording, channel: str, horizon_s: float = 0.2) -> float:
        """Expected residual RMS of a perfect model on ``channel``.

        Positions: encoder quantisation (resolution/sqrt(12)) of the target, plus the re-set error
        propagated over a window: position error sigma_r and rate error sigma_v give RMS
        sqrt(sigma_r^2 + (sigma_v h)^2 / 3) over [0, h]. sigma_v is the noise of the rate estimate:
        the least-squares slope over the first ``rate_fit_s`` (sigma_r / sqrt(sum t_i^2)) when the
        windows' rates are re-estimated, else the Savitzky-Golay derivative's noise gain
        sigma_r ||c_SG||; motor channels see the link error times 9 sqrt(2) (Eqs. 1-6). Efforts:
        the current noise estimated from the data times the parallel filter's noise gain.
        """
        s = self.cfg.robot.sensors
        dt = rec.dt
        res_m = 2 * math.pi / s.motor_counts_per_rev
        sig_l = self._link_position_sigma(rec)
        n_fit = min(int(round(float(self.options.get("rate_fit_s", 0.0) or 0.0) / dt)),
                    max(2, int(round(horizon_s / dt))))
        if n_fit >= 3:
            tt = np.arange(n_fit) * dt
            s2, s3, s4 = float(tt @ tt), float(tt**2 @ tt), float(tt**2 @ tt**2)
            quad = bool(self.options.get("rate_fit_quadratic", True))
            sig_v = sig_l * math.sqrt(s4 / (s2 * s4 - s3 * s3) if quad else 1.0 / s2)
        else:
            w = sg_window(dt, len(rec))
            sig_v = sig_l * float(np.linalg.norm(savgol_coeffs(w, 5, deriv=1, delta=dt)))
        h = horizon_s
        reset = math.sqrt(sig_l**2 + (sig_v * h) ** 2 / 3.0)
        joint = channel.split("/")[-2]
        field = channel.rsplit("/", 1)[-1]
        if channel.startswith("motor_driver/applied"):
            return self.current_noise_nm(rec) * self._filter_gain(rec, float(self.options["id_filter_hz"]))
        if field == "effort":
            return self.current_noise_nm(rec) * self._filter_gain(rec, float(self.options["effort_filter_hz"]))
        if joint.startswith("motor"):
            return math.sqrt((res_m / math.sqrt(12)) ** 2 + 162.0 * reset**2)
        return math.sqrt(sig_l**2 + reset**2)

    def to_config(self) -> dict[str, Any]:
        d = self.cfg.to_dict()
        if self.options != _DEFAULT_OPTIONS:
            d["options"] = dict(self.options)
        return d
