"""Virtual experiments: the joint controller, the motor driver and the plant run offline (faster
than real time, 1 kHz) through the sensor model, and the result is written as a rosbag2 in the
format of a real recording (DESIGN.md section 5, step 1).

Per control tick k (period dt = 1 ms):

1. the joint controller (:class:`shoulder_ros.control.joint_pd.JointPDController`, PD + gravity and
   ideal-spring compensation, motor-encoder feedback) computes motor torques from the
   ``joint_states`` published at tick k-1 (one sample of controller latency, as on the robot) and
   the excitation target at t_k;
2. the driver clips them to +-K_t I_max (the *applied* torque, what the plant gets, recorded on
   ``motor_driver/applied``);
3. the true signals at (x_k, applied_k) go through :class:`shoulder_ros.model.SensorModel`
   (encoder counts -> rad, current noise, latency); the driver publishes ``joint_states``: positions
   from the counts, velocities by a first-order-filtered backward difference (cut-off
   ``VELOCITY_FILTER_HZ``), motor effort = K_t x measured current, link effort NaN;
4. the plant steps x_k -> x_{k+1} under the held applied torque.

Experiments (:data:`EXPERIMENTS`, excitations from :mod:`shoulder_ros.control.excitation`, every
target within +-50 deg): ``multisine`` (pitch and yaw interleaved lines), ``chirp_pitch``,
``chirp_yaw``, ``sweep_pitch`` / ``sweep_yaw`` (slow sweeps with reversals), ``high_torque`` (fast
minimum-jerk moves), ``large_pitch`` (+-45 deg pitch excursions), and ``identification`` (default:
all of them concatenated, each getting a fixed share of the duration).

Usage::

    python -m shoulder_ros.analysis.virtual_experiment --model TRUTH.yaml [--experiment NAME]
        --duration S --seed N --out BAG [--storage sqlite3|mcap]
"""
from __future__ import annotations

import argparse
import math
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

from shoulder_ros.analysis.family import Recording
from shoulder_ros.control.excitation import Excitation, make_excitation
from shoulder_ros.control.joint_pd import JointFeedback, JointPDController
from shoulder_ros.model import ModelConfig, Plant, SensorModel, load_model

__all__ = ["EXPERIMENTS", "ExperimentData", "build_trajectory", "run_experiment", "to_recording",
           "write_bag", "record_main", "main", "VELOCITY_FILTER_HZ"]

JOINTS = ("shoulder_pitch", "shoulder_yaw", "motor_right", "motor_left")
MOTORS = ("motor_right", "motor_left")
VELOCITY_FILTER_HZ = 100.0
MAX_TARGET_RAD = math.radians(50.0)
D = math.radians


def _segments(name: str, duration_s: float, seed: int) -> list[Excitation]:
    """Excitation segments of a named experiment filling ``duration_s``."""
    T = float(duration_s)
    one = {
        "multisine": lambda d: make_excitation("multisine", amplitude_rad=D(12), duration_s=d, axis="both",
                                               f_min_hz=0.2, f_max_hz=4.0, seed=seed, fade_s=min(1.0, d / 8)),
        "chirp_pitch": lambda d: make_excitation("chirp", amplitude_rad=D(8), duration_s=d, axis="pitch",
                                                 f_min_hz=0.2, f_max_hz=5.0, fade_s=min(1.0, d / 8)),
        "chirp_yaw": lambda d: make_excitation("chirp", amplitude_rad=D(8), duration_s=d, axis="yaw",
                                               f_min_hz=0.2, f_max_hz=5.0, fade_s=min(1.0, d / 8)),
        "sweep_pitch": lambda d: make_excitation("sweep", amplitude_rad=D(30), duration_s=d, axis="pitch",
                                                 frequency_hz=max(0.1, 2.0 / d), sharpness=0.95,
                                                 fade_s=min(1.0, d / 8)),
        "sweep_yaw": lambda d: make_excitation("sweep", amplitude_rad=D(30), duration_s=d, axis="yaw",
                                               frequency_hz=max(0.1, 2.0 / d), sharpness=0.95,
                                               fade_s=min(1.0, d / 8)),
        "high_torque": lambda d: make_excitation("high_torque", amplitude_rad=D(20), duration_s=d, axis="both",
                                                 move_s=0.25, hold_s=0.3),
        "large_pitch": lambda d: make_excitation("pitch_excursion", amplitude_rad=D(45), duration_s=d,
                                                 axis="pitch", hold_fraction=0.25),
    }
    if name in one:
        return [one[name](T)]
    if name == "identification":
        share = {"multisine": 0.25, "chirp_pitch": 0.1, "chirp_yaw": 0.1, "sweep_pitch": 0.1,
                 "sweep_yaw": 0.1, "high_torque": 0.15, "large_pitch": 0.2}
        return [one[k](T * f) for k, f in share.items()]
    raise ValueError(f"unknown experiment {name!r}; known: {sorted(EXPERIMENTS)}")


