"""``shoulder-analyze``: compare a model with a recording, diagnose missing effects, improve the
model step by step, write a report, export a bag to CSV.

Inputs: a rosbag2 directory (``--remap recorded:=contract`` renames topics, e.g.
``--remap /my_js:=joint_states``), a CSV with ``t`` and ``<topic>/<joint>/<field>`` columns, or an
EMPS ``.mat`` file; a model configuration YAML (``--model``; ``model: single_axis`` or ``shoulder``).

Examples::

    shoulder-analyze compare  DATA_EMPS.mat --model msg_config/models/emps_initial.yaml --fit
    shoulder-analyze diagnose DATA_EMPS.mat --model emps_initial.yaml --fit --json diag.json
    shoulder-analyze improve  DATA_EMPS.mat --model emps_initial.yaml --fit --out-model emps_improved.yaml \
        --validate DATA_EMPS_PULSES.mat --json improve.json --report report.html
    shoulder-analyze report   bag_dir --model shoulder_nominal.yaml --fit --out report.html
    shoulder-analyze export   bag_dir --out data.csv --remap /my_js:=joint_states
"""
from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from shoulder_ros.analysis.family import ModelFamily, Recording

__all__ = ["main", "load_recording", "parse_remap", "cmd_check"]


def parse_remap(items: Sequence[str] | None) -> dict[str, str]:
    """``["a:=b", ...]`` -> {"a": "b"} (recorded name -> contract name)."""
    out = {}
    for it in items or []:
        if ":=" not in it:
            raise SystemExit(f"--remap expects FROM:=TO, got {it!r}")
        a, b = it.split(":=", 1)
        out[a] = b
    return out


def load_recording(path: str | Path, remap: dict[str, str] | None = None, family: ModelFamily | None = None,
                   *, check: bool = True, clean: bool = True, quiet: bool = False,
                   min_keep: float | None = None) -> Recording:
    """A Recording from a bag directory, a CSV file or an EMPS .mat file, checked before use.

    With ``check`` (default) :func:`shoulder_ros.analysis.data_check.check_and_clean` runs (for
    ``family``'s channels when given, else every channel): what it cuts or resamples is printed as
    ``note:`` lines on stderr (unless ``quiet``) and the result is in ``rec.meta["check"]``.

    Raises:
        RecordingError: the file cannot be read (any reader error, one line) or the check refuses it
            (``lines`` = one line per reason: file, column, row, time); ``clean=False`` refuses
            instead of cutting; ``min_keep``: least share of the samples a cut may keep (0.8).
    """
    from shoulder_ros.analysis.data_check import RecordingError, check_and_clean
    from shoulder_ros.io.bag_io import BagReadError, CsvFormatError

    p = Path(path)
    if not p.exists():
        raise RecordingError(f"{p}: no such file or directory")
    try:
        if p.suffix.lower() == ".mat":
            from shoulder_ros.analysis.emps import load_emps

            rec = load_emps(p)
        elif p.suffix.lower() == ".csv":
            from shoulder_ros.io.bag_io import read_csv

            rec = read_csv(p)
        elif p.is_dir():
            from shoulder_ros.io.bag_io import recording_from_bag

            rec = recording_from_bag(p, remap=remap or None)
        else:
            raise RecordingError(f"{p}: not a bag directory, .csv or .mat file")
    except RecordingError:
        raise
    except (CsvFormatError, BagReadError) as exc:
        raise RecordingError(_one_line(exc)) from None
    except (OSError, ValueError, KeyError, TypeError) as exc:  # unreadable / malformed input file
        msg = _one_line(exc)
        raise RecordingError(msg if msg.startswith(str(p)) else f"{p}: cannot read: {type(exc).__name__}: {msg}") from None
    if not check:
        return rec
    from shoulder_ros.analysis.data_check import MIN_KEEP_FRACTION

    rec, _res, notes = check_and_clean(rec, family, clean=clean, file=str(p),
                                       min_keep=MIN_KEEP_FRACTION if min_keep is None else min_keep)
    if not quiet:
        for n in notes:
            print(n, file=sys.stderr)
    return rec


def _one_line(exc: BaseException) -> str:
    text = " ".join(str(exc).split())
    return text if len(text) <= 400 else text[:397] + "..."


