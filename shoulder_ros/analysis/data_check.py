"""Check a recording before any verdict: refuse what no analysis can use, cut what is safe to cut,
and report the physics (standstills, saturation) the engine must know about.

:func:`check_recording` (pure numpy, no fitting) returns a :class:`CheckResult` of
:class:`Finding` s, each with a severity, the column (channel; ``t`` for the time column,
``meta:<key>`` for recording metadata), the first row and its time, and a one-line message.
:func:`clean_recording` applies the fixes the check offers and returns lines saying what it did;
nothing is cut or resampled silently.

Severities:

- ``error``: no verdict possible as the data stands. ``fix`` says whether :func:`clean_recording`
  can repair it (``cut``, ``resample``, ``drop``, ``repair``); without a fix, or with
  ``--no-clean``, the CLI refuses (exit 2).
- ``handled``: an error that :func:`clean_recording` repaired (``done`` says how).
- ``warning``: a verdict is possible but the data limits it (saturated input, mixed time bases).
- ``info``: physics, not a data fault (standstill segments).

Rules (N samples, periods dt_k = t_{k+1} - t_k, median period T):

- **Too short**: N < 3, or what a cut would keep is under ``MIN_KEEP_SAMPLES``.
- **Time**: non-finite time, or dt_k <= 0 (time going backwards: a time reset, two runs joined;
  or a duplicate stamp): a break (cut). 1/T outside [``MIN_RATE_HZ``, ``MAX_RATE_HZ``] = [20 Hz,
  100 kHz] is an implausible unit (refused, not guessed): a servo recording resolves the
  dynamics the models filter at 20 Hz (``id_filter_hz``), so it is sampled well above 20 Hz; a
  time column in ms gives 1 kHz data a "1 Hz" rate and a "duration" 1000x too long, in us or ns
  far worse. The message names the unit that would give a plausible rate.
- **Gaps**: dt_k > ``GAP_PERIODS`` T = 3.5 T (three or more samples missing; half a period of
  margin for jitter): a break (cut).
  1.5 T < dt_k <= 3.5 T (one or two samples missing) and jitter |dt_k / T - 1| > ``JITTER_TOL``
  = 1 % (the models step on a uniform grid; 1 % of a period is below any effect they resolve, and
  above the rounding of stamps stored in us at 1 kHz, 0.1 %) are repaired by resampling onto the
  uniform grid t_0 + k T (measurements linearly, model inputs ``motor_driver/applied``,
  ``motor_commands`` held, as :func:`shoulder_ros.io.bag_io.recording_from_bag` aligns bags).
  Except stamps that jitter around a uniform clock (receive times of uniform samples): with no
  sample missing, when the measured positions are ``STAMP_SNAP_RATIO`` = 4 x smoother on the
  uniform grid than on the stamps (:meth:`_Checker._stamp_roughness_ratio`; truly irregular
  samples read the reverse), the rows are put on the least-squares grid of the stamps as they are:
  interpolating them at the jittered stamps re-made the jitter as position error.
  Linear interpolation over at most 3 T errs by a T_gap^2 / 8: 1e-4 rad at 1 kHz and 1.8e-3 rad at
  250 Hz for 100 rad/s^2, below one count of a 1000 counts/rev encoder (6.3e-3 rad).
- **NaN/inf** in a channel the model uses (its inputs and outputs; every channel without a
  model): those rows are cut; a channel with no finite value at all is dropped when the model does
  not need it (an empty link-torque field), refused when it does.
- **Constant** (``constant_channel``): a channel the model needs whose finite values are all one
  number (a disconnected sensor, a column of the wrong signal, a stuck logger) is refused: a
  measured force or position is never exactly constant while anything is identified from it. A
  mechanism at rest over the whole recording (every position channel within its standstill band
  throughout, ``no_motion``) is refused too: no sample is scored.
- **Seams** (two runs joined): position is continuous and velocity bounded, so a step must agree
  with its neighbours: r_k = dq_k - (dq_{k-1} + dq_{k+1}) / 2 is a jump's size at a position jump
  and half the velocity change x T at a velocity jump, and of order a T^2 (plus quantisation and
  noise) otherwise. A seam is an isolated |r_k| above ``SEAM_RATIO`` = 10 x the largest |r| within
  ``SEAM_WINDOW_S`` = 10 ms (at least 5 samples) on either side (k +- 1 excluded, they carry the
  jump's own echo), above 10 x the channel's 99th percentile of |r|, and above the floor
  3 q + 8 s_r (q the encoder quantum: a noise-free quantised smooth motion never gives |r| > 1.5
  q; s_r the robust spread of r). A torque step changes the acceleration, not the velocity, and
  an impact is spread over the end stop's 30 Hz contact; a torque step from rest does give an
  isolated r (-a T^2/4 on two neighbours, same sign), so a seam also needs the sum of r over
  k-2..k+2, which telescopes to the change of acceleration x T^2/2, below half |r_k| + 2 q (a
  position or velocity jump leaves it ~0). A break (cut).
  The limit is physical: a velocity jump dv alone is seen only when dv T / 2 clears that floor
  (several encoder counts per sample: a fine encoder or a fast axis); joined runs almost always
  also jump in position, which is seen from a few counts. No r_k is judged on samples inside a
  measurement hole (``meta["measurement_holes"]``, below): its rows are a line between the hole's
  ends, with a kink at each end that is not a seam (and they are not scored).
- **Outliers**: a single sample out and back (steps A then B = -A within 25 %, both above the
  seam floor, the steps around them under a tenth): an encoder or logging glitch, not motion (it
  would need +-|A|/T^2 of acceleration within one period). Repaired by the mean of its two
  neighbours (up to 0.1 % of the samples; more is a faulty sensor, refused).
- **Units of angles** (shoulder model, or channels named as the shoulder contract): link
  angles are limited to +-65 deg = 1.134 rad (DESIGN, robot.yaml); beyond 1.6 rad the end stop
  (5000 N m/rad) would carry 2300 N m, 50x what both motors can apply at the link (2 x 9 x 20 A x
  0.123 N m/A = 44 N m), so |q_link| > ``LINK_ANGLE_MAX_RAD`` = 1.6 rad is not a link angle in rad
  (degrees if it fits +-72). Motors turn 9 (pitch +- yaw), a range of at most 9 x 4 x 1.134 = 40.8
  rad; a range above ``MOTOR_RANGE_FACTOR`` = 1.2 x that is refused. Small motions in degrees pass
  those bounds, so two scale tests follow: the encoder quantum found in the data against 2 pi /
  counts and 360 / counts (robot.yaml counts per rev), and the regression of the measured link
  angle on the one computed from the motors (Eqs. 1-6), slope 1 (compliance moves it by < 5 %;
  57.3 or 1/57.3 = degrees). A single axis of unknown kind (metres or radians) gets no unit test.
- **Saturated input**: a model input held at its extreme value (within 1e-9 relative) for a run
  of at least max(10 samples, 10 x the channel's median hold length): a clamp (torque or current
  limit). A step excitation's level is held about as long as its other levels, so it does not
  qualify. The mask is ``CheckResult.saturated``. ``info`` on ``motor_driver/applied`` (by the
  contract the torque after the limits, so still the right model input), a ``warning`` on any
  other input (``motor_commands``: a command before the limit over-states the input there). A
  noisy measured current at its limit is not exactly constant and is not detected.
- **Standstill** (physics, reported as ``info``): a position channel whose range over a window of
  ``STANDSTILL_S`` = 0.1 s stays within one encoder quantum q (noise-free quantised channel) or 6
  sigma of its noise (unquantised; sigma robust from second differences): |v| < q / 0.1 s, motion
  the encoder cannot tell from rest over the window. 0.1 s = 2 / 20 Hz, the time the 20 Hz
  identification low-pass needs to settle, so a shorter stop is smeared by the filter anyway. The
  mask of the whole mechanism at rest (every position channel the model uses) is
  ``CheckResult.standstill``, per joint ``standstill_by_channel`` (a motor stopped while the other
  turns); inverse dynamics must not score samples at rest against a sign(v) friction law.
- **Metadata** (bag recordings; keys filled by ``recording_from_bag`` or the recorder):
  ``bad_spans`` = [(t0, t1, reason), ...] in recording time (s): the samples strictly inside are
  cut (a stall the grid interpolated over, a clock jump); a span holding no sample (the device
  clock paused while the host caught up, so the samples around it are consecutive in device time)
  is reported as ``info`` and nothing is cut. ``measurement_holes`` (same form; stalls of
  ``joint_states`` while the input is the device's complete report): the rows inside are missing
  measurements on a known input, so the simulation through them is exact: they are kept and not
  scored (``CheckResult.unscored``, :func:`unscored_mask`; a warning naming the spans and rows),
  not cut. ``comparison_stalls`` (stalls of ``motor_driver/applied`` while it is kept only for
  comparison with the device's report): an ``info``, nothing cut. ``dropped_steps`` (plant
  diagnostics): the plant skipped periods, so input and output are misaligned by up to that many
  periods; without ``bad_spans`` locating them it is refused. ``topic_time_ranges`` =
  {topic: (first, last)} (s): the recorder stops every topic together, so last stamps more than
  ``CLOCK_TOL_PERIODS`` = 5 periods (and 10 ms) apart, with first stamps offset by the same
  amount (within 5 periods), mean topics on different clocks; ranges that do not overlap, the
  same: refused. ``time_base`` mixing header stamps and receive times across topics: a warning.
  ``counts``: fewer ``joint_states`` messages than grid samples (more than 0.1 %) means the bag
  alignment interpolated over gaps it does not locate: a warning. ``input`` (the model input's
  source, :func:`~shoulder_ros.io.bag_io.recording_from_bag`): an ``info`` naming the topic the
  input came from (``plant_sim/applied``, the device's own report, preferred; else
  ``motor_driver/applied``); on the driver's record, more than ``AMBIGUOUS_INPUT_SHARE`` = 0.1 %
  of its stamps carrying two or more different set-points (the device stepped with one of them,
  which is not recorded) is a warning naming the share and the rule the reader chose by.

- **Input misaligned** (``input_misaligned``; every joint with a model input effort and a measured
  ``joint_states/<joint>/effort``, e.g. K_t x the drive's sensed current; others are not looked
  at): the drive over the whole record is fitted as y[k] = sum_L h_L u[k-L] + alpha y[k-1] + b
  (L = 0..5: an ideal amplifier's one-period delay, a current loop's lag and gain error; the pole
  only when |alpha| < 0.9 and it fits better); then a shift s = -3..3 of the input that explains a
  row's level and increment within 3 sigma_inc while the record's own alignment misses the
  increment by 4 sigma_inc more is a vote for s (sigma_inc: the robust scale of the residual's
  increments on the rows where the prediction barely moves, the sensor's noise). Increments, not
  levels: a shift of a locally straight input equals an offset, which a slowly varying drive error
  (back-EMF, a voltage limit) also gives; only the input's fast content tells them apart. A vote
  needs the measurement to move by 4 sigma_inc (a saturated drive's flat output is not a shift).
  3 votes in 32 rows holding 80 % of the decided rows flag a span (false alarm <= C(32, 3)
  Phi(-4)^3 = 1.6e-10 per window and shift, ~6e-5 per 30 s 1 kHz two-motor recording; detail in
  :func:`input_lag_spans`). The rows are cut (an error with ``fix="cut"``, like a bad span), not
  left unscored: the model is simulated from the input, so a misaligned input corrupts the
  simulated state after it. Skipped before a resampling (the re-check does it). A shift where the
  input has no fast content (a smooth multisine, an axis at rest) is not found, nor one shorter than
  the 3 informative rows it needs.

- **Effort units and signs** (every finding names the channel and the row; refused, no fix: a
  wrong unit or sign is not cut away):

  - ``effort_unit`` (shoulder motor efforts, measured or input): |effort| beyond
    ``EFFORT_LIMIT_FACTOR`` = 2 x K_t I_max (2 x 2.46 N m, the driver's clip, robot.yaml) is not a
    torque in N m at this motor; the message names the conversion that brings it within the limit
    (a current in A: x K_t; mA or mN m: /1000) and, when the first rows are within it, the row the
    unit switched at. Clean closed-loop recordings stay under 1 x K_t I_max by construction (the
    driver clips there); noise on a measured effort is 1e-3 of it.
  - ``effort_sign`` (measured effort against its input): the drive model of *Input misaligned*
    has static gain +1 (K_t x the sensed current against the commanded torque); a gain below 0
    with R^2 > ``ALIGN_SIGN_R2`` = 0.5 is a column with its sign flipped (clean: gain 1.00, R^2
    0.996+). Single axis: the effort regressed on the motion (smoothed acceleration, velocity,
    sign(velocity), position, 1; a linear stand-in for f = M q'' + friction + gravity) dissipates
    energy through its friction terms: the fitted friction power sum v (Fv v + Fc sign v) is
    positive. Below zero by more than ``RELATION_SIGN_T`` = 5 standard errors, with a negative
    inertia (the acceleration coefficient) too, is a flipped sign. Clean recordings (27: pd_servo,
    250 Hz robot logs, open-loop steps, seeds 0-8): none flagged, friction power t >= +35; the
    same flipped: all 27 flagged. The inertia alone is loose on a light axis (-6.4 standard errors
    on a clean 0.02 kg m^2 servo of test_data_check), hence both.
  - ``effort_scale_change`` (single axis: a unit switched mid-file, e.g. N to mN from row k):
    the best split of the record into two such fits (two-phase regression on 400 block sums,
    each part 10 % of the rows and ``RELATION_MIN_MOTION_S`` = 0.5 s of motion; the row then
    refined and both parts refitted on exactly their rows); the inertia (acceleration
    coefficient) after the split over the one before, g, is 1 when force levels change (a
    standstill and a move, a load: the relation holds) and 1000 or 1/1000 for a unit change
    (990-1010 on the test cases). Flagged when |g| or 1/|g| > ``RELATION_SCALE_RATIO`` = 20,
    both inertias are determined (> ``RELATION_SIGN_T`` = 5 standard errors: a part with little
    motion gives a loose ratio, 0.0009 at 2 standard errors on a clean joined run) and the split
    removes 90 % of the single fit's squared residual. Clean recordings (pd_servo, 250 Hz robot
    logs, open-loop steps, seeds 0-8: 27 recordings) give 0.27 <= g <= 2.3, 1/4.5 of the
    threshold in log. A switch inside a standstill is dated to the standstill's first rows; one
    inside the first or last 0.5 s of motion, or a standstill at the start or end (no motion on
    one side), is not seen. The shoulder is covered by ``effort_unit`` (its gravity and coupling
    defeat the linear stand-in: clean inertia t-values of -15..+25).
  - ``effort_scale`` (single axis, a warning): the inertia of that fit against the model's
    starting ``inertia.mass_or_inertia``, beyond ``INERTIA_START_RATIO`` = 300 x either way (a
    force in mN or a current in mA over the whole file: 1000 x; clean recordings against a start
    within 2 x of the truth: 0.6-1.9 x, 18 recordings), when the fit's inertia is determined (5
    standard errors). A warning, not a refusal: a starting model that far off gives it too (the
    250 Hz rotary axes, 0.05-2 kg m^2, against a 50 kg start: 0.0014-0.032 x, a true statement).
  - ``angle_sign`` (shoulder): the link-motor slope of *Units of angles* at -1 (within the same
    0.8..1.25) is motor_right / motor_left swapped (yaw changes sign) or a reversed direction; a
    slope off 1 whose link instead follows the *other* link's angle from the motors (0.8..1.25) is
    named as shoulder_pitch / shoulder_yaw swapped.

A cut keeps the longest clean segment, and is applied only when it keeps at least
``MIN_KEEP_FRACTION`` = 80 % of the samples (typically a bad start or end): a shorter remainder is
a different experiment (other excitation) and the user chooses; the message names the longest
clean span so they can (``min_keep`` / ``--min-keep`` accepts a smaller share).
"""
from __future__ import annotations

