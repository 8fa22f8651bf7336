"""Time ``diagnose`` with the joint refit (every candidate, ``--fit``: the starting model's parameters
free with each candidate) on the two data kinds of issue 8's targets, with an anchor measured in
the same run.

Targets (issue 8, this 2-core machine): 60 s of 1 kHz shoulder data <= 10 s; 80 s of 1 kHz
single-axis data <= 5 s. These hosts differ 2-3x in speed from day to day, so each case also times
its anchor: one prediction of the recording by the starting model (a short-horizon simulation of
the scored windows for the shoulder, the inverse-dynamics force for the single axis), and one plain
``scipy.optimize.least_squares`` fit of the starting model's parameters (the baseline solver); the
JSON reports diagnose / anchor ratios.

Data: the shoulder family's ``benchmark_recording(60)`` (nominal + hidden Coulomb motor friction,
identification experiment) against ``benchmark_model()`` (nominal); single axis: a PD-controlled
axis (``simulate_closed_loop``) with hidden Coulomb friction against inertia + viscous + offset.
Writes benchmarks/results/analysis_speed.json. Usage: python benchmarks/analysis_speed.py
"""
from __future__ import annotations

import json
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from shoulder_ros.analysis.compare import default_mode  # noqa: E402
from shoulder_ros.analysis.diagnose import diagnose  # noqa: E402
from shoulder_ros.analysis.identify import Scorer, fit_effects  # noqa: E402


def shoulder_case(duration_s: float = 60.0):
    from shoulder_ros.analysis import shoulder_family as sf

    return sf.benchmark_model(), sf.benchmark_recording(duration_s, 1000.0)


def single_axis_case(duration_s: float = 80.0):
    from shoulder_ros.analysis.single_axis import SingleAxisFamily, simulate_closed_loop

    t = np.arange(0.0, duration_s, 1e-3)
    ref = 0.1 * np.sin(2 * np.pi * 0.3 * t) + 0.03 * np.sin(2 * np.pi * 1.1 * t) + 0.01 * np.sin(2 * np.pi * 3.7 * t)
    truth = SingleAxisFamily({"inertia": {"mass_or_inertia": 5.0}, "viscous_friction": {"Fv": 10.0},
                              "offset": {"offset": 1.0}, "coulomb_friction": {"Fc": 3.0}})
    rec = simulate_closed_loop(truth, t, ref, 2000.0, 100.0, force_noise_std=0.2, position_quantum=1e-6, substeps=2)
    model = SingleAxisFamily({"inertia": {"mass_or_inertia": 3.0}, "viscous_friction": {"Fv": 5.0},
                              "offset": {"offset": 0.0}})
    return model, rec


def measure(name: str, model, rec, target_s: float) -> dict:
    mode = default_mode(model, rec)
    model.predict(rec, mode)  # warm caches and compiled kernels (not timed)
    t0 = time.perf_counter()
    for _ in range(3):
        model.predict(rec, mode)
    predict_s = (time.perf_counter() - t0) / 3
    t0 = time.perf_counter()
    fit_effects(model, rec, mode, scorer=Scorer(model, rec, mode))
    baseline_fit_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    d = diagnose(model, rec, mode, fit_base=True)
    el = time.perf_counter() - t0
    evals = d.base.nfev + sum(c.fit.nfev for c in d.candidates if c.fit)
    out = {"duration_s": float(rec.t[-1] - rec.t[0]), "samples": len(rec), "mode": mode, "diagnose_s": el,
           "target_s": target_s, "meets_target": el <= target_s, "verdict": d.verdict,
           "candidates": len(d.candidates), "evaluations": evals, "anchor_predict_s": predict_s,
           "anchor_baseline_fit_s": baseline_fit_s, "ratio_to_predict": el / predict_s,
           "ratio_to_baseline_fit": el / baseline_fit_s}
    print(f"{name}: {out['duration_s']:.0f} s of data -> diagnose {el:.2f} s (target {target_s:g} s) {d.verdict}; "
          f"one prediction {1e3 * predict_s:.1f} ms ({el / predict_s:.0f}x), baseline fit {baseline_fit_s:.2f} s "
          f"({el / baseline_fit_s:.1f}x), {evals} evaluations", flush=True)
    return out


def main(argv: list[str]) -> int:
    out = {"cpu_count": os.cpu_count(), "python": platform.python_version(),
           "load_average": os.getloadavg(), "cases": {}}
    out["cases"]["shoulder_60s"] = measure("shoulder", *shoulder_case(60.0), target_s=10.0)
    out["cases"]["single_axis_80s"] = measure("single axis", *single_axis_case(80.0), target_s=5.0)
    res_dir = ROOT / "benchmarks" / "results"
    res_dir.mkdir(parents=True, exist_ok=True)
    (res_dir / "analysis_speed.json").write_text(json.dumps(out, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
