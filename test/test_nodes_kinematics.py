"""kinematics node: pose/twist/Jacobian topics equal shoulder_ros.model.kinematics; queries; teleop
resolved rate (checked with finite differences of tip_position)."""
import math
import time

import numpy as np
import pytest
from geometry_msgs.msg import PoseStamped, TwistStamped
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

from node_helpers import Probe, make_executor, shutdown, spin_for, spin_until
from shoulder_ros.control.pose import QUERY_FIELDS, parse_query_record
from shoulder_ros.model.kinematics import motor_jacobian, rotation_matrix, tip_position, tip_velocity

pytestmark = pytest.mark.ros
ROS_DOMAIN_ID = 144
L = 0.315
NAMES = ["shoulder_pitch", "shoulder_yaw", "motor_right", "motor_left"]


def quat_to_matrix(x, y, z, w):
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


@pytest.fixture
def rig(ros_context):
    from shoulder_ros.nodes.kinematics import Kinematics

    kin = Kinematics(context=ros_context, parameter_overrides={"max_rate_hz": 1000.0})
    probe = Probe(ros_context)
    for t, ty in [("end_effector/pose", PoseStamped), ("end_effector/twist", TwistStamped),
                  ("kinematics/jacobian", Float64MultiArray), ("kinematics/query_result", Float64MultiArray),
                  ("joint_command", JointState)]:
        probe.listen(t, ty)
    pubs = {t: probe.create_publisher(ty, t, 10) for t, ty in
            [("joint_states", JointState), ("kinematics/query", JointState), ("teleop/twist", TwistStamped)]}
    ex = make_executor(ros_context, kin, probe)
    assert spin_until(ex, lambda: all(p.get_subscription_count() for p in pubs.values())
                      and all(s.get_publisher_count() for s in probe.subs.values()), 10.0)
    yield kin, probe, pubs, ex
    shutdown(ex, kin, probe)


@pytest.mark.parametrize("q,qd", [((0.0, 0.0), (0.0, 0.0)), ((0.4, -0.3), (0.5, 0.2)), ((-0.9, 1.0), (-0.1, 0.7))])
def test_pose_twist_jacobian_topics(rig, q, qd):
    kin, probe, pubs, ex = rig
    for t in probe.msgs:
        probe.msgs[t].clear()
    js = JointState(name=NAMES, position=[*q, 0.0, 0.0], velocity=[*qd, 0.0, 0.0], effort=[math.nan] * 4)
    pubs["joint_states"].publish(js)
    assert spin_until(ex, lambda: probe.msgs["kinematics/jacobian"] and probe.msgs["end_effector/twist"], 5.0)
    pose = probe.last("end_effector/pose").pose
    assert [pose.position.x, pose.position.y, pose.position.z] == pytest.approx(tip_position(*q, L), abs=1e-12)
    o = pose.orientation
    assert quat_to_matrix(o.x, o.y, o.z, o.w) == pytest.approx(rotation_matrix(*q), abs=1e-12)
    tw = probe.last("end_effector/twist").twist
    assert [tw.linear.x, tw.linear.y, tw.linear.z] == pytest.approx(tip_velocity(*q, *qd, L), abs=1e-12)
    # angular velocity consistent with the tip velocity: v = w x r
    w = np.array([tw.angular.x, tw.angular.y, tw.angular.z])
    assert np.cross(w, tip_position(*q, L)) == pytest.approx(tip_velocity(*q, *qd, L), abs=1e-12)
    jm = probe.last("kinematics/jacobian")
    assert [d.label for d in jm.layout.dim] == ["rows", "cols"] and [d.size for d in jm.layout.dim] == [3, 2]
    jac = np.array(jm.data).reshape(3, 2)
    assert jac == pytest.approx(motor_jacobian(*q, L), abs=1e-15)
    # Eq. 10 by finite differences of tip_position through the motor angles (theta_m = 9 (p +- y))
    h = 1e-6
    def tip_m(mr, ml):
        return tip_position((mr + ml) / 18, (mr - ml) / 18, L)
    mr, ml = 9 * (q[0] + q[1]), 9 * (q[0] - q[1])
    fd = np.stack([(tip_m(mr + h, ml) - tip_m(mr - h, ml)) / (2 * h), (tip_m(mr, ml + h) - tip_m(mr, ml - h)) / (2 * h)], 1)
    assert jac == pytest.approx(fd, abs=1e-8)


