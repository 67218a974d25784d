"""``ieha tune``: PI gains by gradient descent on the closed-loop simulation (issue 4).

    ieha tune [--params DIR/params.json] --out DIR [--yref-mm V] [--fc-N V]
              [--xmax-mm V] [--duration-s V] [--robust N] [--weights ...] [--overwrite]
    ieha tune --out DIR --move-mm D --reference step|minjerk|scurve [--jerk-max J]
              [--pareto N [--pareto-jerk LO,HI]] [--fc-N V [--fc-time-s T] [--fc-ramp-s T]] ...

The second form (issue 27; `identification.cli.tune_move`) tunes the gains (k_p, k_i,
k_ff) together with the reference's shape, optionally under a limit on the peak payload
jerk, and with ``--pareto`` gives the front of settling time against peak jerk; it
writes gains.json with a ``front`` list and one reference CSV per point. Without
``--reference``/``--jerk-max``/``--pareto`` the command is the step tuning below,
unchanged.

Defaults: a 10 mm step, no external force, X_max = 1 mm, 2 s, the nominal model of
MODEL.md when no ``--params``. Writes ``DIR/gains.json``, ``DIR/report.md`` and the
plots ``DIR/step_response.png``, ``DIR/cost_history.png`` (and ``DIR/landscape.png``
with the grid-search baseline, ``DIR/robust.png`` with ``--robust``). A progress line
per iteration goes to stderr; the comparison with the derivative-free baseline to
stdout. Exit codes: 0 success, 1 a simulation that did not stay finite, 2 bad input.

This module parses, validates, calls `identification.tuning` (the evaluations in
`identification.tuning.evaluate`) and prints; the files come from
`identification.report.tune`.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from ..data.params_io import ParamsFileError, read_fit_document, read_params
from .common import EXIT_BAD_INPUT, EXIT_FAILED, EXIT_OK, fail, status

PROG = "ieha tune"
OUTPUT_FILES = ("gains.json", "report.md", "step_response.png", "cost_history.png", "landscape.png",
                "robust.png", "disturbance.png", "move_response.png", "front.png", "reference.csv",
                "reference_params.json")


def add_parser(subparsers) -> argparse.ArgumentParser:
    p = subparsers.add_parser(
        "tune",
        help="tune the PI gains (k_p, k_i) by gradient descent on the closed-loop simulation",
        description=(
            "Tune the PI position controller's gains (seed section 3.3; k_p in m/m, k_i in 1/s) "
            "by minimising a differentiable cost of the simulated response to a position step: "
            "ITAE tracking error, smooth overshoot penalty, control effort and payload jerk. "
            "The gains start from the seed's (0.01, 0.3) and are compared with a derivative-free "
            "search on the same objective."),
    )
    p.add_argument("--params", metavar="FILE", help="params.json of `ieha fit` (or plain overrides); "
                   "default: the nominal model of MODEL.md")
    p.add_argument("--out", metavar="DIR", required=True, help="output folder (must be empty or new)")
    p.add_argument("--yref-mm", "--move-mm", dest="yref_mm", type=float, default=10.0, metavar="V",
                   help="position step, or the move's length D [mm] (default 10)")
    p.add_argument("--reference", choices=("step", "minjerk", "scurve"), default="step",
                   help="the reference of the move, tuned with the gains (k_p, k_i, k_ff): a step (default; "
                        "k_ff has no slope to act on), a minimum-jerk move (its duration) or a jerk-limited "
                        "S-curve (v_max, a_max, j_max)")
    p.add_argument("--jerk-max", type=float, default=None, metavar="J",
                   help="limit on the peak payload jerk [m/s^3], a smooth (log-sum-exp) constraint")
    p.add_argument("--pareto", type=int, default=0, metavar="N",
                   help="N points of the front of settling time against peak jerk, one full tuning per jerk "
                        "limit (geometric over --pareto-jerk); default 0: none")
    p.add_argument("--pareto-jerk", default="150,3000", metavar="LO,HI",
                   help="range of the front's jerk limits [m/s^3] (default 150,3000)")
    p.add_argument("--baseline-max-evals", type=int, default=600, metavar="N",
                   help="simulations a move's Nelder-Mead baseline may take per jerk limit (default 600)")
    p.add_argument("--fc-N", dest="fc_N", type=float, default=0.0, metavar="V",
                   help="external force step F_c [N], opposing positive motion (default 0: none)")
    p.add_argument("--fc-time-s", type=float, default=None, metavar="T",
                   help="time of the force step [s] (default: half the duration; for a move 0.1 s, during it)")
    p.add_argument("--fc-ramp-s", type=float, default=0.01, metavar="T",
                   help="duration of the force step's raised-cosine ramp [s] (default 0.01)")
    p.add_argument("--xmax-mm", type=float, default=1.0, metavar="V",
                   help="saturation X_max of the valve command [mm] (default 1)")
    p.add_argument("--duration-s", type=float, default=2.0, metavar="V",
                   help="simulated time [s], a whole number of ms (default 2)")
    p.add_argument("--dt-s", type=float, default=1e-4, metavar="V",
                   help="integration step [s], at most 2e-4 (default 1e-4; see identification.tuning.DT_STUDY); "
                        "the cost is sampled every max(dt, 2e-4) s")
    p.add_argument("--robust", type=int, default=0, metavar="N",
                   help="average the objective over N parameter sets drawn from the covariance "
                        "of --params (default 0: the nominal model only)")
    p.add_argument("--robust-aggregate", choices=("mean", "max", "logsumexp"), default="mean",
                   help="how the N costs combine: mean, worst case, or smooth worst case (default mean)")
    p.add_argument("--robust-seed", type=int, default=0, metavar="S", help="random seed of the draws")
    p.add_argument("--weights", default="", metavar="NAME=V,...",
                   help="cost weights, e.g. 'track=1,overshoot=100,effort=0.01,jerk=1,jerk_scale=1e4' "
                        "(unspecified names keep their default)")
    p.add_argument("--optimizer", choices=("lbfgs", "adam"), default="lbfgs",
                   help="optax L-BFGS with zoom line search (default) or Adam with a cosine schedule")
    p.add_argument("--max-iter", type=int, default=60, metavar="N", help="iteration limit (default 60)")
    p.add_argument("--gtol", type=float, default=1e-5, metavar="G",
                   help="stop when |dJ/dlog(gain)| < G (default 1e-5)")
    p.add_argument("--anti-windup", action="store_true",
                   help="back-calculation anti-windup of the integrator (MODEL.md has none: off)")
    p.add_argument("--baseline", choices=("auto", "nelder-mead", "grid", "none"), default="auto",
                   help="derivative-free baseline on the same objective: Nelder-Mead (scipy), a grid "
                        "search, or none; auto: Nelder-Mead when scipy is installed, else the grid")
    p.add_argument("--grid-n", type=int, default=12, metavar="N", help="grid points per gain (default 12)")
    p.add_argument("--overwrite", action="store_true", help="write into a non-empty --out")
    return p


class _BadInput(ValueError):
    pass


class _Diverged(RuntimeError):
    pass


def _check(ok: bool, msg: str) -> None:
    if not ok:
        raise _BadInput(msg)


def _finite(x) -> bool:
    return isinstance(x, (int, float)) and math.isfinite(x)


def _validate(args):
    _check(_finite(args.yref_mm) and args.yref_mm != 0.0, f"--yref-mm must be a non-zero number, got {args.yref_mm}")
    _check(_finite(args.fc_N), f"--fc-N must be a finite number, got {args.fc_N}")
    _check(_finite(args.xmax_mm) and args.xmax_mm > 0.0, f"--xmax-mm must be positive, got {args.xmax_mm}")
    _check(_finite(args.duration_s) and args.duration_s > 0.0, f"--duration-s must be positive, got {args.duration_s}")
    _check(_finite(args.dt_s) and 0.0 < args.dt_s <= 2e-4,
           f"--dt-s must lie in (0, 2e-4] (coarser steps do not resolve a fast loop; see "
           f"identification.tuning.DT_STUDY), got {args.dt_s}")
    _check(args.robust >= 0 and args.robust != 1, f"--robust must be 0 (off) or at least 2, got {args.robust}")
    _check(args.robust == 0 or args.params is not None,
           "--robust draws parameter sets from a fit's covariance: give --params DIR/params.json")
    _check(args.max_iter >= 0, f"--max-iter must be >= 0, got {args.max_iter}")
    _check(_finite(args.gtol) and args.gtol > 0, f"--gtol must be positive, got {args.gtol}")
    _check(args.grid_n >= 2, f"--grid-n must be >= 2, got {args.grid_n}")
    _check(_finite(args.fc_ramp_s) and args.fc_ramp_s >= 0.0, f"--fc-ramp-s must be >= 0, got {args.fc_ramp_s}")
    from .tune_move import check_move_options

    check_move_options(args, _check)
    if args.fc_time_s is not None:
        _check(_finite(args.fc_time_s), f"--fc-time-s must be a finite number, got {args.fc_time_s}")
    out = Path(args.out)
    if out.exists():
        _check(out.is_dir(), f"--out {out} exists and is not a folder")
        _check(args.overwrite or not any(out.iterdir()),
               f"--out {out} exists and is not empty; pass --overwrite to write into it")


@dataclasses.dataclass(frozen=True)
class _Inputs:
    """The validated inputs of a run."""

    weights: Any
    scenario: Any
    params: Any
    """The nominal model with the run's X_max and the seed's gains."""
    batch: Any
    """Parameter sets drawn from the fit's covariance (--robust), or None."""


