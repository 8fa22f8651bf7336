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

The controller's time base (:class:`ControllerClock`, both paths): seconds since its first joint
state, from the integer-ns loop clock. The device clock of a virtual experiment starts at 0 s, a
live device's at the wall time of its start (about 1.8e9 s), where a float of seconds resolves only
2.4e-7 s: the excitation time t - t_first taken in float seconds of the loop clock differed
between the two by up to that much, so the commanded torques differed by about 1e-5 N m, and
where a motor angle lay that close to an encoder count boundary the reading flipped by one count,
which the PD feedback turned into a 0.08 N m difference from then on. The difference of two
integers is exact and one rounding of (t_ns - first_ns) x 1e-9 gives the same float whatever the
epoch, so the two paths compute bit for bit the same commands.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .driver import Applied, DriverCore
from .joint_loop import JointControlLoop
from .joint_pd import JointFeedback
from .state_estimation import JointEstimate

__all__ = ["PHASES", "Cycle", "ClosedLoop", "ControllerClock", "feedback_from_estimate"]

PHASES = ("read", "update", "write")


def feedback_from_estimate(est: JointEstimate) -> JointFeedback:
    """The controller's feedback from the driver's estimate (what ``joint_states`` carries)."""
    return JointFeedback(est.motor_position_rad, est.motor_velocity_rad_s, est.link_position_rad,
                         est.link_velocity_rad_s)


class ControllerClock:
    """The controller's time base (s): a loop clock in integer ns, taken relative to the first joint
    state (:attr:`epoch_ns`), so the controller's times are exact differences whatever the clock's
    epoch (see the module docstring). Before the first state there is no time (NaN); the controller
    then has nothing to compute (:meth:`JointControlLoop.update` returns None, ``stale`` is true)."""

    def __init__(self) -> None:
        self.epoch_ns: int | None = None  # the loop clock at the first joint state (ns)

    def state_s(self, t_ns: int) -> float:
        """A joint state arrived at loop time ``t_ns`` (ns): its time (s); the first fixes the epoch."""
        if self.epoch_ns is None:
            self.epoch_ns = int(t_ns)
        return self.seconds(t_ns)

    def seconds(self, t_ns: int) -> float:
        """Loop time ``t_ns`` (ns) on the controller's time base (s); NaN before the first state."""
        return math.nan if self.epoch_ns is None else (int(t_ns) - self.epoch_ns) * 1e-9

    def loop_s(self, t_s: float | None) -> float | None:
        """A controller time (s) back on the loop clock (s), e.g. ``excitation_start_s``."""
        return None if t_s is None or self.epoch_ns is None else self.epoch_ns * 1e-9 + t_s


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
        the driver gets it in seconds (``ns * 1e-9``), the controller on its :class:`ControllerClock`
        (as the ``joint_controller`` node)."""
        self.controller = controller
        self.driver = driver
        self._device_time_ns = device_time_ns
        self.clock = ControllerClock()
        self.cycles = 0

    def step(self) -> Cycle:
        t_ns = int(self._device_time_ns())
        t = t_ns * 1e-9
        est = self.driver.poll()  # read
        if est is not None:
            self.controller.on_state(self.clock.state_s(t_ns), feedback_from_estimate(est))
        out = self.controller.update(self.clock.seconds(t_ns))  # update
        cmd = None
        if out is not None:
            cmd = out.motor_torque_nm
            self.driver.command(t, cmd)
        applied = self.driver.write(t)  # write: the device steps under it
        self.cycles += 1
        tgt = self.controller.last_target
        return Cycle(t_ns, t, est, cmd, None if out is None else tgt[0], None if out is None else tgt[1], applied)
