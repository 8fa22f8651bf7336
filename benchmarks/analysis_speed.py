"""Time ``diagnose`` (every candidate, base refit) on 10, 30, 60, 120 s of 1 kHz data.

Target (issue 4): <= 30 s for 60 s of 1 kHz SHOULDER data on 2 cores, near-linear in length.
Data source: the shoulder family's ``benchmark_recording(duration_s, rate_hz)`` and analyst model
``benchmark_model()`` from ``shoulder_ros.analysis.shoulder_family`` when they exist; otherwise
synthetic single-axis data (hidden Coulomb friction, PD loop) and the JSON says so.
Writes benchmarks/results/analysis_speed.json. Usage: python benchmarks/analysis_speed.py [durations...]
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

from shoulder_ros.analysis.diagnose import diagnose  # noqa: E402


def _shoulder_source():
    try:
        from shoulder_ros.analysis import shoulder_family as sf
    except ImportError as exc:
        return None, f"shoulder_family not importable ({exc})"
    if not (hasattr(sf, "benchmark_recording") and hasattr(sf, "benchmark_model")):
        return None, "shoulder_family has no benchmark_recording/benchmark_model"
    return (lambda d: (sf.benchmark_model(), sf.benchmark_recording(d, 1000.0))), "shoulder"


def _single_axis_source():
    from shoulder_ros.analysis.single_axis import SingleAxisFamily, simulate_closed_loop

    def make(duration: float):
        t = np.arange(0.0, duration, 1e-3)
        ref = 0.1 * np.sin(2 * np.pi * 0.3 * t) + 0.03 * np.sin(2 * np.pi * 1.1 * t) + 0.01 * np.sin(2 * np.pi * 3.7 * t)
        truth = SingleAxisFamily({"inertia": {"mass_or_inertia": 5.0}, "viscous_friction": {"Fv": 10.0},
                                  "offset": {"offset": 1.0}, "coulomb_friction": {"Fc": 3.0}})
        rec = simulate_closed_loop(truth, t, ref, 2000.0, 100.0, force_noise_std=0.2, position_quantum=1e-6, substeps=2)
        model = SingleAxisFamily({"inertia": {"mass_or_inertia": 3.0}, "viscous_friction": {"Fv": 5.0},
                                  "offset": {"offset": 0.0}})
        return model, rec
    return make


def main(argv: list[str]) -> int:
    durations = [float(a) for a in argv] or [10.0, 30.0, 60.0, 120.0]
    make, source = _shoulder_source()
    note = ""
    if make is None:
        note = f"measured on SINGLE-AXIS data: {source}"
        make, source = _single_axis_source(), "single_axis"
    out = {"source": source, "note": note, "cpu_count": os.cpu_count(), "python": platform.python_version(),
           "diagnose_s": {}, "verdict": {}, "candidates": {}, "evaluations": {}}
    for d in durations:
        model, rec = make(d)
        t0 = time.perf_counter()
        res = diagnose(model, rec, fit_base=True)
        el = time.perf_counter() - t0
        key = f"{d:g}"
        out["diagnose_s"][key] = el
        out["verdict"][key] = res.verdict
        out["candidates"][key] = len(res.candidates)
        out["evaluations"][key] = res.base.nfev + sum(c.fit.nfev for c in res.candidates if c.fit)
        print(f"{source}: {d:g} s of data -> diagnose {el:.2f} s ({res.verdict})", flush=True)
    res_dir = ROOT / "benchmarks" / "results"
    res_dir.mkdir(parents=True, exist_ok=True)
    (res_dir / "analysis_speed.json").write_text(json.dumps(out, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
