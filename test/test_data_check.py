"""The recording check (shoulder_ros.analysis.data_check) and its CLI behaviour.

Every recording is made here: a rotary servo axis under a PD loop (simulate_closed_loop: inertia,
viscous and Coulomb friction, low-frequency moves with holds where stiction stops it, a quantised
1000 counts/rev encoder, current-sensor noise) at 250 Hz and 1 kHz, and the shoulder's virtual
identification experiment (nominal + 0.02 N m motor friction). Faults are then put in by hand; the expected rows
and times are those of the faults, the standstill truth comes from a noise-free unquantised twin
of the same run.
"""
from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from scipy.signal import lfilter

from shoulder_ros.analysis.cli import load_recording, main
from shoulder_ros.analysis.data_check import (RecordingError, check_and_clean, check_recording, clean_recording,
                                              encoder_quantum, standstill_mask)
from shoulder_ros.analysis.single_axis import SingleAxisFamily, simulate_closed_loop
from shoulder_ros.io.bag_io import write_csv
from shoulder_ros.io.recording import Recording

ROOT = Path(__file__).resolve().parents[1]
U = "motor_driver/applied/axis/effort"
Q = "joint_states/axis/position"
CPR = 1000
QUANTUM = 2 * math.pi / CPR
TRUTH = {"inertia": {"mass_or_inertia": 0.02}, "viscous_friction": {"Fv": 0.05}, "coulomb_friction": {"Fc": 0.3}}
HOLD_S = 2.0


def _reference(t: np.ndarray, seed: int) -> np.ndarray:
    """Steps to random targets every HOLD_S, through a 1 Hz first-order filter (smooth PD moves)."""
    rng = np.random.default_rng(100 + seed)
    rate = 1.0 / (t[1] - t[0])
    ref = np.zeros_like(t)
    step = int(round(HOLD_S * rate))
    for k0 in range(0, len(t), step):
        ref[k0:] = rng.uniform(-2.0, 2.0)
    a = math.exp(-2 * math.pi * 1.0 / rate)
    return lfilter([1 - a], [1, -a], ref)


def axis_recording(rate: float = 1000.0, seed: int = 0, duration: float = 20.0, quantum: float = QUANTUM,
                   **kw) -> Recording:
    t = np.arange(int(round(duration * rate))) / rate
    return simulate_closed_loop(SingleAxisFamily(TRUTH), t, _reference(t, seed), kp=5.0, kv=0.3,
                                force_noise_std=kw.pop("force_noise_std", 0.01), position_quantum=quantum,
                                seed=seed, **kw)


def stick_slip_run(rate: float, seed: int, duration: float = 20.0) -> tuple[Recording, np.ndarray, np.ndarray]:
    """The PD servo axis with exact stick-slip friction (static 0.4 N m, kinetic 0.3 N m, viscous
    0.05 N m s/rad, 0.02 kg m^2), a 1000 counts/rev encoder and 0.01 N m current noise; returns the
    recording, the true stuck flag per sample (velocity exactly zero, held by static friction) and
    the true position."""
    J, Fv, Fc, Fs, kp, kv, sub = 0.02, 0.05, 0.3, 0.4, 5.0, 0.3, 20
    rng = np.random.default_rng(seed)
    dt = 1.0 / rate
    t = np.arange(int(round(duration * rate))) * dt
    ref = _reference(t, seed)
    h = dt / sub
    q, v, stuck, prev = float(ref[0]), 0.0, True, None
    qm_rec, f_rec, stuck_rec, q_rec = np.zeros(len(t)), np.zeros(len(t)), np.zeros(len(t), bool), np.zeros(len(t))
    for k in range(len(t)):
        qm = QUANTUM * round(q / QUANTUM)
        f = kp * (ref[k] - qm) - (0.0 if prev is None else kv * (qm - prev) / dt)
        prev = qm
        qm_rec[k], f_rec[k], stuck_rec[k], q_rec[k] = qm, f + 0.01 * rng.standard_normal(), stuck, q
        for _ in range(sub):
            if stuck and abs(f) <= Fs:
                continue
            direction = math.copysign(1.0, v if v != 0.0 else f)
            v_new = v + (f - Fc * direction - Fv * v) / J * h
            if v != 0.0 and v_new * v <= 0.0:  # velocity reaches zero: static friction takes over
                v, stuck = 0.0, abs(f) <= Fs
            else:
                v, stuck = v_new, False
            q += v * h
    return Recording(t, {U: f_rec, Q: qm_rec}, source="stick_slip_run"), stuck_rec, q_rec


