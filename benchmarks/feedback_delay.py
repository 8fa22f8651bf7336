"""Feedback delay vs. stability of the joint loop, in-process (no DDS).

The joint controller's loop (:class:`shoulder_ros.control.joint_loop.JointControlLoop`, the node's
defaults) and the driver over the emulated nominal plant at 1 kHz, as
:class:`shoulder_ros.control.closed_loop.ClosedLoop` runs them, except that each measured state
reaches the controller ``delay`` ms after it was sampled (what a starved multi-process stack does:
the plant, driver and controller processes each late). After 0.2 s of hold, the demo's step to
(20, -10) deg; printed: the range of the measured link angles over the next 2.8 s, with the
reference slew limit off and at its default.

Run: ``python benchmarks/feedback_delay.py [--delays-ms 0 10 20 40]``. On 2026-12-17: 0 and 10 ms
settle (pitch <= 22.5-32.7 deg), 20 ms already swings stop to stop (pitch -25..66, yaw -66..61 deg)
and 40 ms -69..71 deg, with or without the slew limit: the -67 deg yaw of the starved demo is
this loop instability, not the teleop (whose commands in that run stayed within 12.7..24.1 deg
pitch and -45.2..-43.3 deg yaw).
"""
from __future__ import annotations

import argparse
import collections
import math

import numpy as np

from shoulder_ros.control.closed_loop import feedback_from_estimate
from shoulder_ros.control.driver import DriverCore, DriverSettings
from shoulder_ros.control.joint_loop import DEFAULT_MAX_REFERENCE_RATE_RAD_S, JointControlLoop
from shoulder_ros.control.joint_pd import JointPDController
from shoulder_ros.model import load_model
from shoulder_ros.sim.emulator import EmulatorBackend


def run(delay_ms: float, max_reference_rate_rad_s: float, n: int = 3000, seed: int = 0,
        target_deg: tuple[float, float] = (20.0, -10.0)) -> tuple[float, float, float, float]:
    """(pitch min, pitch max, yaw min, yaw max) of the measured link angles (deg) after the step."""
    cfg = load_model("nominal")
    backend = EmulatorBackend(cfg, dt_s=1e-3, seed=seed, stepping="lockstep")
    backend.configure()
    driver = DriverCore(cfg.robot, backend, DriverSettings())
    ctl = JointControlLoop(JointPDController(cfg.robot), excitation=None,
                           max_reference_rate_rad_s=max_reference_rate_rad_s)
    dev = backend.device
    queue: collections.deque = collections.deque()
    seen = []
    for k in range(n):
        t = dev.device_time_ns * 1e-9
        est = driver.poll()
        if est is not None:
            queue.append((t, feedback_from_estimate(est), est.link_position_rad.copy()))
        while queue and queue[0][0] <= t - delay_ms * 1e-3 + 1e-9:  # delivered delay_ms after sampling
            _, fb, q = queue.popleft()
            ctl.on_state(t, fb)
            seen.append(q)
        if k == 200:
            ctl.on_command({"shoulder_pitch": (math.radians(target_deg[0]), None, None),
                            "shoulder_yaw": (math.radians(target_deg[1]), None, None)})
        out = ctl.update(t)
        if out is not None:
            driver.command(t, out.motor_torque_nm)
        driver.write(t)
    q = np.degrees(np.array(seen[200:]))
    return float(q[:, 0].min()), float(q[:, 0].max()), float(q[:, 1].min()), float(q[:, 1].max())


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--delays-ms", type=float, nargs="+", default=[0.0, 10.0, 20.0, 40.0])
    args = ap.parse_args(argv)
    for d in args.delays_ms:
        for rate in (0.0, DEFAULT_MAX_REFERENCE_RATE_RAD_S):
            pmin, pmax, ymin, ymax = run(d, rate)
            print(f"delay {d:5.1f} ms  slew {'off' if rate <= 0 else f'{rate:g} rad/s':>9}:  "
                  f"pitch {pmin:7.1f} .. {pmax:6.1f} deg   yaw {ymin:7.1f} .. {ymax:6.1f} deg")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
