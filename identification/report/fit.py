"""The results of a fit as files: ``params.json``, ``report.md`` and PNG plots (issue 3, item 5).

* `params_document` builds the ``params.json`` document from a `identification.fitting.FitResult`: every
  parameter of `ieha_jax.PARAM_NAMES` (value SI, standard error, 95 % interval, unit,
  free or fixed), the correlation and covariance of the free ones (the covariance in the
  format of `identification.transforms`, read by ``ieha tune --robust``), the noise
  levels in file units, the cost, convergence, datasets, identifiability and timings.
  Non-finite numbers (an undetermined parameter's infinite error) are written as null.
* `make_plots` draws the figures (matplotlib, Agg canvas, no global state) and returns
  them as PNG bytes: per steady flow curve, flow against its varying operating variable
  (speed, pressure or eccentricity), measured against fitted and against the seed's
  lossless eq. 1 (like the seed's Figs. 9 and 10); per trace, each measured channel
  against the fitted simulation with the inputs in a panel; per file, the residuals with
  +-2 sigma bands; the cost history.
* `markdown_report` writes the report for a bench engineer, `write_outputs` all files
  (each atomically: temp file + rename).

Nothing here prints; the CLI (`identification.cli.fit`) does.
"""

from __future__ import annotations

import dataclasses
import datetime
import math
import os
import re
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from ieha_jax import PARAM_NAMES, UNKNOWN_PARAMS, Params, delivered_flow, param_info

from ..data import CHANNEL_SYMBOLS, CHANNEL_UNIT_LABELS, CHANNEL_UNITS, CHANNELS
from ..objective import sigma_to_file_units
from ..optimize import IterationInfo
from ..params_io import write_bytes_atomic, write_json_atomic, write_text_atomic
from ..uncertainty import SINGULAR_RATIO, WEAK_RELATIVE_SE
from .common import (Plot, fmt, json_number, json_safe, md_table, new_figure, png_bytes, slug, style_axes)

FORMAT = "ieha-fit/1"
"""The ``"format"`` entry of params.json."""

METHOD_NAMES = {
    "lm": "Levenberg-Marquardt with the exact Jacobian (forward-mode differentiation through the simulation)",
    "adam": "optax Adam on the cost (reverse-mode gradient)",
    "lbfgs": "optax L-BFGS with zoom line search on the cost (reverse-mode gradient)",
}

CHANNEL_NAMES = {"flow_lpm": "delivered flow Q", "y_mm": "payload position Y",
                 "p_bar": "load pressure P_v", "e_mm": "barrel eccentricity E"}


# --------------------------------------------------------------------------------------
# Small helpers
# --------------------------------------------------------------------------------------
def _best_index(result) -> int:
    finite = [i for i, s in enumerate(result.starts) if math.isfinite(s.cost) and s.status != "nan"]
    if not finite:
        return 0
    return min(finite, key=lambda i: result.starts[i].cost)


def _segments(history: Sequence[IterationInfo]) -> list[list[IterationInfo]]:
    """Split an iteration history into runs (the iteration counter restarts with each run)."""
    runs: list[list[IterationInfo]] = []
    prev = None
    for info in history:
        if prev is None or info.iteration <= prev:
            runs.append([])
        runs[-1].append(info)
        prev = info.iteration
    return runs


@dataclasses.dataclass
class DatasetFit:
    """One file's measured and fitted channels (SI) and its residual statistics."""

    index: int
    path: str
    name: str
    """Short name for titles (file name)."""
    slug: str
    """Unique file-name-safe stem for plot files."""
    kind: str
    rows: int
    dataset: Any
    measured: dict[str, np.ndarray]
    fitted: dict[str, np.ndarray]
    residual: dict[str, np.ndarray]


def dataset_fits(result) -> list[DatasetFit]:
    """Per-file measured values, fitted predictions and residuals (SI), from the result's
    residuals (no new simulation: prediction = measured + residual)."""
    offsets = {c: 0 for c in result.residuals_si}
    out: list[DatasetFit] = []
    used: set[str] = set()
    for i, e in enumerate(result.problem.experiments):
        res, fitted, meas = {}, {}, {}
        for c in CHANNELS:
            if c in e.measured:
                m = np.asarray(e.measured[c], dtype=float)
                r = np.asarray(result.residuals_si[c][offsets[c]:offsets[c] + len(m)], dtype=float)
                offsets[c] += len(m)
                meas[c], res[c], fitted[c] = m, r, m + r
        ds = e.dataset
        path = str(getattr(ds, "path", e.name))
        stem = slug(Path(path).stem)
        unique, k = stem, 2
        while unique in used:
            unique, k = f"{stem}_{k}", k + 1
        used.add(unique)
        rows = int(getattr(ds, "n_samples", max((len(v) for v in meas.values()), default=0)))
        out.append(DatasetFit(i, path, Path(path).name, unique, e.kind, rows, ds, meas, fitted, res))
    return out


