"""``shoulder-analyze suggest``: a sparse physical law for what the model misses (issue 9, point 3).

The truths hold effects outside the effect library, written as user effects (shoulder, files made
here) or as extra force laws (single axis, ``realistic.truth_law(extra=...)``), with magnitudes,
speeds and phases off every grid of the feature library, several seeds. Claims:

- suggest names the right features at the right site, with coefficients within the stated
  tolerances of the truth (the law's torque compared with the truth's on the recording's own
  rates where a Stribeck amplitude and speed trade off against each other);
- the written effect file imports, ``improve`` fits it (found) and the error falls to near the
  noise floor (single axis: within 1.3x the family's floor; shoulder: 1.6x, the ratio stated);
- nominal data (the model is the truth): nothing significant is proposed, no file is written.

The single-axis truth is independent of the analysis (realistic.py's Karnopp integrator); the
shoulder truth is the plant with the user effect, closed loop through quantised encoders.
"""
from __future__ import annotations

import json
import math
import textwrap
from pathlib import Path

import numpy as np
import pytest

import realistic as R
from shoulder_ros.analysis.cli import main as analyze_main
from shoulder_ros.analysis.diagnose import NO_MISSING, improve
from shoulder_ros.analysis.families import load_family
from shoulder_ros.analysis.single_axis import SingleAxisFamily
from shoulder_ros.analysis.suggest import effect_source, suggest, write_effect
from shoulder_ros.io.bag_io import write_csv

# the analyst's single-axis model: the textbook friction, values off (fitted with --fit)
AXIS_START = {"inertia": {"mass_or_inertia": 50.0}, "viscous_friction": {"Fv": 100.0},
              "coulomb_friction": {"Fc": 10.0}, "offset": {"offset": 0.0}}
AXIS_OPTIONS = {"gravity_form": "prismatic"}  # realistic.pd_servo's axis is a prismatic stage (m, N)


def _axis_family() -> SingleAxisFamily:
    return SingleAxisFamily(AXIS_START, options=AXIS_OPTIONS)


def _axis_law(extra, seed: int):
    rng = np.random.default_rng(100 + seed)
    return R.truth_law(mass=float(rng.uniform(40, 80)), viscous=float(rng.uniform(100, 250)),
                       coulomb=float(rng.uniform(8, 16)), offset=float(rng.uniform(-3, 3)), extra=extra)


def _terms(sug):
    return {(t.feature.kind, t.feature.site): t for t in sug.terms}


# ============================================================================== single axis ==
@pytest.mark.parametrize("seed,c", [(3, 900.0), (5, 430.0)])
def test_axis_velocity_squared_drag_found(seed, c):
    rec = R.pd_servo(_axis_law(lambda q, v: c * np.asarray(v) * np.abs(v), seed), 20.0, seed=seed)
    sug = suggest(_axis_family(), rec, fit_base=True)
    assert sug.significant, sug.verdict
    t = _terms(sug)
    assert set(t) == {("drag", "axis")}, sug.law_text()
    assert t["drag", "axis"].coef == pytest.approx(c, rel=0.05)
    assert sug.heldout_gain > 0.9
    assert not sug.incomplete and not sug.warning, sug.warning  # measured 0.93x the floor left (seed 3)


@pytest.mark.parametrize("seed,fs,vst", [(3, 9.0, 0.013), (5, 6.5, 0.021)])
def test_axis_one_direction_stribeck_found(seed, fs, vst):
    # extra friction at low speed in the negative direction only, Stribeck speed off the grid
    extra = lambda q, v: np.where(np.asarray(v) < 0, -fs * np.exp(-np.abs(v) / vst), 0.0)  # noqa: E731
    rec = R.pd_servo(_axis_law(extra, seed), 20.0, seed=seed)
    sug = suggest(_axis_family(), rec, fit_base=True)
    assert sug.significant, sug.verdict
    t = _terms(sug)
    assert set(t) == {("stribeck_neg", "axis")}, sug.law_text()
    term = t["stribeck_neg", "axis"]
    # the feature is exp(-|v|/v_s) min(tanh(v/v_e), 0): -exp(...) for v < 0, so coefficient +fs
    assert term.coef == pytest.approx(fs, rel=0.1)
    assert term.feature.vs == pytest.approx(vst, rel=0.15)


