"""teleop_keyboard with an injected key source: keys -> teleop/twist and joint jogs; zero on exit."""
import math

import pytest
from geometry_msgs.msg import TwistStamped
from sensor_msgs.msg import JointState

from node_helpers import Probe, make_executor, spin_until

pytestmark = pytest.mark.ros
ROS_DOMAIN_ID = 145


def test_keys_to_twist_jog_and_zero_on_exit(ros_context):
    from shoulder_ros.nodes.teleop_keyboard import TeleopKeyboard

    queue: list[str] = []

    def keys():
        out = list(queue)
        queue.clear()
        return out

    tel = TeleopKeyboard(context=ros_context, key_source=keys,
                         parameter_overrides={"speed_m_s": 0.1, "rate_hz": 50.0, "jog_step_deg": 2.0})
    probe = Probe(ros_context)
    probe.listen("teleop/twist", TwistStamped)
    probe.listen("joint_command", JointState)
    pub = probe.create_publisher(JointState, "joint_states", 10)
    ex = make_executor(ros_context, tel, probe)
    try:
        assert spin_until(ex, lambda: pub.get_subscription_count() and probe.msgs["teleop/twist"], 5.0)
        pub.publish(JointState(name=["shoulder_pitch", "shoulder_yaw", "motor_right", "motor_left"],
                               position=[0.1, -0.2, 0.0, 0.0], velocity=[0.0] * 4, effort=[0.0] * 4))
        assert spin_until(ex, lambda: tel.q is not None, 5.0)
        queue.append("w")
        # the key's twist (any message: a stall past hold_s may already have zeroed the latest)
        def up():
            return [m.twist.linear.y for _, m in probe.msgs["teleop/twist"] if m.twist.linear.y > 0]
        assert spin_until(ex, up, 10.0)
        assert up()[0] == pytest.approx(0.1)
        queue.extend(["i", "i"])
        assert spin_until(ex, lambda: len(probe.msgs["joint_command"]) == 2, 10.0)
        assert list(probe.last("joint_command").position) == pytest.approx([0.1 + 2 * math.radians(2), -0.2])
        queue.append("x")
        with pytest.raises(KeyboardInterrupt):  # the quit key leaves spin like Ctrl-C
            spin_until(ex, lambda: False, 10.0)
        assert tel.state.quit
    finally:
        n = len(probe.msgs["teleop/twist"])
        tel.destroy_node()  # publishes the zero twist
        spin_until(ex, lambda: len(probe.msgs["teleop/twist"]) > n, 10.0)
        last = probe.last("teleop/twist").twist.linear
        ex.shutdown()
        probe.destroy_node()
    assert tel.state.quit
    assert (last.x, last.y, last.z) == (0.0, 0.0, 0.0)
