"""Output-side user effects (``Effect.transform_outputs``) applied the same way everywhere.

A user effect may transform the true signals into what the sensors see (an encoder offset or scale,
a delay, a play operator...). Three places apply these transforms, all through this module, so a
recording and its replay agree:

- the analysis's replay (:meth:`shoulder_ros.analysis.shoulder_family.ShoulderFamily.predict`):
  once over the simulated windows, with the re-set windows and the measured signals in the
  :class:`OutputContext`;
- the batch simulation (``shoulder-sim run``): once over the whole record;
- every streaming device (:class:`shoulder_ros.sim.device.SimulatedDevice`: the closed loop of
  ``shoulder-sim record``, the emulator backend, the ``plant_sim`` node): sample by sample
  (:class:`StreamingOutputs`), the transformed sample measured by the sensor model, so the
  controller sees what the sensors see.

The built-in ``sensor_delay`` is not applied here: the sensor model delays the measurements, and the
analysis applies it as an input delay.

**The context argument.** A transform written as ``transform_outputs(self, t_s, signals, values,
context=None)`` (or with ``**kwargs``) receives an :class:`OutputContext`: ``segments``, the
indices at which the state was re-set (the signals are not continuous across them: a transform
with memory restarts there), ``measured``, the measured signals on the same samples (None while a
recording is being made: the transform produces the measurement), and ``streaming``. A transform
with the older three-argument signature is called as before (one call over all samples), found by
inspection.

**Streaming.** On a streaming path the transform is called at every sample on the recent history
of true signals and only its last sample is used; that is exact for a causal transform whose output
at t depends only on the true signals in [t - m, t]. An effect declares m as the class attribute
``output_memory_s`` (0 for a memoryless transform: an offset, a scale; d for a delay of d seconds).
An effect that does not declare it (None, the default: the transform may read the whole record,
the future included, or the whole past, e.g. a play operator) is refused on a streaming path with
a one-line :class:`EffectError` naming it (:func:`check_streamable`).
"""
from __future__ import annotations

import inspect
import math
from dataclasses import dataclass, field
from typing import Mapping, Sequence

import numpy as np

from .base import Effect, EffectError

__all__ = ["OutputContext", "overrides_transform", "output_transforms", "accepts_context",
           "apply_output_transforms", "check_streamable", "StreamingOutputs"]


@dataclass(frozen=True)
class OutputContext:
    """What an output transform may need besides the true signals (see the module docstring).

    ``segments``: int indices into the sample arrays where a continuous stretch starts (the state
    was re-set from the measurements there; the first is 0). ``measured``: the measured signals on
    the same samples, named like the true signals (``<joint>/position`` rad, ``<joint>/velocity``
    rad/s, ``<motor>/current`` A: the measured effort / K_t), None while recording.
    ``streaming``: True when called on the recent history of a streaming path (only the last
    sample is used).
    """

    segments: np.ndarray = field(default_factory=lambda: np.zeros(1, dtype=np.int64))
    measured: Mapping[str, np.ndarray] | None = None
    streaming: bool = False

    def slices(self, n: int) -> list[slice]:
        """The segments as slices of arrays of length ``n``."""
        s = [int(i) for i in np.asarray(self.segments, dtype=np.int64) if 0 <= int(i) < n]
        if not s or s[0] != 0:
            s = [0] + s
        ends = s[1:] + [n]
        return [slice(a, b) for a, b in zip(s, ends) if b > a]


def overrides_transform(effect: Effect) -> bool:
    """True when the effect's class overrides :meth:`Effect.transform_outputs`."""
    return getattr(type(effect), "transform_outputs", Effect.transform_outputs) is not Effect.transform_outputs


def output_transforms(cfg) -> list[tuple[str, Effect, dict[str, float]]]:
    """The output-side user effects switched on in model ``cfg`` (a ``ModelConfig``), in library
    order: (name, effect, resolved values). Built-in effects are left out (see the module docstring)."""
    return [(name, eff, dict(cfg.effects[name])) for name, eff in cfg.library.items()
            if name in cfg.effects and not getattr(eff, "builtin", False) and overrides_transform(eff)]


_ACCEPTS: dict[object, bool] = {}  # transform function -> takes a context (inspection is slow per sample)


def accepts_context(effect: Effect) -> bool:
    """True when the effect's ``transform_outputs`` takes a ``context`` argument (or ``**kwargs``)."""
    fn = effect.transform_outputs
    key = getattr(fn, "__func__", fn)
    hit = _ACCEPTS.get(key)
    if hit is None:
        try:
            params = inspect.signature(fn).parameters
            hit = "context" in params or any(p.kind is inspect.Parameter.VAR_KEYWORD for p in params.values())
        except (TypeError, ValueError):
            hit = False
        _ACCEPTS[key] = hit
    return hit