@pytest.mark.parametrize("seed,amp,period,phase", [(3, 4.0, 0.0137, 0.4), (5, 2.5, 0.031, -1.2)])
def test_axis_position_ripple_of_unknown_period_found(seed, amp, period, phase):
    # a prismatic axis: no revolution to count harmonics in, the period is scanned
    rng = np.random.default_rng(100 + seed)
    law = R.truth_law(mass=float(rng.uniform(40, 80)), viscous=float(rng.uniform(100, 250)),
                      coulomb=float(rng.uniform(8, 16)), offset=float(rng.uniform(-3, 3)), cogging=(amp, period, phase))
    sug = suggest(_axis_family(), R.pd_servo(law, 20.0, seed=seed), fit_base=True)
    t = _terms(sug)
    assert set(t) == {("sin", "axis"), ("cos", "axis")}, sug.law_text()
    assert 2 * math.pi / t["sin", "axis"].feature.k == pytest.approx(period, rel=0.005)
    a, b = t["sin", "axis"].coef, t["cos", "axis"].coef  # A sin(2 pi q / P + phase)
    assert math.hypot(a, b) == pytest.approx(amp, rel=0.05)
    assert math.atan2(b, a) == pytest.approx(phase, abs=0.05)


@pytest.mark.parametrize("seed", [3, 5])
def test_axis_ripple_under_a_stronger_drag_found(seed):
    # the period scan of the whole residual is led by the drag; the scan of what the first law
    # leaves finds the ripple
    amp, period, phase, c = 1.3, 0.0171, 0.9, 800.0
    rng = np.random.default_rng(100 + seed)
    law = R.truth_law(mass=float(rng.uniform(40, 80)), viscous=float(rng.uniform(100, 250)),
                      coulomb=float(rng.uniform(8, 16)), offset=float(rng.uniform(-3, 3)), cogging=(amp, period, phase),
                      extra=lambda q, v: c * np.asarray(v) * np.abs(v))
    sug = suggest(_axis_family(), R.pd_servo(law, 20.0, seed=seed), fit_base=True)
    t = _terms(sug)
    assert set(t) == {("drag", "axis"), ("sin", "axis"), ("cos", "axis")}, sug.law_text()
    assert t["drag", "axis"].coef == pytest.approx(c, rel=0.03)
    assert 2 * math.pi / t["sin", "axis"].feature.k == pytest.approx(period, rel=0.01)
    a, b = t["sin", "axis"].coef, t["cos", "axis"].coef
    assert math.hypot(a, b) == pytest.approx(amp, rel=0.05)
    assert math.atan2(b, a) == pytest.approx(phase, abs=0.05)


def test_axis_position_spring_found_and_fitted_by_improve(tmp_path):
    k = 310.0
    rec = R.pd_servo(_axis_law(lambda q, v: k * np.asarray(q), 4), 15.0, seed=4)
    fam = _axis_family()
    sug = suggest(fam, rec, fit_base=True)
    assert set(_terms(sug)) == {("spring", "axis")}, sug.law_text()
    assert _terms(sug)["spring", "axis"].coef == pytest.approx(k, rel=0.03)
    path = write_effect(sug, str(tmp_path / "law.py"))
    fam2 = load_family({"model": "single_axis", "effects": AXIS_START, "options": AXIS_OPTIONS},
                       extra_effects=[path])
    assert "suggested_law" in fam2.library()
    res = improve(fam2, rec, fit_base=True)
    added = [s["effect"] for s in res.steps[1:]]
    assert added == ["suggested_law"], (added, res.verdict)
    val = {p["name"]: p["value"] for p in res.steps[1]["params"]}
    assert val["c0_spring_axis"] == pytest.approx(k, rel=0.03)
    err = [list(s["metrics"]["channels"].values())[0]["relative_error"] for s in res.steps]
    assert err[-1] < 0.2 * err[0]
    ratio = max(res.diagnoses[-1].floor_ratio.values())
    assert ratio < 1.3, ratio  # measured 40x -> 0.81x the floor (seed 9, k 170 N/m: 29x -> 0.96x)
    assert res.verdict == NO_MISSING