def _jsonable(x: Any) -> Any:
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return _jsonable(x.tolist())
    if isinstance(x, (np.floating, float)):
        return float(x) if math.isfinite(float(x)) else None
    if isinstance(x, np.integer):
        return int(x)
    return x


def _write_json(path: str | None, obj: dict) -> None:
    if path:
        Path(path).write_text(json.dumps(_jsonable(obj), indent=2), encoding="utf-8")


def _progress(args) -> Any:
    if args.quiet:
        return None
    from shoulder_ros.analysis.identify import stderr_progress

    return stderr_progress


def _setup(args) -> tuple[ModelFamily, Recording, str]:
    """Model, checked (and, unless ``--no-clean``, cleaned) recording, and residual mode."""
    from shoulder_ros.analysis.compare import default_mode
    from shoulder_ros.analysis.data_check import InputError
    from shoulder_ros.analysis.families import load_family

    try:
        fam = load_family(args.model, extra_effects=args.effect or [])
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise InputError(f"{args.model}: cannot load the model: {_one_line(exc)}") from None
    rec = load_recording(args.data, parse_remap(args.remap), fam, clean=not getattr(args, "no_clean", False),
                         min_keep=getattr(args, "min_keep", None))
    mode = args.mode or default_mode(fam, rec)
    return fam, rec, mode


def _fit_base(fam: ModelFamily, rec: Recording, mode: str, args) -> tuple[ModelFamily, list[dict]]:
    from shoulder_ros.analysis.identify import fit_effects

    if not args.fit:
        return fam, []
    res = fit_effects(fam, rec, mode, horizon_s=args.horizon, stride=args.stride, max_nfev=args.max_nfev,
                      progress=_progress(args), label="model (--fit)")
    return res.family, [p.as_dict() for p in res.params]


def _print_params(params: list[dict], indent: str = "    ") -> None:
    for p in params:
        lo, hi = p["ci95"]
        src = p.get("ci95_source", "")
        ls = p.get("ci95_least_squares") or [lo, hi]
        tag = (f"; jackknife over {p.get('jackknife_folds')} time folds, least squares {ls[0]:.5g} .. {ls[1]:.5g}"
               if src.startswith("jackknife") else f"; {src}" if src and src != "least squares" else "")
        print(f"{indent}{p['effect']}.{p['name']} = {p['value']:.5g} {p['unit']}  (95 % CI {lo:.5g} .. {hi:.5g}{tag})")


def _print_metrics(label: str, cmp: dict) -> None:
    for m, c in cmp.items():
        for ch, met in c.metrics.items():
            print(f"{label:8s} {m:17s} {ch:40s} nrmse {met['nrmse']:.4f}  fit {met['fit_percent']:6.2f} %  "
                  f"rel.err {100 * met['relative_error']:.2f} %")
        for ch, w in c.whiteness.items():
            print(f"{'':8s} {m:17s} {ch:40s} whiteness: {100 * w['fraction_inside']:.0f} % of lags in +-{w['band']:.3g}")


def cmd_compare(args) -> int:
    from shoulder_ros.analysis.compare import compare, skipped_modes

    fam, rec, mode = _setup(args)
    modes = [args.mode] if args.mode else None
    try:
        before = compare(fam, rec, modes, args.horizon)
    except ValueError as exc:  # a mode the model does not support: one line, no traceback
        print(f"shoulder-analyze compare: {exc}", file=sys.stderr)
        return 2
    fitted, params = _fit_base(fam, rec, mode, args)
    after = compare(fitted, rec, modes, args.horizon) if args.fit else before
    _print_metrics("model", before)
    if not modes:
        for m, why in skipped_modes(fam, rec).items():
            print(f"note: {m} not scored: {why}")
    if args.fit:
        print("fitted parameters:")
        _print_params(params)
        _print_metrics("fitted", after)
    out = {"modes": {m: c.summary() for m, c in after.items()},
           "metrics": {"before": {"mode": mode, "channels": before[mode].metrics, "nrmse": before[mode].overall_nrmse},
                       "after": {"mode": mode, "channels": after[mode].metrics, "nrmse": after[mode].overall_nrmse}},
           "skipped_modes": skipped_modes(fitted, rec), "params": params, "model": fitted.to_config()}
    if args.validate:
        val = load_recording(args.validate, parse_remap(args.remap))
        vc = compare(fitted, val, list(after), args.horizon)
        _print_metrics("valid.", vc)
        out["validation"] = {m: c.summary() for m, c in vc.items()}
    _write_json(args.json, out)
    return 0


