"""The main job on built-in defaults (README): three stages, each printing what happened and
checked against stated tolerances.

1. model: the paper's two unpowered free responses (Figs. 7-8) against the equilibrium analysis;
2. ROS: the closed loop in simulation (plant_sim + motor_driver[sim] + joint_controller +
   kinematics + recorder in one executor on an isolated domain; ``--layout multi_process``: one
   process per node) tracks a step and a teleop twist while a bag is recorded; the bag is read
   back and summarised;
3. analysis: a virtual experiment whose truth hides an effect the analyst's nominal model lacks;
   ``improve`` names it, fits it and shows the error falling; the HTML report's path is printed.

Every stage returns a summary (a plain dict) and :func:`demo_checks` compares it with
:data:`TOLERANCES`: the step error at the end of the step, the teleop motion against the
resolved-rate motion the twist asks for (integrated here from Eq. 9's Jacobian), the bag's topics,
message counts and rates and whether the plant's simulated time kept up with wall time, and the
diagnosis of stage 3 (effect named, value fitted, final verdict, error fallen). Each check prints
``demo check passed: ...`` or ``demo check failed: <what> = <value>, expected <tolerance>``; any
failed check (or stage) makes the exit code 1. The summary is written to ``<out-dir>/demo_summary.json``.

Usage: ``python -m shoulder_ros.demo [--out-dir out/demo] [--skip model,ros,analysis] [--layout L]``.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
import traceback
from dataclasses import dataclass
from typing import Any, Mapping

__all__ = ["main", "TOLERANCES", "Check", "demo_checks", "expected_teleop_motion", "offline_step_error_deg"]

#: What the demo promises, and checks. Angles in deg, rates in Hz, friction in N m.
TOLERANCES: dict[str, float] = {
    # max |link angle - target| over both joints at the end of the 2 s step. The same loop offline
    # (offline_step_error_deg: ClosedLoop over the emulator, nominal plant) is within 1 deg from
    # 0.30 s on and ends at 0.30 deg: 1 deg admits 1.7 s of start-up and DDS latency, not a
    # step that never arrived or a loop that cannot hold the target
    "step_error_deg": 1.0,
    # |pitch change / expected - 1|: the twist is timed on the operator's clock (1.5 s, published
    # every 0.05 s, then 0.5 s for the PD to catch up); 25 % admits 0.37 s of delay between the
    # operator and the kinematics node at the start or end of the twist, not a teleop that did
    # not move (0.35 deg of 13 was seen) or moved twice as long
    "teleop_pitch_rel": 0.25,
    "teleop_yaw_deg": 1.0,  # |yaw change - expected yaw change|
    "bag_rate_min_hz": 900.0,  # joint_states, motor_driver/applied, motor_commands (1 kHz loops)
    "bag_teleop_commands_min": 75,  # joint_command messages besides the step: half of 1.5 s at 100 Hz
    "sim_time_ratio_min": 0.95,  # joint_states stamp span (plant's simulated time) / receive-time span
    "fit_rel": 0.15,  # |fitted / hidden - 1| of the hidden effect's parameter
    "nrmse_ratio_max": 0.5,  # error after improve / before
}
STEP_TARGET_DEG = (20.0, -10.0)
STEP_WAIT_S = 2.0
TWIST_Y_M_S = 0.05  # tip velocity +Y (up), m/s
TWIST_S = 1.5
HIDDEN = {"effect": "motor_friction", "parameter": "coulomb_friction_nm", "value": 0.02}
#: topics the bag must carry (the recorder's default, msg_config/contract.yaml ``record``)
RATE_TOPICS = ("joint_states", "motor_driver/applied", "motor_commands")


def _stage(title: str) -> None:
    print(f"\n=== {title} ===", file=sys.stderr, flush=True)


@dataclass
class Check:
    """One stated promise of the demo: ``what`` measured ``value``, ``expected`` as text."""

    what: str
    value: Any
    expected: str
    ok: bool

    def line(self) -> str:
        v = f"{self.value:.4g}" if isinstance(self.value, float) else str(self.value)
        return f"demo check {'passed' if self.ok else 'failed'}: {self.what} = {v}, expected {self.expected}"


def expected_teleop_motion(pitch_rad: float, yaw_rad: float, vy_m_s: float, duration_s: float,
                           link_length_m: float, steps: int = 1500) -> tuple[float, float]:
    """(pitch, yaw) change (rad) of a resolved-rate teleop following the tip twist (0, vy, 0) for
    ``duration_s``: the least-squares joint rate of Eq. 9's Jacobian, integrated with RK4."""
    import numpy as np

    from .model.kinematics import joint_jacobian

    v = np.array([0.0, vy_m_s, 0.0])

    def rate(q):
        return np.linalg.lstsq(joint_jacobian(q[0], q[1], link_length_m), v, rcond=None)[0]

    q = np.array([pitch_rad, yaw_rad], dtype=float)
    h = duration_s / steps
    for _ in range(steps):
        k1 = rate(q)
        k2 = rate(q + 0.5 * h * k1)
        k3 = rate(q + 0.5 * h * k2)
        k4 = rate(q + h * k3)
        q = q + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
    return float(q[0] - pitch_rad), float(q[1] - yaw_rad)