def test_axis_nominal_nothing_proposed():
    for seed in (3, 6):
        law = _axis_law(None, seed)
        rec = R.pd_servo(law, 15.0, seed=seed)
        sug = suggest(_axis_family(), rec, fit_base=True)
        assert not sug.significant and sug.terms == [], (seed, sug.verdict, sug.law_text())
        assert not sug.incomplete and not sug.warning, sug.warning
        with pytest.raises(ValueError):
            effect_source(sug)


def _cli_case(tmp_path):
    import yaml

    c = 640.0
    rec = R.pd_servo(_axis_law(lambda q, v: c * np.asarray(v) * np.abs(v), 7), 14.0, seed=7)
    csv = tmp_path / "rec.csv"
    write_csv(rec, csv)
    model = tmp_path / "start.yaml"
    model.write_text(yaml.safe_dump({"model": "single_axis", "effects": AXIS_START, "options": AXIS_OPTIONS}))
    return c, csv, model


def test_cli_suggest_prints_the_law_and_writes_json_and_effect(tmp_path, capsys):
    from shoulder_ros.analysis.families import load_user_effects
    from shoulder_ros.analysis.single_axis import AxisEffect

    c, csv, model = _cli_case(tmp_path)
    law, js = tmp_path / "law.py", tmp_path / "s.json"
    assert analyze_main(["suggest", str(csv), "--model", str(model), "--fit", "-o", str(law),
                         "--json", str(js), "--quiet"]) == 0
    text = capsys.readouterr().out
    assert "proposed law" in text and "v|v|" in text and "held-out gain" in text
    out = json.loads(js.read_text())
    assert [t["kind"] for t in out["terms"]] == ["drag"] and out["terms"][0]["coefficient"] == pytest.approx(c, rel=0.05)
    assert out["terms"][0]["unit"] == "N s^2/m^2" and out["significant"] and out["heldout_gain"] > 0.9
    (cls,) = load_user_effects([str(law)], AxisEffect)
    spec = cls.info.params[0]
    assert spec.neutral == 0.0 and spec.lower < 0 < spec.upper and spec.lower < spec.default < spec.upper
    v = np.array([-0.1, 0.0, 0.2])
    np.testing.assert_allclose(cls().force(np.zeros(3), v, {spec.name: 2.0}), 2.0 * v * np.abs(v))


@pytest.mark.slow
def test_cli_suggest_writes_an_effect_improve_fits(tmp_path, capsys):
    # the whole user path on a single axis: suggest -o law.py, then improve --effect law.py
    c, csv, model = _cli_case(tmp_path)
    law, js = tmp_path / "law.py", tmp_path / "s.json"
    assert analyze_main(["suggest", str(csv), "--model", str(model), "--fit", "-o", str(law),
                         "--json", str(js), "--quiet"]) == 0
    text = capsys.readouterr().out
    assert "proposed law" in text and "v|v|" in text
    out = json.loads(js.read_text())
    assert [t["kind"] for t in out["terms"]] == ["drag"] and out["terms"][0]["coefficient"] == pytest.approx(c, rel=0.05)
    assert out["effect_file"] == str(law)
    js2 = tmp_path / "i.json"
    assert analyze_main(["improve", str(csv), "--model", str(model), "--fit", "--effect", str(law),
                         "--json", str(js2), "--quiet"]) == 0
    res = json.loads(js2.read_text())
    assert [s["effect"] for s in res["steps"][1:]] == ["suggested_law"]
    assert res["steps"][-1]["metrics"]["nrmse"] < 0.3 * res["steps"][0]["metrics"]["nrmse"]


# ============================================================================== shoulder ==
_HDR = "import math\nfrom shoulder_ros.model.effects import Effect, ParamSpec\n"


