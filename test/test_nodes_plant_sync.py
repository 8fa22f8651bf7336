"""plant_sim ``sync: command`` in real time: a set-point stream at 1 kHz (own deadline grid, real
jitter) or at 2 kHz (twice per period) slaves the plant's steps without making simulated time run
fast; without set-points the loop keeps stepping; /clock mode stays on the own clock."""
import time

import pytest
from sensor_msgs.msg import JointState

from node_helpers import Probe, catch_up

pytestmark = pytest.mark.ros
ROS_DOMAIN_ID = 152


COUNTERS = ("periods", "steps", "dropped", "command_steps", "free_steps", "latched")  # of SyncStepper


def drive(plant, probe, seconds, writes_per_period, stop_after_s=None, final_setpoint=False):
    """Spin plant + probe as run_node does (EventsExecutor, LoopDriver) while the probe writes
    hw/current_setpoint on its own deadline grid (for ``stop_after_s`` s if given) for ``seconds``.

    The run starts and ends with every passed deadline of the plant's loop served, so its periods
    are the wall time between (a stall just before the end otherwise left them behind). Returns a
    dict: ``wall`` (s), the stepper counters of the run (``run``, plus ``ticks``: loop ticks) and, with
    ``stop_after_s``, of the ``writing`` and ``silent`` phases; with ``final_setpoint`` the held
    current (``current_a``) once one more set-point was taken (a stall of more than
    setpoint_timeout_s legitimately drops it, so the run's last one may be gone)."""
    from shoulder_ros.nodes.contract import PUB_QOS
    from shoulder_ros.nodes.loop import LoopDriver, rate_loops
    from shoulder_ros.nodes.shutdown import make_executor

    pub = probe.create_publisher(JointState, "hw/current_setpoint", PUB_QOS)
    msg = JointState(name=["motor_right", "motor_left"], effort=[0.1, -0.1])
    ex = make_executor([plant, probe], context=plant.context)
    drv = LoopDriver(ex, rate_loops([plant]))
    def counters():
        st = plant.stepper
        return {"ticks": plant.loop.ticks, **{k: getattr(st, k) for k in COUNTERS}}

    def delta(after, before):
        return {k: after[k] - before[k] for k in before}

    def caught_up():
        """Every passed deadline of plant_sim's loop run; the instant by which they had."""
        return catch_up(drv, 5.0)

    try:
        t_wait = time.monotonic() + 5.0
        while not pub.get_subscription_count() and time.monotonic() < t_wait:
            drv.spin_once(0.01)
        period = plant.dt_s / writes_per_period
        t0 = nxt = caught_up()
        start = counters()
        stop = None
        end = t0 + seconds
        while (now := time.monotonic()) < end:
            writing = stop_after_s is None or now - t0 < stop_after_s
            if not writing and stop is None:
                stop = counters()
            if writing and now >= nxt:
                pub.publish(msg)
                nxt += period
                if now - nxt > 5 * period:  # the process stalled: restart the grid
                    nxt = now + period
            drv.spin_once(timeout_sec=max(0.0, min(nxt - time.monotonic(), 0.01)))
        t_end = caught_up()
        last = counters()
        out = {"wall": t_end - t0, "run": delta(last, start)}
        if stop is not None:
            out["writing"], out["silent"] = delta(stop, start), delta(last, stop)
        if final_setpoint:
            pub.publish(msg)
            t_wait = time.monotonic() + 5.0
            while plant.current_a.tolist() != [0.1, -0.1] and time.monotonic() < t_wait:
                drv.spin_once(0.01)
            out["current_a"] = plant.current_a.tolist()
        return out
    finally:
        drv.close()
        ex.shutdown()


def check_accounting(plant, out):
    st = plant.stepper
    assert st.steps + st.dropped + st.credit == st.periods
    assert -1 <= st.credit <= 1
    assert st.steps == plant.steps and plant.sim_time_s == pytest.approx(plant.steps * plant.dt_s)
    # the loop's periods are wall time: every deadline of the run was served (within one at either
    # end; a stall of more than RESYNC_PERIODS included: one tick reports it, the grid keeps its phase)
    wall_periods = out["wall"] / plant.dt_s
    periods = out["run"]["periods"]
    assert wall_periods - 2 <= periods <= wall_periods + 2, (out["wall"], periods)
    assert out["run"]["ticks"] >= 100  # the loop ran (1 kHz; at most 6 ticks per period catching up)


@pytest.mark.parametrize("writes_per_period", [1, 2])
def test_setpoints_slave_the_steps_and_keep_simulated_time(ros_context, writes_per_period):
    from shoulder_ros.nodes.plant_sim import PlantSim

    plant = PlantSim(context=ros_context, parameter_overrides={"model": "nominal"})
    probe = Probe(ros_context)
    try:
        assert plant.sync_mode == "command"
        out = drive(plant, probe, 3.0, writes_per_period, final_setpoint=True)
        check_accounting(plant, out)
        run = out["run"]
        # set-points ran steps (on an idle machine most: 0.9; with two CPU hogs and other work at a
        # load of 12 on two cores 0.28-0.32, the loop's own tick taking the step before a late
        # set-point); every set-point taken either ran a step or was latched (the books)
        assert run["command_steps"] > 0.2 * run["steps"]
        if writes_per_period == 2:
            assert run["latched"] > 0.3 * run["steps"]  # the second write of a period only latched
        assert out["current_a"] == [0.1, -0.1]  # the set-point's currents, by joint name
    finally:
        plant.destroy_node()
        probe.destroy_node()


def test_free_motion_continues_when_the_setpoints_stop(ros_context):
    from shoulder_ros.nodes.plant_sim import PlantSim

    plant = PlantSim(context=ros_context, parameter_overrides={"model": "nominal"})
    probe = Probe(ros_context)
    try:
        out = drive(plant, probe, 2.0, 1, stop_after_s=1.0)
        check_accounting(plant, out)
        writing, silent = out["writing"], out["silent"]
        assert writing["command_steps"] > 0.2 * writing["steps"]  # while set-points come, they run steps (load: see above)
        # once they stop, the loop steps by itself: no set-point steps (but the at most one in flight
        # and a spare), and every tick steps but a few: those within 1.5 periods of the last
        # set-point leave the step to it (2 on time; up to 1 + loop_max_catch_up when it was taken
        # during a catch-up burst), and one after its step ran a period ahead
        assert silent["command_steps"] <= 2 and silent["free_steps"] >= silent["steps"] - 2, silent
        assert silent["ticks"] >= 20 and silent["steps"] >= silent["ticks"] - 8, silent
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
