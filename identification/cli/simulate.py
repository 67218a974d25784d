"""``ieha simulate INPUT.csv --out OUT.csv``: simulate a trace's inputs (issue 2, item 5).

Reads the input columns of a transient or closed-loop trace (MODEL.md section 5;
measured columns may be absent), simulates from MODEL.md's initial state (rest at
the first sample) and writes, at the input's sample times, the columns of
`identification.report.simulate.OUTPUT_COLUMNS` (X, E, Y, P_v, Q and the payload's
velocity, acceleration and jerk, in file units), and with ``--plot`` a figure.

Exit codes (``identification.cli``): 0 success, 1 the simulation produced NaN or inf,
2 bad input (data file, parameter file, output path). Status lines go to stderr.
"""

from __future__ import annotations

import argparse
import functools
import time
from pathlib import Path

import numpy as np

from ..data.csv_files import DataError, load_trace
from ..data.params_io import ParamsFileError, read_params, write_bytes_atomic, write_text_atomic
from ..report.simulate import OUTPUT_COLUMNS, csv_text, figure_png, output_columns
from .common import (EXIT_BAD_INPUT, EXIT_FAILED, EXIT_OK, CommandError, check_output_file, fail,
                     positive_seconds, status)

PROG = "ieha simulate"

DEFAULT_DT = 1e-5
"""Default maximal integration step [s] (``ieha_jax.DEFAULT_DT``)."""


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
    p.add_argument("--dt", metavar="S", type=positive_seconds, default=DEFAULT_DT,
                   help=f"maximal integration step in seconds (default {DEFAULT_DT:g})")
    p.add_argument("--band", action="store_true",
                   help="also write each measured output's 95 %% prediction band (y_mm_lo95, y_mm_hi95, ...: the "
                        "fit's parameter covariance through the output Jacobian, plus its noise level); needs "
                        "--params of an ieha fit")
    p.add_argument("--plot", metavar="PNG", help="also write a figure of X and E, Y, P_v, flow and jerk vs time")
    p.add_argument("--overwrite", action="store_true", help="replace existing output files")
    return p


@functools.lru_cache(maxsize=8)
def _compiled_simulation(dt: float, n_substeps: int):
    """A jitted `simulate` for a step and sub-step count; cached so that repeated runs in one
    process (tests, notebooks) compile once per input shape."""
    import jax

    from ieha_jax import simulate

    return jax.jit(lambda inputs, params: simulate(inputs, params, dt=dt, n_substeps=n_substeps))


def run(args: argparse.Namespace) -> int:
    """Run ``ieha simulate``; returns the exit code."""
    input_path = Path(args.input)
    out_path = Path(args.out)
    plot_path = Path(args.plot) if args.plot else None
    try:
        _check_outputs(input_path, out_path, plot_path, overwrite=args.overwrite)
        trace, params = _load_inputs(input_path, args.params)
        model = _band_model(args) if getattr(args, "band", False) else None
        columns, seconds, n_steps = _simulate(trace, params, dt=float(args.dt), input_path=input_path,
                                              params_name=args.params)
        band = _band(trace, columns, model) if model is not None else None
        _write_csv(out_path, trace, {**columns, **(band or {})})
        status(PROG, f"done in {seconds:.2f} s ({n_steps} steps); wrote {out_path} ({trace.n_samples} rows)")
        if plot_path is not None:
            png = figure_png(trace, columns, input_path=input_path, dt=float(args.dt), params_name=args.params,
                             band=band)
            _write_plot(plot_path, png)
    except CommandError as error:
        return fail(PROG, error.message, error.code)
    return EXIT_OK


def _check_outputs(input_path: Path, out_path: Path, plot_path: Path | None, *, overwrite: bool) -> None:
    """The output (and plot) file may be written: not the input, not each other."""
    for path, what in ((out_path, "output"), (plot_path, "plot")):
        if path is None:
            continue
        problem = check_output_file(path, input_path, overwrite=overwrite, what=what)
        if problem:
            raise CommandError(problem, EXIT_BAD_INPUT)
    if plot_path is not None and plot_path.resolve() == out_path.resolve():
        raise CommandError(f"--plot and --out name the same file {out_path}", EXIT_BAD_INPUT)


def _load_inputs(input_path: Path, params_name: str | None):
    """The trace (measured columns optional) and the parameters (MODEL.md defaults + file)."""
    try:
        trace = load_trace(input_path, require_measured=False)
    except DataError as exc:
        raise CommandError(str(exc), EXIT_BAD_INPUT) from None
    try:
        point_params = _tune_point_params(params_name, input_path)
        params = read_params(point_params or params_name)
    except ParamsFileError as exc:
        raise CommandError(str(exc), EXIT_BAD_INPUT) from None
    return trace, params


