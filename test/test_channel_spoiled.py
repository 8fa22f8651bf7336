"""A candidate that spoils a channel the model already explained to its noise floor is not found
(red-team case: a drive-gain drift outside the library, not the suite's effects or seeds).

Truth: nominal + both drives' torque constant drifting linearly in time (delivered = (1 - r t) u,
a user effect in the truth only). The fold test rejects a constant drive gain (not consistent over
time folds), but a bus voltage of 18 V passed it on 8 of 8 folds, gained 10 % held out on the
positions and was reported as 'missing: motor_electrical' while it pushed the motor efforts from
0.95x to 18x their noise floor: the share-of-gain trade rule let it through because the efforts'
sums of squares are small in the scorer's per-channel units (1.25 of a 14.8 total gain).
The line: a perfect model's residual reads 0.9-2.0x the floor on simulated data (README), so a
channel within 1.5x that a candidate takes beyond 3x (the verdict's own "something is there" line)
was right before and is wrong after.
"""
from __future__ import annotations

import textwrap

import pytest

from shoulder_ros.analysis.diagnose import UNEXPLAINED, diagnose
from shoulder_ros.analysis.shoulder_family import ShoulderFamily
from shoulder_ros.analysis.virtual_experiment import run_experiment, to_recording
from shoulder_ros.model import load_model

DRIFT = textwrap.dedent('''
    from shoulder_ros.model.effects import Effect, ParamSpec

    class DriveGainDrift(Effect):
        name = "drive_gain_drift"
        signature = "gain error growing with time"
        has_torque = True

        def param_specs(self, robot):
            return (ParamSpec("rate_per_s", {rate!r}, 0.0, 0.1, "1/s"),)

        def generalized_torque(self, t_s, signals, values):
            g = -values["rate_per_s"] * t_s
            return (0.0, 0.0, g * signals["motor_right/effort"], g * signals["motor_left/effort"])
''')


@pytest.mark.parametrize("rate,seed", [(0.008, 64), (0.0065, 17)])
def test_gain_drift_is_not_a_bus_voltage(tmp_path, rate, seed):
    (tmp_path / "drift.py").write_text(DRIFT.format(rate=rate))
    (tmp_path / "truth.yaml").write_text("model: shoulder\nname: drift\nuser_effects: [drift.py]\n"
                                         "effects:\n  rotor_inertia: {}\n  joint_limits: {}\n  drive_gain_drift: {}\n")
    truth = load_model(str(tmp_path / "truth.yaml"))
    rec = to_recording(run_experiment(truth, "identification", 12.0, seed))
    d = diagnose(ShoulderFamily(load_model("nominal")), rec, with_clues=False)
    # nothing in the library is a drift in time: an honest answer is "unexplained", far above the floor
    assert d.verdict == UNEXPLAINED, (d.verdict, d.notes)
    assert max(d.floor_ratio.values()) > 3.0
    elec = next(c for c in d.candidates if c.effect == "motor_electrical")
    assert not elec.found
    if elec.significant:  # passed the fold test: the spoiled efforts must be what stops it
        assert any("noise floor" in f for f in elec.flags), elec.flags
