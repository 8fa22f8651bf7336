"""Real-time settings of a node process: SCHED_FIFO scheduling (parameter ``realtime_priority``) and
a CPU wake-up latency request (``cpu_dma_latency_us``), of the loop nodes (plant_sim, motor_driver,
joint_controller). No rclpy here.

The practice of ros2_control's controller manager: the control loop runs under ``SCHED_FIFO`` when the
system allows it, and runs on (with a warning) when it does not. Here the policy is applied to every
thread of the process, not only the spinning one: a message reaches a node through the middleware's
receive threads (Fast DDS's shared-memory and UDP listeners) before the executor thread sees it, and
those threads wait behind every other runnable thread of the machine too. Threads started later by a
FIFO thread inherit the policy (Linux ``PTHREAD_INHERIT_SCHED``), and so would processes it forks:
the grant :func:`configure_realtime` returns hands the process's scheduling back when released
(:class:`RealtimeGrant`; the last of the process's grants restores every thread's policy from before
the first), so an in-process stack (the test harness) leaves no FIFO test process behind whose
children (CPU hogs, an analysis run) would inherit SCHED_FIFO.

Why it matters on the project's 2-core VM (``benchmarks/ros_loop.py``, three node processes): under
the default scheduler the nodes' main threads waited for a CPU 8-21 % of the time, under
``SCHED_FIFO`` 1-4 %.

Risks, which is why the default is off (0): a FIFO thread that never sleeps takes a whole core from
every normal process, limited only by the kernel's RT throttling
(``/proc/sys/kernel/sched_rt_runtime_us``, by default 95 % of each second). The deadline loops sleep
between ticks; a node that cannot keep up (``plant_sim`` with a large ``realtime_factor``, the
``full`` model on a slow machine) does not. Requires ``CAP_SYS_NICE`` or an ``rtprio`` limit
(``ulimit -r``, ``/etc/security/limits.conf``) at least ``priority``.

CPU wake-up latency (Linux PM QoS, ``/dev/cpu_dma_latency``): while a process holds the device open
with a value written, the kernel keeps every CPU out of idle states whose exit latency exceeds it;
0 means the idle CPUs poll instead of halting. cyclictest does this by default for the same reason.
On the project's Firecracker VM the only other idle state is ``haltpoll`` with guest halt polling
disabled (kernel command line ``haltpoll.guest_halt_poll_ns=0``), so every wake-up of an idle vCPU
costs a trip through the hypervisor, and a message between node processes wakes two threads:
``benchmarks/results/ros_loop_ab/`` (multi process, command -> joint_states p50): default 1.65 ms,
SCHED_FIFO alone 1.20 ms, the latency request at 0 alone 0.80 ms, both 0.85 ms. The price: idle CPUs
spin (66-91 % of a core there; power on a laptop, host CPU in a VM); the request ends with the
process.
"""
from __future__ import annotations

import os
import sys
from typing import Any

__all__ = ["set_process_fifo_priority", "set_process_scheduling", "scheduling_summary", "CpuLatencyRequest",
           "RealtimeGrant", "configure_realtime", "realtime_values", "release_realtime", "set_timer_slack_ns"]

MAX_PRIORITY = 99


def set_process_fifo_priority(priority: int) -> str:
    """Put every thread of this process under ``SCHED_FIFO`` at ``priority`` (1-99).

    Returns a one-line summary for diagnostics (``"SCHED_FIFO 50 (7 threads)"``). Raises
    ValueError for a priority outside 1-99 and PermissionError (with what to do) when the system
    refuses it; on a refusal part way, the threads already changed get their previous policy back.
    """
    if not isinstance(priority, int) or not 1 <= priority <= MAX_PRIORITY:
        raise ValueError(f"realtime_priority must be an integer 1-{MAX_PRIORITY} (0 = off), got {priority!r}")
    try:
        n = set_process_scheduling(os.SCHED_FIFO, priority)
    except PermissionError as exc:
        raise PermissionError(
            f"SCHED_FIFO priority {priority} refused ({exc.strerror}): needs CAP_SYS_NICE or an rtprio limit "
            f">= {priority} (ulimit -r is {_rtprio_limit()}; see /etc/security/limits.conf)") from None
    return f"SCHED_FIFO {priority} ({n} threads)"


