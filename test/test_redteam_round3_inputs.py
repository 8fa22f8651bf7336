"""Red team round 3 (input checks): bad inputs the checks were not built from, through the CLI.

Before this round each case here passed the recording check: a single-axis force switched to mN
(or from mN) inside the first or last standstill of a file (no motion on one side of the switch,
so the motion relation of ``effort_relation`` cannot see it; ``improve`` then read "unexplained" at
the start, "no significant missing effect" at the end); shoulder recordings with every effort
column of both motors negated (measured and input: the measured-vs-input gain stays +1); a 500 Hz
bag whose header stamps claim 1 kHz (inertia fitted 11.4 kg for 45.5, viscous 80.7 for 160, "no
significant missing effect"); a whole-file x1000 force was warned by the check but the diagnosis
said nothing of it; a step (PRBS) reference to a stiff servo, whose moves are all shorter than the
band filter's reach, ended in a ValueError traceback. Clean recordings stay silent (guards below).
"""
from __future__ import annotations

import numpy as np
import pytest

import realistic as R
import redteam3_cases as C
from edited_inputs import AXIS_MODEL, refused, write_edited
from shoulder_ros.analysis.cli import main
import shoulder_ros.analysis.data_check as DC
from shoulder_ros.analysis.data_check import check_recording
from shoulder_ros.analysis.families import load_family
from shoulder_ros.io.bag_io import recording_from_bag, write_csv
from shoulder_ros.io.recording import Recording

F = C.F
AXIS_MODEL_DICT = {"model": "single_axis", "options": {"gravity_form": "prismatic"},
                   "effects": {"inertia": {"mass_or_inertia": 50.0}, "offset": {"offset": 0.0},
                               "viscous_friction": {"Fv": 100.0}, "coulomb_friction": {"Fc": 10.0}}}


@pytest.fixture(scope="module")
def model(tmp_path_factory):
    p = tmp_path_factory.mktemp("m") / "axis.yaml"
    p.write_text(AXIS_MODEL)
    return p


@pytest.mark.parametrize("where", ["start", "end"])
@pytest.mark.parametrize("factor", [1000.0, 0.001])
@pytest.mark.parametrize("seed", [89, 4])
def test_unit_switch_in_an_end_standstill_is_refused_at_its_row(tmp_path, model, capsys, where, factor, seed):
    rec, k = C.switched_at_rest(R.pd_servo(C.STAGE, 8.0, seed=seed), where, factor)
    p = tmp_path / "sw.csv"
    write_csv(rec, p)
    err = refused(capsys, ["check", str(p), "--model", str(model)])
    line = next(ln for ln in err.splitlines() if "at rest" in ln and "changes scale" in ln)
    assert f"{F} row {k} (line {k + 2}" in line and f"from row {k} on" in line, line
    assert "N to mN or A to mA" in line


@pytest.mark.parametrize("seed", range(1, 9))
def test_clean_recordings_keep_their_noise_scale_at_rest(seed, model):
    """False-alarm guard: the largest noise-spread ratio of two 0.05 s blocks at rest (the statistic
    the rule thresholds at 20x) stays under 5x on clean recordings (under 3.1x on 80: pd_servo with
    applied or commanded force, 250 Hz robot logs, open-loop steps, drifting friction; seeds 0-15)."""
    fam = load_family(str(model))
    law = R.truth_law(mass=30 + 5 * seed, viscous=100.0 + 20 * seed, coulomb=5.0 + seed, offset=0.3 * seed)
    for rec in (R.pd_servo(law, 8.0, seed=seed), R.robot_axis_250hz(seed=seed), R.open_loop_steps(law, seed=seed)):
        res = check_recording(rec, fam)
        assert not [f.line() for f in res.findings if f.severity == "error"]
        assert res.thresholds["effort_scale_at_rest"][F] < DC.RELATION_SCALE_RATIO / 4


def _all_efforts_negated(ch):
    for c in list(ch):
        if c.endswith("/effort") and ("motor_right" in c or "motor_left" in c):
            ch[c] = -ch[c]