def _tune_point_params(params_name: str | None, input_path: Path) -> Path | None:
    """For ``--params gains.json`` of a move tuning (``ieha tune --reference ...``): the
    parameter file of the point whose reference CSV is the input (its gains with k_ff);
    None when the file is a plain parameter file."""
    import json

    if params_name is None:
        return None
    path = Path(params_name)
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None  # read_params reports it
    if not (isinstance(doc, dict) and "reference_csv" in doc and "params_json" in doc):
        return None
    for point in [doc] + list(doc.get("front") or []):
        if (path.parent / str(point.get("reference_csv"))).resolve() == input_path.resolve():
            return path.parent / str(point["params_json"])
    raise CommandError(f"{path} is the gains.json of a move tuning and none of its points has the reference "
                       f"{input_path}; give that point's _params.json", EXIT_BAD_INPUT)


def _simulate(trace, params, *, dt: float, input_path: Path, params_name: str | None):
    """Compile and run the simulation of the trace's inputs, with status lines; returns the
    output columns (`identification.report.simulate.output_columns`), the seconds the run
    took (without compiling) and the number of steps."""
    from ieha_jax import substeps_for

    n_substeps = substeps_for(trace.t, dt)
    n_steps = (trace.n_samples - 1) * n_substeps
    kind = "closed-loop trace (X from the PI controller)" if trace.closed_loop else "transient trace (open loop)"
    status(PROG, f"{input_path}: {kind}, {trace.n_samples} samples, "
                 f"t = {trace.t[0]:.6g} .. {trace.t[-1]:.6g} s; parameters: "
                 f"{params_name if params_name else 'MODEL.md defaults'}")
    intervals = np.diff(trace.t)
    if intervals.max() > 1.5 * np.median(intervals):
        status(PROG, f"note: irregular sampling (largest interval {intervals.max():.3g} s, median "
                     f"{np.median(intervals):.3g} s); every interval gets the {n_substeps} sub-steps of the largest")

    inputs = trace.inputs()
    sim = _compiled_simulation(dt, n_substeps)
    status(PROG, f"compiling (dt = {dt:g} s, {n_substeps} sub-steps per sample interval) ...")
    started = time.perf_counter()
    compiled = sim.lower(inputs, params).compile()
    compiled_at = time.perf_counter()
    status(PROG, f"compiled in {compiled_at - started:.1f} s; simulating {n_steps} steps ...")
    traj = compiled(inputs, params)
    columns = output_columns(traj)  # blocks until the simulation is done
    finished = time.perf_counter()
    if not bool(traj.finite):
        bad = ~np.all(np.isfinite(np.column_stack(list(columns.values()))), axis=1)
        first = int(np.argmax(bad)) if bad.any() else trace.n_samples - 1
        raise CommandError(f"the simulation produced NaN or inf (first at t = {trace.t[first]:.6g} s, line "
                           f"{trace.rows[first]} of {input_path}); nothing written. Try a smaller --dt or "
                           "check the parameters", EXIT_FAILED)
    return columns, finished - compiled_at, n_steps


def _band_model(args):
    """The fit behind ``--band`` (`identification.validation.FittedModel`); exit 2 without one."""
    if not args.params:
        raise CommandError("--band needs --params: the params.json of an ieha fit (its covariance and noise "
                           "levels make the band)", EXIT_BAD_INPUT)
    from .validate import read_model

    return read_model(args.params)[0]


def _band(trace, columns, model) -> dict[str, np.ndarray]:
    """{channel_lo95, channel_hi95: limits [file units]} around the simulated outputs."""
    from ..validation import simulation_band

    started = time.perf_counter()
    status(PROG, f"prediction band from the covariance of {model.source} ({len(model.names)} parameters) ...")
    try:
        half = simulation_band(trace, model)
    except ValueError as exc:
        raise CommandError(f"--band: {exc}", EXIT_BAD_INPUT) from None
    out = {}
    for c, h in half.items():
        out[f"{c}_lo95"], out[f"{c}_hi95"] = columns[c] - h, columns[c] + h
    noise = [c for c in half if c in model.sigma]
    status(PROG, f"band in {time.perf_counter() - started:.1f} s (compile included); "
                 + (f"with the fit's noise level on {', '.join(noise)}" if noise else "from the parameters alone")
                 + ("" if len(noise) == len(half) else
                    f"; from the parameters alone on {', '.join(c for c in half if c not in model.sigma)}"
                    " (the fit has no noise level for them)"))
    return out


def _write_csv(out_path: Path, trace, columns) -> None:
    try:
        write_text_atomic(out_path, csv_text(trace.t, columns))
    except OSError as exc:
        raise CommandError(f"cannot write {out_path} ({exc.strerror or exc})", EXIT_BAD_INPUT) from None


def _write_plot(plot_path: Path, png: bytes) -> None:
    try:
        write_bytes_atomic(plot_path, png)
    except OSError as exc:
        raise CommandError(f"cannot write {plot_path} ({exc.strerror or exc})", EXIT_BAD_INPUT) from None
    status(PROG, f"wrote {plot_path}")
