"""Red team (single axis, round 2): bad single-axis files through the CLI. Each is refused or
flagged with its row and time, never analysed silently, never a traceback.

Before this round a constant position column, or an axis at rest over the whole file (the encoder
dithering by one count), passed the check ("verdicts possible") and ``improve`` ended in a
traceback (``ValueError: no finite sample to score``); a constant force column passed the check
and ``improve`` printed "unexplained residual" at 1e13 x the floor with -inf..inf intervals. Now
the check refuses them (``constant_channel`` / ``no_motion``, exit 2, one line with the row).
The NaN block, the degrees-for-radians half and the time reset were already refused with their
row and time: kept here as guards. Data: realistic.pd_servo (seed 89, off the other tests' seeds).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import realistic as R
from edited_inputs import AXIS_MODEL, refused as _refused, write_edited as _write
from shoulder_ros.analysis.cli import main
from shoulder_ros.io.bag_io import write_csv

F, Q = R.axis_channels()
MODEL = AXIS_MODEL


@pytest.fixture(scope="module")
def base():
    law = R.truth_law(mass=45.5, viscous=160.0, coulomb=12.2, offset=0.7)
    return R.pd_servo(law, 8.0, seed=89)


@pytest.fixture(scope="module")
def model(tmp_path_factory) -> Path:
    p = tmp_path_factory.mktemp("m") / "axis.yaml"
    p.write_text(MODEL)
    return p




def test_constant_force_column_refused(tmp_path, base, model, capsys):
    p = _write(base, tmp_path / "const_f.csv", lambda ch: ch.__setitem__(F, np.full(len(base), 3.25)))
    err = _refused(capsys, ["improve", str(p), "--model", str(model), "--fit", "--quiet"])
    assert f"{F} row 0 (line 2, t=0 s): all {len(base)} finite values are 3.25" in err


def test_constant_position_column_refused_not_a_traceback(tmp_path, base, model, capsys):
    p = _write(base, tmp_path / "const_q.csv", lambda ch: ch.__setitem__(Q, np.full(len(base), 0.0123)))
    err = _refused(capsys, ["improve", str(p), "--model", str(model), "--fit", "--quiet"])
    assert f"{Q} row 0" in err and "constant column" in err
    _refused(capsys, ["check", str(p), "--model", str(model)])


def test_axis_at_rest_over_the_whole_file_refused(tmp_path, base, model, capsys):
    # the encoder dithers between two counts (quantum 5e-8 m), the force is noise around a hold
    rng = np.random.default_rng(5)
    n = len(base)

    def edit(ch):
        ch[Q] = 0.01 + 5e-8 * rng.integers(0, 2, n)
        ch[F] = 2.0 + rng.standard_normal(n)

    p = _write(base, tmp_path / "rest.csv", edit)
    err = _refused(capsys, ["diagnose", str(p), "--model", str(model), "--fit", "--quiet"])
    assert "row 0 (line 2, t=0 s): the mechanism is at rest over the whole recording" in err


def test_nan_block_degrees_and_time_reset_refused_with_their_rows(tmp_path, base, model, capsys):
    def nan(ch):
        ch[F][3000:3150] = np.nan

    err = _refused(capsys, ["improve", str(_write(base, tmp_path / "nan.csv", nan)), "--model", str(model),
                            "--quiet"])
    assert f"{F} row 3000 (line 3002, t=3 s): 150 non-finite value(s)" in err

    def deg(ch):
        ch[Q][4500:] = np.degrees(ch[Q][4500:])

    err = _refused(capsys, ["improve", str(_write(base, tmp_path / "deg.csv", deg)), "--model", str(model),
                            "--quiet"])
    assert f"{Q} row 4500 (line 4502, t=4.5 s): 1 seam(s)" in err

    p = write_csv(base, tmp_path / "back.csv")
    lines = p.read_text().splitlines()
    for i in range(5001, len(lines)):  # data row 5000 on: the clock jumped back by 0.5 s
        cells = lines[i].split(",")
        cells[0] = repr(float(cells[0]) - 0.5)
        lines[i] = ",".join(cells)
    p.write_text("\n".join(lines) + "\n")
    err = _refused(capsys, ["improve", str(p), "--model", str(model), "--quiet"])
    assert "time not strictly increasing" in err and "row 5000" in err


def test_clean_file_still_analysed(tmp_path, base, model, capsys):
    p = write_csv(base, tmp_path / "clean.csv")
    assert main(["check", str(p), "--model", str(model)]) == 0
    assert "verdicts possible" in capsys.readouterr().out