def test_shoulder_efforts_all_negated_refused(tmp_path, capsys):
    rec = R.shoulder_pd_moves(duration_s=10.0, seed=3)
    p = write_edited(rec, tmp_path / "neg_all.csv", _all_efforts_negated)
    err = refused(capsys, ["check", str(p)])
    for m in ("motor_right", "motor_left"):
        line = next(ln for ln in err.splitlines() if f"motor_driver/applied/{m}/effort row" in ln)
        assert "inverse-dynamics torque" in line and "times -0.9" in line and "sign is flipped" in line, line


@pytest.mark.parametrize("seed", range(1, 9))
def test_clean_shoulder_efforts_follow_the_model_with_gain_one(seed):
    res = check_recording(R.shoulder_pd_moves(duration_s=10.0, seed=seed), load_family("nominal"))
    assert not [f.line() for f in res.findings if f.code == "effort_sign"]
    gains = res.thresholds["effort_model_gain"]
    assert len(gains) == 2 and all(0.95 < g["gain"] < 1.05 and g["r2"] > 0.95 for g in gains.values())


def test_bag_stamped_at_twice_its_rate_is_warned_and_the_diagnosis_says_so(tmp_path, model, capsys):
    rec = R.pd_servo(C.STAGE, 8.0, fs_hz=500.0, seed=5)
    bag = C.axis_bag(tmp_path / "claim1k", rec, stamp_scale=0.5)
    r = recording_from_bag(bag)
    assert r.meta["stamp_clock_ratio"]["joint_states"] == pytest.approx(0.5, rel=1e-3)
    assert main(["improve", str(bag), "--model", str(model), "--fit"]) == 0
    out = capsys.readouterr()
    warn = next(ln for ln in out.err.splitlines() if ln.startswith("warning:") and "header stamps" in ln)
    assert "0.5 x as fast" in warn and "inertia is 4 x" in warn
    after = out.out.split("final verdict:")[1]
    assert "(stamp_clock" in after and "conditional on the units and clock" in after
    # the same recording with stamps on the receive clock: no warning
    clean = recording_from_bag(C.axis_bag(tmp_path / "ok500", rec))
    res = check_recording(clean, load_family(str(model)))
    assert not [f for f in res.findings if f.code == "stamp_clock"]
    assert 1 / DC.STAMP_CLOCK_TOL < clean.meta["stamp_clock_ratio"]["joint_states"] < DC.STAMP_CLOCK_TOL


def test_whole_file_mN_force_makes_every_value_conditional(tmp_path, model, capsys):
    rec = R.pd_servo(C.STAGE, 8.0, seed=89)
    p = write_edited(rec, tmp_path / "mN_all.csv", lambda ch: ch.__setitem__(F, ch[F] * 1000.0))
    assert main(["improve", str(p), "--model", str(model), "--fit"]) == 0
    out = capsys.readouterr()
    after = out.out.split("final verdict:")[1]
    note = next(ln for ln in after.splitlines() if "(effort_scale" in ln)
    assert "a force in mN or a current in mA (x1000)" in note and "conditional" in note


def test_step_reference_with_no_scorable_move_is_refused_not_a_traceback(tmp_path, model, capsys):
    ref = C.step_reference(10.0, seed=13, amplitude=0.005, hold_s=0.3)
    rec = R.pd_servo(C.STAGE, 10.0, seed=13, reference=ref)
    p = tmp_path / "prbs.csv"
    write_csv(rec, p)
    err = refused(capsys, ["improve", str(p), "--model", str(model), "--fit", "--quiet"])
    assert "no sample left to score in inverse dynamics" in err and "longest move between standstills" in err


