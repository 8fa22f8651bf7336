"""Test helpers for the bad-input red-team tests: a realistic recording written to CSV after an
edit of its channels, the single-axis starting model, and a CLI run that must refuse the file."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from shoulder_ros.analysis.cli import main
from shoulder_ros.io.bag_io import write_csv
from shoulder_ros.io.recording import Recording

#: inertia + offset + viscous + Coulomb, prismatic, starting values off the truths of the tests
AXIS_MODEL = ("model: single_axis\noptions: {gravity_form: prismatic}\neffects:\n  inertia: {mass_or_inertia: 50.0}\n"
              "  offset: {offset: 0.0}\n  viscous_friction: {Fv: 100.0}\n  coulomb_friction: {Fc: 10.0}\n")


def write_edited(rec: Recording, path: Path, edit) -> Path:
    """``rec`` with ``edit(channels)`` applied to a copy of its channels, written as CSV to ``path``."""
    ch = {k: np.array(v, dtype=float) for k, v in rec.channels.items()}
    edit(ch)
    write_csv(Recording(rec.t.copy(), ch), path)
    return path


def refused(capsys, args) -> str:
    """Run ``shoulder-analyze args``: it must exit 2 (refused) without a traceback; its stderr."""
    rc = main(args)
    err = capsys.readouterr().err
    assert rc == 2, err
    assert "Traceback" not in err
    return err
