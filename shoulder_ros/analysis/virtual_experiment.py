"""Virtual experiments: the closed loop of the stack - joint controller, motor driver and the
simulated device - run offline in lockstep (faster than real time, 1 kHz, no DDS), written as a
rosbag2 in the format of a real recording (DESIGN.md section 5, step 1).

Nothing here is a copy of the loop: the cycle is :class:`shoulder_ros.control.closed_loop.ClosedLoop`
(read / update / write at device time t_k = origin + k dt) over the same objects the nodes run:

1. **read**: the emulator backend's sample of the device (:class:`shoulder_ros.sim.device.SimulatedDevice`,
   plant + :class:`shoulder_ros.model.SensorModel`) after step k-1 goes through the driver's
   estimator (:class:`shoulder_ros.control.driver.DriverCore`: counts -> rad, link angles from the
   link encoders when fitted, else the motor encoders through the ideal kinematics, velocities by
   filtered differences, motor effort K_t x measured current) -> ``joint_states`` at t_k;
2. **update**: the joint controller (:class:`shoulder_ros.control.joint_loop.JointControlLoop`,
   PD + gravity and ideal-spring compensation, motor-encoder feedback; it knows neither the
   spring's initial tension nor a payload) computes the motor torques for the experiment's target
   at t_k (``motor_commands``);
3. **write**: the driver's safety supervisor (the ``motor_driver`` node's defaults: torque limit,
   watchdog) gives the *applied* torque (``motor_driver/applied``, stamped t_k), and the device
   steps x_k -> x_{k+1} under it.

Output-side user effects of the truth (``Effect.transform_outputs``) act in the device between the
plant and the sensor model, sample by sample (:class:`shoulder_ros.sim.device.SimulatedDevice`): the
driver, the controller and the bag see the transformed measurements. An output transform that does
not declare the past it reads (``output_memory_s``) is refused with a one-line error naming it.

``shoulder-stack``'s lockstep mode (:mod:`shoulder_ros.nodes.lockstep`) runs the same cycle with the
nodes over DDS and gives the same samples (``test_lockstep.py``).

Experiments (:data:`EXPERIMENTS`, :mod:`shoulder_ros.control.experiments`, every target within
+-50 deg): ``multisine``, ``chirp_pitch``, ``chirp_yaw``, ``sweep_pitch`` / ``sweep_yaw``,
``high_torque``, ``large_pitch``, and ``identification`` (default: all of them concatenated).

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

from shoulder_ros.io.recording import Recording
from shoulder_ros.control.closed_loop import ClosedLoop
from shoulder_ros.control.driver import DriverCore, DriverSettings
from shoulder_ros.control.experiments import EXPERIMENTS, MAX_TARGET_RAD, make_experiment
from shoulder_ros.control.joint_loop import JointControlLoop
from shoulder_ros.control.joint_pd import JointPDController
from shoulder_ros.model import ModelConfig, load_model
from shoulder_ros.model.effects.outputs import output_transforms
from shoulder_ros.sim.emulator import EmulatorBackend

__all__ = ["EXPERIMENTS", "ExperimentData", "build_trajectory", "make_closed_loop", "run_experiment",
           "to_recording", "write_bag", "record_main", "main", "CONTROLLER_OPTIONS"]

JOINTS = ("shoulder_pitch", "shoulder_yaw", "motor_right", "motor_left")
MOTORS = ("motor_right", "motor_left")
#: the controller of a virtual experiment: the node's defaults, without the spring's initial tension
#: and the payload in its compensation (the effects an analysis has to find)
CONTROLLER_OPTIONS = {"compensate_spring_tension": False, "compensate_payload": False}


def build_trajectory(name: str, t: np.ndarray, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Target (position, velocity) (N x 2, [pitch, yaw], rad, rad/s) of experiment ``name`` on ``t``
    (about a zero centre)."""
    dur = float(t[-1] - t[0]) + (float(t[1] - t[0]) if len(t) > 1 else 0.0)
    pos, vel = make_experiment(name, dur, seed)(np.asarray(t, dtype=float) - float(t[0]))
    if np.max(np.abs(pos)) > MAX_TARGET_RAD + 1e-9:
        raise ValueError("experiment target beyond +-50 deg")
    return pos, vel


