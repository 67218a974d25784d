"""``ieha fit FILE... --out DIR``: identify parameters from measurement files (issue 3, item 5).

Loads the CSV files (MODEL.md section 5), fits the free parameters by weighted least
squares (`identification.fit`), and writes into DIR:

* ``params.json``: every parameter of MODEL.md (SI) with standard error and 95 %
  interval for the free ones, correlation, covariance (read by ``ieha tune --robust``),
  noise levels in file units, cost, convergence, datasets (`identification.report`);
* ``report.md`` and PNG plots: flow curves against the fitted and the seed's ideal
  model, each trace measured against fitted, residuals, cost history.

Progress goes to stderr (one line per iteration), the parameter table to stdout.
Exit codes (``identification.cli``): 0 success (also when the fit stopped at the
iteration limit: results are written with ``"converged": false`` and a warning),
1 the fit failed (NaN/inf, divergence: nothing written), 2 bad input.
"""

from __future__ import annotations

import argparse
import math
import threading
import time
from pathlib import Path

from ..report.common import warm_up_plotting
from ..report.fit import parameter_table
from ..report.fit_document import nuisance_table
from . import fit_extras, fit_validate
from .common import (EXIT_BAD_INPUT, EXIT_FAILED, EXIT_OK, CommandError, check_output_dir, fail, measured_channels,
                     positive_int, positive_seconds, status, whole_number)

PROG = "ieha fit"
LOSSES = ("l2", "huber", "cauchy")
OFFSET_CHANNELS = ("p_bar", "e_mm", "y_mm", "flow_lpm")
"""The channels ``--offsets`` accepts (`identification.fit.offsets.OFFSET_CHANNELS`)."""


