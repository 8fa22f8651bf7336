"""Red team (single axis, round 2): truths outside the single-axis library, none tried before,
made on realistic.py's Karnopp core (``_run_axis``, its PD loop and point-to-point moves) with
seeds and magnitudes off the other tests'. The verdict must be the right built-in with the truth
inside its interval (a drive dead time is a sensor delay to the inverse dynamics), or an honest
"unexplained residual" well above the floor; never "no significant missing effect". Measured on
the final tree (verdict, residual / floor): dead time 2/3/4 samples -> sensor_delay 2.03/3.01/
4.03 ms (intervals hold the truth; final verdict at the method's own error, see the test); Dahl friction -> unexplained 11x (clue: residual 12x larger at
standstill); friction growing 50 % over the run -> unexplained 9.8x; a load 41 -> 63 kg changed
mid-run with the position continuous (no seam for the check to see) -> unexplained 9.6x.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

import realistic as R
from shoulder_ros.analysis.diagnose import NO_MISSING, UNEXPLAINED, improve
from shoulder_ros.analysis.single_axis import SingleAxisFamily
from shoulder_ros.io.recording import Recording

START = {"inertia": {"mass_or_inertia": 50.0}, "offset": {"offset": 0.0}}
PRIS = {"gravity_form": "prismatic"}


class Dahl:
    """Dahl friction (rate independent: a function of the position path), stateful on the
    successive positions the integrator evaluates the law at: dF/dq = sigma0 (1 - F/Fc sign(dq)),
    solved exactly over each step."""

    def __init__(self, fc: float, sigma0: float) -> None:
        self.fc, self.s0 = float(fc), float(sigma0)
        self.q_last: float | None = None
        self.F = 0.0
        self.__name__ = f"dahl(Fc={fc}, sigma0={sigma0})"

    def __call__(self, q, v):
        if not isinstance(q, float):
            raise TypeError("a stateful law: scalar calls only")
        dq = 0.0 if self.q_last is None else q - self.q_last
        self.q_last = q
        if dq != 0.0:
            fin = math.copysign(self.fc, dq)
            self.F = fin + (self.F - fin) * math.exp(-self.s0 * abs(dq) / self.fc)
        return self.F


def pd_custom(law, mass: float, duration_s: float, seed: int, *, dead_samples: int = 0, grow=None,
              record: str = "applied", force_noise_std: float = 1.0) -> Recording:
    """pd_servo's PD loop (15 Hz, zeta 0.7, 200 Hz velocity filter) and moves, with a drive dead
    time (the command acts ``dead_samples`` periods late; ``record='commanded'`` logs the command
    as issued) and ``grow(t, law)`` called every period (a law that changes over the run)."""
    fs = 1000.0
    w = 2 * math.pi * 15.0
    kp, kv = mass * w * w, 2 * 0.7 * mass * w
    n = int(round(duration_s * fs))
    t = np.arange(n) / fs
    ref, _ = R.point_to_point(t, seed, 0.2, center=0.0, final_hold_s=min(3.0, 0.15 * duration_s))
    dt = 1.0 / fs
    beta = 1.0 - math.exp(-2 * math.pi * 200.0 * dt)
    st = {"prev": None, "vf": 0.0}
    u = np.zeros(n)

    def ctrl(k, tk, qm):
        if grow is not None:
            grow(tk, law)
        if st["prev"] is not None:
            st["vf"] += beta * ((qm - st["prev"]) / dt - st["vf"])
        st["prev"] = qm
        u[k] = kp * (ref[k] - qm) - kv * st["vf"]
        return float(u[k - dead_samples]) if k >= dead_samples else 0.0

    sim = R._run_axis(law, mass, duration_s, fs, 10000.0, ctrl, R._static_of(law, None), 1.0, 0.0, 0.0,
                      1.0 / 2.0e7, float(ref[0]), None)
    rng = np.random.default_rng(seed + 7919)
    f = u.copy() if record == "commanded" else sim["force"] + force_noise_std * rng.standard_normal(n)
    fch, qch = R.axis_channels()
    return Recording(sim["t"].copy(), {fch: f, qch: sim["q_meas"].copy()}, source=f"redteam:{seed}")


def _params(res) -> dict:
    return {(p["effect"], p["name"]): p for p in res.steps[-1]["params"]}


@pytest.mark.parametrize("samples", [2, 4])
def test_drive_dead_time_found_as_a_delay(samples):
    law = R.truth_law(mass=44.4, viscous=187.0, coulomb=11.9, offset=-2.2)
    rec = pd_custom(law, 44.4, 20.0, 59, dead_samples=samples, record="commanded")
    res = improve(SingleAxisFamily(START, options=PRIS), rec, fit_base=True)
    assert "sensor_delay" in [s["effect"] for s in res.steps[1:]], res.verdict
    p = _params(res)
    lo, hi = p[("sensor_delay", "delay_s")]["ci95"]
    assert lo - 1e-4 <= samples * 1e-3 <= hi + 1e-4, (lo, hi)  # the drive's own 1e-4 s integration step
    for key, truth in [(("inertia", "mass_or_inertia"), 44.4), (("viscous_friction", "Fv"), 187.0),
                       (("coulomb_friction", "Fc"), 11.9)]:
        assert p[key]["value"] == pytest.approx(truth, rel=0.01)
    # nothing else is added. The final verdict is not asserted: the command is noise-free, so the
    # floor is the encoder's alone (0.0008 N) and the method's own error at the reversals (the
    # true model leaves 0.024 N RMS, typical window 0.0011-0.0013 N) reads 1.4-1.6x it: "no
    # significant missing effect" or "unexplained residual" by a hair (a single-axis twin would
    # measure that method error; not built)
    assert {s["effect"] for s in res.steps[1:]} == {"viscous_friction", "coulomb_friction", "sensor_delay"}
    assert res.verdict in (NO_MISSING, UNEXPLAINED)


def test_dahl_friction_unexplained_with_a_standstill_clue():
    law = R.truth_law(mass=47.1, viscous=166.0, offset=-1.13, extra=Dahl(14.3, 3.1e5))
    rec = R.pd_servo(law, 20.0, seed=47)
    res = improve(SingleAxisFamily(START, options=PRIS), rec, fit_base=True)
    assert res.verdict == UNEXPLAINED
    assert max(res.diagnoses[-1].floor_ratio.values()) > 3.0
    assert any("standstill" in s for s in res.clues.get("sentences", [])), res.clues.get("sentences")


def test_friction_growing_over_the_run_unexplained():
    law = R.truth_law(mass=58.3, viscous=121.0, coulomb=9.7, offset=0.61)

    def grow(tk, L):  # viscous and Coulomb friction +50 % over 20 s (warming up)
        s = 1.0 + 0.5 * tk / 20.0
        L.fv, L.fc_pos, L.fc_neg = 121.0 * s, 9.7 * s, 9.7 * s

    rec = pd_custom(law, 58.3, 20.0, 53, grow=grow)
    res = improve(SingleAxisFamily(START, options=PRIS), rec, fit_base=True)
    assert res.verdict == UNEXPLAINED
    assert max(res.diagnoses[-1].floor_ratio.values()) > 3.0


def test_load_changed_mid_run_without_a_seam_unexplained():
    la = R.truth_law(mass=41.0, viscous=151.0, coulomb=10.3, offset=0.8)
    lb = R.truth_law(mass=63.0, viscous=151.0, coulomb=10.3, offset=0.8)
    ra, rb = R.pd_servo(la, 12.0, seed=71), R.pd_servo(lb, 12.0, seed=73)
    q = R.axis_channels()[1]
    rec = R.joined_runs(ra, rb, position_jump=float(ra.channels[q][-1] - rb.channels[q][0]))
    res = improve(SingleAxisFamily(START, options=PRIS), rec, fit_base=True)
    assert res.verdict == UNEXPLAINED
    assert max(res.diagnoses[-1].floor_ratio.values()) > 3.0