@pytest.fixture(scope="module")
def analyst():
    return SingleAxisFamily({"inertia": {"mass_or_inertia": 0.03}, "viscous_friction": {"Fv": 0.02}})


@pytest.fixture(scope="module")
def model_yaml(tmp_path_factory):
    p = tmp_path_factory.mktemp("model") / "axis.yaml"
    p.write_text("model: single_axis\naxis: axis\neffects:\n  inertia: {mass_or_inertia: 0.03}\n"
                 "  viscous_friction: {Fv: 0.02}\n")
    return p


@pytest.fixture(scope="module")
def shoulder_rec():
    from shoulder_ros.analysis.virtual_experiment import run_experiment, to_recording
    from shoulder_ros.model import load_model

    truth = load_model("nominal").added("motor_friction", {"coulomb_friction_nm": 0.02})
    return to_recording(run_experiment(truth, "identification", 6.0, seed=0, rate_hz=1000.0))


def _codes(res, *sev):
    return sorted({f.code for f in res.findings if not sev or f.severity in sev})


def _edit_cell(src: Path, dst: Path, row: int, column: str, text: str) -> int:
    """Copy a CSV written by write_csv, replacing data row ``row`` of ``column``; returns its line."""
    lines = src.read_text().splitlines()
    col = lines[0].split(",").index(column)
    cells = lines[row + 1].split(",")
    cells[col] = text
    lines[row + 1] = ",".join(cells)
    dst.write_text("\n".join(lines) + "\n")
    return row + 2


# ------------------------------------------------------------------------------ clean data: silent
@pytest.mark.parametrize("rate", [250.0, 1000.0])
@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_clean_axis_recordings_give_no_error_and_no_warning(rate, seed, analyst):
    rec = axis_recording(rate, seed)
    for fam in (analyst, None):
        res = check_recording(rec, fam)
        assert _codes(res, "error", "warning") == [], [f.line() for f in res.findings]
        assert res.ok(clean=False)
    assert res.quanta[Q] == pytest.approx(QUANTUM, rel=1e-9)  # the encoder's count, found in the data


def test_clean_unquantised_noisy_axis_gives_no_error(analyst):
    rec = axis_recording(1000.0, 5, quantum=0.0, position_noise_std=2e-4)
    res = check_recording(rec, analyst)
    assert _codes(res, "error", "warning") == []
    assert res.quanta[Q] == 0.0


def test_clean_shoulder_recording(shoulder_rec):
    from shoulder_ros.analysis.shoulder_family import ShoulderFamily
    from shoulder_ros.model import load_model

    res = check_recording(shoulder_rec, ShoulderFamily(load_model("nominal")))
    assert _codes(res, "error", "warning") == [], [f.line() for f in res.findings]
    by = res.standstill_by_channel
    assert len(by) == 4 and np.array_equal(res.standstill, np.logical_and.reduce(list(by.values())))
    # encoder counts of robot.yaml: motors 1000, links 65536 counts per revolution
    assert res.quanta["joint_states/motor_right/position"] == pytest.approx(2 * math.pi / 1000, rel=1e-6)
    assert res.quanta["joint_states/shoulder_pitch/position"] == pytest.approx(2 * math.pi / 65536, rel=1e-6)
    # the experiment's driver clamps at 2 N m: reported as info (the applied torque is after the limit)
    sat = [f for f in res.findings if f.code == "saturated"]
    u = np.column_stack([shoulder_rec.channels[f"motor_driver/applied/{m}/effort"]
                         for m in ("motor_right", "motor_left")])
    if sat:  # the mask is the union over both motors: at every masked sample one is at the limit
        assert all(f.severity == "info" for f in sat)
        assert np.all(np.any(np.abs(np.abs(u[res.saturated]) - 2.0) < 1e-9, axis=1))