def _diag_kwargs(args) -> dict:
    return {"horizon_s": args.horizon, "stride": args.stride, "max_nfev": args.max_nfev,
            "min_fraction": args.min_fraction, "progress": _progress(args)}


def _print_diagnosis(d) -> None:
    print(f"verdict: {d.verdict}")
    print(f"  mode {d.mode}, {d.base.n} scored samples; residual / noise floor: "
          + ", ".join(f"{c.rsplit('/', 2)[-2]}/{c.rsplit('/', 1)[-1]} {r:.3g}x" for c, r in d.floor_ratio.items()))
    for c in d.candidates:
        if c.status != "fitted":
            print(f"  {c.effect:24s} {c.status}: {c.note}")
            continue
        flag = "FOUND" if c.found else ("significant, flagged" if c.significant else
                                        ("not identifiable" if not c.identifiable else ""))
        print(f"  {c.effect:24s} held-out gain {100 * c.heldout_gain:7.2f} %  in-sample {100 * c.explained_fraction:7.2f} %"
              f"  folds {c.cv.get('improved_folds', 0)}/{c.cv.get('informative_folds', 0)}  {flag}")
        _print_params([p.as_dict() for p in c.params], indent="      ")
        if c.note:
            print(f"      note: {c.note}")
    for f in d.flags:
        print(f"  flag: {f}")
    if d.held:
        print("  held fixed: " + "; ".join(f"{h['effect']}.{h['name']} = {h['value']:.4g} {h['unit']} ({h['why']})"
                                          for h in d.held))
    for n in d.notes:
        if "noise floor" in n or "not scored" in n or "cannot be separated" in n:
            print(f"  {n}")
    _print_clues(getattr(d, "clues", None) or {})


def _print_clues(c: dict, indent: str = "  ") -> None:
    from shoulder_ros.analysis.clues import clue_lines

    if c:
        print(f"{indent}clues:")
        for line in clue_lines(c, indent + "  "):
            print(line)


def cmd_diagnose(args) -> int:
    from shoulder_ros.analysis.diagnose import diagnose

    if _refuse_mode(args):  # a mode the model does not offer: one line, exit 2 (no traceback)
        return 2

    fam, rec, mode = _setup(args)
    d = diagnose(fam, rec, mode, fit_base=args.fit, **_diag_kwargs(args))
    print("model parameters:")
    _print_params([p.as_dict() for p in d.base.params])
    _print_diagnosis(d)
    out = d.as_dict(rec, args.horizon)
    print(f"nrmse before {out['metrics']['before']['nrmse']:.4f}, after adding the best candidate "
          f"{out['metrics']['after']['nrmse']:.4f}")
    _write_json(args.json, out)
    return 0


def _improve(args):
    from shoulder_ros.analysis.diagnose import improve, metrics_summary

    fam, rec, mode = _setup(args)
    res = improve(fam, rec, mode, fit_base=args.fit, max_steps=args.max_steps, **_diag_kwargs(args))
    out = res.diagnoses[0].as_dict(rec, args.horizon)
    out["verdict"] = res.diagnoses[-1].verdict
    out["ranking"] = [c.as_dict() for c in res.diagnoses[-1].candidates]
    out["first_ranking"] = [c.as_dict() for c in res.diagnoses[0].candidates]
    out["metrics"] = {"before": res.steps[0]["metrics"], "after": res.steps[-1]["metrics"]}
    out["steps"] = res.steps
    out["clues"] = res.clues  # the final model's (each step's are in steps[i]["clues"])
    out["model"] = res.family.to_config()
    if args.validate:
        val = load_recording(args.validate, parse_remap(args.remap))
        out["validation"] = {"source": str(args.validate), "metrics": metrics_summary(res.family, val, mode, args.horizon)}
    return fam, rec, mode, res, out