@dataclass
class ExperimentData:
    """Everything one virtual experiment produced (arrays of length N, SI units)."""

    t: np.ndarray  # device time minus the origin (s)
    target_pos: np.ndarray  # (N, 2) pitch, yaw (rad)
    target_vel: np.ndarray
    command: np.ndarray  # (N, 2) controller motor torques (N m)
    applied: np.ndarray  # (N, 2) after the driver's supervisor (N m)
    position: np.ndarray  # (N, 4) JOINTS order (rad), from counts
    velocity: np.ndarray  # (N, 4) filtered differences (rad/s)
    effort: np.ndarray  # (N, 4) motors K_t x measured current, links NaN (N m)
    truth: dict
    model_name: str
    experiment: str
    seed: int
    origin_s: float = 0.0  # device time of t = 0 (s)


def make_closed_loop(cfg: ModelConfig | str, experiment: str, duration_s: float, seed: int = 0,
                     rate_hz: float = 1000.0, origin_s: float = 0.0,
                     driver: DriverSettings = DriverSettings(),
                     origin_ns: int | None = None) -> tuple[ClosedLoop, EmulatorBackend]:
    """The closed loop of a virtual experiment: the truth model ``cfg`` in a lockstep emulator
    (sensor seed ``seed``, clock origin ``origin_s``, or exactly ``origin_ns``), the driver with ``driver`` settings, the
    controller (:data:`CONTROLLER_OPTIONS`) running ``experiment`` from the first sample on."""
    cfg = load_model(cfg) if isinstance(cfg, str) else cfg
    backend = EmulatorBackend(cfg, dt_s=1.0 / rate_hz, seed=seed, stepping="lockstep", origin_s=origin_s,
                              origin_ns=origin_ns)
    backend.configure()
    core = DriverCore(cfg.robot, backend, driver)
    pd = JointPDController(cfg.robot, **CONTROLLER_OPTIONS)
    ctrl = JointControlLoop(pd, excitation=make_experiment(experiment, duration_s, seed), excitation_delay_s=0.0)
    dev = backend.device
    return ClosedLoop(ctrl, core, lambda: dev.device_time_ns), backend


def run_experiment(cfg: ModelConfig | str, experiment: str = "identification", duration_s: float = 60.0,
                   seed: int = 0, rate_hz: float = 1000.0,
                   progress: Callable[[str], None] | None = None, origin_s: float = 0.0,
                   origin_ns: int | None = None) -> ExperimentData:
    """Run the closed loop for ``duration_s`` (see the module docstring); the device clock starts at
    ``origin_s`` (or exactly ``origin_ns``). The samples do not depend on it (the device steps, the
    estimator's filter and the controller's clock take integer-ns differences), only the stamps do."""
    cfg = load_model(cfg) if isinstance(cfg, str) else cfg
    n = int(round(duration_s * rate_hz))
    loop, backend = make_closed_loop(cfg, experiment, duration_s, seed, rate_hz, origin_s, origin_ns=origin_ns)
    origin_ns = backend.device.origin_ns
    t = np.zeros(n)
    pos = np.zeros((n, 4))
    vel = np.zeros((n, 4))
    eff = np.full((n, 4), np.nan)
    cmd = np.full((n, 2), np.nan)
    app = np.zeros((n, 2))
    tgt_p = np.full((n, 2), np.nan)
    tgt_v = np.full((n, 2), np.nan)
    last_report = time.perf_counter()
    for k in range(n):
        c = loop.step()
        e = c.estimate
        t[k] = (c.t_ns - origin_ns) * 1e-9
        pos[k, :2], pos[k, 2:] = e.link_position_rad, e.motor_position_rad
        vel[k, :2], vel[k, 2:] = e.link_velocity_rad_s, e.motor_velocity_rad_s
        eff[k, 2:] = e.motor_effort_nm
        if c.command_nm is not None:
            cmd[k] = c.command_nm
            tgt_p[k] = c.target_rad
            tgt_v[k] = 0.0 if c.target_velocity_rad_s is None else c.target_velocity_rad_s
        app[k] = c.applied.torque_nm
        if progress is not None and time.perf_counter() - last_report > 2.0:
            last_report = time.perf_counter()
            progress(f"  simulated {t[k]:.1f} / {duration_s:g} s")
    return ExperimentData(t, tgt_p, tgt_v, cmd, app, pos, vel, eff, cfg.to_dict(), cfg.name, experiment, seed,
                          origin_ns * 1e-9)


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
    cfg = load_model(a.model)
    say(f"record: model {a.model}, experiment {a.experiment}, {a.duration:g} s at 1 kHz, seed {a.seed}")
    transforms = output_transforms(cfg)
    if transforms:
        say(f"  output-side user effects applied before the sensors: {', '.join(n for n, _, _ in transforms)}")
    data = run_experiment(cfg, a.experiment, a.duration, a.seed, progress=say)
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
