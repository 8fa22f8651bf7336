"""The streaming path of the simulator node (``PlantStream``, ``SensorModel.sample_outputs``) gives
the results of the per-call path (``Plant.step``, ``Plant.signals``, ``SensorModel.sample``) bit
for bit: states, true signals and measurements, nominal and full models, amplifiers enabled and
disabled, sensor noise on and off, with a measurement delay, with a user torque effect, and
through ``PlantSim._advance`` itself."""
from __future__ import annotations

import math

import numpy as np
import pytest

from shoulder_ros.model import Plant, SensorModel, load_model
from shoulder_ros.model import layout as L
from shoulder_ros.model.plant import PlantStream

from effect_helpers import write_pitch_brake

DT = 1e-3
N = 300


def torque_schedule(n: int = N, dt: float = DT) -> np.ndarray:
    """Motor torques (N m, n x 2): a two-tone multisine with short +-3 N m pulses (which drive the
    full model's current loop into voltage saturation) and a stretch of exact zeros."""
    t = np.arange(n) * dt
    tau = np.column_stack([0.3 * np.sin(2 * np.pi * 7 * t) + 0.2 * np.sin(2 * np.pi * 23 * t + 1.0),
                           -0.25 * np.sin(2 * np.pi * 5 * t + 0.4) + 0.15 * np.sin(2 * np.pi * 31 * t)])
    for k0, a in ((40, 3.0), (120, -3.0), (200, 2.5)):
        tau[k0:k0 + 4, 0] += a
        tau[k0 + 4:k0 + 8, 0] -= a  # a reversal: a set-point step of up to 2 I_max
        tau[k0 + 2:k0 + 6, 1] -= a
    tau[250:260] = 0.0
    return tau


def enabled_schedule(mode: str, n: int = N) -> np.ndarray:
    if mode == "on":
        return np.ones(n, dtype=bool)
    if mode == "off":
        return np.zeros(n, dtype=bool)
    en = np.ones(n, dtype=bool)  # "toggle": off at the start, and twice in between
    en[:15] = False
    en[90:130] = False
    en[220:223] = False
    return en


def make_sensors(cfg, seed: int, noise: bool, link: bool) -> SensorModel:
    """Sensors with noise on (position and current) or off, with or without link encoders."""
    sensors = SensorModel(cfg, seed=seed)
    sensors.position_noise_rad = 2e-4 if noise else 0.0
    sensors.current_noise_a = 0.02 if noise else 0.0
    sensors.link_encoders = link
    return sensors


def run_old(cfg, x0, tau, en, noise, seed=0, link=True):
    """The per-call path, as plant_sim ran it before the streaming path."""
    plant, sensors = Plant(cfg), make_sensors(cfg, seed, noise, link)
    x, t = x0.copy(), 0.0
    X, S, M = [], [], []
    for k in range(len(tau)):
        x = plant.step(x, motor_torque_nm=tau[k], dt_s=DT, enabled=bool(en[k]), t_s=t)
        t += DT
        s = plant.signals(x, tau[k], bool(en[k]))
        m = sensors.sample(t, s)
        X.append(x)
        S.append(s)
        M.append(m)
    return X, S, M, sensors.channels


def run_new(cfg, x0, tau, en, noise, seed=0, link=True):
    """The streaming path, as plant_sim runs it now."""
    plant, sensors = Plant(cfg), make_sensors(cfg, seed, noise, link)
    stream = plant.stream(DT)
    x, t = x0.copy(), 0.0
    X, Y, M = [], [], []
    for k in range(len(tau)):
        tr, tl = float(tau[k, 0]), float(tau[k, 1])
        x = stream.step(x, tr, tl, bool(en[k]), t)
        t += DT
        y = stream.outputs(x, tr, tl, bool(en[k])).tolist()
        X.append(x)
        Y.append(y)
        M.append(sensors.sample_outputs(t, y))
    return X, Y, M


