"""motor_driver: the only node that touches hardware (through a backend).

Each loop tick (``rate_hz``, default 1 kHz, see :class:`~shoulder_ros.nodes.loop.RateLoop`):

1. ask the :class:`~shoulder_ros.control.safety.SafetySupervisor` for the torque to send (zero when
   disabled or when the command watchdog expired, else the last command clipped to the torque and
   current limits), write it to the backend as a current set-point tau/K_t, and publish exactly
   that torque on ``motor_driver/applied`` (effort; position/velocity NaN; stamp = the *device*
   time at which the torque starts to act, from the backend, so the applied torques and
   ``joint_states`` share the device clock; a write before the device reported any time, at
   start-up, is not published: it has no place on that clock);
   With ``write_on_command`` (default) a valid command is applied the moment it arrives, which
   removes up to one period of latency, and the tick writes only when no command was written on
   arrival within the last 1.5 periods (commands stopped: the watchdog's zero torque still goes
   out at the loop rate); a tick write of the old command just before the new one arrives would
   otherwise take a synchronous device's step. ``motor_driver/applied`` is published for every
   write. The tick ignores ``deadlines_passed`` (see :class:`~shoulder_ros.nodes.loop.RateLoop`).
2. a raw sample (counts, currents) is turned into ``joint_states`` as soon as it is available:
   on arrival for the ``sim`` backend, right after the write for the emulator (counts -> rad,
   current -> torque with K_t; shoulder_pitch, shoulder_yaw, motor_right, motor_left; link
   positions from the link encoders when fitted, else from the motor encoders through the ideal
   kinematics; velocities by filtered differences; link effort NaN; header stamp = sample time).

Commands: ``motor_commands`` (JointState effort, names motor_right, motor_left in any order) and
``effort_controller/commands`` (Float64MultiArray [motor_right, motor_left]). NaN/inf, unknown or
missing names and wrong sizes are refused with a throttled warning and counted; they never reach
the hardware and do not feed the watchdog. Service ``motor_driver/enable`` (std_srvs/SetBool);
``motor_driver/recover`` (std_srvs/Trigger, as ros2_canopen's ``recover``): a backend in ``error``
(a drive fault, heartbeat loss, ...) is configured again and, when the driver is enabled, activated.

The loop itself is :class:`shoulder_ros.control.driver.DriverCore` (supervisor, estimator,
backend; the virtual experiments run the same object). Backends (parameter ``backend``) are found
by name through the ``shoulder_ros.backends`` entry points
(:func:`shoulder_ros.control.backend.make_backend`): ``sim`` (hardware topics to plant_sim),
``emulator`` (an in-process device running the plant model ``emulator_model``, default ``full``,
stepping ``emulator_stepping`` = clock | lockstep), ``canopen`` (CiA 402 torque drives on a CAN
bus, the ``canopen_*`` parameters, :mod:`shoulder_ros.control.canopen_backend`), or a third party's. The backend's lifecycle
follows the enable state: ``activate`` when enabled, ``deactivate`` when disabled; the driver
destroys it closed (amplifiers disabled).

``loop_mode: stepped`` (the lockstep stack, :mod:`shoulder_ros.nodes.lockstep`): the tick only
reads the device and publishes ``joint_states``; writes happen on command arrival, at the
lockstep time.
"""
from __future__ import annotations

import array
import math
import time
from typing import Any

import numpy as np
from diagnostic_msgs.msg import DiagnosticStatus
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray
from std_srvs.srv import SetBool, Trigger

from shoulder_ros.control.backend import BackendError, make_backend
from shoulder_ros.control.canopen_backend import CANOPEN_DEFAULTS
from shoulder_ros.control.driver import DriverCore, DriverSettings
from shoulder_ros.control.safety import CommandRejected, validate_array_command, validate_named_command
from shoulder_ros.model.parameters import load_robot_parameters
from shoulder_ros.sim.device import format_gaps

