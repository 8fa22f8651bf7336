"""Single-axis drive model family (``model: single_axis``): one rigid axis driven by a force/torque.

Model (SI; N and m for a prismatic axis, N m and rad for a rotary one)::

    F_applied(t) = M q''(t') + sum_effects f_e(q(t'), q'(t')),      t' = t + d (sensor delay d)

Channels: input ``motor_driver/applied/<axis>/effort`` (the applied force), output
``joint_states/<axis>/position`` (the measured position).

Effects (the family's library; a user adds more by subclassing :class:`AxisEffect` in a file
outside the package and listing it under ``user_effects:`` in the YAML or ``--effect`` on the CLI):

- ``inertia``           M q''                          (``mass_or_inertia``, kg or kg m^2; always present)
- ``viscous_friction``  Fv q'                          (``Fv``, N s/m or N m s/rad)
- ``coulomb_friction``  Fc sign(q') or Fc tanh(q'/v_s) (``Fc``; ``v_s`` smoothing velocity, 0 = sign)
- ``stribeck_friction`` Fs exp(-(q'/v_st)^2) sign(q')  (requires ``coulomb_friction``)
- ``offset``            constant force (amplifier offset, constant load)
- ``gravity``           ``options.gravity_form: rotary`` (default): mgl sin(q), q measured from the
                        hanging-down vertical; ``prismatic``: a vertical prismatic axis carries the
                        constant weight mgl = m g, which is indistinguishable from ``offset`` (the
                        engine reports the pair as not identifiable)
- ``sensor_delay``      pure delay d of the position measurement (``delay_s``)

Modes:

- ``inverse_dynamics`` (main; the EMPS published method): q', q'' from a central difference of the
  measured position after a zero-phase Butterworth low-pass (``options.id_filter_hz``, order 4,
  ``filtfilt``); the measured force is filtered by the same filter ("parallel filtering") so the
  scored target and the prediction share one band. Scored channel: the effort channel.
- ``free_run`` / ``short_horizon``: semi-implicit Euler at the recording's sample period, from the
  measured initial state (position, filtered-difference velocity), with the recorded force as input
  (delayed by d); short horizon re-sets the state every ``horizon_s``, all segments integrated in
  parallel. Discontinuous friction is smoothed below v_eps = 2 Fc dt / M for step stability.
"""
from __future__ import annotations

import copy
from typing import Any, Mapping, Sequence

import numpy as np
from scipy.signal import butter, filtfilt

from shoulder_ros.analysis.family import MODES, AxisSignals, ClueSignals, EffectInfo, EffectValues, ParamSpec, Recording

__all__ = ["AxisEffect", "SingleAxisFamily", "BUILTIN_EFFECTS", "simulate_closed_loop",
           "input_channel", "output_channel"]


def input_channel(axis: str) -> str:
    """Name of the applied-force channel of ``axis``."""
    return f"motor_driver/applied/{axis}/effort"


def output_channel(axis: str) -> str:
    """Name of the measured-position channel of ``axis``."""
    return f"joint_states/{axis}/position"


class AxisEffect:
    """Base class of a single-axis effect (built-in or user-written, loaded by file path).

    A subclass sets the class attribute ``info`` (an :class:`EffectInfo` naming the effect, its
    parameters with bounds and units, ``signature``, ``reveal``, ``requires``) and overrides any of:

    - ``mass(p)``: added inertia (kg or kg m^2);
    - ``force(q, v, p, *, v_eps=0.0, form="rotary")``: force/torque the actuator must supply against
      the effect at position ``q`` and velocity ``v`` (arrays); ``v_eps`` is the velocity below which
      a discontinuous effect should be smoothed (simulation step stability; 0 in inverse dynamics);
    - ``delay(p)``: measurement delay (s);
    - ``correlate(q, v, a, p)``: the signal its presence correlates with (default: ``force`` at
      unit-ish parameters).

    ``p`` maps parameter names to values. Example (a user file)::

        import numpy as np
        from shoulder_ros.analysis.family import EffectInfo, ParamSpec
        from shoulder_ros.analysis.single_axis import AxisEffect

        class Cogging(AxisEffect):
            info = EffectInfo("cogging", (ParamSpec("amplitude", 1.0, 0.0, 100.0, "N"),
                                          ParamSpec("period", 0.01, 1e-4, 1.0, "m", fit=False)),
                              signature="sin(2 pi q / period)", reveal="slow constant-speed moves",
                              builtin=False)

            def force(self, q, v, p, **kw):
                return p["amplitude"] * np.sin(2 * np.pi * q / p["period"])
    """

    info: EffectInfo
    # name of a parameter the force is proportional to (all else fixed), or "": lets the family
    # filter the contribution once per recording (inverse dynamics); optional for user effects
    linear_in: str = ""

    def mass(self, p: Mapping[str, float]) -> float:
        return 0.0

    def force(self, q: np.ndarray, v: np.ndarray, p: Mapping[str, float], **kw: Any) -> np.ndarray:
        return np.zeros_like(np.asarray(q, dtype=float))

    def delay(self, p: Mapping[str, float]) -> float:
        return 0.0

    def correlate(self, q: np.ndarray, v: np.ndarray, a: np.ndarray, p: Mapping[str, float]) -> np.ndarray:
        m = self.mass(p)
        return m * a + self.force(q, v, p)


def _smooth_sign(v: np.ndarray, v_s: float) -> np.ndarray:
    return np.tanh(v / v_s) if v_s > 0 else np.sign(v)


class Inertia(AxisEffect):
    info = EffectInfo("inertia", (ParamSpec("mass_or_inertia", 1.0, 1e-6, 1e5, "kg or kg m^2", log_scale=True),),
                      signature="acceleration q''", reveal="fast accelerations (chirps, steps)")

    def mass(self, p):
        return float(p["mass_or_inertia"])

    def correlate(self, q, v, a, p):
        return a


