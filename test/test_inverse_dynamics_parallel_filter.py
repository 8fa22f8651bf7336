"""Inverse dynamics' parallel filtering: the prediction is the torque of the low-passed measured
motion, low-passed again (``ShoulderFamily._inverse_dynamics``), so the part of it linear in the
torque has passed two filters; the target must pass both too. Filtered once, the complete nominal
model left D = LP(u) - LP(LP(u)) in its residual (0.0177 / 0.0192 N m, 35-39x the floor on the 8 s
identification recording, seeds 3 and 4; 0.0037 N m once the target is filtered twice). Independent
check: regress the truth's own residual on D, computed from the applied torque alone; the
coefficient is 1 when the mismatch is there and must be near 0.

The rest of the complete model's residual, decomposed (seed 3, motor_right, N m): the filter's
start-up at the solved samples' two ends (the torque is filtered over them only, the target over
the record) 0.0037 -> 0.0016 with the kernel's support beside them unscored; the non-commutation of
the 20 Hz motion filter with the nonlinear dynamics 0.0016 -> 0.0008 with the motion filtered at
40 Hz; what remains is mostly the encoder quantum through the differences (re-quantised smooth
motion: 0.00048). The complete model must then sit within the diagnosis' floor factor (3x) of
its floor (1.5-1.6x on seeds 3, 4; 35-39x before)."""
from __future__ import annotations

import numpy as np
import pytest

from shoulder_ros.analysis.families import load_family
from shoulder_ros.analysis.identify import Scorer
from shoulder_ros.analysis.virtual_experiment import run_experiment, to_recording

MODEL = "msg_config/models/nominal.yaml"


@pytest.mark.parametrize("seed", [3, 4])
def test_complete_model_inverse_dynamics_has_no_filter_mismatch(seed: int) -> None:
    fam = load_family(MODEL)
    rec = to_recording(run_experiment(MODEL, "identification", 8.0, seed))
    res = Scorer(fam, rec, "inverse_dynamics").residual_series(fam)
    fc = float(fam.options["id_filter_hz"])
    for c, r in res.items():
        u = np.asarray(rec.channels[c], float)
        mid = np.concatenate([u[:1], 0.5 * (u[1:] + u[:-1])])
        once = fam._lowpass(rec, mid, fc)
        d = once - fam._lowpass(rec, once, fc)  # what a once-filtered target leaves
        ok = np.isfinite(r)
        k = float(d[ok] @ r[ok] / (d[ok] @ d[ok]))
        # the mismatch's share of the residual: near 1 before the fix (it was 96 % of the power)
        assert abs(k) < 0.2, (c, k)
        rms = float(np.sqrt(np.mean(r[ok] ** 2)))
        # and the residual is a small fraction of the mismatch's RMS (about 0.04 on these seeds, was 1.0)
        assert rms < 0.5 * float(np.sqrt(np.mean(d[ok] ** 2))), (c, rms)
        assert rms < 3.0 * fam.noise_floor(rec, c), (c, rms, fam.noise_floor(rec, c))
