"""``shoulder-analyze suggest`` measures its own floor with the model's twin (shoulder).

A ``shoulder-sim record``-style recording (the virtual experiment's closed loop, identification
excitation, the command at its +-2 N m limit) of the NOMINAL truth, analysed with the nominal
model: the rigid inverse dynamics leave a residual 20-30x the sensor noise floor there (the
zero-order-held torque acts half a sample before the centred differences see it: the residual is
-dt/2 d(LP u)/dt for the most part, checked here independently of the twin), which suggest read as a positive
("negative damping") viscous law on both motors. With the twin subtracted nothing is proposed and
no warning is given; a hidden motor drag on the same excitation is still found, sign and size.
"""
from __future__ import annotations

import textwrap

import numpy as np
import pytest
from scipy.signal import butter, filtfilt

from shoulder_ros.analysis.shoulder_family import ShoulderFamily
from shoulder_ros.analysis.suggest import residual_data, suggest
from shoulder_ros.analysis.virtual_experiment import run_experiment, to_recording
from shoulder_ros.model import load_model, model_from_dict

DURATION_S = 10.0


def _record(truth, seed: int):
    data = run_experiment(truth, "identification", DURATION_S, seed)
    return data, to_recording(data)


@pytest.mark.parametrize("seed", [5, 8])
def test_nominal_at_the_torque_limit_nothing_proposed(seed):
    data, rec = _record(load_model("nominal"), seed)
    assert np.sum(np.any(data.applied != data.command, axis=1)) > 200  # at its limit (measured 663 at seed 5)
    fam = ShoulderFamily(load_model("nominal"))
    sug = suggest(fam, rec)
    assert not sug.significant and sug.terms == [], sug.law_text()
    assert not sug.incomplete and not sug.warning, (sug.warning, sug.floor_ratio_after, sug.typical_ratio_after)
    # independent of the twin: the raw residual is the half-sample lag of the held torque,
    # -dt/2 d(LP u)/dt (LP the residual's own band filter), and the twin measured it
    raw = residual_data(fam, rec)
    b, a = butter(4, float(fam.options["id_filter_hz"]) / (0.5 / rec.dt))
    lag = -0.5 * rec.dt * np.gradient(filtfilt(b, a, data.applied, axis=0), rec.dt, axis=0)
    ok = raw.valid
    for i, ch in enumerate(raw.channels):
        r, x = raw.r[i, ok], lag[ok, i]
        # measured: half of it (0.49-0.50 at seeds 5 / 8, 10 s; 0.76 on a 12 s bag), the rest the
        # filters' edges and the like, which the twin measures too
        assert 1.0 - np.sum((r - x) ** 2) / np.sum(r ** 2) > 0.4, ch
        rms = float(np.sqrt(np.mean(r ** 2)))
        assert rms > 10 * sug.noise_floor[ch]  # what was read as a law (measured 24-31x)
        assert sug.method_error_rms[ch] == pytest.approx(rms, rel=0.1), ch
        assert sug.method_floor[ch] == pytest.approx(max(sug.method_error_rms[ch], sug.noise_floor[ch]))
        assert sug.residual_rms[ch] < 0.3 * rms  # what is left after the twin (measured 0.15)
    out = sug.as_dict()
    assert set(out["method_floor"]) == set(raw.channels) and out["incomplete"] is False
    assert any("twin" in n for n in sug.notes), sug.notes


@pytest.mark.parametrize("seed,c", [(5, 2.3e-4), (8, 1.4e-4)])
def test_hidden_drag_at_the_torque_limit_still_found(tmp_path, seed, c):
    f = tmp_path / "drag.py"
    f.write_text(textwrap.dedent(f'''
        from shoulder_ros.model.effects import Effect


        class Truth(Effect):
            name = "truth_drag"
            has_torque = True

            def param_specs(self, robot):
                return ()

            def generalized_torque(self, t_s, s, values):
                w1, w2 = s["motor_right/velocity"], s["motor_left/velocity"]
                return (0.0, 0.0, -{c!r} * w1 * abs(w1), -{c!r} * w2 * abs(w2))
        '''))
    nominal = load_model("nominal")
    truth = model_from_dict({"model": "shoulder", "name": "drag_truth", "user_effects": [str(f)],
                             "effects": {**{k: dict(v) for k, v in nominal.effects.items()}, "truth_drag": {}}})
    data, rec = _record(truth, seed)
    assert np.sum(np.any(data.applied != data.command, axis=1)) > 200
    sug = suggest(ShoulderFamily(nominal), rec)
    assert sug.significant, sug.verdict
    t = {(tm.feature.kind, tm.feature.site): tm for tm in sug.terms}
    assert set(t) == {("drag", "motors")}, sug.law_text()
    assert t["drag", "motors"].coef == pytest.approx(-c, rel=0.1)  # measured -2.3003e-4 (seed 5)