class ViscousFriction(AxisEffect):
    linear_in = "Fv"  # force proportional to this parameter
    info = EffectInfo("viscous_friction", (ParamSpec("Fv", 1.0, 0.0, 1e5, "N s/m or N m s/rad"),),
                      signature="velocity q'", reveal="moves at several constant speeds")

    def force(self, q, v, p, **kw):
        return p["Fv"] * v

    def correlate(self, q, v, a, p):
        return v


class CoulombFriction(AxisEffect):
    linear_in = "Fc"  # force proportional to this parameter
    info = EffectInfo("coulomb_friction", (ParamSpec("Fc", 1.0, 0.0, 1e4, "N or N m"),
                                           ParamSpec("v_s", 0.0, 0.0, 1.0, "m/s or rad/s", fit=False)),
                      signature="sign(q') (steps at velocity reversals)",
                      reveal="slow back-and-forth moves with many velocity reversals")

    def force(self, q, v, p, *, v_eps=0.0, **kw):
        return p["Fc"] * _smooth_sign(v, max(float(p.get("v_s", 0.0)), v_eps))

    def correlate(self, q, v, a, p):
        return np.sign(v)


class StribeckFriction(AxisEffect):
    info = EffectInfo("stribeck_friction", (ParamSpec("Fs", 1.0, 0.0, 1e4, "N or N m"),
                                            ParamSpec("v_st", 0.01, 1e-4, 1.0, "m/s or rad/s", log_scale=True)),
                      requires=("coulomb_friction",),
                      signature="sign(q') exp(-(q'/v_st)^2) (extra friction near zero speed)",
                      reveal="very slow moves and break-away from rest")

    def force(self, q, v, p, *, v_eps=0.0, **kw):
        return p["Fs"] * np.exp(-(v / p["v_st"]) ** 2) * _smooth_sign(v, v_eps)

    def correlate(self, q, v, a, p):
        return np.exp(-(v / p["v_st"]) ** 2) * np.sign(v)


class Offset(AxisEffect):
    linear_in = "offset"  # force proportional to this parameter
    info = EffectInfo("offset", (ParamSpec("offset", 0.0, -1e4, 1e4, "N or N m"),),
                      signature="constant", reveal="any recording (always identifiable unless a constant load is also modelled)")

    def force(self, q, v, p, **kw):
        return np.full_like(np.asarray(q, dtype=float), p["offset"])

    def correlate(self, q, v, a, p):
        return np.ones_like(np.asarray(q, dtype=float))


class Gravity(AxisEffect):
    linear_in = "mgl"  # force proportional to this parameter
    info = EffectInfo("gravity", (ParamSpec("mgl", 0.0, -1e4, 1e4, "N m (rotary) or N (prismatic)"),),
                      signature="sin(q) (rotary) or constant (vertical prismatic)",
                      reveal="large position excursions of a rotary axis (a vertical prismatic axis "
                             "needs a known load change: its weight equals an offset)")

    def force(self, q, v, p, *, form="rotary", **kw):
        q = np.asarray(q, dtype=float)
        if form == "prismatic":
            return np.full_like(q, p["mgl"])
        return p["mgl"] * np.sin(q)

    def correlate(self, q, v, a, p):
        return np.sin(q)


class SensorDelay(AxisEffect):
    info = EffectInfo("sensor_delay", (ParamSpec("delay_s", 1e-3, 0.0, 0.05, "s"),),
                      signature="residual proportional to the time derivative of the prediction",
                      reveal="fast motion (high-frequency content) so a time shift changes the signal")

    def delay(self, p):
        return float(p["delay_s"])

    def correlate(self, q, v, a, p):
        return a  # in inverse dynamics a delay shows as a residual ~ d * dF/dt, dominated by q'''


BUILTIN_EFFECTS: dict[str, type[AxisEffect]] = {
    cls.info.name: cls for cls in (Inertia, ViscousFriction, CoulombFriction, StribeckFriction, Offset,
                                   Gravity, SensorDelay)
}
import shoulder_ros.analysis.axis_drive_effects  # noqa: E402,F401  (registers the real-drive effects here)

_DEFAULT_OPTIONS = {"id_filter_hz": 20.0, "filter_order": 4, "gravity_form": "rotary", "edge_s": 0.05,
                    "input_hold": "zoh"}


LIGHT_FACTOR = 4.0  # cut-off of the light kinematics filter, in units of options.id_filter_hz
STANDSTILL_WINDOW_S = 0.025  # half-width of the window in which a standstill moves at most STANDSTILL_COUNTS
STANDSTILL_COUNTS = 2.0
FILTER_SUPPORT_MASS = 0.95  # a standstill's zone: the band filter's kernel half-width holding 95 % of it


def standstill_mask(q: np.ndarray, dt: float) -> np.ndarray:
    """Samples where the axis stands still: the raw position moves by at most ``STANDSTILL_COUNTS``
    encoder quanta (or 4 sigma of the position noise, whichever is larger) within
    +-``STANDSTILL_WINDOW_S``. The quantum is the smallest non-zero step of the recorded position
    (one count of a quantised encoder); the noise sigma comes from the second difference (white
    noise: var = 6 sigma^2, median absolute deviation). A velocity reversal of a real move sweeps
    much more than that in 50 ms; a creep slower than 2 counts per 50 ms is treated as standing."""
    q = np.asarray(q, dtype=float)
    n = len(q)
    w = max(2, int(round(STANDSTILL_WINDOW_S / dt))) if dt > 0 else 2
    if n < 2 * w + 1:
        return np.zeros(n, dtype=bool)
    d = np.abs(np.diff(q))
    nz = d[d > 0]
    quantum = float(np.min(nz)) if len(nz) else 0.0
    d2 = np.diff(q, 2)
    sigma = 1.4826 * float(np.median(np.abs(d2 - np.median(d2)))) / np.sqrt(6.0) if len(d2) else 0.0
    tol = max(STANDSTILL_COUNTS * quantum, 4.0 * sigma)
    from numpy.lib.stride_tricks import sliding_window_view

    win = sliding_window_view(q, 2 * w + 1)
    rng = win.max(axis=1) - win.min(axis=1)
    centre = np.zeros(n, dtype=bool)
    centre[w:n - w] = rng <= tol
    # every sample of a still window is still (the window, not only its centre)
    out = np.convolve(centre.astype(float), np.ones(2 * w + 1), mode="same") > 0
    return out