def _refuse_mode(args) -> bool:
    """Print the one-line reason and return True when ``--mode`` is one the model does not offer."""
    from shoulder_ros.analysis.compare import mode_refusal
    from shoulder_ros.analysis.families import load_family

    if not getattr(args, "mode", None):
        return False
    try:
        fam = load_family(args.model, extra_effects=args.effect or [])
    except Exception:  # noqa: BLE001 - a model that does not load is reported by _setup
        return False
    msg = mode_refusal(fam, args.mode)
    if msg:
        print(f"shoulder-analyze {args.cmd}: {msg}", file=sys.stderr)
    return msg is not None


def cmd_improve(args) -> int:
    from shoulder_ros.analysis.families import describe_improvement, save_config

    if _refuse_mode(args):
        return 2
    _fam, _rec, _mode, res, out = _improve(args)
    for s in res.steps:
        chans = ", ".join(f"{ch}: nrmse {m['nrmse']:.4f} rel.err {100 * m['relative_error']:.2f} %"
                          for ch, m in s["metrics"]["channels"].items())
        print(f"step {s['step']}: {s['effect'] or 'start'} -> {chans}")
        _print_params(s["params"], indent="    ")
        _print_clues(s.get("clues") or {}, indent="    ")
    print(f"final verdict: {out['verdict']}")
    for f in res.diagnoses[-1].flags if res.diagnoses else ():
        print(f"  flag: {f}")
    for n in res.diagnoses[-1].notes if res.diagnoses else ():
        if "cannot be separated" in n:  # what the recording cannot tell apart (a family's scoring note)
            print(f"  note: {n}")
    if "validation" in out:
        for ch, m in out["validation"]["metrics"]["channels"].items():
            print(f"validation ({args.validate}): {ch}: nrmse {m['nrmse']:.4f} rel.err {100 * m['relative_error']:.2f} %")
    if args.out_model:
        name, desc = describe_improvement(args.model, res.steps, args.data, fitted_base=bool(args.fit))
        save_config(res.family, args.out_model, name=name, description=desc)
        print(f"improved model written to {args.out_model} ({name})")
    _write_json(args.json, out)
    if args.report:
        _report(args, _fam, _rec, res, out)
    return 0


def _report(args, fam, rec, res, out) -> Path:
    """Compare the starting and the final model in every mode each supports, locate the
    diagnosis mode's residuals, and write the one-file HTML report (``args.report``)."""
    from shoulder_ros.analysis.compare import compare, skipped_modes
    from shoulder_ros.analysis.locate import locate
    from shoulder_ros.analysis.report import write_report

    start = res.diagnoses[0].base_family
    final = res.family
    mode = out.get("mode") or res.diagnoses[-1].mode
    before = compare(start, rec, None, args.horizon)
    after = compare(final, rec, None, args.horizon)
    located = {mode: locate(start, rec, before[mode].residual)} if mode in before else {}
    located_after = {mode: locate(final, rec, after[mode].residual)} if mode in after else {}
    skipped = {"starting model": skipped_modes(start, rec), "final model": skipped_modes(final, rec)}
    path = write_report(args.report, rec, before, after, result=_jsonable(out), located=located,
                        located_after=located_after, family=final, skipped=skipped,
                        final_notes=list(getattr(res.diagnoses[-1], "notes", []) or []),
                        title=f"shoulder-analyze: {Path(str(args.data)).name} against {args.model}",
                        model_labels=("starting model", "final model"))
    print(f"report written to {path} ({path.stat().st_size / 1e6:.2f} MB)")
    return path


def cmd_report(args) -> int:
    if _refuse_mode(args):
        return 2
    args.report = args.out
    fam, rec, _mode, res, out = _improve(args)
    print(f"final verdict: {out['verdict']}")
    _report(args, fam, rec, res, out)
    _write_json(args.json, out)
    return 0


def cmd_locate(args) -> int:
    """Where and when the model fails, and the clues (no candidate search): worst windows, the
    residual's spectral peaks, and the clue sentences of :mod:`shoulder_ros.analysis.clues`."""
    from shoulder_ros.analysis.clues import clues
    from shoulder_ros.analysis.compare import compare_mode
    from shoulder_ros.analysis.locate import locate

    if _refuse_mode(args):
        return 2
    fam, rec, mode = _setup(args)
    fam, params = _fit_base(fam, rec, mode, args)
    cmp = compare_mode(fam, rec, mode, args.horizon, tests=False)
    loc = locate(fam, rec, cmp.residual)
    c = clues(fam, rec, mode, cmp.residual, horizon_s=args.horizon)
    print(f"mode {mode}")
    for ch, info in loc.items():
        ww = info["worst_windows"][:3]
        peaks = ", ".join(f"{f:.3g} Hz" for f in info["spectrum"]["peaks_hz"][:3])
        print(f"  {ch}: worst windows " + ", ".join(f"{w['start_s']:.2f}-{w['stop_s']:.2f} s "
                                                   f"({w['ratio_to_overall']:.2g}x)" for w in ww)
              + (f"; spectral peaks {peaks}" if peaks else ""))
    _print_clues(c)
    _write_json(args.json, {"mode": mode, "params": params, "locate": loc, "clues": c})
    return 0


