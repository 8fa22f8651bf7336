"""Proof under load (issue 10, deliverable 3): a bag recorded from the live stack while two CPU
hogs keep both cores of the machine busy is analysed like a user's recording.

The stack (plant_sim + motor_driver[sim] + joint_controller + recorder, free-running on the wall
clock, ``sync: command``) runs the virtual experiments' ``identification`` trajectory
(``control/experiments.py``, the controller of ``CONTROLLER_OPTIONS``: it compensates neither a
payload nor the spring's initial tension) for ``DURATION_S`` of its loop clock, in one process
(the ``shoulder-stack`` default) and in one process per node (``--multi-process``). The recorder
writes ``joint_states``, ``motor_driver/applied``, ``plant_sim/applied`` (the device's own report
of the torque each step used: the model input ``recording_from_bag`` takes) and ``diagnostics``
(the device's gap log, which ``recording_from_bag`` turns into ``bad_spans``). Then ``shoulder-analyze improve`` (the CLI, in
a process of its own, as a user runs it) starts from the nominal model:

- truth = nominal: the first diagnosis is ``no significant missing effect``;
- truth = nominal + a 0.7 kg tip payload hidden in the plant's model YAML: the first diagnosis
  is ``missing: payload``, the fitted ``payload_kg`` within 10 % of 0.7 kg, and the improved model
  leaves ``no significant missing effect``.

The hogs load the recording, not the analysis (its speed is not under test here). Each is a
process of its own, killed by its PID in a ``finally``. Long (4 recordings of ~30 s, 4 analyses):
``-m slow``.

State on 2026-12-17 (2 cores, two hogs, other work at load 3-9): FAILS in both layouts.
- multi_process, default scheduling: the plant dropped 6,553 steps (device clock 78 % of real
  time, consistent), but the driver's latest-value hardware link and the SCHED_OTHER recorder
  lost 85 % of the device samples (joint_states 3,422 of 22,682 periods): refused, the holes named.
- multi_process, loops SCHED_FIFO 50, recorder 40: 80-815 dropped steps, 55-60 stalls of 6-100 ms
  (1.6 % of the rows) spread over the run, so the single clean segment the check keeps is 12 %:
  refused. On that segment (--min-keep 0.1) a nominal plant scores 'unexplained residual' (74x
  floor on pitch, 18x larger at speed): the applied torques are misaligned in 18 % of the periods
  (the sensed current at t_k+1 does not match motor_driver/applied stamped t_k; 2,580 of 23,197
  applied stamps carry two or more set-points: the driver wrote again before it had the device's
  next sample, and which one the device used is not recorded).
- after plant_sim/applied (the device's report of the torque each step used, the reader's model
  input), same day, multi_process, SCHED_FIFO 50/40, three runs at load 5-10 from other work plus
  the hogs: still FAILS, for stalls, not alignment. The measured effort one period later equals
  the device's report on 100.0 % of the samples where both are in the bag (24,756 of a run's
  26,319 reports; 2,756 and 2,529 in two runs where the recorder lost 83 % of every topic); on the
  same bags the driver's record matches on 83-99 % of its single-valued stamps, and on stamps with
  several set-points (2-16 %) its first on 94-96 %, its last on 21-46 %. The best run: 156 bad spans
  (7-53 ms stalls, 298 dropped steps), longest clean segment 38 %: refused; on that segment
  (--min-keep 0.3) a nominal plant gives 'no significant missing effect' (residual / floor <= 1.44)
  with the device's report, 'unexplained residual' (up to 4.9x) with the driver's record alone.
- one_process: the plant ran 2 s of device time in 27 s (24,811 dropped steps): the one-process
  scheduling (issue 10, deliverable 4).

State at 16:30 the same day, final tree of that session: one_process both PASS; multi_process
nominal FAILS, refused: 1,387 of ~25,700 device reports lost (the recorder, SCHED_FIFO 40, did not
get the CPU for 3,000 executor events a second beside three SCHED_FIFO 50 loops and two hogs).

State at 19:25 the same day (recorder draining in batches; measurement-only holes masked from
scoring, not cut; comparison-only stalls reported as info): one_process both PASS (0.69996 kg);
multi_process nominal PASSES (17:52 and 19:25; the 18:20 run, before the masking, was refused for 5 small stalls),
multi_process payload FAILS in both runs: the recorder went 2.1 and 6.3 s without receiving
anything (receive-time gaps; the stack dropped 975 steps meanwhile) and lost 1,977 device reports
(541 in the other run): input holes, longest clean span 28 % (73 %: 0.69999 kg with --min-keep 0.7).
The recorder's own diagnostics in those bags: its process stalled 8.5 s while the plant dropped
~50 steps every second (RT throttling's signature: the FIFO tasks at the kernel's real-time budget,
the FIFO 40 recorder the lowest of them). With the recorder at the loops' priority (50, now the
test's setting), 19:40-19:45: multi_process payload PASSES twice (0.7, 0.70001 kg), nominal PASSES.
Whole file at 19:47-19:51: 3 passed, 1 FAILED: multi_process payload found 0.70009 kg and no
report was lost, but the improved model ended 'unexplained residual': the plant dropped ~50 steps
every second (979 in all) and the measured current matched the reported input one period later on
only 92.6 % of the samples (98.9-99.98 % in the passing runs), a misalignment the check does not
flag. So: one process passes; separate processes pass 3 of 4 payload-or-nominal runs at FIFO 50.

That misalignment was the bag reader's: joint_states skips of 1-4 samples (under the 5-period stall
rule) were interpolated and scored, 11.8 % of the rows of a loaded multi-process bag; on the measured
rows the current one period later matched the device's report on 99.996 %. Now they are measurement
holes (io/bag_io._skipped_samples, test_measurement_holes.py). Whole file at 20:55-20:59 and, on the
session's final tree, 22:01-22:05: 4 passed each (payload 0.70003 / 0.69986 kg and 0.69997 /
0.69998 kg, separate processes / one process; nominal 'no significant missing effect' in all).
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from contextlib import contextmanager
from pathlib import Path

import pytest

from shoulder_ros.analysis.diagnose import NO_MISSING
from shoulder_ros.analysis.virtual_experiment import CONTROLLER_OPTIONS
from shoulder_ros.model.parameters import config_dir

pytestmark = [pytest.mark.ros, pytest.mark.slow]

DURATION_S = 25.0  # s of the identification experiment (the hidden-effect matrix uses 20 s)
DELAY_S = 0.5  # s of hold before the experiment starts (the first samples are the rest posture)
SEED = 5
PAYLOAD_KG = 0.7
FIT_REL = 0.10  # |fitted / hidden - 1| (the deliverable's 10 %)
HOGS = 2  # one per core of this 2-core machine
#: plant_sim/applied: the device's own report of the torque each step used, the model input the
#: reader prefers (the driver's motor_driver/applied is kept for comparison)
TOPICS = ("joint_states", "motor_driver/applied", "plant_sim/applied", "diagnostics")
PROJECT = Path(__file__).resolve().parents[1]
#: SCHED_FIFO priority of the loop nodes and the recorder, the README's real-time settings;
#: LIVE_PROOF_RT=0 runs them under the default scheduler (see the module docstring for both)
REALTIME_PRIORITY = int(os.environ.get("LIVE_PROOF_RT", "50"))


@contextmanager
def cpu_hogs(n: int = HOGS):
    """``n`` busy-looping processes (one core each), stopped by their PIDs on exit."""
    procs = [subprocess.Popen([sys.executable, "-c", "while True: pass"], stdin=subprocess.DEVNULL)
             for _ in range(n)]
    try:
        # the hogs are normal processes whatever this one's scheduling (a FIFO parent's children
        # inherit SCHED_FIFO: two FIFO hogs held both cores and the run hung for 25 min)
        for p in procs:
            os.sched_setscheduler(p.pid, os.SCHED_OTHER, os.sched_param(0))
        time.sleep(0.5)
        assert all(p.poll() is None for p in procs), "a CPU hog did not start"
        yield [p.pid for p in procs]
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
        for p in procs:
            p.wait(timeout=10)


def _truth_yaml(tmp_path: Path, payload_kg: float | None) -> str:
    if payload_kg is None:
        return "nominal"
    path = tmp_path / "truth_payload.yaml"
    path.write_text("model: shoulder\nname: truth_hidden_payload\neffects:\n  rotor_inertia: {}\n"
                    f"  joint_limits: {{}}\n  payload: {{payload_kg: {payload_kg}}}\n", encoding="utf-8")
    return str(path)


def record_live(tmp_path: Path, domain_id: int, layout: str, model: str) -> tuple[Path, dict]:
    """Record the live stack running the experiment under two CPU hogs; returns the bag and the
    last diagnostics values per node seen by a probe in the test's process."""
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.node import Node

    from shoulder_ros.nodes.harness import NodeSpec, Stack

    bag = tmp_path / f"live_{layout}"
    ctl = {"experiment": "identification", "excitation_duration_s": DURATION_S, "excitation_seed": SEED,
           "excitation_delay_s": DELAY_S, **CONTROLLER_OPTIONS}
    rt = {"realtime_priority": REALTIME_PRIORITY} if REALTIME_PRIORITY else {}
    nodes = [NodeSpec("plant_sim", {"model": model, "seed": SEED, **rt}),
             NodeSpec("motor_driver", {"backend": "sim", **rt}),
             NodeSpec("joint_controller", {**ctl, **rt}),
             NodeSpec("recorder", {"output": str(bag), "topics": list(TOPICS),
                                   **({"realtime_priority": REALTIME_PRIORITY} if REALTIME_PRIORITY else {})})]
    last: dict[str, dict] = {}

    def on_diag(msg):
        for st in msg.status:
            last[st.name] = {kv.key: kv.value for kv in st.values}

    def state(prefix: str) -> dict:
        return next((v for k, v in last.items() if k.startswith(prefix)), {})

    with cpu_hogs():
        with Stack(nodes, mode=layout, domain_id=domain_id) as stack:
            probe = Node("live_proof_probe", context=stack.context)
            probe.create_subscription(DiagnosticArray, "diagnostics", on_diag, 50)
            stack.add_node(probe)
            # node processes start slowly under the hogs (imports, numba cache): minutes at most
            done = stack.spin_until(lambda: state("joint_controller").get("excitation_state") == "done",
                                    DURATION_S + 300.0)
            assert done, f"the experiment did not finish: {last}"
            stack.spin_for(0.5)
    return bag, last