def filter_support_samples(b: np.ndarray, a: np.ndarray, mass: float = FILTER_SUPPORT_MASS) -> int:
    """Half-width (samples) of the zero-phase (filtfilt) kernel of the filter (b, a) that holds
    ``mass`` of its absolute area: a filtered sample further than this from a span owes less than
    1 - ``mass`` of its value to the samples in it."""
    n = 256
    while True:
        x = np.zeros(2 * n + 1)
        x[n] = 1.0
        h = np.abs(filtfilt(b, a, x, padlen=0))
        total = float(h.sum())
        if total <= 0:
            return 0
        within = h[n] + 2.0 * np.cumsum(h[n + 1:])  # the kernel is symmetric about n
        idx = np.nonzero(within >= mass * total)[0]
        if (len(idx) and idx[0] < n // 2) or n >= 2 ** 17:
            return int(idx[0] + 1) if len(idx) else n
        n *= 2


def dilate_mask(mask: np.ndarray, half_width: int) -> np.ndarray:
    """``mask`` widened by ``half_width`` samples on each side."""
    mask = np.asarray(mask, dtype=bool)
    if half_width <= 0 or not mask.any():
        return mask.copy()
    return np.convolve(mask.astype(float), np.ones(2 * half_width + 1), mode="same") > 0.5


class _Cache:
    """Per-recording cache of the filtered kinematics (shared by copies of a family)."""

    def __init__(self) -> None:
        self.items: list[tuple[Recording, tuple, dict[str, np.ndarray]]] = []

    def get(self, rec: Recording, key: tuple) -> dict[str, np.ndarray] | None:
        for r, k, v in self.items:
            if r is rec and k == key:
                return v
        return None

    def put(self, rec: Recording, key: tuple, value: dict[str, np.ndarray]) -> None:
        self.items.append((rec, key, value))
        del self.items[:-4]


class SingleAxisFamily:
    """ModelFamily of a single rigid axis (see the module docstring)."""

    kind = "single_axis"

    def __init__(self, effects: EffectValues | None = None, axis: str = "axis",
                 options: Mapping[str, Any] | None = None,
                 user_effects: Sequence[type[AxisEffect]] = (), user_effect_paths: Sequence[str] = (),
                 noise: Mapping[str, float] | None = None, _cache: _Cache | None = None) -> None:
        self.axis = axis
        self.options = {**_DEFAULT_OPTIONS, **dict(options or {})}
        self.noise = dict(noise or {})
        self._classes: dict[str, type[AxisEffect]] = dict(BUILTIN_EFFECTS)
        for cls in user_effects:
            self._classes[cls.info.name] = cls
        self.user_effect_paths = list(user_effect_paths)
        self._instances = {name: cls() for name, cls in self._classes.items()}
        self._cache = _cache or _Cache()
        eff = {"inertia": {}} if effects is None else effects
        self._effects = self._complete(eff)

    # -- construction -------------------------------------------------------------------------
    @classmethod
    def from_config(cls, cfg: Mapping[str, Any], user_effects: Sequence[type[AxisEffect]] = (),
                    user_effect_paths: Sequence[str] = ()) -> "SingleAxisFamily":
        """Build from a configuration dict (``model: single_axis``; ``effects:`` a mapping name ->
        {param: value} or a list of names; ``axis``, ``options``, ``noise``)."""
        eff = cfg.get("effects") or {"inertia": {}}
        if isinstance(eff, (list, tuple)):
            eff = {name: {} for name in eff}
        eff = {str(k): dict(v or {}) for k, v in eff.items()}
        return cls(eff, axis=str(cfg.get("axis", "axis")), options=cfg.get("options"),
                   user_effects=user_effects, user_effect_paths=user_effect_paths, noise=cfg.get("noise"))

    def _complete(self, effects: EffectValues) -> EffectValues:
        out: EffectValues = {}
        for name, vals in effects.items():
            if name not in self._classes:
                raise ValueError(f"unknown single-axis effect {name!r}; known: {sorted(self._classes)}")
            info = self._classes[name].info
            unknown = set(vals) - {p.name for p in info.params}
            if unknown:
                raise ValueError(f"effect {name!r} has no parameter(s) {sorted(unknown)}")
            out[name] = {**info.defaults(), **{k: float(v) for k, v in vals.items()}}
        if "inertia" not in out:
            raise ValueError("a single-axis model always has 'inertia'")
        for name in out:
            missing = [r for r in self._classes[name].info.requires if r not in out]
            if missing:
                raise ValueError(f"effect {name!r} requires {missing}, which the model does not have")
        return out

    # -- ModelFamily --------------------------------------------------------------------------
    def effects(self) -> EffectValues:
        return copy.deepcopy(self._effects)

    def library(self) -> Mapping[str, EffectInfo]:
        return {name: cls.info for name, cls in self._classes.items()}

    def with_effects(self, effects: EffectValues) -> "SingleAxisFamily":
        new = copy.copy(self)
        new._effects = self._complete(effects)
        return new

    def modes(self) -> tuple[str, ...]:
        return MODES

    default_mode = "inverse_dynamics"

    @property
    def local_misfit_expected(self) -> bool:
        """Whether a perfect model may leave a few windows far above the floor (diagnose's
        unexplained rule). Not with a force held between its samples (``input_hold`` zoh): the
        truth's own law leaves 0.85-1.33x the sensor floor in RMS on PD servos (applied or
        noise-free commanded force), one-direction steps and stiff servos, with no window far off
        (the held force is the measured one while stuck: see :meth:`predict`). With a force not
        known between its samples (``sample``: a 1 kHz loop's command logged at 250 Hz; ``none``)
        it may: where the command changes within a log period (the moves' starts and stops) the
        truth's own law left 3.5x in RMS at a typical window under 1.5x (robot axis, seed 211)."""
        return self.options.get("input_hold", "zoh") != "zoh"

    def input_channels(self, rec: Recording) -> list[str]:
        return [input_channel(self.axis)]

    def output_channels(self, rec: Recording, mode: str) -> list[str]:
        ch = input_channel(self.axis) if mode == "inverse_dynamics" else output_channel(self.axis)
        return [ch] if ch in rec.channels else []

    def _filter(self, rec: Recording, factor: float = 1.0):
        fs = 1.0 / rec.dt
        wn = min(factor * float(self.options["id_filter_hz"]) / (0.5 * fs), 0.9 if factor > 1 else 0.99)
        return butter(int(self.options["filter_order"]), wn)

    def kinematics(self, rec: Recording) -> dict[str, np.ndarray]:
        """Filtered position, velocity, acceleration and the filtered force (cached per recording)."""
        key = (float(self.options["id_filter_hz"]), int(self.options["filter_order"]), self.axis)
        hit = self._cache.get(rec, key)
        if hit is not None:
            return hit
        b, a = self._filter(rec)
        dt = rec.dt
        q = np.asarray(rec.channels[output_channel(self.axis)], dtype=float)
        qf = filtfilt(b, a, q)
        v = np.gradient(qf, dt)
        acc = np.gradient(v, dt)
        # lightly filtered kinematics (LIGHT_FACTOR x the band): the force law is evaluated on them
        # and its sum filtered by the band filter, like the measured force (see predict)
        bl, al = self._filter(rec, LIGHT_FACTOR)
        ql = filtfilt(bl, al, q)
        vl = np.gradient(ql, dt)
        stuck = standstill_mask(q, dt)
        # the band-filtered force next to a standstill is made of the held (undetermined) force
        # within the filter's kernel: those samples are not scored either
        out = {"q": qf, "v": v, "a": acc, "q_raw": q, "stuck": stuck,
               "stuck_zone": dilate_mask(stuck, filter_support_samples(b, a)),
               "q_l": ql, "v_l": vl, "a_l": np.gradient(vl, dt)}
        fch = input_channel(self.axis)
        if fch in rec.channels:
            f = np.asarray(rec.channels[fch], dtype=float)
            out["F"] = f
            if self.options.get("input_hold", "zoh") == "zoh":
                # a zero-order-held force F_k acts on [t_k, t_k+1): the centred difference at t_k sees
                # (F_k-1 + F_k)/2, the held signal's value at t_k - dt/2
                f = np.concatenate([[f[0]], 0.5 * (f[1:] + f[:-1])])
            out["F_filt"] = filtfilt(b, a, f)
            # the force held while stuck, band-filtered alone: predict puts it in place of the law
            # on the stuck samples, so that what the law cannot say there does not leak into the
            # scored samples through the filter's tails
            out["F_stuck_filt"] = filtfilt(b, a, np.where(stuck, f, 0.0))
        self._cache.put(rec, key, out)
        return out

    def targets(self, rec: Recording, mode: str) -> dict[str, np.ndarray]:
        """The measured signals the prediction is scored against (the filtered force in inverse
        dynamics: parallel filtering; the raw position otherwise)."""
        if mode == "inverse_dynamics":
            return {input_channel(self.axis): self.kinematics(rec)["F_filt"]}
        return {output_channel(self.axis): np.asarray(rec.channels[output_channel(self.axis)], dtype=float)}

    def _input_gain(self) -> float:
        """Force the axis receives per unit of recorded force (effects with ``input_gain(p)``: a
        drive gain / torque-constant error)."""
        g = 1.0
        for n, p in self._effects.items():
            fn = getattr(self._instances[n], "input_gain", None)
            if fn is not None:
                g *= float(fn(p))
        return g

    def _total(self) -> tuple[float, float]:
        m = sum(self._instances[n].mass(p) for n, p in self._effects.items())
        d = sum(self._instances[n].delay(p) for n, p in self._effects.items())
        return float(m), float(d)

    def _forces(self, q: np.ndarray, v: np.ndarray, v_eps: float = 0.0) -> np.ndarray:
        total = np.zeros_like(q)
        form = self.options["gravity_form"]
        for n, p in self._effects.items():
            total = total + self._instances[n].force(q, v, p, v_eps=v_eps, form=form)
        return total

    FILTERED_CACHE = 256  # band-filtered effect contributions kept per recording

    @classmethod
    def _filtered(cls, kin: dict, name: str, values: tuple, contribution, b, a) -> np.ndarray:
        """filtfilt(b, a, contribution()) of one effect at one parameter set, cached in ``kin``
        (the screening and the fits vary one effect at a time: the others are cache hits)."""
        cache = kin.setdefault("_filtered", {})
        key = (name, values)
        hit = cache.get(key)
        if hit is None:
            hit = cache[key] = filtfilt(b, a, np.asarray(contribution(), dtype=float))
            if len(cache) > cls.FILTERED_CACHE:
                cache.pop(next(iter(cache)))
        return hit

    @staticmethod
    def _masked(force: Any, free: np.ndarray | None) -> Any:
        """``force`` (a scalar or per-sample array) on the free samples, 0 on the stuck ones
        (``free`` None: unchanged)."""
        if free is None:
            return force
        return np.broadcast_to(np.asarray(force, dtype=float), free.shape) * free

    def predict(self, rec: Recording, mode: str, horizon_s: float = 0.2) -> dict[str, np.ndarray]:
        if mode not in MODES:
            raise ValueError(f"unknown mode {mode!r}")
        kin = self.kinematics(rec)
        t = rec.t
        m, d = self._total()
        edge = int(round(float(self.options["edge_s"]) / rec.dt))
        if mode == "inverse_dynamics":
            # parallel filtering of a nonlinear law: the measured force is band-filtered (targets),
            # so the predicted force is the law evaluated on lightly filtered kinematics and then
            # band-filtered by the same filter. Filtering only the kinematics would compare a sharp
            # sign(v) step with the measured, smoothed one at every reversal.
            q, v, a = kin["q_l"], kin["v_l"], kin["a_l"]
            if d > 0:
                ts = t + d
                q, v, a = (np.interp(ts, t, x) for x in (q, v, a))
            b, a_f = self._filter(rec)
            # While the axis is stuck the force is held by static friction, undetermined by the law:
            # there the prediction is the measured force itself (F_stuck_filt, added below), the law
            # acts on the free samples only. Evaluated everywhere, the law's mismatch over a hold
            # (up to the Coulomb level) leaked into the neighbouring scored samples through the
            # band filter's IIR tails: a complete model left 0.022 N beside a 0.0007 N floor on a
            # noise-free commanded force (PD servo, seed 207), 99 % of it that leak.
            held = "F_stuck_filt" in kin and not self.options.get("score_standstill", False)
            free = (~kin["stuck"]).astype(float) if held else None
            tag = ("free",) if held else ()
            if d > 0:
                law = m * a + self._forces(q, v)
                f = filtfilt(b, a_f, law * free if held else law)
            else:  # the filter is linear: band-filtered contributions of each effect, cached by value
                f = m * self._filtered(kin, "_inertia", tag, lambda: a * free if held else a, b, a_f)
                form = self.options["gravity_form"]
                for n, p in self._effects.items():
                    inst = self._instances[n]
                    lin = getattr(inst, "linear_in", "")
                    if lin:  # force proportional to one parameter: filter the unit contribution once
                        unit = {**p, lin: 1.0}
                        f = f + p[lin] * self._filtered(
                            kin, n, tuple(sorted(unit.items())) + tag,
                            lambda n=n, u=unit: self._masked(self._instances[n].force(q, v, u, v_eps=0.0, form=form), free),
                            b, a_f)
                        continue
                    f = f + self._filtered(kin, n, tuple(sorted(p.items())) + tag,
                                           lambda n=n, p=p: self._masked(inst.force(q, v, p, v_eps=0.0, form=form), free),
                                           b, a_f)
            g = self._input_gain()
            if g != 1.0:
                f = f / g  # the recorded force that produced it
            if held:
                f = f + kin["F_stuck_filt"]
            if not self.options.get("score_standstill", False):
                f[kin["stuck_zone"]] = np.nan  # held by static friction: the force there is undetermined
            if edge > 0:
                f[:edge] = np.nan
                f[-edge:] = np.nan
            if d > 0:
                f[t + d > t[-1]] = np.nan
            if not np.isfinite(f).any():
                self._refuse_unscorable(rec, kin, edge)
            return {input_channel(self.axis): f}
        force = self._input_gain() * np.asarray(rec.channels[input_channel(self.axis)], dtype=float)
        if d > 0:
            force = np.interp(t - d, t, force)
        n = len(t)
        step = n if mode == "free_run" else max(1, int(round(horizon_s / rec.dt)))
        starts = np.arange(0, n, step)
        qs = kin["q_raw"][starts].astype(float)
        vs = kin["v"][starts].astype(float)
        out = np.full(n, np.nan)
        dt = rec.dt
        fc = self._effects.get("coulomb_friction", {}).get("Fc", 0.0) + self._effects.get(
            "stribeck_friction", {}).get("Fs", 0.0)
        v_eps = 2.0 * fc * dt / m
        for k in range(step):
            idx = starts + k
            ok = idx < n
            if not ok.any():
                break
            idx = idx[ok]
            out[idx] = qs[ok]
            acc = (force[idx] - self._forces(qs[ok], vs[ok], v_eps)) / m
            vs[ok] = vs[ok] + acc * dt
            qs[ok] = qs[ok] + vs[ok] * dt
        return {output_channel(self.axis): out}

    def _refuse_unscorable(self, rec: Recording, kin: Mapping[str, np.ndarray], edge: int) -> None:
        """Raise :class:`~shoulder_ros.analysis.data_check.RecordingError` for a recording whose every
        sample is unscored in inverse dynamics: each move between standstills is shorter than the band
        filter's reach around them (step or PRBS commands to a stiff servo: moves of a few tens of ms
        between holds), so the band-filtered force on every moving sample is made of held,
        undetermined force. Without it the scorer failed with a bare ValueError (a traceback)."""
        from shoulder_ros.analysis.data_check import RecordingError

        stuck, zone = kin["stuck"], kin["stuck_zone"]
        moving = float((~stuck).sum() * rec.dt)
        b, a = self._filter(rec)
        reach = filter_support_samples(b, a) * rec.dt
        runs = np.flatnonzero(np.diff(np.concatenate([[1], stuck.astype(int), [1]])) != 0).reshape(-1, 2)
        longest = float(max((e - s for s, e in runs), default=0) * rec.dt)
        raise RecordingError(
            f"{rec.source or 'recording'}: no sample left to score in inverse dynamics: the axis moves "
            f"{moving:.3g} s in all, its longest move between standstills lasts {longest:.3g} s, and every moving "
            f"sample is within {reach:.3g} s (the {self.options['id_filter_hz']:g} Hz band filter's reach) of a "
            f"standstill, where the held force is undetermined, or within {edge * rec.dt:.3g} s of the ends "
            f"(options.edge_s). Record moves longer than {2 * reach:.3g} s (slower or longer strokes than steps), "
            "use --mode short_horizon or free_run, or options.score_standstill: true")

    def check_candidate(self, rec: Recording, name: str, values: Mapping[str, float]) -> list[str]:
        """Flags that keep a candidate from being called found on this recording: a law periodic
        in the position (a ``period`` parameter) over a stroke of fewer than two periods cannot be
        told from a smooth position dependence (or from the offset)."""
        if getattr(self._instances.get(name), "input_gain", None) is not None and \
                "inertia.mass_or_inertia" not in set((self.options.get("fixed") or ())):
            return [f"{name}: a gain between the recorded and the acting force scales every force parameter alike; "
                    f"with the inertia free it cannot be identified (fix a known mass or force with options.fixed)"]
        period = values.get("period")
        if period is None or period <= 0:
            return []
        stroke = float(np.ptp(self.kinematics(rec)["q"]))
        if stroke < 2.0 * period:
            return [f"{name}: the position spans {stroke:.4g}, fewer than two periods of {period:.4g}: a periodic "
                    f"law cannot be told from a smooth position dependence here"]
        return []

    def one_direction_note(self, rec: Recording) -> str:
        """A note when the axis moves in one direction only: sign(q') is then the same constant as
        an offset on (nearly) every moving sample, so an offset, a Coulomb friction and a gravity
        of a vertical prismatic axis are one regressor and no fit can split them; whichever of
        them the model holds carries their sum. Judged on the moving samples (outside standstill
        zones and the edges): the other direction counts as present when its samples amount to
        at least one independent sample of the band (n_other x 2 f_c dt >= 1); fewer carry no
        information on the split. Empty when both directions are present."""
        kin = self.kinematics(rec)
        n = len(rec)
        moving = self._scored_moving(rec, kin)
        v = kin["v_l"][moving]
        if len(v) == 0:
            return ""
        pos, neg = int(np.count_nonzero(v > 0)), int(np.count_nonzero(v < 0))
        fc = min(float(self.options["id_filter_hz"]), 0.45 / rec.dt)
        if min(pos, neg) * 2.0 * fc * rec.dt >= 1.0 or n == 0:
            return ""
        way = "positive" if pos >= neg else "negative"
        held = [e for e in ("offset", "coulomb_friction", "directional_coulomb_friction") if e in self._effects]
        if self.options.get("gravity_form") == "prismatic" and "gravity" in self._effects:
            held.append("gravity")
        return (f"the axis moves in the {way} direction only ({max(pos, neg)} of {len(v)} moving samples, "
                f"{min(pos, neg)} the other way): an offset and a Coulomb friction Fc sign(q') are the same "
                f"constant here and cannot be separated; the model's "
                f"{' / '.join(held) if held else 'offset'} value is their sum (offset + Fc"
                f"{' + weight' if 'gravity' in held else ''}), not either alone. Moves in both directions "
                f"separate them")

    def _scored_moving(self, rec: Recording, kin: Mapping[str, np.ndarray]) -> np.ndarray:
        """The moving samples the fit scores: outside the standstill zones and ``edge_s`` from the ends."""
        edge = int(round(float(self.options["edge_s"]) / rec.dt))
        moving = ~kin["stuck_zone"]
        if edge > 0:
            moving[:edge] = False
            moving[-edge:] = False
        return moving

    def asymmetry_note(self) -> str:
        """A note when the model holds an offset: a Coulomb friction whose level differs between
        the directions, Fc+ sigma(q') for q' > 0 and Fc- sigma(q') for q' < 0, is
        (Fc+ + Fc-)/2 sign(q') + (Fc+ - Fc-)/2 |sign(q')|, and |sign(q')| = 1 on every moving
        (scored) sample: its asymmetry is the offset's regressor. Whatever the recording, the
        offset value carries offset + (Fc+ - Fc-)/2 (and ``directional_coulomb_friction`` beside
        an offset is collinear with it)."""
        if "offset" not in self._effects:
            return ""
        return ("an offset and the asymmetry of a Coulomb friction that differs between the directions, "
                "(Fc+ - Fc-)/2, are the same constant on every moving sample and cannot be separated: the "
                "offset value is offset + (Fc+ - Fc-)/2 and the Coulomb level the mean of the two directions "
                "(the force at rest, unscored, or a known offset in options.fixed would split them)")

    #: the diagnosis' resolution: a force left below this many noise floors is not told from noise
    #: (diagnose.UNEXPLAINED_FACTOR, repeated here to keep the family free of the engine)
    RESOLVED_FLOORS = 3.0

    def gravity_spring_note(self, rec: Recording) -> str:
        """A note when the model holds a rotary ``gravity`` and the recording's angles are too narrow
        to tell mgl sin q from a linear spring k q (plus a constant, which the offset takes): the part
        of sin q no straight line of q matches, least squares over the moving (scored) samples,
        times |mgl|, bounds the force by which gravity and the best spring differ (the other terms'
        refit only lowers it). Below ``RESOLVED_FLOORS`` x the effort's noise floor that difference is
        not resolved, so the fitted mgl is gravity or a spring or any smooth load of the angle alike
        (a spring k = 2 N m/rad over -0.36..0.51 rad was fitted as gravity mgl 1.61 (1.30-1.92) with
        the inertia 0.277 (0.167-0.387) for 0.4 kg m^2, 1.5x the floor, and no word). Empty
        otherwise: over wider angles (a spring over +-1.2 rad: 3.5-9.8x) the mismatch shows."""
        if self.options.get("gravity_form") != "rotary" or "gravity" not in self._effects:
            return ""
        mgl = abs(float(self._effects["gravity"].get("mgl", 0.0)))
        kin = self.kinematics(rec)
        moving = self._scored_moving(rec, kin)
        q = kin["q"][moving]
        if len(q) < 3 or mgl == 0.0 or np.ptp(q) == 0.0:
            return ""
        X = np.column_stack([q, np.ones_like(q)])
        coef, *_ = np.linalg.lstsq(X, np.sin(q), rcond=None)
        dev = float(np.sqrt(np.mean((np.sin(q) - X @ coef) ** 2)))
        floor = self.noise_floor(rec, input_channel(self.axis))
        if not floor > 0 or mgl * dev >= self.RESOLVED_FLOORS * floor:
            return ""
        return (f"over the angles this recording scores ({float(q.min()):.3g} to {float(q.max()):.3g} rad) gravity "
                f"mgl sin(q) and a linear spring k q + a constant differ by at most {mgl * dev:.3g} N m RMS "
                f"({mgl * dev / floor:.2g}x the noise floor, under the {self.RESOLVED_FLOORS:g}x resolved): gravity and a "
                f"spring (or any smooth load of the angle) cannot be separated here; the gravity value, and the "
                f"inertia fitted beside it, hold only if the load is gravity. Moves over a wider angle separate them")

    #: data-check warnings that scale fitted values without changing the fit's quality (a unit or a
    #: clock the recording cannot confirm): repeated on every diagnosis by :meth:`scale_warning_notes`
    SCALE_WARNINGS = ("effort_scale", "stamp_clock")

    @classmethod
    def scale_warning_notes(cls, rec: Recording) -> list[str]:
        """The recording check's warnings that every value hangs on (``rec.meta["check"]``, attached
        by ``check_and_clean``): an effort whose motion needs 300x+ the starting inertia (a force
        in mN over the whole file fits 1000x every force parameter and fits as well as in N) and a
        stamp clock off the receive clock (every time-derived value scales). The data cannot tell a
        unit or clock factor from the parameters' own scale; before, the warning was printed once
        among the check's notes and the diagnosis said nothing of it."""
        chk = (rec.meta or {}).get("check") or {}
        out = []
        for f in chk.get("findings") or ():
            if isinstance(f, dict) and f.get("severity") == "warning" and f.get("code") in cls.SCALE_WARNINGS:
                out.append(f"the recording check warned ({f.get('code')}, {f.get('channel')}): {f.get('message')}; "
                           "a unit or clock factor and the parameters' scale cannot be separated from the data: "
                           "every fitted value here is conditional on the units and clock being right")
        return out

    def scoring_notes(self, rec: Recording, mode: str) -> list[str]:
        """What the scoring leaves out and why (standstill samples in inverse dynamics), and what
        the recording cannot separate (:meth:`one_direction_note`, else :meth:`asymmetry_note`;
        :meth:`gravity_spring_note`)."""
        one_way = self.one_direction_note(rec)
        asym = "" if one_way else self.asymmetry_note()
        out = self.scale_warning_notes(rec) + [n for n in (one_way, asym, self.gravity_spring_note(rec)) if n]
        if mode != "inverse_dynamics" or self.options.get("score_standstill", False):
            return out
        kin = self.kinematics(rec)
        stuck = kin["stuck"]
        if not stuck.any():
            return out
        runs = int(np.count_nonzero(np.diff(stuck.astype(int)) == 1) + int(stuck[0]))
        extra = float((kin["stuck_zone"] & ~stuck).sum() * rec.dt)
        return out + [f"{stuck.sum() * rec.dt:.2f} s of standstill in {runs} span(s) not scored: the axis is held by "
                f"static friction there, so the force is not determined by any friction law of the velocity; "
                f"nor {extra:.2f} s next to them, where the band-filtered force is made of the held force "
                f"(the filter kernel's {FILTER_SUPPORT_MASS:.0%} half-width) (options.score_standstill: true "
                f"scores them)"]

    def correlate_signal(self, rec: Recording, effect: str) -> np.ndarray:
        kin = self.kinematics(rec)
        inst = self._instances[effect]
        p = self._effects.get(effect, self._classes[effect].info.defaults())
        return np.asarray(inst.correlate(kin["q"], kin["v"], kin["a"], p), dtype=float)

    def locate_signals(self, rec: Recording) -> dict[str, np.ndarray]:
        """Signals to bin the residual against: velocity, force, position."""
        kin = self.kinematics(rec)
        out = {"velocity": kin["v"], "position": kin["q"]}
        if "F" in kin:
            out["force"] = kin["F"]
        return out

    def clue_signals(self, rec: Recording) -> ClueSignals:
        """The clues' one axis (band-filtered position and velocity; rotary when the model says so:
        ``gravity_form: rotary`` with gravity, else the periodicity is searched over periods of the
        position) and the recorded force as its command."""
        kin = self.kinematics(rec)
        rotary = self.options.get("gravity_form") == "rotary" and "gravity" in self._effects
        cmds = {input_channel(self.axis): kin["F"]} if "F" in kin else {}
        return ClueSignals({self.axis: AxisSignals(kin["q"], kin["v"], bool(rotary))}, cmds)

    NOISE_BAND_FACTOR = LIGHT_FACTOR  # a sampled force's content above this x the band's cut-off ...
    NOISE_BAND_MAX_SHARE = 0.3  # ... (at most 0.3 fs) stands for what it does between its samples

    @staticmethod
    def _white_sigma(x: np.ndarray) -> float:
        """Standard deviation of the white noise on ``x``, robust to the signal and to sparse steps:
        the median absolute deviation of the third difference (a smooth signal's third difference is
        nearly zero at the sample rate; white noise's has variance 20 sigma^2)."""
        x = np.asarray(x, dtype=float)
        if len(x) < 8:
            return 0.0
        d3 = np.diff(x, 3)
        return float(1.4826 * np.median(np.abs(d3 - np.median(d3))) / np.sqrt(20.0))

    def _kinematic_gains(self, rec: Recording) -> tuple[float, float]:
        """(G_a, G_v): RMS band-filtered acceleration and velocity the inverse dynamics reads from
        unit white noise on the position (the light filter, two central differences, the band
        filter: the pipeline of :meth:`predict`), in 1/s^2 and 1/s per unit of position noise."""
        n = 2048
        x = np.zeros(2 * n + 1)
        x[n] = 1.0
        bl, al = self._filter(rec, LIGHT_FACTOR)
        b, a = self._filter(rec)
        v = np.gradient(filtfilt(bl, al, x, padlen=0), rec.dt)
        acc = np.gradient(v, rec.dt)
        return (float(np.sqrt(np.sum(filtfilt(b, a, acc, padlen=0) ** 2))),
                float(np.sqrt(np.sum(filtfilt(b, a, v, padlen=0) ** 2))))

    def noise_floor(self, rec: Recording, channel: str) -> float:
        """Expected RMS residual of a perfect model: ``noise:`` from the YAML if given (keys
        ``effort``/``position``), else estimated from the data.

        Effort (inverse dynamics): what the sensors put in band, sqrt(s_F^2 + s_K^2):

        - s_F: the force sensor's white noise in band, sigma_F sqrt(fc / (fs/2)), sigma_F robust
          (:meth:`_white_sigma`, the MAD of the third difference);
        - s_K: the position's noise (sigma_q: one quantum / sqrt 12, or the position's own white
          noise if larger) through the kinematics, sigma_q sqrt((M G_a)^2 + (Fv G_v)^2)
          (:meth:`_kinematic_gains`; M, Fv the model's).

        Until this round the floor was the force's whole content above the band, taken as white.
        That content is mostly the position loop's own reaction to its feedback (its steps at
        every encoder count, its corners), real force that M q'' matches in band: a 50 um encoder
        under a 15 Hz PD loop read a floor of 12 N where the true model leaves 0.99 N (s_F, s_K:
        0.42, 0.77 N), a 10 um one 2.44 N for 0.275 N, a 40 Hz loop 0.32 for 0.17 N; a missing
        viscous friction with 99.7 % held-out gain then read "at the floor" and was not added.
        A force not known to be held between its samples (``input_hold`` other than ``zoh``: a
        commanded torque logged from a faster loop, ``sample``; the EMPS method's ``none``) also
        varies between them, unseen: its content above
        ``NOISE_BAND_FACTOR`` x the band stands for that (the true model's residual read
        0.7-1.4x it at 250 Hz), and the floor is the larger of the two.
        Position: the content above fc, white, as before (the free-run modes' scale)."""
        field = channel.rsplit("/", 1)[-1]
        if field in self.noise:
            return float(self.noise[field])
        kin = self.kinematics(rec)
        fs = 1.0 / rec.dt
        fc = min(float(self.options["id_filter_hz"]), 0.45 * fs)
        if field == "effort" and "F" in kin:
            f = np.asarray(kin["F"], dtype=float)
            s_f = self._white_sigma(f) * np.sqrt(fc / (0.5 * fs))
            q = kin["q_raw"]
            d = np.abs(np.diff(q))
            nz = d[d > 0]
            sigma_q = max(float(np.min(nz)) / np.sqrt(12.0) if len(nz) else 0.0, self._white_sigma(q))
            m, _d = self._total()
            fv = float(self._effects.get("viscous_friction", {}).get("Fv", 0.0))
            ga, gv = self._kinematic_gains(rec)
            floor = float(np.hypot(s_f, sigma_q * np.hypot(m * ga, fv * gv)))
            if self.options.get("input_hold", "zoh") != "zoh":
                fh = min(self.NOISE_BAND_FACTOR * fc, self.NOISE_BAND_MAX_SHARE * fs)
                if fh > fc:
                    b, a = butter(int(self.options["filter_order"]), fh / (0.5 * fs))
                    hf = f - filtfilt(b, a, f)
                    floor = max(floor, float(np.sqrt(np.mean(hf ** 2)) * np.sqrt(fc / (0.5 * fs - fh))))
            return floor
        hf = kin["q_raw"] - kin["q"]
        return float(np.sqrt(np.mean(hf ** 2)) * np.sqrt(fc / (0.5 * fs - fc)))

    def to_config(self) -> dict[str, Any]:
        cfg: dict[str, Any] = {"model": "single_axis", "axis": self.axis,
                               "options": dict(self.options),
                               "effects": {n: {k: float(v) for k, v in p.items()} for n, p in self._effects.items()}}
        if self.noise:
            cfg["noise"] = dict(self.noise)
        if self.user_effect_paths:
            cfg["user_effects"] = list(self.user_effect_paths)
        return cfg


def simulate_closed_loop(family: SingleAxisFamily, t: np.ndarray, reference: np.ndarray, kp: float,
                         kv: float, force_noise_std: float = 0.0, position_quantum: float = 0.0,
                         position_noise_std: float = 0.0, substeps: int = 5,
                         seed: int = 0) -> Recording:
    """Synthetic recording of the family's axis under a PD position loop (like EMPS).

    The plant is the family's model (true effects, ``v_eps``-smoothed friction, ``substeps`` Euler
    sub-steps per sample); the controller sees the delayed, quantised, noisy position and its
    backward difference; the recorded effort is the applied force plus white noise of
    ``force_noise_std`` (current-sensor noise). Returns a Recording with the family's channels.
    """
    rng = np.random.default_rng(seed)
    t = np.asarray(t, dtype=float)
    dt = float(np.median(np.diff(t)))
    h = dt / substeps
    m, d = family._total()
    fc = family._effects.get("coulomb_friction", {}).get("Fc", 0.0) + family._effects.get(
        "stribeck_friction", {}).get("Fs", 0.0)
    v_eps = 2.0 * fc * h / m
    n = len(t)
    q_true = np.zeros(n)
    q_meas = np.zeros(n)
    f_app = np.zeros(n)
    q = np.array([float(reference[0])])
    v = np.zeros(1)
    q_true[0] = q[0]
    prev = None
    for k in range(n):
        q_true[k] = q[0]
        td = t[k] - d
        qm = np.interp(td, t[: k + 1], q_true[: k + 1]) if d > 0 else q[0]
        qm += position_noise_std * rng.standard_normal()
        if position_quantum > 0:
            qm = position_quantum * np.round(qm / position_quantum)
        q_meas[k] = qm
        vm = 0.0 if prev is None else (qm - prev) / dt
        prev = qm
        f = kp * (reference[k] - qm) - kv * vm
        f_app[k] = f
        for _ in range(substeps):
            acc = (f - family._forces(q, v, v_eps)) / m
            v = v + acc * h
            q = q + v * h
    f_rec = f_app + force_noise_std * rng.standard_normal(n)
    ax = family.axis
    return Recording(t, {input_channel(ax): f_rec, output_channel(ax): q_meas}, source="simulate_closed_loop",
                     meta={"true_effects": family.effects()})
