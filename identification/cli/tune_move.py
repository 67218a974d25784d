"""``ieha tune --move-mm D --reference step|minjerk|scurve [--jerk-max J] [--pareto N]``:
the gains (k_p, k_i, k_ff) and the reference's shape tuned together (issue 27).

`identification.cli.tune` hands a run here when ``--reference`` is not ``step`` or
``--jerk-max`` or ``--pareto`` is given (its default, a step without a limit, stays the
v1 tuning). The move is sampled at 10 kHz (the reference CSVs' grid); a force step
(``--fc-N``) starts by default at 0.1 s, during the move. Progress on stderr, the table
of gradient tuning against Nelder-Mead on stdout; the files come from
`identification.report.tune_move`.
"""

from __future__ import annotations

import dataclasses
import math
import sys
import time
from pathlib import Path

import numpy as np

from .common import EXIT_FAILED, EXIT_OK, fail, status

PROG = "ieha tune"
MOVE_FORCE_TIME = 0.1
"""Default start of the force step of a move [s]: during it."""


def wants_move(args) -> bool:
    """Whether the run is a move tuning (else the v1 step tuning of `identification.cli.tune`)."""
    return args.reference != "step" or args.jerk_max is not None or args.pareto > 0


def check_move_options(args, check) -> None:
    """Validate the move options with ``check(ok, message)``."""
    if args.jerk_max is not None:
        check(math.isfinite(args.jerk_max) and args.jerk_max > 0, f"--jerk-max must be positive, got {args.jerk_max}")
    check(args.pareto >= 0 and args.pareto != 1, f"--pareto must be 0 (off) or at least 2 points, got {args.pareto}")
    lo, hi = parse_range(args.pareto_jerk)
    check(0 < lo < hi, f"--pareto-jerk must be LO,HI with 0 < LO < HI, got {args.pareto_jerk!r}")
    check(args.baseline_max_evals >= 1, f"--baseline-max-evals must be >= 1, got {args.baseline_max_evals}")


def parse_range(text: str) -> tuple[float, float]:
    try:
        lo, hi = (float(s) for s in text.split(","))
    except ValueError:
        return math.nan, math.nan
    return lo, hi


def _problem(args, inputs):
    from ..tuning.motion import MoveProblem

    sc = inputs.scenario
    sample = min(1e-4, max(sc.dt, 1e-5))
    changes = dict(sample_dt=max(sample, sc.dt), force_ramp=args.fc_ramp_s)
    if sc.force and args.fc_time_s is None:
        changes["force_time"] = MOVE_FORCE_TIME
    sc = sc.replace(**changes)
    return MoveProblem(sc, args.reference, args.jerk_max, inputs.weights)


def _progress(t0, label):
    def cb(rec):
        print(f"{label}iter {rec.iteration:3d}  J={rec.cost:.8g}  |dJ/dtheta|={rec.grad_norm:.3g}  "
              f"simulations={rec.simulations}  ({time.time() - t0:.1f} s)", file=sys.stderr, flush=True)
    return cb


def _comparisons(args, inputs, problem):
    """The seed's gains and today's step tuning (v1 search) on the step of the same move."""
    import jax.numpy as jnp

    from .. import tuning as T
    from ..tuning.front import evaluate_move
    from ..tuning.motion import MoveProblem

    step = MoveProblem(problem.scenario, "step", None, inputs.weights)
    p = inputs.params
    seed_tr, seed_m = evaluate_move(step.theta(*T.SEED_GAINS, 0.0, []), p, step)
    status(PROG, "today's step tuning (v1) on the same move, for comparison...")
    fun = T.make_objective(p, problem.scenario.replace(), inputs.weights)
    res = T.tune_gains(fun, np.log(np.asarray(T.SEED_GAINS)), max_iter=args.max_iter, gtol=args.gtol)
    tr, m = evaluate_move(jnp.log(jnp.asarray([res.kp, res.ki])), p, step)
    return (seed_m, seed_tr), (res.kp, res.ki, m, tr, res.simulations)