EXPERIMENTS = ("identification", "multisine", "chirp_pitch", "chirp_yaw", "sweep_pitch", "sweep_yaw",
               "high_torque", "large_pitch")


def build_trajectory(name: str, t: np.ndarray, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Target (position, velocity) (N x 2, [pitch, yaw], rad, rad/s) of experiment ``name`` on ``t``."""
    dur = float(t[-1] - t[0]) + (float(t[1] - t[0]) if len(t) > 1 else 0.0)
    pos = np.zeros((len(t), 2))
    vel = np.zeros((len(t), 2))
    t0 = float(t[0])
    for seg in _segments(name, dur, seed):
        seg.check_limits(MAX_TARGET_RAD + 1e-9)
        m = (t >= t0) & (t < t0 + seg.duration_s)
        if m.any():
            p, v = seg(t[m] - t0)
            pos[m], vel[m] = p, v
        t0 += seg.duration_s
    if np.max(np.abs(pos)) > MAX_TARGET_RAD + 1e-9:
        raise ValueError("experiment target beyond +-50 deg")
    return pos, vel


@dataclass
class ExperimentData:
    """Everything one virtual experiment produced (arrays of length N, SI units)."""

    t: np.ndarray
    target_pos: np.ndarray  # (N, 2) pitch, yaw (rad)
    target_vel: np.ndarray
    command: np.ndarray  # (N, 2) controller motor torques (N m)
    applied: np.ndarray  # (N, 2) after the driver's limit (N m)
    position: np.ndarray  # (N, 4) JOINTS order (rad), from counts
    velocity: np.ndarray  # (N, 4) filtered differences (rad/s)
    effort: np.ndarray  # (N, 4) motors K_t x measured current, links NaN (N m)
    truth: dict
    model_name: str
    experiment: str
    seed: int


def run_experiment(cfg: ModelConfig | str, experiment: str = "identification", duration_s: float = 60.0,
                   seed: int = 0, rate_hz: float = 1000.0,
                   progress: Callable[[str], None] | None = None) -> ExperimentData:
    """Run controller + driver + plant + sensors in closed loop (see the module docstring)."""
    cfg = load_model(cfg) if isinstance(cfg, str) else cfg
    dt = 1.0 / rate_hz
    n = int(round(duration_s * rate_hz))
    t = np.arange(n) * dt
    tgt_p, tgt_v = build_trajectory(experiment, t, seed)
    plant = Plant(cfg)
    sensor = SensorModel(cfg, seed)
    robot = cfg.robot
    ctrl = JointPDController(robot, compensate_spring_tension=False, compensate_payload=False)
    kt = robot.motor.torque_constant_nm_per_a
    tau_max = kt * robot.motor.current_limit_a
    x = plant.rest_state(0.0, 0.0)
    names = [c for c in sensor.channels]
    count_ch = {"shoulder_pitch": "shoulder_pitch/counts", "shoulder_yaw": "shoulder_yaw/counts",
                "motor_right": "motor_right/counts", "motor_left": "motor_left/counts"}
    alpha = 1.0 - math.exp(-2 * math.pi * VELOCITY_FILTER_HZ * dt)
    pos = np.zeros((n, 4))
    vel = np.zeros((n, 4))
    eff = np.full((n, 4), np.nan)
    cmd = np.zeros((n, 2))
    app = np.zeros((n, 2))
    prev_pos = None
    v_f = np.zeros(4)
    last_report = time.perf_counter()
    for k in range(n):
        if k == 0:
            fb_pos = np.array([0.0, 0.0, 0.0, 0.0])
            fb_vel = np.zeros(4)
        else:
            fb_pos, fb_vel = pos[k - 1], vel[k - 1]
        fb = JointFeedback(fb_pos[2:4].copy(), fb_vel[2:4].copy(), fb_pos[0:2].copy(), fb_vel[0:2].copy())
        out = ctrl.compute(fb, tgt_p[k], tgt_v[k])
        cmd[k] = out.motor_torque_nm
        app[k] = np.clip(cmd[k], -tau_max, tau_max)
        sig = plant.signals(x, app[k], True)
        m = sensor.sample(float(t[k]), sig)
        p = np.empty(4)
        for j, jn in enumerate(JOINTS):
            ch = count_ch[jn]
            if ch in m:
                p[j] = float(sensor.counts_to_rad(ch, m[ch]))
            else:  # no link encoders: ideal kinematics from the motors
                p[j] = np.nan
        if not np.isfinite(p[0]):
            p[0] = (p[2] + p[3]) / 18.0
            p[1] = (p[2] - p[3]) / 18.0
        if prev_pos is not None:
            v_f = v_f + alpha * ((p - prev_pos) / dt - v_f)
        prev_pos = p
        pos[k], vel[k] = p, v_f
        eff[k, 2] = kt * m["motor_right/current_a"]
        eff[k, 3] = kt * m["motor_left/current_a"]
        x = plant.step(x, app[k], dt, True, float(t[k]))
        if not np.all(np.isfinite(x)):
            raise RuntimeError(f"simulation diverged at t = {t[k]:.3f} s")
        if progress is not None and time.perf_counter() - last_report > 2.0:
            last_report = time.perf_counter()
            progress(f"  simulated {t[k]:.1f} / {duration_s:g} s")
    return ExperimentData(t, tgt_p, tgt_v, cmd, app, pos, vel, eff, cfg.to_dict(), cfg.name, experiment, seed)


def to_recording(data: ExperimentData) -> Recording:
    """The :class:`Recording` that ``recording_from_bag`` gives for the bag of ``data``."""
    ch: dict[str, np.ndarray] = {}
    for j, jn in enumerate(JOINTS):
        ch[f"joint_states/{jn}/position"] = data.position[:, j].copy()
        ch[f"joint_states/{jn}/velocity"] = data.velocity[:, j].copy()
        if jn in MOTORS:
            ch[f"joint_states/{jn}/effort"] = data.effort[:, j].copy()
    for i, mn in enumerate(MOTORS):
        ch[f"motor_driver/applied/{mn}/effort"] = data.applied[:, i].copy()
    return Recording(data.t.copy(), ch, source=f"virtual:{data.model_name}:{data.experiment}:{data.seed}",
                     meta={"truth": data.truth, "experiment": data.experiment, "seed": data.seed})


def write_bag(data: ExperimentData, out: str | Path, storage: str = "sqlite3", t0_ns: int = 1_700_000_000_000_000_000,
              progress: Callable[[str], None] | None = None) -> Path:
    """Write ``joint_states``, ``motor_driver/applied``, ``motor_commands`` and ``joint_command``
    (header stamps = receive times = t0 + t) as a rosbag2 directory."""
    from shoulder_ros.io.bag_io import BagWriter

    out = Path(out)
    if out.exists():
        raise FileExistsError(f"{out} exists; choose another --out")
    nan2 = [math.nan, math.nan]
    with BagWriter(out, storage) as w:
        for k in range(len(data.t)):
            ts = int(t0_ns + round(data.t[k] * 1e9))
            w.write_joint_state("joint_command", ts, ["shoulder_pitch", "shoulder_yaw"], data.target_pos[k],
                                data.target_vel[k], nan2)
            w.write_joint_state("motor_commands", ts, list(MOTORS), nan2, nan2, data.command[k])
            w.write_joint_state("motor_driver/applied", ts, list(MOTORS), nan2, nan2, data.applied[k])
            w.write_joint_state("joint_states", ts, list(JOINTS), data.position[k], data.velocity[k], data.effort[k])
            if progress is not None and k and k % 20000 == 0:
                progress(f"  wrote {data.t[k]:.1f} s")
    return out


def record_main(argv: Sequence[str] | None = None) -> int:
    """``shoulder-sim record``: run a virtual experiment and write the bag."""
    ap = argparse.ArgumentParser(prog="shoulder-sim record", description=__doc__.split("\n\n")[0])
    ap.add_argument("--model", required=True, help="truth model: shipped name or YAML path")
    ap.add_argument("--experiment", default="identification", choices=EXPERIMENTS)
    ap.add_argument("--duration", type=float, default=60.0, help="seconds of data")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", required=True, help="bag directory to create")
    ap.add_argument("--storage", choices=("sqlite3", "mcap"), default="sqlite3")
    ap.add_argument("--quiet", action="store_true")
    a = ap.parse_args(argv)
    say = (lambda _m: None) if a.quiet else (lambda m: print(m, flush=True))
    t0 = time.perf_counter()
    say(f"record: model {a.model}, experiment {a.experiment}, {a.duration:g} s at 1 kHz, seed {a.seed}")
    data = run_experiment(a.model, a.experiment, a.duration, a.seed, progress=say)
    t1 = time.perf_counter()
    say(f"  simulation {t1 - t0:.1f} s ({a.duration / max(t1 - t0, 1e-9):.0f}x real time); writing {a.out}")
    write_bag(data, a.out, a.storage, progress=say)
    peak = np.degrees(np.max(np.abs(data.position[:, :2]), axis=0))
    say(f"record: wrote {a.out} ({len(data.t)} samples per topic, {time.perf_counter() - t1:.1f} s); "
        f"peak |pitch| {peak[0]:.1f} deg, |yaw| {peak[1]:.1f} deg; "
        f"torque limit hit on {int(np.sum(np.any(data.applied != data.command, axis=1)))} samples")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    return record_main(argv)


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