def offline_step_error_deg(times_s: tuple[float, ...], target_deg: tuple[float, float] = STEP_TARGET_DEG,
                           hold_s: float = 0.2, seed: int = 0) -> list[float]:
    """Max |link angle - target| (deg) at ``times_s`` after a step to ``target_deg`` from rest,
    for the demo's loop run offline: the joint controller's defaults (node parameters) and the
    driver over the emulated nominal plant, cycled by :class:`~shoulder_ros.control.closed_loop.ClosedLoop`
    at 1 kHz (no DDS, no latency): what stage 2 can at best show."""
    from .control.closed_loop import ClosedLoop
    from .control.driver import DriverCore, DriverSettings
    from .control.joint_loop import JointControlLoop
    from .control.joint_pd import JointPDController
    from .model import load_model
    from .nodes.joint_controller import DEFAULTS as C
    from .sim.emulator import EmulatorBackend

    cfg = load_model("nominal")
    backend = EmulatorBackend(cfg, dt_s=1e-3, seed=seed, stepping="lockstep")
    backend.configure()
    pd = JointPDController(cfg.robot, kp_nm_per_rad=tuple(C["kp_nm_per_rad"]), kd_nm_s_per_rad=tuple(C["kd_nm_s_per_rad"]),
                           limit_margin_rad=math.radians(C["limit_margin_deg"]))
    ctl = JointControlLoop(pd, excitation=None)
    dev = backend.device
    loop = ClosedLoop(ctl, DriverCore(cfg.robot, backend, DriverSettings()), lambda: dev.device_time_ns)
    for _ in range(int(round(hold_s * 1000))):
        loop.step()
    target = [math.radians(a) for a in target_deg]
    ctl.on_command({"shoulder_pitch": (target[0], None, None), "shoulder_yaw": (target[1], None, None)})
    want = sorted(int(round(t * 1000)) for t in times_s)
    out: dict[int, float] = {}
    for k in range(1, want[-1] + 1):
        q = loop.step().estimate.link_position_rad
        if k in want:
            out[k] = math.degrees(max(abs(q[0] - target[0]), abs(q[1] - target[1])))
    return [out[int(round(t * 1000))] for t in times_s]


