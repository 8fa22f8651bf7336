"""One self-contained HTML report of an improve run (matplotlib Agg, PNGs embedded as base64).

Layout, top to bottom:

1. the FINAL verdict (the last diagnosis of the improve loop; the first one beside it when it
   differs), warnings (``flags``), the fitted values with their 95 % intervals and units, the
   parameters held fixed (``held_fixed``), the error per step (step, effect added, per-channel
   NRMSE / relative error, overall) and notes (modes skipped for the model, the free-run note);
2. every further key of the engine's result dict (``significance``, ``check``, ``clues`` and any
   other) rendered generically: a heading and a table or list, or a JSON dump when the shape is
   unknown;
3. plots: per residual mode, measured vs predicted per channel before / after with the residual vs
   time, a zoom on the worst second; for the diagnosis mode the residual binned against the locate
   signals (plus its spectrum); whiteness / cross-correlation; the candidate ranking; error vs step;
4. the ranking table, the validation set, the final model configuration.

Every axis label carries a unit derived from the channel name's field (position: rad, or m for a
prismatic single axis; effort: N m, or N; velocity: rad/s or m/s): :func:`channel_unit`,
:func:`signal_unit`. Figures are at most ``FIG_WIDTH_IN`` wide at ``DPI`` (fits a 1400 px page);
plotted series are min/max-decimated to ``MAX_POINTS`` per line so a 20 s, 1 kHz shoulder recording
gives a page well under 1.5 MB. :func:`build_report` returns the HTML text together with every
figure's axis labels (tests check the units on those strings); :func:`write_report` writes it.
"""
from __future__ import annotations

import base64
import html
import io
import json
import math
import re
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping, Sequence

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from shoulder_ros.analysis.compare import ModeComparison  # noqa: E402
from shoulder_ros.analysis.family import Recording  # noqa: E402

__all__ = ["build_report", "write_report", "Report", "channel_unit", "signal_unit", "axis_units",
           "decimate_minmax", "free_run_note", "CATEGORY_LABELS", "render_generic", "FIG_WIDTH_IN", "DPI", "MAX_POINTS"]

FIG_WIDTH_IN = 13.0  # <= 14 in at 100 dpi: fits a 1400 px page
DPI = 100
MAX_POINTS = 2400  # plotted points per line after min/max decimation
CATEGORY_LABELS = ("candidate effect", "residual x input")  # axes of names, not quantities
MAX_BINNED = 3  # channels with binned-residual figures (the largest starting-model NRMSE first)

MODE_TITLE = {"free_run": "free run", "short_horizon": "short-horizon prediction",
              "inverse_dynamics": "inverse dynamics"}
# result keys the report lays out itself; every other key is rendered generically
_KNOWN_KEYS = {"verdict", "mode", "ranking", "first_ranking", "steps", "model", "validation", "notes",
               "metrics", "base_params", "noise_floor", "at_noise_floor", "n_samples", "n_eff", "seconds",
               "flags", "held_fixed"}
# generic sections placed near the top (in this order); the rest follow the step table ("clues" in
# the shape of clues.clues() has its own section, any other shape is rendered generically)
_TOP_KEYS = ("significance", "check", "clues")


# -- units -------------------------------------------------------------------------------------------
def axis_units(family: Any = None) -> tuple[str, str]:
    """(position unit, effort unit) of the family's axes.

    Optional family attributes ``position_unit`` / ``effort_unit`` win. The shoulder is rotary
    (rad, N m). A single axis is prismatic (m, N) when ``options.gravity_form`` is ``prismatic``,
    rotary (rad, N m) when it has ``mgl sin(q)`` gravity; otherwise the unit is not known from the
    model ("rad or m", "N m or N")."""
    if family is None:
        return "rad or m", "N m or N"
    pu, eu = getattr(family, "position_unit", None), getattr(family, "effort_unit", None)
    if isinstance(pu, str) and isinstance(eu, str):
        return pu, eu
    kind = getattr(family, "kind", "")
    if kind == "shoulder":
        return "rad", "N m"
    if kind == "single_axis":
        opts = getattr(family, "options", {}) or {}
        form = str(opts.get("gravity_form", ""))
        if form == "prismatic":
            return "m", "N"
        try:
            has_gravity = "gravity" in family.effects()
        except Exception:  # noqa: BLE001 - unit guess only
            has_gravity = False
        if form == "rotary" and has_gravity:
            return "rad", "N m"
    return "rad or m", "N m or N"


def _rate(pos_unit: str) -> str:
    return " or ".join(f"{u}/s" for u in pos_unit.split(" or "))


def channel_unit(channel: str, family: Any = None, rec: Recording | None = None) -> str:
    """Unit of a recorded channel ``<topic>/<joint>/<field>`` from its field (a recording's
    ``meta['units'][channel]`` wins): position -> rad / m, velocity -> rad/s / m/s, effort -> N m / N."""
    units = (rec.meta.get("units") if rec is not None and isinstance(rec.meta, dict) else None) or {}
    if isinstance(units, Mapping) and channel in units:
        return str(units[channel])
    pu, eu = axis_units(family)
    fld = channel.rsplit("/", 1)[-1]
    if fld == "position":
        return pu
    if fld == "velocity":
        return _rate(pu)
    if fld in ("effort", "force", "torque"):
        return eu
    return "channel units"


def signal_unit(name: str, family: Any = None) -> str:
    """Unit of a locate signal (``pitch``, ``yaw_velocity``, ``pitch_transmitted_torque``,
    ``velocity``, ``force``, ``position``, a channel name ...)."""
    if "/" in name:
        return channel_unit(name, family)
    pu, eu = axis_units(family)
    n = name.lower()
    if "velocity" in n or n.endswith("rate"):
        return _rate(pu)
    if any(k in n for k in ("torque", "effort", "force")):
        return eu
    if any(k in n for k in ("position", "pitch", "yaw", "angle")):
        return pu
    return "signal units"


def _short(ch: str) -> str:
    return (ch.replace("motor_driver/applied/", "applied ").replace("joint_states/", "")
            .replace("/position", " position").replace("/effort", " effort"))


