"""The HTML report of ``shoulder-analyze report`` / ``improve --report`` for every model family and
effect class (single axis, shoulder nominal, flexible, drive model, user torque effect, ``full``):
one self-contained file, the final verdict at the top, units on every axis; the crash-free mode
choice of compare; shipped model names; the improved model's name and description."""
from __future__ import annotations

import base64
import json
import re
from pathlib import Path

import numpy as np
import pytest
import yaml

from shoulder_ros.analysis import cli, report
from shoulder_ros.analysis.compare import compare, skipped_modes
from shoulder_ros.analysis.families import load_config, load_family, shipped_models
from shoulder_ros.analysis.single_axis import SingleAxisFamily, simulate_closed_loop
from shoulder_ros.analysis.virtual_experiment import run_experiment, to_recording
from shoulder_ros.io.bag_io import read_csv, write_csv
from shoulder_ros.model import load_model

from effect_helpers import write_pitch_brake

UNIT_RE = re.compile(r"\(([^()]*(\([^()]*\))?[^()]*)\)\s*$")  # a trailing "(unit)"


@pytest.fixture(scope="module")
def shoulder_csv(tmp_path_factory) -> Path:
    """2.5 s identification experiment on nominal + hidden Coulomb motor friction (0.017 N m)."""
    truth = load_model("nominal").added("motor_friction", {"coulomb_friction_nm": 0.017})
    rec = to_recording(run_experiment(truth, "identification", 2.5, seed=3))
    return write_csv(rec, tmp_path_factory.mktemp("rec") / "shoulder.csv")


@pytest.fixture(scope="module")
def axis_csv(tmp_path_factory) -> Path:
    """3 s of a PD-controlled prismatic axis with viscous + Coulomb friction (EMPS-like)."""
    truth = SingleAxisFamily({"inertia": {"mass_or_inertia": 40.0}, "viscous_friction": {"Fv": 150.0},
                              "coulomb_friction": {"Fc": 17.0}, "offset": {"offset": -2.0}})
    t = np.arange(0.0, 3.0, 1e-3)
    ref = 0.05 * np.sin(2 * np.pi * 0.8 * t) + 0.02 * np.sin(2 * np.pi * 2.3 * t)
    rec = simulate_closed_loop(truth, t, ref, kp=2.0e4, kv=400.0, force_noise_std=1.0,
                               position_quantum=1e-6, seed=2)
    return write_csv(rec, tmp_path_factory.mktemp("rec") / "axis.csv")


def _run_report(argv: list[str], monkeypatch, candidates: list[str] | None = None) -> tuple[int, report.Report]:
    """Run the CLI and keep the Report object build_report returned (for its axis labels).
    ``candidates``: the diagnosis tries only these (the report is under test here, not the search
    over the whole library; test_hidden_effects covers that), which keeps each case a few seconds."""
    if candidates is not None:
        real_kw = cli._diag_kwargs
        monkeypatch.setattr(cli, "_diag_kwargs", lambda args: {**real_kw(args), "candidates": list(candidates)})
    built: list[report.Report] = []
    real = report.build_report

    def spy(*a, **kw):
        built.append(real(*a, **kw))
        return built[-1]

    monkeypatch.setattr(report, "build_report", spy)
    rc = cli.main(argv)
    assert len(built) == 1
    return rc, built[0]


def _check_page(path: Path, rep: report.Report, verdict: str, pos_unit: str, eff_unit: str) -> str:
    """One file, no side folder, embedded PNGs that decode, the final verdict at the top, units."""
    assert path.is_file()
    assert not path.with_name(path.stem + "_files").exists()
    assert [p.name for p in path.parent.iterdir() if p.is_dir()] == []
    text = path.read_text(encoding="utf-8")
    assert text == rep.html
    imgs = re.findall(r"src='data:image/png;base64,([^']+)'", text)
    assert len(imgs) == len(rep.figures) >= 4
    assert base64.b64decode(imgs[0])[:8] == b"\x89PNG\r\n\x1a\n"
    assert "src='http" not in text and "_files/" not in text
    body = text[text.index("<body>"):]
    head = body[: body.index("<figure")]  # everything above the first plot
    assert f"<div class='vtext'>{verdict}</div>" in head.replace("&lt;", "<").replace("&gt;", ">")
    assert body.index("Final verdict") < body.index("Fitted value") < body.index("Error per step") < body.index("<figure")
    # every visible axis of every figure has x and y labels ending in a unit
    n_axes = 0
    for name, labels in rep.axis_labels.items():
        for xl, yl in labels:
            n_axes += 1
            assert UNIT_RE.search(xl), (name, xl)
            assert UNIT_RE.search(yl) or yl in report.CATEGORY_LABELS, (name, yl)
    assert n_axes >= 8
    # the overlay panels carry the channel units derived from the field
    ylabels = [yl for name, labels in rep.axis_labels.items() if name.startswith("overlay_") for _, yl in labels]
    assert any(yl.endswith(f"position ({pos_unit})") for yl in ylabels), ylabels
    assert any(yl.endswith(f"effort ({eff_unit})") for yl in ylabels), ylabels
    assert any(yl == f"residual ({pos_unit})" for yl in ylabels), ylabels
    return text