def assert_identical(old, new):
    X0, S0, M0, channels = old
    X1, Y1, M1 = new
    assert np.array_equal(np.array(X0), np.array(X1))
    assert all(list(s) == list(L.OUTPUT_NAMES) for s in S0)
    assert np.array_equal(np.array([list(s.values()) for s in S0]), np.array(Y1))
    assert [PlantStream.as_signals(y) for y in Y1] == S0
    # measurements: same values, same types (int counts, float currents), in channel order
    assert [[m[c] for c in channels] for m in M0] == M1
    assert [[type(m[c]) for c in channels] for m in M0] == [[type(v) for v in m] for m in M1]
    assert np.array_equal(np.array([[m[c] for c in channels] for m in M0], dtype=float),
                          np.array(M1, dtype=float))


@pytest.mark.parametrize("model", ["nominal", "full"])
@pytest.mark.parametrize("enabled", ["on", "off", "toggle"])
@pytest.mark.parametrize("noise", [False, True])
def test_stream_is_bit_identical_to_step_signals_sample(model, enabled, noise):
    cfg = load_model(model)
    x0 = Plant(cfg).rest_state(0.2, -0.1, 0.5, -0.3)
    tau, en = torque_schedule(), enabled_schedule(enabled)
    old = run_old(cfg, x0, tau, en, noise)
    new = run_new(cfg, x0, tau, en, noise)
    assert_identical(old, new)
    assert not np.array_equal(old[0][0], old[0][-1])  # the plant moved
    if model == "full":
        assert "sensor_delay" in cfg.effects and SensorModel(cfg).delay_s == 0.001
        if enabled == "on":  # steps starting in voltage saturation (the integrator's redo) were run
            P = Plant(cfg).P
            X = np.array([x0] + old[0][:-1])  # the state at the start of each step
            i_ref = np.clip(tau / P[L.KT], -P[L.IMAX], P[L.IMAX])
            u_free = P[L.KPI] * (i_ref - X[:, L.X_I_FLEX:L.X_I_FLEX + 2]) + P[L.KII] * X[:, L.X_Z_FLEX:L.X_Z_FLEX + 2]
            assert np.max(np.abs(u_free)) > P[L.VBUS]


def test_stream_without_link_encoders():
    cfg = load_model("full")
    x0 = Plant(cfg).rest_state(0.0, 0.0)
    tau, en = torque_schedule(), enabled_schedule("toggle")
    old, new = run_old(cfg, x0, tau, en, True, link=False), run_new(cfg, x0, tau, en, True, link=False)
    assert len(old[3]) == 4 and all(len(m) == 4 for m in new[2])
    assert_identical(old, new)


@pytest.mark.parametrize("delay_s", [0.0025, 0.003])
def test_sensor_delay_through_the_stream(delay_s):
    """sensor_delay: the same measurements through both paths, and they are the true signals of
    ``delay_s`` earlier (linear interpolation between samples, the first value held before)."""
    cfg = load_model("full")
    cfg = cfg.with_effects({**cfg.effects, "sensor_delay": {"delay_s": delay_s}})
    assert SensorModel(cfg).delay_s == delay_s
    x0 = Plant(cfg).rest_state(0.1, 0.2, 1.0, -0.5)
    tau, en = torque_schedule(), enabled_schedule("on")
    for noise in (False, True):
        assert_identical(run_old(cfg, x0, tau, en, noise), run_new(cfg, x0, tau, en, noise))
    _, Y, M = run_new(cfg, x0, tau, en, False)
    Y = np.array(Y)
    i_true = Y[:, L.Y_IR]  # the true current at sample k (time (k + 1) dt)
    i_meas = np.array([m[4] for m in M])
    d = delay_s / DT  # the delay in samples
    lo = int(math.floor(d + 1e-9))
    f = d - lo
    k = np.arange(lo + 1, N)
    expected = (1 - f) * i_true[k - lo] + f * i_true[k - lo - 1]
    scale = np.max(np.abs(i_true))
    assert scale > 1.0
    np.testing.assert_allclose(i_meas[k], expected, rtol=0, atol=1e-9 * scale)
    assert np.all(i_meas[:lo + 1] == i_true[0])  # before the first sample: held
    # position counts: the delayed true position, quantised
    res = 2 * np.pi / cfg.robot.sensors.motor_counts_per_rev
    pos = (1 - f) * Y[k - lo, L.Y_MR] + f * Y[k - lo - 1, L.Y_MR]
    counts = np.array([m[0] for m in M])[k]
    assert np.all(np.abs(counts - pos / res) <= 0.5 + 1e-6)
    # and not the undelayed signal
    assert np.max(np.abs(i_meas[k] - i_true[k])) > 100 * 1e-9 * scale