def test_query_at_arbitrary_configurations(rig):
    kin, probe, pubs, ex = rig
    configs = [(0.1, 0.2), (-0.5, 0.9), (1.2, -1.3)]
    for k, (p, y) in enumerate(configs):
        m = JointState(name=["shoulder_yaw", "shoulder_pitch"], position=[y, p])
        m.header.stamp.sec, m.header.stamp.nanosec = 100 + k, 123456789
        pubs["kinematics/query"].publish(m)
    pubs["kinematics/query"].publish(JointState(name=["shoulder_pitch"], position=[0.1]))  # malformed
    assert spin_until(ex, lambda: len(probe.msgs["kinematics/query_result"]) == 3 and kin.bad_queries == 1, 5.0)
    for _, msg in probe.msgs["kinematics/query_result"]:
        assert msg.layout.dim[0].label.split(",") == list(QUERY_FIELDS)
        r = parse_query_record(msg.data)
        p, y = configs[r["stamp_sec"] - 100]
        assert r["stamp_nanosec"] == 123456789 and (r["pitch_rad"], r["yaw_rad"]) == (p, y)
        assert r["position_m"] == pytest.approx(tip_position(p, y, L), abs=1e-12)
        assert r["J_motor"] == pytest.approx(motor_jacobian(p, y, L), abs=1e-15)
        assert quat_to_matrix(*r["quaternion_xyzw"]) == pytest.approx(rotation_matrix(p, y), abs=1e-12)


def test_teleop_twist_to_joint_targets(rig):
    kin, probe, pubs, ex = rig
    q0 = (0.2, 0.1)
    pubs["joint_states"].publish(JointState(name=NAMES, position=[*q0, 0, 0], velocity=[0.0] * 4, effort=[0.0] * 4))
    assert spin_until(ex, lambda: kin.q is not None, 5.0)
    h = 1e-7
    jfd = np.stack([(tip_position(q0[0] + h, q0[1], L) - tip_position(q0[0] - h, q0[1], L)) / (2 * h),
                    (tip_position(q0[0], q0[1] + h, L) - tip_position(q0[0], q0[1] - h, L)) / (2 * h)], 1)
    v = jfd @ np.array([0.2, -0.1])  # a reachable tip velocity (m/s)
    tw = TwistStamped()
    tw.twist.linear.x, tw.twist.linear.y, tw.twist.linear.z = map(float, v)
    for _ in range(30):
        pubs["teleop/twist"].publish(tw)
        spin_for(ex, 0.01)
    cmds = [m for _, m in probe.msgs["joint_command"]]
    assert len(cmds) >= 5
    first = cmds[0]
    assert list(first.name) == ["shoulder_pitch", "shoulder_yaw"]
    assert first.velocity == pytest.approx([0.2, -0.1], abs=1e-3)
    assert first.position == pytest.approx([q0[0] + 0.2 / 100, q0[1] - 0.1 / 100], abs=1e-4)
    # stop: the twist goes stale; one hold command (zero rate) and then silence. Wait for the hold
    # (teleop stopped, the twist stale, the probe has the zero-rate command) instead of a fixed time;
    # then once more after a short spin, in case a stall left a twist queued behind the hold tick
    # (teleop would restart on it, legitimately).
    n = len(probe.msgs["joint_command"])
    def held():
        return (kin.teleop_target is None
                and time.monotonic() - kin._twist_t > kin.params["twist_timeout_s"]
                and list(probe.last("joint_command").velocity) == [0.0, 0.0])
    assert spin_until(ex, held, 5.0)
    spin_for(ex, 0.05)
    assert spin_until(ex, held, 5.0)
    k = len(probe.msgs["joint_command"])
    spin_for(ex, 0.3)
    assert len(probe.msgs["joint_command"]) == k and k - n < 40
    hold, prev = probe.msgs["joint_command"][-1][1], probe.msgs["joint_command"][-2][1]
    assert list(hold.velocity) == [0.0, 0.0] and list(hold.position) == list(prev.position)
    # a zero twist commands nothing
    tw0 = TwistStamped()
    for _ in range(20):
        pubs["teleop/twist"].publish(tw0)
        spin_for(ex, 0.01)
    assert len(probe.msgs["joint_command"]) == k