def set_process_scheduling(policy: int, priority: int) -> int:
    """Every thread of this process to ``policy`` (``os.SCHED_*``) at ``priority``; returns the
    number of threads changed (threads that end meanwhile are skipped). On PermissionError the
    threads already changed get their previous policy back and the error propagates. Lowering to
    ``SCHED_OTHER`` (priority 0) is always allowed: this is how a caller undoes a FIFO setting."""
    param = os.sched_param(priority)
    done: list[tuple[int, int, os.sched_param]] = []
    for tid in _thread_ids():
        try:
            before = os.sched_getscheduler(tid), os.sched_getparam(tid)
            os.sched_setscheduler(tid, policy, param)
        except ProcessLookupError:  # the thread ended meanwhile
            continue
        except PermissionError:
            for t, pol, par in reversed(done):
                try:
                    os.sched_setscheduler(t, pol, par)
                except OSError:
                    pass
            raise
        done.append((tid, *before))
    return len(done)


def scheduling_summary() -> str:
    """The scheduling policy and priority of the calling thread, e.g. ``"SCHED_OTHER"``."""
    policy = os.sched_getscheduler(0)
    name = {os.SCHED_OTHER: "SCHED_OTHER", os.SCHED_FIFO: "SCHED_FIFO", os.SCHED_RR: "SCHED_RR"}.get(policy, str(policy))
    prio = os.sched_getparam(0).sched_priority
    return name if prio == 0 else f"{name} {prio}"


_PR_SET_TIMERSLACK, _PR_GET_TIMERSLACK = 29, 30  # linux/prctl.h


def set_timer_slack_ns(slack_ns: int) -> int | None:
    """Set the calling thread's timer slack (ns, Linux ``prctl(PR_SET_TIMERSLACK)``); returns the
    previous value, or None where that is not available (not Linux, no libc).

    The kernel may end a timed sleep of a SCHED_OTHER thread up to its slack late (default 50 us)
    to batch wake-ups; SCHED_FIFO threads have none. A loop that waits for its next deadline (or
    an executor that waits for events until it) a fraction of a millisecond at a time lost 50-150
    us per wait on this VM (:class:`~shoulder_ros.nodes.loop.LoopDriver` sets 1 ns). ``slack_ns``
    0 sets the thread's default back (what a SCHED_FIFO thread reads as its current slack)."""
    if not isinstance(slack_ns, int) or slack_ns < 0:
        raise ValueError(f"timer slack must be an integer >= 0 ns, got {slack_ns!r}")
    if not sys.platform.startswith("linux"):
        return None
    try:
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        prev = int(libc.prctl(_PR_GET_TIMERSLACK, 0, 0, 0, 0))
        if prev < 0 or libc.prctl(_PR_SET_TIMERSLACK, ctypes.c_ulong(slack_ns), 0, 0, 0) != 0:
            return None
    except (OSError, AttributeError):  # pragma: no cover - no usable libc
        return None
    return prev


def _thread_ids() -> list[int]:
    try:
        return sorted(int(t) for t in os.listdir("/proc/self/task"))
    except OSError:  # no procfs: the calling thread only
        return [0]


def _rtprio_limit() -> str:
    try:
        import resource

        soft, _ = resource.getrlimit(resource.RLIMIT_RTPRIO)
        return "unlimited" if soft == resource.RLIM_INFINITY else str(soft)
    except (ImportError, AttributeError, OSError):
        return "unknown"


class CpuLatencyRequest:
    """A held PM QoS request on ``/dev/cpu_dma_latency``: CPUs stay out of idle states whose exit
    latency exceeds ``max_latency_us`` (0 = polling idle) until :meth:`release` or process exit.

    Raises ValueError for a negative value and PermissionError/FileNotFoundError (with what to do)
    when the device is missing or not writable (root or a udev rule giving the group write access).
    """

    DEVICE = "/dev/cpu_dma_latency"

    def __init__(self, max_latency_us: int, device: str = DEVICE) -> None:
        self._fd: int | None = None
        if not isinstance(max_latency_us, int) or max_latency_us < 0:
            raise ValueError(f"cpu_dma_latency_us must be an integer >= 0 (-1 = off), got {max_latency_us!r}")
        self.max_latency_us = max_latency_us
        self.device = device
        try:
            self._fd = os.open(device, os.O_WRONLY)
        except FileNotFoundError:
            raise FileNotFoundError(f"{device} does not exist (kernel without PM QoS)") from None
        except PermissionError:
            raise PermissionError(f"{device} is not writable by this user (needs root or a udev rule "
                                  f"granting write access)") from None
        try:
            os.write(self._fd, max_latency_us.to_bytes(4, sys.byteorder, signed=True))  # an s32 in native order
        except OSError:
            self.release()
            raise

    @property
    def active(self) -> bool:
        """True while the request is held."""
        return self._fd is not None

    def release(self) -> None:
        """Drop the request (idempotent; never raises: the kernel drops it with the descriptor)."""
        fd, self._fd = self._fd, None
        if fd is not None:
            try:
                os.close(fd)
            except OSError:
                pass

    def __del__(self) -> None:
        self.release()

    def __repr__(self) -> str:
        return f"CpuLatencyRequest({self.max_latency_us} us, {'held' if self.active else 'released'})"


