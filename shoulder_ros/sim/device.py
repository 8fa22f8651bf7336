"""The simulated device: plant stepping and sensor sampling, written once (no rclpy).

:class:`SimulatedDevice` is what a drive with encoders is to the driver: it holds the current
set-points (A, [motor_right, motor_left]) and the amplifier enable flag between writes, advances the
plant model by whole periods of ``dt_s`` under them (:meth:`advance`), and after each advance
samples the sensor model (:meth:`sample`: an
:class:`~shoulder_ros.control.state_estimation.EncoderReading` stamped on the device clock). Every
simulated device of the package uses it: the ``plant_sim`` node (behind the hardware topics), the
in-process emulator backend (:mod:`shoulder_ros.sim.emulator`) and the virtual experiments
(:mod:`shoulder_ros.analysis.virtual_experiment`), so a recording from any of them passed through
the same stepping code.

Device clock: ``device_time_ns`` = origin + simulated time, in integer ns (at an epoch of 1.8e9 s a
float of seconds resolves only 0.24 us, which made 1 ms stamps 0.99986 or 1.00010 ms apart);
``device_time_s`` is the same in seconds. The origin is fixed when the
device is created (or by :meth:`set_origin` before the first step): simulated time only advances
by the steps run, so when steps are dropped (the host could not keep real time) the device clock
slows down for every consumer of its samples; the drops are counted and logged as events
(:attr:`gaps`, device-time spans with a reason) for the recording to carry.

Torque: the plant gets K_t (of this model) times the held set-point current (an ideal current
amplifier at the model's level; the ``motor_electrical`` effect models the real current loop from
that command).

Applied set-point (the device's own report, as a drive reports torque actual, CiA 402 0x6077):
after every :meth:`advance` that ran steps, :attr:`applied` is an :class:`Applied` naming the
device time at which those steps started (ns, the stamp of the sample the driver last saw), how
many steps ran and the motor torques (N m, K_t x set-point current; 0 with the amplifiers
disabled) the integrator used in each of them, so a recording can carry the model input the plant
really used rather than the driver's guess of it (a set-point written twice before the device's
next sample: which one ran?). :meth:`take_applied` hands over the reports since the last call.

Output-side user effects (``Effect.transform_outputs``) act between the plant and the sensor model:
each sample's true signals go through them (:class:`~shoulder_ros.model.effects.outputs.StreamingOutputs`,
the same application as the analysis's replay) before they are measured, so every consumer (the
driver, the controller, the recording) sees what the sensors see; :attr:`outputs` and
:attr:`signals` stay the true signals. An output transform that does not declare the past it reads
(``output_memory_s``) cannot run sample by sample: the device is refused at creation with an
:class:`~shoulder_ros.model.effects.EffectError` naming the effect.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from shoulder_ros.control.state_estimation import EncoderReading
from shoulder_ros.model import ModelConfig, Plant, SensorModel, load_model
from shoulder_ros.model import layout as L
from shoulder_ros.model.effects.outputs import StreamingOutputs, output_transforms
from shoulder_ros.model.plant import PlantStream

__all__ = ["SimulatedDevice", "DeviceGap", "Applied", "format_gaps", "whole_periods"]


@dataclass(frozen=True)
class DeviceGap:
    """A span of device time (s, device clock) in which the device did not run in real time;
    ``steps``: the periods it dropped there."""

    t0_s: float
    t1_s: float
    reason: str
    steps: int = 0


@dataclass(frozen=True)
class Applied:
    """What the device applied over ``steps`` consecutive steps starting at device time
    ``stamp_ns`` (ns): motor torques ``torque_nm`` (N m, [right, left]) = K_t x ``current_a`` (A)
    when ``enabled``, else 0 (the amplifiers carry no current)."""

    stamp_ns: int
    steps: int
    current_a: tuple[float, float]
    enabled: bool
    torque_nm: tuple[float, float]


class SimulatedDevice:
    """Plant + sensor model stepped by whole periods under held set-points (see the module docstring).

    Args:
        model: a :class:`ModelConfig` or a model name/path for :func:`load_model`.
        dt_s: the step (s).
        seed: the sensor model's noise seed.
        initial_pitch_rad, initial_yaw_rad: the rest posture the plant starts in (rad).
        origin_s: device clock at simulated time 0 (s); ``origin_ns`` (ns), when given, instead.
    """

    GAP_LOG = 256  # gap spans kept for :meth:`take_gaps` (beyond: the oldest two are merged)
    APPLIED_LOG = 4096  # reports kept for :meth:`take_applied` (beyond: the oldest dropped)
    # drops with no step run between them extend one span (the device clock did not move)

    def __init__(self, model: ModelConfig | str, dt_s: float = 1e-3, *, seed: int = 0,
                 initial_pitch_rad: float = 0.0, initial_yaw_rad: float = 0.0, origin_s: float = 0.0,
                 origin_ns: int | None = None) -> None:
        self.cfg = load_model(model) if isinstance(model, str) else model
        if not dt_s > 0:
            raise ValueError("dt_s must be positive")
        self.dt_s = float(dt_s)
        self.plant = Plant(self.cfg)
        self.sensors = SensorModel(self.cfg, seed=seed)
        transforms = output_transforms(self.cfg)
        #: the output-side user effects applied before the sensor model (None: there are none)
        self.output_stream = (StreamingOutputs(transforms, L.OUTPUT_NAMES, "a streaming simulation (the closed "
                                               "loop of shoulder-sim record, the plant_sim node)")
                              if transforms else None)
        self.kt = self.cfg.robot.motor.torque_constant_nm_per_a
        self.link_encoders = bool(self.sensors.link_encoders)
        self.x = self.plant.rest_state(pitch_rad=initial_pitch_rad, yaw_rad=initial_yaw_rad)
        self._stream = self.plant.stream(self.dt_s)
        self.origin_ns = round(float(origin_s) * 1e9) if origin_ns is None else int(origin_ns)
        self.steps = 0  # steps run
        self.sim_time_s = 0.0  # simulated time (s): dt_s added per step
        self.dropped_steps = 0
        self.current_a = (0.0, 0.0)
        self.enabled = False
        self._y: list[float] = self._stream.outputs(self.x, 0.0, 0.0, False).tolist()
        self.gaps: list[DeviceGap] = []
        #: the latest run of steps (see the module docstring); None before the first step
        self.applied: Applied | None = None
        self._applied_log: list[Applied] = []

    # --- clock ------------------------------------------------------------------------------------
    @property
    def origin_s(self) -> float:
        """The device clock at simulated time 0 (s)."""
        return self.origin_ns * 1e-9

    @property
    def device_time_ns(self) -> int:
        """The device clock now (ns): origin + simulated time."""
        return self.origin_ns + round(self.sim_time_s * 1e9)

    @property
    def device_time_s(self) -> float:
        """:attr:`device_time_ns` in seconds."""
        return self.device_time_ns * 1e-9

    def set_origin(self, origin_s: float) -> None:
        """Fix the device clock's origin (s); only before the first step (the clock never jumps)."""
        if self.steps:
            raise RuntimeError("the device clock's origin is fixed once the device has stepped")
        self.origin_ns = round(float(origin_s) * 1e9)

    # --- command interface ------------------------------------------------------------------------
    def set_setpoint(self, current_a, enabled: bool) -> None:
        """Hold current set-points (A, [right, left]) and the enable flag from the next step on."""
        self.current_a = (float(current_a[0]), float(current_a[1]))
        self.enabled = bool(enabled)

    # --- stepping ---------------------------------------------------------------------------------
    def advance(self, n: int = 1, dropped: int = 0) -> None:
        """Run ``n`` steps under the held set-point; ``dropped`` periods the host could not run are
        counted and logged as a gap at the current device time (the device clock does not jump)."""
        if dropped > 0:
            self.dropped_steps += int(dropped)
            self._log_drop(int(dropped))
        kt = self.kt
        tau_r, tau_l = kt * self.current_a[0], kt * self.current_a[1]
        enabled = self.enabled
        stream = self._stream
        x = self.x
        if n > 0:
            self.applied = Applied(self.device_time_ns, int(n), self.current_a, enabled,
                                   (tau_r, tau_l) if enabled else (0.0, 0.0))
            self._applied_log.append(self.applied)
            if len(self._applied_log) > self.APPLIED_LOG:
                del self._applied_log[0]
        for _ in range(int(n)):
            x = stream.step(x, tau_r, tau_l, enabled, self.sim_time_s)
            self.sim_time_s += self.dt_s
            self.steps += 1
        if n > 0 and not np.all(np.isfinite(x)):
            raise RuntimeError(f"simulation diverged at t = {self.sim_time_s:.3f} s")
        self.x = x
        self._y = stream.outputs(x, tau_r, tau_l, enabled).tolist()

    def mark_gap(self, reason: str, wall_s: float) -> None:
        """Log a stall of ``wall_s`` seconds of the host at the current device time (the device
        clock was held; no step ran)."""
        t = self.device_time_s
        self._log_gap(DeviceGap(t, t + self.dt_s, f"{reason}:{wall_s * 1e3:.0f}ms"))

    def _log_drop(self, dropped: int) -> None:
        """``dropped`` periods at the current device time: one more span, or the last one extended
        when no step ran since it; no drop is ever lost from the log."""
        t = self.device_time_s
        last = self.gaps[-1] if self.gaps else None
        if last is not None and last.steps and t < last.t1_s + 0.5 * self.dt_s:
            n = last.steps + dropped
            self.gaps[-1] = DeviceGap(last.t0_s, t + self.dt_s, f"dropped_steps:{n}", n)
        else:
            self._log_gap(DeviceGap(t, t + self.dt_s, f"dropped_steps:{dropped}", dropped))

    def _log_gap(self, gap: DeviceGap) -> None:
        self.gaps.append(gap)
        if len(self.gaps) > self.GAP_LOG:  # merge the oldest two (their steps add up; none lost)
            a, b = self.gaps[0], self.gaps[1]
            n = a.steps + b.steps
            self.gaps[0:2] = [DeviceGap(a.t0_s, b.t1_s, f"dropped_steps:{n}" if n else f"{a.reason};{b.reason}", n)]

    def take_gaps(self) -> list[DeviceGap]:
        """The gaps logged since the last call (for diagnostics), oldest first."""
        out, self.gaps = self.gaps, []
        return out

    def take_applied(self) -> list[Applied]:
        """The :class:`Applied` reports since the last call, oldest first (at most
        :attr:`APPLIED_LOG`; a consumer that publishes after every advance sees one each time)."""
        out, self._applied_log = self._applied_log, []
        return out

    # --- state interface --------------------------------------------------------------------------
    @property
    def outputs(self) -> list[float]:
        """True signals after the latest step (``layout.OUTPUT_NAMES`` order, SI units)."""
        return self._y

    @property
    def signals(self) -> dict[str, float]:
        """True signals after the latest step, named (``<body>/<quantity>``)."""
        return PlantStream.as_signals(self._y)

    def sample_raw(self) -> list[float]:
        """The sensor model's measurement of the latest step at the current simulated time:
        counts (motor right, left [, link pitch, yaw]) then currents (A), :attr:`SensorModel.channels` order.
        Output-side user effects transform the true signals first (see the module docstring)."""
        y = self._y if self.output_stream is None else self.output_stream(self.sim_time_s, self._y)
        return self.sensors.sample_outputs(self.sim_time_s, y)

    def sample(self) -> EncoderReading:
        """:meth:`sample_raw` as an EncoderReading stamped with the device clock."""
        m = self.sample_raw()
        ns = self.device_time_ns
        if self.link_encoders:
            return EncoderReading(ns * 1e-9, np.array(m[:2], dtype=float), np.array(m[4:6]),
                                  np.array(m[2:4], dtype=float), ns)
        return EncoderReading(ns * 1e-9, np.array(m[:2], dtype=float), np.array(m[2:4]), None, ns)

    def describe(self) -> dict[str, str]:
        return {"device_model": str(self.cfg.name), "device_steps": str(self.steps),
                "device_dropped_steps": str(self.dropped_steps),
                "device_time_s": f"{self.device_time_s:.6f}"}


def format_gaps(gaps) -> str:
    """Gap events as the diagnostics value ``gaps``: ``t0:t1:reason`` items joined by ``;``
    (device-clock seconds; ``recording_from_bag`` reads them back). Nine decimals: a gap's start is
    the device time of a sample (``device_time_ns * 1e-9``), and the sample's stamp carries that
    time in ns; with six the origin's sub-microsecond part was rounded off, so a gap at the
    recording's first sample read back up to 0.5 us before it and fell outside the recording."""
    return ";".join(f"{g.t0_s:.9f}:{g.t1_s:.9f}:{g.reason}" for g in gaps)


def whole_periods(elapsed_s: float, dt_s: float) -> int:
    """Whole periods of ``dt_s`` in ``elapsed_s`` (tolerating float rounding of one part in 1e9)."""
    return int(math.floor(elapsed_s / dt_s + 1e-9))