@pytest.mark.parametrize("seed", [13, 14])
def test_step_reference_is_not_taken_for_joined_runs(tmp_path, model, capsys, seed):
    """Step commands to a 3 Hz servo (moves of 0.2-0.3 s between holds): each step starts an
    acceleration from rest, which the seam test read as 'a step of 0 where the neighbouring steps
    (0, -3.4e-06) allow 7.5e-07 at most (two runs joined?)' and refused the file (40-50 % kept). The
    sum of r over k-2..k+2 (the acceleration change) tells them apart; the fit then holds the truth."""
    ref = C.step_reference(12.0, seed=seed, amplitude=0.01, hold_s=0.4)
    rec = R.pd_servo(C.STAGE, 12.0, seed=seed, reference=ref, bandwidth_hz=3.0)
    res = check_recording(rec, load_family(str(model)))
    assert not [f.line() for f in res.findings if f.code == "seam"]
    p = tmp_path / "steps.csv"
    write_csv(rec, p)
    assert main(["improve", str(p), "--model", str(model), "--fit"]) == 0
    out = capsys.readouterr().out
    assert "final verdict: no significant missing effect" in out
    for name, truth in (("inertia.mass_or_inertia", 45.5), ("viscous_friction.Fv", 160.0),
                        ("coulomb_friction.Fc", 12.2)):
        line = next(ln for ln in out.splitlines() if name in ln)
        lo, hi = (float(v) for v in line.split("CI ")[1].split(";")[0].rstrip(")").split(" .. "))
        assert lo <= truth <= hi, line


def test_jittered_stamps_of_uniform_samples_are_put_on_the_grid_not_interpolated(tmp_path):
    """A 250 Hz robot log (seed 3) whose stamps jitter +-15 % of the period (receive times) while the
    samples were taken on the controller's clock: interpolating the positions at the grid times from
    the jittered stamps re-made the jitter as position error, and ``improve`` added a sensor delay of
    3.4 ms (none in the truth) and read 16x the floor (the clean log: 4x). The positions are 13x
    smoother on the uniform grid than on the stamps, so the rows now go on the grid as they are and
    the fit equals the clean log's. Truly irregular samples (taken at their stamps) stay resampled."""
    from shoulder_ros.analysis.data_check import check_and_clean

    fam = load_family({"model": "single_axis", "options": {"gravity_form": "rotary"},
                       "effects": {"inertia": {"mass_or_inertia": 0.5}, "offset": {"offset": 0.0},
                                   "viscous_friction": {"Fv": 1.0}, "coulomb_friction": {"Fc": 1.0},
                                   "gravity": {"mgl": 1.0}}})
    clean = R.robot_axis_250hz(seed=3)
    rng = np.random.default_rng(1)
    jit = Recording(clean.t + rng.uniform(-0.15, 0.15, len(clean.t)) * clean.dt, dict(clean.channels))
    assert check_recording(jit, fam).thresholds["stamp_roughness_ratio"] < 1 / DC.STAMP_SNAP_RATIO
    out, _res, notes = check_and_clean(jit, fam)
    assert any("nothing interpolated" in n for n in notes)
    for c in clean.channels:
        np.testing.assert_array_equal(out.channels[c], clean.channels[c])
    # the grid fitted to the stamps (least squares): its start within 1 % of a period, its period 1e-5
    assert np.max(np.abs(out.t - clean.t)) < 0.01 * clean.dt and abs(out.dt / clean.dt - 1) < 1e-5
    # samples truly taken off the grid (10 kHz servo sampled at 1 kHz +-20 %): resampled as before
    fine = R.pd_servo(C.STAGE, 4.0, fs_hz=10000.0, seed=5)
    idx = np.arange(3990) * 10 + 10 + np.rint(np.random.default_rng(5).uniform(-0.2, 0.2, 3990) * 10).astype(int)
    irr = Recording(fine.t[idx], {k: v[idx] for k, v in fine.channels.items()})
    assert check_recording(irr, load_family(AXIS_MODEL_DICT)).thresholds["stamp_roughness_ratio"] > DC.STAMP_SNAP_RATIO
    _out, _res2, notes2 = check_and_clean(irr, load_family(AXIS_MODEL_DICT))
    assert any("resampled" in n for n in notes2) and not any("nothing interpolated" in n for n in notes2)
