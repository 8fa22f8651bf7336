"""The clues (shoulder_ros/analysis/clues.py) on realistic recordings (test/realistic.py: the joint PD
loop through 1000-count encoders, or the PD servo of a single axis) whose truth holds an effect
written as a user effect in the truth only, never in the analyst's model: the strongest clue must
point at the channel, the regime, the periodicity or the proportionality the truth has, with the
number behind it checked against the truth's own value.

"Strong" (the module's rule, not tuned here): the analysed residual is at least 3x its noise floor
(the verdict's ``unexplained`` factor) and the clue accounts for at least 30 % of the residual's
sum of squares (regimes also: 2x the RMS of the rest, at least 3 separate stretches); nominal data
must give no strong clue at all. Several magnitudes and seeds per effect.
"""
from __future__ import annotations

import json
import math

import numpy as np
import pytest

import effect_helpers as E
import realistic as R
from shoulder_ros.analysis.clues import clues, regime_masks
from shoulder_ros.analysis.family import AxisSignals
from shoulder_ros.analysis.shoulder_family import ShoulderFamily
from shoulder_ros.analysis.single_axis import SingleAxisFamily
from shoulder_ros.model import load_model

DURATION_S = 10.0


@pytest.fixture(scope="module")
def fx(tmp_path_factory):
    return tmp_path_factory.mktemp("clue_truth")


def _user_torque(path, expr: str):
    """A user torque effect (name ``pitch_brake``, parameter ``damping_nm_s`` used as its magnitude)
    with generalised torque ``expr`` (pitch, yaw, motor_right, motor_left; N m)."""
    return E.write_pitch_brake(path, expr)


def _shoulder_clues(files, seed, magnitude=None, amplitude_deg=(30.0, 25.0)):
    vals = {"pitch_brake": {"damping_nm_s": magnitude}} if magnitude is not None else None
    rec = R.shoulder_pd_moves("nominal", files, DURATION_S, 1000.0, seed=seed, user_effect_values=vals,
                              amplitude_deg=amplitude_deg)
    fam = ShoulderFamily(load_model("nominal"))
    return clues(fam, rec, "inverse_dynamics"), rec


def _top(c):
    """The main clue: the best strong clue of the target carrying the largest excess."""
    assert c["main"] is not None, c["sentences"]
    return c["main"]


@pytest.mark.parametrize("seed", [2, 5, 7])
def test_nominal_shoulder_gives_no_strong_clue(seed):
    c, _ = _shoulder_clues([], seed)
    assert c["strong"] == [], c["sentences"]
    assert any("no strong clue" in s for s in c["sentences"])
    json.dumps(c)  # plain data


def _link_periodic(fx, order, seed):
    return _user_torque(fx / f"link_periodic_{order}_{seed}.py",
                        f"(-values['damping_nm_s'] * math.sin({order} * signals['shoulder_pitch/position'] + 0.4), "
                        f"0.0, 0.0, 0.0)")


@pytest.mark.parametrize("order,amp,seed", [(12, 0.5, 2), (12, 1.5, 5), (10, 0.8, 7)])
def test_link_angle_periodic_torque_points_at_pitch_and_its_order(fx, order, amp, seed):
    c, _ = _shoulder_clues([_link_periodic(fx, order, seed)], seed, amp, amplitude_deg=(60.0, 25.0))
    top = _top(c)
    assert (top["kind"], top["axis"]) == ("periodicity", "pitch"), c["sentences"]
    assert top["target"] == "pitch joint torque" and top["cycles"] >= 2.0
    # the order to within the resolution of the stroke (one cycle per span: 2 pi / span per revolution)
    assert abs(top["order"] - order) <= max(1.0, 0.5 * top["resolution"]), (top["order"], top["resolution"])
    # the harmonic's amplitude is the truth's: the inverse-dynamics joint-torque residual is -tau
    assert top["amplitude"] == pytest.approx(amp, rel=0.2)
    assert f"{top['order']} (+-" in top["sentence"] and "per pitch revolution" in top["sentence"]


