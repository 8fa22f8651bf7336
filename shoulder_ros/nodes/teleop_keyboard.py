"""teleop_keyboard: keys -> ``teleop/twist`` (TwistStamped, tip velocity) and joint jogs on
``joint_command``, in a plain terminal.

The key mapping and held-key logic are :mod:`shoulder_ros.control.teleop_keys` (pure). Key input is
injected: the node takes a ``key_source`` callable returning the keys typed since the last call
(default: :class:`TerminalKeys`, which puts stdin in raw mode only when it is a tty and polls with
``select``; without a tty no keys are read). At ``rate_hz`` the node publishes the current twist;
a jog key publishes a joint target = the last measured posture (from ``joint_states``) or the last
jog target, plus the step, clamped to the joint limits minus ``limit_margin_deg``. On exit (``x``, Ctrl-C, shutdown) it publishes a zero twist and restores
the terminal.
"""
from __future__ import annotations

import os
import select
import sys
import time
from typing import Any, Callable

import math

import numpy as np
from geometry_msgs.msg import TwistStamped
from rclpy.node import Node
from sensor_msgs.msg import JointState

from shoulder_ros.control.teleop_keys import HELP, TeleopState, jog_target, map_key
from shoulder_ros.model.parameters import load_robot_parameters

from .contract import LINK_JOINTS, PUB_QOS, named, topic
from .latest import LatestMessage
from .parameters import declare_parameters, normalize_overrides
from .shutdown import spin_executor

__all__ = ["TeleopKeyboard", "TerminalKeys", "DEFAULTS", "main"]

DEFAULTS: dict[str, Any] = {
    "rate_hz": 20.0,
    "speed_m_s": 0.05,
    "jog_step_deg": 1.0,
    "hold_s": 0.25,
    "base_frame": "base",
    "robot_yaml": "",
    "limit_margin_deg": 3.0,
}


class TerminalKeys:
    """Non-blocking key reader on a file descriptor (raw mode only for a tty; restored by close())."""

    def __init__(self, stream=None) -> None:
        self.stream = stream if stream is not None else sys.stdin
        self.fd = self.stream.fileno() if hasattr(self.stream, "fileno") else None
        self._saved = None
        if self.fd is not None and os.isatty(self.fd):
            import termios
            import tty

            self._saved = termios.tcgetattr(self.fd)
            tty.setcbreak(self.fd)  # raw-ish: no line buffering, no echo; signals still work

    @property
    def is_tty(self) -> bool:
        return self._saved is not None

    def __call__(self) -> list[str]:
        if not self.is_tty:
            return []
        keys = []
        while select.select([self.fd], [], [], 0.0)[0]:
            ch = os.read(self.fd, 1)
            if not ch:
                break
            keys.append(ch.decode(errors="ignore"))
        return keys

    def close(self) -> None:
        if self._saved is not None:
            import termios

            termios.tcsetattr(self.fd, termios.TCSADRAIN, self._saved)
            self._saved = None


class TeleopKeyboard(Node):
    """See the module docstring. ``key_source`` defaults to a :class:`TerminalKeys` on stdin."""

    def __init__(self, *, context=None, parameter_overrides=None, key_source: Callable[[], list[str]] | None = None,
                 node_name: str = "teleop_keyboard", **kwargs) -> None:
        super().__init__(node_name, context=context, parameter_overrides=normalize_overrides(parameter_overrides),
                         **kwargs)
        p = self.params = declare_parameters(self, DEFAULTS)
        self.state = TeleopState(p["speed_m_s"], np.radians(p["jog_step_deg"]), p["hold_s"])
        robot = load_robot_parameters(p["robot_yaml"] or None)
        self.jog_bound_rad = robot.geometry.joint_limit_rad - math.radians(p["limit_margin_deg"])
        self._own_source = key_source is None
        self.keys = key_source if key_source is not None else TerminalKeys()
        self.pub_twist = self.create_publisher(TwistStamped, topic("teleop/twist"), PUB_QOS)
        self.pub_cmd = self.create_publisher(JointState, topic("joint_command"), PUB_QOS)
        # 1 kHz joint_states, of which a jog key needs the newest: taken when a key asks for it
        # (LatestMessage), not a callback per message (4 % of the core of the one-process stack)
        self._states = LatestMessage(self, JointState, topic("joint_states"))
        self._q: np.ndarray | None = None
        self.jog_target: np.ndarray | None = None
        self.create_timer(1.0 / p["rate_hz"], self._tick)
        self.get_logger().info(HELP)

    def _on_states(self, msg: JointState) -> None:
        try:
            self._q = named(msg, "position", LINK_JOINTS)
        except (KeyError, IndexError):
            pass

    @property
    def q(self) -> np.ndarray | None:
        """The last measured link posture [pitch, yaw] (rad), None before any joint_states."""
        msg = self._states.take()
        if msg is not None:
            self._on_states(msg)
        return self._q

    def publish_twist(self, v: np.ndarray) -> None:
        tw = TwistStamped()
        tw.header.stamp = self.get_clock().now().to_msg()
        tw.header.frame_id = self.params["base_frame"]
        tw.twist.linear.x, tw.twist.linear.y, tw.twist.linear.z = (float(c) for c in v)
        self.pub_twist.publish(tw)

    def _tick(self) -> None:
        now = time.monotonic()
        for key in self.keys():
            jog = self.state.on_key(key, now)
            if jog is not None:
                base = self.jog_target if self.jog_target is not None else self.q
                if base is None:
                    self.get_logger().warning("jog key before any joint_states: ignored")
                    continue
                self.jog_target = jog_target(base, jog, self.jog_bound_rad)
                cmd = JointState(name=list(LINK_JOINTS), position=[float(v) for v in self.jog_target])
                cmd.header.stamp = self.get_clock().now().to_msg()
                self.pub_cmd.publish(cmd)
            elif map_key(key).kind == "twist":
                self.jog_target = None  # a Cartesian move invalidates the jog reference
        self.publish_twist(self.state.twist(now))
        if self.state.quit:
            raise KeyboardInterrupt  # leaves spin; main() publishes the zero command

    def destroy_node(self) -> None:
        try:
            if self.context.ok():
                self.publish_twist(np.zeros(3))
        finally:
            if self._own_source and hasattr(self.keys, "close"):
                self.keys.close()
            self._states.destroy()
            super().destroy_node()


def main(args=None) -> None:
    import rclpy
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor

    rclpy.init(args=args)
    node = None
    try:
        node = TeleopKeyboard()
        ex = SingleThreadedExecutor()
        ex.add_node(node)
        spin_executor(ex)  # an error raised while SIGINT shuts the context down is the shutdown, not a failure
    except (KeyboardInterrupt, ExternalShutdownException):  # "q" raises KeyboardInterrupt from the tick
        pass
    finally:
        if node is not None:
            node.destroy_node()  # publishes the zero twist
        rclpy.try_shutdown()


if __name__ == "__main__":
    main()
