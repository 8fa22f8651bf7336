"""The data check's ``input_misaligned`` finding (``data_check.input_lag_spans``): where the model
input is shifted against the effort the drive measured (a plant stall or lost steps), those rows are
cut; aligned recordings, drives with a current-loop lag, a gain error, a voltage limit or a sensor
delay are not flagged; recordings without a measured effort are not looked at.

Synthetic recordings are the PD servo axis of ``test_data_check`` (``axis_recording``: a quantised
encoder and a noisy torque command, so the input has fast content) with a measured effort
y[k+1] = g lowpass(u)[k] + noise added, and shoulder virtual experiments with drive effects. A
shifted span is made the way a stall makes it: the recorded input of rows s0..s1-1 is the true
input s samples later (or earlier) while the measurement follows the true input.
"""
from __future__ import annotations

import math
import time

import numpy as np
import pytest
from scipy.signal import lfilter

from shoulder_ros.analysis.data_check import (ALIGN_WINDOW, RecordingError, check_and_clean, check_recording,
                                              input_lag_spans)
from shoulder_ros.io.recording import Recording
from test_data_check import U, axis_recording

Y = "joint_states/axis/effort"
RATE = 1000.0


@pytest.fixture(scope="module")
def axes() -> dict[int, Recording]:
    """The PD axis (20 s at 1 kHz) for seeds 0..3."""
    return {seed: axis_recording(seed=seed) for seed in range(4)}


def measured(u: np.ndarray, noise: float, seed: int, tau_periods: float = 0.0, gain: float = 1.0,
             lag: int = 1) -> np.ndarray:
    """The effort a drive measures: y[k + lag] = gain x (first-order current loop of time constant
    ``tau_periods`` sample periods)(u)[k] + N(0, noise) (N m)."""
    x = np.asarray(u, dtype=float)
    if tau_periods > 0:
        a = math.exp(-1.0 / tau_periods)
        x = lfilter([1 - a], [1, -a], x, zi=[a * x[0]])[0]
    y = np.empty_like(x)
    y[lag:] = gain * x[:-lag]
    y[:lag] = gain * x[0]
    return y + noise * np.random.default_rng(1000 + seed).standard_normal(len(x))


def shifted(u: np.ndarray, spans: list[tuple[int, int]], s: int) -> np.ndarray:
    """The recorded input: rows [s0, s1) of each span carry the true input of row k + s."""
    out = np.array(u, dtype=float)
    for s0, s1 in spans:
        out[s0:s1] = u[s0 + s:s1 + s]
    return out


def with_effort(rec: Recording, u: np.ndarray, y: np.ndarray | None) -> Recording:
    ch = {k: v for k, v in rec.channels.items()}
    ch[U] = u
    if y is not None:
        ch[Y] = y
    return Recording(rec.t, ch, source=rec.source)


def _misaligned(res):
    return [f for f in res.findings if f.code == "input_misaligned"]


def _multisine(seed: int, rough: float = 0.0, duration: float = 20.0) -> np.ndarray:
    """A smooth multisine torque (0.7, 1.9, 3.1 Hz, 0.5 N m each), plus ``rough`` N m of random
    sign per sample (a dithered or noisy command: fast content)."""
    rng = np.random.default_rng(50 + seed)
    t = np.arange(int(duration * RATE)) / RATE
    u = sum(0.5 * np.sin(2 * np.pi * f * t + rng.uniform(0, 2 * np.pi)) for f in (0.7, 1.9, 3.1))
    return u + rough * np.sign(rng.standard_normal(len(t)))


# (a) aligned: nothing flagged ------------------------------------------------------------------
@pytest.mark.parametrize("noise", [0.002, 0.01])
@pytest.mark.parametrize("tau", [0.0, 0.5, 1.0, 2.0, 4.0])
def test_aligned_axis_is_not_flagged(axes, noise, tau):
    """4 seeds x (ideal amplifier, first-order current loops of 0.5-4 periods) x gain 1 and 0.9."""
    for seed, rec in axes.items():
        u = rec.channels[U]
        for gain in (1.0, 0.9):
            res = check_recording(with_effort(rec, u, measured(u, noise, seed, tau, gain)))
            info = res.thresholds["input_alignment"]["per_joint"]["axis"]
            assert info["checked"] and info["lag"] == 1, (seed, gain, info)
            assert abs(info["gain"] - gain) < 0.02
            assert not _misaligned(res), (seed, gain, _misaligned(res)[0].message)
            assert not res.cut_rows.any()


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_aligned_multisine_is_not_flagged(axes, seed):
    rec = axes[0]
    for rough in (0.0, 0.05):
        u = _multisine(seed, rough)
        res = check_recording(with_effort(rec, u, measured(u, 0.005, seed, 1.0)))
        assert res.thresholds["input_alignment"]["per_joint"]["axis"]["checked"]
        assert not _misaligned(res)


@pytest.mark.parametrize("effect, params, experiment", [
    (None, {}, "identification"),
    ("motor_electrical", {"bus_voltage_v": 12.0}, "identification"),  # the drive cannot follow at speed
    ("motor_electrical", {}, "identification"),
    ("sensor_delay", {"delay_s": 0.0015}, "multisine"),  # 1.5 periods: a fractional delay
])
def test_shoulder_drive_effects_are_not_flagged(effect, params, experiment):
    """Physics the analysis must see (a voltage-limited current loop, a measurement delay) is not an
    input fault: the check stays silent on both motors."""
    from shoulder_ros.analysis.virtual_experiment import run_experiment, to_recording
    from shoulder_ros.model import load_model

    cfg = load_model("nominal")
    if effect:
        cfg = cfg.added(effect, params)
    rec = to_recording(run_experiment(cfg, experiment, 8.0, seed=0, rate_hz=RATE))
    res = check_recording(rec)
    info = res.thresholds["input_alignment"]["per_joint"]
    assert set(info) == {"motor_right", "motor_left"} and all(v["checked"] for v in info.values())
    assert not _misaligned(res), _misaligned(res)[0].message