def positive_number(text: str) -> float:
    """argparse type: a finite number > 0."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive number, got {text!r}") from None
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"expected a positive number, got {text!r}")
    return value


def add_parser(subparsers) -> argparse.ArgumentParser:
    """Register ``ieha fit`` on the sub-command parsers of ``identification.cli``."""
    from ieha_jax import UNKNOWN_PARAMS

    from ..data.experiments import FIT_DT
    from ..fit.robust import DEFAULT_SCALE

    p = subparsers.add_parser(
        "fit",
        help="identify the loss parameters from measurement CSV files (params.json, report, plots)",
        description=(
            "Fit model parameters to measurement files (steady flow curves, transient and closed-loop "
            "traces; MODEL.md section 5) by weighted least squares with exact Jacobians, and write "
            "DIR/params.json (every parameter in SI, with standard errors, 95 % intervals, correlation "
            "and covariance), DIR/report.md and PNG plots. By default the free parameters are MODEL.md's "
            f"unknowns ({', '.join(UNKNOWN_PARAMS)}) less those the given files cannot inform; the noise "
            "level of each channel is estimated from the residuals unless given with --sigma."),
        epilog=(
            "Exit codes: 0 success; also 0 when the fit stops at the iteration limit without converging: "
            "the results are then written with \"converged\": false and a warning on stderr. "
            "1 the fit failed (NaN/inf or divergence): nothing is written. "
            "2 bad input (data file, option value, output directory)."),
    )
    p.add_argument("files", metavar="FILE", nargs="+", help="measurement CSV files (any mix of kinds)")
    p.add_argument("--out", metavar="DIR", required=True,
                   help="output directory; must be new or empty unless --overwrite")
    p.add_argument("--free", metavar="a,b,...",
                   help="comma-separated parameters to fit (default: MODEL.md's unknowns that the files inform)")
    p.add_argument("--fix", metavar="name=value", action="append", default=[],
                   help="hold a parameter at a value (SI units); repeatable. A fixed unknown leaves the "
                        "default free set")
    p.add_argument("--sigma", metavar="channel=value", action="append", default=[],
                   help="noise level of a channel in its file unit (flow_lpm in L/min, y_mm in mm, p_bar in "
                        "bar, e_mm in mm) instead of estimating it; repeatable")
    p.add_argument("--starts", metavar="N", type=positive_int, default=1,
                   help="number of starts: the defaults, then N-1 random starts inside plausible ranges; "
                        "the best is kept, all are reported (default 1)")
    p.add_argument("--method", choices=("lm", "adam", "lbfgs"), default="lm",
                   help="optimiser: Levenberg-Marquardt with exact Jacobians (default), optax Adam or L-BFGS")
    p.add_argument("--dt", metavar="S", type=positive_seconds, default=None,
                   help=f"maximal simulation step of the transients in seconds (default {FIT_DT:g}, or the "
                        "step a --design file asks for)")
    p.add_argument("--design", metavar="DESIGN.json", default=None,
                   help="the design.json of `ieha design` whose test these files measured: the fit takes the "
                        "simulation step that the design's predictions were computed at (its fit_dt_s), and warns "
                        "when --dt is coarser")
    p.add_argument("--seed", metavar="N", type=whole_number, default=0, help="random seed of the random starts (default 0)")
    p.add_argument("--offsets", metavar="CH[,CH...]",
                   help="fit a constant sensor offset (measured = true + offset) per file for each listed channel "
                        "(p_bar, e_mm, y_mm, flow_lpm), jointly with the parameters; the offsets are reported in "
                        "file units and the parameters' error bars include their correlation (default: none)")
    p.add_argument("--loss", choices=LOSSES, default="l2",
                   help="l2 (default, least squares), or a robust loss that down-weights outliers (spikes): huber or "
                        "cauchy; Levenberg-Marquardt then minimises the sum of the loss itself, with the noise "
                        "levels estimated from the median absolute residual and sandwich error bars")
    p.add_argument("--loss-scale", metavar="K", type=positive_number, default=None,
                   help="the robust loss's tuning constant in noise levels (sigma), positive; residuals beyond "
                        f"about K sigma are down-weighted (default: Huber {DEFAULT_SCALE['huber']:g}, Cauchy "
                        f"{DEFAULT_SCALE['cauchy']:g}, 95 %% efficiency on Gaussian noise); only with --loss "
                        "huber or cauchy")
    p.add_argument("--initial-state", choices=("rest", "fit"), default="rest",
                   help="rest (default): every trace starts at rest at its first sample (MODEL.md section 5); "
                        "fit: each trace's state at its first sample is fitted (for recordings that start after "
                        "the test began) and reported per file")
    p.add_argument("--phase", choices=("fit", "zero"), default="fit",
                   help="fit (default): the shaft angle at the first sample of each trace without a "
                        "shaft_angle_deg column is fitted (scanned around the turn, then fitted; reported as "
                        "initial_theta under \"nuisance\"): a bench without an encoder index does not know it; "
                        "zero: theta(0) = 0 (MODEL.md section 1)")
    p.add_argument("--sensor-lag", metavar="CH[,CH...]",
                   help="a first-order lag of the listed channels' sensors (y_mm, p_bar, e_mm; MODEL.md section 5): "
                        "CH fits its time constant (one for all files), CH=0.3ms holds a known one (units s, ms, "
                        "us); the lag is reported with its error bar under \"sensor\" (default: none)")
    p.add_argument("--start", metavar="PARAMS.json", default=None,
                   help="start the fit from these parameter values: a previous fit's params.json or a "
                        "{\"name\": value} file (SI); names not given keep their defaults (or --fix)")
    p.add_argument("--shooting-segment-ms", metavar="MS", type=float, default=None,
                   help="segment length of the multiple-shooting first fit of the transient traces [ms] "
                        f"(default {SEGMENT_MS:g} with --initial-state fit; else single shooting from the "
                        "start, 0)")
    p.add_argument("--fallback-budget-s", metavar="S", type=positive_number, default=None,
                   help="time budget of the multiple-shooting fallback of a plain fit whose first fit ends in a "
                        "wrong basin [s] (default: the larger of 60 s and 3x the first fit's time)")
    p.add_argument("--mechanisms", metavar="V[,V...]", default=None,
                   help="fit these mechanism variants of MODEL.md section 6 as well: stribeck (F_S, v_s), "
                        "turbulent_leak (K_t), fill_exponent (n_fill); with --compare each is tested against "
                        "the fit without it (docs/model-structure.md)")
    p.add_argument("--overwrite", action="store_true",
                   help="write into an existing non-empty --out directory (replaces params.json, report.md and "
                        "the plots of the same names; other files are left alone)")
    fit_extras.add_arguments(p)
    fit_validate.add_arguments(p)
    return p


SEGMENT_MS = 10.0
"""Default of ``--shooting-segment-ms``: `identification.fit.shooting.DEFAULT_SEGMENT_S` in ms
(a literal: the parser is built without importing JAX)."""


class _InputError(ValueError):
    """A bad option value (``--free``, ``--fix``, ``--sigma``), with the message to show."""


def parse_free(text: str | None) -> tuple[str, ...] | None:
    """``--free a,b`` as a tuple of parameter names (None when not given)."""
    from ieha_jax import PARAM_NAMES

    if text is None:
        return None
    return _name_list(text, PARAM_NAMES, "--free", "parameter", "--free C_d,K_leak")


def parse_mechanisms(text: str | None) -> tuple[str, ...]:
    """``--mechanisms a,b`` as the variants of MODEL.md section 6 in canonical order."""
    from ieha_jax import MECHANISMS, canonical_mechanisms

    if text is None:
        return ()
    return canonical_mechanisms(_name_list(text, MECHANISMS, "--mechanisms", "mechanism variant",
                                           "--mechanisms stribeck,turbulent_leak"))


def _name_list(text: str, valid, option: str, what: str, example: str) -> tuple[str, ...]:
    """A comma-separated list of distinct names out of ``valid``; `_InputError` otherwise."""
    names = [n.strip() for n in text.split(",")]
    if not any(names):
        raise _InputError(f"{option} is empty; give comma-separated {what} names, e.g. {example}")
    if any(not n for n in names):
        raise _InputError(f"{option} {text!r}: an empty {'name' if what == 'parameter' else what} "
                          "(doubled or trailing comma?)")
    bad = [n for n in names if n not in valid]
    if bad:
        raise _InputError(_unknown_names(bad, valid, option, what))
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise _InputError(f"{option}: {what}(s) {', '.join(dup)} listed twice")
    return tuple(names)


def _unknown_names(bad, valid, option: str, what: str) -> str:
    import difflib

    hints = []
    for n in bad:
        near = difflib.get_close_matches(n, list(valid), n=1, cutoff=0.6)
        if near:
            hints.append(f"{n!r}: did you mean {near[0]}?")
    return (f"{option}: unknown {what}(s) {', '.join(bad)}" + (f" ({'; '.join(hints)})" if hints else "")
            + f"; the {what}s are {', '.join(valid)}")


def _parse_pairs(items, option: str, what: str) -> dict[str, float]:
    out: dict[str, float] = {}
    for item in items:
        if "=" not in item:
            raise _InputError(f"{option} {item!r}: expected {what}=value")
        name, _, text = item.partition("=")
        name, text = name.strip(), text.strip()
        if not name:
            raise _InputError(f"{option} {item!r}: the {what} before '=' is empty")
        try:
            value = float(text)
        except ValueError:
            raise _InputError(f"{option} {item!r}: expected a number after '=', got {text!r}") from None
        if not math.isfinite(value):
            raise _InputError(f"{option} {item!r}: expected a finite number, got {text!r}")
        if name in out:
            raise _InputError(f"{option}: {name} given twice")
        out[name] = value
    return out


def parse_fix(items) -> dict[str, float]:
    """``--fix name=value`` options as {name: SI value}."""
    from ieha_jax import PARAM_NAMES

    fixed = _parse_pairs(items, "--fix", "name")
    bad = [n for n in fixed if n not in PARAM_NAMES]
    if bad:
        raise _InputError(_unknown_names(bad, PARAM_NAMES, "--fix", "parameter"))
    return fixed


def parse_sigma(items) -> dict[str, float]:
    """``--sigma channel=value`` options as {channel: value in the channel's file unit}."""
    from ..data.csv_files import CHANNEL_UNIT_LABELS, CHANNELS

    sig = _parse_pairs(items, "--sigma", "channel")
    bad = [c for c in sig if c not in CHANNELS]
    if bad:
        raise _InputError(f"--sigma: unknown channel(s) {', '.join(bad)}; the channels are "
                          + ", ".join(f"{c} (in {CHANNEL_UNIT_LABELS[c]})" for c in CHANNELS))
    nonpos = [c for c, v in sig.items() if v <= 0]
    if nonpos:
        got = ", ".join(f"{c}={sig[c]:g}" for c in nonpos)
        raise _InputError(f"--sigma: the noise level must be positive, got {got}")
    return sig


def parse_offsets(text: str | None) -> tuple[str, ...]:
    """``--offsets p_bar,e_mm`` as a tuple of channels (empty when not given)."""
    if text is None:
        return ()
    return _name_list(text, OFFSET_CHANNELS, "--offsets", "channel", "--offsets p_bar,e_mm")


def command_line(args: argparse.Namespace) -> list[str]:
    """The command as parsed (recorded in params.json)."""
    cmd = ["ieha", "fit", *map(str, args.files), "--out", str(args.out)]
    if args.free is not None:
        cmd += ["--free", args.free]
    for item in args.fix:
        cmd += ["--fix", item]
    for item in args.sigma:
        cmd += ["--sigma", item]
    from ..data.experiments import FIT_DT

    dt = FIT_DT if args.dt is None else args.dt  # None: not given (run() resolves it first)
    cmd += ["--starts", str(args.starts), "--method", args.method, "--dt", f"{dt:g}", "--seed", str(args.seed)]
    if getattr(args, "design", None) is not None:
        cmd += ["--design", str(args.design)]
    # The options of issue 13 only when given, so that a plain fit records the command as before.
    if args.offsets is not None:
        cmd += ["--offsets", args.offsets]
    if args.loss != "l2":
        cmd += ["--loss", args.loss]
    if args.loss_scale is not None:
        cmd += ["--loss-scale", f"{args.loss_scale:g}"]
    if args.initial_state != "rest":
        cmd += ["--initial-state", args.initial_state]
    if getattr(args, "phase", "fit") != "fit":
        cmd += ["--phase", args.phase]
    if getattr(args, "sensor_lag", None):
        cmd += ["--sensor-lag", args.sensor_lag]
    if getattr(args, "start", None) is not None:
        cmd += ["--start", str(args.start)]
    if getattr(args, "shooting_segment_ms", None) is not None:
        cmd += ["--shooting-segment-ms", f"{args.shooting_segment_ms:g}"]
    if getattr(args, "fallback_budget_s", None) is not None:
        cmd += ["--fallback-budget-s", f"{args.fallback_budget_s:g}"]
    if getattr(args, "mechanisms", None):
        cmd += ["--mechanisms", args.mechanisms]
    cmd += fit_extras.command_args(args) + fit_validate.command_args(args)
    if args.overwrite:
        cmd.append("--overwrite")
    return cmd


def _format_iteration(k: int, info, starts: int) -> str:
    damping = f"{info.damping:.2e}" if math.isfinite(info.damping) else "-"
    head = f"start {k + 1} " if starts > 1 else ""
    return (f"{head}iter {info.iteration:3d}: cost {info.cost:.6e}  step {info.step_norm:.2e}  "
            f"|grad| {info.grad_norm:.2e}  damping {damping}  {'accepted' if info.accepted else 'rejected'}  "
            f"({info.elapsed_s:.1f} s)")


def run(args: argparse.Namespace) -> int:
    """Run ``ieha fit``; returns the exit code."""
    started = time.perf_counter()
    out = Path(args.out)
    try:
        args.dt = _fit_step(args)
        free, fixed, sigma_file, offsets = _options(args)
        datasets = _load_datasets(args.files, sigma_file, offsets)
        held_out = fit_validate.load_held_out(args)
        experiments = _experiments(datasets, args.dt)
        chosen = _free_parameters(experiments, free, fixed, args.mechanism_names)
        fit_extras.validate(args, chosen)
        if fixed:
            status(PROG, "fixed: " + ", ".join(f"{n} = {v:g}" for n, v in fixed.items()) + " (SI)")
        status(PROG, f"free parameters: {', '.join(chosen)}; method {args.method}, {args.starts} start(s), "
                     f"dt = {args.dt:g} s")
        # matplotlib's import and first figure (~0.5 s) happen while the fit computes (issue 15).
        plotting = threading.Thread(target=_warm_up_plotting, name="ieha-warm-up-plotting", daemon=True)
        plotting.start()
        from ..fit.setup import fits_phases
        phased = fits_phases(experiments, args.phase, args.method)
        with fit_extras.executor_for(args, chosen, phased) as ex:  # the starts' and the extras' (issue 14)
            result, iteration_log = _fit(experiments, args, free=free, fixed=fixed, sigma_file=sigma_file,
                                         offsets=offsets, executor=fit_extras.fit_executor(ex))
            _announce_result(result)
            extras = fit_extras.run_extras(args, result, datasets, executor=ex)
        plotting.join()  # matplotlib draws from one thread at a time
        doc = fit_extras.write_outputs(result, out, extras, fixed=fixed, command=command_line(args),
                                       iteration_log=iteration_log, otherwise=_write_outputs)
        _warn(result, doc)
        print(parameter_table(doc), flush=True)
        nuisance = nuisance_table(doc)
        if nuisance:
            print(nuisance, flush=True)
        fit_validate.validate_after_fit(args, result, held_out, out)
    except CommandError as error:
        return fail(PROG, error.message, error.code)
    status(PROG, f"done in {time.perf_counter() - started:.1f} s")
    return EXIT_OK


def _warm_up_plotting() -> None:
    """`warm_up_plotting`, silent on failure: it only saves time, and the report itself
    raises (with its message) if plotting cannot work."""
    try:
        warm_up_plotting()
    except Exception:  # noqa: BLE001 - a warm-up; the report's own drawing reports errors
        pass


def design_step(path) -> float:
    """The simulation step [s] a design's file (``ieha design``'s design.json) asks the fit
    of its test for: its ``fit_dt_s``. Raises `CommandError` naming the file and what is
    wrong."""
    import json

    try:
        doc = json.loads(Path(path).read_text())
    except OSError as exc:
        raise CommandError(f"--design {path}: cannot read it ({exc.strerror or exc})") from None
    except ValueError as exc:
        raise CommandError(f"--design {path}: not JSON ({exc})") from None
    dt = doc.get("fit_dt_s") if isinstance(doc, dict) else None
    if isinstance(dt, bool) or not isinstance(dt, (int, float)) or not math.isfinite(dt) or dt <= 0:
        raise CommandError(f"--design {path}: expected a design.json of `ieha design` with a positive "
                           f"\"fit_dt_s\" (the step its predictions were computed at), got {dt!r}")
    return float(dt)


def _fit_step(args: argparse.Namespace) -> float:
    """--dt, else the --design file's step, else the default; a warning when --dt is
    coarser than the design's (its predicted error bars assume the design's step, and a
    coarser one adds integrator error to the estimates)."""
    from ..data.experiments import FIT_DT

    if args.design is None:
        return FIT_DT if args.dt is None else args.dt
    wanted = design_step(args.design)
    if args.dt is None:
        status(PROG, f"dt = {wanted:g} s from {args.design} (the step its predictions were computed at)")
        return wanted
    if args.dt > wanted * (1 + 1e-9):
        status(PROG, f"warning: --dt {args.dt:g} s is coarser than the {wanted:g} s that {args.design} was "
                     f"designed at; the estimates carry integrator error that the design's predicted error bars "
                     f"do not (use --dt {wanted:g} or finer)")
    return args.dt


def _options(args: argparse.Namespace) -> tuple[tuple[str, ...] | None, dict[str, float], dict[str, float],
                                                tuple[str, ...]]:
    """``--free``, ``--fix``, ``--sigma``, ``--offsets`` and ``--loss-scale`` parsed and checked
    against each other, and the output directory checked; (free or None, fixed SI values, sigma
    in file units, offset channels)."""
    try:
        free = parse_free(args.free)
        args.mechanism_names = parse_mechanisms(getattr(args, "mechanisms", None))
        fixed = parse_fix(args.fix)
        sigma_file = parse_sigma(args.sigma)
        offsets = parse_offsets(args.offsets)
    except _InputError as exc:
        raise CommandError(str(exc), EXIT_BAD_INPUT) from None
    if args.loss_scale is not None and args.loss == "l2":
        raise CommandError(f"--loss-scale {args.loss_scale:g} needs a robust loss: add --loss huber or --loss "
                           "cauchy (the l2 loss has no tuning constant)", EXIT_BAD_INPUT)
    if free is not None:
        clash = [n for n in free if n in fixed]
        if clash:
            raise CommandError(f"{', '.join(clash)} both in --free and --fix; a parameter is either fitted or "
                               "fixed", EXIT_BAD_INPUT)
    problem = check_output_dir(Path(args.out), args.overwrite, args.files, names=("params.json", "report.md"))
    if problem:
        raise CommandError(problem, EXIT_BAD_INPUT)
    return free, fixed, sigma_file, offsets


def _load_datasets(files, sigma_file: dict[str, float], offsets: tuple[str, ...] = ()) -> list:
    """The measurement files (MODEL.md section 5), each announced; a ``--sigma`` or an
    ``--offsets`` channel must be one that some file measures."""
    from ..data.csv_files import DataError, load_datasets

    try:
        datasets = load_datasets(files)
    except DataError as exc:
        raise CommandError(str(exc), EXIT_BAD_INPUT) from None
    present = sorted({c for d in datasets for c in d.measured})
    absent = [c for c in sigma_file if c not in present]
    if absent:
        raise CommandError(f"--sigma for {', '.join(absent)}, which no given file measures; the files measure "
                           f"{', '.join(present)}", EXIT_BAD_INPUT)
    absent = [c for c in offsets if c not in present]
    if absent:
        raise CommandError(f"--offsets {', '.join(absent)}: no given file measures "
                           f"{'this channel' if len(absent) == 1 else 'these channels'}; the files measure "
                           f"{', '.join(present)}", EXIT_BAD_INPUT)
    for d in datasets:
        status(PROG, f"{d.path}: {d.kind.replace('_', '-')}, {d.n_samples} rows, {measured_channels(d)}")
    return datasets


def _experiments(datasets, dt: float) -> list:
    """Each file as an experiment (file to prediction, `identification.data.experiments`)."""
    from ..data.experiments import make_experiment

    try:
        return [make_experiment(d, dt=dt) for d in datasets]
    except ValueError as exc:
        raise CommandError(str(exc), EXIT_BAD_INPUT) from None


def _free_parameters(experiments, free: tuple[str, ...] | None, fixed: dict[str, float],
                     mechanisms: tuple[str, ...] = ()) -> tuple[str, ...]:
    """The parameters to fit: ``--free``, or MODEL.md's unknowns (and the ``--mechanisms``
    variants' parameters) that the files inform less the fixed ones (with a note for each
    one left out)."""
    from ..fit.objective import default_free

    if free is not None:
        return free
    chosen, notes = default_free(experiments, mechanisms)
    chosen = tuple(n for n in chosen if n not in fixed)
    for note in notes:
        status(PROG, f"note: {note}")
    if not chosen:
        raise CommandError("nothing to fit: every parameter the files inform is fixed; free some with --free",
                           EXIT_BAD_INPUT)
    return chosen


def _nuisance_options(fit_function, args: argparse.Namespace, offsets: tuple[str, ...]) -> dict:
    """The keywords of issues 13, 24 and 26 for ``fit``: offsets, loss, initial state, the
    multiple-shooting segment, the start, sensor lags (a bad ``--sensor-lag`` is a
    `ValueError`, which `_fit` reports as bad input)."""
    from ..fit.sensor_lag import parse_sensor_lags

    out = {"offsets": offsets, "loss": args.loss, "loss_scale": args.loss_scale,
           "initial_state": args.initial_state,
           "phase": getattr(args, "phase", "fit"),
           "sensor_lags": parse_sensor_lags(getattr(args, "sensor_lag", None)),
           "shooting_segment_s": None if getattr(args, "shooting_segment_ms", None) is None
           else args.shooting_segment_ms * 1e-3, "fallback_budget_s": getattr(args, "fallback_budget_s", None)}
    if getattr(args, "start", None) is not None:
        from ..data.params_io import read_param_overrides
        try:
            out["start"] = read_param_overrides(args.start)
        except (OSError, ValueError) as exc:
            raise CommandError(f"--start {args.start}: {exc}", EXIT_BAD_INPUT) from None
    return out


def _fit(experiments, args: argparse.Namespace, *, free, fixed, sigma_file, offsets=(), executor=None):
    """The fit (`identification.fit.stages.fit`), one status line per iteration; returns the
    result and the (start, iteration) log that the cost history plot draws."""
    import numpy as np

    from ieha_jax import Params

    from .. import fit as fitting  # the subpackage: fitting.fit is the whole fit
    from ..fit.objective import sigma_from_file_units

    iteration_log = []
    # One cache for the fit and the score tests after it: the fit compiles the tests'
    # program beside its own (variant_tests_ahead), and the tests find it there.
    programs: dict = {}

    def on_iteration(k, info):
        iteration_log.append((k, info))
        status(PROG, _format_iteration(k, info, args.starts))

    try:
        result = fitting.fit(experiments, free=free, fixed=fixed or None,
                             sigma=sigma_from_file_units(sigma_file) or None, method=args.method,
                             starts=args.starts, dt=args.dt, seed=args.seed,
                             base=Params(mechanisms=getattr(args, "mechanism_names", ())),
                             progress=lambda message: status(PROG, message), on_iteration=on_iteration,
                             executor=executor, compile_cache=programs, variant_tests_ahead=True,
                             **_nuisance_options(fitting.fit, args, offsets))
    except fitting.FitError as exc:
        raise CommandError(f"the fit failed: {exc}. Nothing written. Check the data and the fixed values, or try "
                           "other starts (--starts) or fewer free parameters", EXIT_FAILED) from None
    except ValueError as exc:
        raise CommandError(str(exc), EXIT_BAD_INPUT) from None
    if not (math.isfinite(result.cost) and np.all(np.isfinite(result.uncertainty.values))):
        raise CommandError("the fit produced NaN/inf (cost or parameter values); nothing written. Check the data "
                           "and the fixed values, or try other starts (--starts)", EXIT_FAILED)
    return fit_extras.with_variant_tests(result, programs), iteration_log


def _announce_result(result) -> None:
    """Status lines: how the fit ended, and each start of a multi-start."""
    # "stalled": the optimiser could make no progress where no minimum is certified.
    how = "converged" if result.converged else ("stalled" if result.status == "stalled" else "stopped")
    status(PROG, f"fit {how}: {result.message}; {result.iterations} "
                 f"iterations, {result.n_simulations} simulations, {result.n_jacobians} Jacobians; cost "
                 f"{result.cost:.6g}; compile {result.compile_s:.1f} s, fit {result.fit_s:.1f} s")
    if len(result.starts) > 1:
        for s in result.starts:
            status(PROG, f"start {s.index + 1}: cost {s.cost:.6g}, {s.status}, {s.iterations} iterations: "
                         + ", ".join(f"{k}={v:.4g}" for k, v in s.values.items()))


def _write_outputs(result, out: Path, *, fixed, command, iteration_log) -> dict:
    """params.json first (the result), then the plots and report.md (`identification.report`);
    returns the params.json document."""
    from .. import report

    try:
        pj, doc = report.write_params(result, out, fixed=fixed, command=command)
    except OSError as exc:
        raise CommandError(f"cannot write {out / 'params.json'} ({exc.strerror or exc})", EXIT_BAD_INPUT) from None
    status(PROG, f"wrote {pj}")
    try:
        md, plots = report.write_report(result, out, doc, iteration_log=iteration_log)
    except OSError as exc:
        raise CommandError(f"cannot write the report into {out} ({exc.strerror or exc}); params.json is written",
                           EXIT_BAD_INPUT) from None
    status(PROG, f"wrote {md} and {len(plots)} plots ({', '.join(p.name for p in plots)})")
    return doc


def _warn(result, doc: dict) -> None:
    """The identifiability warnings, the residual diagnostics' sentences, and a banner when
    the fit did not converge."""
    for w in [*result.uncertainty.warnings, *doc["sensitivity"]["warnings"], *doc["diagnostics"]["warnings"]]:
        status(PROG, f"warning: {w}")
    if not result.converged:
        bar = "!" * 78
        status(PROG, bar)
        status(PROG, f"WARNING: the fit did NOT converge ({result.status}: {result.message}).")
        status(PROG, "The results are written with \"converged\": false: they are the best point found, not an")
        status(PROG, "optimum, and the error bars are unreliable. Try --starts, fewer free parameters or more data.")
        status(PROG, bar)