def _main_and_front(args, inputs, problem):
    from ..tuning.front import jerk_limits, point_from_theta, tune_front
    from ..tuning.motion import initial_theta, make_move_objective
    from ..tuning.move_search import tune_move

    opts = dict(max_iter=args.max_iter)
    batch = inputs.batch
    t0 = time.time()
    front = []
    if args.pareto:
        limits = jerk_limits(args.pareto, *parse_range(args.pareto_jerk))
        front = tune_front(inputs.params, problem, limits, batch=batch, robust=args.robust_aggregate,
                           callback=lambda J, rec: _progress(t0, f"[jerk <= {J:.0f}] ")(rec), **opts)
        for p in front:
            status(PROG, f"jerk <= {p.jerk_limit:.0f}: settling {p.settling_time * 1e3:.1f} ms, peak jerk "
                         f"{p.peak_jerk:.0f} m/s^3, overshoot {p.metrics['overshoot']:.2f} %, "
                         f"{p.result.simulations} simulations ({p.result.reason})")
        ok = [p for p in front if problem.jerk_max is None or p.peak_jerk <= problem.jerk_max]
        main = min(ok or front, key=lambda p: p.settling_time)
        return main, front
    fun = make_move_objective(inputs.params if batch is None else batch, problem, robust=args.robust_aggregate)
    res = tune_move(fun, initial_theta(problem, inputs.params), callback=_progress(t0, ""), **opts)
    main = point_from_theta(res.theta, inputs.params, problem, res, wall_s=time.time() - t0)
    status(PROG, f"{res.reason} after {len(res.history) - 1} iterations, {res.simulations} simulations")
    return main, front


def _baselines(args, inputs, problem, points):
    from ..tuning.front import nelder_mead_move

    if args.baseline in ("none", "grid"):
        if args.baseline == "grid":
            status(PROG, "a move's baseline is Nelder-Mead (a grid over 4-6 coordinates is not affordable); none run")
        return []
    try:
        import scipy.optimize  # noqa: F401
    except ImportError:
        status(PROG, "scipy is not installed; no baseline")
        return []
    out = []
    for p in points:
        prob = dataclasses.replace(problem, jerk_max=p.jerk_limit)
        status(PROG, f"Nelder-Mead baseline at jerk <= {p.jerk_limit}: up to {args.baseline_max_evals} simulations...")
        out.append(nelder_mead_move(inputs.params, prob, max_evals=args.baseline_max_evals))
    return out


def run_move(args, inputs, out: Path, model: str) -> int:
    """The move tuning of ``args`` (validated) into ``out`` (cleared)."""
    from .. import tuning as T
    from ..report.tune_move import MoveRun, front_table, write_move_outputs
    from ..tuning.bounds import top_speed
    from ..tuning.front import reach_time_bound

    t_start = time.time()
    problem = _problem(args, inputs)
    sc = problem.scenario
    status(PROG, f"{sc.y_step * 1e3:g} mm move, reference {problem.kind}, jerk limit "
                 f"{problem.jerk_max if problem.jerk_max else 'none'}"
                 + (f", front of {args.pareto} points over {args.pareto_jerk} m/s^3" if args.pareto else "")
                 + f"; F_c = {sc.force:g} N; X_max = {inputs.params.X_max * 1e3:g} mm; {sc.duration:g} s at "
                   f"dt = {sc.dt:g} s, samples every {sc.sample_dt:g} s; model: {model}")
    bounds = T.travel_bounds(inputs.params, sc)
    seed, step_tuned = _comparisons(args, inputs, problem)
    main, front = _main_and_front(args, inputs, problem)
    if not main.metrics:
        return fail(PROG, "the simulation with the tuned gains did not stay finite", EXIT_FAILED)
    baselines = _baselines(args, inputs, problem, front or [main])
    v_top = top_speed(inputs.params, 0.0)
    reach = {p.jerk_limit: reach_time_bound(sc.y_step, v_top, p.jerk_limit)
             for p in (front or [main]) if p.jerk_limit is not None}
    run = MoveRun(model=model, params=inputs.params, problem=problem, bounds=bounds, main=main, front=front,
                  baselines=baselines, seed=seed, step_tuned=step_tuned, reach_bounds=reach,
                  n_sets=1 if inputs.batch is None else args.robust, robust_aggregate=args.robust_aggregate)
    doc, plots = write_move_outputs(run, out)
    print(front_table(doc))
    status(PROG, f"wrote {out}/gains.json, report.md, {1 + len(front)} reference CSVs and {len(plots)} plots "
                 f"in {time.time() - t_start:.0f} s")
    return EXIT_OK