# -- decimation --------------------------------------------------------------------------------------
def decimate_minmax(t: np.ndarray, y: np.ndarray, max_points: int = MAX_POINTS) -> tuple[np.ndarray, np.ndarray]:
    """At most about ``max_points`` points that keep each bucket's minimum and maximum in time order
    (the envelope a plot at page resolution shows); NaN buckets stay gaps."""
    t = np.asarray(t, float)
    y = np.asarray(y, float)
    n = len(t)
    if n <= max_points or max_points < 4:
        return t, y
    k = int(math.ceil(n / (max_points // 2)))
    m = (n // k) * k
    tb, yb = t[:m].reshape(-1, k), y[:m].reshape(-1, k)
    finite = np.isfinite(yb)
    imin = np.argmin(np.where(finite, yb, np.inf), axis=1)
    imax = np.argmax(np.where(finite, yb, -np.inf), axis=1)
    rows = np.arange(len(yb))
    first = np.minimum(imin, imax)
    second = np.maximum(imin, imax)
    any_ok = finite.any(axis=1)
    tt = np.column_stack([tb[rows, first], tb[rows, second]]).ravel()
    yy = np.column_stack([np.where(any_ok, yb[rows, first], np.nan),
                          np.where(any_ok, yb[rows, second], np.nan)]).ravel()
    return np.concatenate([tt, t[m:]]), np.concatenate([yy, y[m:]])


# -- formatting --------------------------------------------------------------------------------------
def _fmt(x: Any, digits: int = 4) -> str:
    if x is None:
        return "-"
    if isinstance(x, (bool, np.bool_)):
        return "yes" if x else "no"
    if isinstance(x, (int, np.integer)):
        return str(int(x))
    if isinstance(x, (float, np.floating)):
        x = float(x)
        return f"{x:.{digits}g}" if math.isfinite(x) else ("-" if math.isnan(x) else str(x))
    return str(x)


def _num(x: Any) -> float:
    """float(x), NaN for None or anything not a number."""
    try:
        return float(x)
    except (TypeError, ValueError):
        return float("nan")


def _pct(x: Any) -> str:
    try:
        v = float(x)
    except (TypeError, ValueError):
        return "-"
    return f"{100 * v:.2f} %" if math.isfinite(v) else "-"


def _esc(x: Any) -> str:
    return html.escape(_fmt(x))


def _table(rows: Sequence[Sequence[Any]], head: Sequence[str], raw: bool = False, cls: str = "") -> str:
    h = "".join(f"<th>{html.escape(str(x))}</th>" for x in head)
    cell = (lambda x: str(x)) if raw else _esc
    body = "".join("<tr>" + "".join(f"<td>{cell(x)}</td>" for x in r) + "</tr>" for r in rows)
    c = f" class='{cls}'" if cls else ""
    return f"<table{c}><thead><tr>{h}</tr></thead><tbody>{body}</tbody></table>"


def _json_default(x: Any) -> Any:
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, (np.floating, np.integer)):
        return x.item()
    return str(x)


def _pre(obj: Any) -> str:
    try:
        text = json.dumps(obj, indent=1, default=_json_default)
    except Exception:  # noqa: BLE001 - last resort
        text = repr(obj)
    return f"<pre>{html.escape(text)}</pre>"


def _is_scalar(x: Any) -> bool:
    return x is None or isinstance(x, (str, bool, int, float, np.floating, np.integer, np.bool_))


def _title(key: str) -> str:
    return key.replace("_", " ").strip().capitalize()


def render_generic(key: str, value: Any, depth: int = 0) -> str:
    """HTML of one result entry of any shape: a list of strings -> list; a list of flat dicts ->
    table; a flat dict -> two-column table; a dict of flat dicts -> table, one row per key;
    other nesting -> nested tables down to depth 2, then a JSON dump. Never raises."""
    try:
        return _render(value, depth)
    except Exception:  # noqa: BLE001 - unknown shapes fall back to the dump
        return _pre(value)


def _render(v: Any, depth: int) -> str:
    if _is_scalar(v):
        return f"<p>{_esc(v)}</p>"
    if isinstance(v, np.ndarray):
        v = v.tolist()
    if isinstance(v, (list, tuple)):
        if not v:
            return "<p>(none)</p>"
        if all(_is_scalar(x) for x in v):
            return "<ul>" + "".join(f"<li>{_esc(x)}</li>" for x in v) + "</ul>"
        if all(isinstance(x, Mapping) for x in v):
            cols: list[str] = []
            for x in v:
                cols += [str(k) for k in x if str(k) not in cols]
            rows = [[_cell(x.get(c), depth) for c in cols] for x in v]
            return _table(rows, cols, raw=True)
        if depth < 2:
            return "<ul>" + "".join(f"<li>{_cell(x, depth)}</li>" for x in v) + "</ul>"
        return _pre(v)
    if isinstance(v, Mapping):
        if not v:
            return "<p>(none)</p>"
        vals = list(v.values())
        if all(isinstance(x, Mapping) and x and all(_is_scalar(y) for y in x.values()) for x in vals):
            cols = []
            for x in vals:
                cols += [str(k) for k in x if str(k) not in cols]
            rows = [[html.escape(str(k))] + [_esc(x.get(c)) for c in cols] for k, x in v.items()]
            return _table(rows, [""] + cols, raw=True)
        rows = [[html.escape(str(k)), _cell(x, depth)] for k, x in v.items()]
        return _table(rows, ["", ""], raw=True, cls="kv")
    return _pre(v)


def _cell(x: Any, depth: int) -> str:
    if _is_scalar(x):
        return _esc(x)
    if depth >= 2:
        return _pre(x)
    return _render(x, depth + 1)


# -- notes -------------------------------------------------------------------------------------------
def free_run_note(kind: str, nrmse: Mapping[str, float]) -> str | None:
    """Why the free-run error is large by nature (``nrmse``: overall NRMSE per mode shown), or None
    when free run is not shown (or, for an unknown family, not clearly worse than short horizon)."""
    if "free_run" not in nrmse:
        return None
    fr = nrmse.get("free_run", float("nan"))
    sh = nrmse.get("short_horizon", float("nan"))
    nums = f" (here: free-run NRMSE {_fmt(fr, 3)}" + (f", short-horizon {_fmt(sh, 3)})" if math.isfinite(sh) else ")")
    tail = (" Short-horizon prediction and inverse dynamics are the meaningful modes here; the free run "
            "shows how far the model drifts, not how wrong it is.")
    if kind == "shoulder":
        return ("Free-run error is large by nature on this plant: the shoulder has an unstable real pole "
                "near +2.7 1/s (yaw falls away from zero once the link is pitched up, the counterbalance acts "
                "on pitch only; DESIGN.md section 3), so any small torque or initial-state error grows about "
                "15-fold per second and the free run drifts away from the measurement whatever the model"
                + nums + "." + tail)
    if kind == "single_axis":
        return ("Free-run error is large by nature on a single axis under closed-loop control: without a "
                "restoring force the axis integrates every force error twice into a position drift (an "
                "integrating plant), so the free run wanders off the measurement whatever the model"
                + nums + "." + tail)
    if math.isfinite(fr) and math.isfinite(sh) and fr > 2 * sh:
        return ("Free-run error is much larger than the short-horizon error: an unstable or integrating plant "
                "drifts in free run" + nums + "." + tail)
    return None


# -- figures -----------------------------------------------------------------------------------------
def _new_fig(nrows: int, ncols: int, row_h: float, width: float = FIG_WIDTH_IN, **kw):
    fig, axes = plt.subplots(nrows, ncols, figsize=(width, 0.6 + row_h * nrows), squeeze=False, **kw)
    return fig, axes


def _finish(fig, top_in: float = 0.45, bottom_in: float = 0.55, hspace: float = 0.55, wspace: float = 0.28,
            left: float = 0.075, right: float = 0.985) -> None:
    h = fig.get_figheight()
    fig.subplots_adjust(left=left, right=right, top=1 - top_in / h, bottom=bottom_in / h,
                        hspace=hspace, wspace=wspace)


def _style(ax, locators: bool = True, nx: int = 8) -> None:
    from matplotlib.ticker import MaxNLocator

    ax.grid(True, lw=0.3, alpha=0.5)
    ax.tick_params(labelsize=8)
    if locators:
        if ax.get_yscale() == "linear":
            ax.yaxis.set_major_locator(MaxNLocator(5))
        if ax.get_xscale() == "linear":
            ax.xaxis.set_major_locator(MaxNLocator(nx))


def _plot(ax, t, y, *args, **kw) -> None:
    tt, yy = decimate_minmax(t, y)
    ax.plot(tt, yy, *args, **kw)


def _fig_overlay(rec: Recording, mode: str, before: ModeComparison | None, after: ModeComparison | None,
                 family: Any, labels: tuple[str, str], floor: Mapping[str, float] | None = None,
                 span: tuple[float, float] | None = None):
    """Rows = channels; left: measured vs predicted before/after; right: residual vs time."""
    ref = before if before is not None else after
    chans = list(ref.targets)
    fig, axes = _new_fig(len(chans), 2, 1.75, sharex=True)
    t = rec.t
    sel = slice(None)
    if span is not None:
        sel = np.nonzero((t >= span[0]) & (t <= span[1]))[0]
        sel = slice(int(sel[0]), int(sel[-1]) + 1) if len(sel) else slice(None)
    for i, c in enumerate(chans):
        ax, ar = axes[i, 0], axes[i, 1]
        unit = channel_unit(c, family, rec)
        fld = c.rsplit("/", 1)[-1]
        _plot(ax, t[sel], ref.targets[c][sel], color="k", lw=1.0, label="measured")
        errs = []
        for cmp, col, lab in ((before, "C0", labels[0]), (after, "C3", labels[1])):
            if cmp is None or c not in cmp.predicted:
                continue
            met = cmp.metrics.get(c, {})
            _plot(ax, t[sel], cmp.predicted[c][sel], color=col, lw=0.8, alpha=0.9, label=lab)
            _plot(ar, t[sel], cmp.residual[c][sel], color=col, lw=0.7, alpha=0.85, label=lab)
            errs.append(f"{lab.split()[0]} {_fmt(met.get('nrmse'), 3)} ({_pct(met.get('relative_error'))})")
        if floor and c in floor and floor[c] and math.isfinite(floor[c]):
            ar.axhspan(-floor[c], floor[c], color="0.6", alpha=0.3, lw=0, label="+- noise floor (RMS)")
        ar.axhline(0.0, color="k", lw=0.4)
        ax.set_ylabel(f"{fld} ({unit})", fontsize=8)
        ar.set_ylabel(f"residual ({unit})", fontsize=8)
        ax.set_title(_short(c), fontsize=9, loc="left", fontweight="bold")
        ar.set_title("residual, NRMSE (rel. err): " + ", ".join(errs), fontsize=8, loc="left")
        for a in (ax, ar):
            _style(a)
    for a in axes[-1]:
        a.set_xlabel("time t (s)", fontsize=8)
    for a in axes[:-1].ravel():
        a.set_xlabel("time t (s)", fontsize=8)
        a.xaxis.label.set_visible(False)  # shared axis: the bottom row shows it
    handles, labs = axes[0, 0].get_legend_handles_labels()
    h2, l2 = axes[-1, 1].get_legend_handles_labels()
    handles += [h for h, lab in zip(h2, l2) if "noise floor" in lab]
    labs += [lab for lab in l2 if "noise floor" in lab]
    fig.legend(handles, labs, loc="upper right", fontsize=8, ncol=len(labs), framealpha=0.8)
    what = "zoom on the worst second" if span is not None else "measured vs predicted"
    fig.suptitle(f"{MODE_TITLE.get(mode, mode)}: {what}", fontsize=11, x=0.01, ha="left")
    _finish(fig, top_in=0.75, wspace=0.2)
    return fig


def _fig_zoom(rec: Recording, mode: str, before: ModeComparison | None, after: ModeComparison | None,
              family: Any, labels: tuple[str, str], span: tuple[float, float]):
    """Measured vs predicted over ``span`` (s), two channels per row."""
    ref = before if before is not None else after
    chans = list(ref.targets)
    ncols = 2 if len(chans) > 1 else 1
    nrows = int(math.ceil(len(chans) / ncols))
    fig, axes = _new_fig(nrows, ncols, 1.9, sharex=True)
    t = rec.t
    idx = np.nonzero((t >= span[0]) & (t <= span[1]))[0]
    sel = slice(int(idx[0]), int(idx[-1]) + 1)
    flat = axes.ravel()
    for ax, c in zip(flat, chans):
        unit = channel_unit(c, family, rec)
        ax.plot(t[sel], ref.targets[c][sel], color="k", lw=1.0, label="measured")
        for cmp, col, lab in ((before, "C0", labels[0]), (after, "C3", labels[1])):
            if cmp is not None and c in cmp.predicted:
                ax.plot(t[sel], cmp.predicted[c][sel], color=col, lw=0.9, alpha=0.9, label=lab)
        ax.set_title(_short(c), fontsize=9, loc="left", fontweight="bold")
        ax.set_ylabel(f"{c.rsplit('/', 1)[-1]} ({unit})", fontsize=8)
        ax.set_xlabel("time t (s)", fontsize=8)
        _style(ax)
    for a in flat[:len(chans)][:-ncols]:
        a.xaxis.label.set_visible(False)
    for a in flat[len(chans):]:
        a.set_visible(False)
    handles, labs = flat[0].get_legend_handles_labels()
    fig.legend(handles, labs, loc="upper right", fontsize=8, ncol=len(labs), framealpha=0.8)
    fig.suptitle(f"{MODE_TITLE.get(mode, mode)}: zoom on the second with the largest residual "
                 f"({span[0]:.2f}-{span[1]:.2f} s)", fontsize=11, x=0.01, ha="left")
    _finish(fig, top_in=0.75, wspace=0.2)
    return fig


def _worst_span(rec: Recording, cmp: ModeComparison, width_s: float = 1.0) -> tuple[float, float] | None:
    """The ``width_s`` window where the summed normalised squared residual is largest."""
    n = len(rec)
    w = max(2, int(round(width_s / rec.dt)))
    if n < 2 * w:
        return None
    tot = np.zeros(n)
    for c, e in cmp.residual.items():
        sd = np.nanstd(cmp.targets[c])
        if sd > 0 and np.isfinite(sd):
            tot += np.nan_to_num((e / sd) ** 2)
    cs = np.concatenate([[0.0], np.cumsum(tot)])
    s = cs[w:] - cs[:-w]
    k = int(np.argmax(s))
    return float(rec.t[k]), float(rec.t[min(k + w - 1, n - 1)])


def _fig_binned(ch: str, loc_before: Mapping | None, loc_after: Mapping | None, family: Any,
                labels: tuple[str, str], rec: Recording):
    """Residual mean per bin of each locate signal (before/after) and the residual spectrum."""
    ref = loc_before or loc_after
    names = list(ref.get("binned", {}))
    npan = len(names) + 1
    ncols = min(4, npan) if npan <= 4 else min((4, 3), key=lambda k: (-npan % k, -k))
    nrows = int(math.ceil(npan / ncols))
    fig, axes = _new_fig(nrows, ncols, 2.3)
    unit = channel_unit(ch, family, rec)
    flat = axes.ravel()
    for ax, name in zip(flat, names):
        for loc, col, lab, mk in ((loc_before, "C0", labels[0], "o-"), (loc_after, "C3", labels[1], "s-")):
            b = (loc or {}).get("binned", {}).get(name)
            if not b or not len(b.get("centers", [])):
                continue
            ax.plot(b["centers"], b["mean"], mk, ms=2.5, lw=0.9, color=col, label=f"{lab}: mean")
            ax.plot(b["centers"], b["rms"], ":", lw=0.8, color=col, label=f"{lab}: RMS")
        ax.axhline(0.0, color="k", lw=0.4)
        ax.set_xlabel(f"{name.replace('_', ' ')} ({signal_unit(name, family)})", fontsize=8)
        ax.set_ylabel(f"residual ({unit})", fontsize=8)
        _style(ax, nx=5)
    ax = flat[len(names)]
    for loc, col, lab in ((loc_before, "C0", labels[0]), (loc_after, "C3", labels[1])):
        sp = (loc or {}).get("spectrum")
        if not sp or not len(sp.get("freq_hz", [])):
            continue
        f, p = decimate_minmax(np.asarray(sp["freq_hz"], float), np.maximum(np.asarray(sp["psd"], float), 1e-30), 800)
        ax.semilogy(f, p, color=col, lw=0.8, label=lab)
        for fp in sp.get("peaks_hz", [])[:3]:
            ax.axvline(fp, color=col, lw=0.6, ls=":")
    ax.set_xlabel("frequency (Hz)", fontsize=8)
    sq = f"({unit})^2" if " " in unit else f"{unit}^2"
    ax.set_ylabel(f"residual PSD ({sq}/Hz)", fontsize=8)
    ax.set_title("residual spectrum (dotted: peaks)", fontsize=9, loc="left")
    _style(ax)
    for a in flat[len(names) + 1:]:
        a.set_visible(False)
    handles, labs = flat[0].get_legend_handles_labels()
    if handles:
        fig.legend(handles, labs, loc="upper right", fontsize=7, ncol=4, framealpha=0.7)
    fig.suptitle(f"where it fails: {_short(ch)} residual binned against the state", fontsize=11, x=0.01, ha="left")
    _finish(fig, top_in=0.7, hspace=0.6, wspace=0.32)
    return fig


def _pair_label(name: str) -> str:
    """Compact 'residual channel x input channel' label."""
    def one(c: str) -> str:
        c = c.strip()
        fld = c.rsplit("/", 1)[-1]
        joint = c.split("/")[-2] if c.count("/") >= 2 else c
        joint = joint.replace("shoulder_", "")
        if c.startswith("motor_driver/applied/"):
            return f"input {joint}"
        return f"{joint} {dict(position='pos', effort='eff', velocity='vel').get(fld, fld)}"
    return " x ".join(one(p) for p in name.split(" x "))


def _fig_white(cmp: ModeComparison, label: str, dt_s: float):
    fig, axes = _new_fig(1, 2, 0.4 + max(2.2, 0.17 * len(cmp.cross)))
    ax = axes[0, 0]
    band = None
    for c, w in cmp.whiteness.items():
        ax.plot(w["lags"], w["rho"], ".-", ms=2, lw=0.6, label=_short(c))
        band = w["band"]
    if band is not None:
        ax.axhspan(-band, band, color="0.6", alpha=0.3, lw=0, label="95 % band of white noise")
    ax.set_xlabel(f"lag (samples of {1e3 * dt_s:.3g} ms)", fontsize=8)
    ax.set_ylabel("autocorrelation (-)", fontsize=8)
    ax.set_title(f"residual autocorrelation ({label})", fontsize=9, loc="left")
    ax.legend(fontsize=6, ncol=2)
    ax = axes[0, 1]
    names = list(cmp.cross)
    if names:
        peak = [float(np.nanmax(np.abs(cmp.cross[n]["r"]))) if len(cmp.cross[n]["r"]) else 0.0 for n in names]
        band = cmp.cross[names[0]]["band"]
        ypos = np.arange(len(names))[::-1]
        ax.barh(ypos, peak, color=["C3" if p > band else "C7" for p in peak])
        ax.set_yticks(ypos, [_pair_label(n) for n in names], fontsize=7)
        ax.axvline(band, color="k", lw=0.8, ls="--")
    lags = np.asarray(cmp.cross[names[0]]["lags"]) if names else np.zeros(1)
    ax.set_xlabel(f"largest |cross-correlation| over lags {int(lags.min())}..{int(lags.max())} samples (-)", fontsize=8)
    ax.set_ylabel(CATEGORY_LABELS[1], fontsize=8)
    ax.set_title("residual-input cross-correlation (dashed: 95 % band of white noise; red: outside it)",
                 fontsize=9, loc="left")
    _style(axes[0, 0])
    _style(ax, locators=False)
    _finish(fig, hspace=0.3, wspace=0.55, left=0.06)
    return fig


def _fig_ranking(rankings: Sequence[tuple[str, Sequence[Mapping]]]):
    rankings = [(t, [c for c in r if c.get("status", "fitted") == "fitted"]) for t, r in rankings]
    rankings = [(t, r) for t, r in rankings if r]
    if not rankings:
        return None
    nmax = max(len(r) for _, r in rankings)
    fig, axes = _new_fig(1, len(rankings), 0.3 + 0.28 * nmax)
    for ax, (title, cands) in zip(axes[0], rankings):
        held = all(c.get("heldout_gain") is not None for c in cands)
        key = "heldout_gain" if held else "explained_fraction"
        names = [str(c.get("effect")) for c in cands][::-1]
        vals = [max(float(c.get(key) or 0.0), 0.0) for c in cands][::-1]
        cols = ["C2" if c.get("found", c.get("significant")) else ("C1" if not c.get("identifiable", True) else "C7")
                for c in cands][::-1]
        ax.barh(np.arange(len(names)), vals, color=cols)
        ax.set_yticks(np.arange(len(names)), names)
        for i, c in enumerate(cands[::-1]):
            db = c.get("delta_bic")
            ax.text(min(vals[i], 1.0), i, f"  {100 * vals[i]:.1f} %" + (f", dBIC {db:.3g}" if db is not None else ""),
                    va="center", fontsize=7)
        ax.set_xlim(0, 1.35)
        what = "held-out gain" if held else "explained fraction of the residual"
        ax.set_xlabel(f"{what} (-)", fontsize=8)
        ax.set_ylabel(CATEGORY_LABELS[0], fontsize=8)
        ax.set_title(title, fontsize=9, loc="left")
        _style(ax, locators=False)
    fig.text(0.01, 0.01, "green: found (significant), orange: not identifiable, grey: not significant", fontsize=7)
    _finish(fig, left=0.16, wspace=0.55, bottom_in=0.6)
    return fig


def _fig_steps(steps: Sequence[Mapping]):
    x = [int(s.get("step", i)) for i, s in enumerate(steps)]
    y = [_num((s.get("metrics") or {}).get("nrmse")) for s in steps]
    if not any(math.isfinite(v) and v > 0 for v in y):
        return None
    fig, axes = _new_fig(1, 1, 2.4, width=7.0)
    ax = axes[0, 0]
    ax.plot(x, y, "o-")
    for xi, yi, s in zip(x, y, steps):
        ax.annotate(str(s.get("effect") or "start"), (xi, yi), textcoords="offset points", xytext=(4, 6), fontsize=8)
    ax.set_xticks(x)
    ax.set_xlabel("improve step (-)", fontsize=8)
    ax.set_ylabel("overall NRMSE (-)", fontsize=8)
    ax.set_yscale("log")
    ax.set_title("error versus step", fontsize=9, loc="left")
    _style(ax, locators=False)
    ax.set_xticks(x)
    ax.set_xlim(min(x) - 0.3, max(x) + 0.8)
    ax.margins(y=0.25)
    _finish(fig, left=0.12, top_in=0.4)
    return fig


def _png_bytes(fig, colors: int = 96) -> bytes:
    """The figure rendered at ``DPI`` as a palette PNG (line plots need few colours: about 3x
    smaller than RGBA); the plain matplotlib PNG if Pillow cannot quantise."""
    fig.set_dpi(DPI)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            from PIL import Image

            fig.canvas.draw()
            w, h = fig.canvas.get_width_height(physical=True)
            img = Image.frombuffer("RGBA", (w, h), bytes(fig.canvas.buffer_rgba()), "raw", "RGBA", 0, 1)
            out = io.BytesIO()
            img.convert("RGB").quantize(colors=colors, method=Image.Quantize.FASTOCTREE).save(
                out, format="PNG", compress_level=6)
            return out.getvalue()
        except Exception:  # noqa: BLE001 - fall back to matplotlib's own PNG
            out = io.BytesIO()
            fig.savefig(out, format="png", dpi=DPI)
            return out.getvalue()


# -- the page ----------------------------------------------------------------------------------------
@dataclass
class Report:
    """The HTML text and, per embedded figure, its name and the (x, y) labels of every visible axis."""

    html: str
    figures: list[str] = field(default_factory=list)
    axis_labels: dict[str, list[tuple[str, str]]] = field(default_factory=dict)


def _final_params(steps: Sequence[Mapping]) -> list[tuple[int, Mapping]]:
    """Latest estimate of every (effect, parameter) over the steps, with the step that gave it."""
    latest: dict[tuple[str, str], tuple[int, Mapping]] = {}
    for s in steps:
        for p in s.get("params") or []:
            if isinstance(p, Mapping):
                latest[(str(p.get("effect")), str(p.get("name")))] = (int(s.get("step", 0)), p)
    return list(latest.values())


def _param_rows(steps: Sequence[Mapping]) -> list[list[Any]]:
    rows = []
    for step, p in _final_params(steps):
        ci = p.get("ci95") or [None, None]
        lo, hi = (ci + [None, None])[:2] if isinstance(ci, list) else (None, None)
        flag = "at bound" if p.get("at_bound") else ""
        rows.append([p.get("effect"), p.get("name"), p.get("value"), lo, hi, p.get("unit", ""), step, flag])
    return rows


def _step_table(steps: Sequence[Mapping], validation: Mapping | None) -> str:
    chans: list[str] = []
    for s in steps:
        for c in ((s.get("metrics") or {}).get("channels") or {}):
            if c not in chans:
                chans.append(c)
    head = ["step", "effect added", "explained"] + [f"{_short(c)}: NRMSE / rel. err" for c in chans] + ["overall NRMSE"]
    rows = []

    def cells(met: Mapping) -> list[str]:
        ch = met.get("channels") or {}
        out = []
        for c in chans:
            m = ch.get(c)
            out.append(f"{_fmt(m.get('nrmse'), 3)} / {_pct(m.get('relative_error'))}" if m else "-")
        return out

    for s in steps:
        met = s.get("metrics") or {}
        ef = s.get("explained_fraction")
        rows.append([_esc(s.get("step")), _esc(s.get("effect") or "start"),
                     _pct(ef) if ef is not None else "-"] + [html.escape(x) for x in cells(met)]
                    + [_esc(met.get("nrmse"))])
    if validation and isinstance(validation.get("metrics"), Mapping):
        met = validation["metrics"]
        rows.append([f"validation<br><small>{html.escape(Path(str(validation.get('source', ''))).name)}</small>",
                     "final model, no refit", "-"] + [html.escape(x) for x in cells(met)] + [_esc(met.get("nrmse"))])
    return _table(rows, head, raw=True, cls="steps")


def _clue_section(steps: Sequence[Mapping], final: Mapping | None) -> str:
    """The clues of the starting model and of the model after each improve step
    (``steps[i]["clues"]``; ``final``: the last diagnosis's when the steps carry none): the sentences,
    then the strong clues' numbers in a table."""
    blocks: list[tuple[str, Mapping]] = []
    for s in steps:
        c = s.get("clues")
        if isinstance(c, Mapping) and c:
            label = "starting model" if not s.get("effect") else f"after step {s.get('step')}: {s.get('effect')} added"
            blocks.append((label, c))
    if not blocks and isinstance(final, Mapping) and final:
        blocks.append(("final model", final))
    if not blocks:
        return ""
    out = ["<h2>Clues</h2><p class='small'>what the residual looks like (clues.py): the channel carrying the "
           "excess (ratio to its noise floor), the regime, periodicity in an angle, proportionality to the "
           "command, spectral peaks that are not excitation lines; a clue is strong when its residual is at "
           "least 3x its floor and it accounts for at least 30 % of the residual's square sum</p>"]
    for label, c in blocks:
        an = c.get("analysed") or {}
        out.append(f"<h3>{html.escape(label)}</h3>")
        if an.get("note"):
            out.append(f"<p class='small'>analysed: {html.escape(str(an['note']))}</p>")
        out.append("<ul>" + "".join(f"<li>{html.escape(str(x))}</li>" for x in c.get("sentences") or []) + "</ul>")
        strong = [x for x in c.get("strong") or [] if isinstance(x, Mapping)]
        if strong:
            keys = ("order", "resolution", "amplitude", "regime", "ratio", "coverage", "exponent", "direction",
                    "coefficient_positive", "coefficient_negative", "gain", "r2", "r2_predicted", "slope", "freq_hz")
            rows = [[x.get("kind"), x.get("target"), x.get("axis", ""), _pct(x.get("score")),
                     "; ".join(f"{k} {_fmt(x[k]) if not isinstance(x[k], str) else x[k]}" for k in keys
                               if x.get(k) is not None)] for x in strong[:12]]
            out.append("<details><summary>strong clues and their numbers</summary>"
                       + _table(rows, ["clue", "residual", "axis", "accounts for", "numbers"]) + "</details>")
    return "".join(out)


def build_report(rec: Recording, before: Mapping[str, ModeComparison],
                 after: Mapping[str, ModeComparison] | None = None, *, result: Mapping[str, Any] | None = None,
                 located: Mapping[str, Mapping] | None = None, located_after: Mapping[str, Mapping] | None = None,
                 family: Any = None, skipped: Mapping[str, Mapping[str, str]] | None = None,
                 final_notes: Sequence[str] = (), title: str = "shoulder_ros model analysis",
                 model_labels: tuple[str, str] = ("model before", "model after")) -> Report:
    """The report page (see the module docstring).

    ``before`` / ``after``: mode -> comparison of the starting and the final model; ``result``: the
    improve result dict (``verdict``, ``steps``, ``ranking``, ``first_ranking``, ``model``,
    ``validation``, ``mode``; any other key is rendered generically); ``located`` /
    ``located_after``: mode -> channel -> :func:`shoulder_ros.analysis.locate.locate` output;
    ``family``: the final model family (units); ``skipped``: model label -> {mode: reason} for modes
    a model does not support; ``final_notes``: the last diagnosis's notes."""
    result = dict(result or {})
    after = dict(after or {})
    rep = Report("")
    parts: list[str] = []
    dur = float(rec.t[-1] - rec.t[0]) if len(rec) > 1 else 0.0
    rate = 1.0 / rec.dt if rec.dt > 0 else float("nan")
    parts.append(f"<h1>{html.escape(title)}</h1><p class='sub'>recording <code>{html.escape(str(rec.source))}</code>: "
                 f"{len(rec)} samples, {dur:.2f} s at {rate:.0f} Hz; diagnosis mode "
                 f"<b>{html.escape(MODE_TITLE.get(str(result.get('mode')), str(result.get('mode', '-'))))}</b></p>")

    def add_fig(fig, name: str, caption: str) -> None:
        if fig is None:
            return
        rep.axis_labels[name] = [(a.get_xlabel(), a.get_ylabel()) for a in fig.axes if a.get_visible()]
        png = _png_bytes(fig)
        plt.close(fig)
        rep.figures.append(name)
        b64 = base64.b64encode(png).decode()
        parts.append(f"<figure id='{html.escape(name)}'><img src='data:image/png;base64,{b64}' alt='{html.escape(caption)}'/>"
                     f"<figcaption>{html.escape(caption)}</figcaption></figure>")

    # 1. verdict, flags, fitted values, held fixed, error per step, notes
    steps = list(result.get("steps") or [])
    verdict = str(result.get("verdict", "no diagnosis"))
    added = [str(s.get("effect")) for s in steps if s.get("effect")]
    parts.append(f"<div class='verdict'><div class='vlabel'>Final verdict</div><div class='vtext'>{html.escape(verdict)}</div>")
    if added:
        parts.append(f"<div>effects added by the improve loop: <b>{html.escape(', '.join(added))}</b></div>")
    first = result.get("first_ranking")
    if isinstance(first, list) and steps and len(steps) > 1 and steps[1].get("effect"):
        parts.append(f"<div class='small'>first diagnosis: missing: {html.escape(str(steps[1]['effect']))}</div>")
    parts.append("</div>")
    if result.get("flags"):
        parts.append("<h2 class='warn'>Warnings</h2>" + render_generic("flags", result["flags"]))
    prow = _param_rows(steps)
    if prow:
        parts.append("<h2>Fitted values (final model)</h2>"
                     + _table(prow, ["effect", "parameter", "value", "95 % CI low", "95 % CI high", "unit",
                                     "fitted at step", ""]))
    else:
        parts.append("<h2>Fitted values</h2><p>no parameter was fitted.</p>")
    if "held_fixed" in result:
        parts.append("<h2>Held fixed</h2>" + render_generic("held_fixed", result["held_fixed"]))
    if steps:
        mode = str(result.get("mode", ""))
        parts.append(f"<h2>Error per step ({html.escape(MODE_TITLE.get(mode, mode))})</h2>"
                     + _step_table(steps, result.get("validation") if isinstance(result.get("validation"), Mapping) else None))
    clue_html = _clue_section(steps, result.get("clues") if isinstance(result.get("clues"), Mapping)
                              and "sentences" in result["clues"] else None)
    if clue_html:
        parts.append(clue_html)
    notes: list[str] = []
    by_reason: dict[tuple[str, str], list[str]] = {}
    for label, sk in (skipped or {}).items():
        for m, why in (sk or {}).items():
            by_reason.setdefault((m, why), []).append(str(label))
    for (m, why), labels in by_reason.items():
        who = " and the ".join(labels) if len(labels) <= 2 else ", ".join(labels)
        notes.append(f"{MODE_TITLE.get(m, m)} not scored for the {who}: {why}")
    nr = {m: c.overall_nrmse for m, c in {**before, **after}.items()}
    frn = free_run_note(getattr(family, "kind", ""), {m: (after.get(m) or before.get(m)).overall_nrmse for m in nr})
    if frn:
        notes.append(frn.split(":")[0] + " (an unstable or integrating plant drifts in free run): see the free-run "
                     "section; short-horizon prediction and inverse dynamics are the meaningful modes.")
    diag_notes = list(dict.fromkeys(str(n) for n in final_notes))
    if notes or diag_notes:
        parts.append("<h2>Notes</h2><ul class='notes'>"
                     + "".join(f"<li>{html.escape(n)}</li>" for n in list(dict.fromkeys(notes)) + diag_notes[:3])
                     + "</ul>")
        if len(diag_notes) > 3:
            parts.append(f"<details><summary>{len(diag_notes) - 3} more notes of the final diagnosis</summary>"
                         "<ul class='notes'>" + "".join(f"<li>{html.escape(n)}</li>" for n in diag_notes[3:])
                         + "</ul></details>")
    # 2. generic sections
    for key in _TOP_KEYS:
        if key == "clues" and clue_html:
            continue
        if key in result:
            parts.append(f"<h2>{html.escape(_title(key))}</h2>" + render_generic(key, result[key]))
    for key, val in result.items():
        if key in _KNOWN_KEYS or key in _TOP_KEYS:
            continue
        parts.append(f"<h2>{html.escape(_title(str(key)))}</h2>" + render_generic(str(key), val))

    # 3. plots
    floors = {}
    for c, v in (result.get("noise_floor") or {}).items():
        if isinstance(v, Mapping) and v.get("noise_floor") is not None:
            floors[c] = float(v["noise_floor"])
    diag_mode = str(result.get("mode", ""))
    modes = list(dict.fromkeys([m for m in (diag_mode,) if m in before or m in after] + list(before) + list(after)))
    parts.append("<h2>Measured versus predicted</h2>")
    for m in modes:
        b, a = before.get(m), after.get(m)
        parts.append(f"<h3>{html.escape(MODE_TITLE.get(m, m))}</h3>")
        if m == "free_run" and frn:
            parts.append(f"<p class='note'>{html.escape(frn)}</p>")
        fl = floors if m == diag_mode else None
        ref = b if b is not None else a
        unscored = float(np.mean([np.mean(~np.isfinite(r)) for r in ref.residual.values()])) if ref.residual else 0.0
        gap = (f"; gaps ({100 * unscored:.0f} % of the samples): not scored in this mode (windows beyond the "
               "scored-time cap, filter edges, samples the mode leaves out)" if unscored > 0.05 else "")
        add_fig(_fig_overlay(rec, m, b, a, family, model_labels, fl), f"overlay_{m}",
                f"{MODE_TITLE.get(m, m)}: measured (black), {model_labels[0]} (blue), {model_labels[1]} (red); "
                f"right: residual = measured - predicted{gap}")
        if m == diag_mode:
            span = _worst_span(rec, b or a)
            if span is not None:
                add_fig(_fig_zoom(rec, m, b, a, family, model_labels, span), f"zoom_{m}",
                        f"{MODE_TITLE.get(m, m)}: the second with the largest residual "
                        f"({span[0]:.2f}-{span[1]:.2f} s)")
    lb, la = (located or {}).get(diag_mode), (located_after or {}).get(diag_mode)
    if lb or la:
        parts.append(f"<h2>Where it fails ({html.escape(MODE_TITLE.get(diag_mode, diag_mode))})</h2>")
        chans = list(dict.fromkeys(list(lb or {}) + list(la or {})))
        ref = before.get(diag_mode) or after.get(diag_mode)
        err = {c: (ref.metrics.get(c, {}).get("nrmse") if ref is not None else None) for c in chans}
        chans.sort(key=lambda c: -(err[c] if err[c] is not None and math.isfinite(err[c]) else -1.0))
        if len(chans) > MAX_BINNED:
            parts.append(f"<p class='small'>shown for the {MAX_BINNED} channels with the largest starting-model "
                         f"error; not shown: {html.escape(', '.join(_short(c) for c in chans[MAX_BINNED:]))}</p>")
        for ch in chans[:MAX_BINNED]:
            cb, ca = (lb or {}).get(ch), (la or {}).get(ch)
            add_fig(_fig_binned(ch, cb, ca, family, model_labels, rec), f"binned_{diag_mode}_{re.sub(r'[^A-Za-z0-9]+', '_', ch)}",
                    f"{_short(ch)}: residual mean (solid) and RMS (dotted) per bin of each state signal; "
                    "a step at zero velocity is the mark of friction")
            ww = (cb or ca or {}).get("worst_windows") or []
            if ww:
                parts.append("<details><summary>worst windows</summary>" + _table(
                    [[w.get("start_s"), w.get("stop_s"), w.get("rms"), w.get("ratio_to_overall")] for w in ww],
                    ["start (s)", "stop (s)", f"residual RMS ({channel_unit(ch, family, rec)})", "x overall RMS"])
                    + "</details>")
    parts.append("<h2>Residual tests</h2>")
    for m in modes:
        c = after.get(m) or before.get(m)
        if c is not None and c.whiteness:
            lab = model_labels[1] if m in after else model_labels[0]
            add_fig(_fig_white(c, lab, rec.dt), f"whiteness_{m}", f"{MODE_TITLE.get(m, m)}: residual whiteness and "
                    f"residual-input cross-correlation ({lab}; grey: 95 % band of white noise)")
    ranks = []
    if isinstance(first, list) and first:
        ranks.append(("first diagnosis", first))
    if isinstance(result.get("ranking"), list) and result["ranking"] and len(steps) > 1:
        ranks.append(("final diagnosis", result["ranking"]))
    elif isinstance(result.get("ranking"), list) and result["ranking"] and not ranks:
        ranks.append(("diagnosis", result["ranking"]))
    if ranks:
        parts.append("<h2>Candidate ranking</h2>")
        add_fig(_fig_ranking(ranks), "ranking", "candidates ranked by the fraction of the residual they explain")
    if len(steps) > 1:
        add_fig(_fig_steps(steps), "steps", "overall NRMSE after each improve step")

    # 4. tables
    if isinstance(result.get("ranking"), list) and result["ranking"]:
        rows = []
        for c in result["ranking"]:
            ps = "; ".join(f"{p.get('name')} = {_fmt(p.get('value'))} [{_fmt((p.get('ci95') or [None])[0])}, "
                           f"{_fmt((p.get('ci95') or [None, None])[1])}] {p.get('unit', '')}" for p in c.get("params") or [])
            rows.append([c.get("effect"), c.get("status"), _pct(c.get("explained_fraction")), c.get("delta_bic"),
                         c.get("significant"), c.get("identifiable"), ps, c.get("note", "")])
        parts.append("<h2>Final diagnosis: every candidate</h2>" + _table(
            rows, ["effect", "status", "explained", "dBIC", "significant", "identifiable", "parameters (95 % CI)", "note"]))
    if result.get("model") is not None:
        try:
            import yaml

            text = yaml.safe_dump(json.loads(json.dumps(result["model"], default=_json_default)), sort_keys=False)
        except Exception:  # noqa: BLE001 - show it anyway
            text = json.dumps(result["model"], indent=1, default=_json_default)
        parts.append("<h2>Final model configuration</h2><pre>" + html.escape(text) + "</pre>")

    style = ("body{font-family:system-ui,sans-serif;max-width:1340px;margin:auto;padding:0 20px;color:#222}"
             "h1{font-size:22px;margin-bottom:4px}h2{font-size:17px;margin-top:26px;border-bottom:1px solid #ccc}"
             "h3{font-size:15px}table{border-collapse:collapse;font-size:12px;margin:6px 0}"
             "td,th{border:1px solid #bbb;padding:3px 7px;text-align:left;vertical-align:top}th{background:#f0f0f0}"
             "img{max-width:100%;height:auto}figure{margin:10px 0}figcaption{font-size:12px;color:#555}"
             ".verdict{border:2px solid #357;background:#eef4fa;padding:10px 14px;margin:12px 0;border-radius:6px}"
             ".vlabel{font-size:12px;text-transform:uppercase;color:#357}.vtext{font-size:22px;font-weight:bold}"
             ".small,.sub{font-size:13px;color:#555}.note,.notes li{color:#744;font-size:13px}.warn{color:#a40}"
             "pre{background:#f7f7f7;padding:8px;font-size:12px;overflow-x:auto}table.kv td:first-child{font-weight:bold}")
    rep.html = (f"<!DOCTYPE html><html><head><meta charset='utf-8'><title>{html.escape(title)}</title>"
                f"<style>{style}</style></head><body>{''.join(parts)}</body></html>")
    return rep


def write_report(path: str | Path, rec: Recording, before: Mapping[str, ModeComparison],
                 after: Mapping[str, ModeComparison] | None = None, **kw: Any) -> Path:
    """Write :func:`build_report` as one self-contained HTML file (no side files); return its path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(build_report(rec, before, after, **kw).html, encoding="utf-8")
    return path