@pytest.mark.parametrize("experiment, rate, seed", [("multisine", 250.0, 2), ("sweep_yaw", 1000.0, 4)])
def test_clean_shoulder_experiments_other_rates_and_seeds(experiment, rate, seed):
    from shoulder_ros.analysis.shoulder_family import ShoulderFamily
    from shoulder_ros.analysis.virtual_experiment import run_experiment, to_recording
    from shoulder_ros.model import load_model

    truth = load_model("nominal").added("motor_friction", {"coulomb_friction_nm": 0.02})
    rec = to_recording(run_experiment(truth, experiment, 4.0, seed=seed, rate_hz=rate))
    res = check_recording(rec, ShoulderFamily(load_model("nominal")))
    assert _codes(res, "error", "warning") == [], [f.line() for f in res.findings]


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_realistic_generators_pass_and_their_joined_runs_do_not(seed):
    """The realistic recordings of test/realistic.py (exact stick-slip PD servo, 250 Hz robot axis
    with commanded torque, one-direction open-loop steps): no error, no warning; two of its runs
    joined as a careless user does: the seam at the index the generator reports."""
    import realistic as R

    law = R.random_truth_law(seed)
    for rec in (R.pd_servo(law, 8.0, seed=seed), R.robot_axis_250hz(None, 12.0, seed=seed),
                R.open_loop_steps(law, 6.0, seed=seed)):
        res = check_recording(rec)
        assert _codes(res, "error", "warning") == [], [f.line() for f in res.findings]
    joined = R.joined_runs(R.pd_servo(law, 8.0, seed=seed), R.pd_servo(law, 1.5, seed=seed + 10),
                           position_jump=1e-3)
    res = check_recording(joined)
    (f,) = res.blocking(clean=False)
    assert f.code == "seam" and f.row == joined.meta["truth"]["seam_index"]
    assert check_recording(clean_recording(joined, res)[0]).ok(clean=False)


def test_emps_real_data_passes():
    path = ROOT.parent / "shared" / "data" / "emps" / "DATA_EMPS.mat"
    if not path.is_file():
        pytest.skip("EMPS data absent")
    from shoulder_ros.analysis.emps import load_emps
    from shoulder_ros.analysis.families import load_family

    res = check_recording(load_emps(path), load_family(ROOT / "msg_config" / "models" / "emps_initial.yaml"))
    assert _codes(res, "error", "warning") == []


