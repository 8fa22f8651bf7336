"""Virtual experiment bags, user effects loaded by path, and the shoulder-analyze CLI on a bag."""
from __future__ import annotations

import json
import textwrap

import numpy as np
import pytest

from shoulder_ros.analysis import cli
from shoulder_ros.io.bag_io import read_bag, recording_from_bag
from shoulder_ros.analysis.diagnose import diagnose
from shoulder_ros.analysis.families import load_family
from shoulder_ros.analysis.virtual_experiment import record_main, run_experiment, to_recording
from shoulder_ros.model import load_model, model_from_dict

N_JOINTS = ("shoulder_pitch", "shoulder_yaw", "motor_right", "motor_left")


@pytest.fixture(scope="module")
def bag(tmp_path_factory):
    out = tmp_path_factory.mktemp("bags") / "virtual"
    assert record_main(["--model", "nominal", "--experiment", "multisine", "--duration", "3", "--seed", "5",
                        "--out", str(out), "--quiet"]) == 0
    return out


def test_bag_reads_back_with_every_message_at_1khz(bag):
    data = read_bag(bag)
    for topic in ("joint_states", "motor_driver/applied", "motor_commands", "joint_command"):
        assert data[topic].count == 3000, topic
    rec = recording_from_bag(bag)
    assert len(rec) == 3000
    assert abs(rec.dt - 1e-3) < 1e-9
    for topic, rate in rec.meta["rates_hz"].items():
        assert abs(rate - 1000.0) < 1.0, (topic, rate)
    assert rec.meta["time_base"]["joint_states"]["header_stamp"] == 3000
    for j in N_JOINTS:
        assert np.isfinite(rec.channels[f"joint_states/{j}/position"]).all()
    # independent check of the driver's effort: K_t x measured current ~ applied torque (ideal drive)
    for m in ("motor_right", "motor_left"):
        # the current sensed at t_k is the one of the set-point held over [t_k-1, t_k)
        e = rec.channels[f"joint_states/{m}/effort"][1:] - rec.channels[f"motor_driver/applied/{m}/effort"][:-1]
        sd = load_model("nominal").robot.motor.torque_constant_nm_per_a * 0.02  # DESIGN current noise
        assert 0.7 * sd < np.std(e) < 1.3 * sd
    assert "joint_states/shoulder_pitch/effort" not in rec.channels  # link effort NaN
    # motor angles from counts are multiples of the encoder resolution
    q = rec.channels["joint_states/motor_right/position"] / (2 * np.pi / 1000.0)
    assert np.allclose(q, np.round(q), atol=1e-6)


USER_EFFECT = textwrap.dedent('''
    import numpy as np
    from shoulder_ros.model.effects import Effect, ParamSpec

    class ExtraPitchTorque(Effect):
        """A constant extra pitch torque (N m), e.g. an unmodelled cable harness."""
        name = "extra_pitch_torque"
        has_torque = True
        signature = "constant pitch torque"
        reveal = "any recording with pitch motion"

        def param_specs(self, robot):
            return (ParamSpec("torque_nm", 0.2, -5.0, 5.0, "N m"),)

        def generalized_torque(self, t_s, signals, values):
            return values["torque_nm"], 0.0, 0.0, 0.0

        def correlate(self, signals):
            return np.ones_like(signals["shoulder_pitch/position"])
''')


def test_user_effect_by_path_ranked_first(tmp_path):
    path = tmp_path / "extra_torque.py"
    path.write_text(USER_EFFECT)
    nominal = load_model("nominal")
    truth = model_from_dict({"model": "shoulder", "user_effects": [str(path)],
                             "effects": {**nominal.effects, "extra_pitch_torque": {"torque_nm": 0.6}}})
    rec = to_recording(run_experiment(truth, "identification", 6.0, 7))
    fam = load_family({"model": "shoulder", "user_effects": [str(path)], "effects": dict(nominal.effects)})
    assert "extra_pitch_torque" in fam.library()
    d = diagnose(fam, rec)
    assert d.candidates[0].effect == "extra_pitch_torque", [(c.effect, c.explained_fraction) for c in d.candidates]
    assert d.verdict == "missing: extra_pitch_torque"
    est = d.candidates[0].params[0].value
    assert abs(est - 0.6) < 0.15, est
    # the improved model reloads through load_family, user effect included
    again = load_family(d.improved_family.to_config())
    assert again.effects()["extra_pitch_torque"]["torque_nm"] == pytest.approx(est)


def test_cli_diagnose_on_recorded_bag(bag, tmp_path, capsys):
    out = tmp_path / "diag.json"
    model = tmp_path / "nominal.yaml"
    model.write_text("model: shoulder\neffects:\n  rotor_inertia: {}\n  joint_limits: {}\n")
    rc = cli.main(["diagnose", str(bag), "--model", str(model), "--json", str(out), "--quiet"])
    assert rc in (0, None)
    res = json.loads(out.read_text())
    assert {"verdict", "ranking", "metrics"} <= set(res) or {"verdict", "ranking"} <= set(res.get("diagnosis", {}))
    body = res if "verdict" in res else res["diagnosis"]
    assert body["verdict"] == "no significant missing effect"
    assert len(body["ranking"]) >= 5