def _truth_effect(path: Path, name: str, body: str) -> Path:
    """A user effect with no parameters whose generalised torque is ``body`` (Python, returns
    the (pitch, yaw, motor_right, motor_left) tuple from ``s``, the plant's true signals)."""
    path.write_text(_HDR + textwrap.dedent(f'''
        class Truth(Effect):
            name = {name!r}
            has_torque = True

            def param_specs(self, robot):
                return ()

            def generalized_torque(self, t_s, s, values):
        ''') + textwrap.indent(textwrap.dedent(body), " " * 8))
    return path


def _shoulder_rec(files, seed):
    return R.shoulder_pd_moves("nominal", files, 12.0, 1000.0, seed=seed, amplitude_deg=(35.0, 25.0))


def _nominal():
    from shoulder_ros.analysis.shoulder_family import ShoulderFamily
    from shoulder_ros.model import load_model

    return ShoulderFamily(load_model("nominal"))


@pytest.mark.parametrize("seed,c", [(2, 2.3e-4), (4, 1.1e-4)])
def test_shoulder_motor_drag_found(tmp_path, seed, c):
    f = _truth_effect(tmp_path / "drag.py", "truth_drag",
                      f"w1, w2 = s['motor_right/velocity'], s['motor_left/velocity']\n"
                      f"return (0.0, 0.0, -{c!r} * w1 * abs(w1), -{c!r} * w2 * abs(w2))\n")
    sug = suggest(_nominal(), _shoulder_rec([f], seed))
    t = _terms(sug)
    assert set(t) == {("drag", "motors")}, sug.law_text()  # one law on both drives
    assert t["drag", "motors"].coef == pytest.approx(-c, rel=0.05)
    assert not sug.incomplete and not sug.warning, sug.warning  # measured 2.3-2.4x RMS, 1.4-1.6x typical (seed 2)
    # the written effect imports and gives the truth's torque on both motor shafts
    from shoulder_ros.model.effects import load_effect_file
    from shoulder_ros.model.parameters import load_robot_parameters

    (eff,) = load_effect_file(write_effect(sug, str(tmp_path / "law.py")))
    specs = eff.param_specs(load_robot_parameters())
    assert eff.has_torque and [s.neutral for s in specs] == [0.0] and specs[0].lower < 0 < specs[0].upper
    sig = {f"{j}/{x}": 0.0 for j in ("shoulder_pitch", "shoulder_yaw", "motor_right", "motor_left")
           for x in ("position", "velocity", "effort")}
    sig.update({"motor_right/velocity": 3.0, "motor_left/velocity": -5.0})
    tau = eff.generalized_torque(0.0, sig, {specs[0].name: -c})
    np.testing.assert_allclose(tau, (0.0, 0.0, -c * 9.0, c * 25.0), rtol=1e-12)


@pytest.mark.parametrize("seed,k,amp,phase", [(2, 10, 0.37, 0.6), (3, 8, 0.21, -1.9)])
def test_shoulder_link_ripple_found(tmp_path, seed, k, amp, phase):
    # periodic in the pitch angle, k per link revolution, on pitch only
    f = _truth_effect(tmp_path / "ripple.py", "truth_ripple",
                      f"return ({amp!r} * math.sin({k} * s['shoulder_pitch/position'] + {phase!r}), 0.0, 0.0, 0.0)\n")
    rec = _shoulder_rec([f], seed)
    sug = suggest(_nominal(), rec)
    t = _terms(sug)
    assert set(t) == {("sin", "shoulder_pitch"), ("cos", "shoulder_pitch")}, sug.law_text()
    assert t["sin", "shoulder_pitch"].feature.k == k
    a, b = t["sin", "shoulder_pitch"].coef, t["cos", "shoulder_pitch"].coef
    assert math.hypot(a, b) == pytest.approx(amp, rel=0.05)
    assert math.atan2(b, a) == pytest.approx(phase, abs=0.05)
    assert not sug.incomplete and not sug.warning, sug.warning
    # with the proposed law in the model (a user torque effect, evaluated on the measured signals
    # in the residual) nothing more is proposed
    fam = load_family("nominal", extra_effects=[write_effect(sug, str(tmp_path / "law.py"))])
    lib = fam.library()["suggested_law"]
    with_law = fam.with_effects({**fam.effects(), "suggested_law": lib.defaults()})
    again = suggest(with_law, rec)
    assert not again.significant, again.law_text()
    assert max(again.residual_rms.values()) < 0.15 * max(sug.residual_rms.values())


