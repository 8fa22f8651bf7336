"""One loop everywhere: a recording of the lockstep stack (motor_driver + joint_controller +
recorder over DDS, one process) and a virtual experiment (``shoulder-sim record``'s closed loop,
no DDS) with the same model, seed, experiment and clock origin agree sample for sample."""
import numpy as np
import pytest

from shoulder_ros.analysis.virtual_experiment import CONTROLLER_OPTIONS, run_experiment, write_bag
from shoulder_ros.io.bag_io import recording_from_bag
from shoulder_ros.nodes.harness import NodeSpec, Stack
from shoulder_ros.nodes.lockstep import LockstepStack

pytestmark = pytest.mark.ros

SEED = 3
DURATION_S = 0.8
EXPERIMENT = "chirp_pitch"
TOPICS = ("joint_states", "motor_driver/applied", "motor_commands")


def _stack_recording(tmp_path, domain, with_plant: bool):
    bag = tmp_path / ("stack_plant" if with_plant else "stack_emu")
    ctl = {"loop_mode": "stepped", "experiment": EXPERIMENT, "excitation_duration_s": DURATION_S,
           "excitation_seed": SEED, "excitation_delay_s": 0.0, **CONTROLLER_OPTIONS}
    if with_plant:
        nodes = [NodeSpec("plant_sim", {"model": "nominal", "seed": SEED, "sync": "lockstep", "loop_mode": "stepped"}),
                 NodeSpec("motor_driver", {"backend": "sim", "loop_mode": "stepped"})]
    else:
        nodes = [NodeSpec("motor_driver", {"backend": "emulator", "emulator_model": "nominal", "emulator_seed": SEED,
                                           "emulator_stepping": "lockstep", "loop_mode": "stepped"})]
    nodes += [NodeSpec("joint_controller", ctl),
              NodeSpec("recorder", {"output": str(bag), "topics": list(TOPICS)})]
    with Stack(nodes, domain_id=domain) as stack:
        lock = LockstepStack(stack)
        stack.spin_for(0.5)  # discovery of the recorder's subscriptions
        lock.run(int(round(DURATION_S * 1000)))
        dev = (stack.nodes["plant_sim"].device if with_plant else stack.nodes["motor_driver"].backend.device)
        origin = dev.origin_ns
        rec_node = stack.nodes["recorder"]
        n = int(round(DURATION_S * 1000))
        assert stack.spin_until(lambda: all(rec_node._counts[t] >= n for t in TOPICS), 30.0), rec_node._counts
    return recording_from_bag(bag, topics=TOPICS, zoh_topics=("motor_driver/applied", "motor_commands")), origin


@pytest.mark.parametrize("with_plant", [False, True], ids=["emulator", "plant_sim"])
def test_lockstep_stack_and_virtual_experiment_agree_sample_for_sample(tmp_path, ros_domain_id, with_plant):
    live, origin = _stack_recording(tmp_path, ros_domain_id, with_plant)
    data = run_experiment("nominal", EXPERIMENT, DURATION_S, SEED, origin_ns=origin)
    vbag = write_bag(data, tmp_path / "virtual", t0_ns=origin)
    virt = recording_from_bag(vbag, topics=TOPICS, zoh_topics=("motor_driver/applied", "motor_commands"))
    assert live.t.size == virt.t.size == data.t.size
    assert np.array_equal(live.t, virt.t)
    assert sorted(live.channels) == sorted(virt.channels)
    for name in live.channels:  # every joint's position, velocity and effort; applied; commands
        assert np.array_equal(live.channels[name], virt.channels[name]), name
    # and the experiment ran: the pitch followed the chirp (not a test of equal zeros)
    pitch = live.channels["joint_states/shoulder_pitch/position"]
    assert np.ptp(pitch) > np.radians(3.0)

