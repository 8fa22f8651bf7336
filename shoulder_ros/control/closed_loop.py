"""The closed loop's cycle, without ROS: controller, driver and device composed in lockstep.

One cycle k, at device time t_k = origin + k dt (the cycle of ros2_control's read / update / write):

1. **read** - the driver reads the device's newest sample (the state after step k-1, sampled at
   t_k) and estimates the joint state (:meth:`DriverCore.poll`); the controller takes it as its
   newest state at t_k (:meth:`JointControlLoop.on_state`);
2. **update** - the controller computes motor torques at t_k (:meth:`JointControlLoop.update`) and
   the driver takes them as its command (:meth:`DriverCore.command`);
3. **write** - the driver sends the supervisor's output (:meth:`DriverCore.write`, stamped t_k, the
   device time it starts to act at) and the lockstep device runs step k under it, after which the
   next sample is ready.

:class:`ClosedLoop` runs that cycle in one call (:meth:`ClosedLoop.step`): the virtual experiments
(:mod:`shoulder_ros.analysis.virtual_experiment`, faster than real time). The lockstep stack
(:mod:`shoulder_ros.nodes.lockstep`) runs the same three phases with the same objects inside the
``motor_driver`` and ``joint_controller`` nodes, the messages between them over DDS, so the two
give the same samples. :data:`PHASES` names the order both follow.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .driver import Applied, DriverCore
from .joint_loop import JointControlLoop
from .joint_pd import JointFeedback
from .state_estimation import JointEstimate

__all__ = ["PHASES", "Cycle", "ClosedLoop", "feedback_from_estimate"]

PHASES = ("read", "update", "write")


def feedback_from_estimate(est: JointEstimate) -> JointFeedback:
    """The controller's feedback from the driver's estimate (what ``joint_states`` carries)."""
    return JointFeedback(est.motor_position_rad, est.motor_velocity_rad_s, est.link_position_rad,
                         est.link_velocity_rad_s)


@dataclass(frozen=True)
class Cycle:
    """What one cycle produced (SI units)."""

    t_ns: int  # device time of the sample and of the write (ns)
    t_s: float  # the same in s
    estimate: JointEstimate | None  # the sample read (None: nothing new)
    command_nm: np.ndarray | None  # the controller's output (None: nothing sent)
    target_rad: np.ndarray | None  # the target the controller used [pitch, yaw]
    target_velocity_rad_s: np.ndarray | None
    applied: Applied


class ClosedLoop:
    """Controller + driver (+ its lockstep backend) cycled in one call per period."""

    def __init__(self, controller: JointControlLoop, driver: DriverCore, device_time_ns) -> None:
        """``device_time_ns()``: the device clock now (integer ns), e.g. ``lambda: device.device_time_ns``;
        the controller and the driver get it in seconds (``ns * 1e-9``, as the lockstep stack)."""
        self.controller = controller
        self.driver = driver
        self._device_time_ns = device_time_ns
        self.cycles = 0

    def step(self) -> Cycle:
        t_ns = int(self._device_time_ns())
        t = t_ns * 1e-9
        est = self.driver.poll()  # read
        if est is not None:
            self.controller.on_state(t, feedback_from_estimate(est))
        out = self.controller.update(t)  # update
        cmd = None
        if out is not None:
            cmd = out.motor_torque_nm
            self.driver.command(t, cmd)
        applied = self.driver.write(t)  # write: the device steps under it
        self.cycles += 1
        tgt = self.controller.last_target
        return Cycle(t_ns, t, est, cmd, None if out is None else tgt[0], None if out is None else tgt[1], applied)