@pytest.mark.parametrize("seed,fc,fs,vst", [(2, 0.011, 0.017, 1.7), (5, 0.007, 0.021, 2.6)])
def test_shoulder_one_direction_stribeck_on_one_motor(tmp_path, seed, fc, fs, vst):
    f = _truth_effect(tmp_path / "strib.py", "truth_stribeck",
                      f"w = s['motor_right/velocity']\n"
                      f"f = ({fc!r} + {fs!r} * math.exp(-abs(w) / {vst!r})) * math.tanh(w / 0.03) if w > 0 else 0.0\n"
                      f"return (0.0, 0.0, -f, 0.0)\n")
    rec = _shoulder_rec([f], seed)
    sug = suggest(_nominal(), rec)
    t = _terms(sug)
    # the right site and direction: friction on motor_right for v > 0 only; which pair of
    # positive-direction terms (Coulomb + Stribeck, Stribeck + viscous, two Stribeck speeds)
    # carries the curve is not decided by these moves (all leave the residual at its nominal level)
    assert {site for _, site in t} == {"motor_right"}, sug.law_text()
    assert all(kind.endswith("_pos") for kind, _ in t) and 1 <= len(t) <= 3, sug.law_text()
    # amplitude and speed of the Stribeck term trade off where few samples are slow: compare the
    # law's friction curve with the truth's over the positive motor rates the scored samples
    # cover (5th to 95th percentile)
    from shoulder_ros.analysis.suggest import residual_data

    data = residual_data(_nominal(), rec)
    w = data.sites["motor_right"][1][data.valid]
    grid = np.linspace(*np.percentile(w[w > 0], [5, 95]), 50)
    truth = -(fc + fs * np.exp(-grid / vst)) * np.tanh(grid / 0.03)
    law = sum(tm.coef * tm.feature.evaluate(np.zeros_like(grid), grid, np.zeros_like(grid)) for tm in sug.terms)
    assert np.max(np.abs(law - truth)) < 0.1 * np.max(np.abs(truth)), (law, truth)
    assert sug.residual_rms_after["motor_right"] < 1.5 * sug.residual_rms_after["motor_left"]  # left: no effect


@pytest.mark.parametrize("seed,k,q0", [(2, 0.83, 0.05), (6, 0.37, -0.11)])
def test_shoulder_pitch_spring_found(tmp_path, seed, k, q0):
    f = _truth_effect(tmp_path / "spring.py", "truth_spring",
                      f"return (-{k!r} * (s['shoulder_pitch/position'] - {q0!r}), 0.0, 0.0, 0.0)\n")
    sug = suggest(_nominal(), _shoulder_rec([f], seed))
    t = _terms(sug)
    assert set(t) == {("spring", "shoulder_pitch"), ("offset", "shoulder_pitch")}, sug.law_text()
    assert t["spring", "shoulder_pitch"].coef == pytest.approx(-k, rel=0.03)
    assert not sug.incomplete and not sug.warning, sug.warning
    assert t["offset", "shoulder_pitch"].coef == pytest.approx(k * q0, abs=0.05 * k * abs(q0) + 2e-3)


# two effects the library also has, as checks of the command and motor-harmonic features
def test_shoulder_gain_error_reads_as_a_command_law(tmp_path):
    # a drive gain g gives (g - 1) u on both drives
    import effect_helpers as E

    sug = suggest(_nominal(), _shoulder_rec([E.write_drive_gain(tmp_path / "gain.py", 0.93)], 2))
    t = _terms(sug)
    assert set(t) == {("command", "motors")}, sug.law_text()
    assert t["command", "motors"].coef == pytest.approx(0.93 - 1.0, abs=0.003)