# ---------------------------------------------------------------------------- NaN and bad cells
def test_nan_cell_refused_with_one_line(tmp_path, model_yaml, capsys):
    rec = axis_recording(1000.0, 0, duration=8.0)
    write_csv(rec, tmp_path / "clean.csv")
    line = _edit_cell(tmp_path / "clean.csv", tmp_path / "nan.csv", 4000, U, "nan")
    rc = main(["diagnose", str(tmp_path / "nan.csv"), "--model", str(model_yaml), "--quiet"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2
    assert len(err) == 1 and "Traceback" not in err[0]
    assert err[0].startswith(f"shoulder-analyze: {tmp_path / 'nan.csv'}: {U} row 4000 (line {line}, t=4 s): ")
    assert "non-finite" in err[0] and "NaN" in err[0]


def test_non_numeric_cell_refused_with_one_line(tmp_path, model_yaml, capsys):
    rec = axis_recording(1000.0, 0, duration=4.0)
    write_csv(rec, tmp_path / "clean.csv")
    line = _edit_cell(tmp_path / "clean.csv", tmp_path / "bad.csv", 1234, Q, "0.12.3")
    rc = main(["compare", str(tmp_path / "bad.csv"), "--model", str(model_yaml), "--quiet"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "Traceback" not in err[0]
    assert f"bad.csv:{line}: column '{Q}': non-numeric cell '0.12.3' (row 1234, t=1.234 s)" in err[0]
    _edit_cell(tmp_path / "clean.csv", tmp_path / "empty.csv", 7, U, "")
    assert main(["check", str(tmp_path / "empty.csv")]) == 2
    assert "empty cell (row 7" in capsys.readouterr().err


def test_console_script_prints_no_traceback(tmp_path, model_yaml):
    rec = axis_recording(1000.0, 1, duration=4.0)
    write_csv(rec, tmp_path / "clean.csv")
    _edit_cell(tmp_path / "clean.csv", tmp_path / "nan.csv", 2000, Q, "inf")
    exe = Path(sys.executable).with_name("shoulder-analyze")
    cmd = [str(exe)] if exe.exists() else [sys.executable, "-m", "shoulder_ros.analysis.cli"]
    env = {**os.environ, "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    p = subprocess.run(cmd + ["improve", str(tmp_path / "nan.csv"), "--model", str(model_yaml)],
                       capture_output=True, text=True, timeout=120, env=env)
    assert p.returncode == 2
    assert "Traceback" not in p.stderr
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and f"{Q} row 2000" in lines[0] and "+inf" in lines[0]
    p = subprocess.run(cmd + ["check", str(tmp_path / "missing.csv")], capture_output=True, text=True,
                       timeout=120, env=env)
    assert p.returncode == 2 and "Traceback" not in p.stderr and "no such file" in p.stderr


def test_unreadable_inputs_give_one_line(tmp_path, model_yaml, capsys):
    (tmp_path / "x.mat").write_bytes(b"garbage")
    (tmp_path / "bag").mkdir()
    (tmp_path / "h.csv").write_text("a,b\n1,2\n")
    cases = [(["check", str(tmp_path / "x.mat")], "not a readable MATLAB file"),
             (["diagnose", str(tmp_path / "bag"), "--model", str(model_yaml)], "no metadata.yaml"),
             (["export", str(tmp_path / "bag"), "--out", str(tmp_path / "o.csv")], "no metadata.yaml"),
             (["compare", str(tmp_path / "h.csv"), "--model", str(model_yaml)], "no 't' column"),
             (["compare", str(tmp_path / "h.csv"), "--model", str(tmp_path / "none.yaml")], "cannot load the model")]
    for argv, what in cases:
        assert main(argv) == 2, argv
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith("shoulder-analyze: ") and what in err[0], (argv, err)


def test_nan_at_the_start_is_cut_and_said(tmp_path, model_yaml, capsys, analyst):
    rec = axis_recording(1000.0, 2, duration=5.0)
    rec.channels[U][:25] = np.nan  # the first 25 ms before the driver published
    write_csv(rec, tmp_path / "start.csv")
    cleaned = load_recording(tmp_path / "start.csv", family=analyst)
    err = capsys.readouterr().err
    assert "note:" in err and "cut to rows 25..4999" in err
    assert len(cleaned) == len(rec) - 25 and cleaned.t[0] == pytest.approx(0.025)
    assert np.isfinite(cleaned.channels[U]).all()
    chk = cleaned.meta["check"]
    json.dumps(chk)  # JSON-able as it stands
    assert chk["ok"] and [f["code"] for f in chk["handled"]] == ["nonfinite"]
    assert chk["handled"][0]["row"] == 0 and chk["handled"][0]["done"] == "cut"
    # --no-clean refuses instead
    assert main(["compare", str(tmp_path / "start.csv"), "--model", str(model_yaml), "--no-clean", "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and f"{U} row 0" in err[0] and "--no-clean" in err[0]
    assert main(["check", str(tmp_path / "start.csv"), "--model", str(model_yaml)]) == 0
    assert main(["check", str(tmp_path / "start.csv"), "--model", str(model_yaml), "--no-clean"]) == 2
    assert main(["check", str(tmp_path / "start.csv"), "--min-keep", "0.999"]) == 2  # 99.5 % kept < 99.9 %
    capsys.readouterr()


def test_nan_in_an_unused_channel_is_not_cut(analyst):
    rec = axis_recording(1000.0, 0, duration=4.0)
    rec.channels["reference/axis/position"] = np.where(np.arange(len(rec)) % 7 == 0, np.nan, 0.0)
    res = check_recording(rec, analyst)
    assert _codes(res, "error") == [] and "nonfinite" in _codes(res, "info")
    assert "nonfinite" in _codes(check_recording(rec), "error")  # without a model every channel counts


# ----------------------------------------------------------------------------------------- time
def test_gap_is_found_and_cut(analyst):
    rec = axis_recording(1000.0, 0, duration=10.0)
    k = 9000  # 50 samples lost at t = 9 s
    keep = np.r_[0:k, k + 50:len(rec)]
    gap = Recording(rec.t[keep], {c: v[keep] for c, v in rec.channels.items()})
    res = check_recording(gap, analyst)
    (f,) = [f for f in res.findings if f.code == "gap"]
    assert f.severity == "error" and f.fix == "cut" and f.row == k and f.time_s == pytest.approx(9.05)
    assert "about 50 samples missing" in f.message
    cleaned, lines = clean_recording(gap, res)
    assert len(cleaned) == k and "gaps" in lines[0]
    assert check_recording(cleaned, analyst).ok(clean=False)
    # the same gap in the middle: what is left is half the experiment, refused with the span named
    mid = np.r_[0:5000, 5050:len(rec)]
    res = check_recording(Recording(rec.t[mid], {c: v[mid] for c, v in rec.channels.items()}), analyst)
    (f,) = res.blocking()
    assert f.code == "gap" and "longest clean span is rows 0..4999 (t=0..4.999 s), 50 %" in f.message


def test_missing_single_samples_are_resampled(analyst):
    rec = axis_recording(1000.0, 3, duration=6.0)
    drop = np.array([1500, 3200, 3201, 4700])
    keep = np.setdiff1d(np.arange(len(rec)), drop)
    holey = Recording(rec.t[keep], {c: v[keep] for c, v in rec.channels.items()})
    res = check_recording(holey, analyst)
    assert _codes(res, "error") == ["non_uniform"] and res.blocking(clean=False)
    cleaned, lines = clean_recording(holey, res)
    assert len(cleaned) == len(rec) and np.allclose(np.diff(cleaned.t), 1e-3, rtol=1e-9, atol=0)
    assert "resampled" in lines[0]
    # linear interpolation over 2-3 periods errs below one encoder count (docstring bound)
    err = np.abs(cleaned.channels[Q][drop] - rec.channels[Q][drop])
    assert err.max() <= QUANTUM + 1e-12
    assert check_recording(cleaned, analyst).ok(clean=False)


def test_jittered_stamps_are_resampled(analyst):
    rec = axis_recording(250.0, 1, duration=8.0)
    jit = rec.t + np.random.default_rng(0).uniform(-0.2, 0.2, len(rec)) * 4e-3  # +-20 % of a period
    res = check_recording(Recording(jit, dict(rec.channels)), analyst)
    (f,) = res.blocking(clean=False)
    assert f.code == "non_uniform" and f.fix == "resample"
    assert check_and_clean(Recording(jit, dict(rec.channels)), analyst)[1].ok(clean=False)


@pytest.mark.parametrize("factor, unit", [(1e3, "ms"), (1e6, "us")])
def test_time_in_ms_or_us_is_refused(factor, unit, analyst):
    rec = axis_recording(1000.0, 0, duration=3.0)
    res = check_recording(Recording(rec.t * factor, dict(rec.channels)), analyst)
    (f,) = res.blocking()
    assert f.code == "time_unit" and f.channel == "t" and f.fix is None
    assert f"if t is in {unit}, the rate is 1000 Hz and the duration 2.999 s" in f.message


def test_time_reset_is_a_seam(tmp_path, capsys, analyst):
    a, b = axis_recording(1000.0, 0, duration=8.0), axis_recording(1000.0, 1, duration=1.0)
    joined = Recording(np.r_[a.t, b.t], {c: np.r_[a.channels[c], b.channels[c]] for c in a.channels})
    res = check_recording(joined, analyst)
    f = [f for f in res.findings if f.code == "time_backwards"][0]
    assert f.row == len(a) and "time reset" in f.message and f.fix == "cut"
    cleaned, _ = clean_recording(joined, res)
    assert len(cleaned) == len(a)
    write_csv(joined, tmp_path / "reset.csv")  # a CSV is refused when read, one line with the row
    assert main(["check", str(tmp_path / "reset.csv")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and f"row {len(a)})" in err[0] and "time reset" in err[0]


# ------------------------------------------------------------------------------------------ units
def test_shoulder_angles_in_degrees(shoulder_rec):
    from shoulder_ros.analysis.shoulder_family import ShoulderFamily
    from shoulder_ros.model import load_model

    fam = ShoulderFamily(load_model("nominal"))
    for joint in ("shoulder_pitch", "motor_left"):
        ch = dict(shoulder_rec.channels)
        c = f"joint_states/{joint}/position"
        ch[c] = np.degrees(ch[c])
        res = check_recording(Recording(shoulder_rec.t, ch), fam)
        bad = [f for f in res.blocking() if f.code == "angle_unit"]
        assert bad and bad[0].channel == c and "degrees" in bad[0].message, [f.line() for f in res.findings]


def test_small_link_motion_in_degrees_is_found_by_scale():
    """A link motion of +-0.6 deg stays inside every range bound in degrees; the encoder quantum
    (quantised) or the link/motor scale (unquantised) gives the unit away."""
    from shoulder_ros.model.kinematics import joint_to_motor

    t = np.arange(4000) * 1e-3
    pitch, yaw = 0.01 * np.sin(2 * np.pi * 0.7 * t), 0.008 * np.sin(2 * np.pi * 0.45 * t + 1)
    mr, ml = joint_to_motor(pitch, yaw)
    q_l, q_m = 2 * np.pi / 65536, 2 * np.pi / 1000
    for quantised in (True, False):
        ql = (lambda x: q_l * np.round(x / q_l)) if quantised else (lambda x: x)
        qm = (lambda x: q_m * np.round(x / q_m)) if quantised else (lambda x: x)
        ch = {"joint_states/shoulder_pitch/position": np.degrees(ql(pitch)),
              "joint_states/shoulder_yaw/position": np.degrees(ql(yaw)),
              "joint_states/motor_right/position": qm(mr), "joint_states/motor_left/position": qm(ml),
              "motor_driver/applied/motor_right/effort": 0.1 * np.sin(t), "motor_driver/applied/motor_left/effort": 0.1 * np.cos(t)}
        res = check_recording(Recording(t, ch))
        msgs = [f.message for f in res.blocking() if f.code == "angle_unit"]
        assert msgs, [f.line() for f in res.findings]
        assert ("360/65536 (degrees)" in msgs[0]) if quantised else ("the link looks like degrees" in msgs[0])
        ch["joint_states/shoulder_pitch/position"] = ql(pitch)
        ch["joint_states/shoulder_yaw/position"] = ql(yaw)
        assert [f for f in check_recording(Recording(t, ch)).findings if f.code == "angle_unit"] == []


# ------------------------------------------------------------------------------------------ seams
def _join(a: Recording, b: Recording, shift: float = 0.0) -> Recording:
    """b appended after a on one continuous clock (b's positions shifted by ``shift``)."""
    t = np.r_[a.t, a.t[-1] + (b.t - b.t[0]) + (a.t[1] - a.t[0])]
    ch = {c: np.r_[a.channels[c], b.channels[c] + (shift if c == Q else 0.0)] for c in a.channels}
    return Recording(t, ch)


@pytest.mark.parametrize("rate", [250.0, 1000.0])
def test_two_runs_joined_are_found_at_the_seam(rate, analyst):
    a = axis_recording(rate, 0, duration=16.0)
    b = axis_recording(rate, 7, duration=3.0)
    k = len(a)
    res = check_recording(_join(a, b), analyst)
    (f,) = [f for f in res.findings if f.code == "seam"]
    assert f.row == k and f.fix == "cut" and f.severity == "error"
    cleaned, _ = clean_recording(_join(a, b), res)
    assert len(cleaned) == k and check_recording(cleaned, analyst).ok(clean=False)
    # equal halves: refused, the longest clean span named
    res = check_recording(_join(axis_recording(rate, 0, duration=8.0), axis_recording(rate, 7, duration=8.0)),
                          analyst)
    assert [f.code for f in res.blocking()] == ["seam"] and "longest clean span" in res.blocking()[0].message
    assert check_recording(_join(axis_recording(rate, 0, duration=8.0), axis_recording(rate, 7, duration=8.0)),
                           analyst, min_keep=0.4).ok()  # the user accepts half


def test_velocity_only_seam(analyst):
    """Runs joined where the positions meet but the velocity jumps (the position matched, as a
    user who subtracts the offset would): still a seam."""
    fine = 2 * math.pi / 65536  # a 16-bit encoder: the velocity jump is many counts per sample
    a = axis_recording(1000.0, 0, duration=16.0, quantum=fine)
    b = axis_recording(1000.0, 4, duration=3.0, quantum=fine)
    q_a, q_b = a.channels[Q], b.channels[Q]
    # cut run a while it moves fast, so the velocity jump at the seam is large
    v_a = np.gradient(q_a, 1e-3)
    i = int(np.argmax(np.abs(v_a[: len(q_a) - 100])))
    a = a.slice(0, i + 1)
    joined = _join(a, b, shift=q_a[i] - q_b[0])
    res = check_recording(joined, analyst)
    seams = [f for f in res.findings if f.code == "seam"]
    assert seams and abs(seams[0].row - (i + 1)) <= 1, [f.line() for f in res.findings]


def test_single_sample_outlier_is_repaired(analyst):
    rec = axis_recording(1000.0, 1, duration=8.0)
    q = rec.channels[Q].copy()
    rows = np.array([3000, 6100])
    bad = q.copy()
    bad[rows] += np.array([0.5, -40 * QUANTUM])  # glitches: 0.5 rad and 40 counts
    res = check_recording(Recording(rec.t, {U: rec.channels[U], Q: bad}), analyst)
    assert _codes(res, "error") == ["outlier"]
    (f,) = res.blocking(clean=False)
    assert f.row == 3000 and f.count == 2 and f.fix == "repair"
    cleaned, lines = clean_recording(Recording(rec.t, {U: rec.channels[U], Q: bad}), res)
    assert "2 outlier(s)" in lines[0] and len(cleaned) == len(rec)
    assert np.max(np.abs(cleaned.channels[Q] - q)) <= QUANTUM  # the mean of two neighbours: within a count
    assert check_recording(cleaned, analyst).ok(clean=False)


# ------------------------------------------------------------------------------------- saturation
def test_saturated_input_mask(analyst):
    rec = axis_recording(1000.0, 0, duration=12.0)
    u = rec.channels[U]
    lim = 0.6 * np.max(np.abs(u))
    clipped = np.clip(u, -lim, lim)
    truth = np.abs(u) >= lim
    for name, sev in ((U, "info"), ("motor_commands/axis/effort", "warning")):
        ch = {Q: rec.channels[Q], name: clipped}
        res = check_recording(Recording(rec.t, ch))
        (f,) = [f for f in res.findings if f.code == "saturated"]
        assert f.severity == sev and f.channel == name
        # every clamped run of >= 10 samples is in the mask, nothing else is
        long_runs = np.zeros(len(u), bool)
        idx = np.flatnonzero(np.diff(np.r_[0, truth.astype(int), 0]))
        for s0, s1 in zip(idx[::2], idx[1::2]):
            if s1 - s0 >= 10:
                long_runs[s0:s1] = True
        assert long_runs.any()
        np.testing.assert_array_equal(res.saturated, long_runs)


def test_step_excitation_is_not_saturation():
    """Open-loop torque steps in one direction: the top level is held as long as the others."""
    t = np.arange(20000) * 1e-3
    levels = np.r_[0.2, 0.5, 1.0, 0.7, 0.3, 1.0, 0.4, 0.8]
    u = np.repeat(levels, 2500)
    q = QUANTUM * np.round(np.cumsum(np.cumsum(u - 0.1)) * 1e-6 / QUANTUM)
    res = check_recording(Recording(t, {U: u, Q: q}))
    assert "saturated" not in _codes(res)


# ------------------------------------------------------------------------------------- standstill
@pytest.mark.parametrize("rate, seed", [(1000.0, 0), (250.0, 1), (1000.0, 2)])
def test_standstill_segments_and_mask(rate, seed, analyst):
    rec, stuck, q_true = stick_slip_run(rate, seed)
    dt = 1.0 / rate
    res = check_recording(rec, analyst)
    assert _codes(res, "error", "warning") == []
    m = res.standstill
    (f,) = [f for f in res.findings if f.code == "standstill"]
    assert f.severity == "info" and f.count == len(res.standstill_segments())
    # every stop held by stiction for >= 0.3 s is found whole; the mask holds little else
    edges = np.diff(np.r_[0, stuck.astype(int), 0])
    holds = [(a, b) for a, b in zip(np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)) if (b - a) * dt >= 0.3]
    assert len(holds) >= 5
    for a, b in holds:
        assert m[a:b].all(), (a, b)
    long_holds = np.zeros(len(m), bool)
    for a, b in holds:
        long_holds[a:b] = True
    # the other flagged samples creep (stick-slip, the slow end of a move) by less than the
    # encoder resolves: each lies in a 0.1 s window over which the true position spans < 2 counts
    nw = int(round(0.1 / dt))
    w = np.lib.stride_tricks.sliding_window_view(q_true, nw)
    slow_window = (w.max(axis=1) - w.min(axis=1)) < 2 * QUANTUM
    in_slow = np.zeros(len(m), bool)
    for s0 in np.flatnonzero(slow_window):
        in_slow[s0:s0 + nw] = True
    assert np.all(in_slow[m & ~stuck])
    assert (m & ~stuck).sum() < 0.35 * m.sum()  # most of the flagged time is truly stuck
    # the mask travels with the recording
    out, res2, _notes = check_and_clean(rec, analyst)
    np.testing.assert_array_equal(standstill_mask(out), res2.standstill)
    np.testing.assert_array_equal(standstill_mask(out, Q), res2.standstill_by_channel[Q])


# ---------------------------------------------------------------------------------------- metadata
def test_plant_diagnostics_and_clocks(analyst):
    rec = axis_recording(1000.0, 0, duration=10.0)
    r = Recording(rec.t, dict(rec.channels), meta={"dropped_steps": 3})
    (f,) = check_recording(r, analyst).blocking()
    assert f.code == "dropped_steps" and "3 step(s)" in f.message
    r.meta["bad_spans"] = [(9.5, 10.0, "joint_states: no message for 500 ms (stall)")]
    res = check_recording(r, analyst)
    assert res.ok() and not res.ok(clean=False)
    cleaned, _ = clean_recording(r, res)
    assert cleaned.t[-1] == pytest.approx(9.5) and len(cleaned) == 9501  # the span's ends are real messages
    # a device gap: the device clock paused, no sample inside, the samples around stay consistent
    r.meta = {"bad_spans": [(4.2, 4.2, "plant: dropped 3 steps"), (7.0005, 7.0005, "plant: dropped 1 steps")]}
    res = check_recording(r, analyst)
    assert res.ok(clean=False) and [f.count for f in res.findings if f.code == "bad_span"] == [2]
    r = Recording(rec.t, dict(rec.channels),
                  meta={"topic_time_ranges": {"joint_states": (0.0, 10.0), "motor_driver/applied": (0.2, 10.2)}})
    (f,) = check_recording(r, analyst).blocking()
    assert f.code == "clock" and "different clocks" in f.message
    r.meta["topic_time_ranges"]["motor_driver/applied"] = (0.2, 10.001)  # started later, same clock
    assert check_recording(r, analyst).ok(clean=False)
    r.meta = {"time_base": {"joint_states": {"header_stamp": 10, "receive_time": 0},
                            "motor_driver/applied": {"header_stamp": 0, "receive_time": 10}}}
    assert "time_base" in _codes(check_recording(r, analyst), "warning")
    r.meta = {"counts": {"joint_states": len(rec) - 40}}  # the bag lost 40 messages, the grid hides it
    assert "bag_gaps" in _codes(check_recording(r, analyst), "warning")
    r.meta = {"counts": {"joint_states": len(rec) + 3}}
    assert check_recording(r, analyst).findings == [f for f in check_recording(rec, analyst).findings]


# ------------------------------------------------------------------------------------------ speed
def test_check_is_fast_on_80_s_of_1khz_shoulder_data(shoulder_rec):
    from shoulder_ros.analysis.shoulder_family import ShoulderFamily
    from shoulder_ros.model import load_model

    n = len(shoulder_rec)
    reps = int(math.ceil(80_000 / n))
    t = np.arange(n * reps) * 1e-3
    big = Recording(t, {c: np.tile(v, reps) for c, v in shoulder_rec.channels.items()})
    fam = ShoulderFamily(load_model("nominal"))
    check_recording(big, fam)
    best = min(_timed(lambda: check_recording(big, fam)) for _ in range(3))
    assert best < 0.6  # 0.1 s measured idle; bound x6 for a loaded CI machine


def _timed(fn) -> float:
    t0 = time.perf_counter()
    fn()
    return time.perf_counter() - t0


def test_encoder_quantum_is_independent_of_offset_and_rejects_noise():
    x = 0.123456 + QUANTUM * np.round(np.sin(np.linspace(0, 20, 5000)) * 300)
    assert encoder_quantum(x) == pytest.approx(QUANTUM, rel=1e-9)
    assert encoder_quantum(x + np.random.default_rng(0).normal(0, 1e-4, len(x))) == 0.0


def test_recording_error_lines():
    with pytest.raises(RecordingError) as ei:
        check_and_clean(Recording(np.arange(2.0), {Q: np.zeros(2)}), None, file="f.csv")
    assert ei.value.lines == ["f.csv: t: 2 samples: nothing to analyse"]
