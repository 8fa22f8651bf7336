"""Helpers for the model tests: a user effect written to a file outside the package."""
from __future__ import annotations

import textwrap
from pathlib import Path

PITCH_BRAKE_SOURCE = textwrap.dedent('''
    import math
    from shoulder_ros.model.effects import Effect, ParamSpec

    class PitchBrake(Effect):
        name = "pitch_brake"
        signature = "pitch velocity"
        has_torque = True

        def param_specs(self, robot):
            return (ParamSpec("damping_nm_s", 2.0, 0.0, 100.0, "N m s/rad"),)

        def generalized_torque(self, t_s, signals, values):
            return {torque}
''')


def write_pitch_brake(path: Path, torque: str) -> Path:
    """Write the user effect ``pitch_brake`` (parameter ``damping_nm_s``, default 2 N m s/rad) to
    ``path``; ``torque``: the Python expression of its generalised torque (pitch, yaw, right and
    left motor, N m) in ``t_s``, ``signals``, ``values`` and ``math``. Returns ``path``."""
    path.write_text(PITCH_BRAKE_SOURCE.format(torque=torque))
    return path
