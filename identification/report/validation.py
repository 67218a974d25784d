"""What ``ieha validate`` (and ``ieha fit --validate``) writes (issue 37): validation.json,
report.md (or a section of the fit's report) and one plot per held-out file.

validation.json::

    {"format": "ieha-validation/1", "params": ..., "verdict": "consistent" | "inconsistent" | "not judged",
     "rule": ..., "files": [{"file", "kind", "verdict", "threshold", "n_checks", "nuisance",
                             "channels": {CH: {fit_percent, rms_over_sigma, coverage_95, verdict, reason, ...}}}],
     "timings": ..., "notes": [...]}
"""

from __future__ import annotations

import datetime
import math
from pathlib import Path
from typing import Sequence

import numpy as np

from ..data.params_io import write_bytes_atomic, write_json_atomic, write_text_atomic
from ..validation import ALPHA, FileValidation, Validation
from .common import json_safe, md_table, new_figure, png_bytes, slug, style_axes, time_axis

FORMAT = "ieha-validation/1"
RULE = (f"a file is inconsistent where any check of any of its channels with a noise level from the fit has "
        f"p < {ALPHA:g} / m, m the number of checks run on the file (Bonferroni): the scale of the whitened "
        "residuals against the fit's noise level (F test, two-sided), their mean, their autocorrelation (Ljung-Box) "
        "and their cross-correlation with each input that varies; see docs/validation.md")
CHANNEL_LABELS = {"flow_lpm": "flow Q", "y_mm": "payload Y", "p_bar": "load pressure P_v", "e_mm": "eccentricity E"}


def validation_document(v: Validation, *, params: str, command: Sequence[str] | None = None) -> dict:
    """The validation.json document (JSON-safe: null for what is not judged or not finite)."""
    files = []
    for f in v.files:
        files.append({"file": f.path, "kind": f.kind, "verdict": f.verdict, "threshold": f.threshold,
                      "n_checks": f.n_checks, "nuisance": f.nuisance, "diagnostics": list(f.hints),
                      "channels": {c.channel: c.as_json() for c in f.channels}})
    doc = {"format": FORMAT,
           "created": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
           "command": list(command) if command is not None else None, "params": params, "verdict": v.verdict,
           "alpha": v.alpha, "rule": RULE, "files": files, "timings": v.timings, "notes": list(v.notes)}
    return json_safe(doc)


def _pct(x) -> str:
    return "-" if x is None or not math.isfinite(x) else f"{x:.1f}"


def _num(x, spec=".3f") -> str:
    return "-" if x is None or not math.isfinite(x) else format(x, spec)


def summary_table(v: Validation) -> str:
    """Plain text, one line per file and channel (what ``ieha validate`` prints)."""
    rows = [("file", "channel", "fit %", "rms/sigma", "coverage_95", "verdict")]
    for f in v.files:
        for c in f.channels:
            rows.append((Path(f.path).name, c.channel, _pct(c.fit_percent), _num(c.rms_over_sigma),
                         _num(c.coverage_95), c.verdict))
    widths = [max(len(r[k]) for r in rows) for k in range(len(rows[0]))]
    return "\n".join("  ".join(cell.ljust(w) for cell, w in zip(r, widths)).rstrip() for r in rows)


def markdown_section(v: Validation, *, params: str, plots: dict[str, str], level: int = 2) -> str:
    """The validation in Markdown: the verdict in words, a table per file, the reasons, the rule."""
    h = "#" * level
    lines = [f"{h} Validation on held-out files", "",
             f"Parameters from `{params}`, held fixed; each file's own nuisance quantities (shaft angle, offsets, "
             "first state, as the fit had them) fitted on that file alone. "
             f"**Overall: {v.verdict}.**", ""]
    for f in v.files:
        lines += [f"{h}# {Path(f.path).name} ({f.kind.replace('_', '-')}): {f.verdict}", ""]
        lines.append(md_table(["channel", "samples", "fit %", "RMS / sigma", "coverage_95", "verdict"],
                              [(c.channel, str(c.samples), _pct(c.fit_percent), _num(c.rms_over_sigma),
                                _num(c.coverage_95), c.verdict) for c in f.channels]))
        lines.append("")
        for c in f.channels:
            lines.append(f"- {c.channel}: {c.reason}")
        for hint in f.hints:
            lines.append(f"- residual diagnostics (a hint, not part of the verdict; its flags are ieha fit's, whose "
                         f"settings the validation takes): {hint}")
        if f.nuisance:
            lines.append("- fitted on this file: " + ", ".join(
                f"{k} = {q['value']:.4g} +- {q['stderr']:.2g} {q['unit']}" for k, q in f.nuisance.items()))
        if f.path in plots:
            lines += ["", f"![{Path(f.path).name}]({plots[f.path]})"]
        lines.append("")
    for note in v.notes:
        lines.append(f"Note: {note}")
    t = v.timings
    lines += ["", f"The rule: {RULE}.", "",
              f"Time: nuisance fit {t.get('nuisance_fit_s', 0.0):.1f} s, prediction band {t.get('band_s', 0.0):.2f} s "
              f"(compile {t.get('compile_s', 0.0):.1f} s).", ""]
    return "\n".join(lines)


