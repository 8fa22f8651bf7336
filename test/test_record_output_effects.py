"""Output-side user effects (``transform_outputs``) on every recording path (issue 9, point 5).

A user effect in the truth only transforms what the sensors see: ``shoulder-sim record`` (the
closed loop through driver, controller and the simulated device) must show it in the bag,
``shoulder-sim run`` in its CSV, a replay with the same model must reproduce the recording, and a
transform that cannot run sample by sample must be refused with a one-line error. The checks are
independent of the package's transform code: the rigid kinematics (motor = 9 (pitch +- yaw), read
from the 16-bit link encoders) and a delay computed here with ``np.interp``.
"""
from __future__ import annotations

import math
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from shoulder_ros.analysis.shoulder_family import ShoulderFamily
from shoulder_ros.analysis.virtual_experiment import run_experiment
from shoulder_ros.io.bag_io import recording_from_bag
from shoulder_ros.model import Plant, load_model
from shoulder_ros.model.effects import EffectError
from shoulder_ros.model.effects.outputs import (OutputContext, StreamingOutputs, apply_output_transforms,
                                                output_transforms)
from shoulder_ros.sim.device import SimulatedDevice
from shoulder_ros.sim_cli import main as sim_main

OFFSET_RAD = 0.2  # 32 motor counts
SCALE = 1.05
DELAY_S = 0.015

_HEADER = "import numpy as np\nfrom shoulder_ros.model.effects import Effect, ParamSpec\n"

# an offset on the right motor encoder and a scale on the left one; the older three-argument
# signature (no context), memoryless
ENCODER_ERRORS = _HEADER + textwrap.dedent(f'''
    class EncoderErrors(Effect):
        name = "encoder_errors"
        output_memory_s = 0.0

        def param_specs(self, robot):
            return (ParamSpec("offset_rad", {OFFSET_RAD!r}, -1.0, 1.0, "rad", neutral=0.0),
                    ParamSpec("scale", {SCALE!r}, 0.5, 1.5, "1", neutral=1.0))

        def transform_outputs(self, t_s, signals, values):
            return {{"motor_right/position": signals["motor_right/position"] + values["offset_rad"],
                     "motor_left/position": values["scale"] * signals["motor_left/position"]}}
''')

# the link encoders read DELAY_S late; with the context: restarted at each re-set window, the
# measurement itself where the delayed time falls before the window's start
LINK_DELAY = _HEADER + textwrap.dedent(f'''
    class LinkDelay(Effect):
        name = "link_delay"
        output_memory_s = 0.05

        def param_specs(self, robot):
            return (ParamSpec("delay_s", {DELAY_S!r}, 0.0, 0.05, "s"),)

        def transform_outputs(self, t_s, signals, values, context=None):
            d = values["delay_s"]
            out = {{}}
            for k in ("shoulder_pitch/position", "shoulder_yaw/position"):
                y = np.array(signals[k], dtype=float)
                for sl in context.slices(len(t_s)):
                    t, v = t_s[sl], signals[k][sl]
                    y[sl] = np.interp(t - d, t, v, left=v[0])
                    if context.measured is not None:
                        early = t - d < t[0]
                        y[sl][early] = context.measured[k][sl][early]
                out[k] = y
            return out
''')

# non-causal: subtracts the record's mean, so needs the whole record (no output_memory_s)
DETREND = _HEADER + textwrap.dedent('''
    class WholeRecordDetrend(Effect):
        name = "whole_record_detrend"

        def param_specs(self, robot):
            return (ParamSpec("gain", 1.0, 0.0, 2.0, "1"),)

        def transform_outputs(self, t_s, signals, values):
            v = signals["motor_right/position"]
            return {"motor_right/position": v - values["gain"] * np.mean(v)}
''')


def _truth(tmp: Path, name: str, source: str, values: dict | None = None) -> Path:
    """A truth model: the nominal effects plus the user effect ``name`` written from ``source``."""
    (tmp / f"{name}.py").write_text(source)
    eff = {"rotor_inertia": {}, "joint_limits": {}, name: dict(values or {})}
    lines = ["model: shoulder", f"name: truth_{name}", f"user_effects: [{name}.py]", "effects:"]
    lines += [f"  {k}: {{{', '.join(f'{a}: {b!r}' for a, b in v.items())}}}" for k, v in eff.items()]
    path = tmp / f"truth_{name}.yaml"
    path.write_text("\n".join(lines) + "\n")
    return path


def _half_counts(cfg) -> tuple[float, float]:
    """Half a count of the motor and of the link encoders (rad)."""
    s = cfg.robot.sensors
    return math.pi / s.motor_counts_per_rev, math.pi / s.link_counts_per_rev