def analyze(bag: Path, out_json: Path) -> dict:
    """``shoulder-analyze improve BAG --model nominal.yaml --json OUT`` in its own process."""
    nominal = os.path.join(config_dir(), "models", "nominal.yaml")
    cmd = [sys.executable, "-m", "shoulder_ros.analysis.cli", "improve", str(bag), "--model", nominal,
           "--json", str(out_json)]
    res = subprocess.run(cmd, cwd=PROJECT, capture_output=True, text=True, timeout=1800)
    assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-3000:]
    print(res.stdout[-4000:])
    return json.loads(out_json.read_text(encoding="utf-8"))


def input_alignment(bag: Path) -> dict[str, float]:
    """Share of samples on which the measured motor effort one period later (K_t x sensed current,
    ``joint_states`` at t_k+1) equals the model input held at t_k within 4 sigma of the current
    sensor's noise (robot.yaml ``current_noise_a``; nominal plant: an ideal current amplifier), for
    the reader's input (the device's report when recorded) and the driver's record alone: printed,
    the evidence of which input the plant used."""
    import numpy as np

    from shoulder_ros.io.bag_io import recording_from_bag
    from shoulder_ros.model.parameters import load_robot_parameters

    robot = load_robot_parameters()
    tol = 4.0 * robot.sensors.current_noise_a * robot.motor.torque_constant_nm_per_a
    out = {}
    for name, prefer in (("input", True), ("driver", False)):
        rec = recording_from_bag(bag, prefer_device_applied=prefer)
        ok = []
        for m in ("motor_right", "motor_left"):
            u = rec.channels[f"motor_driver/applied/{m}/effort"]
            y = rec.channels[f"joint_states/{m}/effort"]
            ok.append(np.abs(y[1:] - u[:-1]) <= tol)
        out[f"{name}:{rec.input_topic}"] = float(np.mean(ok[0] & ok[1]))
    return out


