"""motor_driver with ``backend: canopen`` against the simulated CiA 402 drive pair on a virtual bus.

Claims: commands reach the drives as per-mille torques and ``joint_states`` come from their TPDOs;
the driver's watchdog stays in force above the backend (commands stop -> zero torque, the drives
in *Switched on*, operation disabled); a drive fault (EMCY over-current) is published on
``diagnostics`` as ERROR with the drive's error code and text, torque zero; ``motor_driver/recover``
(std_srvs/Trigger) brings the drives back to *Operation enabled* and torque flows again.
"""
from __future__ import annotations

import time
import uuid

import pytest
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray
from std_srvs.srv import Trigger

from node_helpers import Probe, make_executor, shutdown, spin_for, spin_until
from shoulder_ros.sim.cia402_drive import Cia402State, SimulatedDrivePair

SLOW_HOST = {"canopen_heartbeat_timeout_s": 3.0, "canopen_pdo_timeout_s": 3.0, "canopen_sync_timeout_s": 3.0,
             "canopen_boot_timeout_s": 5.0, "canopen_sdo_timeout_s": 2.0}  # see test_canopen_backend.RELAXED


@pytest.fixture
def rig(ros_context):
    from shoulder_ros.nodes.motor_driver import MotorDriver

    ch = f"canopen-node-{uuid.uuid4().hex[:8]}"
    pair = SimulatedDrivePair(ch, model="nominal").start()
    drv = MotorDriver(context=ros_context, parameter_overrides={
        "backend": "canopen", "canopen_interface": "virtual", "canopen_channel": ch, "watchdog_timeout_s": 0.2,
        "diagnostics_period_s": 0.2, "hardware_timeout_s": 1.0, **SLOW_HOST})
    probe = Probe(ros_context)
    probe.listen("motor_driver/applied", JointState)
    probe.listen("joint_states", JointState)
    probe.listen("diagnostics", DiagnosticArray)
    pub = probe.create_publisher(Float64MultiArray, "effort_controller/commands", 10)
    ex = make_executor(ros_context, drv, probe)
    assert spin_until(ex, lambda: pub.get_subscription_count() and probe.msgs["joint_states"], 10.0)
    try:
        yield drv, pair, probe, pub, ex
    finally:
        shutdown(ex, drv, probe)
        pair.close()


def _command_until(ex, pub, pred, torque, timeout=10.0) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        pub.publish(Float64MultiArray(data=list(torque)))
        spin_for(ex, 0.01)
        if pred():
            return True
    return False


def _driver_status(probe):
    for _, arr in reversed(probe.msgs["diagnostics"]):
        for st in arr.status:
            if st.name.endswith(": driver"):
                return st
    return None


def test_motor_driver_canopen_commands_fault_diagnostics_recover(rig):
    drv, pair, probe, pub, ex = rig
    assert drv.backend.name == "canopen" and drv.backend.state == "active"
    # 0.123 N m = 1 A = 100 per mille of the 1.23 N m rated torque
    assert _command_until(ex, pub, lambda: pair.current_a == pytest.approx((1.0, -0.5)), (0.123, -0.0615))
    assert all(d.state is Cia402State.OPERATION_ENABLED for d in pair.drives)
    assert pair.right.read_od(0x6071) == 100 and pair.left.read_od(0x6071) == -50
    js = probe.last("joint_states")
    assert list(js.name) == ["shoulder_pitch", "shoulder_yaw", "motor_right", "motor_left"]
    # the watchdog above the backend: commands stop -> zero torque, operation disabled
    assert spin_until(ex, lambda: pair.current_a == (0.0, 0.0), 5.0)
    assert spin_until(ex, lambda: all(d.state is Cia402State.SWITCHED_ON for d in pair.drives), 5.0)
    assert drv.backend.state == "active"
    # a drive fault: zero torque, ERROR on diagnostics with the drive's code and text
    assert _command_until(ex, pub, lambda: pair.current_a[0] > 0.9, (0.123, 0.123))
    pair.right.inject_overcurrent()
    n0 = len(probe.msgs["diagnostics"])
    assert _command_until(ex, pub, lambda: len(probe.msgs["diagnostics"]) > n0 + 1 and drv.backend.state == "error",
                          (0.123, 0.123))
    assert pair.current_a == (0.0, 0.0)
    st = _driver_status(probe)
    values = {kv.key: kv.value for kv in st.values}
    assert st.level == DiagnosticStatus.ERROR
    assert "0x2310" in st.message and "continuous over-current" in st.message, st.message
    assert values["canopen_fault_kind"] == "emcy" and values["canopen_fault_code"] == "0x2310"
    assert values["canopen_fault_node"] == "1" and "over-current" in values["canopen_fault_text"]
    # commands keep coming: still zero (no write reaches the drives in error)
    assert not _command_until(ex, pub, lambda: pair.current_a != (0.0, 0.0), (0.123, 0.123), timeout=0.3)
    # recover (ros2_canopen's recover): fault reset, Operation enabled, torque again
    cli = probe.create_client(Trigger, "motor_driver/recover")
    assert spin_until(ex, cli.service_is_ready, 5.0)
    fut = cli.call_async(Trigger.Request())
    assert spin_until(ex, fut.done, 20.0)
    res = fut.result()
    assert res.success, res.message
    assert drv.backend.state == "active" and all(d.state is Cia402State.OPERATION_ENABLED for d in pair.drives)
    assert _command_until(ex, pub, lambda: pair.current_a == pytest.approx((1.0, 1.0)), (0.123, 0.123))
