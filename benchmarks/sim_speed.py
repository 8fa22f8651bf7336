"""Simulated seconds per wall second: nominal and full model vs a plain solve_ivp (Radau) baseline.

60 s of a random-phase multisine torque input at 1 kHz (held per sample). The baseline integrates
the same compiled right-hand side (one call per evaluation from Python) with
scipy.integrate.solve_ivp(method="Radau", rtol=1e-6, atol=1e-9) over the first BASELINE_S seconds
only (it runs near real time; the ratio uses real-time factors, so the window length cancels).
Writes benchmarks/results/sim_speed.json. Run: python benchmarks/sim_speed.py
"""
from __future__ import annotations

import json
import os
import platform
import sys
import time

import numpy as np
from scipy.integrate import solve_ivp

from shoulder_ros.model import Plant, load_model

DURATION_S = 60.0
BASELINE_S = 2.0
RATE_HZ = 1000.0


def multisine(t: np.ndarray, seed: int = 1) -> np.ndarray:
    rng = np.random.default_rng(seed)
    f = np.linspace(0.2, 20.0, 30)
    tau = np.zeros((len(t), 2))
    for j in range(2):
        ph = rng.uniform(0, 2 * np.pi, len(f))
        tau[:, j] = 0.06 * np.sin(2 * np.pi * f[None, :] * t[:, None] + ph).sum(1) / np.sqrt(len(f)) * 3
    return tau


def realtime_factor(model: str, t: np.ndarray, tau: np.ndarray, repeats: int = 5) -> tuple[float, float, Plant]:
    """(wall-clock, CPU-time) real-time factors, best of ``repeats`` runs.

    This VM is shared: the CPU-time figure is what the simulation costs when it has a core to
    itself, the wall-clock one what it got.
    """
    cfg = load_model(model)
    plant = Plant(cfg)
    x0 = plant.rest_state(0.0, 0.0)
    t0 = time.perf_counter()
    plant.simulate(t[:100], tau[:100], x0)  # compile or load the cache
    first = time.perf_counter() - t0
    wall = cpu = np.inf
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        plant.simulate(t, tau, x0)
        wall = min(wall, time.perf_counter() - t0)
        cpu = min(cpu, time.process_time() - c0)
    dur = len(t) / RATE_HZ
    print(f"{model:8s}: {dur:.0f} s simulated in {wall:.3f} s wall ({cpu:.3f} s CPU) -> {dur / wall:8.1f}x real "
          f"time ({dur / cpu:.1f}x by CPU time); sub-step {plant.max_substep_s * 1e6:.0f} us; first call "
          f"(compile/cache load) {first:.1f} s", flush=True)
    return dur / wall, dur / cpu, plant


def baseline_factor(plant: Plant, t: np.ndarray, tau: np.ndarray) -> float:
    n = int(BASELINE_S * RATE_HZ)
    U = plant.input_rows(tau[:n])
    dt = 1.0 / RATE_HZ

    def f(tt, x):
        k = min(int(tt / dt), n - 1)
        return plant.derivative(x, U[k, :2], True)

    x0 = plant.rest_state(0.0, 0.0)
    t0 = time.perf_counter()
    sol = solve_ivp(f, (0.0, n * dt), x0, method="Radau", rtol=1e-6, atol=1e-9, t_eval=t[:n])
    wall = time.perf_counter() - t0
    print(f"baseline: solve_ivp Radau on the full model, {BASELINE_S:.0f} s simulated in {wall:.2f} s -> "
          f"{BASELINE_S / wall:.3f}x real time ({sol.nfev} evaluations, status {sol.status})", flush=True)
    return BASELINE_S / wall


def main() -> int:
    t = np.arange(0.0, DURATION_S, 1.0 / RATE_HZ)
    tau = multisine(t)
    load_before = os.getloadavg()[0]
    nominal, nominal_cpu, _ = realtime_factor("nominal", t, tau)
    full, full_cpu, plant_full = realtime_factor("full", t, tau)
    base = baseline_factor(plant_full, t, tau)
    out = {
        "full_realtime_factor": full,
        "nominal_realtime_factor": nominal,
        "baseline_realtime_factor": base,
        "speedup_vs_baseline": full / base,
        "full_realtime_factor_cpu": full_cpu,
        "nominal_realtime_factor_cpu": nominal_cpu,
        "load_average_1min": load_before,
        "input": f"{DURATION_S:.0f} s random-phase multisine at {RATE_HZ:.0f} Hz",
        "baseline_window_s": BASELINE_S,
        "machine": f"{platform.machine()} {os.cpu_count()} cores, Python {platform.python_version()}",
        "targets": {"full_min": 150, "full_aim": 500, "nominal_min": 2000, "speedup_min": 200},
    }
    print(f"speed-up of the compiled full model over the baseline: {full / base:.0f}x", flush=True)
    os.makedirs(os.path.join(os.path.dirname(__file__), "results"), exist_ok=True)
    path = os.path.join(os.path.dirname(__file__), "results", "sim_speed.json")
    with open(path, "w", encoding="utf-8") as fh:
        json.dump(out, fh, indent=2)
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
