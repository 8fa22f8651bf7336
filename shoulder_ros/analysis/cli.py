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

__all__ = ["main", "load_recording", "parse_remap"]


def parse_remap(items: Sequence[str] | None) -> dict[str, str]:
    """``["a:=b", ...]`` -> {"a": "b"} (recorded name -> contract name)."""
    out = {}
    for it in items or []:
        if ":=" not in it:
            raise SystemExit(f"--remap expects FROM:=TO, got {it!r}")
        a, b = it.split(":=", 1)
        out[a] = b
    return out


def load_recording(path: str | Path, remap: dict[str, str] | None = None) -> Recording:
    """A Recording from a bag directory, a CSV file or an EMPS .mat file."""
    p = Path(path)
    if p.suffix.lower() == ".mat":
        from shoulder_ros.analysis.emps import load_emps

        return load_emps(p)
    if p.suffix.lower() == ".csv":
        from shoulder_ros.io.bag_io import read_csv

        return read_csv(p)
    if p.is_dir():
        from shoulder_ros.io.bag_io import recording_from_bag

        return recording_from_bag(p, remap=remap or None)
    raise SystemExit(f"{p}: not a bag directory, .csv or .mat file")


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
    from shoulder_ros.analysis.compare import default_mode
    from shoulder_ros.analysis.families import load_family

    fam = load_family(args.model, extra_effects=args.effect or [])
    rec = load_recording(args.data, parse_remap(args.remap))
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
        print(f"{indent}{p['effect']}.{p['name']} = {p['value']:.5g} {p['unit']}  (95 % CI {lo:.5g} .. {hi:.5g})")


def _print_metrics(label: str, cmp: dict) -> None:
    for m, c in cmp.items():
        for ch, met in c.metrics.items():
            print(f"{label:8s} {m:17s} {ch:40s} nrmse {met['nrmse']:.4f}  fit {met['fit_percent']:6.2f} %  "
                  f"rel.err {100 * met['relative_error']:.2f} %")
        for ch, w in c.whiteness.items():
            print(f"{'':8s} {m:17s} {ch:40s} whiteness: {100 * w['fraction_inside']:.0f} % of lags in +-{w['band']:.3g}")


def cmd_compare(args) -> int:
    from shoulder_ros.analysis.compare import compare

    fam, rec, mode = _setup(args)
    modes = [args.mode] if args.mode else None
    before = compare(fam, rec, modes, args.horizon)
    fitted, params = _fit_base(fam, rec, mode, args)
    after = compare(fitted, rec, modes, args.horizon) if args.fit else before
    _print_metrics("model", before)
    if args.fit:
        print("fitted parameters:")
        _print_params(params)
        _print_metrics("fitted", after)
    out = {"modes": {m: c.summary() for m, c in after.items()},
           "metrics": {"before": {"mode": mode, "channels": before[mode].metrics, "nrmse": before[mode].overall_nrmse},
                       "after": {"mode": mode, "channels": after[mode].metrics, "nrmse": after[mode].overall_nrmse}},
           "params": params, "model": fitted.to_config()}
    if args.validate:
        val = load_recording(args.validate, parse_remap(args.remap))
        vc = compare(fitted, val, modes, args.horizon)
        _print_metrics("valid.", vc)
        out["validation"] = {m: c.summary() for m, c in vc.items()}
    _write_json(args.json, out)
    return 0


def _diag_kwargs(args) -> dict:
    return {"horizon_s": args.horizon, "stride": args.stride, "max_nfev": args.max_nfev,
            "bic_threshold": args.bic_threshold, "min_fraction": args.min_fraction, "progress": _progress(args)}


def _print_diagnosis(d) -> None:
    print(f"verdict: {d.verdict}")
    print(f"  mode {d.mode}, {d.base.n} scored samples, effective sample size {d.base.n_eff:.0f}")
    for c in d.candidates:
        if c.status != "fitted":
            print(f"  {c.effect:24s} {c.status}: {c.note}")
            continue
        flag = "SIGNIFICANT" if c.significant else ("not identifiable" if not c.identifiable else "")
        print(f"  {c.effect:24s} explained {100 * c.explained_fraction:7.2f} %  dBIC {c.delta_bic:10.1f}  {flag}")
        _print_params([p.as_dict() for p in c.params], indent="      ")
        if c.note:
            print(f"      note: {c.note}")
    for n in d.notes:
        if "noise floor" in n:
            print(f"  {n}")


def cmd_diagnose(args) -> int:
    from shoulder_ros.analysis.diagnose import diagnose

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
    out["model"] = res.family.to_config()
    if args.validate:
        val = load_recording(args.validate, parse_remap(args.remap))
        out["validation"] = {"source": str(args.validate), "metrics": metrics_summary(res.family, val, mode, args.horizon)}
    return fam, rec, mode, res, out


def cmd_improve(args) -> int:
    from shoulder_ros.analysis.families import save_config

    _fam, _rec, _mode, res, out = _improve(args)
    for s in res.steps:
        chans = ", ".join(f"{ch}: nrmse {m['nrmse']:.4f} rel.err {100 * m['relative_error']:.2f} %"
                          for ch, m in s["metrics"]["channels"].items())
        print(f"step {s['step']}: {s['effect'] or 'start'} -> {chans}")
        _print_params(s["params"], indent="    ")
    print(f"final verdict: {out['verdict']}")
    if "validation" in out:
        for ch, m in out["validation"]["metrics"]["channels"].items():
            print(f"validation ({args.validate}): {ch}: nrmse {m['nrmse']:.4f} rel.err {100 * m['relative_error']:.2f} %")
    if args.out_model:
        save_config(res.family, args.out_model)
        print(f"improved model written to {args.out_model}")
    _write_json(args.json, out)
    if args.report:
        _report(args, _fam, _rec, res, out)
    return 0


def _report(args, fam, rec, res, out) -> Path:
    from shoulder_ros.analysis.compare import compare
    from shoulder_ros.analysis.locate import locate
    from shoulder_ros.analysis.report import write_report

    start = res.diagnoses[0].base_family
    before = compare(start, rec, None, args.horizon)
    after = compare(res.family, rec, None, args.horizon)
    located = {m: locate(start, rec, c.residual) for m, c in before.items()}
    extra = {k: out[k] for k in ("verdict", "metrics", "model", "validation") if k in out}
    path = write_report(args.report, rec, before, after, res.diagnoses[0], res.steps, located, extra=extra)
    print(f"report written to {path}")
    return path


def cmd_report(args) -> int:
    args.report = args.out
    fam, rec, _mode, res, out = _improve(args)
    _report(args, fam, rec, res, out)
    _write_json(args.json, out)
    return 0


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
        sp.add_argument("--bic-threshold", type=float, default=10.0)
        sp.add_argument("--min-fraction", type=float, default=0.05, help="practical explained-fraction threshold")
        sp.add_argument("--json", help="write results as JSON")
        sp.add_argument("--validate", help="second recording scored with the final model, no refit")
        sp.add_argument("--quiet", action="store_true", help="no progress output")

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
    sp.add_argument("--out", required=True, help="HTML file (PNGs go in <stem>_files/ beside it)")
    sp.add_argument("--max-steps", type=int, default=6)
    sp.set_defaults(func=cmd_report)
    sp = sub.add_parser("export", help="bag -> CSV")
    common(sp, model=False)
    sp.add_argument("--out", required=True, help="CSV file")
    sp.add_argument("--rate", type=float, help="grid rate (Hz); default: the joint_states median rate")
    sp.set_defaults(func=cmd_export)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    return int(args.func(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