class _SchedulingLeases:
    """The process's thread scheduling before its first FIFO grant, restored when the last grant is
    released. Module state on purpose: scheduling belongs to the process, whichever nodes share it."""

    def __init__(self) -> None:
        self.count = 0
        self.before: dict[int, tuple[int, os.sched_param]] = {}

    def acquire(self) -> None:
        if self.count == 0:
            self.before = {}
            for tid in _thread_ids():
                try:
                    self.before[tid] = (os.sched_getscheduler(tid), os.sched_getparam(tid))
                except ProcessLookupError:
                    continue
        self.count += 1

    def release(self) -> None:
        self.count -= 1
        if self.count > 0:
            return
        self.count = 0
        for tid in _thread_ids():  # threads started under FIFO inherited it: back to the default
            policy, param = self.before.get(tid, (os.SCHED_OTHER, os.sched_param(0)))
            try:
                os.sched_setscheduler(tid, policy, param)
            except OSError:  # ended meanwhile, or (raising back) not allowed: leave it
                continue
        self.before = {}


_LEASES = _SchedulingLeases()


class RealtimeGrant:
    """What :func:`configure_realtime` obtained: the PM QoS request (if any) and a lease on the
    process's SCHED_FIFO setting. :meth:`release` (idempotent) drops both; the process's last
    lease restores the scheduling its threads had before the first."""

    def __init__(self, request: CpuLatencyRequest | None, holds_lease: bool) -> None:
        self.request = request
        self._fifo = holds_lease  # a lease acquired by configure_realtime, now this grant's

    def release(self) -> None:
        if self.request is not None:
            self.request.release()
            self.request = None
        if self._fifo:
            self._fifo = False
            _LEASES.release()


def configure_realtime(node: Any, priority: int, cpu_dma_latency_us: int = -1) -> tuple[str, RealtimeGrant]:
    """Parameters ``realtime_priority`` and ``cpu_dma_latency_us`` of a loop node
    (:mod:`shoulder_ros.nodes.realtime`). Priority 0 leaves the scheduling alone, 1-99 puts every
    thread of the process under SCHED_FIFO at that priority; latency -1 leaves the CPU idle states
    alone, >= 0 holds a PM QoS request. A refusal by the system is logged as a warning and the node
    runs on without it (as ros2_control's controller manager does); values out of range raise
    ValueError. Returns (summary for diagnostics, the grant: release it in ``destroy_node`` with
    :func:`release_realtime`)."""
    fifo = False
    if priority == 0:
        summary = scheduling_summary()
    else:
        _LEASES.acquire()  # the threads' policies before this request, if it is the process's first
        try:
            summary = set_process_fifo_priority(priority)
            fifo = True
        except PermissionError as exc:
            node.get_logger().warning(f"{exc}; running without real-time priority")
            summary = f"{scheduling_summary()} (SCHED_FIFO {priority} refused)"
        except BaseException:
            _LEASES.release()
            raise
        if not fifo:
            _LEASES.release()
    request = None
    if cpu_dma_latency_us != -1:
        try:
            request = CpuLatencyRequest(cpu_dma_latency_us)
            summary += f"; cpu_dma_latency {cpu_dma_latency_us} us"
        except (PermissionError, FileNotFoundError) as exc:
            node.get_logger().warning(f"{exc}; CPU idle states left alone")
            summary += f"; cpu_dma_latency {cpu_dma_latency_us} us refused"
    return summary, RealtimeGrant(request, holds_lease=fifo)


def realtime_values(realtime_setup: str, callback_cpu: Any) -> dict[str, Any]:
    """Diagnostics values of a loop node's real-time settings and own CPU: ``scheduling`` (the
    calling thread's policy now), ``realtime_setup`` (what :func:`configure_realtime` asked and
    got) and ``callback_cpu_s`` (:class:`CallbackCpu`)."""
    return {"scheduling": scheduling_summary(), "realtime_setup": realtime_setup, "callback_cpu_s": callback_cpu.seconds}


def release_realtime(grant: RealtimeGrant | CpuLatencyRequest | None) -> None:
    """Release what :func:`configure_realtime` granted (None: nothing to do; idempotent)."""
    if grant is not None:
        grant.release()

