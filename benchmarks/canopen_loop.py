"""CANopen loop benchmark: the ``canopen`` backend at 1 kHz through python-can's virtual bus.

One process: the simulated CiA 402 drive pair (:class:`shoulder_ros.sim.cia402_drive.SimulatedDrivePair`,
nominal plant) on a ``virtual`` channel, the backend (:class:`CanopenBackend`, its SYNC thread at
``--rate-hz``), the driver (:class:`DriverCore`) and the joint controller (a multisine experiment,
so commands change every cycle) run on each reading as it is pushed (what ``motor_driver`` with
``write_on_command`` and ``joint_controller`` do, without DDS). A third bus on the channel records
every frame with its send time (python-can's virtual bus stamps frames at send).

Measured over ``--seconds`` after ``--warmup-s``:

- ``sync_rate_hz``, SYNC interval p50/p99/max and ``jitter_*`` (|interval - period|), from the
  SYNC frames' send times;
- ``reading_rate_hz`` and ``readings_per_sync``: samples delivered (all four TPDOs of one SYNC in);
- ``latency_command_to_measurement_*``: from the driver's write of a set-point (it goes out with the
  next SYNC, n) to the arrival at the callback of the sample that follows SYNC n, the first
  measurement that reflects it (``commands_unmeasured``: that sample never came, merged or lost);
- ``latency_sync_to_reading_*``: a SYNC's send time to its sample's arrival (bus -> drive -> plant
  step -> 4 TPDOs -> master -> delivery thread);
- ``process_cpu_ms_per_sync``: the process's CPU per cycle (everything above shares one GIL: when it
  exceeds the period the SYNC rate drops below ``--rate-hz``, the schedule skipping grid points);
- anchor, measured in the same run: ``anchor_round_trip_*``, a raw python-can virtual-bus round trip
  (one bus sends a frame every period, a second bus's Notifier answers each, the first receives the
  answer), the floor of one bus exchange between two threads in this process.

Bus load of a real 1 Mbit/s CAN (``bus_load``): two drives at ``--rate-hz``, per cycle SYNC (0 data
bytes), 2 RPDO1 (4 bytes), 2 TPDO1 (4 bytes), 2 TPDO2 (8 bytes), plus the heartbeats (1 byte, every
10 ms): classical CAN, 11-bit identifiers, 47 + 8 n bits per frame (SOF, arbitration, control, data,
CRC, delimiters, ACK, EOF, intermission) plus worst-case bit stuffing floor((34 + 8 n - 1) / 4)
(Davis, Burns, Bril, Lukkien 2007, "Controller Area Network (CAN) schedulability analysis").

Run: ``python benchmarks/canopen_loop.py [--seconds 20]``; writes benchmarks/results/canopen_loop.json.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import threading
import time
import uuid

import numpy as np

__all__ = ["frame_bits", "bus_load", "main"]


def frame_bits(data_bytes: int, worst_case_stuffing: bool = True) -> int:
    """Bit times of one classical CAN frame with an 11-bit identifier and ``data_bytes`` of data."""
    n = int(data_bytes)
    if not 0 <= n <= 8:
        raise ValueError("a classical CAN frame carries 0-8 data bytes")
    stuff = (34 + 8 * n - 1) // 4 if worst_case_stuffing else 0
    return 47 + 8 * n + stuff


#: (name, data bytes, frames per cycle) for two drives
CYCLE_FRAMES = (("SYNC", 0, 1), ("RPDO1 controlword+target torque", 4, 2), ("TPDO1 statusword+torque actual", 4, 2),
                ("TPDO2 position+velocity actual", 8, 2))


def bus_load(rate_hz: float = 1000.0, bitrate: float = 1e6, heartbeat_period_s: float = 0.01, drives: int = 2) -> dict:
    """The share of a CAN bus the cycle takes (worst-case stuffing and without)."""
    out = {"rate_hz": rate_hz, "bitrate_bit_s": bitrate, "frames": []}
    for stuffing in (True, False):
        bits = 0.0
        for name, n, k in CYCLE_FRAMES:
            k = 1 if name == "SYNC" else drives * k // 2
            bits += k * frame_bits(n, stuffing) * rate_hz
            if stuffing:
                out["frames"].append({"frame": name, "data_bytes": n, "per_cycle": k,
                                      "bits_worst_case": frame_bits(n, True), "bits_no_stuffing": frame_bits(n, False)})
        hb = drives * frame_bits(1, stuffing) / heartbeat_period_s
        key = "worst_case" if stuffing else "no_stuffing"
        out[f"bits_per_s_{key}"] = bits + hb
        out[f"load_{key}"] = (bits + hb) / bitrate
        out[f"cycle_bits_{key}"] = bits / rate_hz
    out["heartbeat_period_s"] = heartbeat_period_s
    out["fits"] = out["load_worst_case"] < 1.0
    out["cycle_time_us_worst_case"] = out["cycle_bits_worst_case"] / bitrate * 1e6
    return out


def _pct(x, q):
    return float(np.percentile(np.asarray(x, dtype=float), q)) if len(x) else float("nan")


def _stats(x, scale=1e3, prefix=""):
    x = np.asarray(x, dtype=float) * scale
    return {f"{prefix}p50_ms": _pct(x, 50), f"{prefix}p99_ms": _pct(x, 99), f"{prefix}max_ms": float(x.max()) if len(x) else float("nan"),
            f"{prefix}mean_ms": float(x.mean()) if len(x) else float("nan"), f"{prefix}n": int(len(x))}


def anchor_round_trip(n: int, period_s: float) -> dict:
    """A raw python-can virtual-bus round trip: send, a Notifier on a second bus answers, receive."""
    import can

    ch = f"anchor-{uuid.uuid4().hex[:8]}"
    a = can.Bus(interface="virtual", channel=ch)
    b = can.Bus(interface="virtual", channel=ch)

    def answer(msg):
        b.send(can.Message(arbitration_id=msg.arbitration_id + 1, data=msg.data, is_extended_id=False))
    notifier = can.Notifier(b, [answer])
    rtt = []
    try:
        next_t = time.monotonic()
        for i in range(n):
            delay = next_t - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            next_t += period_s
            t0 = time.perf_counter()
            a.send(can.Message(arbitration_id=0x100, data=i.to_bytes(4, "little"), is_extended_id=False))
            while True:
                m = a.recv(1.0)
                if m is None or (m.arbitration_id == 0x101 and int.from_bytes(m.data, "little") == i):
                    break
            if m is not None:
                rtt.append(time.perf_counter() - t0)
    finally:
        notifier.stop()
        a.shutdown()
        b.shutdown()
    return _stats(rtt, prefix="anchor_round_trip_")


def run_loop(seconds: float, warmup_s: float, rate_hz: float, seed: int = 1) -> dict:
    import can

    from shoulder_ros.control.canopen_backend import CanopenBackend, CanopenSettings
    from shoulder_ros.control.closed_loop import feedback_from_estimate
    from shoulder_ros.control.driver import DriverCore, DriverSettings
    from shoulder_ros.control.experiments import make_experiment
    from shoulder_ros.control.joint_loop import JointControlLoop
    from shoulder_ros.control.joint_pd import JointPDController
    from shoulder_ros.model import load_model
    from shoulder_ros.sim.cia402_drive import SimulatedDrivePair

    period = 1.0 / rate_hz
    ch = f"bench-{uuid.uuid4().hex[:8]}"
    offset = time.time() - time.monotonic()
    sniff = can.Bus(interface="virtual", channel=ch)
    syncs: list[float] = []  # monotonic send times of every SYNC, in order (index = SYNC number)

    def on_frame(m):
        if m.arbitration_id == 0x80:
            syncs.append(m.timestamp - offset)
    sniff_notifier = can.Notifier(sniff, [on_frame])
    cfg = load_model("nominal")
    pair = SimulatedDrivePair(ch, model="nominal", dt_s=period, seed=seed).start()
    # the benchmark measures, it does not trip: fault timeouts far beyond any stall of the run
    backend = CanopenBackend(CanopenSettings(
        interface="virtual", channel=ch, sync_period_s=period, torque_constant_nm_per_a=cfg.robot.motor.torque_constant_nm_per_a,
        driver_counts_per_rev=cfg.robot.sensors.motor_counts_per_rev, heartbeat_timeout_s=30.0, pdo_timeout_s=30.0,
        sync_timeout_s=30.0, boot_timeout_s=10.0, sdo_timeout_s=5.0))
    backend.configure()
    core = DriverCore(cfg.robot, backend, DriverSettings(use_link_encoders=False))
    total = warmup_s + seconds + 1.0
    ctrl = JointControlLoop(JointPDController(cfg.robot), excitation=make_experiment("multisine", total, seed),
                            excitation_delay_s=0.0)
    arrivals: dict[int, float] = {}
    writes: list[tuple[float, int]] = []
    lock = threading.Lock()
    origin = {}

    def on_reading(r):
        t_arr = time.monotonic()
        with lock:
            arrivals[r.stamp_ns] = t_arr
            t = r.stamp_ns * 1e-9
            ctrl.on_state(t, feedback_from_estimate(core.estimate(r)))
            out = ctrl.update(t)
            if out is not None:
                core.command(t, out.motor_torque_nm)
            core.write(t)
            t_w = time.monotonic()
            writes.append((t_w, backend.sync_count))  # the SYNC not yet sent: the earliest that carries it
    backend.set_reading_callback(on_reading)
    origin["ns"] = backend._origin_ns
    t_start = time.monotonic()
    time.sleep(warmup_s)
    t0 = time.monotonic()
    c0 = time.process_time()
    n_sync0 = len(syncs)
    time.sleep(seconds)
    t1 = time.monotonic()
    c1 = time.process_time()
    n_sync1 = len(syncs)
    status = backend.status()
    state = backend.state
    backend.close()
    pair.close()
    sniff_notifier.stop()
    sniff.shutdown()

    period_ns = round(period * 1e9)
    o = backend._origin_ns
    s = np.array(syncs)
    win = (s >= t0) & (s < t1)
    intervals = np.diff(s[win])
    # readings in the window: arrival per SYNC index k (stamp = origin + (k + 1) period)
    reads = {(ns - o) // period_ns - 1: t for ns, t in arrivals.items() if t0 <= t < t1}
    lat_cmd, unmeasured = [], 0
    for t_w, n in writes:
        if not t0 <= t_w < t1:
            continue
        t_r = reads.get(n)
        if t_r is None:
            unmeasured += 1
        else:
            lat_cmd.append(t_r - t_w)
    lat_sync = [t - s[k] for k, t in reads.items() if 0 <= k < len(s)]
    out = {"seconds": t1 - t0, "warmup_s": warmup_s, "rate_hz": rate_hz, "backend_state_at_end": state,
           "sync_rate_hz": (n_sync1 - n_sync0) / (t1 - t0), "syncs": int(n_sync1 - n_sync0),
           "reading_rate_hz": len(reads) / (t1 - t0), "readings_per_sync": len(reads) / max(1, n_sync1 - n_sync0),
           "commands": len([1 for t_w, _ in writes if t0 <= t_w < t1]), "commands_unmeasured": unmeasured,
           "late_syncs_beyond_timeout": int(status.get("canopen_late_syncs", 0)),
           # CPU of the whole process (master, both drives and the plant, controller, the recording bus)
           "process_cpu_ms_per_sync": (c1 - c0) * 1e3 / max(1, n_sync1 - n_sync0),
           "process_cpu_share": (c1 - c0) / (t1 - t0),
           "tpdo_missed": {k: v for k, v in status.items() if k.endswith("tpdo_missed")}}
    out.update(_stats(intervals, prefix="sync_interval_"))
    out.update(_stats(np.abs(intervals - period), prefix="jitter_"))
    out["sync_intervals_over_2_periods"] = int(np.sum(intervals > 2 * period))
    out.update(_stats(lat_cmd, prefix="latency_command_to_measurement_"))
    out.update(_stats(lat_sync, prefix="latency_sync_to_reading_"))
    out["run_s"] = time.monotonic() - t_start
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--warmup-s", type=float, default=2.0)
    ap.add_argument("--rate-hz", type=float, default=1000.0)
    ap.add_argument("--anchor-n", type=int, default=5000)
    ap.add_argument("--realtime-priority", type=int, default=50,
                    help="a second run under SCHED_FIFO at this priority (every thread, as ros_loop's); 0 = none")
    ap.add_argument("--out", default=os.path.join(os.path.dirname(__file__), "results", "canopen_loop.json"))
    args = ap.parse_args(argv)
    import can
    import canopen

    from shoulder_ros.nodes.realtime import set_process_fifo_priority

    runs = {}
    modes = [("default_scheduling", 0)] + ([(f"sched_fifo_{args.realtime_priority}", args.realtime_priority)]
                                           if args.realtime_priority else [])
    for name, prio in modes:
        sched = "SCHED_OTHER"
        if prio:
            try:
                sched = set_process_fifo_priority(prio)
            except PermissionError as exc:
                print(f"{name}: {exc}; skipped", file=sys.stderr)
                continue
        load0 = os.getloadavg()
        anchor = anchor_round_trip(args.anchor_n, 1.0 / args.rate_hz)
        loop = run_loop(args.seconds, args.warmup_s, args.rate_hz)
        anchor_after = anchor_round_trip(args.anchor_n, 1.0 / args.rate_hz)
        load1 = os.getloadavg()
        runs[name] = {"scheduling": sched, "loop": loop, "anchor_before": anchor, "anchor_after": anchor_after,
                      "latency_command_to_measurement_p50_over_anchor_p50":
                          loop["latency_command_to_measurement_p50_ms"] / anchor["anchor_round_trip_p50_ms"],
                      "loadavg_start": load0, "loadavg_end": load1}
        print(f"[{name}] SYNC {loop['sync_rate_hz']:.1f} Hz, interval p50 {loop['sync_interval_p50_ms']:.3f} p99 "
              f"{loop['sync_interval_p99_ms']:.3f} max {loop['sync_interval_max_ms']:.2f} ms; jitter p99 "
              f"{loop['jitter_p99_ms']:.3f} ms; readings {loop['readings_per_sync']:.3f}/SYNC; process CPU "
              f"{loop['process_cpu_ms_per_sync']:.3f} ms/SYNC ({loop['process_cpu_share']:.2f} cores)")
        print(f"[{name}] command -> measurement p50 {loop['latency_command_to_measurement_p50_ms']:.3f} p99 "
              f"{loop['latency_command_to_measurement_p99_ms']:.3f} ms ({loop['commands_unmeasured']} of "
              f"{loop['commands']} unmeasured); SYNC -> reading p50 {loop['latency_sync_to_reading_p50_ms']:.3f} ms; "
              f"anchor round trip p50 {anchor['anchor_round_trip_p50_ms']:.3f} / "
              f"{anchor_after['anchor_round_trip_p50_ms']:.3f} ms (before/after); loadavg {load0[0]:.1f} -> {load1[0]:.1f}")
    res = {"runs": runs, "bus_load_1mbit": bus_load(args.rate_hz, 1e6), "bus_load_500kbit": bus_load(args.rate_hz, 5e5),
           "host": {"python": sys.version.split()[0], "python_can": can.__version__, "canopen": canopen.__version__,
                    "machine": platform.machine(), "cpus": os.cpu_count()},
           "command": "python benchmarks/canopen_loop.py " + " ".join(argv if argv is not None else sys.argv[1:])}
    os.makedirs(os.path.dirname(args.out), exist_ok=True)
    with open(args.out, "w") as fh:
        json.dump(res, fh, indent=2)
    bl = res["bus_load_1mbit"]
    print(f"bus load at 1 Mbit/s: {bl['load_worst_case'] * 100:.1f} % worst-case stuffing "
          f"({bl['load_no_stuffing'] * 100:.1f} % without), fits: {bl['fits']}; at 500 kbit/s "
          f"{res['bus_load_500kbit']['load_worst_case'] * 100:.1f} %; wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
