"""A measured recording on a uniform time grid: the one data container of io and analysis."""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

__all__ = ["Recording"]


@dataclass
class Recording:
    """Measured data on a uniform time grid.

    ``channels`` maps ``<topic>/<joint>/<field>`` (e.g. ``joint_states/motor_right/position``,
    ``motor_driver/applied/motor_right/effort``) to arrays of the same length as ``t`` (s).

    The model input is ``motor_driver/applied/<motor>/effort`` (N m) whatever recorded it:
    :attr:`input_topic` names the source (``meta["input"]["topic"]``, filled by
    :func:`~shoulder_ros.io.bag_io.recording_from_bag`): ``plant_sim/applied``, the simulated
    device's own report of the torque each step used, when the bag has it, else the driver's
    ``motor_driver/applied``.
    """

    t: np.ndarray
    channels: dict[str, np.ndarray]
    source: str = ""
    meta: dict[str, Any] = field(default_factory=dict)

    @property
    def dt(self) -> float:
        """Median sample period (s), cached per time array (it is asked for on every prediction)."""
        key = (id(self.t), len(self.t))
        hit = self.__dict__.get("_dt_cache")
        if hit is not None and hit[0] == key:
            return hit[1]
        dt = float(np.median(np.diff(self.t))) if len(self.t) > 1 else 0.0
        self.__dict__["_dt_cache"] = (key, dt)
        return dt

    @property
    def input_topic(self) -> str:
        """The recorded topic the model-input channels came from (``motor_driver/applied`` when the
        recording does not say, e.g. a CSV)."""
        inp = (self.meta or {}).get("input")
        return str(inp["topic"]) if isinstance(inp, dict) and inp.get("topic") else "motor_driver/applied"

    def __len__(self) -> int:
        return len(self.t)

    def slice(self, start: int, stop: int) -> "Recording":
        return Recording(self.t[start:stop], {k: v[start:stop] for k, v in self.channels.items()},
                         self.source, dict(self.meta))