def _read_inputs(args) -> _Inputs:
    """Options and files to the scenario, weights and models; raises on bad input."""
    from .. import tuning as T
    from ..uncertainty.sampling import read_covariance, sample_params

    _validate(args)
    weights = T.CostWeights.parse(args.weights)
    scenario = T.StepScenario(y_step=args.yref_mm * 1e-3, duration=args.duration_s, force=args.fc_N,
                              force_time=args.fc_time_s, dt=args.dt_s, sample_dt=max(2e-4, args.dt_s),
                              anti_windup=args.anti_windup, force_ramp=args.fc_ramp_s)
    params = read_params(args.params).replace(X_max=args.xmax_mm * 1e-3, k_p=T.SEED_GAINS[0],
                                              k_i=T.SEED_GAINS[1])
    half = 0.5 * float(params.L0) * 1e3
    _check(abs(args.yref_mm) < half, f"--yref-mm {args.yref_mm} exceeds half the stroke (L0/2 = {half:g} mm)")
    batch = None
    if args.robust:
        try:
            cov = read_covariance(read_fit_document(args.params), params)
        except ValueError as exc:  # the document's defect, named with its file
            raise ParamsFileError(f"{args.params}: {exc}") from None
        batch = sample_params(params, cov, args.robust, seed=args.robust_seed)
    return _Inputs(weights, scenario, params, batch)


