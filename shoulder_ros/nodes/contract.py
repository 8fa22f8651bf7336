"""The topic contract of the nodes: topic names and joint names from ``msg_config/contract.yaml``,
the QoS profiles, JointState name lookups and header-stamp conversions.

The model input has two recorders: ``motor_driver/applied`` (the driver's writes, stamped with the
device time of the sample each answered) and, in simulation, the hardware topic
``plant_sim/applied`` (:data:`DEVICE_APPLIED`): the device's own report of the torque each of its
steps used, same names (motor_right, motor_left) and units (effort, N m; position and velocity
NaN), stamped with the device time at which those steps started. The analysis prefers the
device's report (``shoulder_ros.io.bag_io.recording_from_bag``).

QoS: every publisher is RELIABLE, KEEP_LAST with a history of 1 s of a 1 kHz topic (depth 1000),
so reliable subscribers (the recorder) and best-effort ones both match, and a recorder that does
not get the CPU for a while (beside two CPU hogs: stalls of 10-100 ms) is sent what it missed
instead of losing it (with depth 10 a separate-process recorder lost up to 83 % of each topic).
Subscribers that want only the newest sample keep depth 1 and never see the backlog. Control-loop subscribers of measurements use BEST_EFFORT KEEP_LAST 1:
at 1 kHz only the newest sample matters and a retransmission would only add latency; streamed
torque commands use RELIABLE KEEP_LAST 1 (newest only, not lost); sporadic commands (targets,
enable) RELIABLE KEEP_LAST 10.
"""
from __future__ import annotations

import functools
import math
import os
from typing import Any, Sequence

import numpy as np
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy

from shoulder_ros.model.parameters import config_dir
from shoulder_ros.model.yamlio import safe_load_file

__all__ = ["PUB_QOS", "LOOP_SUB_QOS", "CMD_SUB_QOS", "LATEST_SUB_QOS", "contract", "topic", "hw_topic",
           "JOINT_STATE_NAMES", "LINK_JOINTS", "MOTOR_JOINTS", "named", "NameIndex", "set_stamp_ns", "stamp_to_s",
           "s_to_stamp", "DEVICE_APPLIED"]

PUB_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000, reliability=ReliabilityPolicy.RELIABLE)
LOOP_SUB_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.BEST_EFFORT)
CMD_SUB_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10, reliability=ReliabilityPolicy.RELIABLE)
#: Streamed set-points (motor torques): reliable but only the newest kept, so a late subscriber
#: never works through a backlog of stale commands (which added 10+ ms of delay under load).
LATEST_SUB_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.RELIABLE)

@functools.lru_cache(maxsize=1)
def contract() -> dict[str, Any]:
    """The parsed ``msg_config/contract.yaml`` (read once; read-only use)."""
    return safe_load_file(os.path.join(config_dir(), "contract.yaml"))


def topic(name: str) -> str:
    """A contract topic name (raises KeyError for names the contract does not list)."""
    if name not in contract()["topics"]:
        raise KeyError(f"topic {name!r} is not in msg_config/contract.yaml")
    return name


def hw_topic(name: str) -> str:
    """A hardware-level topic name of the contract (``hw/...``, ``plant_sim/true_state``,
    ``plant_sim/applied``)."""
    if name not in contract()["hardware_topics"]:
        raise KeyError(f"hardware topic {name!r} is not in msg_config/contract.yaml")
    return name


#: the simulated device's report of what it applied per step (a hardware topic of the contract)
DEVICE_APPLIED: str = hw_topic("plant_sim/applied")
LINK_JOINTS: tuple[str, ...] = tuple(contract()["joints"]["link"])
MOTOR_JOINTS: tuple[str, ...] = tuple(contract()["joints"]["motors"])
JOINT_STATE_NAMES: tuple[str, ...] = tuple(contract()["joints"]["joint_states_order"])



def named(msg, field: str, names: Sequence[str]) -> np.ndarray:
    """Values of the JointState array ``field`` for ``names`` in that order (the message's own order
    is free); raises KeyError for a missing name, IndexError for a short array."""
    idx = {n: i for i, n in enumerate(msg.name)}
    values = getattr(msg, field)
    return np.array([values[idx[n]] for n in names], dtype=float)


class NameIndex:
    """:func:`named` for a stream of JointStates: the name -> index lookup is rebuilt only when the
    message's name list changes (at 1 kHz the names are the same every time)."""

    def __init__(self, names: Sequence[str]) -> None:
        self.names = tuple(names)
        self._key: list[str] | None = None
        self._idx: list[int] = []

    def __call__(self, msg, field: str) -> np.ndarray:
        """Like ``named(msg, field, self.names)``; same errors."""
        if msg.name != self._key:
            where = {n: i for i, n in enumerate(msg.name)}
            self._idx = [where[n] for n in self.names]  # KeyError for a missing name
            self._key = list(msg.name)
        values = getattr(msg, field)
        return np.array([values[i] for i in self._idx], dtype=float)



def set_stamp_ns(stamp, t_ns: int) -> None:
    """Write ``t_ns`` (ns) into an existing builtin_interfaces/Time in place."""
    stamp.sec, stamp.nanosec = divmod(int(t_ns), 1_000_000_000)


def stamp_to_s(stamp) -> float:
    """builtin_interfaces/Time -> seconds."""
    return stamp.sec + 1e-9 * stamp.nanosec


def s_to_stamp(t_s: float):
    """Seconds -> builtin_interfaces/Time."""
    from builtin_interfaces.msg import Time

    sec = math.floor(t_s)
    return Time(sec=int(sec), nanosec=int(round((t_s - sec) * 1e9)) % 1_000_000_000)
