"""kinematics: tip pose, tip twist and Jacobian from ``joint_states``; resolved-rate teleop; queries.

Publishes, at ``max_rate_hz``, for the newest ``joint_states`` when a new one came (taken on demand by
:class:`~shoulder_ros.nodes.latest.LatestMessage`, not a callback per 1 kHz message):

- ``end_effector/pose`` (PoseStamped, frame ``base_frame``): tip position r = R [0, 0, -l_o] and the
  link orientation R = Rx(pitch) Ry(yaw) of Eq. 8 as a quaternion;
- ``end_effector/twist`` (TwistStamped): tip linear velocity of Eq. 9; angular velocity
  R (body rates [c_y dp, dy, s_y dp]) (the same composition as the Euler-Lagrange model);
- ``kinematics/jacobian`` (Float64MultiArray): the 3x2 motor-rate -> tip-velocity Jacobian of
  Eq. 10, row-major, layout dims ``rows`` (3, stride 6) and ``cols`` (2, stride 2).

Teleop: ``teleop/twist`` (TwistStamped, linear part, m/s, base frame) is turned into joint targets
by :class:`shoulder_ros.control.resolved_rate.ResolvedRateController` at ``teleop_rate_hz`` and
published on ``joint_command`` (position = integrated target, velocity = joint rate). The session
is :class:`shoulder_ros.control.resolved_rate.TeleopIntegrator` on this node's monotonic clock: the
target starts from the measured posture when teleop (re)starts, only if ``joint_states`` arrived
within ``state_timeout_s``; a twist is in force for ``twist_timeout_s`` from its publication (its
header stamp, when set, against this node's clock; one already older is refused) or until a zero
twist; a tick integrates one period only from in-force time (late ticks, bursts and stalls never
add motion). When the twist becomes zero or stale one hold command (last target, zero rate) is
sent and then nothing, so an idle teleop does not override other ``joint_command`` sources.

Queries at arbitrary configurations (ament_python cannot generate .srv types, so this uses standard
messages): publish a JointState on ``kinematics/query`` with names shoulder_pitch, shoulder_yaw and
their positions, and a header stamp of your choice; the node answers on ``kinematics/query_result``
with a Float64MultiArray whose single layout dim is labelled with the field list
(:data:`shoulder_ros.control.pose.QUERY_FIELDS`: request stamp sec/nanosec, pitch, yaw, tip
position, quaternion, Eq. 10 motor Jacobian, Eq. 9 joint Jacobian); correlate request and reply
by the echoed stamp. Parse with :func:`shoulder_ros.control.pose.parse_query_record`.
"""
from __future__ import annotations

import array
import math
import time
from typing import Any

import numpy as np
from diagnostic_msgs.msg import DiagnosticStatus
from geometry_msgs.msg import PoseStamped, TwistStamped
from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, MultiArrayDimension

from shoulder_ros.control.pose import QUERY_FIELDS, link_quaternion, query_record
from shoulder_ros.control.resolved_rate import ResolvedRateController, TeleopIntegrator
from shoulder_ros.model.kinematics import motor_jacobian, rotation_matrix, tip_position, tip_velocity
from shoulder_ros.model.parameters import load_robot_parameters

from .contract import CMD_SUB_QOS, LINK_JOINTS, PUB_QOS, named, topic
from .diagnostics import DiagnosticsPublisher, ThrottledLog, make_status
from .latest import LatestMessage
from .local_delivery import copy_stamp
from .parameters import declare_parameters, normalize_overrides
from .shutdown import run_node

__all__ = ["Kinematics", "DEFAULTS", "QUERY_TOPIC", "QUERY_RESULT_TOPIC", "main"]

QUERY_TOPIC = "kinematics/query"
QUERY_RESULT_TOPIC = "kinematics/query_result"

DEFAULTS: dict[str, Any] = {
    "robot_yaml": "",
    "base_frame": "base",
    "max_rate_hz": 200.0,
    "teleop_rate_hz": 100.0,
    "twist_timeout_s": 0.3,
    "state_timeout_s": 0.25,
    "max_joint_rate_rad_s": 1.5,
    "limit_margin_deg": 3.0,
    "diagnostics_period_s": 1.0,
}