def _ros_checks(ros: Mapping[str, Any], tol: Mapping[str, float]) -> list[Check]:
    out = []
    st = ros["step"]
    out.append(Check(f"step error after {st['wait_s']:g} s (max over pitch, yaw; deg)", st["error_deg"],
                     f"<= {tol['step_error_deg']:g} deg", st["error_deg"] <= tol["step_error_deg"]))
    tp = ros["teleop"]
    exp_p, exp_y = tp["expected_pitch_change_deg"], tp["expected_yaw_change_deg"]
    rel = tol["teleop_pitch_rel"]
    # the twist starts where the step ended: if the step had not settled, the motion during the
    # twist is partly the step's (a step arriving 2.7 s late moved the pitch by 11 deg while teleop
    # did nothing, inside 13.5 deg +- 25 %), so the teleop motion is not judged a pass
    settled = st["error_deg"] <= tol["step_error_deg"]
    after = "" if settled else (f" after a settled step (the step's error was {st['error_deg']:.3g} deg: the motion "
                                "during the twist is not the teleop's alone)")
    out.append(Check("teleop pitch change (deg)", tp["pitch_change_deg"],
                     f"{exp_p:.2f} deg +- {100 * rel:.0f} %" + after,
                     settled and abs(tp["pitch_change_deg"] - exp_p) <= rel * abs(exp_p)))
    out.append(Check("teleop yaw change (deg)", tp["yaw_change_deg"],
                     f"{exp_y:.2f} +- {tol['teleop_yaw_deg']:g} deg" + after,
                     settled and abs(tp["yaw_change_deg"] - exp_y) <= tol["teleop_yaw_deg"]))
    bag = ros["bag"]
    counts, rates = bag["counts"], bag["rates_hz"]
    missing = [t for t in bag["expected_topics"] if counts.get(t, 0) == 0]
    out.append(Check("bag topics without messages", missing or "none", f"every one of {list(bag['expected_topics'])}",
                     not missing))
    for t in RATE_TOPICS:
        r = float(rates.get(t, 0.0))
        out.append(Check(f"bag {t} rate (Hz)", r, f">= {tol['bag_rate_min_hz']:g} Hz", r >= tol["bag_rate_min_hz"]))
    n_cmd = int(counts.get("joint_command", 0))
    need = 1 + int(tol["bag_teleop_commands_min"])
    out.append(Check("bag joint_command messages", n_cmd, f">= {need} (the step + teleop at 100 Hz)", n_cmd >= need))
    ratio = float(bag["sim_time_ratio"])
    out.append(Check("plant simulated time / wall time (joint_states stamps / receive times)", ratio,
                     f">= {tol['sim_time_ratio_min']:g}", ratio >= tol["sim_time_ratio_min"]))
    return out


def _analysis_checks(an: Mapping[str, Any], tol: Mapping[str, float]) -> list[Check]:
    out = [Check("first diagnosis", an["first_verdict"], f"'missing: {HIDDEN['effect']}'",
                 an["first_verdict"] == f"missing: {HIDDEN['effect']}")]
    fitted = an.get("fitted")
    ok = fitted is not None and abs(fitted / HIDDEN["value"] - 1.0) <= tol["fit_rel"]
    out.append(Check(f"fitted {HIDDEN['parameter']} (N m)", fitted if fitted is not None else "none",
                     f"{HIDDEN['value']:g} +- {100 * tol['fit_rel']:.0f} %", ok))
    from .analysis.diagnose import NO_MISSING

    out.append(Check("final verdict", an["final_verdict"], f"'{NO_MISSING}'", an["final_verdict"] == NO_MISSING))
    ratio = an["nrmse_after"] / an["nrmse_before"] if an["nrmse_before"] > 0 else math.inf
    out.append(Check("error after / before improve (nrmse)", ratio, f"<= {tol['nrmse_ratio_max']:g}",
                     ratio <= tol["nrmse_ratio_max"]))
    return out


def demo_checks(summary: Mapping[str, Any], tol: Mapping[str, float] = TOLERANCES) -> list[Check]:
    """The checks of every stage present in ``summary`` ({"ros": ..., "analysis": ...}, as the
    stages return them)."""
    out: list[Check] = []
    if "ros" in summary:
        out += _ros_checks(summary["ros"], tol)
    if "analysis" in summary:
        out += _analysis_checks(summary["analysis"], tol)
    return out


# ----------------------------------------------------------------------------------------------
def stage_free_responses(out_dir: str) -> dict:
    from .free_response import run_free_responses

    _stage("1/3 model: the paper's unpowered free responses (drives off, 5 s)")
    return run_free_responses("full", 5.0, os.path.join(out_dir, "free_response"))


