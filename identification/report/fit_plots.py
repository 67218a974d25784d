"""The figures of a fit's report (issue 3, item 5), as PNG bytes (matplotlib's Agg canvas
on a bare Figure, no pyplot state; `identification.report.common`).

* per steady flow curve, flow against its varying operating variable (speed, pressure or
  eccentricity), measured against fitted and against the seed's lossless eq. 1 (like the
  seed's Figs. 9 and 10);
* per trace, each measured channel against the fitted simulation, with the inputs in a
  panel (a fitted sensor offset is in the fitted curve and named in the legend and title);
* per file, the residuals with +-2 sigma bands, the robust loss's down-weighted samples marked;
* the cost history.
"""

from __future__ import annotations

import math
from typing import Sequence

import jax
import numpy as np

from ieha_jax import UNKNOWN_PARAMS, Params, delivered_flow, param_info

from ..data.csv_files import CHANNEL_SYMBOLS, CHANNEL_UNIT_LABELS, CHANNEL_UNITS
from ..fit.objective import sigma_to_file_units
from ..fit.optimize import IterationInfo
from ..fit.residual_model import DOWN_WEIGHTED
from .common import (Plot, axes_pixel_columns, display_envelope, fixed_figure, plain_log_labels, png_bytes,
                     style_axes, time_axis)
from .fit_document import CHANNEL_NAMES, DatasetFit, best_start_index, dataset_fits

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


_delivered_flow = jax.jit(delivered_flow)

_BINS_PER_PIXEL = 2
"""Display-envelope bins per pixel column of a trace's axes (`common.display_envelope`): the
bins do not fall on the pixel boundaries, so two per pixel keep every column's extent."""


def _model_flow(E, P_v, omega, params: Params) -> np.ndarray:
    """`ieha_jax.delivered_flow` (MODEL.md section 3) of numpy inputs [m^3/s], as one compiled
    call: run op by op, its few array operations on a mix of numpy and JAX values compiled
    nine programs in a fresh process, 0.4 s of data/'s report (issue 15). Every parameter as
    a float64 array, so that the fitted and the lossless parameters share one program."""
    leaves = jax.tree_util.tree_map(lambda v: np.asarray(v, dtype=np.float64), params)
    return np.asarray(_delivered_flow(np.asarray(E, dtype=np.float64), np.asarray(P_v, dtype=np.float64),
                                      np.asarray(omega, dtype=np.float64), leaves))


def _lossless(params: Params) -> Params:
    """The seed's lossless model (MODEL.md section 4, "seed ideal") with this fit's known values:
    its delivered flow is the seed's eq. 1, 2 N_p S_p n E."""
    return params.replace(**{n: param_info(n)["ideal"] for n in UNKNOWN_PARAMS})