def _quality(result, fits: list[DatasetFit]) -> list[dict]:
    """Residual statistics per file and channel, in file units."""
    sig = sigma_to_file_units(result.sigma)
    rows = []
    for f in fits:
        for c, r in f.residual.items():
            rf = r / CHANNEL_UNITS[c]
            rms = float(np.sqrt(np.mean(rf ** 2))) if rf.size else math.nan
            rows.append({
                "file": f.path, "dataset": f.index, "channel": c, "unit": CHANNEL_UNIT_LABELS[c],
                "samples": int(rf.size), "rms_residual": rms,
                "mean_residual": float(np.mean(rf)) if rf.size else math.nan,
                "max_abs_residual": float(np.max(np.abs(rf))) if rf.size else math.nan,
                "sigma": sig[c], "rms_over_sigma": rms / sig[c] if sig[c] > 0 else math.nan,
            })
    return rows


# --------------------------------------------------------------------------------------
# params.json
# --------------------------------------------------------------------------------------
def params_document(result, *, fixed: dict[str, float] | None = None,
                    command: Sequence[str] | None = None) -> dict:
    """The ``params.json`` document of a fit (JSON-safe: no NaN/inf, null instead).

    Args:
      result: a `identification.fitting.FitResult`.
      fixed: the values the user fixed (``--fix``), to tell them apart from defaults.
      command: the command line, recorded as is.
    """
    unc = result.uncertainty
    free = list(unc.names)
    fixed = dict(fixed or {})
    params = {}
    for name in PARAM_NAMES:
        info = param_info(name)
        value = float(np.asarray(getattr(result.params, name)))
        entry = {"value": value, "stderr": None, "ci95": None, "unit": info["unit"], "free": name in free,
                 "default": float(info["default"])}
        if name in free:
            i = free.index(name)
            entry["stderr"] = json_number(unc.stderr[i])
            entry["ci95"] = [json_number(unc.ci95[i, 0]), json_number(unc.ci95[i, 1])]
            entry["source"] = "fitted"
        else:
            entry["source"] = "fixed (--fix)" if name in fixed else "default (MODEL.md)"
        params[name] = entry

    transforms = {n: result.problem.transforms[n].as_json() for n in free}
    cov_finite = bool(np.all(np.isfinite(unc.cov_u)))
    fits = dataset_fits(result)
    quality = _quality(result, fits)
    datasets = []
    for f in fits:
        datasets.append({
            "path": f.path, "kind": f.kind, "rows": f.rows, "channels": list(f.measured),
            "rms_residual": {q["channel"]: q["rms_residual"] for q in quality if q["dataset"] == f.index},
            "rms_over_sigma": {q["channel"]: q["rms_over_sigma"] for q in quality if q["dataset"] == f.index},
        })
    sig_file = sigma_to_file_units(result.sigma)
    counts = result.problem.channel_counts()
    warnings = list(unc.warnings)
    if not result.converged:
        warnings.insert(0, f"the fit did not converge ({result.status}: {result.message}); the values are "
                           "the best found, not an optimum")
    if not cov_finite:
        warnings.append("the covariance has undetermined directions (null entries): it cannot be sampled "
                        "by ieha tune --robust; fix the undetermined parameters and fit again")
    best = _best_index(result)
    V = unc.singular_vectors
    doc = {
        "format": FORMAT,
        "created": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        "command": list(command) if command is not None else None,
        "parameters": params,
        "free": free,
        "correlation": {"names": free, "matrix": unc.correlation},
        "covariance": {
            "names": free, "transforms": transforms, "matrix": unc.cov_u,
            "u_hat": np.asarray(result.u, dtype=float), "finite": cov_finite,
            "description": "cov(u) of the fitted coordinates u of the free parameters "
                           "(identification.transforms); null = infinite (undetermined)",
        },
        "sigma": {c: sig_file[c] for c in result.problem.channels},
        "sigma_units": {c: CHANNEL_UNIT_LABELS[c] for c in result.problem.channels},
        "sigma_source": {c: ("given" if c in result.sigma_given else "estimated") for c in result.problem.channels},
        "samples_per_channel": counts,
        "cost": result.cost,
        "cost_definition": "0.5 * sum(((prediction - measurement) / sigma_channel)^2)",
        "converged": bool(result.converged),
        "status": result.status,
        "message": result.message,
        "iterations": int(result.iterations),
        "iterations_refit": max(len(result.history) - (result.starts[best].iterations if result.starts else 0), 0),
        "n_simulations": int(result.n_simulations),
        "n_jacobians": int(result.n_jacobians),
        "method": result.method,
        "dt": result.dt,
        "datasets": datasets,
        "fit_quality": quality,
        "singular_values": unc.singular_values,
        "singular_vectors": {"names": free, "matrix": V,
                             "description": "right singular vectors (columns) of the noise-weighted Jacobian, "
                                            "in the fitted coordinates"},
        "warnings": warnings,
        "notes": list(result.notes),
        "starts": [
            {"index": s.index, "start": s.start, "cost": s.cost, "converged": s.converged,
             "iterations": s.iterations, "status": s.status, "values": s.values, "best": s.index == best}
            for s in result.starts],
        "timings": {"compile_s": result.compile_s, "fit_s": result.fit_s},
    }
    return json_safe(doc)