def _replay_true(cfg, t: np.ndarray, applied: np.ndarray) -> dict[str, np.ndarray]:
    """The truth's true signals for the recorded applied torques from rest at 0, 0 (the virtual
    experiment's start), by the batch simulation (not the streaming device)."""
    plant = Plant(cfg)
    return plant.simulate(t, applied, plant.rest_state(0.0, 0.0)).signals


@pytest.fixture(scope="module")
def encoder_case(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("encoder_errors")
    model = _truth(tmp, "encoder_errors", ENCODER_ERRORS)
    bag = tmp / "bag"
    rc = sim_main(["record", "--model", str(model), "--experiment", "multisine", "--duration", "3",
                   "--seed", "3", "--out", str(bag), "--quiet"])
    assert rc == 0
    return load_model(str(model)), recording_from_bag(bag)


def test_record_bag_shows_encoder_offset_and_scale(encoder_case):
    cfg, rec = encoder_case
    ch = rec.channels
    p, y = ch["joint_states/shoulder_pitch/position"], ch["joint_states/shoulder_yaw/position"]
    mr, ml = ch["joint_states/motor_right/position"], ch["joint_states/motor_left/position"]
    hm, hl = _half_counts(cfg)
    assert len(rec) >= 2900 and np.ptp(p) > math.radians(5) and np.ptp(y) > math.radians(5)
    # rigid transmission: true motor angles 9 (p + y), 9 (p - y) from the link encoders
    err_r = mr - (9.0 * (p + y) + OFFSET_RAD)
    err_l = ml - SCALE * 9.0 * (p - y)
    assert np.max(np.abs(err_r)) <= hm + 18 * hl + 1e-9
    assert np.max(np.abs(err_l)) <= hm + SCALE * 18 * hl + 1e-9
    # and the untransformed relation does not hold (the effect is in the bag)
    assert np.min(np.abs(mr - 9.0 * (p + y))) > OFFSET_RAD - hm - 18 * hl
    assert np.max(np.abs(ml - 9.0 * (p - y))) > 0.02


def test_replay_reproduces_the_recording(encoder_case):
    cfg, rec = encoder_case
    ch = rec.channels
    t = rec.t
    applied = np.column_stack([ch["motor_driver/applied/motor_right/effort"],
                               ch["motor_driver/applied/motor_left/effort"]])
    true = _replay_true(cfg, t, applied)
    seen = apply_output_transforms(output_transforms(cfg), t, true)
    res = 2 * _half_counts(cfg)[0]
    for m in ("motor_right", "motor_left"):
        counts = np.rint(ch[f"joint_states/{m}/position"] / res)
        assert np.array_equal(np.rint(seen[f"{m}/position"] / res), counts), m
        # without the output effect the replay does not reproduce the recording
        assert np.mean(np.rint(true[f"{m}/position"] / res) != counts) > 0.5, m
    # the analysis's replay (short horizon, re-set from the link encoders): at the quantisation
    # floor with the effect, the offset without it
    fam = ShoulderFamily(cfg)
    pred = fam.predict(rec, "short_horizon", 0.2)
    base = fam.with_effects({k: v for k, v in cfg.effects.items() if k != "encoder_errors"})
    pred0 = base.predict(rec, "short_horizon", 0.2)
    for m, bad in (("motor_right", OFFSET_RAD), ("motor_left", 0.02)):
        c = f"joint_states/{m}/position"
        e = ch[c] - pred[c]
        e0 = ch[c] - pred0[c]
        ok = np.isfinite(e)
        assert ok.sum() > 1000
        rms, rms0 = float(np.sqrt(np.mean(e[ok] ** 2))), float(np.sqrt(np.mean(e0[ok] ** 2)))
        assert rms < 1.5 * res / math.sqrt(12) + 1e-4, (m, rms)  # a uniform quantisation error: res / sqrt 12
        assert rms0 > bad / 2, (m, rms0)


def test_delay_streams_exactly_as_the_batch_delay(tmp_path):
    model = _truth(tmp_path, "link_delay", LINK_DELAY)
    cfg = load_model(str(model))
    data = run_experiment(cfg, "multisine", 2.0, seed=5)
    t = data.t
    true = _replay_true(cfg, t, data.applied)
    res_l = 2 * _half_counts(cfg)[1]
    for j, jn in enumerate(("shoulder_pitch", "shoulder_yaw")):
        mine = np.interp(t - DELAY_S, t, true[f"{jn}/position"], left=true[f"{jn}/position"][0])
        counts = np.rint(data.position[:, j] / res_l)
        assert np.array_equal(np.rint(mine / res_l), counts), jn
        assert np.mean(np.rint(true[f"{jn}/position"] / res_l) != counts) > 0.5, jn


def test_context_gives_re_set_windows_and_measured_signals(tmp_path):
    """The context-aware transform restarts at every segment and uses the measurement before it."""
    model = _truth(tmp_path, "link_delay", LINK_DELAY)
    cfg = load_model(str(model))
    n, dt = 400, 1e-3
    t = np.arange(n) * dt
    v = np.sin(2 * math.pi * 3 * t)
    meas = {"shoulder_pitch/position": np.full(n, 7.0), "shoulder_yaw/position": np.full(n, -7.0)}
    ctx = OutputContext(np.array([0, 200]), meas)
    out = apply_output_transforms(output_transforms(cfg), t, {"shoulder_pitch/position": v,
                                                               "shoulder_yaw/position": v}, ctx)
    k = int(round(DELAY_S / dt))
    p = out["shoulder_pitch/position"]
    np.testing.assert_allclose(p[200 + k + 1:], v[200 + 1:n - k], atol=1e-12)  # restarted at 200
    np.testing.assert_allclose(p[k + 1:200], v[1:200 - k], atol=1e-12)
    assert np.all(p[200:200 + k] == 7.0) and np.all(p[:k] == 7.0)  # the measurement before the window


def test_streaming_refuses_an_undeclared_transform_and_a_record_says_so(tmp_path):
    model = _truth(tmp_path, "whole_record_detrend", DETREND)
    with pytest.raises(EffectError, match="whole_record_detrend"):
        SimulatedDevice(str(model))
    with pytest.raises(EffectError, match="output_memory_s"):
        StreamingOutputs(output_transforms(load_model(str(model))), ["motor_right/position"])
    bag = tmp_path / "bag"
    env = dict(os.environ)
    proc = subprocess.run([sys.executable, "-m", "shoulder_ros.sim_cli", "record", "--model", str(model),
                           "--experiment", "multisine", "--duration", "1", "--out", str(bag), "--quiet"],
                          capture_output=True, text=True, env=env, timeout=120)
    assert proc.returncode != 0
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1, proc.stderr
    assert lines[0].startswith("shoulder-sim record: error:") and "'whole_record_detrend'" in lines[0]
    assert not bag.exists()


def test_run_csv_applies_output_effects(tmp_path):
    """``shoulder-sim run`` (open loop, whole record) applies every output transform, the
    non-causal one too, and ``--no-output-effects`` leaves the plant's signals."""
    model = _truth(tmp_path, "whole_record_detrend", DETREND)
    n = 500
    t = np.arange(n) * 1e-3
    tau = np.column_stack([0.05 * np.sin(2 * math.pi * 2 * t), 0.03 * np.ones(n)])
    inp = tmp_path / "in.csv"
    np.savetxt(inp, np.column_stack([t, tau]), delimiter=",", header="t,motor_right,motor_left", comments="",
               fmt="%.10g")
    outs = {}
    for flag in ([], ["--no-output-effects"]):
        out = tmp_path / f"out{len(flag)}.csv"
        assert sim_main(["run", "--model", str(model), "--input", str(inp), "--out", str(out)] + flag) == 0
        with open(out) as fh:
            names = fh.readline().strip().split(",")
        a = np.loadtxt(out, delimiter=",", skiprows=1)
        outs[len(flag)] = {nm: a[:, i] for i, nm in enumerate(names)}
    raw, seen = outs[1]["motor_right/position"], outs[0]["motor_right/position"]
    assert np.ptp(raw) > 1e-3
    np.testing.assert_allclose(seen, raw - np.mean(raw), atol=1e-8)
    np.testing.assert_allclose(outs[0]["motor_left/position"], outs[1]["motor_left/position"], atol=0)


def test_streaming_equals_batch_on_irregular_samples(tmp_path):
    """The ``plant_sim`` node samples after 1-3 steps (catching up) and may sample twice at one
    time: the streamed transform equals the whole-record one on those samples."""
    cfg = load_model(str(_truth(tmp_path, "link_delay", LINK_DELAY)))
    tr = output_transforms(cfg)
    rng = np.random.default_rng(0)
    t = np.cumsum(rng.integers(1, 4, 2000)) * 1e-3
    v = np.sin(7.0 * t)
    names = ["shoulder_pitch/position", "shoulder_yaw/position"]
    stream = StreamingOutputs(tr, names)
    got = []
    for k in range(len(t)):
        if k % 7 == 0:
            stream(t[k], [0.0, 0.0])  # replaced by the next sample at the same time
        got.append(stream(t[k], [v[k], -v[k]]))
    got = np.array(got)
    ref = np.interp(t - DELAY_S, t, v, left=v[0])  # computed here
    np.testing.assert_allclose(got[:, 0], ref, atol=1e-12)
    np.testing.assert_allclose(got[:, 1], -ref, atol=1e-12)
    assert np.max(np.abs(ref - v)) > 0.05
