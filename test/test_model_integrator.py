"""The fixed-step integrator against a tight-tolerance reference (issue: within 1e-5 rad over 1 s)."""
from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from shoulder_ros.model import Plant, load_model
from shoulder_ros.model import layout as L
from shoulder_ros.model.potential import potential_gradient_nm


def rich_input(t: np.ndarray, bias_nm=(0.0, 0.0), seed: int = 3) -> np.ndarray:
    """Random-phase multisine 2-40 Hz on both motors plus a gravity-balancing bias (N m)."""
    rng = np.random.default_rng(seed)
    f = np.linspace(2.0, 40.0, 25)
    tau = np.zeros((len(t), 2))
    for j in range(2):
        ph = rng.uniform(0, 2 * np.pi, len(f))
        tau[:, j] = (0.5 / np.sqrt(len(f))) * np.sin(2 * np.pi * f[None, :] * t[:, None] + ph).sum(1) + bias_nm[j]
    return tau


def reference(plant: Plant, t: np.ndarray, tau: np.ndarray, x0: np.ndarray) -> np.ndarray:
    """DOP853 at rtol 1e-10 over each held-input sample interval (the same zero-order hold)."""
    U = plant.input_rows(tau)
    x = x0.copy()
    out = np.empty((len(t), len(x0)))
    dt = t[1] - t[0]
    for k in range(len(t)):
        out[k] = x
        u = U[k]
        sol = solve_ivp(lambda _t, s: plant.derivative(s, u[:2], True), (0.0, dt), x, method="DOP853",
                        rtol=1e-10, atol=1e-12)
        x = sol.y[:, -1]
    return out


@pytest.mark.parametrize("model", ["full", "nominal"])
def test_fixed_step_matches_tight_reference(model):
    cfg = load_model(model)
    cfg = cfg.with_effects({k: v for k, v in cfg.effects.items() if k != "sensor_delay"})
    plant = Plant(cfg)
    t = np.arange(0.0, 1.0, 1e-3)
    p0, y0 = 0.0, 0.0  # gravity balanced by the spring; yaw neutral (s_p = 0)
    gp, gy = potential_gradient_nm(p0, y0, cfg.robot, initial_tension_n=cfg.effects.get(
        "spring_initial_tension", {}).get("initial_tension_n", 0.0))
    tau = rich_input(t, ((gp + gy) / 18.0, (gp - gy) / 18.0))  # holds the start posture on average
    x0 = plant.rest_state(p0, y0)
    res = plant.simulate(t, tau, x0, store_states=True)
    pitch, yaw = res.signals["shoulder_pitch/position"], res.signals["shoulder_yaw/position"]
    assert np.max(np.abs(pitch)) < np.radians(60) and np.max(np.abs(yaw)) < np.radians(60)  # no stop contact
    assert np.ptp(pitch) > 0.05  # the input really moves the link
    ref = reference(plant, t, tau, x0)
    ip = L.X_PITCH if plant.flexible else L.R_PITCH
    iy = L.X_YAW if plant.flexible else L.R_YAW
    err = max(np.max(np.abs(ref[:, ip] - pitch)), np.max(np.abs(ref[:, iy] - yaw)))
    assert err < 1e-5, err


def test_lawson_step_in_voltage_saturation_matches_fine_classical_rk4():
    """A 4 V bus keeps the PI loops saturated most of the time: the Lawson step (exact current
    loop per regime, classical RK4 fallback on a regime change) at the default 200 us sub-step
    against classical RK4 at 2 us on the same right-hand side (DOP853 crawls through the kinks).

    The conditional-integration anti-windup makes the right-hand side discontinuous, so every
    fixed-step method converges at first order here (classical RK4 at 25 us is 1.6e-5 rad off
    after 0.3 s): the bound is 2e-4 rad, not the 1e-5 rad of smooth operation.
    """
    full = load_model("full")
    eff = {k: v for k, v in full.effects.items() if k != "sensor_delay"}
    eff["motor_electrical"] = dict(eff["motor_electrical"], bus_voltage_v=4.0)
    cfg = full.with_effects(eff)
    t = np.arange(0.0, 0.3, 1e-3)
    tau = rich_input(t) * 4.0
    fast = Plant(cfg)
    assert fast.max_substep_s >= 1.5e-4  # the current loop no longer limits the step
    x0 = fast.rest_state(0.0, 0.0, 3.0, 2.0)
    res = fast.simulate(t, tau, x0)
    sat = np.mean(np.abs(res.signals["motor_right/voltage"]) >= 4.0 - 1e-9)
    assert 0.3 < sat < 0.95  # both regimes visited
    # classical RK4 (no Lawson: the current loop is stable for RK4 at this tiny step)
    fine = Plant(cfg, max_substep_s=2e-6)
    fine._lawson = lambda h: fine._no_el  # noqa: SLF001 - force the plain RK4 branch
    ref = fine.simulate(t, tau, x0)
    for ch in ("shoulder_pitch/position", "shoulder_yaw/position"):
        assert np.max(np.abs(ref.signals[ch] - res.signals[ch])) < 2e-4
    i_ref = ref.signals["motor_right/current"]
    assert np.max(np.abs(i_ref - res.signals["motor_right/current"])) < 0.02 * np.max(np.abs(i_ref))
