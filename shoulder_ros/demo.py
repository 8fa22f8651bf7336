"""The main job on built-in defaults (README): three stages, each printing what happened.

1. model: the paper's two unpowered free responses (Figs. 7-8) against the equilibrium analysis;
2. ROS: the closed loop in simulation (plant_sim + motor_driver[sim] + joint_controller +
   kinematics + recorder in one executor on an isolated domain) tracks a step and a teleop twist
   while a bag is recorded; the bag is read back and summarised;
3. analysis: a virtual experiment whose truth hides an effect the analyst's nominal model lacks;
   ``improve`` names it, fits it and shows the error falling; the HTML report's path is printed.

Usage: ``python -m shoulder_ros.demo [--out-dir out/demo] [--skip ros,analysis]``.
"""
from __future__ import annotations

import argparse
import math
import os
import sys
import time
import traceback

__all__ = ["main"]


def _stage(title: str) -> None:
    print(f"\n=== {title} ===", file=sys.stderr, flush=True)


def stage_free_responses(out_dir: str) -> None:
    from .free_response import run_free_responses

    _stage("1/3 model: the paper's unpowered free responses (drives off, 5 s)")
    run_free_responses("full", 5.0, os.path.join(out_dir, "free_response"))


def stage_ros(out_dir: str, domain_id: int) -> str:
    """Closed loop over DDS in one process; returns the recorded bag path."""
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    import numpy as np
    from geometry_msgs.msg import TwistStamped
    from rclpy.node import Node
    from sensor_msgs.msg import JointState

    from .io.bag_io import recording_from_bag
    from .nodes.harness import NodeSpec, Stack

    _stage("2/3 ROS: closed loop in simulation, step + teleop twist, recorded to a bag")
    bag = os.path.join(out_dir, "closed_loop_bag")
    if os.path.exists(bag):
        import shutil

        shutil.rmtree(bag)
    specs = [NodeSpec("plant_sim", {"model": "nominal"}), NodeSpec("motor_driver", {"backend": "sim"}),
             NodeSpec("joint_controller", {}), NodeSpec("kinematics", {}),
             NodeSpec("recorder", {"output": bag, "storage": "sqlite3"})]
    with Stack(specs, mode="one_process", domain_id=domain_id) as stack:
        probe = Node("demo_operator", context=stack.context)
        states: list = []
        probe.create_subscription(JointState, "joint_states", lambda m: states.append(m), 50)
        cmd = probe.create_publisher(JointState, "joint_command", 10)
        twist = probe.create_publisher(TwistStamped, "teleop/twist", 10)
        stack.add_node(probe)
        ok = stack.spin_until(lambda: len(states) > 100 and cmd.get_subscription_count() > 0, 30.0)
        if not ok:
            raise RuntimeError("the stack did not come up (no joint_states within 30 s)")
        target = (math.radians(20.0), math.radians(-10.0))
        t0 = time.monotonic()
        cmd.publish(JointState(name=["shoulder_pitch", "shoulder_yaw"], position=list(target)))
        stack.spin_for(2.0)
        last = states[-1]
        pos = dict(zip(last.name, last.position))
        err = max(abs(pos["shoulder_pitch"] - target[0]), abs(pos["shoulder_yaw"] - target[1]))
        print(f"step to ({math.degrees(target[0]):.0f}, {math.degrees(target[1]):.0f}) deg: after 2 s at "
              f"({math.degrees(pos['shoulder_pitch']):.2f}, {math.degrees(pos['shoulder_yaw']):.2f}) deg, "
              f"error {math.degrees(err):.3f} deg", file=sys.stderr)
        p_before = (pos["shoulder_pitch"], pos["shoulder_yaw"])
        msg = TwistStamped()
        msg.twist.linear.y = 0.05  # 5 cm/s upwards at the tip
        t_tw = time.monotonic()
        while time.monotonic() - t_tw < 1.5:
            msg.header.stamp = probe.get_clock().now().to_msg()
            twist.publish(msg)
            stack.spin_for(0.05)
        msg.twist.linear.y = 0.0
        twist.publish(msg)
        stack.spin_for(0.5)
        last = states[-1]
        pos = dict(zip(last.name, last.position))
        print(f"teleop twist +5 cm/s (Y) for 1.5 s: pitch {math.degrees(p_before[0]):.2f} -> "
              f"{math.degrees(pos['shoulder_pitch']):.2f} deg, yaw {math.degrees(p_before[1]):.2f} -> "
              f"{math.degrees(pos['shoulder_yaw']):.2f} deg ({time.monotonic() - t0:.1f} s of closed loop)",
              file=sys.stderr)
    rec = recording_from_bag(bag)
    counts = rec.meta.get("counts", {})
    rates = rec.meta.get("rates_hz", rec.meta.get("rates", {}))
    rate_txt = ", ".join(f"{k} {float(v):.0f} Hz" for k, v in rates.items())
    print(f"bag {bag}: {len(rec.t)} samples on the joint_states grid; messages {counts}; mean rates {rate_txt}",
          file=sys.stderr)
    return bag