def _fitted(out: dict, effect: str, param: str) -> float | None:
    return next((p["value"] for s in out.get("steps", [])[1:] if s.get("effect") == effect
                 for p in s.get("params", []) if p.get("name") == param), None)


@pytest.mark.parametrize("layout", ["multi_process", "one_process"])
@pytest.mark.parametrize("payload_kg", [None, PAYLOAD_KG], ids=["nominal", "payload_0.7kg"])
def test_live_bag_under_load_diagnosed(tmp_path, ros_domain_id, layout, payload_kg):
    bag, diag = record_live(tmp_path, ros_domain_id, layout, _truth_yaml(tmp_path, payload_kg))
    plant = next((v for k, v in diag.items() if k.startswith("plant_sim")), {})
    print(f"{layout}: plant dropped_steps {plant.get('dropped_steps')}, sim_time_s {plant.get('sim_time_s')}")

    from shoulder_ros.io.bag_io import recording_from_bag

    rec = recording_from_bag(bag)  # the analysis's own view of the bag: one time base, spans named
    # the controller plays the experiment on its wall clock; a plant that cannot keep real time
    # slows its device clock (dropped steps), so the bag spans less device time than DURATION_S,
    # every sample consistent: under two hogs the device ran 75-80 % of real time
    span = rec.t[-1] - rec.t[0]
    assert span >= 0.5 * DURATION_S, (span, rec.meta["topic_time_ranges"])
    print(f"{layout}: {rec.t.size} samples, bad spans {len(rec.meta['bad_spans'])}: {rec.meta['bad_spans'][:5]}")
    print(f"{layout}: model input {rec.meta['input']}")
    print(f"{layout}: measured effort at t_k+1 = input at t_k on {input_alignment(bag)} of the samples")
    from shoulder_ros.analysis.data_check import check_recording

    chk = check_recording(rec)  # the product's alignment check (input_misaligned), printed only
    lines = [f.line() for f in chk.findings if f.code == "input_misaligned"] or ["no input_misaligned finding"]
    per = (chk.thresholds.get("input_alignment") or {}).get("per_joint") or {}
    print(f"{layout}: data check input alignment (lag, gain, sigma N m) "
          f"{ {j: (v['lag'], round(v['gain'], 4), round(v['sigma'], 5)) for j, v in per.items()} }: " + "; ".join(lines))
    keep = os.environ.get("LIVE_PROOF_KEEP")  # a directory to keep the bag in (for a look afterwards)
    if keep:
        import shutil

        shutil.copytree(bag, Path(keep) / f"{layout}_{'nominal' if payload_kg is None else 'payload'}",
                        dirs_exist_ok=True)
    assert rec.input_topic == "plant_sim/applied", rec.meta["input"]  # the device's report was recorded

    out = analyze(bag, tmp_path / "improve.json")
    steps = out["steps"]
    first = steps[0]["verdict"]
    if payload_kg is None:
        assert first == NO_MISSING, (first, out.get("floor_ratio"), out.get("first_ranking", [])[:2])
        assert out["verdict"] == NO_MISSING
    else:
        fitted = _fitted(out, "payload", "payload_kg")
        print(f"{layout}: payload fitted {fitted} kg (hidden {payload_kg} kg)")
        assert first == "missing: payload", (first, out.get("floor_ratio"))
        assert fitted is not None and abs(fitted / payload_kg - 1.0) <= FIT_REL, fitted
        assert out["verdict"] == NO_MISSING, out["verdict"]