# --------------------------------------------------------------------------------------
# Plots
# --------------------------------------------------------------------------------------
_STEADY_VARS = (  # (attribute, label, file-unit factor, axis label)
    ("speed", "speed", 60.0 / (2.0 * math.pi), "shaft speed [rpm]"),
    ("pressure", "pressure", 1e-5, "output (line) pressure [bar]"),
    ("eccentricity", "eccentricity", 1e3, "eccentricity E [mm]"),
)


def steady_axis(curve) -> tuple[str, bool]:
    """The operating variable a steady curve's plot uses as its x axis, and whether it is the
    only one that varies (then the model can be drawn as a continuous curve).

    The variable with the largest relative spread among speed, pressure and eccentricity;
    "row" when none varies.
    """
    spreads = {}
    for attr, *_ in _STEADY_VARS:
        v = np.asarray(getattr(curve, attr), dtype=float)
        scale = max(float(np.max(np.abs(v))), 1e-300)
        spreads[attr] = float(np.ptp(v)) / scale
    varying = [a for a, s in spreads.items() if s > 1e-9]
    if not varying:
        return "row", False
    # speed first, then pressure, on ties (the seed's Figs. 9 and 10)
    x = max(varying, key=lambda a: spreads[a])
    return x, len(varying) == 1


def _lossless(params: Params) -> Params:
    """The seed's lossless model (MODEL.md section 4, "seed ideal") with this fit's known values:
    its delivered flow is the seed's eq. 1, 2 N_p S_p n E."""
    return params.replace(**{n: param_info(n)["ideal"] for n in UNKNOWN_PARAMS})


def _steady_plot(result, f: DatasetFit) -> Plot:
    curve = f.dataset
    sig = sigma_to_file_units(result.sigma)["flow_lpm"]
    to_lpm = 60000.0
    meas = f.measured["flow_lpm"] * to_lpm
    fitted = f.fitted["flow_lpm"] * to_lpm
    fig = new_figure(8.0, 5.2)
    ax = fig.subplots()
    have = curve is not None and all(hasattr(curve, a) for a, *_ in _STEADY_VARS)
    xname, only = steady_axis(curve) if have else ("row", False)
    ideal_params = _lossless(result.params)
    if xname == "row":
        x = np.arange(len(meas))
        xlabel, what = "operating point (row)", "operating point"
    else:
        factor = next(v[2] for v in _STEADY_VARS if v[0] == xname)
        xlabel = next(v[3] for v in _STEADY_VARS if v[0] == xname)
        what = next(v[1] for v in _STEADY_VARS if v[0] == xname)
        x = np.asarray(getattr(curve, xname)) * factor
    if have:
        E, P, w = (np.asarray(curve.eccentricity), np.asarray(curve.pressure), np.asarray(curve.speed))
    if have and only:
        lo, hi = float(np.min(getattr(curve, xname))), float(np.max(getattr(curve, xname)))
        grid = np.linspace(lo, hi, 300)
        args = {"eccentricity": np.full_like(grid, E[0]), "pressure": np.full_like(grid, P[0]),
                "speed": np.full_like(grid, w[0])}
        args[xname] = grid
        xg = grid * factor
        qf = np.asarray(delivered_flow(args["eccentricity"], args["pressure"], args["speed"], result.params)) * to_lpm
        qi = np.asarray(delivered_flow(args["eccentricity"], args["pressure"], args["speed"], ideal_params)) * to_lpm
        ax.plot(xg, qi, color="0.35", ls="--", lw=1.3, label="seed ideal model (eq. 1, lossless)")
        ax.plot(xg, qf, color="C0", lw=1.8, label="fitted model")
    else:
        order = np.argsort(x, kind="stable")
        if have:
            qi = np.asarray(delivered_flow(E, P, w, ideal_params)) * to_lpm
            ax.plot(x[order], qi[order], color="0.35", ls="--", marker="s", ms=4, mfc="none", lw=1.0,
                    label="seed ideal model (eq. 1, lossless)")
        ax.plot(x[order], fitted[order], color="C0", marker="D", ms=4, lw=1.2, label="fitted model")
    ax.errorbar(x, meas, yerr=2 * sig, fmt="o", color="C3", ms=5, capsize=2, lw=0.8, zorder=5,
                label=f"measured (bars: +-2 sigma = {2 * sig:.3g} L/min)")
    style_axes(ax)
    ax.set_xlabel(xlabel)
    ax.set_ylabel("delivered flow Q [L/min]")
    ax.legend(loc="best", fontsize=9, framealpha=0.9)
    cond = []
    if have:
        for attr, label, fac, axl in _STEADY_VARS:
            if attr != xname:
                v = np.asarray(getattr(curve, attr)) * fac
                unit = axl[axl.index("[") + 1:-1]
                cond.append(f"{label} {v[0]:.4g} {unit}" if np.ptp(v) == 0 else
                            f"{label} {v.min():.4g}..{v.max():.4g} {unit}")
    fig.suptitle(f"{f.name}: flow vs {what}, measured vs fitted vs seed ideal"
                 + (f"\n({', '.join(cond)})" if cond else ""), fontsize=11)
    cap = (f"Delivered flow against {what} in {f.name}: measurements (red, +-2 sigma bars), the fitted "
           "model (MODEL.md section 3: leakage and incomplete piston stroke), and the seed's lossless "
           "eq. 1 (dashed), as in the seed's Figs. 9 and 10.")
    return Plot(f"fit_{f.slug}.png", f"{f.name}: flow vs {what}", cap, f.index, png_bytes(fig))


