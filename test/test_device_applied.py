"""The device's own report of what it applied (``plant_sim/applied``, ``SimulatedDevice.applied``)
is the input the integrator used, and the bag reader prefers it to the driver's record.

The check is an independent re-simulation: the reported torques, held per step from their stamps,
go through :meth:`Plant.simulate` (the batch path of the model, not the device's
``PlantStream.step``) and :meth:`Plant.signals`, and a fresh :class:`SensorModel` of the same seed
measures the result at the device's sample times: the counts must be the device's counts and the
currents its currents (to 1e-12 A). The set-point stream makes the case the driver's record cannot
settle: two different writes between two steps (the driver answering twice before the device's
next sample), so the same replay with the driver's last set-point per stamp must *not* reproduce
the measurements. Then bags built from the node's own published messages check what
``recording_from_bag`` and the data check make of them, with and without the device's topic.
"""
from __future__ import annotations

import time

import numpy as np
import pytest

from shoulder_ros.model import Plant, SensorModel, load_model
from shoulder_ros.model import layout as L
from shoulder_ros.sim.device import SimulatedDevice

DT = 1e-3
MOTORS = ("motor_right", "motor_left")


def replay(cfg, seed: int, torque_per_step: np.ndarray, sample_after: list[int], sample_t: list[float],
           x0: np.ndarray) -> np.ndarray:
    """Measurements (rows: counts ..., currents ...) of ``cfg`` driven by ``torque_per_step``
    (steps x 2, N m, held per step), sampled after the steps ``sample_after`` (1-based step counts)
    at simulated times ``sample_t`` (s): batch simulation, outputs of the state after step k under
    step k's torque (as the device samples), a fresh sensor model of ``seed``."""
    plant = Plant(cfg)
    n = len(torque_per_step)
    res = plant.simulate(np.arange(n) * DT, torque_per_step, x0, store_states=True)
    sensors = SensorModel(cfg, seed=seed)
    rows = []
    for k, t in zip(sample_after, sample_t):
        sig = plant.signals(res.states[k], torque_per_step[k - 1])
        rows.append(sensors.sample_outputs(t, [sig[name] for name in L.OUTPUT_NAMES]))
    return np.array(rows, dtype=float)


def expand(reports) -> np.ndarray:
    """Per-step torques (N m) from device reports (each: stamp, steps, torques)."""
    return np.array([r.torque_nm for r in reports for _ in range(r.steps)], dtype=float)


def last_per_stamp(writes, stamps_ns: list[int], default: tuple[float, float]) -> np.ndarray:
    """The driver's record read as before (the last write stamped with each step's start time,
    held when a step's start carries none)."""
    by_stamp: dict[int, tuple[float, float]] = {}
    for s, tau in writes:
        by_stamp[s] = tau
    out, held = [], default
    for s in stamps_ns:
        held = by_stamp.get(s, held)
        out.append(held)
    return np.array(out, dtype=float)


def _electrical_yaml(tmp_path) -> str:
    path = tmp_path / "electrical.yaml"
    path.write_text("model: shoulder\nname: nominal_electrical\neffects:\n  rotor_inertia: {}\n"
                    "  joint_limits: {}\n  motor_electrical: {}\n", encoding="utf-8")
    return str(path)