def run(args) -> int:
    try:
        inputs = _read_inputs(args)
    except (_BadInput, ParamsFileError, ValueError) as exc:
        return fail(PROG, str(exc), EXIT_BAD_INPUT)
    try:
        return _run(args, inputs)
    except _Diverged as exc:
        return fail(PROG, str(exc), EXIT_FAILED)


def resolve_baseline(method: str) -> str:
    """``"auto"``: Nelder-Mead when scipy (a development dependency) imports, else the grid."""
    if method != "auto":
        return method
    try:
        import scipy.optimize  # noqa: F401
    except ImportError:
        return "grid"
    return "nelder-mead"


def _clear_outputs(out: Path) -> Path:
    out.mkdir(parents=True, exist_ok=True)
    for name in OUTPUT_FILES:  # --overwrite: no stale plot of an earlier run survives
        (out / name).unlink(missing_ok=True)
    for stale in (out / "front").glob("point_*"):  # nor a front of an earlier move tuning
        stale.unlink()
    return out


def _model_source(args) -> str:
    return "nominal model (MODEL.md section 4)" if args.params is None else str(args.params)


def _announce(args, inputs: _Inputs, n_sets: int) -> None:
    sc, p = inputs.scenario, inputs.params
    status(PROG, f"{sc.y_step * 1e3:g} mm step, F_c = {sc.force:g} N, X_max = {p.X_max * 1e3:g} mm, "
                 f"{sc.duration:g} s at dt = {sc.dt:g} s; model: {_model_source(args)}"
                 + (f"; robust over {n_sets} parameter sets ({args.robust_aggregate})"
                    if inputs.batch is not None else ""))


def _seed_runs(inputs: _Inputs, evaluate, robust_cost) -> dict:
    from ..tuning.evaluate import seed_runs

    runs = seed_runs(inputs.params, inputs.scenario, evaluate, batch=inputs.batch, robust_cost=robust_cost)
    last = list(runs.values())[-1]
    if not last.finite:
        raise _Diverged(f"the simulation with the seed's gains (X_max = {last.X_max * 1e3:g} mm) did not stay finite")
    return runs


