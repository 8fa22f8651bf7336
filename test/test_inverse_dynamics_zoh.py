"""Inverse dynamics against a zero-order-held torque: the set-point u[k] acts over [t_k, t_k+1),
and the motion's zero-phase second difference at t_k weighs the periods either side of t_k equally,
so the torque the measured motion answers at t_k is (u[k-1] + u[k]) / 2. Compared with u[k] instead,
a perfect model leaves -dt/2 d(LP u)/dt (the analytic half-sample lag). Independent check: regress the
truth's own inverse-dynamics residual on d(LP u)/dt; the coefficient must be near 0, where the old
alignment gave -dt/2."""
from __future__ import annotations

import numpy as np

from shoulder_ros.analysis.families import load_family
from shoulder_ros.analysis.identify import Scorer
from shoulder_ros.analysis.virtual_experiment import run_experiment, to_recording


def test_inverse_dynamics_target_is_the_mean_of_the_held_set_points():
    fam = load_family("msg_config/models/nominal.yaml")
    rec = to_recording(run_experiment("msg_config/models/nominal.yaml", "identification", 8.0, 3))
    res = Scorer(fam, rec, "inverse_dynamics").residual_series(fam)
    tg = fam.targets(rec, "inverse_dynamics")
    dt = rec.dt
    slopes = []
    for c, r in res.items():
        lp_u = fam._lowpass(rec, np.asarray(rec.channels[c], float), float(fam.options["id_filter_hz"]))
        du = np.gradient(lp_u, dt)
        ok = np.isfinite(r) & np.isfinite(du)
        x, y = du[ok], r[ok]
        slopes.append(float(x @ y / (x @ x)))
    # near 0 against the half-sample lag's -dt/2 (5e-4 s at 1 kHz): at most a tenth of it
    assert all(abs(s) < 0.1 * dt / 2 for s in slopes), (slopes, dt / 2)
    for c in res:  # the target is the low-passed mean of the set-points held either side of each sample
        u = np.asarray(rec.channels[c], float)
        mid = np.concatenate([u[:1], 0.5 * (u[1:] + u[:-1])])
        fc = float(fam.options["id_filter_hz"])  # through the motion's and the torque's filters, like
        # the prediction's linear part (test_inverse_dynamics_parallel_filter.py)
        np.testing.assert_allclose(tg[c], fam._lowpass(rec, fam._lowpass(rec, mid, fam._id_motion_hz()), fc))