def cmd_suggest(args) -> int:
    """Propose a sparse physical law for the residual and write it as a user effect
    (:mod:`shoulder_ros.analysis.suggest`)."""
    from shoulder_ros.analysis.suggest import run_cli

    return run_cli(args, _setup, _write_json)


def cmd_export(args) -> int:
    from shoulder_ros.io.bag_io import export_bag_csv

    rec = export_bag_csv(args.data, args.out, remap=parse_remap(args.remap) or None, rate_hz=args.rate)
    print(f"{args.out}: {len(rec)} samples, {len(rec.channels)} channels")
    return 0


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="shoulder-analyze", description=__doc__.split("\n\n")[0])
    sub = p.add_subparsers(dest="cmd", required=True)

    def common(sp, model: bool = True) -> None:
        sp.add_argument("data", help="rosbag2 directory, CSV file or EMPS .mat file")
        sp.add_argument("--remap", action="append", metavar="FROM:=TO", help="rename a recorded topic")
        if not model:
            return
        sp.add_argument("--model", required=True, help="model configuration YAML")
        sp.add_argument("--effect", action="append", metavar="PATH.py", help="load a user effect file")
        sp.add_argument("--fit", action="store_true", help="fit the parameters of the model's effects first")
        sp.add_argument("--mode", choices=["free_run", "short_horizon", "inverse_dynamics"])
        sp.add_argument("--horizon", type=float, default=0.2, help="short-horizon reset period (s)")
        sp.add_argument("--stride", type=int, default=1, help="score every n-th sample (speed)")
        sp.add_argument("--max-nfev", type=int, default=12, help="max function evaluations per fit iteration budget")
        sp.add_argument("--min-fraction", type=float, default=0.05, help="practical explained-fraction threshold")
        sp.add_argument("--json", help="write results as JSON")
        sp.add_argument("--validate", help="second recording scored with the final model, no refit")
        sp.add_argument("--quiet", action="store_true", help="no progress output")
        sp.add_argument("--no-clean", action="store_true", help="refuse a recording the check would cut or resample")
        sp.add_argument("--min-keep", type=float, help="least share of the samples a cut may keep (default 0.8)")

    sp = sub.add_parser("compare", help="replay the recording through the model and score it")
    common(sp)
    sp.set_defaults(func=cmd_compare)
    sp = sub.add_parser("diagnose", help="rank the candidate effects missing from the model")
    common(sp)
    sp.set_defaults(func=cmd_diagnose)
    sp = sub.add_parser("improve", help="diagnose, add the best effect, repeat")
    common(sp)
    sp.add_argument("--out-model", help="write the improved model YAML")
    sp.add_argument("--max-steps", type=int, default=6)
    sp.add_argument("--report", help="also write an HTML report")
    sp.set_defaults(func=cmd_improve)
    sp = sub.add_parser("report", help="improve and write a self-contained HTML report")
    common(sp)
    sp.add_argument("--out", required=True, help="HTML file (one self-contained page, images embedded)")
    sp.add_argument("--max-steps", type=int, default=6)
    sp.set_defaults(func=cmd_report)
    sp = sub.add_parser("locate", help="where and when the model fails, and the clues to what is missing")
    common(sp)
    sp.set_defaults(func=cmd_locate)
    sp = sub.add_parser("check", help="check the recording (NaN, gaps, units, seams, standstills...); exit 2 if refused")
    common(sp, model=False)
    sp.add_argument("--model", help="model configuration YAML (only its channels count)")
    sp.add_argument("--effect", action="append", metavar="PATH.py", help="load a user effect file")
    sp.add_argument("--no-clean", action="store_true", help="refuse what cleaning would cut or resample")
    sp.add_argument("--min-keep", type=float, help="least share of the samples a cut may keep (default 0.8)")
    sp.add_argument("--json", help="write the findings as JSON")
    sp.set_defaults(func=cmd_check)
    sp = sub.add_parser("export", help="bag -> CSV")
    common(sp, model=False)
    sp.add_argument("--out", required=True, help="CSV file")
    sp.add_argument("--rate", type=float, help="grid rate (Hz); default: the joint_states median rate")
    sp.set_defaults(func=cmd_export)
    sp = sub.add_parser("suggest", help="propose a sparse physical law for the residual, write it as a user effect")
    common(sp)
    sp.add_argument("-o", "--out", metavar="EFFECT.py", help="write the proposed law as a user-effect file")
    sp.add_argument("--name", default="suggested_law", help="the effect's name in that file")
    sp.add_argument("--max-terms", type=int, default=8, help="most terms in the law")
    sp.add_argument("--min-gain", type=float, default=0.05, help="least held-out gain of a proposed law")
    sp.set_defaults(func=cmd_suggest)
    return p


