"""motor_driver: watchdog, enable/disable, refused commands on both command topics, and
``motor_driver/applied`` equal to what the hardware got (emulator and sim backends), stamped on the
device clock."""
import math
import time

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray
from std_srvs.srv import SetBool

from node_helpers import Probe, make_executor, shutdown, spin_for, spin_until

pytestmark = pytest.mark.ros
ROS_DOMAIN_ID = 142
MOTORS = ["motor_right", "motor_left"]


@pytest.fixture
def rig(ros_context):
    from shoulder_ros.nodes.motor_driver import MotorDriver

    drv = MotorDriver(context=ros_context, parameter_overrides={
        "backend": "emulator", "emulator_model": "nominal", "watchdog_timeout_s": 0.2, "torque_limit_nm": 1.0,
        "diagnostics_period_s": 0.2})
    probe = Probe(ros_context)
    probe.listen("motor_driver/applied", JointState)
    probe.listen("joint_states", JointState)
    probe.listen("diagnostics", DiagnosticArray)
    pub_js = probe.create_publisher(JointState, "motor_commands", 10)
    pub_arr = probe.create_publisher(Float64MultiArray, "effort_controller/commands", 10)
    ex = make_executor(ros_context, drv, probe)
    drv.write_log = log_writes(drv)
    assert spin_until(ex, lambda: pub_js.get_subscription_count() and pub_arr.get_subscription_count()
                      and probe.msgs["motor_driver/applied"], 10.0)
    yield drv, probe, pub_js, pub_arr, ex
    shutdown(ex, drv, probe)


def log_writes(drv) -> list:
    """Every hardware write of the driver's loop as (node-clock time it decided at, torque): the
    loop's own accounting, which the watchdog and the enable state act on."""
    log = []
    write = drv.core.write

    def logged(t_s):
        out = write(t_s)
        log.append((t_s, list(out.torque_nm)))
        return out
    drv.core.write = logged
    return log


def applied(probe):
    return list(probe.last("motor_driver/applied").effort)


def stamp_s(msg) -> float:
    """Header stamp (s)."""
    return msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9


