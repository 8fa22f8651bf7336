"""Configuration loading: shipped models, user effects by path, and refusal of bad files."""
from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import pytest

from shoulder_ros.model import ConfigError, Plant, load_model
from shoulder_ros.model.effects import DESIGN_EFFECT_NAMES
from shoulder_ros.model.parameters import ParameterError, default_robot_yaml, load_robot_parameters

from effect_helpers import write_pitch_brake


def test_shipped_models_load_and_full_lists_every_effect():
    nominal, full = load_model("nominal"), load_model("full")
    assert set(full.effects) == set(DESIGN_EFFECT_NAMES)  # the real-drive imperfections are off
    assert not nominal.flexible and full.flexible and full.electrical
    assert "spring_initial_tension" not in nominal.effects  # ideal counterbalance


def test_robot_parameters_have_sources_and_design_spring():
    r = load_robot_parameters()
    assert r.sources["geometry.link_length_m"].startswith("Table 1")
    assert r.sources["cable.axial_stiffness_n"].startswith("assumed")
    assert r.spring.stiffness_n_per_m == pytest.approx(r.design_spring_stiffness_n_per_m, rel=1e-4)


def _robot_text(**edits: str) -> str:
    text = open(default_robot_yaml(), encoding="utf-8").read()
    for old, new in edits.items():
        assert old in text
        text = text.replace(old, new)
    return text


@pytest.mark.parametrize("old,new,message", [
    ("  pretension_n: {value: 200.0", "  pretension_nn: {value: 200.0", "unknown key"),
    ("  resistance_ohm: {value: 0.365, source: \"assumed\"}\n", "", "missing value 'motor.resistance_ohm'"),
    ("inductance_h: {value: 1.61e-4", "inductance_h: {value: -1.61e-4", "'motor.inductance_h' must be positive"),
    ("link_mass_kg: {value: 4.0", "link_mass_kg: {value: 4.0e6", "'inertia.link_mass_kg' = 4000000.0 is not physical"),
    ("bus_voltage_v: {value: 48.0", "bus_voltage_v: {value: fast", "'motor.bus_voltage_v' must be a number"),
])
def test_bad_robot_yaml_is_refused_naming_the_key_and_file(tmp_path, old, new, message):
    path = tmp_path / "robot_bad.yaml"
    path.write_text(_robot_text(**{old: new}))
    with pytest.raises(ParameterError) as exc:
        load_robot_parameters(str(path))
    assert message in str(exc.value) and str(path) in str(exc.value)


@pytest.mark.parametrize("body,message", [
    ("effects:\n  motor_frction: {}\n", "unknown effect 'motor_frction'"),
    ("effects:\n  rotor_inertia: {}\n  cable_slack: {}\n", "'cable_slack' requires ['cable_compliance']"),
    ("effects:\n  cable_compliance: {}\n", "'cable_compliance' requires ['rotor_inertia']"),
    ("effects:\n  payload: {payload_kg: -1.0}\n", "'payload_kg' = -1.0 outside"),
    ("effects:\n  payload: {mass: 1.0}\n", "unknown parameter(s) ['mass']"),
    ("efects: {}\n", "unknown key(s) ['efects']"),
    ("model: shoulder\n", "missing 'effects'"),
])
def test_bad_model_yaml_is_refused(tmp_path, body, message):
    path = tmp_path / "m.yaml"
    path.write_text(body)
    with pytest.raises(ConfigError) as exc:
        load_model(str(path))
    assert message in str(exc.value) and str(path) in str(exc.value)


def test_user_effect_outside_the_package_takes_part(tmp_path):
    write_pitch_brake(tmp_path / "cogging.py", '(-values["damping_nm_s"] * signals["shoulder_pitch/velocity"], 0.0, 0.0, 0.0)')
    (tmp_path / "m.yaml").write_text("user_effects: [cogging.py]\neffects:\n  rotor_inertia: {}\n  pitch_brake: {damping_nm_s: 5.0}\n")
    cfg = load_model(str(tmp_path / "m.yaml"))
    assert "pitch_brake" in cfg.library and cfg.effects["pitch_brake"] == {"damping_nm_s": 5.0}
    t = np.arange(0, 0.5, 1e-3)
    base = load_model("nominal").with_effects({"rotor_inertia": {}})
    free = Plant(base).simulate(t, np.zeros((len(t), 2)), Plant(base).rest_state(0.0, 0.0, 1.0, 0.0))
    braked = Plant(cfg).simulate(t, np.zeros((len(t), 2)), Plant(cfg).rest_state(0.0, 0.0, 1.0, 0.0))
    v_free = free.signals["shoulder_pitch/velocity"][-1]
    v_brk = braked.signals["shoulder_pitch/velocity"][-1]
    # an independent check: with M the reflected pitch inertia at yaw 0 and the user torque held over
    # each 1 ms sample (documented), v_k = v0 (1 - c dt / M)^k, close to v0 exp(-c t / M)
    r = cfg.robot
    m11 = (r.inertia.pitch_aggregate_kg_m2 + r.inertia.link_ixx_kg_m2 + 2 * 81 * r.motor.rotor_inertia_kg_m2
           + 2 * 9 * r.inertia.winch2_kg_m2 + 2 * r.inertia.pulley_kg_m2)
    assert v_free == pytest.approx(1.0, rel=1e-3)
    assert v_brk == pytest.approx((1 - 5.0 * 1e-3 / m11) ** (len(t) - 1), rel=1e-3)
    assert v_brk == pytest.approx(np.exp(-5.0 * 0.5 / m11), rel=0.15)


def test_sim_cli_runs_and_refuses_bad_input(tmp_path):
    t = np.arange(0, 0.2, 1e-3)
    inp = tmp_path / "in.csv"
    with open(inp, "w") as fh:
        fh.write("t,motor_right,motor_left\n")
        for ti in t:
            fh.write(f"{ti:.6f},{0.05 * np.sin(20 * ti):.6f},0.0\n")
    out = tmp_path / "out.csv"
    env = dict(os.environ)
    r = subprocess.run([sys.executable, "-m", "shoulder_ros.sim_cli", "run", "--model", "nominal", "--input", str(inp),
                        "--initial", "10,5", "--out", str(out)], capture_output=True, text=True, env=env, timeout=120)
    assert r.returncode == 0, r.stderr
    header = out.read_text().splitlines()[0].split(",")
    assert header[0] == "t" and "shoulder_pitch/position" in header and "motor_right/current" in header
    data = np.loadtxt(out, delimiter=",", skiprows=1)
    assert data.shape[0] == len(t)
    assert data[0, header.index("shoulder_pitch/position")] == pytest.approx(np.radians(10))
    bad = tmp_path / "bad.csv"
    bad.write_text("t,motor_right\n0,1\n0.001,1\n")
    r = subprocess.run([sys.executable, "-m", "shoulder_ros.sim_cli", "run", "--model", "nominal", "--input", str(bad),
                        "--out", str(tmp_path / "o.csv")], capture_output=True, text=True, env=env, timeout=120)
    assert r.returncode == 2 and "missing column(s) ['motor_left']" in r.stderr
    assert not (tmp_path / "o.csv").exists()