def _latest_position(states: list) -> tuple[float, float, int]:
    """(pitch, yaw) rad of the newest joint_states, and its header stamp (ns)."""
    last = states[-1]
    pos = dict(zip(last.name, last.position))
    return pos["shoulder_pitch"], pos["shoulder_yaw"], last.header.stamp.sec * 1_000_000_000 + last.header.stamp.nanosec


#: stage 2's SCHED_FIFO priority for the loop nodes and the recorder (nodes/realtime.py), as the
#: live proof runs them: with default scheduling beside two CPU hogs (and other work, load 4-5) the
#: one-process stack got a third of a core and recorded joint_states at 396 Hz, the plant's clock at
#: 63 % of real time (2026-12-17): the checks failed, as they should. Refused (no CAP_SYS_NICE /
#: rtprio limit): the nodes run on and say so in their diagnostics (``scheduling``).
REALTIME_PRIORITY = 50
REALTIME_NODES = ("plant_sim", "motor_driver", "joint_controller", "recorder")


def stage_ros(out_dir: str, domain_id: int, layout: str = "one_process", realtime_priority: int = REALTIME_PRIORITY) -> dict:
    """Closed loop over DDS (``layout``: the harness's ``one_process`` or ``multi_process``; the
    loop nodes and the recorder at SCHED_FIFO ``realtime_priority``, 0 = default scheduling);
    returns the stage's summary (step, teleop, bag)."""
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    from geometry_msgs.msg import TwistStamped
    from rclpy.node import Node
    from sensor_msgs.msg import JointState

    from .io.bag_io import joint_state_table, read_bag
    from .model.parameters import load_robot_parameters
    from .nodes.harness import NodeSpec, Stack
    from .nodes.recorder import load_contract
    from .nodes.stack import HealthMonitor

    _stage("2/3 ROS: closed loop in simulation, step + teleop twist, recorded to a bag")
    bag_path = os.path.join(out_dir, "closed_loop_bag")
    if os.path.exists(bag_path):
        import shutil

        shutil.rmtree(bag_path)
    specs = [NodeSpec("plant_sim", {"model": "nominal"}), NodeSpec("motor_driver", {"backend": "sim"}),
             NodeSpec("joint_controller", {}), NodeSpec("kinematics", {}),
             NodeSpec("recorder", {"output": bag_path, "storage": "sqlite3"})]
    if realtime_priority:
        for sp in specs:
            if sp.name in REALTIME_NODES:
                sp.parameters["realtime_priority"] = int(realtime_priority)
    print(f"loop nodes and recorder: " + (f"SCHED_FIFO {realtime_priority} requested (--realtime-priority)"
                                          if realtime_priority else "default scheduling (--realtime-priority 0)"))
    lo = load_robot_parameters().geometry.link_length_m
    summary: dict[str, Any] = {}
    with Stack(specs, mode=layout, domain_id=domain_id) as stack:
        monitor = HealthMonitor(stack, [s.label for s in specs])
        probe = Node("demo_operator", context=stack.context)
        states: list = []
        probe.create_subscription(JointState, "joint_states", lambda m: states.append(m), 50)
        cmd = probe.create_publisher(JointState, "joint_command", 10)
        twist = probe.create_publisher(TwistStamped, "teleop/twist", 10)
        stack.add_node(probe)
        # node processes may need minutes when numba compiles the plant after a model edit
        ok = stack.spin_until(lambda: len(states) > 100 and cmd.get_subscription_count() > 0
                              and not monitor.not_up(), 30.0 if layout == "one_process" else 300.0)
        if not ok:
            raise RuntimeError(f"the stack did not come up (joint_states received: {len(states)}; "
                               f"nodes not up: {monitor.not_up()})")
        target = tuple(math.radians(a) for a in STEP_TARGET_DEG)
        t0 = time.monotonic()
        cmd.publish(JointState(name=["shoulder_pitch", "shoulder_yaw"], position=list(target)))
        stack.spin_for(STEP_WAIT_S)
        p, y, _ = _latest_position(states)
        err = max(abs(p - target[0]), abs(y - target[1]))
        summary["step"] = {"target_deg": list(STEP_TARGET_DEG), "final_deg": [math.degrees(p), math.degrees(y)],
                           "error_deg": math.degrees(err), "wait_s": STEP_WAIT_S}
        print(f"step to ({STEP_TARGET_DEG[0]:.0f}, {STEP_TARGET_DEG[1]:.0f}) deg: after {STEP_WAIT_S:g} s at "
              f"({math.degrees(p):.2f}, {math.degrees(y):.2f}) deg, error {math.degrees(err):.3f} deg", file=sys.stderr)
        p0, y0 = p, y
        msg = TwistStamped()
        msg.twist.linear.y = TWIST_Y_M_S
        t_tw = time.monotonic()
        while time.monotonic() - t_tw < TWIST_S:
            msg.header.stamp = probe.get_clock().now().to_msg()
            twist.publish(msg)
            stack.spin_for(0.05)
        msg.twist.linear.y = 0.0
        twist.publish(msg)
        stack.spin_for(0.5)
        p, y, _ = _latest_position(states)
        dp, dy = expected_teleop_motion(p0, y0, TWIST_Y_M_S, TWIST_S, lo)
        summary["teleop"] = {"pitch_change_deg": math.degrees(p - p0), "yaw_change_deg": math.degrees(y - y0),
                             "expected_pitch_change_deg": math.degrees(dp), "expected_yaw_change_deg": math.degrees(dy),
                             "twist_m_s": TWIST_Y_M_S, "twist_s": TWIST_S}
        print(f"teleop twist +{100 * TWIST_Y_M_S:.0f} cm/s (Y) for {TWIST_S:g} s: pitch {math.degrees(p0):.2f} -> "
              f"{math.degrees(p):.2f} deg, yaw {math.degrees(y0):.2f} -> {math.degrees(y):.2f} deg (resolved rate "
              f"asks for {math.degrees(dp):+.2f} / {math.degrees(dy):+.2f} deg; {time.monotonic() - t0:.1f} s of "
              f"closed loop)", file=sys.stderr)
        print("node health at the end (from their diagnostics; counters since start):", file=sys.stderr)
        print("\n".join(monitor.report()), file=sys.stderr)
    (offline,) = offline_step_error_deg((STEP_WAIT_S,))
    summary["step"]["offline_error_deg"] = offline
    print(f"the same loop offline (no DDS): step error {offline:.3f} deg after {STEP_WAIT_S:g} s", file=sys.stderr)
    bag = read_bag(bag_path)
    expected = [t.lstrip("/") for t in load_contract().get("record", [])]
    counts = {t.lstrip("/"): n for t, n in bag.counts().items()}
    rates = {t.lstrip("/"): float(bag[t].rate_hz()) for t in bag.topics}
    js = joint_state_table(bag, "joint_states")
    stamp_span = float(js["stamp_ns"][-1] - js["stamp_ns"][0])
    recv_span = float(js["receive_ns"][-1] - js["receive_ns"][0])
    summary["bag"] = {"path": os.path.abspath(bag_path), "counts": counts, "rates_hz": rates,
                      "expected_topics": expected, "sim_time_ratio": stamp_span / recv_span if recv_span > 0 else 0.0,
                      "span_s": recv_span * 1e-9}
    rate_txt = ", ".join(f"{k} {v:.0f} Hz" for k, v in rates.items())
    print(f"bag {bag_path}: messages {counts}; mean rates {rate_txt}; joint_states stamps span "
          f"{stamp_span * 1e-9:.2f} s of simulated time over {recv_span * 1e-9:.2f} s of wall time", file=sys.stderr)
    return summary


