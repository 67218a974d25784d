"""``ieha simulate INPUT.csv --out OUT.csv``: simulate a trace's inputs (issue 2, item 5).

Reads the input columns of a transient or closed-loop trace (MODEL.md section 5;
measured columns may be absent), simulates from MODEL.md's initial state (rest at
the first sample) and writes, at the input's sample times::

    time_s, x_mm, e_mm, y_mm, p_bar, flow_lpm, v_mm_s, a_m_s2, jerk_m_s3

``x_mm`` is the spool position X (the PI output in closed loop), ``e_mm`` the
barrel eccentricity E, ``y_mm`` the payload position Y, ``p_bar`` the load pressure
P_v, ``flow_lpm`` the delivered flow Q, and ``v_mm_s``, ``a_m_s2``, ``jerk_m_s3`` the
payload's velocity, acceleration and jerk from the vector field (MODEL.md section 3).

Exit codes (``identification.cli``): 0 success, 1 the simulation produced NaN or inf,
2 bad input (data file, parameter file, output path). Status lines go to stderr.
"""

from __future__ import annotations

import argparse
import functools
import io
import math
import os
import sys
import time
from pathlib import Path

import numpy as np

from ..data import DataError, Trace, load_trace
from ..params_io import ParamsFileError, read_params, write_bytes_atomic, write_text_atomic

PROG = "ieha simulate"

OUTPUT_COLUMNS: tuple[str, ...] = ("time_s", "x_mm", "e_mm", "y_mm", "p_bar", "flow_lpm", "v_mm_s",
                                   "a_m_s2", "jerk_m_s3")
"""Columns of the output file, in order."""

DEFAULT_DT = 1e-5
"""Default maximal integration step [s] (``ieha_jax.DEFAULT_DT``)."""