def test_shoulder_cogging_reads_as_motor_harmonics(tmp_path):
    # cogging -(a sin 6 theta + b cos 6 theta) on each motor, a = A cos(phase), b = A sin(phase)
    import effect_helpers as E

    amp, ph = 0.0113, 0.7
    sug = suggest(_nominal(), _shoulder_rec([E.write_motor_cogging(tmp_path / "cog.py", amp, 6, ph)], 2))
    t = _terms(sug)
    assert set(t) == {(k, m) for k in ("sin", "cos") for m in ("motor_right", "motor_left")}, sug.law_text()
    for m in ("motor_right", "motor_left"):
        assert t["sin", m].feature.k == 6
        assert t["sin", m].coef == pytest.approx(-amp * math.cos(ph), rel=0.05)
        assert t["cos", m].coef == pytest.approx(-amp * math.sin(ph), rel=0.05)


@pytest.mark.parametrize("seed", [2, 7])
def test_shoulder_nominal_nothing_proposed(seed):
    sug = suggest(_nominal(), _shoulder_rec([], seed))
    assert not sug.significant and sug.terms == [], sug.verdict
    # a perfect model's residual: 2.5x / 1.9x the floor in RMS, 1.3x / 0.8x typical (seeds 2 / 7)
    assert not sug.incomplete and not sug.warning, (sug.floor_ratio_after, sug.typical_ratio_after)


@pytest.mark.parametrize("seed,k,amp,phase", [(5, 7.5, 0.25, 0.4), (3, 11.3, 0.2, -1.0), (2, 4.7, 0.3, 2.0)])
def test_shoulder_non_integer_link_ripple_found_with_its_period(tmp_path, seed, k, amp, phase):
    # a joint turning less than a revolution can carry a ripple of any period in its angle: the
    # scanned pair, not two integer orders around it (7.5 per revolution was sin/cos 7 and 8)
    f = _truth_effect(tmp_path / "ripple.py", "truth_ripple",
                      f"return ({amp!r} * math.sin({k!r} * s['shoulder_pitch/position'] + {phase!r}), 0.0, 0.0, 0.0)\n")
    sug = suggest(_nominal(), _shoulder_rec([f], seed))
    t = _terms(sug)
    assert set(t) == {("sin", "shoulder_pitch"), ("cos", "shoulder_pitch")}, sug.law_text()
    assert t["sin", "shoulder_pitch"].feature.k == pytest.approx(k, rel=0.01)  # measured within 0.2 %
    a, b = t["sin", "shoulder_pitch"].coef, t["cos", "shoulder_pitch"].coef
    assert math.hypot(a, b) == pytest.approx(amp, rel=0.05)
    assert math.atan2(b, a) == pytest.approx(phase, abs=0.1)
    assert not sug.incomplete and not sug.warning, sug.warning
    assert any("per revolution" in n and "scan" in n for n in sug.notes), sug.notes


_TIME_TORQUE = 0.1  # N m on pitch, sin(2 pi 3.1 Hz t): a law of time, outside a library of q, v, u