def stage_analysis(out_dir: str) -> None:
    from .analysis import cli as analyze
    from .analysis.virtual_experiment import record_main

    _stage("3/3 analysis: hidden effect in a virtual recording -> diagnose -> add -> error falls")
    truth = os.path.join(out_dir, "truth_hidden_motor_friction.yaml")
    with open(truth, "w", encoding="utf-8") as fh:
        fh.write("model: shoulder\nname: truth_hidden\neffects:\n  rotor_inertia: {}\n  joint_limits: {}\n"
                 "  motor_friction: {coulomb_friction_nm: 0.02}\n")
    bag = os.path.join(out_dir, "virtual_experiment_bag")
    if os.path.exists(bag):
        import shutil

        shutil.rmtree(bag)
    print("truth = nominal + motor_friction (coulomb 0.02 N m), analyst model = nominal", file=sys.stderr)
    record_main(["--model", truth, "--duration", "30", "--seed", "7", "--out", bag])
    from .model.parameters import config_dir

    report = os.path.join(out_dir, "analysis_report.html")
    analyze.main(["improve", bag, "--model", os.path.join(config_dir(), "models", "nominal.yaml"),
                  "--out-model", os.path.join(out_dir, "improved_model.yaml"), "--report", report,
                  "--json", os.path.join(out_dir, "improve.json")])
    print(f"\nreport: {os.path.abspath(report)}", file=sys.stderr)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="shoulder-demo", description=__doc__.split("\n\n")[0])
    ap.add_argument("--out-dir", default=os.path.join("out", "demo"))
    ap.add_argument("--skip", default="", help="comma-separated stages to skip: model,ros,analysis")
    ap.add_argument("--domain", type=int, default=None, help="ROS domain id for stage 2 (default from the PID)")
    args = ap.parse_args(argv)
    os.makedirs(args.out_dir, exist_ok=True)
    skip = {s.strip() for s in args.skip.split(",") if s.strip()}
    failures = []
    stages = [("model", lambda: stage_free_responses(args.out_dir)),
              ("ros", lambda: stage_ros(args.out_dir, args.domain if args.domain is not None else 150 + os.getpid() % 80)),
              ("analysis", lambda: stage_analysis(args.out_dir))]
    for name, fn in stages:
        if name in skip:
            continue
        try:
            fn()
        except Exception as exc:  # report and go on: every stage's output is useful alone
            failures.append(name)
            traceback.print_exc()
            print(f"stage '{name}' failed: {exc}", file=sys.stderr)
    print(f"\ndemo finished; outputs in {os.path.abspath(args.out_dir)}"
          + (f"; FAILED stages: {failures}" if failures else ""), file=sys.stderr)
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
