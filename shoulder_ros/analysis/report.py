"""Self-contained HTML report of a comparison / diagnosis / improve run (matplotlib Agg).

Every figure is written as a PNG in ``<report stem>_files/`` beside the HTML and embedded in the
HTML as base64, so the page is readable alone and the PNGs are reusable. Panels: measured vs
predicted overlays and residuals per mode (before and after), where it fails (worst windows,
residual binned against velocity / force / position, residual spectrum), residual whiteness and
residual-input cross-correlation, the candidate ranking (bar chart) and the error versus step.
"""
from __future__ import annotations

import base64
import html
import json
import math
from pathlib import Path
from typing import Sequence

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from shoulder_ros.analysis.compare import ModeComparison  # noqa: E402
from shoulder_ros.analysis.diagnose import Diagnosis  # noqa: E402
from shoulder_ros.analysis.family import Recording  # noqa: E402

__all__ = ["write_report"]


def _short(ch: str) -> str:
    return ch.replace("motor_driver/applied/", "applied/").replace("joint_states/", "js/")


def _fig_overlay(rec: Recording, before: ModeComparison, after: ModeComparison | None, win: list[dict]):
    chans = list(before.targets)
    fig, axes = plt.subplots(2 * len(chans), 1, figsize=(11, 3.2 * 2 * len(chans)), sharex=True, squeeze=False)
    for i, c in enumerate(chans):
        ax, ar = axes[2 * i, 0], axes[2 * i + 1, 0]
        ax.plot(rec.t, before.targets[c], "k", lw=0.8, label="measured")
        ax.plot(rec.t, before.predicted[c], "C0", lw=0.7, label="model (before)")
        ar.plot(rec.t, before.residual[c], "C0", lw=0.6, label=f"residual before, nrmse {before.metrics[c]['nrmse']:.3f}")
        if after is not None:
            ax.plot(rec.t, after.predicted[c], "C3", lw=0.7, label="model (after)")
            ar.plot(rec.t, after.residual[c], "C3", lw=0.6, label=f"residual after, nrmse {after.metrics[c]['nrmse']:.3f}")
        for w in win[:3]:
            ar.axvspan(w["start_s"], w["stop_s"], color="orange", alpha=0.25)
        ax.set_ylabel(_short(c))
        ar.set_ylabel("residual")
        ax.legend(loc="upper right", fontsize=8)
        ar.legend(loc="upper right", fontsize=8)
    axes[-1, 0].set_xlabel("t (s)")
    fig.suptitle(f"{before.mode}: measured vs predicted (orange: worst windows)")
    fig.tight_layout()
    return fig


def _fig_where(loc: dict, chan: str):
    bins = loc["binned"]
    n = len(bins) + 1
    fig, axes = plt.subplots(1, n, figsize=(4 * n, 3.4), squeeze=False)
    for ax, (name, b) in zip(axes[0], bins.items()):
        ax.plot(b["centers"], b["mean"], "o-", ms=3, label="mean")
        ax.plot(b["centers"], b["rms"], "s--", ms=3, label="rms")
        ax.axhline(0, color="k", lw=0.5)
        ax.set_xlabel(name)
        ax.set_ylabel("residual")
        ax.legend(fontsize=7)
    sp = loc["spectrum"]
    ax = axes[0, -1]
    ax.semilogy(sp["freq_hz"], np.maximum(sp["psd"], 1e-30))
    for f in sp["peaks_hz"]:
        ax.axvline(f, color="C3", lw=0.6, ls=":")
    ax.set_xlabel("frequency (Hz)")
    ax.set_ylabel("residual PSD")
    fig.suptitle(f"where it fails: {_short(chan)}")
    fig.tight_layout()
    return fig


