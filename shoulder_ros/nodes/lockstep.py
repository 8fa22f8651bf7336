"""The lockstep stack: the nodes over DDS in one process, cycled one device step at a time.

Deterministic (whatever the machine's load): each cycle runs the three phases of
:mod:`shoulder_ros.control.closed_loop` (read / update / write) in the real nodes, waiting for
each message to arrive before the next phase, at device time t_k:

1. the loops' clocks read t_k (``loop_mode: stepped``); the ``motor_driver`` tick publishes the
   device's newest sample as ``joint_states`` (read); spin until the ``joint_controller`` has it;
2. the ``joint_controller`` tick publishes ``motor_commands`` (update); spin until the driver has
   written it to the backend on arrival (write); when the controller sent nothing, the driver
   writes its supervisor's output anyway (:meth:`MotorDriver.write_now`), as
   :class:`~shoulder_ros.control.closed_loop.ClosedLoop` does;
3. the device steps once under the write: the ``emulator`` backend with ``emulator_stepping:
   lockstep`` inside the driver, or ``plant_sim`` with ``sync: lockstep`` behind the hardware
   topics (then spin until the driver has its sample).

Because the driver, the controller and the device are the objects the virtual experiments cycle
(:func:`shoulder_ros.analysis.virtual_experiment.run_experiment`), a recording of this stack and a
virtual experiment with the same model, seed, experiment and clock origin agree sample for sample
(``test/test_nodes_lockstep.py``). Other nodes of the stack (recorder, kinematics) are spun
between the phases and once at the end of each cycle; :meth:`LockstepStack.drain` lets them take what is still queued.
"""
from __future__ import annotations

import time
from typing import Callable

from .harness import Stack, StackError

__all__ = ["LockstepStack"]


class LockstepStack:
    """Cycles a started one-process :class:`Stack` whose ``motor_driver`` and ``joint_controller``
    run ``loop_mode: stepped`` (see the module docstring)."""

    def __init__(self, stack: Stack, timeout_s: float = 10.0) -> None:
        if stack.mode != "one_process":
            raise StackError("the lockstep stack runs in one process")
        self.stack = stack
        self.driver = stack.nodes["motor_driver"]
        self.controller = stack.nodes["joint_controller"]
        self.plant = stack.nodes.get("plant_sim")
        for n in (self.driver, self.controller):
            if n.loop.mode != "stepped":
                raise StackError(f"{n.get_name()} must run loop_mode: stepped in a lockstep stack")
        if self.plant is not None and self.plant.sync_mode != "lockstep":
            raise StackError("plant_sim must run sync: lockstep in a lockstep stack")
        if self.plant is None and getattr(self.driver.backend, "stepping", None) != "lockstep":
            raise StackError("motor_driver needs backend: emulator with emulator_stepping: lockstep (or plant_sim)")
        self.timeout_s = float(timeout_s)
        self.cycles = 0
        self._primed = False

    def device_time_ns(self) -> int:
        """The device clock now (ns)."""
        dev = self.plant.device if self.plant is not None else self.driver.backend.device
        return dev.device_time_ns

    def _wait(self, done: Callable[[], bool], what: str) -> None:
        deadline = time.monotonic() + self.timeout_s
        while not done():
            if time.monotonic() > deadline:
                raise StackError(f"lockstep cycle {self.cycles}: {what} did not arrive within {self.timeout_s} s")
            self.stack.spin_once(timeout_sec=0.005)

    def _prime(self) -> None:
        """The first sample (the state at the origin) reaches the driver."""
        self._primed = True
        if self.plant is not None:
            self._wait(lambda: self.plant.pub_enc.get_subscription_count() > 0
                       and self.driver.backend._pub_set.get_subscription_count() > 0,
                       "the hardware topics between driver and plant_sim")
            held = self.driver.readings_held
            self.plant.prime()
            self._wait(lambda: self.driver.readings_held > held, "the first hw/encoders sample")
        # every subscription of the cycle matched before the first message (reliable, in order)
        self._wait(lambda: self.driver.pub_states.get_subscription_count() > 0
                   and self.controller.pub.get_subscription_count() > 0, "the controller's and driver's subscriptions")

    def step(self) -> int:
        """One cycle; returns its device time t_k (ns)."""
        if not self._primed:
            self._prime()
        drv, ctl = self.driver, self.controller
        t = self.device_time_ns()
        for n in (drv, ctl):
            n.loop.set_clock_ns(t)
        states0, published0 = ctl.states_received, drv.states_published
        drv.loop.step()  # read
        if drv.states_published > published0:
            self._wait(lambda: ctl.states_received > states0, "joint_states at the controller")
        writes0, cmds0, held0 = drv.writes, ctl.published, drv.readings_held
        ctl.loop.step()  # update
        if ctl.published > cmds0:
            self._wait(lambda: drv.writes > writes0, "motor_commands at the driver")  # write on arrival
        else:
            drv.write_now()
        if self.plant is not None:
            self._wait(lambda: drv.readings_held > held0, "the plant's sample at the driver")
        # the other nodes' ready callbacks and timers (kinematics, a recorder): with local delivery
        # (nodes/local_delivery.py) every wait above is met at once, so nothing else spun them
        self.stack.spin_once(timeout_sec=0.0)
        self.cycles += 1
        return t

    def run(self, cycles: int) -> None:
        for _ in range(int(cycles)):
            self.step()

    def drain(self, seconds: float = 0.5) -> None:
        """Spin the other nodes (recorder) for ``seconds`` without stepping."""
        self.stack.spin_for(seconds)