def stage_analysis(out_dir: str) -> dict:
    from .analysis import cli as analyze
    from .analysis.virtual_experiment import record_main

    _stage("3/3 analysis: hidden effect in a virtual recording -> diagnose -> add -> error falls")
    truth = os.path.join(out_dir, "truth_hidden_motor_friction.yaml")
    with open(truth, "w", encoding="utf-8") as fh:
        fh.write("model: shoulder\nname: truth_hidden\neffects:\n  rotor_inertia: {}\n  joint_limits: {}\n"
                 f"  {HIDDEN['effect']}: {{{HIDDEN['parameter']}: {HIDDEN['value']}}}\n")
    bag = os.path.join(out_dir, "virtual_experiment_bag")
    if os.path.exists(bag):
        import shutil

        shutil.rmtree(bag)
    print(f"truth = nominal + {HIDDEN['effect']} ({HIDDEN['parameter']} {HIDDEN['value']}), analyst model = nominal",
          file=sys.stderr)
    record_main(["--model", truth, "--duration", "30", "--seed", "7", "--out", bag])
    from .model.parameters import config_dir

    report = os.path.join(out_dir, "analysis_report.html")
    result = os.path.join(out_dir, "improve.json")
    analyze.main(["improve", bag, "--model", os.path.join(config_dir(), "models", "nominal.yaml"),
                  "--out-model", os.path.join(out_dir, "improved_model.yaml"), "--report", report,
                  "--json", result])
    print(f"\nreport: {os.path.abspath(report)}", file=sys.stderr)
    with open(result, encoding="utf-8") as fh:
        out = json.load(fh)
    steps = out.get("steps", [])
    fitted = next((p["value"] for s in steps[1:] if s.get("effect") == HIDDEN["effect"] for p in s.get("params", [])
                   if p.get("name") == HIDDEN["parameter"]), None)
    return {"first_verdict": steps[0]["verdict"] if steps else "none", "final_verdict": out.get("verdict"),
            "effects_added": [s.get("effect") for s in steps[1:]], "fitted": fitted,
            "nrmse_before": float(out["metrics"]["before"]["nrmse"]),
            "nrmse_after": float(out["metrics"]["after"]["nrmse"])}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="shoulder-demo", description=__doc__.split("\n\n")[0])
    ap.add_argument("--out-dir", default=os.path.join("out", "demo"))
    ap.add_argument("--skip", default="", help="comma-separated stages to skip: model,ros,analysis")
    ap.add_argument("--domain", type=int, default=None, help="ROS domain id for stage 2 (default from the PID)")
    ap.add_argument("--layout", choices=("one_process", "multi_process"), default="one_process",
                    help="stage 2: all nodes in one process (default) or one process per node")
    ap.add_argument("--realtime-priority", type=int, default=REALTIME_PRIORITY,
                    help=f"stage 2: SCHED_FIFO priority of the loop nodes and the recorder (default "
                         f"{REALTIME_PRIORITY}; 0 = default scheduling; refused: they run on and say so)")
    args = ap.parse_args(argv)
    os.makedirs(args.out_dir, exist_ok=True)
    skip = {s.strip() for s in args.skip.split(",") if s.strip()}
    failures = []
    summary: dict[str, Any] = {}
    stages = [("model", lambda: stage_free_responses(args.out_dir)),
              ("ros", lambda: stage_ros(args.out_dir, args.domain if args.domain is not None else 150 + os.getpid() % 80,
                                        args.layout, args.realtime_priority)),
              ("analysis", lambda: stage_analysis(args.out_dir))]
    for name, fn in stages:
        if name in skip:
            continue
        try:
            summary[name] = fn()
        except Exception as exc:  # report and go on: every stage's output is useful alone
            failures.append(name)
            traceback.print_exc()
            print(f"stage '{name}' failed: {exc}", file=sys.stderr)
    _stage("checks")
    checks = demo_checks(summary)
    for c in checks:
        print(c.line(), file=sys.stderr)
    failed = [c for c in checks if not c.ok]
    with open(os.path.join(args.out_dir, "demo_summary.json"), "w", encoding="utf-8") as fh:
        json.dump({"stages": summary, "failed_stages": failures,
                   "checks": [{"what": c.what, "value": c.value, "expected": c.expected, "ok": c.ok} for c in checks]},
                  fh, indent=2, default=str)
    print(f"\ndemo finished; {len(checks) - len(failed)} of {len(checks)} checks passed; outputs in "
          f"{os.path.abspath(args.out_dir)}" + (f"; FAILED stages: {failures}" if failures else ""), file=sys.stderr)
    return 1 if failures or failed else 0


if __name__ == "__main__":
    sys.exit(main())