def apply_output_transforms(transforms: Sequence[tuple[str, Effect, Mapping[str, float]]], t_s: np.ndarray,
                            signals: Mapping[str, np.ndarray], context: OutputContext | None = None
                            ) -> dict[str, np.ndarray]:
    """The true ``signals`` (name -> array on the sample times ``t_s``, s) after every transform in
    turn; a transform's result replaces the signals it returns (the others are kept). EffectError
    naming the effect when it fails or returns an array of the wrong length."""
    ctx = OutputContext() if context is None else context
    t = np.asarray(t_s, dtype=float)
    sig = dict(signals)
    for name, eff, vals in transforms:
        try:
            res = (eff.transform_outputs(t, sig, vals, context=ctx) if accepts_context(eff)
                   else eff.transform_outputs(t, sig, vals))
        except EffectError:
            raise
        except Exception as exc:  # the user's error, with the effect's name
            raise EffectError(f"user effect '{name}': transform_outputs failed: {type(exc).__name__}: {exc}") from exc
        if not isinstance(res, Mapping):
            raise EffectError(f"user effect '{name}': transform_outputs must return a dict of signals, "
                              f"got {type(res).__name__}")
        out = dict(sig)
        for k, v in res.items():
            a = np.asarray(v, dtype=float)
            if a.shape != t.shape:
                raise EffectError(f"user effect '{name}': transform_outputs returned '{k}' of shape {a.shape} "
                                  f"for {t.shape[0]} samples")
            out[k] = a
        sig = out
    return sig


def check_streamable(transforms: Sequence[tuple[str, Effect, Mapping[str, float]]], where: str) -> float:
    """The longest ``output_memory_s`` of ``transforms`` (s); EffectError (one line, naming the
    effect) for one that does not declare a finite, non-negative memory, which ``where`` (a
    streaming path) cannot apply."""
    mem = 0.0
    for name, eff, _ in transforms:
        m = getattr(eff, "output_memory_s", None)
        ok = isinstance(m, (int, float)) and not isinstance(m, bool) and math.isfinite(m) and m >= 0
        if not ok:
            raise EffectError(
                f"user effect '{name}' transforms the outputs but does not declare output_memory_s "
                f"(got {m!r}), so {where} cannot apply it sample by sample; set output_memory_s = 0 "
                f"for a memoryless transform or the seconds of past it reads, or leave the effect out "
                f"of this model (the analysis replay applies it over the whole record)")
        mem = max(mem, float(m))
    return mem


class StreamingOutputs:
    """The output transforms of a streaming device, one sample at a time (see the module docstring).

    ``names``: the order of the output rows (``layout.OUTPUT_NAMES``); ``where``: the path's name for
    the refusal message. Calling it with (t_s, row) returns the transformed row.
    """

    def __init__(self, transforms: Sequence[tuple[str, Effect, Mapping[str, float]]], names: Sequence[str],
                 where: str = "a streaming simulation") -> None:
        self.transforms = list(transforms)
        self.memory_s = check_streamable(self.transforms, where)
        self.names = tuple(names)
        self._T = np.empty(64)  # history: times (s) and rows, live in [_lo, _hi)
        self._Y = np.empty((64, len(self.names)))
        self._lo = self._hi = 0
        self._ctx = OutputContext(np.zeros(1, dtype=np.int64), None, True)

    def __call__(self, t_s: float, y: Sequence[float]) -> list[float]:
        """The transformed output row at time ``t_s`` (s) from the true row ``y`` (``names`` order).
        A second call at the same time replaces that sample (a device sampled twice between steps)."""
        t_s = float(t_s)
        T, Y, lo, hi = self._T, self._Y, self._lo, self._hi
        if hi > lo and T[hi - 1] == t_s:
            hi -= 1
        elif hi == len(T):  # full: move the live part to the front, grow when it fills the buffer
            n = hi - lo
            if n >= len(T) // 2:
                T2, Y2 = np.empty(2 * len(T)), np.empty((2 * len(T), Y.shape[1]))
            else:
                T2, Y2 = T, Y
            T2[:n], Y2[:n] = T[lo:hi], Y[lo:hi]
            T, Y, lo, hi = T2, Y2, 0, n
            self._T, self._Y = T, Y
        T[hi] = t_s
        Y[hi] = y
        hi += 1
        # keep the newest sample at or before t - memory and everything after it
        k = int(np.searchsorted(T[lo:hi], t_s - self.memory_s, side="right")) - 1
        lo += max(k, 0)
        self._lo, self._hi = lo, hi
        cols = Y[lo:hi].T.copy()  # a transform may write into its inputs: the history stays intact
        sig = {n: cols[i] for i, n in enumerate(self.names)}
        out = apply_output_transforms(self.transforms, T[lo:hi].copy(), sig, self._ctx)
        return [float(out[n][-1]) for n in self.names]