def test_link_periodic_over_one_cycle_is_not_claimed_as_an_order(fx):
    # 6 per revolution over a 60 deg stroke is one cycle: a smooth function of the angle fits it as
    # well, so the clue is "a function of pitch", and no harmonic order is claimed
    c, _ = _shoulder_clues([_link_periodic(fx, 6, 2)], 2, 0.4, amplitude_deg=(30.0, 25.0))
    top = _top(c)
    assert (top["kind"], top["axis"]) == ("position", "pitch"), c["sentences"]
    assert not [s for s in c["strong"] if s["kind"] == "periodicity" and s["axis"] == "pitch"], c["sentences"]


@pytest.mark.parametrize("amp,seed", [(0.01, 2), (0.004, 5)])
def test_motor_cogging_points_at_the_motor_angle_and_its_order(fx, amp, seed):
    # cogging 6 per motor revolution on both motors (a built-in exists; the clue must say it)
    c, _ = _shoulder_clues([E.write_motor_cogging(fx / f"cogging_{seed}.py", amp, 6, 0.7)], seed)
    top = _top(c)
    assert top["kind"] == "periodicity" and top["order"] == 6 and top["axis"].startswith("motor_"), c["sentences"]
    for m in ("motor_right", "motor_left"):  # each motor's own torque against its own angle: the amplitude
        own = [s for s in c["strong"] if s["kind"] == "periodicity" and s["target"] == f"{m} torque"
               and s["axis"] == m]
        assert own and own[0]["order"] == 6, c["sentences"]
        assert own[0]["amplitude"] == pytest.approx(amp, rel=0.2)


@pytest.mark.parametrize("motor,gain,seed", [("motor_right", 0.92, 2), ("motor_left", 1.2, 5)])
def test_gain_error_on_one_motor_points_at_that_motor_and_the_command(fx, motor, gain, seed):
    f = E.write_drive_gain(fx / f"gain_{motor}.py", gain, (motor,))
    c, _ = _shoulder_clues([f], seed)
    top = _top(c)
    assert top["kind"] == "proportionality" and top["target"] == f"{motor} torque", c["sentences"]
    # inverse dynamics: recorded u, the plant gets gain u, the model needs gain u: residual (1 - gain) u
    assert top["gain"] == pytest.approx(1.0 - gain, abs=0.01)
    assert top["r2"] > 0.7 and top["r2_predicted"] > 0.7
    other = "motor_left" if motor == "motor_right" else "motor_right"
    t = {x["target"]: x for x in c["targets"]}
    # the gain's excess over what the complete model leaves on the same moves (1.6-1.9x its floor on
    # seeds 2, 5: the encoder quantum through the inverse dynamics) is on that motor: its excess
    # (in quadrature) is more than twice the other motor's
    c0, _ = _shoulder_clues([], seed)
    t0 = {x["target"]: x["ratio"] for x in c0["targets"]}
    excess = {m: math.sqrt(max(t[f"{m} torque"]["ratio"] ** 2 - t0[f"{m} torque"] ** 2, 0.0)) for m in (motor, other)}
    assert excess[motor] > 2 * excess[other], (excess, t0)


@pytest.mark.parametrize("fpos,seed", [(0.02, 2), (0.01, 5)])
def test_friction_in_one_direction_points_at_the_motor_and_direction(fx, fpos, seed):
    f = E.write_directional_coulomb(fx / f"dir_{seed}.py", "motor_right", fpos, 0.0)
    c, _ = _shoulder_clues([f], seed)
    top = _top(c)
    assert (top["kind"], top["axis"], top["target"]) == ("speed_law", "motor_right", "motor_right torque"), \
        c["sentences"]
    assert top["one_direction"] and top["direction"] == "positive" and top["exponent"] == 0.0
    # inverse dynamics: the residual is the friction torque the model lacks, +F for w > 0
    assert top["coefficient_positive"] == pytest.approx(fpos, rel=0.2)
    assert abs(top["coefficient_negative"]) < 0.2 * fpos
    carriers = sorted(c["targets"], key=lambda t: -t["ratio"])
    assert carriers[0]["target"] == "motor_right torque"


@pytest.mark.parametrize("k,seed", [(3.0, 2), (8.0, 5)])
def test_position_dependent_spring_on_pitch(fx, k, seed):
    # a spring about 0.15 rad on pitch only (N m/rad), not the model's
    f = _user_torque(fx / f"spring_{seed}.py",
                     "(-values['damping_nm_s'] * (signals['shoulder_pitch/position'] - 0.15), 0.0, 0.0, 0.0)")
    c, _ = _shoulder_clues([f], seed, k)
    top = _top(c)
    assert (top["kind"], top["axis"], top["target"]) == ("position", "pitch", "pitch joint torque"), c["sentences"]
    assert top["slope"] == pytest.approx(k, rel=0.15)  # residual = -tau = k (q - 0.15)


