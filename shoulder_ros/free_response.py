"""The paper's two unpowered free responses (Sec. 4, Figs. 7-8) checked against the equilibria.

From rest at (0 deg, 0 deg) and (0 deg, 20 deg), drives off, 5 s; where each settles is compared
with the drives-off equilibrium analysis (:mod:`shoulder_ros.model.equilibrium`) and with the
paper's stated outcomes (an upright stop; (65 deg, 25 deg)).
"""
from __future__ import annotations

import json
import math
import os
import sys
import time
from dataclasses import asdict, dataclass

import numpy as np

from .model import Plant, load_model
from .model.equilibrium import find_equilibria

__all__ = ["FreeResponse", "run_free_responses"]

PAPER_OUTCOMES = {(0.0, 0.0): "upright posture (pitch at the upper stop)", (0.0, 20.0): "(65 deg, 25 deg)"}


@dataclass
class FreeResponse:
    start_deg: tuple[float, float]
    end_deg: tuple[float, float]
    settle_time_s: float  # last time either angle was more than 0.5 deg from its final value
    nearest_equilibrium_deg: tuple[float, float]
    equilibrium_kind: str
    distance_to_equilibrium_deg: float
    paper_outcome: str


def _settle_time(t, p, y, tol_deg=0.5):
    off = (np.abs(p - p[-1]) > tol_deg) | (np.abs(y - y[-1]) > tol_deg)
    return float(t[np.nonzero(off)[0][-1]]) if np.any(off) else 0.0


def run_free_responses(model: str = "full", duration_s: float = 5.0, out_dir: str = "out/free_response",
                       plot: bool = True) -> dict:
    """Simulate both free responses, write plots + JSON into ``out_dir``, print a summary."""
    cfg = load_model(model)
    plant = Plant(cfg)
    eqs = find_equilibria(cfg)
    t = np.arange(0.0, duration_s, 1e-3)
    results = []
    traces = {}
    for start in ((0.0, 0.0), (0.0, 20.0)):
        t0 = time.perf_counter()
        res = plant.simulate(t, np.zeros((len(t), 2)), plant.rest_state(*map(math.radians, start)), enabled=False)
        wall = time.perf_counter() - t0
        p = np.degrees(res.signals["shoulder_pitch/position"])
        y = np.degrees(res.signals["shoulder_yaw/position"])
        end = np.array([p[-1], y[-1]])
        dists = [np.hypot(*(end - [e.pitch_deg, e.yaw_deg])) for e in eqs]
        k = int(np.argmin(dists))
        fr = FreeResponse(start, (float(end[0]), float(end[1])), _settle_time(t, p, y),
                          (eqs[k].pitch_deg, eqs[k].yaw_deg), eqs[k].kind, float(dists[k]), PAPER_OUTCOMES[start])
        results.append(fr)
        traces[start] = (p, y)
        print(f"free response from ({start[0]:.0f}, {start[1]:.0f}) deg: ends at ({end[0]:.2f}, {end[1]:.2f}) deg "
              f"after {fr.settle_time_s:.2f} s; nearest equilibrium ({eqs[k].pitch_deg:.2f}, {eqs[k].yaw_deg:.2f}) "
              f"deg [{eqs[k].kind}, {fr.distance_to_equilibrium_deg:.3f} deg away]; paper: {fr.paper_outcome} "
              f"(simulated {duration_s:.0f} s in {wall:.2f} s)", file=sys.stderr)
    os.makedirs(out_dir, exist_ok=True)
    summary = {
        "model": cfg.name,
        "equilibria": [{"pitch_deg": e.pitch_deg, "yaw_deg": e.yaw_deg, "kind": e.kind, "contact": list(e.contact)}
                       for e in eqs],
        "free_responses": [asdict(r) for r in results],
    }
    with open(os.path.join(out_dir, "free_response.json"), "w", encoding="utf-8") as fh:
        json.dump(summary, fh, indent=2)
    if plot:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        for i, (start, (p, y)) in enumerate(traces.items()):
            fig, ax = plt.subplots(figsize=(6.4, 3.6))
            ax.plot(t, p, label="pitch")
            ax.plot(t, y, label="yaw")
            ax.axhline(65, color="k", lw=0.6, ls=":")
            ax.axhline(-65, color="k", lw=0.6, ls=":")
            ax.set_xlabel("time [s]")
            ax.set_ylabel("angle [deg]")
            ax.set_title(f"Free response from ({start[0]:.0f}, {start[1]:.0f}) deg, drives off "
                         f"(cf. paper Fig. {7 + i})")
            ax.legend(loc="best")
            ax.grid(alpha=0.3)
            fig.tight_layout()
            path = os.path.join(out_dir, f"free_response_{int(start[0])}_{int(start[1])}.png")
            fig.savefig(path, dpi=110)
            plt.close(fig)
            print(f"plot: {path}", file=sys.stderr)
    return summary
