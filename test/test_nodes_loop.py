"""Closed loop in one executor: plant_sim + motor_driver (sim backend) + joint_controller tracks a
step; the swap test runs the same controller and kinematics against the emulator backend with the
``full`` model.

Claim tested: after a step of (0.30, -0.20) rad the link is within 0.01 rad of the target 3 s of
simulated time later and stays there (peak-to-peak < 0.005 rad over the next 0.5 s). Times are
simulated time: the simulator drops steps rather than integrate open-loop when the machine is
loaded, so a loaded run is slower in wall time but the same physics.
"""

import numpy as np
import pytest
from geometry_msgs.msg import PoseStamped
from sensor_msgs.msg import JointState

from node_helpers import Probe, make_executor, shutdown, spin_until
from shoulder_ros.model.kinematics import tip_position

pytestmark = pytest.mark.ros
ROS_DOMAIN_ID = 140

TARGET = (0.30, -0.20)  # rad
TOL_RAD = 0.01  # steady-state tolerance (the nominal plant has no spring F_i the controller compensates)
SETTLE_S = 3.0  # simulated s; unloaded it settles in about 0.8 s, the margin covers executor stalls
CONTROLLER = {"kp_nm_per_rad": [200.0, 160.0], "kd_nm_s_per_rad": [4.0, 3.0], "feedback": "motor"}


def _run(ctx, backend_nodes, probe_true_state: bool, sim_time):
    """Step the target; settle and observe windows in *simulated* time (``sim_time()``), so a loaded
    machine (the simulator drops steps rather than run open-loop) slows the test, not the physics."""
    from shoulder_ros.nodes.joint_controller import JointController
    from shoulder_ros.nodes.kinematics import Kinematics

    ctl = JointController(context=ctx, parameter_overrides=CONTROLLER)
    kin = Kinematics(context=ctx)
    probe = Probe(ctx)
    probe.listen("joint_states", JointState)
    probe.listen("end_effector/pose", PoseStamped)
    if probe_true_state:
        probe.listen("plant_sim/true_state", JointState)
    pub = probe.create_publisher(JointState, "joint_command", 10)
    nodes = [*backend_nodes, ctl, kin, probe]
    ex = make_executor(ctx, *nodes)
    try:
        assert spin_until(ex, lambda: pub.get_subscription_count() > 0 and len(probe.msgs["joint_states"]) > 50, 20.0)
        pub.publish(JointState(name=["shoulder_pitch", "shoulder_yaw"], position=list(TARGET)))
        t_cmd = sim_time()
        assert spin_until(ex, lambda: sim_time() >= t_cmd + SETTLE_S, 30.0)
        n0 = len(probe.msgs["joint_states"])
        t_win = sim_time()
        assert spin_until(ex, lambda: sim_time() >= t_win + 0.5, 30.0)  # the settled window
        win = np.array([m.position[:2] for _, m in probe.msgs["joint_states"][n0:]])
        assert len(win) > 50
        true = None
        if probe_true_state:
            ts = probe.last("plant_sim/true_state")
            idx = {n: i for i, n in enumerate(ts.name)}
            true = np.array([ts.position[idx["shoulder_pitch/position"]], ts.position[idx["shoulder_yaw/position"]]])
        pose = probe.last("end_effector/pose").pose.position
        info = {n.get_name(): n.loop.stats() for n in backend_nodes + [ctl] if hasattr(n, "loop")}
        info["win_first_last"] = (win[0].round(4).tolist(), win[-1].round(4).tolist())
        return win, true, np.array([pose.x, pose.y, pose.z]), info
    finally:
        shutdown(ex, *nodes)


def test_step_tracking_sim_backend_nominal_plant(ros_context):
    from shoulder_ros.nodes.motor_driver import MotorDriver
    from shoulder_ros.nodes.plant_sim import PlantSim

    plant = PlantSim(context=ros_context, parameter_overrides={"model": "nominal", "true_state_every": 1})
    drv = MotorDriver(context=ros_context, parameter_overrides={"backend": "sim"})
    win, true, tip, info = _run(ros_context, [plant, drv], True, lambda: plant.sim_time_s)
    info["dropped_steps"] = plant.dropped_steps
    assert np.abs(win - TARGET).max() < TOL_RAD, info
    assert np.abs(true - TARGET).max() < TOL_RAD, true
    assert np.ptp(win, axis=0).max() < 0.005, info  # settled: no oscillation in the last 0.5 s
    assert tip == pytest.approx(tip_position(*win[-1], 0.315), abs=2e-3)


def test_swap_emulator_backend_full_model(ros_context):
    """Same controller and kinematics parameters, the driver's in-process emulator running ``full``."""
    from shoulder_ros.nodes.motor_driver import MotorDriver

    drv = MotorDriver(context=ros_context, parameter_overrides={"backend": "emulator", "emulator_model": "full"})
    assert drv.backend.cfg.name == "full" and drv.backend.device.plant.flexible
    win, _, tip, info = _run(ros_context, [drv], False, lambda: drv.backend.sim_time_s)
    info["dropped_steps"] = drv.backend.dropped_steps
    assert np.abs(win - TARGET).max() < TOL_RAD, info
    assert np.ptp(win, axis=0).max() < 0.005, info
    assert tip == pytest.approx(tip_position(*win[-1], 0.315), abs=2e-3)
