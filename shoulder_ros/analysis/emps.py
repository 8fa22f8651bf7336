"""Loader of the EMPS benchmark data (Janot, Gautier, Brunot 2019) into a :class:`Recording`.

The EMPS is a DC motor driving a prismatic load through a ball screw under a PD position loop, sampled
at 1 kHz. Channels produced (single-axis family, axis name ``axis`` by default):

- ``motor_driver/applied/<axis>/effort`` = ``gtau * vir``: applied force (N), ``gtau`` = 35.15 N/V;
- ``joint_states/<axis>/position`` = ``qm``: measured motor-side position (m);
- ``reference/<axis>/position`` = ``qg``: the PD loop's reference (m);
- ``pulses/<axis>/effort`` = ``pulses_N`` (validation set only; already inside ``vir``).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import scipy.io

from shoulder_ros.analysis.family import Recording
from shoulder_ros.analysis.single_axis import input_channel, output_channel

__all__ = ["load_emps"]


def load_emps(path: str | Path, axis: str = "axis") -> Recording:
    """Read ``DATA_EMPS.mat`` or ``DATA_EMPS_PULSES.mat`` (scipy.io.loadmat) into a Recording."""
    try:
        d = scipy.io.loadmat(str(path))
    except (scipy.io.matlab.MatReadError, NotImplementedError, ValueError, OSError) as exc:  # v7.3 = HDF5
        raise ValueError(f"{path}: not a readable MATLAB file ({type(exc).__name__}: {exc})") from None
    for key in ("t", "qm", "vir", "gtau"):
        if key not in d:
            raise ValueError(f"{path}: not an EMPS data file (no {key!r})")
    t = np.ravel(d["t"]).astype(float)
    gtau = float(np.ravel(d["gtau"])[0])
    ch = {input_channel(axis): gtau * np.ravel(d["vir"]).astype(float),
          output_channel(axis): np.ravel(d["qm"]).astype(float)}
    if "qg" in d:
        ch[f"reference/{axis}/position"] = np.ravel(d["qg"]).astype(float)
    if "pulses_N" in d:
        ch[f"pulses/{axis}/effort"] = np.ravel(d["pulses_N"]).astype(float)
    meta = {"gtau_N_per_V": gtau}
    for key in ("kp", "kv"):
        if key in d:
            meta[key] = float(np.ravel(d[key])[0])
    # The file's time stamps jitter at the 1e-8 s level; use the uniform grid they sample. Stamps
    # further off (gaps, a time reset) are kept as they are, for the recording check to report.
    dt = np.diff(t)
    period = float(np.median(dt)) if len(dt) else 0.0
    if len(dt) and period > 0 and np.all(np.abs(dt / period - 1.0) < 1e-3):
        t = t[0] + np.arange(len(t)) * period
    return Recording(t, ch, source=str(path), meta=meta)