class Kinematics(Node):
    """See the module docstring."""

    def __init__(self, *, context=None, parameter_overrides=None, node_name: str = "kinematics", **kwargs) -> None:
        super().__init__(node_name, context=context, parameter_overrides=normalize_overrides(parameter_overrides),
                         **kwargs)
        p = self.params = declare_parameters(self, DEFAULTS)
        self.robot = load_robot_parameters(p["robot_yaml"] or None)
        self.lo = self.robot.geometry.link_length_m
        self.rr = ResolvedRateController(self.lo, self.robot.geometry.joint_limit_rad,
                                         limit_margin_rad=math.radians(p["limit_margin_deg"]),
                                         max_joint_rate_rad_s=p["max_joint_rate_rad_s"])
        self._warn = ThrottledLog(self)
        self.pub_pose = self.create_publisher(PoseStamped, topic("end_effector/pose"), PUB_QOS)
        self.pub_twist = self.create_publisher(TwistStamped, topic("end_effector/twist"), PUB_QOS)
        self.pub_jac = self.create_publisher(Float64MultiArray, topic("kinematics/jacobian"), PUB_QOS)
        self.pub_cmd = self.create_publisher(JointState, topic("joint_command"), PUB_QOS)
        self.pub_query = self.create_publisher(Float64MultiArray, QUERY_RESULT_TOPIC, PUB_QOS)
        self._pose_msg = PoseStamped()  # refilled per pose (_publish_pose)
        self._pose_msg.header.frame_id = p["base_frame"]
        self._twist_msg = TwistStamped()
        self._twist_msg.header.frame_id = p["base_frame"]
        self._jac_msg = Float64MultiArray()
        self._jac_msg.layout.dim = [MultiArrayDimension(label="rows", size=3, stride=6),
                                    MultiArrayDimension(label="cols", size=2, stride=2)]
        # joint_states at 1 kHz, of which this node needs the newest at max_rate_hz and at each
        # teleop tick: taken on demand (a callback per message cost 4 % of the core of the
        # one-process stack; deserialising every one, 7-11 % before that)
        self._states = LatestMessage(self, JointState, topic("joint_states"))
        self._unposed: tuple[JointState, np.ndarray, np.ndarray] | None = None  # newest state not yet published as a pose
        self.create_subscription(TwistStamped, topic("teleop/twist"), self._on_twist, CMD_SUB_QOS)
        self.create_subscription(JointState, QUERY_TOPIC, self._on_query, CMD_SUB_QOS)
        self._q: np.ndarray | None = None
        self._qd = np.zeros(2)
        self._twist_t = -math.inf  # arrival of the last twist (monotonic s)
        self.teleop = TeleopIntegrator(self.rr, 1.0 / p["teleop_rate_hz"], twist_timeout_s=p["twist_timeout_s"],
                                       state_timeout_s=p["state_timeout_s"])
        self.queries = 0
        self.bad_queries = 0
        self.create_timer(1.0 / p["teleop_rate_hz"], self._teleop_tick)
        self.create_timer(1.0 / p["max_rate_hz"], self._pose_tick)
        self.diagnostics = DiagnosticsPublisher(self, self._diagnostics, p["diagnostics_period_s"])

    # --- state -> pose / twist / Jacobian -------------------------------------------------------
    def _flush_states(self) -> None:
        """Take the newest joint_states, if a new one came, into the posture and the teleop session."""
        msg = self._states.take()
        if msg is not None:
            self._on_states(msg, self._states.taken_mono_s)

    @property
    def q(self) -> np.ndarray | None:
        """The last measured link posture [pitch, yaw] (rad); None before any joint_states."""
        self._flush_states()
        return self._q

    @property
    def qd(self) -> np.ndarray:
        """The last measured link rates [pitch, yaw] (rad/s)."""
        self._flush_states()
        return self._qd

    def _on_states(self, msg: JointState, now: float | None = None) -> None:
        try:
            q = named(msg, "position", LINK_JOINTS)
            qd = named(msg, "velocity", LINK_JOINTS) if len(msg.velocity) else np.zeros(2)
        except (KeyError, IndexError):
            self._warn.warn("joint_states without shoulder_pitch/shoulder_yaw")
            return
        self._q, self._qd = q, qd
        self.teleop.on_state(time.monotonic() if now is None else now, q)
        self._unposed = (msg, q, qd)

    def _pose_tick(self) -> None:
        """At max_rate_hz: pose, twist and Jacobian of the newest state not yet published."""
        self._flush_states()
        if self._unposed is None:
            return
        msg, q, qd = self._unposed
        self._unposed = None
        self._publish_pose(msg, q, qd)

    def _publish_pose(self, msg: JointState, q: np.ndarray, qd: np.ndarray) -> None:
        """Pose (Eq. 8), twist (Eq. 9) and motor Jacobian (Eq. 10) of one state, in messages built
        once and refilled (publish converts synchronously; a nested message's constructor cost
        30-60 us here, most of this callback at 200 Hz)."""
        p, y = float(q[0]), float(q[1])
        pos = tip_position(p, y, self.lo)
        quat = link_quaternion(p, y)
        pose = self._pose_msg
        copy_stamp(pose.header.stamp, msg.header.stamp)  # msg may be a local-delivery snapshot
        pp = pose.pose.position
        pp.x, pp.y, pp.z = float(pos[0]), float(pos[1]), float(pos[2])
        o = pose.pose.orientation
        o.x, o.y, o.z, o.w = float(quat[0]), float(quat[1]), float(quat[2]), float(quat[3])
        self.pub_pose.publish(pose)
        v = tip_velocity(p, y, float(qd[0]), float(qd[1]), self.lo)
        w = rotation_matrix(p, y) @ np.array([math.cos(y) * qd[0], qd[1], math.sin(y) * qd[0]])
        tw = self._twist_msg
        copy_stamp(tw.header.stamp, msg.header.stamp)
        lin, ang = tw.twist.linear, tw.twist.angular
        lin.x, lin.y, lin.z = float(v[0]), float(v[1]), float(v[2])
        ang.x, ang.y, ang.z = float(w[0]), float(w[1]), float(w[2])
        self.pub_twist.publish(tw)
        jm = self._jac_msg
        jm.data = array.array("d", motor_jacobian(p, y, self.lo).ravel())
        self.pub_jac.publish(jm)

    def destroy_node(self) -> None:
        self._states.destroy()
        super().destroy_node()

    # --- teleop ---------------------------------------------------------------------------------
    @property
    def teleop_target(self) -> np.ndarray | None:
        """The integrated teleop target [pitch, yaw] (rad); None when no session runs."""
        return self.teleop.target

    @property
    def teleop_limited(self) -> int:
        return self.teleop.limited_steps

    def _on_twist(self, msg: TwistStamped) -> None:
        v = np.array([msg.twist.linear.x, msg.twist.linear.y, msg.twist.linear.z], dtype=float)
        if not np.all(np.isfinite(v)):
            self._warn.warn("refused teleop/twist with NaN/inf")
            return
        now = time.monotonic()
        st = msg.header.stamp
        age = 0.0
        if st.sec or st.nanosec:  # stamped: its age on this node's clock
            age = (self.get_clock().now().nanoseconds - (st.sec * 1_000_000_000 + st.nanosec)) * 1e-9
        if not self.teleop.on_twist(now, v, age):
            self._warn.warn(f"refused teleop/twist stamped {age:.3f} s ago: older than twist_timeout_s "
                            f"({self.params['twist_timeout_s']} s) or than the last stop")
            return
        self._twist_t = now

    def _teleop_tick(self) -> None:
        self._flush_states()  # the newest posture, with its arrival time, before the session steps
        cmd = self.teleop.tick(time.monotonic())
        if cmd is not None:
            self._publish_target(cmd.position_rad, cmd.velocity_rad_s)

    def _publish_target(self, position: np.ndarray, velocity: np.ndarray) -> None:
        cmd = JointState(name=list(LINK_JOINTS), position=[float(v) for v in position],
                         velocity=[float(v) for v in velocity])
        cmd.header.stamp = self.get_clock().now().to_msg()
        self.pub_cmd.publish(cmd)

    # --- queries --------------------------------------------------------------------------------
    def _on_query(self, msg: JointState) -> None:
        try:
            p, y = (float(v) for v in named(msg, "position", LINK_JOINTS))
        except (KeyError, IndexError):
            self.bad_queries += 1
            self._warn.warn("kinematics/query needs positions for shoulder_pitch and shoulder_yaw")
            return
        if not (math.isfinite(p) and math.isfinite(y)):
            self.bad_queries += 1
            return
        out = Float64MultiArray()
        out.layout.dim = [MultiArrayDimension(label=",".join(QUERY_FIELDS), size=len(QUERY_FIELDS),
                                              stride=len(QUERY_FIELDS))]
        out.data = query_record(msg.header.stamp.sec, msg.header.stamp.nanosec, p, y, self.lo)
        self.pub_query.publish(out)
        self.queries += 1

    def _diagnostics(self) -> list[DiagnosticStatus]:
        level, msg = (DiagnosticStatus.OK, "ok") if self.q is not None else (DiagnosticStatus.WARN, "no joint_states")
        values: dict[str, Any] = {"teleop_active": self.teleop_target is not None, "teleop_limited_steps": self.teleop_limited,
                                  "teleop_refused_old_twists": self.teleop.refused_old,
                                  "teleop_stale_state_starts": self.teleop.stale_state_starts,
                                  "queries": self.queries, "bad_queries": self.bad_queries}
        if self.q is not None:
            values.update(pitch_deg=math.degrees(self.q[0]), yaw_deg=math.degrees(self.q[1]))
        return [make_status(f"{self.get_name()}: kinematics", level, msg, values)]


def main(args=None) -> None:
    run_node(Kinematics, args)


if __name__ == "__main__":
    main()
