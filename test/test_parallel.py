"""The diagnosis gives the same result serially and over forked workers (analysis/parallel.py)."""
from __future__ import annotations

import numpy as np

from shoulder_ros.analysis import parallel
from shoulder_ros.analysis.diagnose import diagnose
from shoulder_ros.analysis.single_axis import SingleAxisFamily, simulate_closed_loop


def test_map_tasks_in_order_serial_and_forked():
    items = list(range(7))
    assert parallel.map_tasks(lambda x: x * x, items, 1) == [x * x for x in items]
    assert parallel.map_tasks(lambda x: x * x, items, 2) == [x * x for x in items]


def test_diagnosis_identical_serial_and_parallel(monkeypatch):
    t = np.arange(0.0, 8.0, 1e-3)
    ref = 0.1 * np.sin(2 * np.pi * 0.3 * t) + 0.03 * np.sin(2 * np.pi * 1.1 * t)
    truth = SingleAxisFamily({"inertia": {"mass_or_inertia": 5.0}, "viscous_friction": {"Fv": 10.0},
                              "coulomb_friction": {"Fc": 3.0}})
    rec = simulate_closed_loop(truth, t, ref, 2000.0, 100.0, force_noise_std=0.2, position_quantum=1e-6, seed=3)
    model = {"inertia": {"mass_or_inertia": 3.0}, "viscous_friction": {"Fv": 5.0}}
    out = {}
    for n in ("1", "2"):
        monkeypatch.setenv("SHOULDER_ANALYSIS_WORKERS", n)
        d = diagnose(SingleAxisFamily(model), rec, fit_base=True)
        out[n] = (d.verdict, [(c.effect, c.heldout_gain, [p.value for p in c.params]) for c in d.candidates],
                  d.improved_family.effects())
    (v1, c1, e1), (v2, c2, e2) = out["1"], out["2"]
    assert v1 == v2 == "missing: coulomb_friction"
    assert [c[0] for c in c1] == [c[0] for c in c2]
    for a, b in zip(c1, c2):  # the same computations; caches filled in another order may round apart
        np.testing.assert_allclose(a[1], b[1], rtol=1e-6, atol=1e-9)
        np.testing.assert_allclose(a[2], b[2], rtol=1e-6, atol=1e-12)
    for name in e1:
        np.testing.assert_allclose(list(e1[name].values()), list(e2[name].values()), rtol=1e-6)