def test_single_axis_report(axis_csv, tmp_path, monkeypatch):
    model = tmp_path / "axis_start.yaml"
    model.write_text("model: single_axis\naxis: axis\noptions: {gravity_form: prismatic}\n"
                     "effects:\n  inertia: {mass_or_inertia: 30.0}\n  viscous_friction: {Fv: 100.0}\n"
                     "  offset: {offset: 0.0}\n")
    out, js = tmp_path / "axis.html", tmp_path / "axis.json"
    rc, rep = _run_report(["report", str(axis_csv), "--model", str(model), "--fit", "--max-steps", "2",
                           "--out", str(out), "--json", str(js), "--quiet"], monkeypatch)
    assert rc == 0
    res = json.loads(js.read_text())
    text = _check_page(out, rep, res["verdict"], "m", "N")
    # the final verdict is the last diagnosis's: with Coulomb friction hidden it is found first
    assert [s["effect"] for s in res["steps"]][1] == "coulomb_friction"
    assert "first diagnosis: missing: coulomb_friction" in text
    # the fitted values table holds the last estimate of Fc with its interval and unit
    fc = [p for s in res["steps"] for p in s["params"] if p["name"] == "Fc"][-1]
    assert f"<td>Fc</td><td>{fc['value']:.4g}</td>" in text
    # a single-axis closed loop is an integrating plant: the free-run note says so
    assert "integrating plant" in text
    assert out.stat().st_size < 1.5e6


def test_shoulder_nominal_improve_report_and_model_yaml(shoulder_csv, tmp_path, monkeypatch):
    out, js, ym = tmp_path / "nominal.html", tmp_path / "nominal.json", tmp_path / "improved.yaml"
    rc, rep = _run_report(["improve", str(shoulder_csv), "--model", "nominal", "--max-steps", "1",
                           "--report", str(out), "--json", str(js), "--out-model", str(ym), "--quiet"],
                          monkeypatch, candidates=["motor_friction", "payload", "bearing_friction"])
    assert rc == 0
    res = json.loads(js.read_text())
    text = _check_page(out, rep, res["verdict"], "rad", "N m")
    assert "unstable real pole near +2.7 1/s" in text  # the free-run note
    assert set(rep.figures) >= {"overlay_short_horizon", "overlay_free_run", "overlay_inverse_dynamics",
                                "zoom_short_horizon"}
    # the improved model says what was added, and reloads with both loaders
    cfg = yaml.safe_load(ym.read_text())
    added = [s["effect"] for s in res["steps"] if s["effect"]]
    assert cfg["name"] == " + ".join(["nominal"] + added)
    assert added and cfg["description"].startswith(f"nominal + {added[0]} (")
    assert f"; fitted by shoulder-analyze improve on {shoulder_csv.name}" in cfg["description"]
    for a in added:
        v = cfg["effects"][a]
        for name, val in v.items():
            if any(p["name"] == name and p["effect"] == a for s in res["steps"] for p in s["params"]):
                assert f"{name} {val:.4g}" in cfg["description"]
    assert load_model(str(ym)).name == cfg["name"]
    assert set(load_family(str(ym)).effects()) == set(cfg["effects"])


@pytest.fixture(scope="module")
def short_csv(tmp_path_factory) -> Path:
    """1.2 s of the same experiment (the no-inverse-dynamics cases: one diagnosis each, kept short)."""
    truth = load_model("nominal").added("motor_friction", {"coulomb_friction_nm": 0.017})
    rec = to_recording(run_experiment(truth, "identification", 1.2, seed=4))
    return write_csv(rec, tmp_path_factory.mktemp("rec") / "short.csv")


@pytest.fixture(scope="module")
def brake_file(tmp_path_factory) -> Path:
    return write_pitch_brake(tmp_path_factory.mktemp("fx") / "pitch_brake.py",
                             '(-values["damping_nm_s"] * signals["shoulder_pitch/velocity"], 0.0, 0.0, 0.0)')


def _shoulder_model(path: Path, extra: dict, user_effects: list[str] | None = None) -> Path:
    eff = {**load_model("nominal").effects, **extra}
    cfg = {"model": "shoulder", "effects": {k: dict(v) for k, v in eff.items()}}
    if user_effects:
        cfg["user_effects"] = user_effects
    path.write_text(yaml.safe_dump(cfg))
    return path