@pytest.mark.parametrize("seed,c", [(2, 2.3e-4), (4, 1.1e-4)])
def test_shoulder_incomplete_law_is_said(tmp_path, seed, c, capsys):
    # motor drag (in the library) and a pitch torque periodic in time (not a law of q, v, u): the
    # drag is proposed, the time torque is left, and suggest says the law is incomplete
    f = _truth_effect(tmp_path / "two.py", "truth_two",
                      f"w1, w2 = s['motor_right/velocity'], s['motor_left/velocity']\n"
                      f"return ({_TIME_TORQUE!r} * math.sin(2 * math.pi * 3.1 * t_s), 0.0, "
                      f"-{c!r} * w1 * abs(w1), -{c!r} * w2 * abs(w2))\n")
    rec = _shoulder_rec([f], seed)
    sug = suggest(_nominal(), rec)
    t = _terms(sug)
    assert set(t) == {("drag", "motors")}, sug.law_text()
    assert t["drag", "motors"].coef == pytest.approx(-c, rel=0.05)
    assert sug.incomplete and sug.warning.startswith("the proposed law leaves the residual at"), sug.warning
    assert "incomplete" in sug.warning
    # independent: the time torque reaches each motor as 1/18 of it (J^-T), RMS amp / sqrt(2) / 18,
    # beside what a perfect model leaves on the same moves (the nominal recording of the seed)
    from shoulder_ros.analysis.suggest import residual_data

    nom = residual_data(_nominal(), _shoulder_rec([], seed))
    for i, ch in enumerate(sug.channels):
        perfect = float(np.sqrt(np.nanmean(nom.r[i] ** 2)))
        expect = math.hypot(_TIME_TORQUE / math.sqrt(2) / 18.0, perfect)
        assert sug.residual_rms_after[ch] == pytest.approx(expect, rel=0.1), ch  # measured within 3 %
        assert sug.floor_ratio_after[ch] == pytest.approx(sug.residual_rms_after[ch] / sug.noise_floor[ch], rel=1e-9)
        assert sug.floor_ratio_after[ch] > 3.0 and sug.typical_ratio_after[ch] > 3.0
    # the terminal line, the JSON and the effect file say it
    from shoulder_ros.analysis.suggest import print_suggestion

    print_suggestion(sug)
    assert "WARNING: the proposed law leaves the residual at" in capsys.readouterr().out
    out = json.loads(json.dumps(sug.as_dict()))
    assert out["incomplete"] is True and out["warning"] == sug.warning
    assert "WARNING: the proposed law leaves" in effect_source(sug)


def test_shoulder_nothing_found_with_a_residual_far_above_the_floor_is_said(tmp_path):
    # only the time torque: no law of q, v, u explains it, and suggest does not say "nothing" alone
    f = _truth_effect(tmp_path / "time.py", "truth_time",
                      f"return ({_TIME_TORQUE!r} * math.sin(2 * math.pi * 3.1 * t_s), 0.0, 0.0, 0.0)\n")
    sug = suggest(_nominal(), _shoulder_rec([f], 2))
    assert not sug.significant and sug.terms == [], sug.law_text()
    assert sug.incomplete and sug.warning.startswith("no law proposed and the residual stays at"), sug.warning
    assert min(sug.floor_ratio_after.values()) > 3.0  # measured 8.3x


def test_shoulder_site_map_is_the_transmission(tmp_path):
    # the model's map of a joint torque into motor torques is J^-T of the kinematics (1/18 (1, +-1))
    from shoulder_ros.analysis.suggest import residual_data
    from shoulder_ros.model.kinematics import MOTOR_TO_PULLEY

    data = residual_data(_nominal(), _shoulder_rec([], 3))
    ok = data.valid
    g = 1.0 / (2.0 * MOTOR_TO_PULLEY)
    np.testing.assert_allclose(data.maps["shoulder_pitch"][:, ok].mean(1), [g, g], rtol=1e-4)
    np.testing.assert_allclose(data.maps["shoulder_yaw"][:, ok].mean(1), [g, -g], rtol=1e-4)
    np.testing.assert_allclose(data.maps["motor_right"][:, ok].mean(1), [1.0, 0.0], atol=1e-6)


@pytest.mark.slow
def test_shoulder_suggested_file_fitted_by_improve_to_the_floor(tmp_path):
    f = _truth_effect(tmp_path / "ripple.py", "truth_ripple",
                      "return (0.29 * math.sin(9 * s['shoulder_pitch/position'] + 0.35), 0.0, 0.0, 0.0)\n")
    rec = _shoulder_rec([f], 3)
    sug = suggest(_nominal(), rec)
    path = write_effect(sug, str(tmp_path / "law.py"))
    fam = load_family("nominal", extra_effects=[path])
    res = improve(fam, rec, max_steps=2)
    assert [s["effect"] for s in res.steps[1:]] == ["suggested_law"], res.verdict
    start = max(res.diagnoses[0].floor_ratio.values())
    end = max(res.diagnoses[-1].floor_ratio.values())
    assert start > 20 and end < 1.6, (start, end)  # measured 204x -> 1.34x on a like case
    assert res.verdict == NO_MISSING
