"""Closed loop over DDS: plant_sim + motor_driver (sim backend) + joint_controller + kinematics
track a step; the swap test runs the same controller and kinematics against the emulator backend
with the ``full`` model.

Claim tested: after a step of (0.30, -0.20) rad the link is within 0.01 rad of the target 2 s of
device time later and stays there (peak-to-peak < 0.005 rad over the next 0.5 s), and the
kinematics node's tip pose is the tip of the measured posture. The stack runs in lockstep
(:mod:`shoulder_ros.nodes.lockstep`: the real nodes and messages, one device step per cycle), so
the physics checked is the same on an idle machine and one with two CPU hogs (the live loop's
timing on a loaded machine is covered by its own accounting: test_nodes_clock, test_nodes_plant_sync).
"""

import numpy as np
import pytest
from geometry_msgs.msg import PoseStamped
from rclpy.node import Node
from sensor_msgs.msg import JointState

from shoulder_ros.model.kinematics import tip_position
from shoulder_ros.nodes.harness import NodeSpec, Stack
from shoulder_ros.nodes.lockstep import LockstepStack

pytestmark = pytest.mark.ros

TARGET = (0.30, -0.20)  # rad
TOL_RAD = 0.01  # steady-state tolerance (the nominal plant has no spring F_i the controller compensates)
SETTLE_CYCLES = 2000  # 2 s of device time at 1 kHz; unloaded it settles in about 0.8 s
WINDOW_CYCLES = 500
CONTROLLER = {"kp_nm_per_rad": [200.0, 160.0], "kd_nm_s_per_rad": [4.0, 3.0], "feedback": "motor",
              "loop_mode": "stepped"}


def _run(domain, device_nodes, device):
    """Step the target; settle and observe over lockstep cycles; returns the window of measured
    (pitch, yaw) and the kinematics node's last tip position."""
    with Stack([*device_nodes, NodeSpec("joint_controller", CONTROLLER), NodeSpec("kinematics")],
               domain_id=domain) as stack:
        lock = LockstepStack(stack)
        ctl = stack.nodes["joint_controller"]
        probe = Node("loop_probe", context=stack.context)
        poses = []
        probe.create_subscription(PoseStamped, "end_effector/pose", poses.append, 10)
        pub = probe.create_publisher(JointState, "joint_command", 10)
        stack.add_node(probe)
        lock.run(50)
        assert stack.spin_until(lambda: pub.get_subscription_count() > 0, 20.0)
        pub.publish(JointState(name=["shoulder_pitch", "shoulder_yaw"], position=list(TARGET)))
        assert stack.spin_until(lambda: ctl.target is not None and np.allclose(ctl.target, TARGET), 20.0)
        lock.run(SETTLE_CYCLES)
        win = []
        for _ in range(WINDOW_CYCLES):
            lock.step()
            win.append(np.array(ctl.feedback.link_position_rad, dtype=float)
                       if ctl.pd.feedback == "link" else ctl.pd.measured(ctl.feedback)[0])
        n_pose = len(poses)
        for _ in range(200):  # kinematics answers joint_states at up to max_rate_hz: a pose of the final posture
            if len(poses) > n_pose:
                break
            lock.step()
        assert len(poses) > n_pose
        p = poses[-1].pose.position
        return np.array(win), np.array([p.x, p.y, p.z]), device(stack)


def test_step_tracking_sim_backend_nominal_plant(ros_domain_id):
    nodes = [NodeSpec("plant_sim", {"model": "nominal", "sync": "lockstep", "loop_mode": "stepped"}),
             NodeSpec("motor_driver", {"backend": "sim", "loop_mode": "stepped"})]
    win, tip, (true, steps) = _run(ros_domain_id, nodes, lambda st: (
        np.array([st.nodes["plant_sim"].signals["shoulder_pitch/position"],
                  st.nodes["plant_sim"].signals["shoulder_yaw/position"]]), st.nodes["plant_sim"].steps))
    assert steps >= SETTLE_CYCLES + WINDOW_CYCLES  # one plant step per cycle, none dropped
    assert np.abs(win - TARGET).max() < TOL_RAD, win[[0, -1]]
    assert np.abs(true - TARGET).max() < TOL_RAD, true
    assert np.ptp(win, axis=0).max() < 0.005, np.ptp(win, axis=0)  # settled: no oscillation in the last 0.5 s
    assert tip == pytest.approx(tip_position(*win[-1], 0.315), abs=2e-3)


def test_swap_emulator_backend_full_model(ros_domain_id):
    """Same controller and kinematics parameters, the driver's in-process emulator running ``full``."""
    nodes = [NodeSpec("motor_driver", {"backend": "emulator", "emulator_model": "full",
                                       "emulator_stepping": "lockstep", "loop_mode": "stepped"})]
    win, tip, (cfg, flexible) = _run(ros_domain_id, nodes, lambda st: (
        st.nodes["motor_driver"].backend.cfg.name, st.nodes["motor_driver"].backend.device.plant.flexible))
    assert cfg == "full" and flexible
    assert np.abs(win - TARGET).max() < TOL_RAD, win[[0, -1]]
    assert np.ptp(win, axis=0).max() < 0.005, np.ptp(win, axis=0)
    assert tip == pytest.approx(tip_position(*win[-1], 0.315), abs=2e-3)