def _fig_white(cmp: ModeComparison):
    fig, axes = plt.subplots(1, 2, figsize=(11, 3.2))
    for c, w in cmp.whiteness.items():
        axes[0].stem(w["lags"], w["rho"], basefmt=" ", markerfmt=".", label=_short(c))
        axes[0].axhspan(-w["band"], w["band"], color="grey", alpha=0.3)
    axes[0].set_title("residual autocorrelation (band: 95 % white)")
    axes[0].set_xlabel("lag (samples)")
    for name, x in cmp.cross.items():
        axes[1].plot(x["lags"], x["r"], label=_short(name))
        axes[1].axhspan(-x["band"], x["band"], color="grey", alpha=0.3)
    axes[1].set_title("residual-input cross-correlation")
    axes[1].set_xlabel("lag (samples)")
    axes[1].legend(fontsize=7)
    fig.tight_layout()
    return fig


def _fig_ranking(diag: Diagnosis):
    cands = [c for c in diag.candidates if c.status == "fitted"]
    fig, ax = plt.subplots(figsize=(8, 0.5 + 0.45 * max(len(cands), 1)))
    names = [c.effect for c in cands][::-1]
    vals = [max(c.explained_fraction, 0.0) for c in cands][::-1]
    cols = ["C2" if c.significant else ("C1" if not c.identifiable else "C7") for c in cands][::-1]
    ax.barh(names, vals, color=cols)
    for i, c in enumerate(cands[::-1]):
        ax.text(vals[i], i, f"  dBIC {c.delta_bic:.3g}", va="center", fontsize=8)
    ax.set_xlabel("explained fraction of the residual (green: significant, orange: not identifiable)")
    ax.set_xlim(0, 1.15)
    ax.set_title(f"candidate ranking: {diag.verdict}")
    fig.tight_layout()
    return fig


def _fig_steps(steps: Sequence[dict]):
    fig, ax = plt.subplots(figsize=(7, 3.4))
    x = [s["step"] for s in steps]
    y = [s["metrics"]["nrmse"] for s in steps]
    ax.plot(x, y, "o-")
    for xi, yi, s in zip(x, y, steps):
        ax.annotate(s["effect"] or "start", (xi, yi), textcoords="offset points", xytext=(4, 6), fontsize=8)
    ax.set_xticks(x)
    ax.set_xlabel("step")
    ax.set_ylabel("overall NRMSE")
    ax.set_yscale("log")
    ax.set_title("error versus step")
    fig.tight_layout()
    return fig


def _table(rows: list[list], head: list[str]) -> str:
    h = "".join(f"<th>{html.escape(str(x))}</th>" for x in head)
    body = "".join("<tr>" + "".join(f"<td>{html.escape(str(x))}</td>" for x in r) + "</tr>" for r in rows)
    return f"<table><tr>{h}</tr>{body}</table>"


def _fmt(x) -> str:
    if x is None:
        return "-"
    if isinstance(x, float):
        return f"{x:.4g}" if math.isfinite(x) else str(x)
    return str(x)


