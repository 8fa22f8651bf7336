"""Red team (recording check, effort units and signs, columns swapped): bad inputs users produce,
through the CLI. Each is refused with its channel and row, never analysed silently.

Before this round (data_check without ``effort_limits`` / ``effort_relation`` / the sign of the
link-motor slope / the sign of the drive gain) every case here passed the check ("verdicts
possible", exit 0): a single-axis force column switched to mN from row k (x1000; ``improve`` then
said "unexplained residual" at 75x the floor), or its sign flipped; a shoulder motor effort in mA
(x1000, the whole file or from row k); a shoulder effort with its sign flipped on one side; the
motor_right / motor_left columns swapped. Clean recordings of 8 seeds of each family raise none of
the new findings (the false-alarm guard below), and every one of those single-axis recordings with
its force negated is flagged. Data: realistic.pd_servo (seed 89) and
realistic.shoulder_pd_moves (seed 3, 10 s).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import realistic as R
from edited_inputs import AXIS_MODEL, refused as _refused, write_edited as _write
from shoulder_ros.analysis.cli import main
from shoulder_ros.analysis.data_check import check_recording
from shoulder_ros.analysis.families import load_family
from shoulder_ros.io.recording import Recording

F, Q = R.axis_channels()
MODEL = AXIS_MODEL
JS_R, APP_R = "joint_states/motor_right/effort", "motor_driver/applied/motor_right/effort"
NEW = {"effort_unit", "effort_scale_change", "effort_sign", "angle_sign"}  # effort_scale: start-dependent


@pytest.fixture(scope="module")
def axis():
    return R.pd_servo(R.truth_law(mass=45.5, viscous=160.0, coulomb=12.2, offset=0.7), 8.0, seed=89)


@pytest.fixture(scope="module")
def shoulder():
    return R.shoulder_pd_moves(duration_s=10.0, seed=3)


@pytest.fixture(scope="module")
def model(tmp_path_factory) -> Path:
    p = tmp_path_factory.mktemp("m") / "axis.yaml"
    p.write_text(MODEL)
    return p




def _scale_from(c: str, f: float, k: int):
    def edit(ch):
        ch[c][k:] *= f
    return edit


@pytest.mark.parametrize("factor", [1000.0, 0.001])
def test_axis_force_unit_switched_mid_file_refused_with_its_row(tmp_path, axis, model, capsys, factor):
    p = _write(axis, tmp_path / "mN.csv", _scale_from(F, factor, 4400))
    err = _refused(capsys, ["check", str(p), "--model", str(model)])
    assert f"{F} row 4400 (line 4402, t=4.4 s)" in err and "changes scale" in err, err
    assert "N to mN or A to mA" in err


def test_axis_force_unit_switch_refused_by_improve_not_unexplained(tmp_path, axis, model, capsys):
    p = _write(axis, tmp_path / "mN2.csv", _scale_from(F, 1000.0, 2000))
    err = _refused(capsys, ["improve", str(p), "--model", str(model), "--fit", "--quiet"])
    assert f"{F} row 2000" in err and "unexplained" not in err


def test_axis_force_in_mN_over_the_whole_file_is_warned(tmp_path, axis, model, capsys):
    # no unit is known for a single axis: the fitted inertia against the model's start (50 kg) says it
    p = _write(axis, tmp_path / "mN_all.csv", _scale_from(F, 1000.0, 0))
    assert main(["check", str(p), "--model", str(model)]) == 0
    out = capsys.readouterr()
    line = next(ln for ln in (out.out + out.err).splitlines() if "starting inertia" in ln)
    assert "warning" in line and F in line and "a force in mN or a current in mA (x1000)" in line
    res = check_recording(axis, load_family(str(model)))
    assert 0.5 < res.thresholds["effort_relation"][F]["inertia_over_start"] < 2  # truth 45.5 kg, start 50


def test_axis_force_sign_flipped_refused(tmp_path, axis, model, capsys):
    p = _write(axis, tmp_path / "neg.csv", lambda ch: ch.__setitem__(F, -ch[F]))
    err = _refused(capsys, ["check", str(p), "--model", str(model)])
    assert f"{F} row" in err and "feeds energy into the motion" in err and "sign is flipped" in err


@pytest.mark.parametrize("col", [JS_R, APP_R])
def test_shoulder_effort_in_mA_refused(tmp_path, shoulder, capsys, col):
    p = _write(shoulder, tmp_path / "mA.csv", _scale_from(col, 1000.0, 0))
    err = _refused(capsys, ["check", str(p)])
    assert f"{col} row" in err and "x1000: mA or mN m" in err


def test_shoulder_effort_unit_switched_mid_file_names_the_row(tmp_path, shoulder, capsys):
    k = 5500
    p = _write(shoulder, tmp_path / "mA_k.csv", _scale_from(JS_R, 1000.0, k))
    err = _refused(capsys, ["check", str(p)])
    line = next(ln for ln in err.splitlines() if JS_R in ln and "beyond" in ln)
    row = int(line.split(f"{JS_R} row ")[1].split()[0])
    assert k <= row < k + 200, line  # the first row beyond the limit after the switch (standstill: small torque)
    assert f"a unit switched from row {row}" in line


@pytest.mark.parametrize("col", [JS_R, APP_R])
def test_shoulder_effort_sign_flipped_refused(tmp_path, shoulder, capsys, col):
    p = _write(shoulder, tmp_path / "neg.csv", lambda ch: ch.__setitem__(col, -ch[col]))
    err = _refused(capsys, ["check", str(p)])
    assert "gain -1" in err and "sign flipped" in err


def test_shoulder_motor_columns_swapped_refused(tmp_path, shoulder, capsys):
    def edit(ch):
        for s in ("position", "velocity", "effort"):
            for tp in ("joint_states", "motor_driver/applied"):
                a, b = f"{tp}/motor_right/{s}", f"{tp}/motor_left/{s}"
                if a in ch and b in ch:
                    ch[a], ch[b] = ch[b].copy(), ch[a].copy()
    p = _write(shoulder, tmp_path / "swap.csv", edit)
    err = _refused(capsys, ["check", str(p)])
    assert "joint_states/shoulder_yaw/position row 0" in err and "look swapped" in err


# false-alarm guard: clean recordings of both families, 8 seeds each --------------------------------
@pytest.mark.parametrize("seed", range(1, 9))
def test_clean_axis_recordings_raise_none_of_the_new_findings(seed, model):
    fam = load_family(str(model))
    law = R.truth_law(mass=30 + 5 * seed, viscous=100.0 + 20 * seed, coulomb=5.0 + seed, offset=0.3 * seed)
    for rec in (R.pd_servo(law, 8.0, seed=seed), R.robot_axis_250hz(seed=seed), R.open_loop_steps(law, seed=seed)):
        res = check_recording(rec, fam)
        assert not [f.line() for f in res.findings if f.code in NEW]
        g = res.thresholds["effort_relation"][F]["scale_ratio"]
        assert 1 / 5 < abs(g) < 5  # the threshold is 20: a margin of 4x over clean data
        flipped = Recording(rec.t, {**rec.channels, F: -np.asarray(rec.channels[F])})
        assert [f.code for f in check_recording(flipped, fam).findings if f.code in NEW] == ["effort_sign"]


@pytest.mark.parametrize("seed", range(1, 9))
def test_clean_shoulder_recordings_raise_none_of_the_new_findings(seed):
    res = check_recording(R.shoulder_pd_moves(duration_s=10.0, seed=seed), load_family("nominal"))
    assert not [f.line() for f in res.findings if f.code in NEW]
    assert all(0.9 < s < 1.1 for s in res.thresholds["link_motor_slope"].values())


def test_shoulder_pitch_yaw_columns_swapped_named(tmp_path, shoulder, capsys):
    def edit(ch):
        for s in ("position", "velocity"):
            a, b = f"joint_states/shoulder_pitch/{s}", f"joint_states/shoulder_yaw/{s}"
            ch[a], ch[b] = ch[b].copy(), ch[a].copy()
    p = _write(shoulder, tmp_path / "swap_py.csv", edit)
    err = _refused(capsys, ["check", str(p)])
    assert "joint_states/shoulder_pitch/position row 0" in err
    assert "shoulder_pitch / shoulder_yaw columns look swapped" in err