@pytest.mark.parametrize("cd,seed", [(3.0, 2), (8.0, 7)])
def test_velocity_squared_drag_on_yaw_points_at_yaw_speed(fx, cd, seed):
    f = _user_torque(fx / f"drag_{seed}.py",
                     "(0.0, -values['damping_nm_s'] * signals['shoulder_yaw/velocity'] * "
                     "abs(signals['shoulder_yaw/velocity']), 0.0, 0.0)")
    c, _ = _shoulder_clues([f], seed, cd)
    top = _top(c)
    assert top["target"] == "yaw joint torque" and top["axis"] == "yaw", c["sentences"]
    assert top["kind"] in ("speed_law", "regime")
    law = next(s for s in c["strong"] if s["kind"] == "speed_law" and s["target"] == "yaw joint torque")
    assert law["axis"] == "yaw" and law["exponent"] == 2.0
    assert law["coefficient"] == pytest.approx(cd, rel=0.1)  # residual = -tau = cd v|v|


@pytest.mark.parametrize("amp,hz,seed", [(0.3, 7.3, 2), (0.1, 11.7, 5)])
def test_time_periodic_disturbance_is_a_spectral_peak_not_in_the_excitation(fx, amp, hz, seed):
    # a vibration (a pump, a fan) acting on pitch at a fixed frequency: no angle, no command
    f = _user_torque(fx / f"vibration_{seed}.py", f"(-values['damping_nm_s'] * math.sin(2 * math.pi * {hz} * t_s), "
                                                   f"0.0, 0.0, 0.0)")
    c, _ = _shoulder_clues([f], seed, amp)
    top = _top(c)
    assert (top["kind"], top["target"]) == ("spectral", "pitch joint torque"), c["sentences"]
    assert top["freq_hz"] == pytest.approx(hz, abs=0.05)
    assert top["amplitude"] == pytest.approx(amp, rel=0.2)
    assert top["excitation_share"] < 0.3 * top["score"]


@pytest.mark.parametrize("fs,seed", [(0.3, 2), (0.6, 5)])
def test_link_friction_near_zero_speed_points_at_standstill_on_pitch(fx, fs, seed):
    # a link-side friction that acts only near zero pitch speed (|v| < 0.03 rad/s): the residual
    # is the torque that holds the link at rest
    f = _user_torque(fx / f"link_stiction_{seed}.py",
                     "(-values['damping_nm_s'] * math.exp(-(signals['shoulder_pitch/velocity'] / 0.03) ** 2)"
                     " * math.tanh(signals['shoulder_pitch/velocity'] / 0.002), 0.0, 0.0, 0.0)")
    c, _ = _shoulder_clues([f], seed, fs)
    top = _top(c)
    assert (top["kind"], top["regime"], top["target"]) == ("regime", "standstill", "pitch joint torque"), \
        c["sentences"]
    assert top["ratio"] >= 2.0


def test_regime_masks_against_a_hand_made_motion():
    dt = 1e-3
    t = np.arange(0, 4, dt)
    v = np.sin(2 * np.pi * 0.5 * t)  # reversals at t = 1, 2, 3 s
    v[(t > 3.5)] = 0.0
    q = np.cumsum(v) * dt
    m = regime_masks(AxisSignals(q, v, True, (-1.0, 1.0)), dt)
    rev = m["velocity reversals"]
    for tr in (1.0, 2.0, 3.0):
        assert rev[int(tr / dt)]
    assert not rev[int(0.5 / dt)] and not rev[int(1.5 / dt)]
    assert m["standstill"][int(3.7 / dt)] and not m["standstill"][int(0.5 / dt)]
    assert abs(m["high speed"].mean() - 0.1) < 0.02
    assert not m["near the joint stops"].any()  # |q| < 0.33 rad, the stops at +-1 rad


# -- single axis (inverse dynamics is its default mode) ---------------------------------------------
SA_MODEL = {"inertia": {"mass_or_inertia": 40.0}, "viscous_friction": {"Fv": 120.0},
            "coulomb_friction": {"Fc": 15.0}, "offset": {"offset": 0.0}}