# (b) shifted spans: found, cut -----------------------------------------------------------------
@pytest.mark.parametrize("s", [1, 2, 3, -1, -2])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_shifted_span_is_found_and_cut(axes, seed, s):
    rec = axes[seed]
    ut = rec.channels[U]
    s0, s1 = 18000, 18300  # 18.0..18.3 s of 20 s
    res = check_recording(with_effort(rec, shifted(ut, [(s0, s1)], s), measured(ut, 0.005, seed)))
    f = _misaligned(res)
    assert len(f) == 1 and f[0].severity == "error" and f[0].fix == "cut"
    cut = np.flatnonzero(res.cut_rows)
    a, b = int(cut[0]), int(cut[-1]) + 1
    assert len(cut) == b - a  # one span
    # the measurement rows s0 + 1 .. s1 answer misaligned inputs: the cut holds them, and its ends
    # are within the gap between rows that tell the lags apart (at most a window) of the truth
    assert s0 - ALIGN_WINDOW <= a <= s0 + 1 and s1 - 3 <= b <= s1 + 1 + ALIGN_WINDOW, (a, b)
    assert np.mean(res.cut_rows[s0 + 1:s1]) >= 0.99
    msg = f[0].message
    assert f"{100 * res.cut_rows.mean():.2f} %" in msg and f"the first {rec.t[a]:.6g}..{rec.t[b - 1]:.6g} s" in msg
    assert "follows the input 1 sample(s) later over the record" in msg and f"but {1 + s} sample(s) later there" in msg
    assert f[0].row == a
    # the cut keeps the first 90 %; the cleaned recording passes
    out, res2, notes = check_and_clean(with_effort(rec, shifted(ut, [(s0, s1)], s), measured(ut, 0.005, seed)))
    assert len(out) == a and not _misaligned(res2)
    assert any("misaligned input" in ln for ln in notes)


def test_stalls_every_second_refuse_the_recording(axes):
    """Shifts of 40 ms each second (a plant dropping steps): no clean segment of 80 % remains, the
    recording is refused, naming the first span. Spans while the axis rests 1.5 s after a reference
    step (its input then changes by less than the votes' margin between samples) are not found:
    13 of the 18 here (10-13 on seeds 0-2)."""
    rec = axes[0]
    ut = rec.channels[U]
    spans = [(k, k + 40) for k in range(1500, 19000, 1000)]
    bad = with_effort(rec, shifted(ut, spans, 1), measured(ut, 0.005, 0))
    res = check_recording(bad)
    f = _misaligned(res)
    assert len(f) == 1 and f[0].fix is None and "under the 80 %" in f[0].message
    found = sum(1 for s0, s1 in spans if res.cut_rows[s0 + 1:s1].mean() > 0.9)
    assert found >= 0.6 * len(spans), found
    with pytest.raises(RecordingError, match="input is misaligned"):
        check_and_clean(bad)


def test_detection_power_needs_fast_input_content(axes):
    """A shift of a smooth multisine is a shift of a locally straight line, which no drive-agnostic
    check can tell from a slowly varying drive error (back-EMF): not flagged, although the
    simulation is off by |du| per sample there. The same shift with 0.05 N m of fast content in the
    input is found."""
    rec = axes[0]
    s0, s1 = 15000, 15300
    smooth = _multisine(0)
    y = measured(smooth, 0.005, 0)
    res = check_recording(with_effort(rec, shifted(smooth, [(s0, s1)], 1), y))
    assert not _misaligned(res)
    assert np.median(np.abs(np.diff(smooth[s0:s1]))) > 0.004  # the level error the check does not see
    rough = _multisine(0, rough=0.05)
    res = check_recording(with_effort(rec, shifted(rough, [(s0, s1)], 1), measured(rough, 0.005, 0)))
    f = _misaligned(res)
    assert len(f) == 1 and np.mean(res.cut_rows[s0 + 1:s1]) >= 0.99


def test_short_span_below_the_vote_count_is_not_found(axes):
    """The PD axis's input changes enough to tell lags apart on only some rows (encoder-count kicks):
    a 20-row shift holds fewer than 3 of them and is honestly not found; 300 rows are (above)."""
    rec = axes[0]
    ut = rec.channels[U]
    res = check_recording(with_effort(rec, shifted(ut, [(5000, 5020)], 1), measured(ut, 0.005, 0)))
    assert not _misaligned(res)


# (c) no measured effort: silent -----------------------------------------------------------------
def test_without_measured_effort_the_check_is_silent(axes):
    rec = axes[0]
    ut = rec.channels[U]
    res = check_recording(with_effort(rec, shifted(ut, [(18000, 18300)], 1), None))
    assert "input_alignment" not in res.thresholds and not _misaligned(res)


def test_cost_of_a_30_s_recording():
    """Vectorised: well under 0.1 s per 30 s 1 kHz motor (CPU time of this thread, not wall time)."""
    rec = axis_recording(seed=0, duration=30.0)
    u = rec.channels[U]
    y = measured(u, 0.005, 0)
    best = min(_cpu(input_lag_spans, u, y) for _ in range(3))
    assert best < 0.03, best


def _cpu(fn, *args) -> float:
    c0 = time.thread_time()
    fn(*args)
    return time.thread_time() - c0