def _time_axis(t):
    span = float(t[-1] - t[0]) if len(t) > 1 else 0.0
    return (1e3, "ms") if span < 2.0 else (1.0, "s")


def _trace_plot(result, f: DatasetFit) -> Plot:
    tr = f.dataset
    t = np.asarray(tr.t) if tr is not None else np.arange(max(len(v) for v in f.measured.values()))
    scale, tunit = _time_axis(t) if tr is not None else (1.0, "sample")
    ts = t * scale
    chans = list(f.measured)
    fig = new_figure(10.0, 2.3 + 2.3 * (len(chans) + 1))
    axes = np.atleast_1d(fig.subplots(len(chans) + 1, 1, sharex=True))
    ax = axes[0]
    if tr is not None:
        if getattr(tr, "closed_loop", False):
            ax.plot(ts, np.asarray(tr.Y_ref) * 1e3, color="C0", lw=1.3, label="Y_ref (input) [mm]")
            ax.set_ylabel("Y_ref [mm]")
        else:
            ax.plot(ts, np.asarray(tr.X) * 1e3, color="C0", lw=1.3, label="X spool (input) [mm]")
            ax.set_ylabel("spool X [mm]")
        ax2 = ax.twinx()
        ax2.plot(ts, np.asarray(tr.F_c), color="C1", lw=1.2, ls="--", label="F_c load force (input) [N]")
        ax2.set_ylabel("load force F_c [N]")
        fc = np.asarray(tr.F_c)
        if np.ptp(fc) <= 1e-12 * max(abs(float(fc[0])), 1.0):  # a constant load: show it from 0
            top = max(abs(float(fc[0])), 1.0) * 1.15
            ax2.set_ylim(min(0.0, -top if fc[0] < 0 else 0.0), max(0.0, top if fc[0] >= 0 else 0.0))
        h1, l1 = ax.get_legend_handles_labels()
        h2, l2 = ax2.get_legend_handles_labels()
        ax.legend(h1 + h2, l1 + l2, loc="best", fontsize=8, framealpha=0.9)
        w = np.asarray(tr.omega) * 60.0 / (2.0 * math.pi)
        speed = f"{w[0]:.0f} rpm" if np.ptp(w) == 0 else f"{w.min():.0f}..{w.max():.0f} rpm"
        ax.set_title(f"inputs (shaft speed {speed})", fontsize=9)
    style_axes(ax)
    sig = sigma_to_file_units(result.sigma)
    colours = {"y_mm": "C2", "p_bar": "C3", "e_mm": "C4", "flow_lpm": "C0"}
    for ax, c in zip(axes[1:], chans):
        unit = CHANNEL_UNITS[c]
        ax.plot(ts, f.measured[c] / unit, color="0.72", lw=2.2, label="measured")
        ax.plot(ts, f.fitted[c] / unit, color=colours[c], lw=1.0, label="fitted model")
        ax.set_ylabel(f"{CHANNEL_SYMBOLS[c]} [{CHANNEL_UNIT_LABELS[c]}]")
        rms = float(np.sqrt(np.mean((f.residual[c] / unit) ** 2)))
        ax.set_title(f"{CHANNEL_NAMES[c]}: RMS residual {rms:.3g} {CHANNEL_UNIT_LABELS[c]} "
                     f"(sigma {sig[c]:.3g})", fontsize=9)
        ax.legend(loc="best", fontsize=8, framealpha=0.9)
        style_axes(ax)
    axes[-1].set_xlabel(f"time [{tunit}]")
    axes[-1].set_xlim(ts[0], ts[-1])
    kind = "closed-loop trace" if f.kind == "closed_loop" else "transient trace"
    fig.suptitle(f"{f.name} ({kind}): measured vs fitted", fontsize=11)
    cap = (f"{f.name}: the inputs (top) and each measured channel against the simulation with the "
           "fitted parameters, started at rest at the first sample (MODEL.md section 5).")
    return Plot(f"fit_{f.slug}.png", f"{f.name}: measured vs fitted", cap, f.index, png_bytes(fig))