@pytest.mark.parametrize("case", ["cable_compliance", "motor_electrical", "user_torque", "full"])
def test_shoulder_report_without_inverse_dynamics(case, short_csv, brake_file, tmp_path, monkeypatch):
    """Models whose motor torque is not a function of the measured link motion: the report, compare
    and improve skip inverse dynamics with a note instead of raising."""
    if case == "full":
        model = "full"
    elif case == "user_torque":
        model = str(_shoulder_model(tmp_path / "m.yaml", {"pitch_brake": {"damping_nm_s": 0.05}}, [str(brake_file)]))
    else:
        model = str(_shoulder_model(tmp_path / "m.yaml", {case: {}}))
    fam = load_family(model)
    rec = read_csv(short_csv)
    assert "inverse_dynamics" in skipped_modes(fam, rec)
    assert set(compare(fam, rec)) == {"free_run", "short_horizon"}
    with pytest.raises(ValueError, match="inverse_dynamics not available"):
        compare(fam, rec, ["inverse_dynamics"])
    for cmd in ("diagnose", "improve", "report"):  # an explicit unsupported mode: one line, exit 2
        extra = ["--out", str(tmp_path / "x.html")] if cmd == "report" else []
        assert cli.main([cmd, str(short_csv), "--model", model, "--mode", "inverse_dynamics", "--quiet"] + extra) == 2
    out, js = tmp_path / f"{case}.html", tmp_path / f"{case}.json"
    rc, rep = _run_report(["report", str(short_csv), "--model", model, "--max-steps", "0",
                           "--out", str(out), "--json", str(js), "--quiet"], monkeypatch,
                          candidates=["link_viscous_damping" if case == "full" else "payload"])
    assert rc == 0
    res = json.loads(js.read_text())
    text = _check_page(out, rep, res["verdict"], "rad", "N m")
    assert "overlay_inverse_dynamics" not in rep.figures
    assert "inverse dynamics not scored for the starting model and the final model: inverse dynamics needs a rigid" in text


def test_compare_cli_without_mode_and_with_an_unsupported_one(short_csv, tmp_path, capsys):
    js = tmp_path / "cmp.json"
    assert cli.main(["compare", str(short_csv), "--model", "full", "--json", str(js), "--quiet"]) == 0
    res = json.loads(js.read_text())
    assert set(res["modes"]) == {"free_run", "short_horizon"} and "inverse_dynamics" in res["skipped_modes"]
    assert "note: inverse_dynamics not scored" in capsys.readouterr().out
    assert cli.main(["compare", str(short_csv), "--model", "full", "--mode", "inverse_dynamics", "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "inverse_dynamics not available" in err and "Traceback" not in err


def test_shipped_model_names_resolve():
    assert {"nominal", "full", "emps_initial"} <= set(shipped_models())
    cfg, base = load_config("emps_initial")
    assert cfg["model"] == "single_axis" and base.name == "models"
    assert load_family("full").effects().keys() == load_model("full").effects.keys()
    with pytest.raises(FileNotFoundError, match="shipped: .*nominal"):
        load_config("no_such_model")


def test_generic_sections_render_any_shape():
    class Odd:
        def __repr__(self) -> str:
            return "<odd>"

    result = {"verdict": "missing: payload", "mode": "short_horizon",
              "held_fixed": [{"effect": "motor_friction", "name": "viscous", "value": 0.0, "unit": "N m s/rad",
                              "why": "not separable"}],
              "flags": ["payload_kg at its upper bound 5 kg"],
              "significance": {"rule": "blocked CV", "folds": 8, "per_fold": [0.1, 0.2], "nested": {"a": {"b": [1, {"c": 2}]}}},
              "clues": [{"signal": "pitch velocity", "r": 0.4}, {"signal": "yaw", "r": float("nan")}],
              "check": {"ok": True, "issues": []}, "something_new": Odd(), "weird_list": [1, [2, [3, [4]]], {"x": 1}]}
    t = np.arange(0.0, 2.0, 1e-3)
    fam = SingleAxisFamily({"inertia": {"mass_or_inertia": 2.0}, "viscous_friction": {"Fv": 3.0}},
                           options={"gravity_form": "prismatic"})
    rec = simulate_closed_loop(fam, t, 0.01 * np.sin(2 * np.pi * t), kp=500.0, kv=20.0, force_noise_std=0.01)
    cmp = compare(fam, rec)
    rep = report.build_report(rec, cmp, cmp, result=result, family=fam)
    h = rep.html
    for head in ("Warnings", "Held fixed", "Significance", "Clues", "Check", "Something new", "Weird list"):
        assert f">{head}</h2>" in h, head
    assert "payload_kg at its upper bound 5 kg" in h and "not separable" in h and "&lt;odd&gt;" in h
    assert h.index("Warnings") < h.index("Held fixed") < h.index("Significance") < h.index("<figure")
    assert report.channel_unit("joint_states/axis/position", fam) == "m"
    assert report.channel_unit("motor_driver/applied/axis/effort", SingleAxisFamily()) == "N m or N"
    assert report.signal_unit("pitch_velocity", load_family("nominal")) == "rad/s"


def test_decimation_keeps_the_envelope():
    rng = np.random.default_rng(0)
    t = np.arange(20000) * 1e-3
    y = np.cumsum(rng.standard_normal(len(t)))
    y[5000:5400] = np.nan
    td, yd = report.decimate_minmax(t, y, 2000)
    assert len(td) <= 2100 and np.all(np.diff(td) >= 0)
    assert np.nanmax(yd) == np.nanmax(y) and np.nanmin(yd) == np.nanmin(y)
    assert np.isnan(yd[(td > 5.05) & (td < 5.35)]).all()  # a gap stays a gap