def _axis_clues(extra, seed):
    law = R.truth_law(mass=40.0, viscous=120.0, coulomb=15.0, extra=extra)
    rec = R.pd_servo(law, 12.0, seed=seed, stroke=0.25)
    return clues(SingleAxisFamily(SA_MODEL), rec, "inverse_dynamics")


@pytest.mark.parametrize("k3,seed", [(4.0e5, 7), (1.5e5, 3)])
def test_single_axis_hardening_spring_is_a_position_clue(k3, seed):
    c = _axis_clues(lambda q, v: k3 * np.asarray(q) ** 3, seed)
    top = _top(c)
    assert top["kind"] == "position" and top["axis"] == "axis", c["sentences"]


@pytest.mark.parametrize("amp,period,seed", [(6.0, 0.01, 3), (3.0, 0.004, 5)])
def test_single_axis_position_periodic_force_finds_its_period(amp, period, seed):
    c = _axis_clues(lambda q, v: amp * np.sin(2 * np.pi * np.asarray(q) / period), seed)
    top = _top(c)
    assert top["kind"] == "periodicity", c["sentences"]
    assert top["period"] == pytest.approx(period, rel=0.03)
    assert top["amplitude"] == pytest.approx(amp, rel=0.25)
    assert not top["constant_speed"]  # point-to-point moves: the speed varies, angle and time differ


@pytest.mark.parametrize("period,seed", [(0.01, 3), (0.05, 4)])
def test_constant_speed_run_says_the_order_is_also_a_time_frequency(period, seed):
    # back and forth at 0.1 m/s (a triangle reference): a period P in position is the time frequency
    # 0.1 / P; the clue finds P and says that an excitation at that frequency would look the same
    def triangle(t):
        ph = (np.asarray(t) % 4.0) / 4.0
        return 0.1 * np.where(ph < 0.5, 4 * ph - 1, 3 - 4 * ph)

    law = R.truth_law(mass=40.0, viscous=120.0, coulomb=15.0,
                      extra=lambda q, v: 20.0 * np.sin(2 * np.pi * np.asarray(q) / period))
    rec = R.pd_servo(law, 12.0, seed=seed, reference=triangle)
    top = _top(clues(SingleAxisFamily(SA_MODEL), rec, "inverse_dynamics"))
    assert top["kind"] == "periodicity" and top["period"] == pytest.approx(period, rel=0.05)
    assert top["constant_speed"] and top["ambiguous_with_time"]
    assert top["equivalent_hz"] == pytest.approx(0.1 / period, rel=0.05)
    assert "in time" in top["sentence"]


def test_single_axis_nominal_no_strong_clue():
    for seed in (3, 4):
        c = _axis_clues(None, seed)
        assert c["strong"] == [], c["sentences"]


# -- the command line, the report and the diagnosis ------------------------------------------------
@pytest.fixture(scope="module")
def axis_spring_csv(tmp_path_factory):
    from shoulder_ros.io.bag_io import write_csv

    law = R.truth_law(mass=40.0, viscous=120.0, coulomb=15.0, extra=lambda q, v: 4.0e5 * np.asarray(q) ** 3)
    rec = R.pd_servo(law, 12.0, seed=7, stroke=0.25)
    d = tmp_path_factory.mktemp("axis_spring")
    model = d / "axis.yaml"
    model.write_text("model: single_axis\neffects:\n" + "".join(
        f"  {k}: {json.dumps(v)}\n" for k, v in SA_MODEL.items()))
    return write_csv(rec, d / "axis.csv"), model


def test_locate_subcommand_prints_and_writes_the_clues(axis_spring_csv, tmp_path, capsys):
    from shoulder_ros.analysis import cli

    csv, model = axis_spring_csv
    js = tmp_path / "locate.json"
    assert cli.main(["locate", str(csv), "--model", str(model), "--json", str(js), "--quiet"]) == 0
    out = capsys.readouterr().out
    assert "clues:" in out and "smooth function of axis position" in out
    data = json.loads(js.read_text())
    assert data["clues"]["main"]["kind"] == "position"
    assert data["clues"]["channels"][0]["ratio"] > 3.0
    assert data["locate"]  # worst windows, binned residual, spectrum beside the clues


