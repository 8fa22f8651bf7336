"""Time ``diagnose`` with the joint refit (every candidate, ``--fit``: the starting model's parameters
free with each candidate) on the two data kinds of issue 8's targets, with an anchor measured in
the same run.

Targets (issue 8, this 2-core machine): 60 s of 1 kHz shoulder data <= 10 s; 80 s of 1 kHz
single-axis data <= 5 s. These hosts differ 2-3x in speed from day to day, so each case also times
its anchor: one prediction of the recording by the starting model (a short-horizon simulation of
the scored windows for the shoulder, the inverse-dynamics force for the single axis), and one plain
``scipy.optimize.least_squares`` fit of the starting model's parameters (the baseline solver); the
JSON reports diagnose / anchor ratios.

Data (``shoulder_case``): 60 s of a virtual identification experiment on nominal + a hidden Coulomb
motor friction against the nominal model; single axis: a PD-controlled
axis (``simulate_closed_loop``) with hidden Coulomb friction against inertia + viscous + offset.
Load: the machine is shared, so each case records the load average before and after it, the CPU
seconds the diagnosis used (this process and its worker processes: a load-independent measure of
the work), and the prediction anchor once more after the diagnosis (the load moves during a run).

Writes benchmarks/results/analysis_speed.json (``--out NAME`` another file there, e.g. the run
beside two CPU hogs). ``--verbose`` prints the diagnosis's progress with time stamps (the stages:
base fit, screening, fits, clues). Usage: python benchmarks/analysis_speed.py [--out NAME] [--verbose]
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
from shoulder_ros.analysis.parallel import workers  # noqa: E402


def shoulder_case(duration_s: float = 60.0):
    """The shipped nominal model against a virtual identification experiment on nominal + a hidden
    Coulomb motor friction of 0.02 N m (1 kHz)."""
    from shoulder_ros.analysis.shoulder_family import ShoulderFamily
    from shoulder_ros.analysis.virtual_experiment import run_experiment, to_recording
    from shoulder_ros.model import load_model

    truth = load_model("nominal").added("motor_friction", {"coulomb_friction_nm": 0.02})
    rec = to_recording(run_experiment(truth, "identification", duration_s, seed=0, rate_hz=1000.0))
    return ShoulderFamily(load_model("nominal")), rec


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


def _predict_s(model, rec, mode: str, n: int = 3) -> float:
    t0 = time.perf_counter()
    for _ in range(n):
        model.predict(rec, mode)
    return (time.perf_counter() - t0) / n


def _cpu_s() -> float:
    """CPU seconds of this process and its finished children (the diagnosis's worker pools)."""
    t = os.times()
    return t.user + t.system + t.children_user + t.children_system


def measure(name: str, model, rec, target_s: float, verbose: bool = False) -> dict:
    load_before = os.getloadavg()
    mode = default_mode(model, rec)
    model.predict(rec, mode)  # warm caches and compiled kernels (not timed)
    predict_s = _predict_s(model, rec, mode)
    t0 = time.perf_counter()
    fit_effects(model, rec, mode, scorer=Scorer(model, rec, mode))
    baseline_fit_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    c0 = _cpu_s()
    say = (lambda m: print(f"  [{time.perf_counter() - t0:6.2f} s] {m}", flush=True)) if verbose else None
    d = diagnose(model, rec, mode, fit_base=True, progress=say)
    el = time.perf_counter() - t0
    cpu = _cpu_s() - c0
    predict_after_s = _predict_s(model, rec, mode)
    evals = d.base.nfev + sum(c.fit.nfev for c in d.candidates if c.fit)
    out = {"duration_s": float(rec.t[-1] - rec.t[0]), "samples": len(rec), "mode": mode, "diagnose_s": el,
           "target_s": target_s, "meets_target": el <= target_s, "verdict": d.verdict,
           "candidates": len(d.candidates), "evaluations": evals, "anchor_predict_s": predict_s,
           "anchor_baseline_fit_s": baseline_fit_s, "ratio_to_predict": el / predict_s,
           "ratio_to_baseline_fit": el / baseline_fit_s, "diagnose_cpu_s": cpu,
           "anchor_predict_after_s": predict_after_s, "load_average_before": load_before,
           "load_average_after": os.getloadavg(), "workers": workers()}
    print(f"{name}: {out['duration_s']:.0f} s of data -> diagnose {el:.2f} s (target {target_s:g} s) {d.verdict}; "
          f"one prediction {1e3 * predict_s:.1f} ms ({el / predict_s:.0f}x; after {1e3 * predict_after_s:.1f} ms), "
          f"baseline fit {baseline_fit_s:.2f} s ({el / baseline_fit_s:.1f}x), {evals} evaluations, "
          f"{cpu:.1f} CPU s over {workers()} workers; load {load_before[0]:.1f} -> {out['load_average_after'][0]:.1f}",
          flush=True)
    return out


def main(argv: list[str]) -> int:
    verbose = "--verbose" in argv
    name = argv[argv.index("--out") + 1] if "--out" in argv else "analysis_speed.json"
    out = {"cpu_count": os.cpu_count(), "python": platform.python_version(),
           "load_average": os.getloadavg(), "workers": workers(), "cases": {}}
    out["cases"]["shoulder_60s"] = measure("shoulder", *shoulder_case(60.0), target_s=10.0, verbose=verbose)
    out["cases"]["single_axis_80s"] = measure("single axis", *single_axis_case(80.0), target_s=5.0, verbose=verbose)
    out["load_average_end"] = os.getloadavg()
    res_dir = ROOT / "benchmarks" / "results"
    res_dir.mkdir(parents=True, exist_ok=True)
    (res_dir / Path(name).name).write_text(json.dumps(out, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