@pytest.mark.parametrize("model", ["nominal", "electrical"])
def test_device_reports_the_setpoint_each_step_used(tmp_path, model):
    """SimulatedDevice driven directly: 1-3 different writes between advances of 1-3 steps (the
    last write before an advance is the one held), a disabled stretch on the ideal amplifier."""
    cfg = load_model(_electrical_yaml(tmp_path) if model == "electrical" else "nominal")
    seed = 3
    dev = SimulatedDevice(cfg, DT, seed=seed, origin_s=1.8e9 + 0.123456789)
    x0 = dev.x.copy()
    rng = np.random.default_rng(11)
    writes: list[tuple[int, tuple[float, float]]] = []  # (device time at the write = the driver's stamp, N m)
    measured, after, t_sample, reports, starts = [], [], [], [], []
    for period in range(600):
        enabled = not (model == "nominal" and 200 <= period < 260)
        for _ in range(int(rng.integers(1, 4))):
            cur = rng.uniform(-1.5, 1.5, 2)
            dev.set_setpoint(cur, enabled)
            writes.append((dev.device_time_ns, tuple(dev.kt * cur) if enabled else (0.0, 0.0)))
        n = int(rng.choice([1, 1, 1, 2, 3]))
        t_start = dev.device_time_ns
        dev.advance(n)
        got = dev.take_applied()
        assert len(got) == 1 and got[0] is dev.applied and got[0].steps == n and got[0].stamp_ns == t_start
        assert got[0].torque_nm == ((dev.kt * dev.current_a[0], dev.kt * dev.current_a[1]) if enabled else (0.0, 0.0))
        reports += got
        starts += [t_start]
        measured.append(dev.sample_raw())
        after.append(dev.steps)
        t_sample.append(dev.sim_time_s)
    measured = np.array(measured, dtype=float)
    assert dev.take_applied() == []
    tau = expand(reports)
    assert len(tau) == dev.steps
    out = replay(cfg, seed, tau, after, t_sample, x0)
    nc = 2 + 2 * dev.link_encoders
    np.testing.assert_array_equal(out[:, :nc], measured[:, :nc])  # counts
    np.testing.assert_allclose(out[:, nc:], measured[:, nc:], rtol=0, atol=1e-12)  # currents (A)
    # the driver's record: every write between two advances carries the same stamp (the device
    # time of the sample before them). Held from its stamp, the last of them is the input of every
    # step of the next advance (this device holds the last write until it steps); the first is not
    step_starts = [s + round(i * DT * 1e9) for s, r in zip(starts, reports) for i in range(r.steps)]
    np.testing.assert_array_equal(last_per_stamp(writes, step_starts, (0.0, 0.0)), tau)
    first: dict[int, tuple[float, float]] = {}
    for s, t in writes:
        first.setdefault(s, t)
    wrong = np.array([first.get(s, tuple(tau[i])) for i, s in enumerate(step_starts)], dtype=float)
    assert np.any(wrong != tau)
    out_wrong = replay(cfg, seed, wrong, after, t_sample, x0)
    assert np.max(np.abs(out_wrong - measured)) > 1e-6  # the replay tells the inputs apart


# ------------------------------------------------------------------------------------------ node
def _capture(pub, store: list) -> None:
    """Replace ``pub.publish`` by a copy into ``store`` (stamp ns, position, effort): every message
    the node published, none lost to a transport."""
    def publish(msg) -> None:
        store.append((msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec,
                      list(msg.position), list(msg.effort)))
    pub.publish = publish


@pytest.mark.ros
def test_plant_sim_publishes_what_it_applied(ros_context, tmp_path):
    """The plant_sim node (``sync: command``), fed two different set-points right after most
    samples (the driver answering twice before the device's next sample) and one after the others,
    its loop ticking once per period: every ``plant_sim/applied`` message, held from its stamp, is
    the input that reproduces every ``hw/encoders`` sample; the driver's last set-point per stamp
    does not; the bag reader takes the device's report, and without it the first set-point per
    stamp (the plant's sync: command rule), flagged by the data check."""
    from sensor_msgs.msg import JointState

    from shoulder_ros.nodes.plant_sim import PlantSim

    seed = 4
    plant = PlantSim(context=ros_context, parameter_overrides={"model": "nominal", "seed": seed})
    try:
        enc, app = [], []
        _capture(plant.pub_enc, enc)
        _capture(plant.pub_applied, app)
        plant.pub_true.publish = lambda msg: None
        x0 = plant.device.x.copy()
        sample_t: list[float] = []
        sample_after: list[int] = []
        steps_seen = 0

        def note_samples() -> None:
            nonlocal steps_seen
            while len(sample_t) < len(enc):  # every sample published since the last call
                sample_t.append(plant.device.sim_time_s)
                sample_after.append(plant.device.steps)
            steps_seen = plant.device.steps

        rng = np.random.default_rng(5)
        writes: list[tuple[int, tuple[float, float]]] = []  # (driver's stamp ns, torque N m)
        msg = JointState(name=list(MOTORS))
        t_next = time.monotonic()
        for period in range(400):
            t_next += DT
            while time.monotonic() < t_next:
                time.sleep(0.0002)
            plant._tick(0.0, 1)
            note_samples()
            for _ in range(2 if rng.random() < 0.7 else 1):
                cur = rng.uniform(-1.0, 1.0, 2)
                if plant.device.steps:  # the driver stamps with the device time of its latest sample
                    writes.append((plant.device.device_time_ns, (plant.kt * cur[0], plant.kt * cur[1])))
                msg.effort = [float(cur[0]), float(cur[1])]
                plant._on_setpoint(msg)
                note_samples()
        assert len(sample_t) == len(enc) and plant.device.steps > 300, (plant.device.steps, plant.stepper.stats())
        st = plant.stepper
        assert st.command_steps > 0 and st.latched > 0, st.stats()  # steps run on arrival, writes latched

        # every report stamped with the start of its steps: contiguous, covering every step
        stamps = [s for s, _p, _e in app]
        assert stamps[0] == plant.device.origin_ns
        assert set(stamps) <= {plant.device.origin_ns, *(s for s, _p, _e in enc)}
        n_steps = np.diff(np.append(np.array(stamps, dtype=np.int64), plant.device.device_time_ns))
        k_steps = np.rint(n_steps / (DT * 1e9)).astype(int)
        assert np.all(k_steps >= 1) and k_steps.sum() == plant.device.steps
        tau = np.repeat(np.array([e for _s, _p, e in app], dtype=float), k_steps, axis=0)
        # counts (motors, then link encoders when fitted), then the motor currents (A)
        measured = np.array([p + e[:2] for _s, p, e in enc], dtype=float)
        nc = len(enc[0][1])
        out = replay(plant.cfg, seed, tau, sample_after, sample_t, x0)
        np.testing.assert_array_equal(out[:, :nc], measured[:, :nc])
        np.testing.assert_allclose(out[:, nc:], measured[:, nc:], rtol=0, atol=1e-12)

        # the driver's record read as before (the last set-point per stamp) is not what the plant used
        step_starts = [s + round(i * DT * 1e9) for s, k in zip(stamps, k_steps) for i in range(k)]
        naive = last_per_stamp(writes, step_starts, tuple(tau[0]))
        assert np.any(naive != tau)
        out_naive = replay(plant.cfg, seed, naive, sample_after, sample_t, x0)
        assert np.max(np.abs(out_naive - measured)) > 1e-6

        _check_bags(tmp_path, enc, app, writes, tau, step_starts, k_steps)
    finally:
        plant.destroy_node()