def _residual_plot(result, f: DatasetFit) -> Plot:
    chans = list(f.residual)
    sig = sigma_to_file_units(result.sigma)
    fig = new_figure(10.0, 1.0 + 2.4 * len(chans))
    axes = np.atleast_1d(fig.subplots(len(chans), 1, sharex=True, squeeze=False)[:, 0])
    if f.kind == "steady":
        curve = f.dataset
        xname = steady_axis(curve)[0] if curve is not None and hasattr(curve, "speed") else "row"
        if xname == "row":
            x, xlabel = np.arange(f.rows), "operating point (row)"
        else:
            v = next(v for v in _STEADY_VARS if v[0] == xname)
            x, xlabel = np.asarray(getattr(curve, xname)) * v[2], v[3]
        style = dict(marker="o", ls="none", ms=5)
    else:
        t = np.asarray(f.dataset.t) if f.dataset is not None else np.arange(f.rows)
        scale, tunit = _time_axis(t)
        x, xlabel = t * scale, f"time [{tunit}]"
        style = dict(marker=".", ls="-", ms=2, lw=0.4)
    for ax, c in zip(axes, chans):
        unit = CHANNEL_UNITS[c]
        r = f.residual[c] / unit
        s = sig[c]
        lo, hi = float(np.min(x)), float(np.max(x))
        ax.axhspan(-2 * s, 2 * s, color="C2", alpha=0.15, label=f"+-2 sigma ({2 * s:.3g} {CHANNEL_UNIT_LABELS[c]})")
        ax.axhline(0.0, color="k", lw=0.8)
        ax.plot(x, r, color="C0", label="fitted - measured", **style)
        outside = float(np.mean(np.abs(r) > 2 * s)) * 100 if r.size else 0.0
        rms = float(np.sqrt(np.mean(r ** 2))) if r.size else math.nan
        ax.set_title(f"{CHANNEL_NAMES[c]}: RMS {rms:.3g} {CHANNEL_UNIT_LABELS[c]} = {rms / s:.2f} sigma; "
                     f"{outside:.1f} % of points outside +-2 sigma (about 5 % expected for white noise)",
                     fontsize=9)
        ax.set_ylabel(f"residual {CHANNEL_SYMBOLS[c]} [{CHANNEL_UNIT_LABELS[c]}]")
        ax.legend(loc="upper right", fontsize=8, framealpha=0.9)
        if hi > lo:
            ax.set_xlim(lo - 0.02 * (hi - lo), hi + 0.02 * (hi - lo))
        style_axes(ax)
    axes[-1].set_xlabel(xlabel)
    fig.suptitle(f"{f.name}: residuals (fitted - measured)", fontsize=11)
    cap = (f"Residuals of {f.name} with the +-2 sigma band of the channel's noise level; a fit that "
           "explains the data leaves residuals without structure inside the band.")
    return Plot(f"residuals_{f.slug}.png", f"{f.name}: residuals", cap, f.index, png_bytes(fig))


def _cost_plot(result, iteration_log=None) -> Plot:
    best = _best_index(result)
    runs = _segments(result.history)
    fig = new_figure(9.0, 6.4)
    ax, axg = fig.subplots(2, 1, sharex=True)
    # other starts (from the CLI's iteration log), each from iteration 1
    if iteration_log and len(result.starts) > 1:
        per_start: dict[int, list[IterationInfo]] = {}
        for k, info in iteration_log:
            if k != best:
                per_start.setdefault(k, []).append(info)
        for k, infos in sorted(per_start.items()):
            first = _segments(infos)[0]
            it = np.array([i.iteration for i in first])
            ax.semilogy(it, [max(i.cost, 1e-300) for i in first], color="0.7", lw=0.9, marker=".", ms=3,
                        label="other starts" if k == min(per_start) else None)
            axg.semilogy(it, [max(i.grad_norm, 1e-300) for i in first], color="0.7", lw=0.9)
    offset = 0
    for j, run in enumerate(runs):
        it = offset + np.array([i.iteration for i in run])
        cost = np.array([i.cost for i in run])
        grad = np.array([i.grad_norm for i in run])
        acc = np.array([i.accepted for i in run], dtype=bool)
        label = (f"start {best + 1} (best)" if len(result.starts) > 1 else "fit") if j == 0 else \
            (f"after noise re-estimate {j}" if j < len(runs) else None)
        mk = dict(marker="o", ms=3.5) if len(result.history) <= 80 else {}
        line, = ax.semilogy(it, np.maximum(cost, 1e-300), lw=1.5, label=label, **mk)
        ax.semilogy(it[~acc], np.maximum(cost[~acc], 1e-300), ls="none", marker="x", color="k", ms=7)
        axg.semilogy(it, np.maximum(grad, 1e-300), lw=1.2, color=line.get_color(), **mk)
        if j > 0:
            for a in (ax, axg):
                a.axvline(offset + 0.5, color="0.5", ls=":", lw=1.0)
        offset = int(it[-1]) if len(it) else offset
    if any(not i.accepted for i in result.history):
        ax.plot([], [], ls="none", marker="x", color="k", label="rejected step (LM)")
    ax.set_ylabel("cost 0.5 sum(r/sigma)^2")
    axg.set_ylabel("gradient norm (max |J^T r|)")
    axg.set_xlabel("iteration (cumulative; dotted lines: noise levels re-estimated, cost rescaled)")
    from matplotlib.ticker import MaxNLocator

    for a in (ax, axg):
        style_axes(a)
        a.xaxis.set_major_locator(MaxNLocator(integer=True))
    if ax.get_legend_handles_labels()[0]:
        ax.legend(loc="best", fontsize=8, framealpha=0.9)
    status = "converged" if result.converged else "NOT converged"
    fig.suptitle(f"cost history ({result.method}, {status}: {result.message})", fontsize=11)
    cap = ("Cost (log scale) and gradient norm against iteration. The cost is the noise-weighted sum "
           "of squares; when the noise levels are re-estimated the weights change, so the cost jumps "
           "between runs.")
    return Plot("cost_history.png", "cost history", cap, None, png_bytes(fig))