def cmd_check(args) -> int:
    """Print every finding of the recording check (and what cleaning would do); 2 if refused."""
    from shoulder_ros.analysis.data_check import RecordingError, check_recording, clean_recording

    fam = None
    if args.model:
        from shoulder_ros.analysis.data_check import InputError
        from shoulder_ros.analysis.families import load_family

        try:
            fam = load_family(args.model, extra_effects=args.effect or [])
        except (OSError, ValueError, KeyError, TypeError) as exc:
            raise InputError(f"{args.model}: cannot load the model: {_one_line(exc)}") from None
    rec = load_recording(args.data, parse_remap(args.remap), check=False)
    res = check_recording(rec, fam, **({"min_keep": args.min_keep} if args.min_keep is not None else {}))
    file = str(args.data)
    print(f"{file}: {res.n} samples, period {res.period_s:.6g} s, check {1e3 * res.elapsed_s:.0f} ms")
    for f in res.findings:
        print(f"  {f.severity:8s} {f.line()}" + (f"  [fix: {f.fix}]" if f.fix and f.severity == "error" else ""))
    out = {"check": res.as_dict(np.asarray(rec.t))}
    block = res.blocking(clean=not args.no_clean)
    if not block and res.needs_cleaning:
        cleaned, lines = clean_recording(rec, res)
        for ln in lines:
            print(f"  clean    {ln}")
        after = check_recording(cleaned, fam, **({"min_keep": args.min_keep} if args.min_keep is not None else {}))
        out["after_cleaning"] = after.as_dict(np.asarray(cleaned.t))
        block = after.blocking(clean=False)
    _write_json(args.json, out)
    if block:
        for f in block:
            print(f"shoulder-analyze: {f.line(file)}", file=sys.stderr)
        return 2
    print("verdicts possible" + (" after cleaning" if res.needs_cleaning else ""))
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Run one subcommand. Input errors (unreadable or refused recording, bad model file) print
    one ``shoulder-analyze: ...`` line per reason on stderr and return 2, without a traceback."""
    from shoulder_ros.analysis.data_check import InputError
    from shoulder_ros.io.bag_io import BagReadError, CsvFormatError

    args = _parser().parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except InputError as exc:
        for line in exc.lines:
            print(f"shoulder-analyze: {line}", file=sys.stderr)
    except (CsvFormatError, BagReadError, FileNotFoundError) as exc:
        print(f"shoulder-analyze: {_one_line(exc)}", file=sys.stderr)
    except ValueError as exc:  # from a reader (export's bag alignment): input; from elsewhere: a bug
        if not _raised_in_io(exc):
            raise
        print(f"shoulder-analyze: {_one_line(exc)}", file=sys.stderr)
    return 2


def _raised_in_io(exc: BaseException) -> bool:
    """True if ``exc`` was raised inside ``shoulder_ros/io`` (the readers), i.e. by the input data."""
    tb = exc.__traceback__
    last = None
    while tb is not None:
        last = tb.tb_frame.f_code.co_filename
        tb = tb.tb_next
    return last is not None and Path(last).parent.name == "io" and Path(last).parent.parent.name == "shoulder_ros"


if __name__ == "__main__":
    sys.exit(main())