def _positive_seconds(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a time step in seconds, got {text!r}") from None
    if not math.isfinite(value) or value <= 0:
        raise argparse.ArgumentTypeError(f"the time step must be a positive number of seconds, got {text!r}")
    return value


def add_parser(subparsers) -> argparse.ArgumentParser:
    """Register ``ieha simulate`` on the sub-command parsers of ``identification.cli``."""
    p = subparsers.add_parser(
        "simulate",
        help="simulate a transient or closed-loop trace's inputs and write the trajectory",
        description=(
            "Simulate the IEHA for the inputs of a transient trace (time_s, x_mm, fc_N, speed_rpm) "
            "or a closed-loop trace (time_s, yref_mm, fc_N, speed_rpm), starting at rest at the "
            "first sample (MODEL.md section 5), and write "
            + ", ".join(OUTPUT_COLUMNS) + " at the input's sample times."),
        epilog="Exit codes: 0 success, 1 the simulation produced NaN/inf, 2 bad input.",
    )
    p.add_argument("input", metavar="INPUT.csv", help="transient or closed-loop trace (measured columns optional)")
    p.add_argument("--out", metavar="OUT.csv", required=True, help="output CSV file")
    p.add_argument("--params", metavar="params.json",
                   help="parameter overrides: a params.json of 'ieha fit' or a plain {\"name\": value} "
                        "object, SI values (default: MODEL.md's defaults)")
    p.add_argument("--dt", metavar="S", type=_positive_seconds, default=DEFAULT_DT,
                   help=f"maximal integration step in seconds (default {DEFAULT_DT:g})")
    p.add_argument("--plot", metavar="PNG", help="also write a figure of X and E, Y, P_v, flow and jerk vs time")
    p.add_argument("--overwrite", action="store_true", help="replace existing output files")
    return p


def _status(message: str) -> None:
    print(f"{PROG}: {message}", file=sys.stderr, flush=True)


def _fail(message: str, code: int) -> int:
    print(f"{PROG}: error: {message}", file=sys.stderr, flush=True)
    return code


def _check_output_path(path: Path, input_path: Path, *, overwrite: bool, what: str) -> str | None:
    """None when ``path`` may be written, else the reason it may not."""
    if path.exists() or path.is_symlink():
        try:
            same = input_path.exists() and os.path.samefile(path, input_path)
        except OSError:
            same = False
        if same:
            return f"{what} {path} is the input file; never overwriting an input"
        if path.is_dir():
            return f"{what} {path} is a directory; give a file name"
        if not overwrite:
            return f"{what} {path} exists; pass --overwrite to replace it"
    if path.parent.exists() and not path.parent.is_dir():
        return f"{what} {path}: {path.parent} is not a directory"
    return None


@functools.lru_cache(maxsize=8)
def _compiled_simulation(dt: float, n_substeps: int):
    """A jitted `simulate` for a step and sub-step count; cached so that repeated runs in one
    process (tests, notebooks) compile once per input shape."""
    import jax

    from ieha_jax import simulate

    return jax.jit(lambda inputs, params: simulate(inputs, params, dt=dt, n_substeps=n_substeps))


def run(args: argparse.Namespace) -> int:
    """Run ``ieha simulate``; returns the exit code."""
    from ieha_jax import substeps_for

    input_path = Path(args.input)
    out_path = Path(args.out)
    plot_path = Path(args.plot) if args.plot else None
    for path, what in ((out_path, "output"), (plot_path, "plot")):
        if path is None:
            continue
        problem = _check_output_path(path, input_path, overwrite=args.overwrite, what=what)
        if problem:
            return _fail(problem, 2)
    if plot_path is not None and plot_path.resolve() == out_path.resolve():
        return _fail(f"--plot and --out name the same file {out_path}", 2)

    try:
        trace = load_trace(input_path, require_measured=False)
    except DataError as exc:
        return _fail(str(exc), 2)
    try:
        params = read_params(args.params)
    except ParamsFileError as exc:
        return _fail(str(exc), 2)

    dt = float(args.dt)
    n_substeps = substeps_for(trace.t, dt)
    n_steps = (trace.n_samples - 1) * n_substeps
    kind = "closed-loop trace (X from the PI controller)" if trace.closed_loop else "transient trace (open loop)"
    _status(f"{input_path}: {kind}, {trace.n_samples} samples, "
            f"t = {trace.t[0]:.6g} .. {trace.t[-1]:.6g} s; parameters: "
            f"{args.params if args.params else 'MODEL.md defaults'}")
    intervals = np.diff(trace.t)
    if intervals.max() > 1.5 * np.median(intervals):
        _status(f"note: irregular sampling (largest interval {intervals.max():.3g} s, median "
                f"{np.median(intervals):.3g} s); every interval gets the {n_substeps} sub-steps of the largest")

    inputs = trace.inputs()
    sim = _compiled_simulation(dt, n_substeps)
    _status(f"compiling (dt = {dt:g} s, {n_substeps} sub-steps per sample interval) ...")
    started = time.perf_counter()
    compiled = sim.lower(inputs, params).compile()
    compiled_at = time.perf_counter()
    _status(f"compiled in {compiled_at - started:.1f} s; simulating {n_steps} steps ...")
    traj = compiled(inputs, params)
    columns = _output_columns(traj)  # blocks until the simulation is done
    finished = time.perf_counter()
    if not bool(traj.finite):
        bad = ~np.all(np.isfinite(np.column_stack(list(columns.values()))), axis=1)
        first = int(np.argmax(bad)) if bad.any() else trace.n_samples - 1
        return _fail(f"the simulation produced NaN or inf (first at t = {trace.t[first]:.6g} s, line "
                     f"{trace.rows[first]} of {input_path}); nothing written. Try a smaller --dt or "
                     "check the parameters", 1)

    try:
        write_text_atomic(out_path, _csv_text(trace.t, columns))
    except OSError as exc:
        return _fail(f"cannot write {out_path} ({exc.strerror or exc})", 2)
    _status(f"done in {finished - compiled_at:.2f} s ({n_steps} steps); wrote {out_path} "
            f"({trace.n_samples} rows)")
    if plot_path is not None:
        png = _figure_png(trace, columns, input_path=input_path, dt=dt, params_name=args.params)
        try:
            write_bytes_atomic(plot_path, png)
        except OSError as exc:
            return _fail(f"cannot write {plot_path} ({exc.strerror or exc})", 2)
        _status(f"wrote {plot_path}")
    return 0


def _output_columns(traj) -> dict[str, np.ndarray]:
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


def _csv_text(t: np.ndarray, columns: dict[str, np.ndarray]) -> str:
    """CSV text: the input's times exactly (shortest round-trip repr), channels to 12 digits."""
    names = OUTPUT_COLUMNS[1:]
    data = np.column_stack([columns[c] for c in names])
    lines = [",".join(OUTPUT_COLUMNS)]
    for ti, row in zip(t.tolist(), data.tolist()):
        lines.append(repr(ti) + "," + ",".join(format(v, ".12g") for v in row))
    return "\n".join(lines) + "\n"


def _figure_png(trace: Trace, columns: dict[str, np.ndarray], *, input_path: Path, dt: float,
                params_name: str | None) -> bytes:
    """PNG of the main channels vs time: X and E, Y, P_v, Q, jerk; measured columns of the
    input (if any) drawn beside the simulation."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    span = float(trace.t[-1] - trace.t[0])
    scale, unit = (1e3, "ms") if span < 2.0 else (1.0, "s")
    t = np.asarray(trace.t) * scale
    measured = {c: np.asarray(v) for c, v in trace.measured.items()}
    meas_style = dict(color="0.55", lw=0.8, alpha=0.9, zorder=1)

    fig = Figure(figsize=(10, 11.5), dpi=110, layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(5, 1, sharex=True)

    ax = axes[0]
    x_label = "X (PI output)" if trace.closed_loop else "X (spool, input)"
    ax.plot(t, columns["x_mm"], color="C0", lw=1.3, label=x_label, zorder=3)
    ax.plot(t, columns["e_mm"], color="C1", lw=1.3, label="E (barrel, simulated)", zorder=2)
    if "e_mm" in measured:
        ax.plot(t, measured["e_mm"] * 1e3, label="E measured (input file)", **meas_style)
    ax.set_ylabel("valve X, E [mm]")

    ax = axes[1]
    if trace.closed_loop:
        ax.plot(t, np.asarray(trace.Y_ref) * 1e3, color="k", lw=1.0, ls="--", label="Y_ref (input)", zorder=2)
    ax.plot(t, columns["y_mm"], color="C2", lw=1.4, label="Y simulated", zorder=3)
    if "y_mm" in measured:
        ax.plot(t, measured["y_mm"] * 1e3, label="Y measured (input file)", **meas_style)
    ax.set_ylabel("payload Y [mm]")

    ax = axes[2]
    ax.plot(t, columns["p_bar"], color="C3", lw=1.3, label="P_v simulated", zorder=3)
    if "p_bar" in measured:
        ax.plot(t, measured["p_bar"] / 1e5, label="P_v measured (input file)", **meas_style)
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
        ax.grid(True, lw=0.5, alpha=0.5)
        ax.legend(loc="best", fontsize=8, framealpha=0.85)
        ax.ticklabel_format(axis="y", style="sci", scilimits=(-3, 4), useMathText=True)

    kind = "closed-loop trace" if trace.closed_loop else "transient trace (open loop)"
    params_text = f"parameters from {params_name}" if params_name else "MODEL.md default parameters"
    fig.suptitle(f"ieha simulate: {input_path.name}, {kind}\n{params_text}, dt = {dt:g} s, "
                 f"{trace.n_samples} samples", fontsize=11)
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    return buf.getvalue()