def make_plots(result, *, iteration_log: Sequence[tuple[int, IterationInfo]] | None = None) -> list[Plot]:
    """Every figure of the report as PNG bytes.

    Args:
      result: a `identification.fitting.FitResult`.
      iteration_log: the (start index, info) pairs of ``fit``'s ``on_iteration`` callback, to
        draw the other starts of a multi-start in the cost history (optional).
    """
    plots = []
    for f in dataset_fits(result):
        if f.kind == "steady":
            plots.append(_steady_plot(result, f))
        else:
            plots.append(_trace_plot(result, f))
        plots.append(_residual_plot(result, f))
    if result.history:
        plots.append(_cost_plot(result, iteration_log))
    return plots


# --------------------------------------------------------------------------------------
# report.md
# --------------------------------------------------------------------------------------
def _relative(se, value) -> str:
    se, value = json_number(se), json_number(value)
    if se is None:
        return "undetermined"
    if not value:
        return "n/a"
    return f"{100 * se / abs(value):.2g} %"


def _meaning(name: str) -> str:
    """A parameter's meaning from its doc, without the name and the source."""
    text = str(param_info(name)["doc"])
    text = re.sub(r"^`[^`]*`:\s*", "", text)
    text = text.split(";")[0].strip()
    for _ in range(3):
        text = re.sub(r",\s*(seed|MODEL\.md)\b[^,;]*$", "", text).strip()
    return text


def _fixed_row(name: str, e: dict) -> list[str]:
    changed = e["value"] != e["default"]
    status = "fixed (--fix)" if "--fix" in str(e.get("source")) else "fixed (default)"
    value = fmt(e["value"], 6) + (" **(changed)**" if changed else "")
    return [f"`{name}`", value, e["unit"], status, fmt(e["default"], 6), _meaning(name)]