def steady_plot(result, f: DatasetFit) -> Plot:
    """A steady flow curve: measured flow (+-2 sigma bars) against its operating variable
    (`steady_axis`), the fitted model (MODEL.md section 3) and the seed's lossless eq. 1."""
    curve = f.dataset
    sig = sigma_to_file_units(result.sigma)["flow_lpm"]
    to_lpm = 60000.0
    meas = f.measured["flow_lpm"] * to_lpm
    fitted = f.fitted["flow_lpm"] * to_lpm
    fig = fixed_figure(8.0, 5.2, top=0.95)  # a two-line suptitle
    ax = fig.subplots()
    have = curve is not None and all(hasattr(curve, a) for a, *_ in _STEADY_VARS)
    xname, only = steady_axis(curve) if have else ("row", False)
    ideal_params = _lossless(result.params)
    if xname == "row":
        x = np.arange(f.rows)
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
        qf = _model_flow(args["eccentricity"], args["pressure"], args["speed"], result.params) * to_lpm
        qf = qf + f.offsets.get("flow_lpm", 0.0)  # the fitted curve as the sensor reads it
        qi = _model_flow(args["eccentricity"], args["pressure"], args["speed"], ideal_params) * to_lpm
        ax.plot(xg, qi, color="0.35", ls="--", lw=1.3, label="seed ideal model (eq. 1, lossless)")
        ax.plot(xg, qf, color="C0", lw=1.8, label=_fitted_label(f, "flow_lpm"))
    else:
        order = np.argsort(x, kind="stable")
        if have:
            qi = _model_flow(E, P, w, ideal_params) * to_lpm
            ax.plot(x[order], qi[order], color="0.35", ls="--", marker="s", ms=4, mfc="none", lw=1.0,
                    label="seed ideal model (eq. 1, lossless)")
        at = np.argsort(f.at_samples("flow_lpm", x), kind="stable")  # the points with a flow sample
        ax.plot(f.at_samples("flow_lpm", x)[at], fitted[at], color="C0", marker="D", ms=4, lw=1.2,
                label=_fitted_label(f, "flow_lpm"))
    ax.errorbar(f.at_samples("flow_lpm", x), meas, yerr=2 * sig, fmt="o", color="C3", ms=5, capsize=2, lw=0.8, zorder=5,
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


def trace_plot(result, f: DatasetFit) -> Plot:
    """A transient or closed-loop trace: its inputs, then each measured channel against the
    simulation with the fitted parameters (MODEL.md section 5)."""
    tr = f.dataset
    t = np.asarray(tr.t) if tr is not None else np.arange(f.rows)
    scale, tunit = time_axis(t) if tr is not None else (1.0, "sample")
    ts = t * scale
    chans = list(f.measured)
    fig = fixed_figure(10.0, 2.3 + 2.3 * (len(chans) + 1), len(chans) + 1, right=0.9)  # twin axis
    axes = np.atleast_1d(fig.subplots(len(chans) + 1, 1, sharex=True))
    bins = _BINS_PER_PIXEL * axes_pixel_columns(axes[0])

    def dense(y, channel=None):  # the series as drawn: its display envelope (a long recording, issue 15)
        return display_envelope(ts if channel is None else f.at_samples(channel, ts), y, bins)

    ax = axes[0]
    if tr is not None:
        if getattr(tr, "closed_loop", False):
            ax.plot(*dense(np.asarray(tr.Y_ref) * 1e3), color="C0", lw=1.3, label="Y_ref (input) [mm]")
            ax.set_ylabel("Y_ref [mm]")
        else:
            ax.plot(*dense(np.asarray(tr.X) * 1e3), color="C0", lw=1.3, label="X spool (input) [mm]")
            ax.set_ylabel("spool X [mm]")
        ax2 = ax.twinx()
        ax2.plot(*dense(np.asarray(tr.F_c)), color="C1", lw=1.2, ls="--", label="F_c load force (input) [N]")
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
        # A channel with missing samples is drawn at its samples present (issue 38).
        ax.plot(*dense(f.measured[c] / unit, c), color="0.72", lw=2.2, label="measured" + _gap_note(f, c))
        ax.plot(*dense(f.fitted[c] / unit, c), color=colours[c], lw=1.0, label=_fitted_label(f, c))
        ax.set_ylabel(f"{CHANNEL_SYMBOLS[c]} [{CHANNEL_UNIT_LABELS[c]}]")
        rms = float(np.sqrt(np.mean((f.residual[c] / unit) ** 2)))
        ax.set_title(f"{CHANNEL_NAMES[c]}: RMS residual {rms:.3g} {CHANNEL_UNIT_LABELS[c]} "
                     f"(sigma {sig[c]:.3g}){_offset_note(f, c)}", fontsize=9)
        ax.legend(loc="best", fontsize=8, framealpha=0.9)
        style_axes(ax)
    axes[-1].set_xlabel(f"time [{tunit}]")
    axes[-1].set_xlim(ts[0], ts[-1])
    kind = "closed-loop trace" if f.kind == "closed_loop" else "transient trace"
    fig.suptitle(f"{f.name} ({kind}): measured vs fitted", fontsize=11)
    cap = (f"{f.name}: the inputs (top) and each measured channel against the simulation with the "
           "fitted parameters, started at rest at the first sample (MODEL.md section 5).")
    return Plot(f"fit_{f.slug}.png", f"{f.name}: measured vs fitted", cap, f.index, png_bytes(fig))


def residual_plot(result, f: DatasetFit) -> Plot:
    """One file's residuals (fitted - measured) per channel, with the +-2 sigma band."""
    chans = list(f.residual)
    sig = sigma_to_file_units(result.sigma)
    fig = fixed_figure(10.0, 1.0 + 2.4 * len(chans), len(chans), top=0.95)  # two-line titles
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
        scale, tunit = time_axis(t)
        x, xlabel = t * scale, f"time [{tunit}]"
        style = dict(marker=".", ls="-", ms=2, lw=0.4)
    # A trace's residuals as drawn: their display envelope (every spike stays; issue 15). The
    # down-weighted samples are marked from the full series.
    bins = _BINS_PER_PIXEL * axes_pixel_columns(axes[0]) if f.kind != "steady" else None
    for ax, c in zip(axes, chans):
        unit = CHANNEL_UNITS[c]
        r = f.residual[c] / unit
        s = sig[c]
        lo, hi = float(np.min(x)), float(np.max(x))
        xc = f.at_samples(c, x)  # the channel's samples present (issue 38)
        ax.axhspan(-2 * s, 2 * s, color="C2", alpha=0.15, label=f"+-2 sigma ({2 * s:.3g} {CHANNEL_UNIT_LABELS[c]})")
        ax.axhline(0.0, color="k", lw=0.8)
        ax.plot(*(display_envelope(xc, r, bins) if bins else (xc, r)), color="C0", label="fitted - measured",
                **style)
        down = _mark_down_weighted(ax, f, c, xc, r)
        outside = float(np.mean(np.abs(r) > 2 * s)) * 100 if r.size else 0.0
        rms = float(np.sqrt(np.mean(r ** 2))) if r.size else math.nan
        ax.set_title(f"{CHANNEL_NAMES[c]}: RMS {rms:.3g} {CHANNEL_UNIT_LABELS[c]} = {rms / s:.2f} sigma; "
                     f"{outside:.1f} % of points outside +-2 sigma (about 5 % expected for white noise){down}",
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


def _fitted_label(f: DatasetFit, channel: str) -> str:
    """The fitted curve's legend entry, with the channel's fitted sensor offset if any."""
    if channel not in f.offsets:
        return "fitted model"
    return f"fitted model + sensor offset {f.offsets[channel]:+.3g} {CHANNEL_UNIT_LABELS[channel]}"


def _gap_note(f: DatasetFit, channel: str) -> str:
    """The legend's note of a channel with missing samples ("" without)."""
    if channel not in f.present:
        return ""
    return f" ({f.measured[channel].size} of {f.rows} samples)"


def _offset_note(f: DatasetFit, channel: str) -> str:
    """The title's note of a fitted sensor offset ("" without one)."""
    if channel not in f.offsets:
        return ""
    return f"\nfitted sensor offset {f.offsets[channel]:+.3g} {CHANNEL_UNIT_LABELS[channel]} (measured = true + offset)"


def _mark_down_weighted(ax, f: DatasetFit, channel: str, x: np.ndarray, r: np.ndarray) -> str:
    """Draw the robust loss's down-weighted samples on a residual axis (a distinct marker);
    returns the title's note of their count ("" for an l2 fit)."""
    if channel not in f.weights:
        return ""
    mask = f.down_weighted(channel)
    n = int(np.sum(mask))
    ax.plot(x[mask], r[mask], ls="none", marker="x", color="C3", ms=7, mew=1.5, zorder=6,
            label=f"down-weighted by the robust loss ({n})")
    return f"\n{n} sample{'' if n == 1 else 's'} down-weighted by the robust loss (weight < {DOWN_WEIGHTED:g}, marked x)"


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


def cost_history_plot(result, iteration_log=None) -> Plot:
    """Cost and gradient norm against iteration: the kept start and its re-fits after each
    noise re-estimate, the other starts (from ``iteration_log``) in grey."""
    best = best_start_index(result)
    runs = _segments(result.history)
    fig = fixed_figure(9.0, 6.4, 2, gap=0.3)  # no titles between the axes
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
        plain_log_labels(a.yaxis)
    if ax.get_legend_handles_labels()[0]:
        ax.legend(loc="best", fontsize=8, framealpha=0.9)
    status = "converged" if result.converged else f"NOT converged ({result.status})"
    fig.suptitle(f"cost history ({result.method}, {status}: {result.message})", fontsize=11)
    cap = ("Cost (log scale) and gradient norm against iteration. The cost is the noise-weighted sum "
           "of squares; when the noise levels are re-estimated the weights change, so the cost jumps "
           "between runs.")
    return Plot("cost_history.png", "cost history", cap, None, png_bytes(fig))


def make_plots(result, *, iteration_log: Sequence[tuple[int, IterationInfo]] | None = None) -> list[Plot]:
    """Every figure of the report as PNG bytes.

    Args:
      result: a `identification.fit.FitResult`.
      iteration_log: the (start index, info) pairs of ``fit``'s ``on_iteration`` callback, to
        draw the other starts of a multi-start in the cost history (optional).
    """
    plots = []
    for f in dataset_fits(result):
        if f.kind == "steady":
            plots.append(steady_plot(result, f))
        else:
            plots.append(trace_plot(result, f))
        plots.append(residual_plot(result, f))
    if result.history:
        plots.append(cost_history_plot(result, iteration_log))
    return plots