import math
import time as _time
from dataclasses import dataclass, field
from typing import Any, Sequence

import numpy as np

from shoulder_ros.io.recording import Recording
from shoulder_ros.model.kinematics import MOTOR_TO_PULLEY

__all__ = ["Finding", "CheckResult", "RecordingError", "InputError", "check_recording", "clean_recording",
           "check_and_clean", "standstill_mask", "unscored_mask", "encoder_quantum", "MIN_KEEP_FRACTION",
           "LagSpans", "input_lag_spans"]

MIN_RATE_HZ = 20.0
MAX_RATE_HZ = 1.0e5
GAP_PERIODS = 3.5
MISSING_PERIODS = 1.5
JITTER_TOL = 0.01
SEAM_RATIO = 10.0
SEAM_WINDOW_S = 0.01
STANDSTILL_S = 0.1
LINK_LIMIT_RAD = math.radians(65.0)
LINK_ANGLE_MAX_RAD = 1.6
MOTOR_TO_LINK = MOTOR_TO_PULLEY  # motor turns per link turn (two 3:1 stages)
MOTOR_RANGE_FACTOR = 1.2
SATURATION_MIN_RUN = 10
CLOCK_TOL_PERIODS = 5.0
MIN_KEEP_FRACTION = 0.8
MIN_KEEP_SAMPLES = 100
#: model-input topics, best first: the device's own report of what it applied (plant_sim), the
#: driver's record of what it wrote, the controller's command before the limits
INPUT_TOPICS = ("plant_sim/applied", "motor_driver/applied", "motor_commands")
APPLIED_TOPICS = INPUT_TOPICS[:2]  # after the limits: a saturated value there is still the right input
#: share of the driver's applied stamps carrying two or more set-points above which the model input
#: is flagged (a warning): one stamp in a thousand changes no verdict, a tenth did (test_live_proof)
AMBIGUOUS_INPUT_SHARE = 0.001
#: input -> measurement alignment (``input_misaligned``, see the module docstring): the drive
#: model's taps (lags 0..ALIGN_MAX_LAG samples), the input shifts tried (samples), the vote margin
#: and the "explained" band (in units of the robust scale sigma of the drive model's residual), the
#: window (rows), the votes a window needs and the share of the decided rows they must hold, and the
#: least R^2 of the drive model for the check to apply
ALIGN_MAX_LAG = 5
ALIGN_MAX_SHIFT = 3
ALIGN_MARGIN = 4.0
ALIGN_EXPLAINED = 3.0
ALIGN_WINDOW = 32
ALIGN_MIN_VOTES = 3
ALIGN_AGREE = 0.8
ALIGN_MIN_R2 = 0.5
ALIGN_FIT_ROWS = 8000
ALIGN_MAX_POLE = 0.9
EFFORT_LIMIT_FACTOR = 2.0
RELATION_SMOOTH_S = 0.0125
RELATION_SCALE_RATIO = 20.0
RELATION_MIN_MOTION_S = 0.5
RELATION_SIGN_T = 5.0
ALIGN_SIGN_R2 = 0.5
INERTIA_START_RATIO = 300.0
#: least noise spread, relative to the level, that effort_scale_at_rest takes as a sensor's noise: a
#: noise-free held force's second differences are 0 or float round-off (1e-16 of the level), which
#: scales with the level and would pass any level change as a scale change
NOISE_MIN_SHARE = 1e-6
#: stamp clock against the bag's receive clock (``meta["stamp_clock_ratio"]``) beyond this factor
#: either way is warned: the live stack's plant clock ran 0.985-1.002x real time (demo runs), a rate
#: claimed wrong by a factor (2x, 10x) is far out; 25 % leaves room for a loaded simulation
STAMP_CLOCK_TOL = 1.25
#: stamps are taken as jittered receive times of uniform samples (and the rows snapped to the grid,
#: not interpolated) when the positions are this many times smoother on the uniform grid than on the
#: stamps; truly irregular samples read the reverse (>= 1: the grid adds v x the timing error)
STAMP_SNAP_RATIO = 4.0
SHOULDER_LINKS = ("shoulder_pitch", "shoulder_yaw")
SHOULDER_MOTORS = ("motor_right", "motor_left")


class InputError(ValueError):
    """Bad user input (a recording or a model file): the CLI prints ``lines`` and exits 2."""

    def __init__(self, message: str, lines: Sequence[str] | None = None):
        super().__init__(message)
        self.lines = list(lines) if lines else [message]


class RecordingError(InputError):
    """A recording that cannot be read or analysed (one line per reason in ``lines``)."""


@dataclass
class Finding:
    """One result of the check (see the module docstring for codes and severities)."""

    code: str
    severity: str  # "error" | "handled" | "warning" | "info"
    channel: str  # column name, "t", or "meta:<key>"
    message: str
    row: int | None = None
    time_s: float | None = None
    fix: str | None = None  # "cut" | "resample" | "drop" | None
    done: str = ""
    count: int = 0
    file_line: int | None = None  # line in the source file (CSV) holding ``row``

    def line(self, file: str = "") -> str:
        """``<file>: <column> row <k> (t=<s> s): <message>`` (one line)."""
        where = self.channel
        if self.row is not None:
            where += f" row {self.row}"
            paren = [f"line {self.file_line}"] if self.file_line is not None else []
            if self.time_s is not None and math.isfinite(self.time_s):
                paren.append(f"t={self.time_s:.6g} s")
            if paren:
                where += f" ({', '.join(paren)})"
        head = f"{file}: " if file else ""
        tail = f"; {self.done}" if self.done else ""
        return f"{head}{where}: {self.message}{tail}"

    def as_dict(self) -> dict[str, Any]:
        return {"code": self.code, "severity": self.severity, "channel": self.channel, "row": self.row,
                "t_s": self.time_s, "message": self.message, "fix": self.fix, "done": self.done,
                "count": self.count, "file_line": self.file_line}


@dataclass
class CheckResult:
    """Findings and masks of :func:`check_recording` for one recording."""

    source: str
    n: int
    period_s: float
    findings: list[Finding]
    standstill: np.ndarray  # bool (n,): every scored position channel at rest (the mechanism stopped)
    standstill_by_channel: dict[str, np.ndarray]
    saturated: np.ndarray  # bool (n,): a model input held at its extreme (clamp)
    keep: tuple[int, int]  # [i0, i1): the longest clean segment (the cut clean_recording makes)
    cut_rows: np.ndarray  # bool (n,): rows that cannot be used (NaN, bad spans)
    breaks: np.ndarray  # int: row indices where a new segment starts (gaps, seams, time resets)
    resample: bool
    drop_channels: list[str]
    quanta: dict[str, float]
    outliers: dict[str, np.ndarray] = field(default_factory=dict)  # channel -> rows repaired by interpolation
    thresholds: dict[str, Any] = field(default_factory=dict)
    elapsed_s: float = 0.0
    #: bool (n,): rows kept in the recording and simulated through but not scored (measurement
    #: holes on a known input, ``meta["measurement_holes"]``); None: none
    unscored: np.ndarray | None = None

    def blocking(self, clean: bool = True) -> list[Finding]:
        """Errors that refuse the recording: no fix, or any error when ``clean`` is False."""
        return [f for f in self.findings if f.severity == "error" and (not clean or f.fix is None)]

    def ok(self, clean: bool = True) -> bool:
        return not self.blocking(clean)

    @property
    def needs_cleaning(self) -> bool:
        return any(f.severity == "error" and f.fix for f in self.findings)

    def by_severity(self, *sev: str) -> list[Finding]:
        return [f for f in self.findings if f.severity in sev]

    def standstill_segments(self) -> list[tuple[int, int]]:
        return _runs(self.standstill)

    def as_dict(self, t: np.ndarray | None = None) -> dict[str, Any]:
        """JSON-able summary (index spans [i0, i1); times when ``t`` is given)."""
        def spans(mask: np.ndarray) -> dict[str, Any]:
            r = _runs(mask)
            out: dict[str, Any] = {"count": len(r), "samples": int(mask.sum()),
                                   "total_s": float(mask.sum() * self.period_s), "spans": [list(s) for s in r]}
            if t is not None and len(t) == self.n:
                out["spans_s"] = [[float(t[a]), float(t[b - 1])] for a, b in r]
            return out

        return {"ok": self.ok(True), "ok_without_cleaning": self.ok(False), "source": self.source,
                "samples": self.n, "period_s": self.period_s, "findings": [f.as_dict() for f in self.findings],
                "standstill": spans(self.standstill),
                "standstill_by_channel": {k: spans(v) for k, v in self.standstill_by_channel.items()},
                "saturated": spans(self.saturated),
                "unscored": spans(self.unscored if self.unscored is not None else np.zeros(self.n, dtype=bool)),
                "keep": list(self.keep), "resample": self.resample,
                "drop_channels": list(self.drop_channels), "quanta": dict(self.quanta),
                "thresholds": dict(self.thresholds), "elapsed_s": self.elapsed_s}


# ----------------------------------------------------------------------------------------- helpers
def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """[start, stop) index runs where ``mask`` is True."""
    m = np.asarray(mask, dtype=bool)
    if not m.any():
        return []
    d = np.diff(np.concatenate(([0], m.view(np.int8), [0])))
    starts, stops = np.flatnonzero(d == 1), np.flatnonzero(d == -1)
    return [(int(a), int(b)) for a, b in zip(starts, stops)]