from .contract import JOINT_STATE_NAMES, LATEST_SUB_QOS, MOTOR_JOINTS, PUB_QOS, set_stamp_ns, topic
from .diagnostics import ThrottledLog
from .loop import now_ns
from .local_delivery import loop_publisher, loop_subscription
from .loop_node import LoopNode
from .shutdown import run_node

__all__ = ["MotorDriver", "DEFAULTS", "main"]


class MotorDriver(LoopNode):
    """See the module docstring."""

    NODE_DEFAULTS: dict[str, Any] = {
        "backend": "sim",  # a name of the shoulder_ros.backends entry points: sim | emulator | ...
        "emulator_model": "full",  # nominal | full | path to a model YAML
        "emulator_seed": 0,
        "emulator_stepping": "clock",  # clock: steps by elapsed time | lockstep: one step per write
        "robot_yaml": "",  # the driver's own parameters (K_t, counts/rev); "" = shipped robot.yaml
        "torque_limit_nm": 2.0,  # per motor; the effective limit is min(this, K_t * current_limit_a)
        "current_limit_a": 20.0,
        "watchdog_timeout_s": 0.2,
        "start_enabled": True,
        "velocity_cutoff_hz": 100.0,
        "use_link_encoders": True,
        "write_on_command": True,  # apply a valid command at once (the next tick then skips its write)
        "hardware_timeout_s": 0.1,  # no sample for this long -> diagnostics ERROR
        **CANOPEN_DEFAULTS,  # backend canopen: bus, node ids, EDS, SYNC period, scaling, fault timeouts
    }
    # applied: each hardware write (send time on the node clock, torques); reading: each raw sample
    # (arrival, sample stamp, publish time of its joint_states)
    TRACE_CHANNELS = {"applied": ("stamp_s", "effort_right_nm", "effort_left_nm"),
                      "reading": ("arrival_s", "stamp_s", "published_s")}
    DIAGNOSTICS_KIND = "driver"

    def __init__(self, *, context=None, parameter_overrides=None, node_name: str = "motor_driver", **kwargs) -> None:
        super().__init__(node_name, context=context, parameter_overrides=parameter_overrides, **kwargs)
        p = self.params
        self.robot = load_robot_parameters(p["robot_yaml"] or None)
        self.kt = self.robot.motor.torque_constant_nm_per_a
        self.stepped = p["loop_mode"] == "stepped"
        self.backend = make_backend(p["backend"], p, self)
        self.core = DriverCore(self.robot, self.backend, DriverSettings(
            p["torque_limit_nm"], p["current_limit_a"], p["watchdog_timeout_s"], p["start_enabled"],
            p["velocity_cutoff_hz"], p["use_link_encoders"]))
        self.supervisor = self.core.supervisor
        self.estimator = self.core.estimator
        self._warn = ThrottledLog(self)
        # stepped (lockstep): a pushed sample waits for the tick (the cycle's read phase)
        self._held = None
        self.pub_states = loop_publisher(self, JointState, topic("joint_states"), PUB_QOS)
        self.pub_applied = loop_publisher(self, JointState, topic("motor_driver/applied"), PUB_QOS)
        loop_subscription(self, JointState, topic("motor_commands"), self.guarded(self._on_motor_commands),
                          LATEST_SUB_QOS)
        self.create_subscription(Float64MultiArray, topic("effort_controller/commands"),
                                 self.guarded(self._on_array_commands), LATEST_SUB_QOS)
        self.create_service(SetBool, "motor_driver/enable", self.guarded(self._on_enable))
        self.create_service(Trigger, "motor_driver/recover", self.guarded(self._on_recover))
        self._states_msg = JointState(name=list(JOINT_STATE_NAMES))
        self._applied_msg = JointState(name=list(MOTOR_JOINTS), position=[math.nan] * 2, velocity=[math.nan] * 2)
        self.last_reading_t: float | None = None
        self.last_status = None
        self.states_published = 0
        self.applied_unstamped = 0  # writes before the device reported a time: not published on applied
        self.readings_held = 0
        self._last_command_write = -math.inf  # monotonic s of the last write on command arrival
        self._command_writes = self._command_writes_at_tick = 0  # writes on command arrival (total; at the last tick)
        self._now = 0.0
        # last: a backend may push samples from its own thread at once (canopen)
        self._push = self.backend.set_reading_callback(self.guarded(self._hold_reading if self.stepped
                                                                    else self._publish_reading))
        self.start_loop(self._tick)

    @property
    def last_applied(self) -> np.ndarray:
        """The torque of the latest write (N m, [right, left]); zeros before the first."""
        a = self.core.last_applied
        return a.torque_nm if a is not None else np.zeros(2)

    @property
    def writes(self) -> int:
        return self.core.writes

    # --- commands -------------------------------------------------------------------------------
    def _accept(self, make) -> None:
        try:
            torque = make()
        except CommandRejected as exc:
            self.core.reject(str(exc))
            self._warn.warn(f"refused motor command: {exc}")
            return
        now = self.clock_s() if self.stepped else now_ns(self) * 1e-9
        self.core.command(now, torque)
        if self.params["write_on_command"] or self.stepped:
            self._write(now)
            self._last_command_write = time.monotonic()
            self._command_writes += 1

    def _on_motor_commands(self, msg: JointState) -> None:
        self._accept(lambda: validate_named_command(msg.name, msg.effort, MOTOR_JOINTS))

    def _on_array_commands(self, msg: Float64MultiArray) -> None:
        self._accept(lambda: validate_array_command(msg.data, 2, "effort_controller/commands"))

    def _on_enable(self, request: SetBool.Request, response: SetBool.Response) -> SetBool.Response:
        try:
            self.core.set_enabled(request.data)
        except BackendError as exc:  # e.g. enable while the backend is in error: recover first
            response.success, response.message = False, str(exc)
            self.get_logger().error(f"enable: {exc}")
            return response
        response.success = True
        response.message = "enabled" if request.data else "disabled"
        self.get_logger().info(f"amplifiers {response.message}")
        return response

    def _on_recover(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        """A backend in error configured again, then activated when the driver is enabled."""
        try:
            if self.backend.state == "error":
                self.backend.configure()
            self.core.set_enabled(self.supervisor.enabled)
            response.success, response.message = True, f"backend {self.backend.state}"
            self.get_logger().info(f"recover: {response.message}")
        except BackendError as exc:
            response.success, response.message = False, f"recover failed: {exc}"
            self.get_logger().error(response.message)
        return response

    # --- loop -----------------------------------------------------------------------------------
    def _hold_reading(self, reading) -> None:
        self._held = reading
        self.readings_held += 1

    def write_now(self) -> None:
        """Write the supervisor's output now, at the loop clock (the lockstep cycle's write phase
        when no command came)."""
        def write() -> None:
            with self.lock:
                self._write(self.clock_s())
        self.as_callback(write)

    def _publish_reading(self, reading) -> None:
        """Counts/currents -> joint_states, published as soon as the sample is available."""
        arrival = time.time() if self.trace is not None else 0.0
        est = self.core.estimate(reading)
        self.last_reading_t = self.clock_s() if self.stepped else now_ns(self) * 1e-9
        m = self._states_msg
        # sample time on the device clock
        set_stamp_ns(m.header.stamp, reading.stamp_ns if reading.stamp_ns is not None else round(reading.stamp_s * 1e9))
        lp, lv, mp, mv = est.link_position_rad, est.link_velocity_rad_s, est.motor_position_rad, est.motor_velocity_rad_s
        m.position = array.array("d", (lp[0], lp[1], mp[0], mp[1]))
        m.velocity = array.array("d", (lv[0], lv[1], mv[0], mv[1]))
        m.effort = array.array("d", (math.nan, math.nan, est.motor_effort_nm[0], est.motor_effort_nm[1]))
        self.pub_states.publish(m)
        self.states_published += 1
        if self.trace is not None:
            self.trace.add("reading", arrival, reading.stamp_s, time.time())

    def _write(self, now_s: float) -> None:
        """Send the supervisor's output to the backend and publish exactly that on
        motor_driver/applied, stamped with the device time it starts to act at."""
        out = self.core.write(now_s)
        self.last_status = out.status
        if not out.device_clock:  # no sample yet, so no device time: nothing to place it on
            self.applied_unstamped += 1
            return
        a = self._applied_msg
        set_stamp_ns(a.header.stamp, out.stamp_ns)
        a.effort = array.array("d", (out.torque_nm[0], out.torque_nm[1]))
        self.pub_applied.publish(a)
        if self.trace is not None:  # the send time on the node clock (the header carries the device time)
            self.trace.add("applied", now_ns(self) * 1e-9, out.torque_nm[0], out.torque_nm[1])

    def _tick(self, now_s: float, deadlines: int) -> None:
        self._now = now_s
        # While commands arrive (written on arrival within the last 1.5 periods) the tick does not
        # write: a tick write of the previous command just before the new one arrives would take a
        # synchronous device's step (plant_sim sync: command) and delay the new one by a period.
        # When commands stop, the tick writes the supervisor's output (the watchdog's zero torque).
        # Stepped: writes only on command (the lockstep cycle's write phase).
        # A command written since the previous tick also counts as arriving: a tick run late (one
        # process, the round of plant, driver and controller ticks after a stall) saw the last
        # write more than 1.5 periods ago although the controller had not missed one, wrote the old
        # command, took the plant's step with it and the controller's command of that round was
        # never applied (12 % of the commands in a loaded one-process run).
        commanded = self._command_writes != self._command_writes_at_tick
        self._command_writes_at_tick = self._command_writes
        if (not self.stepped and not commanded
                and time.monotonic() - self._last_command_write > 1.5 * self.loop.period_s):
            self._write(now_s)
        if self._held is not None:
            reading, self._held = self._held, None
            self._publish_reading(reading)
        elif not self._push:
            reading = self.backend.read()
            if reading is not None:
                self._publish_reading(reading)

    # --- diagnostics ----------------------------------------------------------------------------
    def status(self) -> tuple[int, str, dict[str, Any]]:
        sup = self.supervisor
        st = self.last_status
        level, msg = DiagnosticStatus.OK, "ok"
        stale_hw = self.last_reading_t is None or (self._now - self.last_reading_t) > self.params["hardware_timeout_s"]
        if not sup.enabled:
            level, msg = DiagnosticStatus.WARN, "disabled"
        elif st is not None and st.watchdog_expired:
            level, msg = DiagnosticStatus.WARN, "watchdog: no valid command, zero torque"
        if stale_hw:
            level, msg = DiagnosticStatus.ERROR, "no encoder data from the hardware"
        if self.backend.state == "error":
            level, msg = DiagnosticStatus.ERROR, f"backend error: {self.backend.error_reason}"
        applied = self.last_applied
        values = {"backend": self.backend.name, "enabled": sup.enabled,
                  "watchdog_expired": bool(st.watchdog_expired) if st else True,
                  "watchdog_trips": sup.watchdog.trips, "commands_accepted": sup.accepted,
                  "commands_rejected": sup.rejected, "last_reject_reason": sup.last_reject_reason,
                  "saturated_ticks": sup.saturations, "torque_limit_nm": sup.limiter.limit_nm,
                  "applied_right_nm": float(applied[0]), "applied_left_nm": float(applied[1]),
                  "applied_unstamped_writes": self.applied_unstamped,
                  "joint_states_published": self.states_published, "hardware_writes": self.writes,
                  "rate_hz": self.params["rate_hz"], "watchdog_timeout_s": self.params["watchdog_timeout_s"]}
        values.update(self.backend.status())
        values["gaps"] = format_gaps(self.backend.take_gaps())  # the device's, read by recording_from_bag
        return level, msg, values

    def teardown(self) -> None:
        self.backend.close()


DEFAULTS: dict[str, Any] = MotorDriver.defaults()


def main(args=None) -> None:
    run_node(MotorDriver, args)


if __name__ == "__main__":
    main()