def markdown_report(result, doc: dict, plots: Sequence[Plot] = ()) -> str:
    """The report for a bench engineer (Markdown), from a result and its `params_document`."""
    unc = result.uncertainty
    free = list(unc.names)
    P = doc["parameters"]
    out: list[str] = []
    add = out.append
    add("# Parameter identification report")
    add("")
    add(f"Generated by `ieha fit` on {doc['created']}." + (
        f" Command: `{' '.join(doc['command'])}`" if doc.get("command") else ""))
    add("")
    add(f"- **Files**: {len(doc['datasets'])} ("
        + ", ".join(f"`{d['path']}` ({d['kind'].replace('_', '-')}, {d['rows']} rows)" for d in doc["datasets"]) + ")")
    add(f"- **Method**: {METHOD_NAMES.get(result.method, result.method)}; simulation step dt = {result.dt:g} s "
        "(transients only).")
    add(f"- **Free parameters**: {', '.join(free)}.")
    if result.converged:
        add(f"- **Result**: converged ({result.message}) after {result.iterations} iterations; "
            f"final cost {result.cost:.6g}.")
    else:
        add("")
        add(f"> **WARNING: the fit did NOT converge** ({result.status}: {result.message}). The values below "
            "are the best point found, not an optimum, and their error bars are not reliable. Run again "
            "with more data, fewer free parameters, or another start (`--starts`).")
    if doc["warnings"] and result.converged:
        add(f"- **Identifiability**: {len(doc['warnings'])} warning(s), see [Identifiability](#identifiability).")
    add("")

    # ---- parameters --------------------------------------------------------------
    add("## Fitted parameters")
    add("")
    add("Values in SI units. The 95 % interval is computed in the fitted coordinate (log for positive "
        "parameters, logit for C_d) and mapped back, so it can be asymmetric and never leaves the "
        "parameter's domain.")
    add("")
    rows = []
    for n in free:
        e = P[n]
        lo, hi = (e["ci95"] or [None, None])
        rows.append([f"`{n}`", fmt(e["value"], 6), fmt(e["stderr"], 3), _relative(e["stderr"], e["value"]),
                     f"[{fmt(lo)}, {fmt(hi) if hi is not None else 'inf'}]", e["unit"], "free (fitted)",
                     fmt(e["default"], 4)])
    add(md_table(["parameter", "value", "std. error", "rel. error", "95 % interval", "unit", "status",
                   "default"], rows))
    add("")
    fixed_unknowns = [n for n in UNKNOWN_PARAMS if n not in free]
    if fixed_unknowns:
        add("### Unknown parameters that were not fitted")
        add("")
        add("These loss parameters of MODEL.md section 4 kept the values below (the default of a typical "
            "prototype, or the value given with `--fix`); the fitted values above are conditional on them.")
        add("")
        add(md_table(["parameter", "value", "unit", "status", "default", "meaning"],
                      [_fixed_row(n, P[n]) for n in fixed_unknowns]))
        add("")
    known = [n for n in PARAM_NAMES if n not in free and n not in UNKNOWN_PARAMS]
    changed = [n for n in known if P[n]["value"] != P[n]["default"]]
    add("### Known parameters")
    add("")
    add("Held at MODEL.md section 4 (seed Table 1 and stated assumptions) unless given with `--fix` "
        "(or freed with `--free`). "
        + (f"Changed from the default: {', '.join(f'`{n}`' for n in changed)}." if changed
           else "All at their defaults."))
    add("")
    add("<details><summary>Table of the known parameters</summary>")
    add("")
    add(md_table(["parameter", "value", "unit", "status", "default", "meaning"],
                  [_fixed_row(n, P[n]) for n in known]))
    add("")
    add("</details>")
    add("")
    if result.notes:
        add("**Notes**:")
        add("")
        for note in result.notes:
            add(f"- {note}")
        add("")

    # ---- noise ----------------------------------------------------------------
    add("## Noise levels")
    add("")
    add("One noise level (standard deviation) per measured channel, shared by all files. An *estimated* "
        "level is the maximum-likelihood value from the residuals (RSS / degrees of freedom), "
        "alternated with the fit until it settles.")
    add("")
    rows = [[c, CHANNEL_NAMES[c], fmt(doc["sigma"][c], 4), doc["sigma_units"][c], doc["sigma_source"][c],
             str(doc["samples_per_channel"].get(c, ""))] for c in doc["sigma"]]
    add(md_table(["channel", "quantity", "sigma", "unit", "source", "samples"], rows))
    add("")

    # ---- fit quality ----------------------------------------------------------
    add("## Fit quality")
    add("")
    add("RMS residual (fitted - measured) per file and channel, against the channel's noise level. "
        "RMS/sigma near 1 means the model explains the file down to the noise; well above 1 means a "
        "misfit in that file (a missing effect, a wrong fixed parameter, a bad sensor), or that this "
        "file's noise differs from the others'. A mean residual far from 0 is a bias.")
    add("")
    rows = [[f"`{Path(q['file']).name}`", q["channel"], str(q["samples"]), fmt(q["rms_residual"], 3),
             fmt(q["mean_residual"], 2), fmt(q["max_abs_residual"], 3), fmt(q["sigma"], 3), q["unit"],
             fmt(q["rms_over_sigma"], 3)] for q in doc["fit_quality"]]
    add(md_table(["file", "channel", "samples", "RMS residual", "mean residual", "max abs residual", "sigma",
                   "unit", "RMS / sigma"], rows))
    add("")
    bad = [q for q in doc["fit_quality"] if (q["rms_over_sigma"] or 0) > 1.5]
    if bad:
        add("**Attention**: " + "; ".join(
            f"`{Path(q['file']).name}` {q['channel']} fits at {q['rms_over_sigma']:.2g} sigma" for q in bad)
            + ". These residuals are larger than the noise: look at the residual plots.")
        add("")

    # ---- convergence ----------------------------------------------------------
    add("## Convergence")
    add("")
    rows = [
        ["status", f"{'converged' if result.converged else 'NOT converged (' + result.status + ')'}: "
                   f"{result.message}"],
        ["iterations", f"{result.iterations} (all starts) + {doc['iterations_refit']} in the re-fits after "
                       "re-estimating the noise levels"],
        ["final cost", f"{result.cost:.6g} (0.5 sum(r/sigma)^2 over {sum(doc['samples_per_channel'].values())} "
                       "residuals; about half the number of residuals when the noise levels fit)"],
        ["simulations / Jacobians", f"{result.n_simulations} / {result.n_jacobians}"],
        ["compile time", f"{result.compile_s:.1f} s"],
        ["fit time", f"{result.fit_s:.1f} s"],
    ]
    add(md_table(["", ""], rows))
    add("")
    if len(result.starts) > 1:
        best = _best_index(result)
        add(f"### Starts ({len(result.starts)})")
        add("")
        add("The first start is at the default values, the others drawn at random (log-uniformly) inside "
            "the plausible ranges; the best final cost is kept. Final costs are with the noise levels "
            "of the start phase (before re-estimation).")
        add("")
        rows = []
        for s in result.starts:
            rows.append([f"{s.index + 1}" + (" (best)" if s.index == best else ""),
                         ", ".join(f"{k}={v:.3g}" for k, v in s.start.items()),
                         fmt(s.cost, 6), s.status, str(s.iterations),
                         ", ".join(f"{k}={v:.4g}" for k, v in s.values.items())])
        add(md_table(["start", "start values", "final cost", "status", "iterations", "final values"], rows))
        add("")
        costs = np.array([s.cost for s in result.starts], dtype=float)
        finite = costs[np.isfinite(costs)]
        if finite.size > 1:
            near = int(np.sum(finite <= finite.min() * (1 + 1e-6) + 1e-9))
            add(f"{near} of {len(result.starts)} starts reached the best cost (within 1e-6 relative)"
                + ("; the optimum looks unique." if near == len(result.starts) else
                   "; the others stopped elsewhere (local minima or slow convergence)."))
            add("")
    for p in plots:
        if p.filename == "cost_history.png":
            add(f"![{p.title}]({p.filename})")
            add("")
            add(f"*{p.caption}*")
            add("")

    # ---- identifiability -------------------------------------------------------
    add("## Identifiability")
    add("")
    s = np.asarray(unc.singular_values, dtype=float)
    add("Singular values of the Jacobian of the noise-weighted residuals with respect to the fitted "
        "coordinates (log of positive parameters, logit of C_d). Along a direction with singular "
        "value s the standard error is 1/s in those coordinates (1/s = 0.1 is about +-10 %). A "
        f"direction below {SINGULAR_RATIO:g} x the largest is treated as undetermined; a parameter "
        f"known to worse than +-{100 * WEAK_RELATIVE_SE:.0f} % is flagged.")
    add("")
    if s.size:
        V = np.asarray(unc.singular_vectors, dtype=float)
        rows = []
        for k in range(s.size):
            comp = ", ".join(f"{free[i]} ({V[i, k]:+.2f})" for i in np.argsort(-np.abs(V[:, k]))
                             if abs(V[i, k]) > 0.1)
            rows.append([str(k + 1), fmt(s[k], 4), fmt(s[k] / s[0], 3) if s[0] > 0 else "n/a",
                         fmt(1.0 / s[k], 3) if s[k] > 0 else "inf", comp])
        add(md_table(["direction", "singular value", "relative", "std. error along it", "made of"], rows))
        add("")
        cond = s[0] / s[-1] if s[-1] > 0 else math.inf
        add(f"Condition number {fmt(cond, 3)}.")
        add("")
    if unc.warnings:
        add("**Warnings**:")
        add("")
        for w in unc.warnings:
            add(f"- {w}")
        add("")
        add("A parameter the data cannot determine keeps a value that the data do not support: fix it to "
            "a known value (`--fix name=value`) or add a measurement that excites it (friction needs "
            "motion of the payload: a transient trace; steady flow curves inform only K_leak and omega_c).")
    else:
        add(f"All free parameters are determined by the data (relative standard errors below "
            f"{100 * WEAK_RELATIVE_SE:.0f} %, no undetermined direction).")
    add("")

    # ---- correlation -----------------------------------------------------------
    add("## Correlation of the free parameters")
    add("")
    C = np.asarray(unc.correlation, dtype=float)
    if len(free) > 1:
        rows = [[f"`{n}`"] + [(fmt(C[i, j], 2) if np.isfinite(C[i, j]) else "n/a") for j in range(len(free))]
                for i, n in enumerate(free)]
        add(md_table(["", *[f"`{n}`" for n in free]], rows))
        add("")
        strong = [(free[i], free[j], C[i, j]) for i in range(len(free)) for j in range(i + 1, len(free))
                  if np.isfinite(C[i, j]) and abs(C[i, j]) > 0.9]
        if strong:
            add("Strongly correlated pairs (|r| > 0.9): " + "; ".join(f"{a} and {b} ({r:+.3f})" for a, b, r in strong)
                + ". The data determine a combination of these better than each one alone; their "
                  "individual error bars are wide for that reason.")
        else:
            add("No pair is strongly correlated (all |r| <= 0.9).")
    else:
        add("One free parameter: no correlation.")
    add("")

    # ---- plots per file ----------------------------------------------------------
    add("## Measured against fitted, per file")
    add("")
    for d in doc["datasets"]:
        idx = doc["datasets"].index(d)
        add(f"### `{d['path']}`")
        add("")
        add(f"{d['kind'].replace('_', '-')}, {d['rows']} rows, channels {', '.join(d['channels'])}.")
        add("")
        for p in plots:
            if p.dataset == idx:
                add(f"![{p.title}]({p.filename})")
                add("")
                add(f"*{p.caption}*")
                add("")
    add("## Files")
    add("")
    add("- `params.json`: every parameter (SI), error bars, correlation, covariance of the fitted "
        "coordinates (for `ieha tune --robust`), noise levels, datasets and diagnostics.")
    for p in plots:
        add(f"- `{p.filename}`: {p.title}")
    add("")
    return "\n".join(out)