def write_report(path: str | Path, rec: Recording, before: dict[str, ModeComparison],
                 after: dict[str, ModeComparison] | None = None, diagnosis: Diagnosis | None = None,
                 steps: Sequence[dict] | None = None, located: dict | None = None,
                 title: str = "shoulder_ros model analysis", extra: dict | None = None) -> Path:
    """Write the HTML report (and its PNGs) and return the HTML path."""
    path = Path(path)
    files = path.with_name(path.stem + "_files")
    files.mkdir(parents=True, exist_ok=True)
    parts = [f"<h1>{html.escape(title)}</h1><p>recording: {html.escape(rec.source)}; {len(rec)} samples, "
             f"{rec.t[-1] - rec.t[0]:.2f} s at {1 / rec.dt:.0f} Hz</p>"]

    def add(fig, name: str, caption: str) -> None:
        png = files / f"{name}.png"
        fig.savefig(png, dpi=90)
        plt.close(fig)
        b64 = base64.b64encode(png.read_bytes()).decode()
        parts.append(f"<figure><img src='data:image/png;base64,{b64}' alt='{name}'/>"
                     f"<figcaption>{html.escape(caption)} ({files.name}/{png.name})</figcaption></figure>")

    if diagnosis is not None:
        parts.append(f"<h2>Verdict: {html.escape(diagnosis.verdict)}</h2>")
        for n in diagnosis.notes:
            parts.append(f"<p class='note'>{html.escape(n)}</p>")
    rows = []
    for m, c in before.items():
        for ch, met in c.metrics.items():
            a = after[m].metrics[ch] if after and m in after else {}
            rows.append([m, ch, _fmt(met["nrmse"]), _fmt(met["fit_percent"]), _fmt(met["relative_error"]),
                         _fmt(a.get("nrmse")), _fmt(a.get("fit_percent")), _fmt(a.get("relative_error"))])
    parts.append("<h2>Errors</h2>" + _table(rows, ["mode", "channel", "nrmse before", "fit % before", "rel. err before",
                                                   "nrmse after", "fit % after", "rel. err after"]))
    for m, c in before.items():
        loc = (located or {}).get(m, {})
        win = next(iter(loc.values()), {}).get("worst_windows", []) if loc else []
        add(_fig_overlay(rec, c, after.get(m) if after else None, win), f"overlay_{m}", f"{m}: measured vs predicted")
        if c.whiteness:
            add(_fig_white(after[m] if after and m in after else c), f"whiteness_{m}",
                f"{m}: residual whiteness and cross-correlation ({'after' if after else 'model'})")
        for ch, lc in loc.items():
            add(_fig_where(lc, ch), f"where_{m}_{ch.replace('/', '_')}", f"{m}: where it fails, {ch}")
            wrows = [[_fmt(w["start_s"]), _fmt(w["stop_s"]), _fmt(w["rms"]), _fmt(w["ratio_to_overall"])]
                     for w in lc["worst_windows"]]
            parts.append(f"<p>worst windows ({html.escape(ch)}), spectrum peaks (Hz): "
                         f"{', '.join(f'{f:.2f}' for f in lc['spectrum']['peaks_hz'])}</p>"
                         + _table(wrows, ["start s", "stop s", "rms", "x overall"]))
    if diagnosis is not None:
        add(_fig_ranking(diagnosis), "ranking", "candidates ranked by explained fraction")
        rows = []
        for c in diagnosis.candidates:
            ps = "; ".join(f"{p.name}={p.value:.4g} [{p.ci_low:.4g}, {p.ci_high:.4g}] {p.unit}" for p in c.params)
            rows.append([c.effect, c.status, _fmt(c.explained_fraction), _fmt(c.delta_bic), c.significant,
                         c.identifiable, ps, c.note])
        parts.append("<h2>Ranking</h2>" + _table(rows, ["effect", "status", "explained", "dBIC", "significant",
                                                        "identifiable", "params (95 % CI)", "note"]))
    if steps:
        add(_fig_steps(steps), "steps", "error versus step")
        rows = [[s["step"], s["effect"] or "start", _fmt(s["metrics"]["nrmse"]),
                 "; ".join(f"{p['effect']}.{p['name']}={p['value']:.4g}" for p in s["params"])] for s in steps]
        parts.append("<h2>Steps</h2>" + _table(rows, ["step", "effect added", "nrmse", "fitted parameters"]))
    if extra:
        parts.append("<h2>Details</h2><pre>" + html.escape(json.dumps(extra, indent=1, default=str)) + "</pre>")
    style = ("body{font-family:sans-serif;max-width:1200px;margin:auto}table{border-collapse:collapse;font-size:12px}"
             "td,th{border:1px solid #bbb;padding:2px 6px}img{max-width:100%}.note{color:#845}")
    path.write_text(f"<!DOCTYPE html><html><head><meta charset='utf-8'><title>{html.escape(title)}</title>"
                    f"<style>{style}</style></head><body>{''.join(parts)}</body></html>", encoding="utf-8")
    return path