def test_report_has_a_clue_section_per_step(axis_spring_csv):
    from shoulder_ros.analysis.compare import compare
    from shoulder_ros.analysis.report import build_report
    from shoulder_ros.io.bag_io import read_csv

    csv, _ = axis_spring_csv
    rec = read_csv(csv)
    fam = SingleAxisFamily(SA_MODEL)
    c = clues(fam, rec, "inverse_dynamics")
    cmp = compare(fam, rec, ["inverse_dynamics"])
    result = {"verdict": "unexplained residual", "mode": "inverse_dynamics",
              "steps": [{"step": 0, "effect": None, "params": [], "metrics": {"channels": {}, "nrmse": 0.1},
                         "clues": json.loads(json.dumps(c, default=float))}], "clues": c}
    page = build_report(rec, cmp, cmp, result=result, family=fam).html
    assert "<h2>Clues</h2>" in page and "<h3>starting model</h3>" in page
    assert "smooth function of axis position" in page


@pytest.mark.slow
def test_diagnosis_of_a_link_periodic_torque_is_unexplained_with_the_clue(fx):
    from shoulder_ros.analysis.diagnose import UNEXPLAINED, diagnose

    rec = R.shoulder_pd_moves("nominal", [_link_periodic(fx, 12, 5)], DURATION_S, 1000.0, seed=5,
                              user_effect_values={"pitch_brake": {"damping_nm_s": 1.0}}, amplitude_deg=(60.0, 25.0))
    d = diagnose(ShoulderFamily(load_model("nominal")), rec)
    assert d.verdict == UNEXPLAINED, (d.verdict, [(x.effect, x.heldout_gain) for x in d.candidates[:3]])
    main = d.clues["main"]
    assert (main["kind"], main["axis"], main["target"]) == ("periodicity", "pitch", "pitch joint torque")
    assert d.as_dict()["clues"]["main"] == main


@pytest.mark.slow
def test_improve_names_the_builtin_gain_and_its_clue_goes_away(fx):
    from shoulder_ros.analysis.diagnose import improve

    rec = R.shoulder_pd_moves("nominal", [E.write_drive_gain(fx / "gain_right.py", 0.9, ("motor_right",))],
                              DURATION_S, 1000.0, seed=2)
    res = improve(ShoulderFamily(load_model("nominal")), rec, max_steps=2)
    start = res.steps[0]["clues"]["main"]
    assert start["kind"] == "proportionality" and start["target"] == "motor_right torque"
    assert res.steps[1]["effect"] == "drive_gain_error", res.verdict
    after = res.steps[1]["clues"]
    assert not [s for s in after["strong"] if s["kind"] == "proportionality"], after["sentences"]
    assert res.clues is res.diagnoses[-1].clues and res.steps[-1]["clues"] is res.clues


def test_no_strong_clue_when_the_diagnosis_is_at_its_floor(fx):
    # a yaw drag gives strong inverse-dynamics clues; a short-horizon diagnosis whose channels sit
    # at their noise floor (white residual of the floor's size) must not be contradicted by them,
    # while the same clues stand when the diagnosis residual is 10x its floor
    from shoulder_ros.analysis.clues import targets_of

    f = _user_torque(fx / "drag_floor.py", "(0.0, -values['damping_nm_s'] * signals['shoulder_yaw/velocity'] * "
                                           "abs(signals['shoulder_yaw/velocity']), 0.0, 0.0)")
    rec = R.shoulder_pd_moves("nominal", [f], DURATION_S, 1000.0, seed=3,
                              user_effect_values={"pitch_brake": {"damping_nm_s": 3.0}})
    fam = ShoulderFamily(load_model("nominal"))
    chans = list(targets_of(fam, rec, "short_horizon"))
    rng = np.random.default_rng(0)
    floors = {c: 1.0 for c in chans}
    at = clues(fam, rec, "short_horizon", {c: rng.standard_normal(len(rec)) for c in chans}, floors)
    assert at["strong"] == [] and at["main"] is None, at["sentences"]
    assert at["suppressed_at_floor"], "the inverse-dynamics clues were there to suppress"
    assert any("within 1.5x its noise floor" in s for s in at["sentences"])
    above = clues(fam, rec, "short_horizon", {c: 10.0 * rng.standard_normal(len(rec)) for c in chans}, floors)
    assert above["strong"] and above["suppressed_at_floor"] == [], above["sentences"]
