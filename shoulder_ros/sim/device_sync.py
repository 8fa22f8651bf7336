"""When a simulated fieldbus device steps: on its own clock, or slaved to the master's set-points.

:class:`SyncStepper` is the pure (no rclpy) stepping/latching logic of the ``plant_sim`` node
(parameter ``sync``). The node calls :meth:`SyncStepper.on_setpoint` when a set-point arrives and
:meth:`SyncStepper.on_tick` from its own fixed-rate loop, and runs the number of plant steps of
``period_s`` each returns (then samples and publishes the measurement). Times are any monotonic
clock in seconds; the loop's periods are the wall-time reference.

Modes:

- ``clock``: the device steps on its own loop only. A tick serving ``deadlines`` loop periods runs
  that many steps, at most ``max_steps`` (the rest are dropped and counted); set-points are only
  latched (held until the next tick). A measurement then waits for the device's next tick, whose
  phase relative to the master is arbitrary (0-1 period, half a period on average).
- ``command``: the device clock is slaved to the master, like a synchronous fieldbus (EtherCAT
  distributed clocks, ros2_control's read/update/write cycle): a set-point arriving while the next
  step is *due soon* runs that step at once (one period of simulated time with the new set-point;
  the node then publishes the measurement). So the step grid follows the set-point arrivals.
  Precisely, with T = ``period_s``:

  * *step credit*: every loop period served by :meth:`on_tick` adds one step of credit, every step
    (or dropped step) spends one. A set-point runs a step only if that leaves the credit at
    ``-max_lead_periods`` (default 1) or above, i.e. simulated time may run at most one period
    ahead of the loop's wall-time grid, and
  * *spacing*: at least ``min_spacing_periods`` T (default T/2) after the previous step run by a
    set-point (a loop step in between does not count: it only made up for a missing set-point, and
    counting it could lock the master out for good, each set-point arriving just after a loop step).

  A set-point that fails either test is latched (counted in :attr:`latched`): the next step uses it.
  So a master writing twice per period never makes simulated time run fast (the second write
  within T/2, or the one that would take the credit below -1, is latched), and a master whose
  writes jitter around the device's loop tick still steps once per write.
  *Free steps*: while set-points arrive (the last one at most ``master_timeout_periods`` T ago,
  default 1.5 T: the set-point of the current period may be up to half a period late), a loop tick
  steps only what is overdue beyond the one step left for the master (credit >= 2: it runs
  credit - 1, e.g. for a master writing at a lower rate); with no set-point for longer (driver
  stopped or its watchdog, startup) the loop runs every step of credit, exactly as in ``clock``
  mode, so free motion continues in real time. Free steps are limited to ``max_steps`` per tick
  as in ``clock`` mode (the rest dropped and counted).

Accounting (both modes): ``steps + dropped + credit`` = loop periods served, with the credit
between ``-max_lead_periods`` and +1 after every call (``clock``: always 0), so simulated time
(steps) plus the dropped steps never drift from wall time by more than about one period.
"""
from __future__ import annotations

import math

__all__ = ["SyncStepper", "SYNC_MODES"]

SYNC_MODES = ("clock", "command")


class SyncStepper:
    """See the module docstring."""

    def __init__(self, period_s: float, mode: str = "command", max_steps: int = 3, *,
                 min_spacing_periods: float = 0.5, max_lead_periods: int = 1,
                 master_timeout_periods: float = 1.5) -> None:
        if mode not in SYNC_MODES:
            raise ValueError(f"sync must be one of {SYNC_MODES}, got {mode!r}")
        if not period_s > 0:
            raise ValueError("period_s must be positive")
        if max_steps < 0 or max_lead_periods < 0:
            raise ValueError("max_steps and max_lead_periods must be >= 0")
        self.period_s = float(period_s)
        self.mode = mode
        self.max_steps = int(max_steps)
        self.min_spacing_s = min_spacing_periods * self.period_s
        self.max_lead = int(max_lead_periods)
        self.master_timeout_s = master_timeout_periods * self.period_s
        self.credit = 0  # loop periods served minus steps and dropped steps
        self.periods = 0  # loop periods served (wall-time reference)
        self.steps = 0
        self.dropped = 0
        self.command_steps = 0  # steps run on a set-point arrival
        self.free_steps = 0  # steps run by the loop
        self.latched = 0  # set-points that did not run a step (held for the next one)
        self._last_command_step = -math.inf
        self._last_setpoint = -math.inf

    def master_present(self, now: float) -> bool:
        """A set-point arrived within ``master_timeout_periods`` periods before ``now``."""
        return now - self._last_setpoint <= self.master_timeout_s

    def on_setpoint(self, now: float) -> bool:
        """A set-point arrived at ``now``; True: run one step now (with it), else it is latched."""
        self._last_setpoint = now
        if (self.mode == "command" and self.credit - 1 >= -self.max_lead
                and now - self._last_command_step >= self.min_spacing_s):
            self.credit -= 1
            self.steps += 1
            self.command_steps += 1
            self._last_command_step = now
            return True
        self.latched += 1
        return False

    def on_tick(self, now: float, deadlines: int = 1) -> int:
        """The device's own loop ticked at ``now``, serving ``deadlines`` loop periods; returns the
        number of steps to run now (dropped ones are counted in :attr:`dropped`)."""
        deadlines = max(1, int(deadlines))
        self.periods += deadlines
        self.credit += deadlines
        if self.mode == "command" and self.master_present(now):
            due = self.credit - 1  # leave one step for the master's next set-point
        else:
            due = self.credit
        if due < 1:
            return 0
        n = min(due, self.max_steps)
        self.dropped += due - n
        self.credit -= due
        self.steps += n
        self.free_steps += n
        return n

    def stats(self) -> dict[str, int | str]:
        return {"sync": self.mode, "sync_command_steps": self.command_steps, "sync_free_steps": self.free_steps,
                "sync_latched_setpoints": self.latched, "sync_step_credit": self.credit}
