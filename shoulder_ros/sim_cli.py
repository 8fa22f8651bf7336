"""``shoulder-sim``: batch simulation, the paper's free responses, and virtual experiments.

    shoulder-sim run --model YAML --input CSV --initial PITCH_DEG,YAW_DEG --out CSV [--disabled]
    shoulder-sim free-response [--model full] [--duration 5] [--out-dir out/free_response]
    shoulder-sim record --model TRUTH.yaml [--experiment NAME] --duration S --seed N --out BAG

The input CSV has columns ``t`` (s, uniform), ``motor_right`` and ``motor_left`` (N m, held over
each sample); the output CSV one column per named signal (SI units): the true signals, after the
model's output-side user effects (``transform_outputs``, applied over the whole record as the
analysis's replay applies them; ``--no-output-effects``: the plant's signals untransformed).
``record`` applies them sample by sample before the sensor model (the controller sees them) and
refuses, with a one-line error naming it, an output transform that does not declare the past it
reads (``output_memory_s``; see :mod:`shoulder_ros.model.effects.outputs`).
"""
from __future__ import annotations

import argparse
import csv
import math
import os
import sys
import time

import numpy as np

from .model import ConfigError, Plant, load_model
from .model.effects.outputs import apply_output_transforms, output_transforms

__all__ = ["main", "read_input_csv", "write_signals_csv"]


class InputError(ValueError):
    """The input file is wrong; the message names the line and column."""


def read_input_csv(path: str) -> tuple[np.ndarray, np.ndarray]:
    """(t, tau (N x 2)) from a CSV with columns t, motor_right, motor_left."""
    try:
        fh = open(path, newline="", encoding="utf-8")
    except OSError as exc:
        raise InputError(f"{path}: cannot open: {exc}") from exc
    with fh:
        reader = csv.reader(fh)
        try:
            header = [h.strip() for h in next(reader)]
        except StopIteration as exc:
            raise InputError(f"{path}: empty file") from exc
        need = ["t", "motor_right", "motor_left"]
        missing = [c for c in need if c not in header]
        if missing:
            raise InputError(f"{path}: missing column(s) {missing}; found {header}")
        idx = [header.index(c) for c in need]
        rows = []
        for lineno, row in enumerate(reader, start=2):
            if not row or all(not c.strip() for c in row):
                continue
            vals = []
            for c, i in zip(need, idx):
                try:
                    v = float(row[i])
                except (IndexError, ValueError) as exc:
                    raise InputError(f"{path}: line {lineno}, column '{c}': not a number: {row[i] if i < len(row) else ''!r}") from exc
                if not math.isfinite(v):
                    raise InputError(f"{path}: line {lineno}, column '{c}': not finite ({v})")
                vals.append(v)
            rows.append(vals)
    if len(rows) < 2:
        raise InputError(f"{path}: need at least two samples")
    a = np.array(rows)
    t = a[:, 0]
    d = np.diff(t)
    if np.any(d <= 0):
        k = int(np.argmax(d <= 0)) + 3
        raise InputError(f"{path}: line {k}: time 't' must increase")
    if np.max(np.abs(d - np.median(d))) > 1e-6 * np.median(d) + 1e-9:
        raise InputError(f"{path}: time 't' must be uniformly sampled (resample the input first)")
    return t, a[:, 1:3]


def write_signals_csv(path: str, t: np.ndarray, signals: dict[str, np.ndarray]) -> None:
    """One column per signal, ``t`` first."""
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    names = list(signals)
    data = np.column_stack([t] + [signals[n] for n in names])
    with open(path, "w", newline="", encoding="utf-8") as fh:
        fh.write(",".join(["t"] + names) + "\n")
        np.savetxt(fh, data, delimiter=",", fmt="%.10g")


def _parse_initial(text: str) -> tuple[float, float]:
    try:
        p, y = (float(v) for v in text.split(","))
    except ValueError as exc:
        raise InputError(f"--initial must be PITCH_DEG,YAW_DEG, got {text!r}") from exc
    return math.radians(p), math.radians(y)


def _cmd_run(args) -> int:
    cfg = load_model(args.model)
    t, tau = read_input_csv(args.input)
    p0, y0 = _parse_initial(args.initial)
    plant = Plant(cfg)
    t0 = time.perf_counter()
    res = plant.simulate(t, tau, plant.rest_state(p0, y0), enabled=not args.disabled)
    signals = res.signals
    transforms = [] if args.no_output_effects else output_transforms(cfg)
    if transforms:
        signals = apply_output_transforms(transforms, t, signals)
    wall = time.perf_counter() - t0
    write_signals_csv(args.out, t, signals)
    if transforms:
        print(f"output-side user effects applied: {', '.join(n for n, _, _ in transforms)}", file=sys.stderr)
    dur = t[-1] - t[0] + (t[1] - t[0])
    print(f"simulated {dur:.3f} s of model '{cfg.name}' in {wall:.3f} s ({dur / max(wall, 1e-9):.0f}x real time); "
          f"{len(res.signals)} signals -> {args.out}", file=sys.stderr)
    return 0


def _cmd_free_response(args) -> int:
    from .free_response import run_free_responses

    run_free_responses(args.model, args.duration, args.out_dir)
    return 0


def _cmd_record(argv: list[str]) -> int:
    from .analysis.virtual_experiment import record_main

    return int(record_main(argv) or 0)


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] == "record":
        try:
            return _cmd_record(argv[1:])
        except (ConfigError, InputError, ValueError) as exc:
            print(f"shoulder-sim record: error: {exc}", file=sys.stderr)
            return 2
    ap = argparse.ArgumentParser(prog="shoulder-sim", description=__doc__.split("\n\n")[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("run", help="simulate a torque input CSV")
    r.add_argument("--model", required=True, help="model YAML or shipped name (nominal, full)")
    r.add_argument("--input", required=True, help="CSV with t, motor_right, motor_left (N m)")
    r.add_argument("--initial", default="0,0", help="initial PITCH_DEG,YAW_DEG at rest")
    r.add_argument("--out", required=True, help="output CSV")
    r.add_argument("--disabled", action="store_true", help="drives off (amplifiers disabled)")
    r.add_argument("--no-output-effects", action="store_true",
                   help="write the plant's signals without the output-side user effects")
    f = sub.add_parser("free-response", help="the paper's two unpowered free responses (Figs. 7-8)")
    f.add_argument("--model", default="full")
    f.add_argument("--duration", type=float, default=5.0)
    f.add_argument("--out-dir", default=os.path.join("out", "free_response"))
    sub.add_parser("record", help="virtual experiment to a rosbag2 (see shoulder-sim record --help)")
    args = ap.parse_args(argv)
    try:
        return _cmd_run(args) if args.cmd == "run" else _cmd_free_response(args)
    except (ConfigError, InputError, ValueError) as exc:
        print(f"shoulder-sim {args.cmd}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