def test_stream_with_a_user_torque_effect(tmp_path):
    """A user effect's generalised torque (time and signal dependent) enters as in Plant.step."""
    write_pitch_brake(tmp_path / "brake.py", '(-values["damping_nm_s"] * signals["shoulder_pitch/velocity"], '
                      '0.05 * math.sin(40.0 * t_s), 0.01 * signals["motor_right/effort"], 0.0)')
    (tmp_path / "m.yaml").write_text("user_effects: [brake.py]\neffects:\n  rotor_inertia: {}\n"
                                     "  joint_limits: {}\n  pitch_brake: {damping_nm_s: 5.0}\n")
    cfg = load_model(str(tmp_path / "m.yaml"))
    assert Plant(cfg)._torque_effects
    x0 = Plant(cfg).rest_state(0.0, 0.0, 1.0, 0.5)
    tau, en = torque_schedule(), enabled_schedule("toggle")
    assert_identical(run_old(cfg, x0, tau, en, True), run_new(cfg, x0, tau, en, True))


def test_stream_caches_the_substeps_of_its_dt():
    for model in ("nominal", "full"):
        plant = Plant(load_model(model))
        s = plant.stream(DT)
        assert s.nsub == plant._nsub(DT) and s.dt_s == DT
        assert np.array_equal(s._el, plant._lawson(DT / s.nsub))
    with pytest.raises(ValueError):
        Plant(load_model("nominal")).stream(0.0)


# ---------------------------------------------------------------- the node ------------------------
@pytest.mark.ros
@pytest.mark.parametrize("model", ["nominal", "full"])
def test_plant_sim_advance_matches_the_per_call_path(ros_context, model):
    """PlantSim._advance (steps, catch-up steps, set-point and enable changes): the published
    encoder values, the true-state message, ``signals`` and the state are those of the old path."""
    from shoulder_ros.nodes.plant_sim import PlantSim

    node = PlantSim(context=ros_context, parameter_overrides={"model": model, "seed": 3,
                                                              "stamp_clock": "wall"})
    try:
        cfg = node.cfg
        plant, sensors = Plant(cfg), SensorModel(cfg, seed=3)
        x, t = node.x.copy(), 0.0
        assert node.signals == plant.signals(x, (0.0, 0.0), False)
        rng = np.random.default_rng(1)
        every = node.params["true_state_every"]
        steps = 0
        published_true = 0
        for j in range(250):
            if j % 17 == 0:
                node.enabled = bool(j % 3)
            node.current_a = rng.normal(0.0, 4.0, 2)
            n = 1 if j % 11 else 1 + j % 3
            node._advance(n)
            tau = node.kt * node.current_a
            for _ in range(n):
                x = plant.step(x, motor_torque_nm=tau, dt_s=node.dt_s, enabled=node.enabled, t_s=t)
                t += node.dt_s
            steps += n
            s = plant.signals(x, tau, node.enabled)
            m = sensors.sample(t, s)
            assert np.array_equal(node.x, x) and node.sim_time_s == t and node.steps == steps
            assert node.signals == s
            e = node._enc
            if node._link:
                assert list(e.position) == [m[c] for c in ("motor_right/counts", "motor_left/counts",
                                                            "shoulder_pitch/counts", "shoulder_yaw/counts")]
                assert list(e.effort)[:2] == [m["motor_right/current_a"], m["motor_left/current_a"]]
                assert all(math.isnan(v) for v in list(e.effort)[2:])
            else:
                assert list(e.position) == [m["motor_right/counts"], m["motor_left/counts"]]
                assert list(e.effort) == [m["motor_right/current_a"], m["motor_left/current_a"]]
            if steps % every < n:
                published_true += 1
                assert list(node._true.name) == list(s)
                assert list(node._true.position) == list(s.values())
        assert published_true >= 20
        (status,) = node._diagnostics()
        vals = {kv.key: kv.value for kv in status.values}
        assert float(vals["pitch_deg"]) == pytest.approx(math.degrees(s["shoulder_pitch/position"]), rel=1e-5)
    finally:
        node.destroy_node()