def send_until(ex, probe, publish, expect, timeout=10.0):
    """Keep commanding (like a controller) until the applied torque equals ``expect``."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        publish()
        spin_for(ex, 0.01)
        if applied(probe) == pytest.approx(expect, abs=1e-12):
            return True
    return False


def test_commands_limits_and_watchdog(rig):
    drv, probe, pub_js, pub_arr, ex = rig
    assert applied(probe) == [0.0, 0.0]  # no command yet: watchdog holds zero
    # names in any order; the limit (1 N m) clips
    assert send_until(ex, probe, lambda: pub_js.publish(JointState(name=["motor_left", "motor_right"],
                                                                    effort=[0.3, 2.5])), [1.0, 0.3])
    assert send_until(ex, probe, lambda: pub_arr.publish(Float64MultiArray(data=[-0.2, 0.1])), [-0.2, 0.1])
    # the emulated device got exactly the applied torque (its held current times K_t): compared
    # once the probe has the driver's latest write (a stall may have tripped the watchdog meanwhile)
    spin_for(ex, 0.02)
    assert spin_until(ex, lambda: applied(probe) == list(drv.last_applied), 10.0)
    assert np.array(drv.backend.device.current_a) * drv.kt == pytest.approx(applied(probe), abs=1e-12)
    # every applied torque is stamped with the device time it starts to act at: a point of the
    # emulated device's step grid (origin + k dt, as the joint_states samples), in order
    dev = drv.backend.device
    stamps = np.array([stamp_s(m) for _, m in probe.msgs["motor_driver/applied"]])
    k = (stamps - dev.origin_s) / dev.dt_s
    assert np.all(np.abs(k - np.rint(k)) < 1e-3) and np.all(np.diff(stamps) >= 0)
    js = np.array([stamp_s(m) for _, m in probe.msgs["joint_states"]])
    kj = (js - dev.origin_s) / dev.dt_s
    assert np.all(np.abs(kj - np.rint(kj)) < 1e-3)
    # stop commanding: the watchdog zeroes the torque once the last valid command is older than the
    # timeout. Checked on the loop's own write log (the node-clock time each write decided at)
    # against the watchdog's own deadline: no wall-clock window.
    assert spin_until(ex, lambda: applied(probe) == [0.0, 0.0], 10.0)
    wd = drv.supervisor.watchdog
    assert wd.trips >= 1
    deadline = wd.last_feed_s + wd.timeout_s
    log = drv.write_log
    assert spin_until(ex, lambda: sum(t > deadline for t, _ in log) >= 5, 10.0)
    after = [(t, e) for t, e in log if t >= wd.last_feed_s]  # from the write of the last command on
    rel = [(round(t - deadline, 4), e) for t, e in after]  # for the messages below
    assert after[0][1] == [-0.2, 0.1], rel  # the write on arrival of the last command
    assert all(e == [-0.2, 0.1] for t, e in after if t <= deadline), rel  # the last command until the deadline
    assert all(e == [0.0, 0.0] for t, e in after if t > deadline), rel  # zero after it (nothing re-arms it)
    t_zero = min(t for t, _ in after if t > deadline)
    # reported: every diagnostics collected after the first zero write says so
    def diags_after():
        return [m for _, m in probe.msgs["diagnostics"] if stamp_s(m) >= t_zero]
    assert spin_until(ex, diags_after, 10.0)
    for m in diags_after():
        st = m.status[0]
        kv = {v.key: v.value for v in st.values}
        assert kv["watchdog_expired"] == "True" and "watchdog" in st.message, (kv, st.message)


@pytest.mark.parametrize("bad", ["nan", "inf", "unknown", "size_names", "size_array_short", "size_array_long",
                                 "nan_array", "inf_array"])
def test_bad_commands_are_refused(rig, bad):
    drv, probe, pub_js, pub_arr, ex = rig
    good = [0.25, -0.15]
    msgs = {
        "nan": (pub_js, JointState(name=MOTORS, effort=[math.nan, 0.1])),
        "inf": (pub_js, JointState(name=MOTORS, effort=[0.1, math.inf])),
        "unknown": (pub_js, JointState(name=["motor_right", "elbow"], effort=[0.1, 0.1])),
        "size_names": (pub_js, JointState(name=MOTORS, effort=[0.1])),
        "size_array_short": (pub_arr, Float64MultiArray(data=[0.1])),
        "size_array_long": (pub_arr, Float64MultiArray(data=[0.1, 0.1, 0.1])),
        "nan_array": (pub_arr, Float64MultiArray(data=[math.nan, 0.1])),
        "inf_array": (pub_arr, Float64MultiArray(data=[0.1, -math.inf])),
    }
    pub, msg = msgs[bad]
    # good commands, then one distinct good command: once it is applied, no earlier good command is
    # still in flight (one publisher, in order, depth-1 queue), so nothing but bad commands follows
    assert send_until(ex, probe, lambda: pub_arr.publish(Float64MultiArray(data=[0.2, -0.1])), [0.2, -0.1])
    i0 = len(probe.msgs["motor_driver/applied"])
    pub_arr.publish(Float64MultiArray(data=good))
    assert spin_until(ex, lambda: any(list(m.effort) == good for _, m in probe.msgs["motor_driver/applied"][i0:]),
                      10.0)
    i0 = len(probe.msgs["motor_driver/applied"])
    feed0 = drv.supervisor.watchdog.last_feed_s
    rejected0 = drv.supervisor.rejected
    # a stream of bad commands: never applied, and they do not feed the watchdog, which therefore
    # expires (with valid commands instead the torque would stay and this would time out)
    done = lambda: drv.supervisor.rejected > rejected0 and applied(probe) == [0.0, 0.0]  # noqa: E731
    deadline = time.monotonic() + 10.0
    while not done() and time.monotonic() < deadline:
        pub.publish(msg)
        spin_for(ex, 0.01)
        eff = applied(probe)
        assert all(math.isfinite(v) for v in eff)
        assert eff in (good, [0.0, 0.0])
    assert done(), (drv.supervisor.rejected - rejected0, applied(probe))
    assert all(list(m.effort) in (good, [0.0, 0.0]) for _, m in probe.msgs["motor_driver/applied"][i0:])
    assert drv.supervisor.watchdog.last_feed_s == feed0  # bad commands are not "valid commands"
    assert drv.supervisor.last_reject_reason


def test_enable_disable_service(rig, ros_context):
    drv, probe, pub_js, pub_arr, ex = rig
    cli = probe.create_client(SetBool, "motor_driver/enable")
    assert spin_until(ex, cli.service_is_ready, 5.0)

    def call(flag):
        fut = cli.call_async(SetBool.Request(data=flag))
        assert spin_until(ex, fut.done, 10.0)
        return fut.result()

    cmd = lambda: pub_arr.publish(Float64MultiArray(data=[0.4, 0.2]))  # noqa: E731
    assert send_until(ex, probe, cmd, [0.4, 0.2])
    assert call(False).success and not drv.supervisor.enabled
    # every write from now on (decided after the service ran, the loop's own log) must be zero
    n_off = len(drv.write_log)
    def after_off():
        return [e for _, e in drv.write_log[n_off:]]
    # commands keep coming and are accepted (each written on arrival, where the watchdog has just
    # been fed, so only the disable can zero them): output stays zero
    accepted0 = drv.supervisor.accepted
    deadline = time.monotonic() + 10.0
    while not (drv.supervisor.accepted >= accepted0 + 20 and len(after_off()) >= 20) and time.monotonic() < deadline:
        cmd()
        spin_for(ex, 0.01)
    assert drv.supervisor.accepted >= accepted0 + 20 and len(after_off()) >= 20
    assert all(e == [0.0, 0.0] for e in after_off()), after_off()
    assert applied(probe) == [0.0, 0.0] and drv.backend.device.enabled is False and drv.backend.state == "inactive"
    assert call(True).success
    assert send_until(ex, probe, cmd, [0.4, 0.2])


def test_sim_backend_applied_equals_setpoint_times_kt(ros_context):
    from shoulder_ros.nodes.motor_driver import MotorDriver
    from shoulder_ros.nodes.plant_sim import PlantSim

    plant = PlantSim(context=ros_context, parameter_overrides={"model": "nominal"})
    drv = MotorDriver(context=ros_context, parameter_overrides={"backend": "sim", "torque_limit_nm": 0.5})
    probe = Probe(ros_context)
    probe.listen("motor_driver/applied", JointState)
    probe.listen("hw/current_setpoint", JointState)
    probe.listen("joint_states", JointState)
    pub = probe.create_publisher(Float64MultiArray, "effort_controller/commands", 10)
    ex = make_executor(ros_context, plant, drv, probe)
    try:
        assert spin_until(ex, lambda: pub.get_subscription_count() and probe.msgs["joint_states"], 10.0)
        for k in range(100):
            pub.publish(Float64MultiArray(data=[0.8 * math.sin(0.1 * k), 0.01 * k]))
            spin_for(ex, 0.005)
        # a loaded machine takes fewer writes in that time: keep commanding until there are enough
        k_last = 99
        assert spin_until(ex, lambda: (pub.publish(Float64MultiArray(data=[0.8 * math.sin(0.1 * k_last), 0.01 * k_last]))
                                       or len(probe.msgs["hw/current_setpoint"]) > 120), 60.0)
        spin_for(ex, 0.05)
        app = {tuple(m.effort) for _, m in probe.msgs["motor_driver/applied"]}
        sp = [tuple(drv.kt * np.array(m.effort)) for _, m in probe.msgs["hw/current_setpoint"]]
        assert len(sp) > 100
        assert max(max(abs(a) for a in s) for s in sp) == pytest.approx(0.5)  # the limit acted
        # every set-point sent to the plant is exactly an applied torque / K_t
        assert all(any(np.allclose(s, a, rtol=0, atol=1e-12) for a in app) for s in sp[-50:])
        # and the plant runs on them (K_t of driver and plant agree). The last command keeps coming
        # while this is checked: a stall of the executor longer than setpoint_timeout_s (0.1 s)
        # zeroes the plant's current until the next set-point (the likely cause of one failure of
        # the old one-shot check in a full suite run, current 0 against applied (-0.37, 0.5)), and
        # the driver's watchdog (0.2 s) would zero both, which a non-zero applied torque rules out.
        def plant_runs_on_applied():
            pub.publish(Float64MultiArray(data=[0.8 * math.sin(0.1 * 99), 0.01 * 99]))
            spin_for(ex, 0.005)
            return (bool(np.any(drv.last_applied != 0.0))
                    and np.allclose(plant.current_a * plant.kt, drv.last_applied, rtol=0, atol=1e-12))
        assert any(plant_runs_on_applied() for _ in range(200)), (plant.current_a * plant.kt, drv.last_applied)
        assert drv.last_applied == pytest.approx([0.8 * math.sin(9.9), 0.5], abs=1e-12)  # the clipped last command
    finally:
        shutdown(ex, plant, drv, probe)


def test_tick_does_not_write_over_a_command_that_came_since_the_last_tick(ros_context):
    """The driver's tick writes the supervisor's output only when commands stopped: no command
    written since its previous tick and none for 1.5 periods. A tick run late (a one-process round
    after a stall) saw the last write more than 1.5 periods ago although the controller had sent
    one since the previous tick, wrote the old command and took the plant's step with it."""
    from shoulder_ros.nodes.motor_driver import MotorDriver

    drv = MotorDriver(context=ros_context, parameter_overrides={"backend": "emulator", "emulator_model": "nominal"})
    try:
        log = log_writes(drv)
        drv._tick(0.0, 1)  # no command yet: the tick writes (the watchdog's zero torque)
        assert len(log) == 1
        msg = JointState(name=MOTORS, effort=[0.1, -0.1])
        drv._on_motor_commands(msg)  # written on arrival
        assert len(log) == 2 and log[-1][1] == pytest.approx([0.1, -0.1])
        time.sleep(3 * drv.loop.period_s)  # the next tick comes late: 3 periods after the write
        drv._tick(0.003, 1)
        assert len(log) == 2  # a command came since the previous tick: no write over it
        drv._tick(0.004, 1)  # no command since that tick and none for 1.5 periods: commands stopped
        assert len(log) == 3
    finally:
        drv.destroy_node()