# --------------------------------------------------------------------------------------
# Writing
# --------------------------------------------------------------------------------------
@dataclasses.dataclass
class WrittenFiles:
    params_json: Path
    report_md: Path | None
    plots: list[Path]


def write_params(result, out_dir: str | os.PathLike, *, fixed=None, command=None) -> tuple[Path, dict]:
    """Write ``out_dir/params.json`` atomically; returns its path and the document."""
    doc = params_document(result, fixed=fixed, command=command)
    path = Path(out_dir) / "params.json"
    write_json_atomic(path, doc)
    return path, doc


def write_report(result, out_dir: str | os.PathLike, doc: dict, *,
                 iteration_log: Sequence[tuple[int, IterationInfo]] | None = None) -> tuple[Path, list[Path]]:
    """Write the PNG plots and ``report.md`` (each atomically); returns their paths."""
    out_dir = Path(out_dir)
    plots = make_plots(result, iteration_log=iteration_log)
    paths = []
    for p in plots:
        path = out_dir / p.filename
        write_bytes_atomic(path, p.png)
        paths.append(path)
    md = out_dir / "report.md"
    write_text_atomic(md, markdown_report(result, doc, plots))
    return md, paths


def write_outputs(result, out_dir: str | os.PathLike, *, fixed=None, command=None,
                  iteration_log=None) -> WrittenFiles:
    """``params.json`` first (the result), then the plots and ``report.md``."""
    pj, doc = write_params(result, out_dir, fixed=fixed, command=command)
    md, plots = write_report(result, out_dir, doc, iteration_log=iteration_log)
    return WrittenFiles(pj, md, plots)


__all__ = ["FORMAT", "Plot", "WrittenFiles", "dataset_fits", "make_plots", "markdown_report",
           "params_document", "steady_axis", "write_outputs", "write_params",
           "write_report"]
