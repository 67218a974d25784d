"""What ``ieha simulate`` writes (issue 2, item 5): the output columns in file units
(MODEL.md section 5), the CSV text and the figure.

The columns, at the input's sample times::

    time_s, x_mm, e_mm, y_mm, p_bar, flow_lpm, v_mm_s, a_m_s2, jerk_m_s3

``x_mm`` is the spool position X (the PI output in closed loop), ``e_mm`` the barrel
eccentricity E, ``y_mm`` the payload position Y, ``p_bar`` the load pressure P_v,
``flow_lpm`` the delivered flow Q, and ``v_mm_s``, ``a_m_s2``, ``jerk_m_s3`` the payload's
velocity, acceleration and jerk from the vector field (MODEL.md section 3).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..data.csv_files import Trace
from ..data.gaps import present
from .common import new_figure, png_bytes, style_axes, time_axis

OUTPUT_COLUMNS: tuple[str, ...] = ("time_s", "x_mm", "e_mm", "y_mm", "p_bar", "flow_lpm", "v_mm_s",
                                   "a_m_s2", "jerk_m_s3")
"""Columns of the output file, in order."""


def output_columns(traj) -> dict[str, np.ndarray]:
    """The output channels in file units (MODEL.md section 5), without time."""
    s = traj.state
    return {
        "x_mm": np.asarray(traj.X) * 1e3,
        "e_mm": np.asarray(s.E) * 1e3,
        "y_mm": np.asarray(s.Y) * 1e3,
        "p_bar": np.asarray(s.P_v) / 1e5,
        "flow_lpm": np.asarray(traj.Q) * 60000.0,
        "v_mm_s": np.asarray(traj.velocity) * 1e3,
        "a_m_s2": np.asarray(traj.acceleration),
        "jerk_m_s3": np.asarray(traj.jerk),
    }


def csv_text(t: np.ndarray, columns: dict[str, np.ndarray]) -> str:
    """CSV text: the input's times exactly (shortest round-trip repr), channels to 12 digits;
    columns beyond `OUTPUT_COLUMNS` (a band's ``y_mm_lo95`` ...) after them, in their order."""
    names = OUTPUT_COLUMNS[1:] + tuple(c for c in columns if c not in OUTPUT_COLUMNS)
    data = np.column_stack([columns[c] for c in names])
    lines = [",".join(("time_s",) + names)]
    for ti, row in zip(t.tolist(), data.tolist()):
        lines.append(repr(ti) + "," + ",".join(format(v, ".12g") for v in row))
    return "\n".join(lines) + "\n"


def figure_png(trace: Trace, columns: dict[str, np.ndarray], *, input_path: Path, dt: float,
               params_name: str | None, band: dict[str, np.ndarray] | None = None) -> bytes:
    """PNG of the main channels vs time: X and E, Y, P_v, Q, jerk; measured columns of the
    input (if any) drawn beside the simulation, at their samples present (a channel with
    missing samples, issue 38, is drawn through those)."""
    scale, unit = time_axis(trace.t)
    t = np.asarray(trace.t) * scale
    measured = {c: (t[present(v)], np.asarray(v)[present(v)]) for c, v in trace.measured.items()}
    meas_style = dict(color="0.55", lw=0.8, alpha=0.9, zorder=1)

    fig = new_figure(10, 11.5)
    axes = fig.subplots(5, 1, sharex=True)
    for ax, c, color in ((axes[0], "e_mm", "C1"), (axes[1], "y_mm", "C2"), (axes[2], "p_bar", "C3")):
        if band and f"{c}_lo95" in band:
            ax.fill_between(t, band[f"{c}_lo95"], band[f"{c}_hi95"], color=color, alpha=0.25, lw=0,
                            label=f"{c} 95 % band", zorder=0)

    ax = axes[0]
    x_label = "X (PI output)" if trace.closed_loop else "X (spool, input)"
    ax.plot(t, columns["x_mm"], color="C0", lw=1.3, label=x_label, zorder=3)
    ax.plot(t, columns["e_mm"], color="C1", lw=1.3, label="E (barrel, simulated)", zorder=2)
    if "e_mm" in measured:
        ax.plot(measured["e_mm"][0], measured["e_mm"][1] * 1e3, label="E measured (input file)", **meas_style)
    ax.set_ylabel("valve X, E [mm]")

    ax = axes[1]
    if trace.closed_loop:
        ax.plot(t, np.asarray(trace.Y_ref) * 1e3, color="k", lw=1.0, ls="--", label="Y_ref (input)", zorder=2)
    ax.plot(t, columns["y_mm"], color="C2", lw=1.4, label="Y simulated", zorder=3)
    if "y_mm" in measured:
        ax.plot(measured["y_mm"][0], measured["y_mm"][1] * 1e3, label="Y measured (input file)", **meas_style)
    ax.set_ylabel("payload Y [mm]")

    ax = axes[2]
    ax.plot(t, columns["p_bar"], color="C3", lw=1.3, label="P_v simulated", zorder=3)
    if "p_bar" in measured:
        ax.plot(measured["p_bar"][0], measured["p_bar"][1] / 1e5, label="P_v measured (input file)", **meas_style)
    ax.set_ylabel("load pressure P_v [bar]")

    ax = axes[3]
    ax.plot(t, columns["flow_lpm"], color="C4", lw=1.3, label="Q delivered (simulated)")
    ax.set_ylabel("flow Q [L/min]")

    ax = axes[4]
    ax.plot(t, columns["jerk_m_s3"], color="C5", lw=1.0, label="jerk Y''' (simulated)")
    ax.set_ylabel("jerk [m/s$^3$]")
    ax.set_xlabel(f"time [{unit}]")
    ax.set_xlim(t[0], t[-1])

    for ax in axes:
        style_axes(ax)
        ax.legend(loc="best", fontsize=8, framealpha=0.85)
        ax.ticklabel_format(axis="y", style="sci", scilimits=(-3, 4), useMathText=True)

    kind = "closed-loop trace" if trace.closed_loop else "transient trace (open loop)"
    params_text = f"parameters from {params_name}" if params_name else "MODEL.md default parameters"
    fig.suptitle(f"ieha simulate: {input_path.name}, {kind}\n{params_text}, dt = {dt:g} s, "
                 f"{trace.n_samples} samples", fontsize=11)
    return png_bytes(fig)