def _rolling_max(x: np.ndarray, w: int) -> np.ndarray:
    """max(x[i:i+w]) for i = 0..len(x)-w (van Herk / Gil-Werman: two block scans, O(n)); NaN
    propagates (a window holding NaN gives NaN)."""
    n = len(x)
    nb = -(-n // w)
    pad = np.full(nb * w, -np.inf)
    pad[:n] = x
    blocks = pad.reshape(nb, w)
    pre = np.maximum.accumulate(blocks, axis=1).ravel()
    suf = np.maximum.accumulate(blocks[:, ::-1], axis=1)[:, ::-1].ravel()
    m = n - w + 1
    return np.maximum(suf[:m], pre[w - 1: w - 1 + m])


def _robust_std(x: np.ndarray, at_most: int = 20000) -> float:
    """1.4826 x the median absolute deviation (the std of a normal core), from at most
    ``at_most`` evenly strided finite samples (enough for the 1-2 significant digits used)."""
    x = x[:: max(1, len(x) // at_most)]
    x = x[np.isfinite(x)]
    if len(x) == 0:
        return 0.0
    return 1.4826 * float(np.median(np.abs(x - np.median(x))))


def encoder_quantum(x: np.ndarray) -> float:
    """The quantum of a quantised position channel (one encoder count in the channel's unit), or 0.

    The smallest steps between samples (those within 1.5x the 1st percentile of the nonzero
    steps) give the candidate; the channel counts as quantised when at least 98 % of its nonzero
    steps are integer multiples of it within 2 %.
    """
    x = np.asarray(x, dtype=float)
    x = x[np.isfinite(x)]
    if len(x) < 20:
        return 0.0
    d = np.abs(np.diff(x))
    scale = float(np.max(np.abs(x)))
    d = d[d > 1e-12 * max(scale, 1e-300)]
    if len(d) < 20:
        return 0.0
    k = len(d) // 100
    q0 = float(np.partition(d, k)[k])
    q = float(np.median(d[d <= 1.5 * q0]))
    if not q > 0:
        return 0.0
    r = d[:: max(1, len(d) // 20000)] / q  # 20,000 steps decide it
    if np.mean(np.abs(r - np.rint(r)) < 0.02) < 0.98:
        return 0.0
    return q


@dataclass
class LagSpans:
    """Result of :func:`input_lag_spans` for one input / measured-effort pair (rows are indices of
    the arrays given; ``spans`` are the rows to cut, [start, stop), with the local lag found there)."""

    lag: int  # the whole record's input -> measurement delay d (samples): the drive model's largest tap
    gain: float  # the drive model's static gain (sum of its taps; 1 for an exact torque constant)
    offset: float  # its offset (N m)
    sigma: float  # robust scale of y - model(u) (N m): the noise scale every threshold uses
    r2: float  # share of the measured effort's variance the drive model explains
    checked: bool  # False: the model explains too little (R^2 < ALIGN_MIN_R2, gain <= 0) or u is constant
    taps: list[float] = field(default_factory=list)  # the drive model's input taps h_0..h_max_lag
    pole: float = 0.0  # its pole alpha (0: a pure FIR, e.g. an ideal amplifier's delay)
    sigma_increment: float = 0.0  # robust scale of the residual's increments (N m): the votes' unit
    spans: list[tuple[int, int, int]] = field(default_factory=list)  # (start, stop, local lag)
    votes: int = 0  # rows voting for another lag inside the spans

    @property
    def rows(self) -> int:
        return sum(b - a for a, b, _ in self.spans)


def _window_sum(x: np.ndarray, w: int) -> np.ndarray:
    """sum(x[i:i+w]) for i = 0..len(x)-w (cumulative sums, O(n))."""
    cs = np.concatenate(([0], np.cumsum(x, dtype=np.int64)))
    return cs[w:] - cs[:-w]


def _lsq(X: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Least squares by the normal equations of the column-scaled regressors (a few columns, many
    rows: 10x faster than an SVD of X; the scaling keeps them well conditioned)."""
    sc = np.sqrt(np.einsum("ij,ij->j", X, X))
    sc[sc == 0] = 1.0
    Xs = X / sc
    return np.linalg.lstsq(Xs.T @ Xs, Xs.T @ y, rcond=None)[0] / sc


def _robust_fit(X: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray, float, np.ndarray]:
    """Least squares refitted once without the rows beyond 5 robust sigma: (coefficients,
    residuals, 1.4826 MAD of the residuals, the rows kept)."""
    coef = _lsq(X, y)
    r = y - X @ coef
    s0 = 1.4826 * float(np.median(np.abs(r - np.median(r))))
    keep = np.abs(r - np.median(r)) <= 5.0 * s0
    if s0 > 0 and keep.sum() > 4 * X.shape[1]:
        coef = _lsq(X[keep], y[keep])
        r = y - X @ coef
    else:
        keep = np.ones(len(y), dtype=bool)
    return coef, r, 1.4826 * float(np.median(np.abs(r - np.median(r)))), keep


def input_lag_spans(u: np.ndarray, y: np.ndarray, valid: np.ndarray | None = None,
                    segment: np.ndarray | None = None, max_lag: int = ALIGN_MAX_LAG,
                    max_shift: int = ALIGN_MAX_SHIFT) -> LagSpans | None:
    """Find where the input ``u`` (N m, the model input) is misaligned with the effort ``y`` the drive
    measured (N m, K_t x sensed current), both on the same uniform grid.

    1. The drive over the whole record: y[k] ~ sum_L h_L u[k-L] + alpha y[k-1] + b, L =
       0..``max_lag`` (least squares on at most ``ALIGN_FIT_ROWS`` strided rows, refitted once
       without the rows beyond 5 robust sigma, so misaligned spans and a saturated drive do not
       bend it; the pole alpha kept only when |alpha| < ``ALIGN_MAX_POLE`` and it fits better than
       the taps alone). An ideal current amplifier is a pure delay d (h_d = 1: d is then the lag
       minimising the residual of y[k] against u[k-d]); a current loop adds a lag (a first-order
       loop is the pole) and a gain error: no equality of y and u assumed. d is the largest tap.
       R^2 (over the kept rows, at least half of them) below ``ALIGN_MIN_R2``, a gain <= 0 or a
       constant input: not checked.
    2. The input part F[k] = sum_L h_L u[k-L] shifted by s samples (s = -``max_shift``..
       ``max_shift``, s != 0) predicts y[k] ~ alpha y[k-1] + b + F[k-s]; e_0, e_s are the residuals
       and D_0, D_s their increments (e[k] - e[k-1]). sigma_inc is 1.4826 MAD of D_0 on the rows
       where the prediction moves by at most its median step (there a drive model's errors, which
       grow with the input's changes, vanish: the sensor's noise, sqrt(2) x its level scale).
       Row k *votes for s* when s explains it (|D_s| and |e_s| <= ``ALIGN_EXPLAINED`` sigma_inc),
       the record's own alignment misses the increment by more (|D_0| - |D_s| >
       ``ALIGN_MARGIN`` sigma_inc) and the measurement moves (|y[k] - y[k-1]| > ``ALIGN_MARGIN``
       sigma_inc). It *votes against s* when the own alignment explains level and increment and s
       misses either by the margin. Increments, because a shift of a locally straight input is an
       offset, which a slowly varying drive error (back-EMF, a voltage limit) also makes: only the
       input's fast content tells a shift from it. The level condition and the moving measurement
       keep a drive off its model (saturated: flat while the input moves) from matching a shifted
       noisy input by chance.
    3. A window of ``ALIGN_WINDOW`` rows is flagged for s when it holds at least
       ``ALIGN_MIN_VOTES`` votes for s and they are at least ``ALIGN_AGREE`` of its votes for or
       against s. A run of flagged windows gives a span with its most voted shift s: from the row
       after the last vote against s before its first vote (at most a window earlier) to the first
       vote against s after its last (at most a window later), widened back by d rows to take in
       the input rows those measurements answer; consecutive spans of one shift with no vote
       against it between are one. The local lag is d + s.

    False alarms on aligned data (innovations n ~ N(0, sigma), increments D_0 ~ N(0, sigma_inc)):
    D_s = D_0 + (F[k] - F[k-s]) - (F[k-1] - F[k-1-s]) = D_0 + D; |D_0| - |D_0 + D| > 4 sigma_inc
    needs |D| > 4 sigma_inc and D_0 beyond -(|D| + 4 sigma_inc) / 2, so P(vote for s) <= Phi(-4)
    = 3.2e-5 per row (the level and moving conditions only lower it). Three votes among 32 rows:
    at most C(32, 3) p^3 = 1.6e-10 per window and shift if rows were independent (adjacent
    increments share a sample, which at most doubles the effective p); a 30 s 1 kHz record, 6
    shifts and 2 motors (3.6e5 windows): ~6e-5 per recording (5e-4 with p doubled). Detection: in
    a span where the input is shifted by s samples, D_s and e_s are noise and |D_0| is the change of
    the input's increments over s samples, so the rows where that change exceeds about 7
    sigma_inc vote; a span with fewer than 3 such rows within 32 rows (a smooth input, an axis at
    rest) is not found.

    ``valid``: rows usable (finite, not cut, measured); ``segment``: a segment id per row (rows of
    different segments, across a gap or seam, are never compared). Returns None when fewer than
    two windows of rows are usable. Vectorised numpy: about 5 ms of CPU for 30,000 rows.
    """
    u = np.asarray(u, dtype=float)
    y = np.asarray(y, dtype=float)
    n = len(y)
    nt = max_lag + 1
    if n != len(u) or n < 2 * ALIGN_WINDOW + nt + 2 * max_shift:
        return None
    uok = np.isfinite(u)
    yok = np.isfinite(y)
    if valid is not None:
        uok &= valid
        yok &= valid
    # rows k whose y[k] and u[k-max_lag..k] are usable and in one segment
    cs = np.concatenate(([0], np.cumsum(~uok, dtype=np.int64)))
    m = yok.copy()
    m[:max_lag] = False
    m[max_lag:] &= (cs[max_lag + 1:] - cs[:-max_lag - 1]) == 0
    if segment is not None:
        seg = np.asarray(segment)
        m[max_lag:] &= seg[max_lag:] == seg[:n - max_lag]
    if m.sum() < 2 * ALIGN_WINDOW:
        return None
    m[1:] &= yok[:-1]  # y[k-1]: the drive's own state
    m[0] = False
    rows = np.flatnonzero(m)
    if len(rows) < 2 * ALIGN_WINDOW:
        return None
    # the fit from at most ALIGN_FIT_ROWS evenly strided rows (8 coefficients; more rows change them
    # by less than the noise over sqrt(rows))
    fit = rows[:: max(1, len(rows) // ALIGN_FIT_ROWS)]
    uz = np.where(uok, u, 0.0)
    yz = np.where(yok, y, 0.0)
    Xm = np.empty((len(fit), nt + 2))
    for L in range(nt):
        Xm[:, L] = uz[fit - L]
    Xm[:, nt] = yz[fit - 1]
    Xm[:, nt + 1] = 1.0
    ym = y[fit]
    if float(np.ptp(Xm[:, 0])) == 0.0:
        return LagSpans(0, 0.0, 0.0, 0.0, 0.0, False)
    coef, r, s_arx, keep = _robust_fit(Xm, ym)
    Xf = Xm.copy()
    Xf[:, nt] = 0.0
    coef_f, r_f, s_fir, keep_f = _robust_fit(Xf, ym)
    # the pole only when it is a drive (|alpha| < ALIGN_MAX_POLE) that fits better than the taps
    # alone (a current loop slower than the taps span): a pole near 1 tracks y by itself and would
    # hide the input
    if not (abs(float(coef[nt])) < ALIGN_MAX_POLE and s_arx < s_fir):
        coef, r, keep = coef_f, r_f, keep_f
    h, alpha, b = coef[:nt], float(coef[nt]), float(coef[nt + 1])
    # R^2 over the rows the fit kept (a drive that cannot follow on a few rows, at its voltage limit,
    # still explains the others), counted as 0 unless it kept at least half of them
    yk, rk = ym[keep], r[keep]
    yc = yk - yk.mean()
    syy = float(yc @ yc)
    r2 = 1.0 - float(rk @ rk) / syy if syy > 0 and keep.mean() >= 0.5 else 0.0
    stable = abs(alpha) < 1.0
    d = int(np.argmax(np.abs(h)))
    gain = float(h.sum()) / (1.0 - alpha) if stable else 0.0
    out = LagSpans(d, gain, b, 0.0, r2, False, taps=[float(v) for v in h], pole=alpha)
    if not (stable and gain > 0 and r2 >= ALIGN_MIN_R2):
        return out
    sigma = 1.4826 * float(np.median(np.abs(r - np.median(r))))
    sigma = max(sigma, 1e-9 * float(np.max(np.abs(ym))), 1e-300)
    out.sigma, out.checked = sigma, True
    # the input's part of the prediction, F[k] = sum_L h_L u[k-L]; the drive's own part, alpha y[k-1] + b
    F = np.convolve(uz, h)[:n]
    F[~m] = np.nan
    own = np.empty(n)
    own[0] = b
    own[1:] = alpha * yz[:-1] + b
    yhat = own + F
    # increments of the residuals: a shift shows in the input's fast content, which a slowly varying
    # drive error (back-EMF, bus saturation) has not; an offset or a drift cancels
    e0 = y - yhat  # NaN off the usable rows: every comparison below is False there
    D0 = np.full(n, np.nan)
    D0[1:] = e0[1:] - e0[:-1]
    # the noise floor: the increments on the rows where the prediction barely moves (at most its
    # median step), where a drive model's errors, which grow with the input's changes (a lag, a
    # voltage limit), vanish and the sensor's noise is left
    dF = np.full(n, np.inf)
    dF[1:] = np.abs(F[1:] - F[:-1])
    pick = rows[1:][:: max(1, len(rows) // 20000)]
    dFp = dF[pick]
    fin = np.isfinite(dFp)
    quiet = pick[fin & (dFp <= np.median(dFp[fin]))] if fin.any() else pick[:0]
    sub = D0[quiet]
    sub = sub[np.isfinite(sub)]
    sd = 1.4826 * float(np.median(np.abs(sub - np.median(sub)))) if len(sub) > 2 * ALIGN_WINDOW else 0.0
    sd = max(sd, 1e-9 * float(np.max(np.abs(ym))), 1e-300)
    out.sigma_increment = sd
    A0 = np.abs(D0)
    band, margin, W = ALIGN_EXPLAINED * sd, ALIGN_MARGIN * sd, ALIGN_WINDOW
    ok0 = A0 <= band
    moves = np.zeros(n, dtype=bool)
    moves[1:] = np.abs(y[1:] - y[:-1]) > margin
    shifts = [s for s in range(-max_shift, max_shift + 1) if s != 0]
    cover = np.zeros(n, dtype=bool)
    support: dict[int, np.ndarray] = {}
    votes_in: dict[int, np.ndarray] = {}
    with np.errstate(invalid="ignore"):
        for s in shifts:
            es = np.full(n, np.nan)
            if s > 0:
                es[s:] = y[s:] - own[s:] - F[:-s]
            else:
                es[:s] = y[:s] - own[:s] - F[-s:]
            if segment is not None:
                same = np.zeros(n, dtype=bool)
                if s > 0:
                    same[s:] = seg[s:] == seg[:-s]
                else:
                    same[:s] = seg[:s] == seg[-s:]
                es[~same] = np.nan
            As = np.full(n, np.nan)
            As[1:] = np.abs(es[1:] - es[:-1])
            # a vote needs the measurement itself to move (|dy| > margin: a flat measurement that a
            # flat stretch of the shifted input "explains" is a drive that does not follow, at its
            # voltage limit, not a shift) and the shifted input to explain the level too (a drive
            # off its model has increments that a shifted noisy input matches by chance, not levels)
            vote = (As <= band) & (np.abs(es) <= band) & (A0 - As > margin) & moves
            # a vote against s: the record's own alignment explains the row's level and increment
            # and s misses by the margin in either (a level miss is evidence enough here: a drive
            # error does not make the record's own alignment look right)
            against = ok0 & (np.abs(e0) <= band) & ((As - A0 > margin) | (np.abs(es) - np.abs(e0) > margin))
            support[s] = against
            nv = int(vote.sum())
            if nv < ALIGN_MIN_VOTES:
                continue
            cv = _window_sum(vote, W)
            ca = _window_sum(against, W)
            flag = np.flatnonzero((cv >= ALIGN_MIN_VOTES) & (cv >= ALIGN_AGREE * (cv + ca)))
            if not len(flag):
                continue
            c = np.zeros(n + 1, dtype=np.int64)
            c[flag] += 1
            c[flag + W] -= 1
            cov_s = np.cumsum(c[:n]) > 0
            votes_in[s] = vote & cov_s
            cover |= cov_s
    if not votes_in:
        return out
    any_vote = np.logical_or.reduce(list(votes_in.values()))
    for a, bb in _runs(cover):
        v = np.flatnonzero(any_vote[a:bb]) + a
        if not len(v):
            continue
        first, last = int(v[0]), int(v[-1])
        counts = {s: int(vv[a:bb].sum()) for s, vv in votes_in.items()}
        s_loc = max(counts, key=counts.get)
        loc = d + s_loc
        # the span's ends: the nearest rows where the record's own alignment beats the local shift
        sup = np.flatnonzero(support[s_loc])
        i = int(np.searchsorted(sup, first)) - 1
        start = max(int(sup[i]) + 1 if i >= 0 else 0, first - W)
        j = int(np.searchsorted(sup, last, side="right"))
        stop = min(int(sup[j]) if j < len(sup) else n, last + W + 1)
        start = max(0, start - d)
        if out.spans and (start <= out.spans[-1][1] or (
                out.spans[-1][2] == loc and start - out.spans[-1][1] <= 4 * W
                and not support[s_loc][out.spans[-1][1]:start].any())):
            # overlapping after widening, or the same shift within 4 windows with nothing between to
            # say it ended (rows where the input is too smooth to tell): one span
            p0, _p1, pl = out.spans[-1]
            out.spans[-1] = (p0, stop, pl)
        else:
            out.spans.append((start, stop, loc))
        out.votes += sum(counts.values())
    return out


def _is_input(channel: str) -> bool:
    return channel.startswith(INPUT_TOPICS)


def _joint(channel: str) -> str:
    parts = channel.split("/")
    return parts[-2] if len(parts) >= 2 else channel


def _used_channels(rec: Recording, family: Any) -> tuple[list[str], set[str]]:
    """(channels the model reads, the ones it cannot do without). Without a model: every channel."""
    if family is None:
        return list(rec.channels), set()
    used: list[str] = []
    required: set[str] = set()
    try:
        ins = list(family.input_channels(rec))
        required |= set(ins)
        used += ins
        for m in getattr(family, "modes", lambda: ())():
            outs = family.output_channels(rec, m)
            if getattr(family, "kind", "") == "single_axis":
                required |= set(outs)
            used += outs
        if getattr(family, "kind", "") == "shoulder":
            required |= {f"joint_states/{m}/position" for m in SHOULDER_MOTORS}
            used += [f"joint_states/{m}/position" for m in SHOULDER_MOTORS]
    except Exception:  # noqa: BLE001 - a family that cannot name its channels: check everything
        return list(rec.channels), set()
    seen: list[str] = []
    for c in used:
        if c in rec.channels and c not in seen:
            seen.append(c)
    return seen, required


def _shoulder_sensors(family: Any) -> tuple[float, float]:
    """(motor, link) encoder counts per revolution: from the family's robot, else robot.yaml."""
    cfg = getattr(family, "cfg", None)
    if cfg is None:
        from shoulder_ros.model import load_model

        cfg = load_model("nominal")
    s = cfg.robot.sensors
    return float(s.motor_counts_per_rev), float(s.link_counts_per_rev)


# ------------------------------------------------------------------------------------------ checks
class _Checker:
    def __init__(self, rec: Recording, family: Any):
        self.rec = rec
        self.family = family
        self.t = np.asarray(rec.t, dtype=float)
        self.n = len(self.t)
        self.findings: list[Finding] = []
        self.cut_rows = np.zeros(self.n, dtype=bool)
        self.unscored = np.zeros(self.n, dtype=bool)
        self.breaks: set[int] = set()
        self.resample = False
        self.drop: list[str] = []
        self.quanta: dict[str, float] = {}
        self.outliers: dict[str, np.ndarray] = {}
        self.thresholds: dict[str, Any] = {}
        self.T = 0.0
        self.min_keep = MIN_KEEP_FRACTION
        self.used, self.required = _used_channels(rec, family)

    def add(self, code: str, severity: str, channel: str, message: str, row: int | None = None,
            fix: str | None = None, count: int = 0) -> Finding:
        ts = float(self.t[row]) if row is not None and 0 <= row < self.n else None
        first = (self.rec.meta or {}).get("csv_first_data_line")
        line = int(first) + row if isinstance(first, int) and row is not None and 0 <= row < self.n else None
        f = Finding(code, severity, channel, message, row, ts, fix, count=count, file_line=line)
        self.findings.append(f)
        return f

    # time ------------------------------------------------------------------------------------
    def time(self) -> bool:
        t = self.t
        if self.n < 3:
            self.add("too_short", "error", "t", f"{self.n} samples: nothing to analyse")
            return False
        bad = ~np.isfinite(t)
        if bad.any():
            k = int(np.flatnonzero(bad)[0])
            self.add("time_nonfinite", "error", "t", f"non-finite time ({int(bad.sum())} rows)", k, "cut",
                     int(bad.sum()))
            self.cut_rows |= bad
            self.breaks.update(int(i) for i in np.flatnonzero(bad))
        tf = np.where(bad, np.nan, t)
        dt = np.diff(tf)
        ok = np.isfinite(dt) & (dt > 0)
        if ok.sum() < 2:
            self.add("time_order", "error", "t", "time does not increase: no sample period")
            return False
        T = float(np.median(dt[ok]))
        self.T = T
        rate = 1.0 / T
        self.thresholds.update({"period_s": T, "gap_s": GAP_PERIODS * T, "jitter_tol": JITTER_TOL})
        if not MIN_RATE_HZ <= rate <= MAX_RATE_HZ:
            guess = ""
            for unit, f in (("ms", 1e-3), ("us", 1e-6), ("ns", 1e-9), ("min", 60.0), ("h", 3600.0)):
                if MIN_RATE_HZ <= 1.0 / (T * f) <= MAX_RATE_HZ:
                    guess = (f"; if t is in {unit}, the rate is {1.0 / (T * f):.4g} Hz and the duration "
                             f"{(t[-1] - t[0]) * f:.4g} s: convert t to seconds")
                    break
            self.add("time_unit", "error", "t",
                     f"median period {T:.4g} 's' = {rate:.4g} Hz over {t[-1] - t[0]:.4g} 's', outside the "
                     f"{MIN_RATE_HZ:g} Hz - {MAX_RATE_HZ:g} Hz of a servo recording{guess}", 0)
            return False
        back = np.flatnonzero(np.isfinite(dt) & (dt <= 0))
        if len(back):
            k = int(back[0])
            what = ("duplicate time stamp" if dt[k] == 0 else
                    f"time goes back by {-dt[k]:.6g} s (a time reset: two runs joined?)")
            self.add("time_backwards", "error", "t",
                     f"{what}; {len(back)} such rows" if len(back) > 1 else what, k + 1, "cut", len(back))
            self.breaks.update(int(i) + 1 for i in back)
        gaps = np.flatnonzero(ok & (dt > GAP_PERIODS * T))
        if len(gaps):
            k = int(gaps[np.argmax(dt[gaps])])
            self.add("gap", "error", "t",
                     f"{len(gaps)} gap(s) longer than {GAP_PERIODS:g} periods ({GAP_PERIODS * T:.4g} s); "
                     f"the largest {dt[k]:.4g} s, about {dt[k] / T - 1:.0f} samples missing", k + 1, "cut",
                     len(gaps))
            self.breaks.update(int(i) + 1 for i in gaps)
        rel = dt / T - 1.0
        small = ok & (dt <= GAP_PERIODS * T)
        jit = small & (np.abs(rel) > JITTER_TOL)
        if jit.any():
            k = int(np.flatnonzero(jit)[np.argmax(np.abs(rel[jit]))])
            miss = int((small & (dt > MISSING_PERIODS * T)).sum())
            lo, hi = np.percentile(dt[small], [1, 99])
            snap = ""
            if miss == 0 and bool(ok.all()) and float(dt.min()) > 0.5 * T:
                rho = self._stamp_roughness_ratio(T)
                self.thresholds["stamp_roughness_ratio"] = rho
                if rho is not None and rho < 1.0 / STAMP_SNAP_RATIO:
                    self.thresholds["stamp_snap"] = True
                    snap = (f"; the positions are {1 / rho:.3g} x smoother on the uniform grid t0 + k T than on "
                            "the stamps: the samples are uniform and the stamps jittered (receive times), so the "
                            "rows are put on the grid as they are, not interpolated")
            self.add("non_uniform", "error", "t",
                     f"non-uniform stamps: {int(jit.sum())} periods off the median {T:.6g} s by more than "
                     f"{100 * JITTER_TOL:g} % (1-99 % range {lo:.6g}..{hi:.6g} s, {miss} with 1-2 samples "
                     f"missing; worst {dt[k]:.6g} s){snap}", k + 1, "resample", int(jit.sum()))
            self.resample = True
        return True

    def _stamp_roughness_ratio(self, T: float) -> float | None:
        """RMS second difference of the measured positions' slopes on the uniform grid (t0 + k T)
        over the same on the stamps. Samples taken at their stamps (irregular sampling) are smooth
        on the stamps and rough on the grid (v x the timing error per row); samples taken on a
        uniform clock whose stamps jitter (receive times) the reverse: 0.018-0.08 for stamps
        jittered 5-20 % (1 kHz servo, 250 Hz robot log), 54 for samples truly taken 20 % off the
        grid. None without a measured position or any motion."""
        pos = [c for c in self.used if c.endswith("/position") and not _is_input(c)]
        t = np.asarray(self.t, dtype=float)
        tu = t[0] + np.arange(self.n) * T
        num = den = 0.0
        for c in pos:
            x = np.asarray(self.rec.channels[c], dtype=float)
            ru, rs = np.diff(np.diff(x) / np.diff(tu)), np.diff(np.diff(x) / np.diff(t))
            fin = np.isfinite(ru) & np.isfinite(rs)
            num += float(np.sum(ru[fin] ** 2))
            den += float(np.sum(rs[fin] ** 2))
        return math.sqrt(num / den) if den > 0 and num > 0 else None

    # values ----------------------------------------------------------------------------------
    def values(self) -> None:
        for c in self.rec.channels:
            x = np.asarray(self.rec.channels[c], dtype=float)
            if x.shape != self.t.shape:
                self.add("shape", "error", c, f"{x.size} values for {self.n} time stamps")
                self.drop.append(c)  # not looked at again (the error refuses the recording)
                continue
            bad = ~np.isfinite(x)
            fin = x[~bad]
            if c in self.required and len(fin) >= 3 and float(np.ptp(fin)) == 0.0:
                self.add("constant_channel", "error", c, f"all {len(fin)} finite values are {fin[0]:.6g}: a constant "
                         "column carries nothing to identify (a disconnected sensor, a wrong column, a stuck logger?)",
                         int(np.flatnonzero(~bad)[0]))
            if not bad.any():
                continue
            used = c in self.used
            if bad.all():
                if c in self.required:
                    self.add("empty_channel", "error", c, "no finite value, and the model needs this channel", 0)
                elif used:
                    self.add("empty_channel", "error", c, "no finite value", 0, "drop")
                    self.drop.append(c)
                else:
                    self.add("empty_channel", "info", c, "no finite value; not used by the model", 0)
                continue
            k = int(np.flatnonzero(bad)[0])
            runs = _runs(bad)
            kinds = sorted({"NaN" if math.isnan(v) else ("+inf" if v > 0 else "-inf") for v in x[bad][:1000]})
            longest = max(b - a for a, b in runs)
            msg = (f"{int(bad.sum())} non-finite value(s) ({'/'.join(kinds)}) in {len(runs)} run(s) "
                   f"(longest {longest} row(s))")
            if used:
                self.add("nonfinite", "error", c, msg, k, "cut", int(bad.sum()))
                self.cut_rows |= bad
            else:
                self.add("nonfinite", "info", c, msg + "; not used by the model", k, None, int(bad.sum()))

    # position channels -------------------------------------------------------------------------
    def _positions(self) -> list[str]:
        """Measured position channels (``joint_states/...`` when there are any: not references)."""
        pos = [c for c in self.used if c.endswith("/position") and not _is_input(c) and c not in self.drop]
        js = [c for c in pos if c.startswith("joint_states/")]
        return js or pos

    def positions(self) -> None:
        n = self.n
        win = max(5, int(round(SEAM_WINDOW_S / self.T)))
        self.standstill_by_channel: dict[str, np.ndarray] = {}
        nw = max(3, int(round(STANDSTILL_S / self.T)))
        self.thresholds.update({"seam_window_samples": win, "standstill_window_samples": nw,
                                "standstill_s": nw * self.T})
        for c in self._positions():
            x = np.asarray(self.rec.channels[c], dtype=float)
            q = encoder_quantum(x)
            self.quanta[c] = q
            d1 = np.diff(x)
            # seams ------------------------------------------------------------------------
            if len(d1) >= 2 * win + 3:
                r = np.full(len(d1), np.nan)
                r[1:-1] = d1[1:-1] - 0.5 * (d1[:-2] + d1[2:])
                if self.unscored.any():
                    # r_k spans samples k-1..k+2: none is judged across a measurement hole, whose rows
                    # are a line between its ends (a kink at each end, not a seam; not scored)
                    u = self.unscored.astype(np.int64)
                    cs = np.concatenate(([0], np.cumsum(u)))
                    k = np.arange(len(d1))
                    lo_, hi_ = np.clip(k - 1, 0, n), np.clip(k + 3, 0, n)
                    r[(cs[hi_] - cs[lo_]) > 0] = np.nan
                a = np.abs(r)
                fin = np.isfinite(a)
                sub = a[:: max(1, len(a) // 20000)]
                sub = sub[np.isfinite(sub)]
                p99 = float(np.percentile(sub, 99)) if len(sub) > 100 else 0.0
                floor = max(3.0 * q + 8.0 * _robust_std(r), SEAM_RATIO * p99,
                            1e-12 * max(float(np.nanmax(np.abs(x))), 1e-300))
                cand = np.flatnonzero(fin & (a > floor))
                # single-sample outliers (a spike out and back: steps A, B with B = -A, both above
                # the floor, the steps around them ten times smaller)
                A, B = d1[:-1], d1[1:]
                big = np.maximum(np.abs(A), np.abs(B))
                around = np.maximum(np.abs(np.r_[0.0, d1[:-2]]), np.abs(np.r_[d1[2:], 0.0]))
                with np.errstate(invalid="ignore"):
                    spike = ((np.abs(A) > floor) & (np.abs(B) > floor) & (A * B < 0) & (np.abs(A + B) <= 0.25 * big)
                             & (around < 0.1 * big))
                spikes = np.flatnonzero(spike) + 1  # sample index
                if len(spikes):
                    j = int(spikes[0])
                    f = self.add("outlier", "error", c,
                                 f"{len(spikes)} single-sample outlier(s) (an encoder or logging glitch: "
                                 f"{x[j]:.6g} between {x[j - 1]:.6g} and {x[j + 1]:.6g})", j,
                                 "repair" if len(spikes) <= 0.001 * n + 1 else None, len(spikes))
                    if f.fix is None:
                        f.message += "; too many to repair (a faulty sensor?)"
                    self.outliers[c] = spikes
                seams: list[int] = []
                near = set(int(v) for sp in spikes for v in range(sp - 3, sp + 2))
                for k in cand:
                    if int(k) in near:
                        continue
                    lo = a[max(0, k - win): max(0, k - 1)]
                    hi = a[k + 2: k + win + 1]
                    nb = np.concatenate((lo, hi))
                    nb = nb[np.isfinite(nb)]
                    m = float(nb.max()) if len(nb) else 0.0
                    # a force step from rest (a step or PRBS command) starts an acceleration a between
                    # two samples: r there is -a T^2/4 on two neighbours (same sign), not a jump's
                    # (-J/2, J, -J/2) or a velocity jump's (-dv T/2, +dv T/2). The sum of r over k-2..k+2
                    # telescopes to -(dd_{k+2} - dd_{k-2})/2 (dd the second difference of the steps):
                    # the change of acceleration x T^2 / 2, ~0 across a jump (within 2 quanta), a T^2/2
                    # across an acceleration step (before: 'seam ... two runs joined?' on every step
                    # of a step reference, pd_servo seeds 13/14, and the file refused)
                    w5 = r[max(0, k - 2): k + 3]
                    acc_step = abs(float(np.nansum(w5))) > 0.5 * a[k] + 2.0 * q
                    if a[k] > SEAM_RATIO * m and not acc_step and not (seams and k - seams[-1] <= 2):
                        seams.append(int(k))
                if seams:
                    k0 = seams[0]
                    self.add("seam", "error", c,
                             f"{len(seams)} seam(s): a step of {d1[k0]:.4g} where the neighbouring steps "
                             f"({d1[k0 - 1]:.4g}, {d1[k0 + 1]:.4g}) allow {floor:.3g} at most (two runs joined?)",
                             k0 + 1, "cut", len(seams))
                    self.breaks.update(k + 1 for k in seams)
            # standstill --------------------------------------------------------------------
            if q > 0:
                band = q * (1.0 + 1e-6)
            else:
                band = max(6.0 * _robust_std(np.diff(d1)) / math.sqrt(6.0), 1e-9 * max(float(np.nanmax(np.abs(x))), 1e-300))
            mask = np.zeros(n, dtype=bool)
            if n >= nw:
                rng = _rolling_max(x, nw) + _rolling_max(-x, nw)
                still = rng <= band  # windows holding NaN give NaN: False
                cs = np.concatenate(([0], np.cumsum(still)))
                idx = np.arange(n)
                # sample i is at rest if a resting window starts in [i - nw + 1, i]
                mask = (cs[np.minimum(idx + 1, len(still))] - cs[np.clip(idx - nw + 1, 0, len(still))]) > 0
            self.standstill_by_channel[c] = mask
            self.thresholds.setdefault("standstill_band", {})[c] = band

    def standstill(self) -> np.ndarray:
        """Every position channel at rest (the mechanism stopped); per joint in ``standstill_by_channel``."""
        masks = list(self.standstill_by_channel.values())
        if not masks:
            return np.zeros(self.n, dtype=bool)
        out = np.logical_and.reduce(masks)
        if self.n and out.all() and not any(f.code == "constant_channel" for f in self.findings):
            self.add("no_motion", "error", "position", f"the mechanism is at rest over the whole recording (every "
                     f"position channel within its standstill band, {self.n * self.T:.3g} s): no sample moves, so "
                     "nothing can be scored or identified", 0)
        segs = _runs(out)
        single = [(c, m) for c, m in self.standstill_by_channel.items() if m.any()]
        if segs or (len(masks) > 1 and single):
            tot = out.sum() * self.T
            where = ", ".join(f"{self.t[a]:.3g}-{self.t[b - 1]:.3g} s" for a, b in segs[:4])
            more = f" and {len(segs) - 4} more" if len(segs) > 4 else ""
            per = ", ".join(f"{_joint(c)} {m.sum() * self.T:.3g} s" for c, m in single) if len(masks) > 1 else ""
            self.add("standstill", "info", "position",
                     f"{len(segs)} standstill segment(s) of the whole mechanism, {tot:.3g} s in all "
                     f"({100 * out.mean():.1f} %){': ' + where + more if segs else ''}"
                     f"{'; at rest per joint: ' + per if per else ''} (|v| below one encoder count per "
                     f"{STANDSTILL_S:g} s): physics, not error; samples at rest are not scored against sign(v) "
                     "friction", segs[0][0] if segs else None, count=len(segs))
        return out

    # units of angles (shoulder) -----------------------------------------------------------------
    def angle_units(self) -> None:
        kind = getattr(self.family, "kind", None)
        ch = self.rec.channels
        names = {_joint(c) for c in ch}
        if kind not in (None, "shoulder") or not (set(SHOULDER_MOTORS) <= names or set(SHOULDER_LINKS) <= names):
            return
        pos = {j: np.asarray(ch[f"joint_states/{j}/position"], float) for j in (*SHOULDER_LINKS, *SHOULDER_MOTORS)
               if f"joint_states/{j}/position" in ch and f"joint_states/{j}/position" not in self.drop}
        try:
            cpr_m, cpr_l = _shoulder_sensors(self.family)
        except Exception:  # noqa: BLE001 - robot.yaml unavailable: skip the quantum test
            cpr_m = cpr_l = 0.0
        bad: set[str] = set()
        for j, x in pos.items():
            c = f"joint_states/{j}/position"
            fin = np.isfinite(x)
            if not fin.any():
                continue
            link = j in SHOULDER_LINKS
            k = int(np.nanargmax(np.abs(x)))
            if link and abs(x[k]) > LINK_ANGLE_MAX_RAD:
                deg = abs(x[k]) <= math.degrees(LINK_LIMIT_RAD) * 1.1
                self.add("angle_unit", "error", c,
                         f"link angle {x[k]:.4g} beyond {LINK_ANGLE_MAX_RAD:g} rad (limits +-65 deg = "
                         f"{LINK_LIMIT_RAD:.3f} rad): " + ("looks like degrees; convert to rad" if deg else
                                                           "not a link angle in rad"), k)
                bad.add(j)
                continue
            span = float(np.nanmax(x) - np.nanmin(x))
            lim = MOTOR_RANGE_FACTOR * MOTOR_TO_LINK * 4.0 * LINK_LIMIT_RAD
            if not link and span > lim:
                self.add("angle_unit", "error", c,
                         f"motor range {span:.4g} above the {lim:.3g} rad the link limits allow "
                         f"({MOTOR_TO_LINK:g} x (pitch +- yaw)): degrees, or not this robot", k)
                bad.add(j)
                continue
            cpr = cpr_l if link else cpr_m
            qd = self.quanta.get(c) or encoder_quantum(x)
            if cpr > 0 and qd > 0:
                q_rad, q_deg = 2 * math.pi / cpr, 360.0 / cpr
                if abs(qd / q_deg - 1.0) < 0.02:
                    self.add("angle_unit", "error", c,
                             f"encoder quantum {qd:.5g} = 360/{cpr:g} (degrees), not 2 pi/{cpr:g} = {q_rad:.5g} rad: "
                             "convert to rad", k)
                    bad.add(j)
        # scale of link angles against the motors (Eqs. 1-6)
        if all(m in pos for m in SHOULDER_MOTORS) and not bad:
            mr, ml = pos["motor_right"], pos["motor_left"]
            est = {"shoulder_pitch": (mr + ml) / (2 * MOTOR_TO_LINK), "shoulder_yaw": (mr - ml) / (2 * MOTOR_TO_LINK)}
            q_link_from_motor = 2 * math.pi / cpr_m / (2 * MOTOR_TO_LINK) if cpr_m else 0.0
            for j in SHOULDER_LINKS:
                if j not in pos:
                    continue
                y, xm = pos[j], est[j]
                ok = np.isfinite(y) & np.isfinite(xm)
                if ok.sum() < 10:
                    continue
                xm0 = xm[ok] - xm[ok].mean()
                y0 = y[ok] - y[ok].mean()
                span = float(xm0.max() - xm0.min())
                if span < max(50 * q_link_from_motor, 1e-3):
                    continue
                slope = float(np.sum(xm0 * y0) / np.sum(xm0 * xm0))  # no BLAS call (thread start-up)
                self.thresholds.setdefault("link_motor_slope", {})[j] = slope
                if -1.25 <= slope <= -0.8:
                    c = f"joint_states/{j}/position"
                    self.add("angle_sign", "error", c,
                             f"link angle = {slope:.4g} x the angle the motors give (Eqs. 1-6: +1): "
                             + ("the motor_right / motor_left columns look swapped (yaw = (right - left) / 18 "
                                "changes sign, pitch does not)" if j == "shoulder_yaw" else
                                "a motor direction or the pitch sign is reversed"), 0)
                elif not 0.8 <= abs(slope) <= 1.25:
                    c = f"joint_states/{j}/position"
                    deg = 180 / math.pi
                    other = est["shoulder_yaw" if j == "shoulder_pitch" else "shoulder_pitch"]
                    ok2 = ok & np.isfinite(other)
                    xo = other[ok2] - other[ok2].mean()
                    yo = y[ok2] - y[ok2].mean()
                    cross = float(np.sum(xo * yo) / np.sum(xo * xo)) if np.sum(xo * xo) > 0 else 0.0
                    why = ("the link looks like degrees" if abs(abs(slope) / deg - 1) < 0.15 else
                           "the motors look like degrees" if abs(abs(slope) * deg - 1) < 0.15 else
                           f"the shoulder_pitch / shoulder_yaw columns look swapped (it is {cross:.3g} x the "
                           "other link's angle from the motors)" if 0.8 <= abs(cross) <= 1.25 else
                           "wrong units, transmission ratio or encoder counts")
                    self.add("angle_unit", "error", c,
                             f"link angle = {slope:.4g} x the angle the motors give (Eqs. 1-6: 1): {why}", 0)

    # saturated input ---------------------------------------------------------------------------
    def saturation(self) -> np.ndarray:
        out = np.zeros(self.n, dtype=bool)
        for c in self.used:
            if not _is_input(c) or c in self.drop:
                continue
            u = np.asarray(self.rec.channels[c], dtype=float)
            fin = np.isfinite(u)
            if fin.sum() < SATURATION_MIN_RUN:
                continue
            hi, lo = float(np.max(u[fin])), float(np.min(u[fin]))
            scale = max(abs(hi), abs(lo))
            if scale == 0 or hi == lo:
                continue
            tol = 1e-9 * scale
            change = np.flatnonzero(np.abs(np.diff(u)) > tol) + 1
            starts = np.concatenate(([0], change))
            stops = np.concatenate((change, [self.n]))
            lens = stops - starts
            med = float(np.median(lens))
            need = max(SATURATION_MIN_RUN, 10.0 * med)
            vals = u[starts]
            ext = (np.abs(vals - hi) <= tol) | (np.abs(vals - lo) <= tol)
            sat = np.flatnonzero(ext & (lens >= need) & (np.abs(vals) > 0.5 * scale))
            if not len(sat):
                continue
            m = np.zeros(self.n, dtype=bool)
            for i in sat:
                m[starts[i]:stops[i]] = True
            out |= m
            i0 = int(sat[0])
            applied = c.startswith(APPLIED_TOPICS)
            self.add("saturated", "info" if applied else "warning", c,
                     f"held at its extreme {vals[i0]:.6g} for {len(sat)} run(s), {m.sum() * self.T:.3g} s in all "
                     f"(runs >= {need:.0f} samples; a torque or current limit): "
                     + ("the torque after the limit (the contract's motor_driver/applied), so still the right model "
                        "input" if applied else "a command recorded before the limit over-states the input there"),
                     int(starts[i0]), count=len(sat))
        return out

    # input / measurement alignment -----------------------------------------------------------------
    def input_alignment(self) -> None:
        """``input_misaligned``: spans where the model input is shifted against the effort the drive
        measured (:func:`input_lag_spans`), for every joint with both an input effort and a measured
        ``joint_states/<joint>/effort`` (others: silent). Skipped before a resampling (the lags are
        counted in samples; the re-check after cleaning does it).

        Cut, not unscored: the model is simulated from the input, so an input misaligned for even a
        few rows puts a wrong torque into the simulated state, which carries the error past the span
        (a measurement hole on a known input is the opposite case: the simulation through it is
        exact, so its rows are only not scored). The rows are cut like the other input faults; spans
        spread through the record leave no clean segment of ``min_keep`` and the recording is refused,
        naming the first span."""
        if self.resample or self.n < 2 * ALIGN_WINDOW:
            return
        valid = ~(self.cut_rows | self.unscored)
        brk = np.zeros(self.n, dtype=np.int64)
        for b in self.breaks:
            if 0 < b < self.n:
                brk[b] = 1
        seg = np.cumsum(brk)
        order = ("motor_driver/applied", "plant_sim/applied", "motor_commands")
        found: list[tuple[str, str, LagSpans]] = []
        info: dict[str, Any] = {}
        for yc in self.rec.channels:
            if not (yc.startswith("joint_states/") and yc.endswith("/effort")) or yc in self.drop:
                continue
            joint = _joint(yc)
            uc = next((f"{tp}/{joint}/effort" for tp in order if f"{tp}/{joint}/effort" in self.rec.channels
                       and f"{tp}/{joint}/effort" not in self.drop), None)
            if uc is None:
                continue
            y = np.asarray(self.rec.channels[yc], dtype=float)
            u = np.asarray(self.rec.channels[uc], dtype=float)
            if y.shape != self.t.shape or u.shape != self.t.shape:
                continue
            res = input_lag_spans(u, y, valid, seg)
            if res is None:
                continue
            info[joint] = {"input": uc, "lag": res.lag, "gain": res.gain, "sigma": res.sigma, "r2": res.r2,
                           "taps": res.taps, "pole": res.pole, "sigma_increment": res.sigma_increment,
                           "checked": res.checked, "rows": res.rows}
            if res.gain < 0 and res.r2 > ALIGN_SIGN_R2:
                # the drive measures the torque it was asked for: its static gain is K_t x (1 / K_t) ~ +1;
                # a negative gain explaining most of the variance is a sign flipped on one side
                self.add("effort_sign", "error", yc,
                         f"the measured effort follows the input {uc} with gain {res.gain:.3g} (R^2 {res.r2:.3f}): "
                         "one of the two columns has its sign flipped (the drive's gain is +1 for torques in the "
                         "same convention)", 0)
            if res.spans:
                found.append((uc, yc, res))
        if info:
            self.thresholds["input_alignment"] = {
                "per_joint": info, "margin_sigma": ALIGN_MARGIN, "explained_sigma": ALIGN_EXPLAINED,
                "window_rows": ALIGN_WINDOW, "min_votes": ALIGN_MIN_VOTES, "agree": ALIGN_AGREE,
                "max_lag": ALIGN_MAX_LAG, "max_shift": ALIGN_MAX_SHIFT}
        if not found:
            return
        t, T = self.t, self.T
        rows = np.zeros(self.n, dtype=bool)
        for _uc, _yc, res in found:
            for a, b, _l in res.spans:
                rows[a:b] = True
        spans = _runs(rows)
        a0, b0 = spans[0]
        uc, yc, res = min(found, key=lambda f: f[2].spans[0][0])
        per = "; ".join(
            f"{_joint(y_)}: {r.rows} rows in {len(r.spans)} span(s), lag {r.lag} over the record (gain "
            f"{r.gain:.3g}, sigma {r.sigma:.3g} N m), locally lag "
            + "/".join(str(v) for v in sorted({s[2] for s in r.spans}))
            for _u, y_, r in found)
        first_lag = res.spans[0][2]
        self.add("input_misaligned", "error", uc,
                 f"the input is misaligned with the measured effort ({yc}) on {int(rows.sum())} rows "
                 f"({100 * rows.mean():.2f} %) in {len(spans)} span(s), the first {t[a0]:.6g}..{t[b0 - 1]:.6g} s "
                 f"({b0 - a0} rows): the measured effort follows the input {res.lag} sample(s) later over the "
                 f"record ({res.lag * T * 1e3:.3g} ms) but {first_lag} sample(s) later there ({per}); a simulation "
                 "through a misaligned input is wrong after it (a plant stall or lost steps?)",
                 a0, "cut", len(spans))
        self.cut_rows |= rows

    # effort plausibility and the effort ~ motion relation ---------------------------------------
    def effort_limits(self) -> None:
        """``effort_unit`` (shoulder): a motor effort beyond ``EFFORT_LIMIT_FACTOR`` x K_t I_max (the
        driver's clip, robot.yaml) is not a torque in N m at this motor: mA, mN m (x1000) or a current
        in A (x 1/K_t) are the usual causes. The first row beyond the bound is named (a unit switched
        mid-file starts there)."""
        kind = getattr(self.family, "kind", None)
        if kind not in (None, "shoulder"):
            return
        chans = [c for c in self.rec.channels if c.endswith("/effort") and _joint(c) in SHOULDER_MOTORS
                 and c not in self.drop]
        if not chans:
            return
        try:
            cfg = getattr(self.family, "cfg", None)
            if cfg is None:
                from shoulder_ros.model import load_model

                cfg = load_model("nominal")
            m = cfg.robot.motor
            tmax = float(m.torque_constant_nm_per_a) * float(m.current_limit_a)
            kt = float(m.torque_constant_nm_per_a)
        except Exception:  # noqa: BLE001 - robot.yaml unavailable: no bound
            return
        if not tmax > 0:
            return
        lim = EFFORT_LIMIT_FACTOR * tmax
        self.thresholds["effort_limit_nm"] = lim
        for c in chans:
            x = np.asarray(self.rec.channels[c], dtype=float)
            with np.errstate(invalid="ignore"):
                over = np.abs(x) > lim
            if not over.any():
                continue
            k = int(np.flatnonzero(over)[0])
            peak = float(np.nanmax(np.abs(x)))
            ratio = peak / tmax
            # the conversions that bring the column within the limit (A-current x K_t first: the smaller)
            why = (f"a current in A instead of N m? (x K_t = {kt:.3g} N m/A gives a peak of {peak * kt:.3g} N m)"
                   if peak * kt <= lim else
                   f"x1000: mA or mN m instead of A-based N m? (/1000 gives a peak of {peak / 1000:.3g} N m)"
                   if peak / 1000.0 <= lim else
                   f"a current in mA? (x K_t / 1000 gives a peak of {peak * kt / 1000:.3g} N m)"
                   if peak * kt / 1000.0 <= lim else "wrong units or not this robot's motor")
            self.add("effort_unit", "error", c,
                     f"{int(over.sum())} rows beyond {lim:.3g} N m ({EFFORT_LIMIT_FACTOR:g} x K_t I_max = "
                     f"{tmax:.3g} N m, the driver's limit), peak {peak:.4g} N m = {ratio:.3g} x the limit: {why}"
                     + (f"; the first {k} rows are within the limit (a unit switched from row {k}?)" if k > 0
                        and not over[:k].any() and over[k:].mean() > 0.5 else ""), k, None, int(over.sum()))

    def _motion_features(self) -> tuple[np.ndarray, np.ndarray] | None:
        """Regressors of an effort on the motion: per position channel (block of 4 columns) the
        smoothed acceleration, velocity, sign(velocity) (0 within the standstill band), position;
        and 1. (X, the rows kept: finite, not cut, not unscored)."""
        pos = self._positions()
        if not pos or self.T <= 0:
            return None
        w = max(3, int(round(RELATION_SMOOTH_S / self.T)))
        ker = np.ones(w) / w
        cols: list[np.ndarray] = []
        ok = ~(self.cut_rows | self.unscored)
        for c in pos:
            x = np.asarray(self.rec.channels[c], dtype=float)
            ok &= np.isfinite(x)
            xf = np.where(np.isfinite(x), x, 0.0)
            xs = np.convolve(np.convolve(xf, ker, "same"), ker, "same")
            v = np.gradient(xs, self.T)
            a = np.gradient(v, self.T)
            band = (self.thresholds.get("standstill_band", {}).get(c) or 0.0) / STANDSTILL_S
            cols += [a, v, np.where(np.abs(v) > band, np.sign(v), 0.0), xs]
        edge = 2 * w
        ok[:edge] = False
        ok[-edge:] = False
        cols.append(np.ones(self.n))
        return np.column_stack(cols), ok

    def effort_model_sign(self) -> None:
        """``effort_sign`` (shoulder): the model-input efforts against the torques the model's rigid
        inverse dynamics needs for the measured motion (``family.predict(rec, "inverse_dynamics")``
        on its own targets; the nominal model when the check has none). The measured-vs-input gain of
        ``input_alignment`` is +1 when both columns of a motor are negated together (the measured
        effort still follows its input), and the linear stand-in of :meth:`effort_relation` does not
        hold on the shoulder (gravity, coupling); the dynamics do: clean recordings give a gain of
        +0.99..1.00 with R^2 0.99+ (shoulder_pd_moves seeds 1-8), so a gain below 0 with R^2 >
        ``ALIGN_SIGN_R2`` = 0.5 is an effort convention of the opposite sign (a wrong model leaves
        R^2 low or the gain positive: it does not predict the torque's negative). Skipped when the
        model offers no inverse dynamics (elastic or user torque effects) or its prediction fails on
        this recording (the other checks report why)."""
        kind = getattr(self.family, "kind", None)
        if kind not in (None, "shoulder") or self.resample:
            return
        chans = [f"motor_driver/applied/{m}/effort" for m in SHOULDER_MOTORS]
        if not all(c in self.rec.channels and c not in self.drop for c in chans):
            return
        try:
            fam = self.family
            if fam is None:
                from shoulder_ros.analysis.families import load_family

                fam = load_family("nominal")
            if "inverse_dynamics" not in fam.modes():
                return
            pred = fam.predict(self.rec, "inverse_dynamics")
            targ = fam.targets(self.rec, "inverse_dynamics")
        except Exception:  # noqa: BLE001 - a recording the model cannot read: the other checks say why
            return
        info: dict[str, Any] = {}
        for c in chans:
            if c not in pred or c not in targ:
                continue
            x, y = np.asarray(pred[c], dtype=float), np.asarray(targ[c], dtype=float)
            ok = np.isfinite(x) & np.isfinite(y) & ~(self.cut_rows | self.unscored)
            if ok.sum() < 200:
                continue
            xs, ys = x[ok] - x[ok].mean(), y[ok] - y[ok].mean()
            if not (xs @ xs > 0 and ys @ ys > 0):
                continue
            g = float(xs @ ys / (xs @ xs))
            r2 = float(1.0 - np.sum((ys - g * xs) ** 2) / np.sum(ys ** 2))
            info[c] = {"gain": g, "r2": r2}
            if g < 0 and r2 > ALIGN_SIGN_R2:
                self.add("effort_sign", "error", c,
                         f"this input effort is the model's inverse-dynamics torque for the measured motion times "
                         f"{g:.3g} (R^2 {r2:.3g}; clean recordings +1): its sign is flipped (every effort column of "
                         "this motor negated together leaves the measured-vs-input gain at +1); fix the sign "
                         "convention", int(np.flatnonzero(ok)[0]))
        if info:
            self.thresholds["effort_model_gain"] = info

    def effort_scale_at_rest(self) -> None:
        """``effort_scale_change`` inside a standstill (single axis): a unit switched while the axis is
        at rest. The motion relation of :meth:`effort_relation` needs motion on both sides of the
        switch, so a switch in the first or last standstill of a file (no motion before or after it)
        was not seen, and one in a middle standstill was dated to the standstill's first rows. At rest
        the effort is a held force plus the sensor's noise; a unit switch multiplies both by the same
        factor g at one row, so on the two sides of it the noise scale (the robust spread of the
        second difference, which a held level or a slow ramp of the integral action does not reach)
        and the level (median |effort|) change by g together. Blocks of ``w`` rows (0.05 s, at least
        50) within each standstill are compared with their next and next-but-one (a switch inside a
        block mixes it): flagged when both ratios pass ``RELATION_SCALE_RATIO`` = 20 the same way and
        agree within 3x. The noise scale of a block of w rows has a relative standard error of about
        1.2 / sqrt(w / 2) (the MAD's efficiency, second differences correlated over 2 rows): 0.24 at
        w = 50, so ln 20 = 3.0 is 9 standard errors of the log ratio of two blocks (sqrt 2 x 0.24):
        clean recordings (pd_servo, 250 Hz robot logs, open-loop steps) stay under 3x. The row is
        the split of the pair's rows that maximises the two-part Gaussian likelihood (a level and a
        spread per part). A noise-free held force (a commanded effort with the axis still: second
        differences 0, or float round-off below ``NOISE_MIN_SHARE`` = 1e-6 of the level) gives no
        scale and is not judged."""
        kind = getattr(self.family, "kind", None)
        shoulder = kind == "shoulder" or any(_joint(c) in SHOULDER_MOTORS for c in self.rec.channels)
        if shoulder or kind not in (None, "single_axis") or self.resample:
            return
        pos = self._positions()
        rest = self.standstill_by_channel.get(pos[0]) if pos else None
        if rest is None or not rest.any():
            return
        w = max(50, int(round(0.05 / self.T))) if self.T > 0 else 50
        ok_all = rest & ~(self.cut_rows | self.unscored)
        self._scale_flagged: set[str] = set()
        worst: dict[str, float] = {}
        for c in [c for c in self.used if c.endswith("/effort") and c not in self.drop]:
            y = np.asarray(self.rec.channels[c], dtype=float)
            ok = ok_all & np.isfinite(y)
            best = (0.0, None)
            for a, b in _runs(ok):
                nb = (b - a) // w
                if nb < 2:
                    continue
                blocks = [y[a + i * w:a + (i + 1) * w] for i in range(nb)]
                sig = np.array([1.4826 * float(np.median(np.abs(np.diff(x, 2) - np.median(np.diff(x, 2)))))
                                for x in blocks])
                lev = np.array([float(np.median(np.abs(x))) for x in blocks])
                for i in range(nb):
                    for j in (i + 1, i + 2):
                        if j >= nb or not (lev[i] > 0 and lev[j] > 0 and sig[i] > NOISE_MIN_SHARE * lev[i]
                                           and sig[j] > NOISE_MIN_SHARE * lev[j]):
                            continue  # no noise (a noise-free or quantised held force): no scale to compare
                        rs, rl = math.log(sig[j] / sig[i]), math.log(lev[j] / lev[i])
                        if abs(rs) > abs(best[0]):
                            best = (rs, (a, i, j, rl))
            worst[c] = math.exp(abs(best[0]))
            if best[1] is None:
                continue
            rs, (a, i, j, rl) = best
            lim = math.log(RELATION_SCALE_RATIO)
            if not (abs(rs) > lim and abs(rl) > lim and rs * rl > 0 and abs(rs - rl) < math.log(3.0)):
                continue
            lo, hi = a + i * w, a + (j + 1) * w
            seg = y[lo:hi]
            cand = np.arange(5, len(seg) - 5)

            def nll(x: np.ndarray) -> float:
                return len(x) * math.log(max(float(np.mean((x - np.median(x)) ** 2)), 1e-300))

            k = lo + int(cand[int(np.argmin([nll(seg[:m]) + nll(seg[m:]) for m in cand]))])
            before, after = np.abs(y[max(lo, k - w):k]), np.abs(y[k:min(hi, k + w)])
            g = float(np.median(after) / np.median(before)) if np.median(before) > 0 else math.exp(rs)
            big = max(g, 1 / g) > 300
            self._scale_flagged.add(c)
            self.add("effort_scale_change", "error", c,
                     f"while the axis is at rest its effort changes scale by {g:.4g} x from row {k} on (its level; its noise "
                     f"spread {math.exp(rs):.4g} x on the 0.05 s blocks around it: a held force "
                     "changes level, not its noise): a unit switched mid-file "
                     f"({'N to mN or A to mA' if big else 'a scale change'}?); fix the column's units", k)
        if worst:
            self.thresholds["effort_scale_at_rest"] = worst

    def effort_relation(self) -> None:
        """``effort_scale_change`` and ``effort_sign``: every effort channel the model uses (input or
        measured) regressed on the motion (:meth:`_motion_features`, a linear stand-in for
        f = M q'' + friction + gravity: no model needed).

        Scale change and sign: the rules of the module docstring (*Effort units and signs*)."""
        kind = getattr(self.family, "kind", None)
        shoulder = kind == "shoulder" or any(_joint(c) in SHOULDER_MOTORS for c in self.rec.channels)
        if shoulder or kind not in (None, "single_axis"):
            return  # the shoulder's motor efforts: effort_limits (a linear stand-in misses its gravity and coupling)
        eff = [c for c in self.used if c.endswith("/effort") and c not in self.drop]
        if not eff or self.resample:
            return
        feat = self._motion_features()
        if feat is None:
            return
        X0, ok0 = feat
        pos = self._positions()
        moving = ~self.standstill_by_channel.get(pos[0], np.zeros(self.n, bool)) if pos else np.ones(self.n, bool)
        info: dict[str, Any] = {}
        for c in eff:
            if c in getattr(self, "_scale_flagged", ()):
                continue  # a unit switched at rest (effort_scale_at_rest): no one relation holds
            y0 = np.asarray(self.rec.channels[c], dtype=float)
            ok = ok0 & np.isfinite(y0)
            if ok.sum() < 200:
                continue
            idx = np.flatnonzero(ok)
            # the own acceleration: the joint's column block (its position channel among pos)
            j = _joint(c)
            pj = next((i for i, p in enumerate(pos) if _joint(p) == j), 0 if len(pos) == 1 else None)
            X, y = X0[idx], y0[idx]
            # y itself, not smoothed: a smoothed y would leak a unit switch into the rows before it
            # (the features are smoothed symmetrically: no phase between them and y)
            ys = y
            sc = np.sqrt(np.einsum("ij,ij->j", X, X))
            sc[sc == 0] = 1.0
            Xs = X / sc
            p = Xs.shape[1]
            nb = min(400, len(idx) // 20)
            if nb < 10:
                continue
            edges = np.linspace(0, len(idx), nb + 1).astype(int)
            G = np.zeros((nb, p, p))
            h = np.zeros((nb, p))
            yy = np.zeros(nb)
            mv = np.zeros(nb)
            for b in range(nb):
                a0, a1 = edges[b], edges[b + 1]
                G[b] = Xs[a0:a1].T @ Xs[a0:a1]
                h[b] = Xs[a0:a1].T @ ys[a0:a1]
                yy[b] = ys[a0:a1] @ ys[a0:a1]
                mv[b] = moving[idx[a0:a1]].sum()
            cG, ch, cy, cm = (np.cumsum(G, 0), np.cumsum(h, 0), np.cumsum(yy), np.cumsum(mv))

            def sse(Gs, hs, ys_):
                beta = np.linalg.lstsq(Gs, hs, rcond=None)[0]
                return max(float(ys_ - hs @ beta), 0.0), beta

            def t_of(Gs, s_, m_, beta, j_):
                """beta[j_] over its standard error (m_ rows, residual sum of squares s_)."""
                try:
                    v = float(np.linalg.pinv(Gs)[j_, j_]) * s_ / max(m_ - p, 1)
                except np.linalg.LinAlgError:
                    return 0.0
                return float(beta[j_]) / math.sqrt(v) if v > 0 else 0.0

            s_all, b_all = sse(cG[-1], ch[-1], cy[-1])
            min_rows = 0.1 * len(idx)
            need_mv = RELATION_MIN_MOTION_S / self.T
            best = (math.inf, -1, None, None)
            for b in range(1, nb):
                if edges[b] < min_rows or len(idx) - edges[b] < min_rows:
                    continue
                if cm[b - 1] < need_mv or cm[-1] - cm[b - 1] < need_mv:
                    continue
                s1, b1 = sse(cG[b - 1], ch[b - 1], cy[b - 1])
                s2, b2 = sse(cG[-1] - cG[b - 1], ch[-1] - ch[b - 1], cy[-1] - cy[b - 1])
                if s1 + s2 < best[0]:
                    best = (s1 + s2, b, b1, b2)
            g = 1.0
            if best[1] > 0:
                _s, b, b1, b2 = best
                # the exact row: the split minimising the two block fits' squared residuals near the
                # block boundary; then both parts refitted on exactly their rows (a block straddling a
                # unit switch would put 1000x rows into the first part's fit)
                lo, hi = edges[max(b - 1, 0)], edges[min(b + 1, nb)]
                yr = ys[lo:hi]
                e1, e2 = (yr - Xs[lo:hi] @ b1) ** 2, (yr - Xs[lo:hi] @ b2) ** 2
                cost = np.concatenate(([0.0], np.cumsum(e1))) + np.concatenate((np.cumsum(e2[::-1])[::-1], [0.0]))
                a0 = lo + int(np.argmin(cost))
                G1, G2 = Xs[:a0].T @ Xs[:a0], Xs[a0:].T @ Xs[a0:]
                s1_, b1 = sse(G1, Xs[:a0].T @ ys[:a0], float(ys[:a0] @ ys[:a0]))
                s2_, b2 = sse(G2, Xs[a0:].T @ ys[a0:], float(ys[a0:] @ ys[a0:]))
                # the inertia (own acceleration coefficient) after against before: a mass does not
                # change with the force level; a payload changes it by a few x at most
                ja = 4 * (pj if pj is not None else 0)  # the own acceleration column
                g = float(b2[ja] / b1[ja]) if b1[ja] != 0 else 1.0
                # both inertias determined (a part with little motion leaves it loose: no ratio)
                t1 = t_of(G1, s1_, a0, b1, ja)
                t2 = t_of(G2, s2_, len(idx) - a0, b2, ja)
                determined = min(abs(t1), abs(t2)) > RELATION_SIGN_T
                gain = 1.0 - (s1_ + s2_) / s_all if s_all > 0 else 0.0
                r = int(idx[min(a0, len(idx) - 1)])
                info[c] = {"scale_ratio": g, "split_row": r, "sse_reduction": gain, "inertia_t_parts": (t1, t2)}
                if (determined and (abs(g) > RELATION_SCALE_RATIO or 0 < abs(g) < 1 / RELATION_SCALE_RATIO)
                        and gain > 0.9):
                    mv_b, mv_a = moving & (np.arange(self.n) < r) & ok, moving & (np.arange(self.n) >= r) & ok
                    rms_b = float(np.sqrt(np.mean(y0[mv_b] ** 2))) if mv_b.any() else 0.0
                    rms_a = float(np.sqrt(np.mean(y0[mv_a] ** 2))) if mv_a.any() else 0.0
                    lvl = (f"; while moving its RMS is {rms_a:.4g} after and {rms_b:.4g} before "
                           f"({rms_a / rms_b:.4g} x)" if rms_b > 0 else "")
                    big = max(abs(g), 1 / abs(g), rms_a / max(rms_b, 1e-300), rms_b / max(rms_a, 1e-300)) > 300
                    self.add("effort_scale_change", "error", c,
                             f"the relation of this effort to the motion changes scale by {abs(g):.4g} x from row "
                             f"{r} on (the inertia fitted after / before; two fits remove {100 * gain:.1f} % of one "
                             f"fit's squared residual; a mechanism changing force level keeps the relation, scale 1)"
                             f"{lvl}: a unit switched mid-file ({'N to mN or A to mA' if big else 'a scale change'}?);"
                             " fix the column's units", r)
                    continue
            if pj is not None:
                ia_j = 4 * pj
                beta = b_all
                res = ys - Xs @ beta
                dof = max(len(ys) - p, 1)
                s2r = float(res @ res) / dof
                try:
                    cov = np.linalg.inv(cG[-1]) * s2r
                    tval = float(beta[ia_j] / math.sqrt(max(cov[ia_j, ia_j], 1e-300)))
                except np.linalg.LinAlgError:
                    cov, tval = None, 0.0
                # the dissipated power sum_k v_k (Fv v_k + Fc sign v_k) of the fit: friction takes energy
                # out, so it is positive for an effort in the motion's convention; its t-value (the
                # inertia's alone is loose on a light axis: -6 on a clean 0.02 kg m^2 servo)
                iv, is_ = 4 * pj + 1, 4 * pj + 2
                vraw = X[:, iv]
                wv = np.zeros(p)
                wv[iv], wv[is_] = float(vraw @ Xs[:, iv]), float(vraw @ Xs[:, is_])
                var_p = float(wv @ cov @ wv) if cov is not None else 0.0
                t_p = float(wv @ beta) / math.sqrt(var_p) if var_p > 0 else 0.0
                info.setdefault(c, {}).update({"inertia_t": tval, "dissipation_t": t_p})
                # the fitted inertia against the model's starting value: a force in mN (or a current in
                # mA) over the whole file makes it 1000x; a starting guess is rarely 300x off
                try:
                    eff_v = getattr(self.family, "effects", None)
                    eff_v = eff_v() if callable(eff_v) else (eff_v or {})
                    m0 = float((eff_v.get("inertia") or {}).get("mass_or_inertia", 0.0))
                except (TypeError, ValueError, AttributeError):
                    m0 = 0.0
                m_fit = float(beta[ia_j]) / float(sc[ia_j])
                if m0 > 0 and tval > RELATION_SIGN_T:
                    ratio = m_fit / m0
                    info[c]["inertia_over_start"] = ratio
                    if not 1 / INERTIA_START_RATIO <= ratio <= INERTIA_START_RATIO:
                        self.add("effort_scale", "warning", c,
                                 f"the motion needs {ratio:.3g} x the model's starting inertia ({m_fit:.4g} against "
                                 f"{m0:.4g}; a linear fit of this effort on the motion, {tval:.3g} standard errors): "
                                 + ("a force in mN or a current in mA (x1000), or a starting model that far off?"
                                    if 300 <= ratio <= 3000 else "the effort's units, or a starting model that far off?")
                                 + " (any fitted value scales with it)", int(idx[0]))
                if t_p < -RELATION_SIGN_T and tval < 0:
                    self.add("effort_sign", "error", c,
                             f"this effort feeds energy into the motion of {pos[pj]} where friction takes it out "
                             f"(the fitted friction power {t_p:.3g} standard errors below zero) and opposes its "
                             f"acceleration (inertia {tval:.3g} standard errors): the effort's sign is flipped, or "
                             "it belongs to another joint", int(idx[0]))
        if info:
            self.thresholds["effort_relation"] = info

    # metadata ------------------------------------------------------------------------------------
    def input_source(self) -> None:
        """Which recorded topic the model input came from (``meta["input"]``, from
        ``recording_from_bag``), and whether the driver's stamps left it ambiguous."""
        inp = (self.rec.meta or {}).get("input") or {}
        if not isinstance(inp, dict) or not inp.get("topic"):
            return
        topic, rule = str(inp["topic"]), str(inp.get("rule", ""))
        amb, n_st = int(inp.get("ambiguous_stamps", 0) or 0), int(inp.get("stamps", 0) or 0)
        if topic == APPLIED_TOPICS[0]:
            agree = inp.get("driver_match_last")
            first = inp.get("driver_match_first")
            extra = (f"; the driver's own record (motor_driver/applied, last / first set-point per stamp) agrees on "
                     f"{100 * agree:.1f} / {100 * first:.1f} % of the device's reports"
                     if isinstance(agree, float) and isinstance(first, float) else "")
            several = f"; {amb} of {n_st} driver stamps carried several set-points" if n_st else ""
            self.add("input", "info", "meta:input",
                     f"model input: {topic}, the device's own report of the torque each step used (held from the "
                     f"step's start){extra}{several}")
            return
        self.add("input", "info", "meta:input", f"model input: {topic} ({rule}); the device did not report "
                 "what it applied (no plant_sim/applied in the recording)")
        if n_st and amb > AMBIGUOUS_INPUT_SHARE * n_st:
            self.add("input_ambiguous", "warning", "meta:input",
                     f"{amb} of {n_st} {topic} stamps ({100 * amb / n_st:.1f} %) carry two or more different "
                     f"set-points (the driver wrote again before the device's next sample): which one the device "
                     f"stepped with is not recorded; taken: {rule}. The input may be misaligned there; record "
                     "plant_sim/applied (the device's report) for an exact input", count=amb)

    def metadata(self) -> None:
        self.input_source()
        meta = self.rec.meta or {}
        t = self.t
        spans = meta.get("bad_spans") or []
        holding: list[tuple[float, float, str, np.ndarray]] = []
        empty: list[tuple[float, float, str]] = []
        for sp in spans:
            try:
                t0, t1 = float(sp[0]), float(sp[1])
                reason = str(sp[2]) if len(sp) > 2 else "marked bad"
            except (TypeError, ValueError, IndexError):
                self.add("meta", "warning", "meta:bad_spans", f"unreadable span {sp!r}")
                continue
            m = (t > t0) & (t < t1)  # samples strictly inside: the ends are real messages
            (holding if m.any() else empty).append((t0, t1, reason, m) if m.any() else (t0, t1, reason))
        if holding:
            m_all = np.zeros(self.n, dtype=bool)
            for *_x, m in holding:
                m_all |= m
            t0, t1, reason, m = holding[0]
            more = f"; {len(holding) - 1} more span(s)" if len(holding) > 1 else ""
            self.add("bad_span", "error", "meta:bad_spans",
                     f"{reason}: {t0:.6g}..{t1:.6g} s ({int(m.sum())} rows){more}, {int(m_all.sum())} rows in all",
                     int(np.flatnonzero(m)[0]), "cut", len(holding))
            self.cut_rows |= m_all
        if empty:
            t0, t1, reason = empty[0]
            more = f" and {len(empty) - 1} more" if len(empty) > 1 else ""
            k = min(int(np.searchsorted(t, t0)), self.n - 1)
            self.add("bad_span", "info", "meta:bad_spans",
                     f"{len(empty)} marked span(s) holding no sample ({reason}: {t0:.6g}..{t1:.6g} s{more}): the "
                     "samples around are consecutive on the recording's clock (a device clock that slowed "
                     "down keeps its samples consistent); nothing cut", k, count=len(empty))
        self.measurement_holes(meta)
        dropped = meta.get("dropped_steps")
        if isinstance(dropped, dict):
            dropped = sum(int(v) for v in dropped.values())
        if dropped:
            if spans:
                self.add("dropped_steps", "info", "meta:dropped_steps",
                         f"the plant dropped {int(dropped)} step(s); located by bad_spans (cut there)")
            else:
                T = self.T or float(meta.get("grid_period_s", 0.0) or 0.0)
                self.add("dropped_steps", "error", "meta:dropped_steps",
                         f"the plant dropped {int(dropped)} step(s) (input and output misaligned by up to "
                         f"{int(dropped) * T:.4g} s) at unknown times: no bad_spans locate them")
        ranges = meta.get("topic_time_ranges") or {}
        if len(ranges) >= 2:
            T = self.T
            tol = max(CLOCK_TOL_PERIODS * T, 0.01)
            items = [(k, float(v[0]), float(v[1])) for k, v in ranges.items()]
            ref = items[0]
            for name, a, b in items[1:]:
                ds, de = a - ref[1], b - ref[2]
                if a > ref[2] or ref[1] > b:
                    self.add("clock", "error", f"meta:topic_time_ranges",
                             f"{name} ({a:.6g}..{b:.6g} s) and {ref[0]} ({ref[1]:.6g}..{ref[2]:.6g} s) do not "
                             "overlap: different clocks")
                elif abs(de) > tol and abs(ds - de) <= CLOCK_TOL_PERIODS * T:
                    self.add("clock", "error", "meta:topic_time_ranges",
                             f"{name} is offset from {ref[0]} by {de:.4g} s at both ends (stops {de:.4g} s, starts "
                             f"{ds:.4g} s apart): different clocks")
        counts, base = meta.get("counts") or {}, "joint_states"
        if isinstance(counts, dict) and isinstance(counts.get(base), (int, np.integer)) and self.n > 1:
            missing = self.n - int(counts[base])
            if missing > max(1, 0.001 * self.n) and not spans and not meta.get("measurement_holes"):
                self.add("bag_gaps", "warning", f"meta:counts",
                         f"{base} has {int(counts[base])} messages for {self.n} grid samples: at least {missing} "
                         "samples were interpolated over gaps in the bag (not located: no bad_spans)")
        ratios = meta.get("stamp_clock_ratio") or {}
        off = {k: float(r) for k, r in ratios.items() if isinstance(r, (int, float)) and r > 0
               and not 1 / STAMP_CLOCK_TOL <= float(r) <= STAMP_CLOCK_TOL}
        if off:
            k, r = next(iter(off.items()))
            self.add("stamp_clock", "warning", "meta:stamp_clock_ratio",
                     f"{k}'s header stamps advance {r:.3g} x as fast as the bag's receive times (" +
                     ", ".join(f"{t} {v:.3g} x" for t, v in off.items()) + "): a device or simulation clock not in "
                     "real time, or stamps with a wrong period (a 500 Hz stream stamped as 1 kHz reads 0.5 x); the "
                     f"time axis is the stamps, so if the receive times are the true clock every fitted inertia is "
                     f"{1 / r ** 2:.3g} x, every viscous friction {1 / r:.3g} x its value (forces and friction levels "
                     "are not scaled): values conditional on the stamps' clock")
        tb = meta.get("time_base") or {}
        if len(tb) >= 2:
            kinds = {k: ("header" if v.get("header_stamp", 0) and not v.get("receive_time", 0) else
                         "receive" if v.get("receive_time", 0) and not v.get("header_stamp", 0) else "mixed")
                     for k, v in tb.items() if isinstance(v, dict)}
            if len(set(kinds.values())) > 1:
                self.add("time_base", "warning", "meta:time_base",
                         "topics time-stamped differently (" + ", ".join(f"{k}: {v}" for k, v in kinds.items())
                         + "): header stamps and receive times may be on different clocks")

    def measurement_holes(self, meta: dict) -> None:
        """``meta["measurement_holes"]`` (measurement stalls on a known input: their rows are
        interpolated; kept and simulated through, not scored: :attr:`CheckResult.unscored`) and
        ``meta["comparison_stalls"]`` (stalls of a topic neither input nor scored: reported, nothing
        done), each as one finding naming the first span, the count and the rows."""
        t = self.t
        inp = (meta.get("input") or {}).get("topic") if isinstance(meta.get("input"), dict) else None
        holes = meta.get("measurement_holes") or []
        m_all = np.zeros(self.n, dtype=bool)
        first = None
        for sp in holes:
            try:
                t0, t1, reason = float(sp[0]), float(sp[1]), str(sp[2])
            except (TypeError, ValueError, IndexError):
                self.add("meta", "warning", "meta:measurement_holes", f"unreadable span {sp!r}")
                continue
            m = (t > t0) & (t < t1)  # the ends are real messages
            if m.any() and first is None:
                first = (t0, t1, reason, m)
            m_all |= m
        if first is not None:
            t0, t1, reason, m = first
            inside = int((m_all & self.cut_rows).sum())
            skips = sum(1 for sp in holes if "periods between the device's reports" in str(sp[2]))
            more = f"; {len(holes) - 1} more span(s)" if len(holes) > 1 else ""
            self.add("measurement_hole", "warning", "meta:measurement_holes",
                     f"{reason}: {t0:.6g}..{t1:.6g} s ({int(m.sum())} rows){more}, {int(m_all.sum())} rows in all "
                     f"({100 * m_all.mean():.2f} %): measurement rows missing while the input ({inp or 'the device report'}) "
                     "was recorded through them, so the simulation runs through them; their interpolated values are not "
                     "scored, nothing cut" + (f" ({inside} of them lie in cut spans anyway)" if inside else "")
                     + (f"; in {skips} of the {len(holes)} holes the device's reports step by 2+ periods (a "
                        "catch-up run or a lost report, which the bag cannot tell apart without samples)"
                        if skips else ""),
                     int(np.flatnonzero(m)[0]), count=len(holes))
            self.unscored |= m_all
        stalls = meta.get("comparison_stalls") or []
        if stalls:
            try:
                t0, t1, reason = float(stalls[0][0]), float(stalls[0][1]), str(stalls[0][2])
                rows = np.zeros(self.n, dtype=bool)
                for sp in stalls:
                    rows |= (t > float(sp[0])) & (t < float(sp[1]))
            except (TypeError, ValueError, IndexError):
                self.add("meta", "warning", "meta:comparison_stalls", f"unreadable spans {stalls[:1]!r}")
                return
            topic = reason.split(":", 1)[0]
            more = f" and {len(stalls) - 1} more" if len(stalls) > 1 else ""
            k = min(int(np.searchsorted(t, t0)), self.n - 1)
            self.add("comparison_stall", "info", "meta:comparison_stalls",
                     f"{len(stalls)} stall(s) of {topic}, kept only for comparison with the model input "
                     f"({inp or 'the device report'}) and not scored ({reason}: {t0:.6g}..{t1:.6g} s{more}; "
                     f"{int(rows.sum())} rows): they say nothing about the data the analysis uses; nothing cut",
                     k, count=len(stalls))

    # the cut ---------------------------------------------------------------------------------------
    def keep(self) -> tuple[int, int]:
        n = self.n
        good = ~self.cut_rows
        cut = np.zeros(n, dtype=bool)
        cut[0] = True
        cut[1:] = good[1:] != good[:-1]
        for b in self.breaks:
            if 0 < b < n:
                cut[b] = True
        seg = np.cumsum(cut) - 1
        counts = np.bincount(seg[good], minlength=int(seg[-1]) + 1) if good.any() else np.zeros(1, int)
        if not good.any():
            return (0, 0)
        best = int(np.argmax(counts))
        idx = np.flatnonzero(seg == best)
        return (int(idx[0]), int(idx[-1]) + 1)

    def finish_cut(self, keep: tuple[int, int]) -> None:
        cuts = [f for f in self.findings if f.severity == "error" and f.fix == "cut"]
        if not cuts:
            return
        i0, i1 = keep
        share = (i1 - i0) / self.n
        t = self.t
        span = f"rows {i0}..{i1 - 1}" + (f" (t={t[i0]:.6g}..{t[i1 - 1]:.6g} s)" if i1 > i0 else "")
        if share < self.min_keep or (i1 - i0) < MIN_KEEP_SAMPLES:
            for f in cuts:
                f.fix = None
                f.message += (f"; the longest clean span is {span}, {100 * share:.0f} % of the data (under the "
                              f"{100 * self.min_keep:.0f} % a safe cut keeps; --min-keep lowers it): cut it "
                              "yourself or fix the file")
        else:
            for f in cuts:
                f.message += f"; cutting keeps {span}, {100 * share:.1f} %"


def check_recording(rec: Recording, family: Any = None, *, min_keep: float = MIN_KEEP_FRACTION) -> CheckResult:
    """Check ``rec`` (for the model ``family`` if given: only the channels it uses count, and its
    robot's encoder counts) against the rules of the module docstring. Pure numpy, no fitting.
    ``min_keep``: the least share of the samples a cut may keep to be offered as a fix."""
    t0 = _time.perf_counter()
    ck = _Checker(rec, family)
    ck.min_keep = float(min_keep)
    n = ck.n
    empty = np.zeros(n, dtype=bool)
    ck.standstill_by_channel = {}
    standstill, saturated = empty, empty.copy()
    if ck.time():
        ck.values()
        ck.metadata()
        ck.positions()
        ck.angle_units()
        standstill = ck.standstill()
        saturated = ck.saturation()
        ck.input_alignment()
        ck.effort_limits()
        ck.effort_scale_at_rest()
        ck.effort_relation()
        ck.effort_model_sign()
    keep = ck.keep() if n else (0, 0)
    ck.finish_cut(keep)
    res = CheckResult(rec.source, n, ck.T, ck.findings, standstill, ck.standstill_by_channel, saturated, keep,
                      ck.cut_rows, np.array(sorted(ck.breaks), dtype=int), ck.resample, ck.drop, ck.quanta,
                      ck.outliers, ck.thresholds)
    res.unscored = ck.unscored & ~ck.cut_rows
    res.elapsed_s = _time.perf_counter() - t0
    return res


# ------------------------------------------------------------------------------------------ cleaning
_WHAT = {"nonfinite": "non-finite values", "time_nonfinite": "non-finite time", "time_backwards": "time resets",
         "gap": "gaps", "seam": "seams", "bad_span": "bad spans",
         "input_misaligned": "misaligned input"}


def _resample(rec: Recording, T: float) -> Recording:
    t = np.asarray(rec.t, dtype=float)
    n = int(math.floor((t[-1] - t[0]) / T + 1e-9)) + 1
    grid = t[0] + np.arange(n) * T
    ch: dict[str, np.ndarray] = {}
    for c, x in rec.channels.items():
        x = np.asarray(x, dtype=float)
        if _is_input(c):
            idx = np.clip(np.searchsorted(t, grid + 1e-9 * T, side="right") - 1, 0, len(t) - 1)
            ch[c] = x[idx]
        else:
            ch[c] = np.interp(grid, t, x)
    return Recording(grid, ch, rec.source, dict(rec.meta))


def clean_recording(rec: Recording, result: CheckResult) -> tuple[Recording, list[str]]:
    """Apply the fixes ``result`` offers (drop empty channels, cut to the longest clean segment,
    resample onto the uniform grid); returns the cleaned recording and one line per action.
    Findings it repairs become ``handled`` with ``done`` set. Errors without a fix are left as they
    are (the caller refuses them)."""
    lines: list[str] = []
    fixed = [f for f in result.findings if f.severity == "error" and f.fix]
    if not fixed:
        return rec, lines
    out = rec
    rep = {c: rows for c, rows in result.outliers.items() if any(f.fix == "repair" and f.channel == c for f in fixed)}
    if rep:
        ch = dict(out.channels)
        for c, rows in rep.items():
            x = np.asarray(ch[c], dtype=float).copy()
            x[rows] = 0.5 * (x[rows - 1] + x[rows + 1])
            ch[c] = x
        out = Recording(out.t, ch, out.source, dict(out.meta))
        lines.append("replaced " + ", ".join(f"{len(r)} outlier(s) of {c} (first row {int(r[0])})" for c, r in rep.items())
                     + " by the mean of their neighbours")
    drop = [c for c in result.drop_channels if c in rec.channels]
    if drop:
        out = Recording(out.t, {k: v for k, v in out.channels.items() if k not in drop}, out.source, dict(out.meta))
        lines.append(f"dropped {len(drop)} channel(s) with no finite value: {', '.join(drop)}")
    i0, i1 = result.keep
    if any(f.fix == "cut" for f in fixed) and (i0, i1) != (0, result.n):
        t = np.asarray(rec.t, dtype=float)
        out = out.slice(i0, i1)
        if isinstance(out.meta.get("csv_first_data_line"), int):
            out.meta["csv_first_data_line"] += i0
        lines.append(f"cut to rows {i0}..{i1 - 1} (t={t[i0]:.6g}..{t[i1 - 1]:.6g} s, {i1 - i0} of {result.n} "
                     f"samples, {100 * (i1 - i0) / result.n:.1f} %), the longest span without "
                     + ", ".join(sorted({_WHAT.get(f.code, f.code) for f in fixed if f.fix == 'cut'})))
    if any(f.fix == "resample" for f in fixed) and result.thresholds.get("stamp_snap"):
        # uniform samples with jittered stamps: each row is put on its grid time, nothing interpolated
        # (interpolating the positions at the jittered times re-created the jitter as position error)
        k = np.arange(len(out))
        slope, icpt = np.polyfit(k, np.asarray(out.t, dtype=float), 1)  # the sampling clock (the median of
        out = Recording(icpt + k * slope, dict(out.channels), out.source, dict(out.meta))  # jittered periods errs)
        lines.append(f"put {len(out)} rows on a uniform {slope:.6g} s grid as they are (stamps "
                     "jittered, samples uniform: nothing interpolated)")
    elif any(f.fix == "resample" for f in fixed):
        m = len(out)
        out = _resample(out, result.period_s)
        out.meta.pop("csv_first_data_line", None)  # rows no longer match file lines
        lines.append(f"resampled {m} samples onto a uniform {result.period_s:.6g} s grid ({len(out)} samples; "
                     "measurements linear, inputs held)")
    for f in fixed:
        f.severity = "handled"
        f.done = {"cut": "cut", "resample": "resampled onto the uniform grid", "drop": "channel dropped",
                  "repair": "replaced by the mean of its neighbours"}[f.fix]
    out.meta = dict(out.meta)
    out.meta["cleaning"] = list(lines)
    return out, lines


def check_and_clean(rec: Recording, family: Any = None, clean: bool = True, file: str = "",
                    min_keep: float = MIN_KEEP_FRACTION) -> tuple[Recording, CheckResult, list[str]]:
    """Check, clean when allowed, re-check; raise :class:`RecordingError` (one line per blocking
    finding) when the recording cannot be analysed. Returns (recording to use, its check result,
    note lines). The result is attached as ``meta["check"]`` (JSON-able; handled findings of the
    first pass and the cleaning lines included)."""
    file = file or rec.source
    first = check_recording(rec, family, min_keep=min_keep)
    block = first.blocking(clean)
    if block:
        lines = [f.line(file) + (" (refused: --no-clean)" if f.fix else "") for f in block]
        raise RecordingError(lines[0], lines)
    out, res, lines = rec, first, []
    if first.needs_cleaning:
        out, lines = clean_recording(rec, first)
        res = check_recording(out, family, min_keep=min_keep)
        block = res.blocking(False)
        if block:
            raise RecordingError(block[0].line(file), [f.line(file) + " (after cleaning)" for f in block])
    handled = [f for f in first.findings if f.severity == "handled"]
    # lines name rows of the file as read (first pass); the attached result is the cleaned one's
    later = first.by_severity("warning", "info") if out is not rec else res.by_severity("warning", "info")
    notes = [f"{'warning' if f.severity == 'warning' else 'note'}: {f.line(file)}" for f in handled + later]
    notes += [f"note: {file}: {ln}" for ln in lines]
    d = res.as_dict(np.asarray(out.t))
    d["handled"] = [f.as_dict() for f in handled]
    d["cleaning"] = list(lines)
    out.meta = dict(out.meta)
    out.meta["check"] = d
    return out, res, notes


def unscored_mask(rec: Recording) -> np.ndarray | None:
    """Boolean mask (len(rec)) of the rows not to score: strictly inside a span of
    ``rec.meta["measurement_holes"]`` (recording time, s; measurement rows the bag reader
    interpolated while the input was known), found by time so it holds after a cut or a
    resampling; None when there is none."""
    holes = (rec.meta or {}).get("measurement_holes") or []
    if not holes:
        return None
    t = np.asarray(rec.t, dtype=float)
    m = np.zeros(len(t), dtype=bool)
    for sp in holes:
        try:
            m |= (t > float(sp[0])) & (t < float(sp[1]))
        except (TypeError, ValueError, IndexError):
            continue  # reported by the check
    return m if m.any() else None


def standstill_mask(rec: Recording, channel: str | None = None) -> np.ndarray:
    """Boolean mask (len(rec)) of samples at rest: the whole mechanism, or one position ``channel``;
    from ``rec.meta["check"]`` when it matches the recording, else from a fresh check."""
    chk = (rec.meta or {}).get("check")
    if not (isinstance(chk, dict) and chk.get("samples") == len(rec)):
        res = check_recording(rec)
        return res.standstill if channel is None else res.standstill_by_channel.get(channel, np.zeros(len(rec), bool))
    block = chk.get("standstill", {}) if channel is None else chk.get("standstill_by_channel", {}).get(channel, {})
    m = np.zeros(len(rec), dtype=bool)
    for a, b in block.get("spans", []):
        m[int(a):int(b)] = True
    return m
