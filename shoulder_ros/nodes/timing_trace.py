"""In-node timing trace: wall-clock events of the control loop kept in memory and written to one
``.npz`` file when the node is destroyed (parameter ``timing_trace_file`` of the loop nodes;
empty = off). No rclpy here.

What it is for: measuring the closed loop where it closes. ``benchmarks/ros_loop.py`` takes the
command -> applied -> joint_states latency from the controller's own trace (its command stamps and
the arrival of each ``joint_states`` in its callback) and the driver's (each hardware write),
instead of from a fourth process subscribing to the three 1 kHz streams: on two cores that probe used
a quarter of a core and was one more reader of every stream, so it changed what it measured.

Each channel is a fixed set of float64 fields. Times are seconds: arrival and publish times
(``*arrival_s``, ``published_s``) of the system clock (``time.time()``); ``stamp_s`` fields are
message header stamps, on the node clock (the system clock unless the node follows ``/clock``;
plant_sim's samples are on its device clock unless ``stamp_clock: wall``). float64 resolves 0.24 us
at today's epoch. Recording stops at
``max_events`` per channel (counted in ``dropped``), so a forgotten trace never grows without
bound: the default 600,000 rows (10 min at 1 kHz) of 4 fields is 19 MB. Appending a row costs
about 0.3 us.

File layout: one array per channel, shape (rows, fields), plus ``<channel>__fields`` (the field
names) and ``<channel>__dropped``. Read it back with :func:`load_trace`.
"""
from __future__ import annotations

import array
import os
from typing import Any, Mapping, Sequence

import numpy as np

__all__ = ["TimingTrace", "load_trace", "make_timing_trace", "save_timing_trace"]


class TimingTrace:
    """Channels of float64 rows, saved with :meth:`save` (idempotent: a second call rewrites)."""

    def __init__(self, path: str, channels: Mapping[str, Sequence[str]], max_events: int = 600_000) -> None:
        if not path:
            raise ValueError("timing trace needs a file path")
        if max_events < 1:
            raise ValueError(f"max_events must be >= 1, got {max_events}")
        self.path = path if path.endswith(".npz") else path + ".npz"
        bad = [name for name in channels if "__" in name or not name]
        if bad:
            raise ValueError(f"channel names must be non-empty without '__' (the file's suffix separator): {bad}")
        self.fields = {name: tuple(f) for name, f in channels.items()}
        self.max_events = int(max_events)
        self._data = {name: array.array("d") for name in self.fields}
        self._limit = {name: self.max_events * len(f) for name, f in self.fields.items()}
        self.dropped = {name: 0 for name in self.fields}
        parent = os.path.dirname(os.path.abspath(self.path))
        os.makedirs(parent, exist_ok=True)  # fail now, not at shutdown, when the place is unusable
        if not os.access(parent, os.W_OK):
            raise PermissionError(f"timing trace directory {parent} is not writable")

    def add(self, channel: str, *values: float) -> None:
        """Append one row (as many values as the channel has fields; KeyError for unknown channels)."""
        buf = self._data[channel]
        if len(buf) >= self._limit[channel]:
            self.dropped[channel] += 1
            return
        if len(values) != len(self.fields[channel]):
            raise ValueError(f"channel {channel!r} has fields {self.fields[channel]}, got {len(values)} values")
        buf.extend(values)

    def rows(self, channel: str) -> int:
        """Number of rows recorded on ``channel``."""
        return len(self._data[channel]) // len(self.fields[channel])

    def arrays(self) -> dict[str, np.ndarray]:
        """Channel name -> (rows, fields) array (copies)."""
        return {name: np.array(buf, dtype=float).reshape(-1, len(self.fields[name])) for name, buf in self._data.items()}

    def save(self) -> str:
        """Write the trace to :attr:`path` (through a temporary file, so a reader never sees half a
        file) and return the path."""
        out: dict[str, np.ndarray] = {}
        for name, arr in self.arrays().items():
            out[name] = arr
            out[f"{name}__fields"] = np.array(self.fields[name])
            out[f"{name}__dropped"] = np.array(self.dropped[name])
        tmp = self.path[:-4] + ".partial.npz"
        np.savez(tmp, **out)
        os.replace(tmp, self.path)
        return self.path


def load_trace(path: str) -> dict[str, dict[str, np.ndarray]]:
    """A saved trace as channel -> {field name: column, "_dropped": count}."""
    with np.load(path) as z:
        names = [k for k in z.files if "__" not in k]
        out: dict[str, dict[str, np.ndarray]] = {}
        for name in names:
            data, fields = z[name], [str(f) for f in z[f"{name}__fields"]]
            ch = {f: data[:, i] for i, f in enumerate(fields)}
            ch["_dropped"] = np.asarray(z[f"{name}__dropped"])
            out[name] = ch
        return out


def make_timing_trace(node: Any, path: str, channels: Mapping[str, Sequence[str]]) -> TimingTrace | None:
    """Parameter ``timing_trace_file`` of a loop node: "" = no trace, else a
    :class:`~shoulder_ros.nodes.timing_trace.TimingTrace` written to that path when the node is
    destroyed (``~`` and environment variables expanded)."""
    if not path:
        return None
    trace = TimingTrace(os.path.expandvars(os.path.expanduser(path)), channels)
    node.get_logger().info(f"timing trace of {sorted(channels)} -> {trace.path} (written at shutdown)")
    return trace


def save_timing_trace(node: Any, trace: TimingTrace | None) -> None:
    """Write ``trace`` (if any) at node shutdown; a failure is logged, never raised from destroy_node."""
    if trace is None:
        return
    try:
        trace.save()
    except OSError as exc:
        node.get_logger().error(f"timing trace not written to {trace.path}: {exc}")