def _write_bag(path, enc, app, writes, link: bool, sync: str | None) -> None:
    from shoulder_ros.io.bag_io import BagWriter, _typestore

    ts = _typestore()
    with BagWriter(path) as w:
        for s, p, e in enc:  # joint_states stand-in: raw counts as positions, currents as efforts
            w.write_joint_state("joint_states", s, list(MOTORS), p[:2], None, e[:2], stamp_ns=s)
        for s, tau in writes:
            w.write_joint_state("motor_driver/applied", s, list(MOTORS), None, None, tau, stamp_ns=s)
        for s, _p, e in app if link else ():
            w.write_joint_state("plant_sim/applied", s, list(MOTORS), None, None, e, stamp_ns=s)
        if sync is not None:
            T = ts.types
            kv = [T["diagnostic_msgs/msg/KeyValue"](k, v) for k, v in
                  (("sync", sync), ("sync_latched_setpoints", "1"), ("gaps", ""))]
            st = T["diagnostic_msgs/msg/DiagnosticStatus"](0, "plant_sim: plant", "ok", "", kv)
            hdr = T["std_msgs/msg/Header"](T["builtin_interfaces/msg/Time"](0, 0), "")
            arr = T["diagnostic_msgs/msg/DiagnosticArray"](hdr, [st])
            w.add_topic("diagnostics", "diagnostic_msgs/msg/DiagnosticArray")
            w.write_raw("diagnostics", enc[-1][0], ts.serialize_cdr(arr, "diagnostic_msgs/msg/DiagnosticArray"))


def _first_last(writes) -> tuple[dict[int, tuple], dict[int, tuple], int]:
    """The driver's first and last set-point per stamp, and the stamps carrying different ones."""
    first: dict[int, tuple] = {}
    last: dict[int, tuple] = {}
    values: dict[int, set] = {}
    for s, t in writes:
        first.setdefault(s, t)
        last[s] = t
        values.setdefault(s, set()).add(t)
    return first, last, sum(1 for v in values.values() if len(v) > 1)


