"""plant_sim ``sync: command`` in real time: a set-point stream at 1 kHz (own deadline grid, real
jitter) or at 2 kHz (twice per period) slaves the plant's steps without making simulated time run
fast; without set-points the loop keeps stepping; /clock mode stays on the own clock."""
import time

import pytest
from sensor_msgs.msg import JointState

from node_helpers import Probe

pytestmark = pytest.mark.ros
ROS_DOMAIN_ID = 152


def drive(plant, probe, seconds, writes_per_period, stop_after_s=None):
    """Spin plant + probe as run_node does (EventsExecutor, LoopDriver) while the probe writes
    hw/current_setpoint on its own deadline grid; returns the wall time spanned (s)."""
    from shoulder_ros.nodes.common import PUB_QOS, LoopDriver, make_executor, rate_loops

    pub = probe.create_publisher(JointState, "hw/current_setpoint", PUB_QOS)
    msg = JointState(name=["motor_right", "motor_left"], effort=[0.1, -0.1])
    ex = make_executor([plant, probe], context=plant.context)
    drv = LoopDriver(ex, rate_loops([plant]))
    try:
        t_wait = time.monotonic() + 5.0
        while not pub.get_subscription_count() and time.monotonic() < t_wait:
            drv.spin_once(0.01)
        period = plant.dt_s / writes_per_period
        t0 = nxt = time.monotonic()
        end = t0 + seconds
        periods0 = plant.stepper.periods
        while (now := time.monotonic()) < end:
            if now >= nxt and (stop_after_s is None or now - t0 < stop_after_s):
                pub.publish(msg)
                nxt += period
                if now - nxt > 5 * period:  # the process stalled: restart the grid
                    nxt = now + period
            drv.spin_once(timeout_sec=max(0.0, min(nxt - time.monotonic(), 0.01)))
        return time.monotonic() - t0, plant.stepper.periods - periods0
    finally:
        drv.close()
        ex.shutdown()


def check_accounting(plant, wall_s, periods):
    st = plant.stepper
    assert st.steps + st.dropped + st.credit == st.periods
    assert -1 <= st.credit <= 1
    assert st.steps == plant.steps and plant.sim_time_s == pytest.approx(plant.steps * plant.dt_s)
    # the loop's periods are wall time (a grid restart after a long stall loses less than one)
    assert wall_s / plant.dt_s - 60 <= periods <= wall_s / plant.dt_s + 2, (wall_s, periods)


@pytest.mark.parametrize("writes_per_period", [1, 2])
def test_setpoints_slave_the_steps_and_keep_simulated_time(ros_context, writes_per_period):
    from shoulder_ros.nodes.plant_sim import PlantSim

    plant = PlantSim(context=ros_context, parameter_overrides={"model": "nominal"})
    probe = Probe(ros_context)
    try:
        assert plant.sync_mode == "command"
        wall, periods = drive(plant, probe, 3.0, writes_per_period)
        st = plant.stepper
        check_accounting(plant, wall, periods)
        assert st.command_steps > 0.5 * st.steps  # most steps ran on a set-point (load permitting)
        if writes_per_period == 2:
            assert st.latched > 0.3 * st.steps  # the second write of a period only latched
        assert plant.current_a.tolist() == [0.1, -0.1]
    finally:
        plant.destroy_node()
        probe.destroy_node()


def test_free_motion_continues_when_the_setpoints_stop(ros_context):
    from shoulder_ros.nodes.plant_sim import PlantSim

    plant = PlantSim(context=ros_context, parameter_overrides={"model": "nominal"})
    probe = Probe(ros_context)
    try:
        wall, periods = drive(plant, probe, 2.0, 1, stop_after_s=1.0)
        st = plant.stepper
        check_accounting(plant, wall, periods)
        assert st.command_steps > 0.3 * st.steps and st.free_steps > 0.3 * st.steps
    finally:
        plant.destroy_node()
        probe.destroy_node()


@pytest.mark.parametrize("overrides", [{"publish_clock": True}, {"realtime_factor": 2.0}, {"sync": "clock"}])
def test_clock_source_modes_step_on_the_own_clock(ros_context, overrides):
    from shoulder_ros.nodes.plant_sim import PlantSim

    plant = PlantSim(context=ros_context, parameter_overrides={"model": "nominal", **overrides})
    try:
        assert plant.sync_mode == "clock" and plant.stepper.mode == "clock"
    finally:
        plant.destroy_node()


def test_unknown_sync_mode_is_refused(ros_context):
    from shoulder_ros.nodes.plant_sim import PlantSim

    with pytest.raises(ValueError, match="sync"):
        PlantSim(context=ros_context, parameter_overrides={"sync": "fast"})
