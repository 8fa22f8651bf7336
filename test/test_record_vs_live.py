"""One loop everywhere (issue 10, deliverable 1): a bag written by the ``shoulder-sim record``
command line and a bag recorded from the live stack (lockstep: the real nodes over DDS in one
process, one device step per cycle; ``nodes/lockstep.py``) with the same model, seed and
experiment agree sample for sample, bit for bit.

The command line has no origin option: its device clock starts at 0 s, the live device's at the
wall time of its start (about 1.8e9 s, where a float of seconds resolves 2.4e-7 s). Why the
records must still be identical (an argument from the code, not from a run): every quantity in the
cycle is a function of the same seeds, the same model and *differences* of integer-ns times:

- the device steps whole periods in integer ns from its origin (``sim/device.py``);
- the driver's velocity filter takes its sample times relative to its first integer stamp
  (``control/state_estimation.py``);
- the controller's times (excitation, state timeout, reference limiter) are integer ns since its
  first joint state, rounded once (``ControllerClock``, ``control/closed_loop.py``), in the node
  and in the virtual experiment alike; before that it evaluated the excitation at
  ``t_ns * 1e-9 - t_first`` in float seconds, 2.4e-7 s apart between the two origins: the torques
  differed by ~1e-5 N m and, where a motor angle lay that close to a count boundary, an encoder
  read one count apart, which the PD turned into a 0.08 N m difference (1 run in 3-4 failed);
- the one absolute float time left is the driver's watchdog (``t - last_command > 0.2 s``), fed
  every 1 ms here: 0.199 s of margin against a rounding of 2.4e-7 s.

So any difference at all is a real divergence of the two paths. Non-vacuous: the live origin is
checked to be at the wall epoch (where the old float time base differed), and a one-sample shift of
the live recording differs by far.
"""
import math
import subprocess
import sys

import numpy as np
import pytest

from shoulder_ros.analysis.virtual_experiment import CONTROLLER_OPTIONS
from shoulder_ros.io.bag_io import recording_from_bag
from shoulder_ros.nodes.harness import NodeSpec, Stack
from shoulder_ros.nodes.lockstep import LockstepStack

pytestmark = pytest.mark.ros

SEED = 3
DURATION_S = 0.8
EXPERIMENT = "chirp_pitch"
TOPICS = ("joint_states", "motor_driver/applied", "motor_commands")
ZOH = ("motor_driver/applied", "motor_commands")
N = int(round(DURATION_S * 1000))


def _live(tmp_path, domain):
    bag = tmp_path / "live"
    ctl = {"loop_mode": "stepped", "experiment": EXPERIMENT, "excitation_duration_s": DURATION_S,
           "excitation_seed": SEED, "excitation_delay_s": 0.0, **CONTROLLER_OPTIONS}
    nodes = [NodeSpec("motor_driver", {"backend": "emulator", "emulator_model": "nominal", "emulator_seed": SEED,
                                       "emulator_stepping": "lockstep", "loop_mode": "stepped"}),
             NodeSpec("joint_controller", ctl),
             NodeSpec("recorder", {"output": str(bag), "topics": list(TOPICS)})]
    with Stack(nodes, domain_id=domain) as stack:
        lock = LockstepStack(stack)
        stack.spin_for(0.5)  # the recorder's subscriptions matched
        lock.run(N)
        origin_ns = stack.nodes["motor_driver"].backend.device.origin_ns
        rec = stack.nodes["recorder"]
        assert stack.spin_until(lambda: all(rec.counts[t] >= N for t in TOPICS), 30.0), rec.counts
    return recording_from_bag(bag, topics=TOPICS, zoh_topics=ZOH), origin_ns


def _cli(tmp_path):
    bag = tmp_path / "virtual"
    subprocess.run([sys.executable, "-m", "shoulder_ros.sim_cli", "record", "--model", "nominal", "--experiment",
                    EXPERIMENT, "--duration", str(DURATION_S), "--seed", str(SEED), "--out", str(bag), "--quiet"],
                   check=True, timeout=600)
    return recording_from_bag(bag, topics=TOPICS, zoh_topics=ZOH)


def test_shoulder_sim_record_and_live_stack_agree_sample_for_sample(tmp_path, ros_domain_id):
    live, origin_ns = _live(tmp_path, ros_domain_id)
    virt = _cli(tmp_path)
    # the live device clock is at the wall epoch, where a float of seconds resolves no better than
    # 0.1 us (so the comparison covers the time-base difference the command line does not have)
    assert math.ulp(origin_ns * 1e-9) > 1e-7, origin_ns
    assert live.t.size == virt.t.size == N
    assert np.array_equal(live.t, virt.t)  # the same device-time grid from each origin
    assert sorted(live.channels) == sorted(virt.channels)
    assert len([c for c in live.channels if c.endswith("/effort")]) == 6  # applied, commanded, sensed
    differ = {c: int(np.count_nonzero(~((live.channels[c] == virt.channels[c])
                                        | (np.isnan(live.channels[c]) & np.isnan(virt.channels[c])))))
              for c in live.channels}
    assert not any(differ.values()), {c: n for c, n in differ.items() if n}
    for c in (c for c in live.channels if c.endswith("/effort")):  # the comparison can fail: one
        # sample of shift changes (nearly) every torque
        a, b = live.channels[c][1:], virt.channels[c][:-1]
        ok = ~(np.isnan(a) | np.isnan(b))
        assert np.count_nonzero(a[ok] != b[ok]) > 0.5 * np.count_nonzero(ok), c
    pitch = live.channels["joint_states/shoulder_pitch/position"]
    assert np.ptp(pitch) > np.radians(3.0)  # the experiment ran
    torque = live.channels["motor_commands/motor_right/effort"]
    assert np.nanmax(np.abs(torque)) > 0.1  # N m: the controller worked


def test_virtual_experiment_samples_do_not_depend_on_the_clock_origin():
    """Without DDS: the same virtual experiment with the device clock at 0 s and at a wall-clock
    epoch (where the old float time base put the excitation 2.4e-7 s apart) gives the same samples,
    bit for bit; only the origin differs."""
    from shoulder_ros.analysis.virtual_experiment import run_experiment

    origin_ns = 1_797_528_613_123_456_789
    assert math.ulp(origin_ns * 1e-9) > 1e-7
    a = run_experiment("nominal", EXPERIMENT, DURATION_S, SEED, origin_ns=0)
    b = run_experiment("nominal", EXPERIMENT, DURATION_S, SEED, origin_ns=origin_ns)
    assert b.origin_s == origin_ns * 1e-9 and a.origin_s == 0.0
    for name in ("t", "target_pos", "target_vel", "command", "applied", "position", "velocity", "effort"):
        assert np.array_equal(getattr(a, name), getattr(b, name), equal_nan=True), name
    assert np.ptp(a.position[:, 0]) > np.radians(3.0)  # the experiment ran