def figure_png(f: FileValidation) -> bytes:
    """Per channel: measured, predicted and the shaded 95 % band; the residuals below with
    the band's half-width."""
    n = len(f.channels)
    fig = new_figure(10, 3.4 * n)
    axes = fig.subplots(2 * n, 1, gridspec_kw={"height_ratios": [2.2, 1] * n}, squeeze=False)[:, 0]
    trace = f.kind != "steady"
    for k, c in enumerate(f.channels):
        top, bottom = axes[2 * k], axes[2 * k + 1]
        if trace:
            scale, unit = time_axis(c.x)
            x, xlabel = c.x * scale, f"time [{unit}]"
        else:
            x, xlabel = c.x, c.x_label
        order = np.argsort(x, kind="stable")
        x, meas, pred = x[order], c.measured[order], c.predicted[order]
        style = dict(lw=0.0, marker="o", ms=3.5) if not trace else dict(lw=0.7)
        if c.half_width is not None:
            half = c.half_width[order]
            top.fill_between(x, pred - half, pred + half, color="C0", alpha=0.22, lw=0, label="95 % band")
            bottom.fill_between(x, -half, half, color="C0", alpha=0.22, lw=0)
        top.plot(x, meas, color="0.45", label="measured", **style)
        top.plot(x, pred, color="C3", lw=1.2, label="predicted (fit's parameters)")
        top.set_ylabel(f"{c.channel} [{c.unit}]")
        tail = f"coverage {c.coverage_95:.3f}" if c.coverage_95 is not None else "band not judged"
        top.set_title(f"{CHANNEL_LABELS.get(c.channel, c.channel)}: fit {_pct(c.fit_percent)} %, {tail}, "
                      f"{c.verdict}", fontsize=9)
        top.legend(loc="best", fontsize=7, framealpha=0.85)
        bottom.plot(x, meas - pred, color="0.35", **(dict(style, lw=0.5) if trace else style))
        bottom.axhline(0.0, color="k", lw=0.6)
        bottom.set_ylabel(f"residual [{c.unit}]")
        bottom.set_xlabel(xlabel)
        for ax in (top, bottom):
            style_axes(ax)
    fig.suptitle(f"ieha validate: {Path(f.path).name}: {f.verdict}", fontsize=11)
    return png_bytes(fig)


def plot_name(path: str) -> str:
    return f"validation_{slug(Path(path).stem)}.png"


def write_plots(v: Validation, out: Path) -> dict[str, str]:
    """One plot per file into ``out``; {file path: plot file name}."""
    names = {}
    for f in v.files:
        name = plot_name(f.path)
        if name in names.values():  # two files of one name in different folders
            name = plot_name(f"{Path(f.path).parent.name}_{Path(f.path).stem}")
        write_bytes_atomic(out / name, figure_png(f))
        names[f.path] = name
    return names


def write_validation(v: Validation, out: Path, *, params: str, command=None,
                     report: bool = True) -> tuple[list[Path], dict, dict[str, str]]:
    """validation.json, the plots and (``report``) report.md into ``out``; returns the files
    written, the document and {file path: plot file name} (for a report written elsewhere)."""
    out.mkdir(parents=True, exist_ok=True)
    doc = validation_document(v, params=params, command=command)
    write_json_atomic(out / "validation.json", doc)
    plots = write_plots(v, out)
    written = [out / "validation.json", *(out / p for p in plots.values())]
    if report:
        text = "# ieha validate\n\n" + markdown_section(v, params=params, plots=plots)
        write_text_atomic(out / "report.md", text)
        written.append(out / "report.md")
    return written, doc, plots