def _tune(args, fun, n_sets: int, robust: bool):
    """The gradient tuning from the seed's gains, a progress line per iteration on stderr."""
    from .. import tuning as T

    t0 = time.time()

    def progress(rec):
        print(f"iter {rec.iteration:3d}  kp={rec.kp:.5g}  ki={rec.ki:.5g}  J={rec.cost:.8g}  "
              f"|dJ/dlog k|={rec.grad_norm:.3g}  simulations={rec.simulations * n_sets}  "
              f"({time.time() - t0:.1f} s)", file=sys.stderr, flush=True)

    res = T.tune_gains(fun, np.log(np.asarray(T.SEED_GAINS)), callback=progress, optimizer=args.optimizer,
                       max_iter=args.max_iter, gtol=args.gtol)
    t_grad = time.time() - t0
    if not math.isfinite(res.cost_before):
        raise _Diverged("the closed-loop simulation with the seed's gains did not stay finite"
                        + (" on every drawn parameter set" if robust else ""))
    if not res.finite or not math.isfinite(res.cost_after):
        raise _Diverged(f"the tuning diverged at iteration {len(res.history) - 1}: {res.reason} "
                        f"(last gains k_p = {res.history[-1].kp:.4g}, k_i = {res.history[-1].ki:.4g}); "
                        "try a smaller --dt-s or other --weights")
    status(PROG, f"{res.reason} after {len(res.history) - 1} iterations, "
                 f"{res.simulations * n_sets} simulations, {t_grad:.1f} s")
    return res, t_grad


def _run_baseline(args, fun):
    """The derivative-free baseline on the same objective (None with --baseline none) and its time."""
    from .. import tuning as T

    baseline = None
    method = resolve_baseline(args.baseline)
    if args.baseline == "auto" and method == "grid":
        status(PROG, "scipy is not installed; the baseline is the grid search")
    t0 = time.time()
    if method == "nelder-mead":
        status(PROG, "Nelder-Mead baseline (scipy) on the same objective...")
        try:
            baseline = T.nelder_mead(fun, np.log(np.asarray(T.SEED_GAINS)))
        except ImportError:
            status(PROG, "scipy is not installed; falling back to the grid search")
            method = "grid"
    if method == "grid":
        status(PROG, f"grid-search baseline, {args.grid_n} x {args.grid_n} gains...")
        baseline = T.grid_search(fun, n=args.grid_n)
    return baseline, time.time() - t0


def _run(args, inputs: _Inputs) -> int:
    from .. import tuning as T
    from ..report.tune import TuningRun, comparison_table, write_outputs
    from ..tuning import evaluate as E

    t_start = time.time()
    out = _clear_outputs(Path(args.out))
    from .tune_move import run_move, wants_move

    if wants_move(args):
        return run_move(args, inputs, out, _model_source(args))
    params, scenario, weights, batch = inputs.params, inputs.scenario, inputs.weights, inputs.batch
    scales = T.CostScales.for_scenario(params, scenario)
    n_sets = 1 if batch is None else args.robust
    evaluate = E.nominal_evaluator(scenario, weights, scales)
    robust_cost = None if batch is None else E.robust_cost_function(scenario, weights, scales, args.robust_aggregate)
    fun = E.objective_function(params, scenario, weights, scales, batch, robust_cost)
    _announce(args, inputs, n_sets)

    bounds = T.travel_bounds(params, scenario)
    seeds = _seed_runs(inputs, evaluate, robust_cost)
    res, t_grad = _tune(args, fun, n_sets, batch is not None)
    tuned = E.tuned_run(params, scenario, evaluate, res.kp, res.ki)
    if not tuned.finite:
        raise _Diverged("the simulation with the tuned gains did not stay finite")
    baseline, t_base = _run_baseline(args, fun)
    robust = None if batch is None else E.robust_spread(batch, scenario, weights, scales, (res.kp, res.ki))

    record = TuningRun(model=_model_source(args), params=params, scenario=scenario, weights=weights, bounds=bounds,
                       seeds=seeds, result=res, tuned=tuned, baseline=baseline, optimizer=args.optimizer,
                       gradient_wall_s=t_grad, baseline_wall_s=t_base, n_sets=n_sets, robust=robust,
                       robust_aggregate=args.robust_aggregate, robust_seed=args.robust_seed)
    doc, plots = write_outputs(record, out)
    print(comparison_table(doc))
    status(PROG, f"wrote {out}/gains.json, report.md and {len(plots)} plots in {time.time() - t_start:.0f} s")
    return EXIT_OK