def _check_bags(tmp_path, enc, app, writes, tau, step_starts, k_steps) -> None:
    from shoulder_ros.analysis.data_check import check_recording
    from shoulder_ros.io.bag_io import recording_from_bag

    first, last, amb = _first_last(writes)
    assert amb > 0
    step_of = {s: i for i, s in enumerate(step_starts)}
    # with the device's report: the input channels are what each step used
    _write_bag(tmp_path / "with_device", enc, app, writes, True, "command")
    rec = recording_from_bag(tmp_path / "with_device")
    assert rec.input_topic == "plant_sim/applied"
    grid_ns = rec.meta["t0_ns"] + np.rint(rec.t * 1e9).astype(np.int64)
    on = [i for i, g in enumerate(grid_ns) if int(g) in step_of]
    assert len(on) > 0.9 * len(grid_ns)
    for j, m in enumerate(MOTORS):
        u = rec.channels[f"motor_driver/applied/{m}/effort"]
        np.testing.assert_array_equal(u[on], tau[[step_of[int(grid_ns[i])] for i in on], j])
    inp = rec.meta["input"]
    assert inp["ambiguous_stamps"] == amb
    # the reader's agreement figures against the same count done here from the writes
    rep = [(s, tuple(e)) for s, _p, e in app if s in first]
    assert inp["driver_stamped"] == len(rep)
    assert inp["driver_match_first"] == pytest.approx(np.mean([first[s] == e for s, e in rep]), abs=1e-12)
    assert inp["driver_match_last"] == pytest.approx(np.mean([last[s] == e for s, e in rep]), abs=1e-12)
    res = check_recording(rec)
    msgs = [f.message for f in res.findings if f.code == "input"]
    assert msgs and msgs[0].startswith("model input: plant_sim/applied"), msgs
    assert not [f for f in res.findings if f.code == "input_ambiguous"]

    assert inp["lost_reports"] == 0
    # reports the bag lost: located by the samples they should follow, their rows cut
    drop = {40, 41, 150}
    _write_bag(tmp_path / "lost", enc, [a for i, a in enumerate(app) if i not in drop], writes, True, "command")
    recl = recording_from_bag(tmp_path / "lost")
    assert recl.meta["input"]["lost_reports"] == len(drop)
    lost_spans = [sp for sp in recl.meta["bad_spans"] if "report(s) lost" in sp[2]]
    assert len(lost_spans) == 2, lost_spans
    resl = check_recording(recl)
    g_ns = recl.meta["t0_ns"] + np.rint(recl.t * 1e9).astype(np.int64)
    covered = np.zeros(len(g_ns), dtype=bool)  # the rows whose input a lost report held
    for i in drop:
        covered |= (g_ns >= app[i][0]) & (g_ns < app[i][0] + k_steps[i] * round(DT * 1e9))
    in_lost = np.zeros(len(g_ns), dtype=bool)
    for a, b, _r in lost_spans:
        in_lost |= (recl.t > a) & (recl.t < b)
    np.testing.assert_array_equal(in_lost, covered)  # exactly those rows
    assert np.all(resl.cut_rows[covered])
    # the device's report alone (no driver record in the bag): the same input
    _write_bag(tmp_path / "device_only", enc, app, [], True, None)
    rec1 = recording_from_bag(tmp_path / "device_only")
    assert rec1.input_topic == "plant_sim/applied" and "motor_driver/applied" not in rec1.meta["counts"]
    np.testing.assert_array_equal(rec1.t, rec.t)
    for m in MOTORS:
        np.testing.assert_array_equal(rec1.channels[f"motor_driver/applied/{m}/effort"],
                                      rec.channels[f"motor_driver/applied/{m}/effort"])

    # without it: the driver's first set-point per stamp (the plant's sync: command), the ambiguity flagged
    for sync, rule in (("command", first), ("clock", last), (None, last)):
        name = f"driver_only_{sync}"
        _write_bag(tmp_path / name, enc, app, writes, False, sync)
        rec2 = recording_from_bag(tmp_path / name)
        inp2 = rec2.meta["input"]
        assert rec2.input_topic == "motor_driver/applied" and inp2["device_sync"] == sync, inp2
        assert inp2["rule"].startswith("first" if rule is first else "last"), inp2
        grid2 = rec2.meta["t0_ns"] + np.rint(rec2.t * 1e9).astype(np.int64)
        hits = [i for i, g in enumerate(grid2) if int(g) in rule]
        assert len(hits) > 0.5 * len(grid2)
        for j, m in enumerate(MOTORS):
            u2 = rec2.channels[f"motor_driver/applied/{m}/effort"]
            np.testing.assert_array_equal(u2[hits], [rule[int(grid2[i])][j] for i in hits])
        assert inp2["ambiguous_stamps"] == amb
        res2 = check_recording(rec2)
        warn = [f for f in res2.findings if f.code == "input_ambiguous"]
        assert warn and warn[0].severity == "warning" and warn[0].count == amb, [f.message for f in res2.findings]
