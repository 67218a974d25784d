"""``ieha tune``: PI gains by gradient descent on the closed-loop simulation (issue 4).

    ieha tune [--params DIR/params.json] --out DIR [--yref-mm V] [--fc-N V]
              [--xmax-mm V] [--duration-s V] [--robust N] [--weights ...] [--overwrite]

Defaults: a 10 mm step, no external force, X_max = 1 mm, 2 s, the nominal model of
MODEL.md when no ``--params``. Writes ``DIR/gains.json``, ``DIR/report.md`` and the
plots ``DIR/step_response.png``, ``DIR/cost_history.png`` (and ``DIR/landscape.png``
with the grid-search baseline, ``DIR/robust.png`` with ``--robust``). A progress line
per iteration goes to stderr; the comparison with the derivative-free baseline to
stdout. Exit codes: 0 success, 1 a simulation that did not stay finite, 2 bad input.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import numpy as np

from ..params_io import ParamsFileError, read_fit_document, read_params, write_json_atomic, write_text_atomic

PROG = "ieha tune"
OUTPUT_FILES = ("gains.json", "report.md", "step_response.png", "cost_history.png", "landscape.png",
                "robust.png", "disturbance.png")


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
    p.add_argument("--yref-mm", type=float, default=10.0, metavar="V", help="position step [mm] (default 10)")
    p.add_argument("--fc-N", dest="fc_N", type=float, default=0.0, metavar="V",
                   help="external force step F_c [N], opposing positive motion (default 0: none)")
    p.add_argument("--fc-time-s", type=float, default=None, metavar="T",
                   help="time of the force step [s] (default: half the duration)")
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


def _err(msg: str) -> None:
    print(f"{PROG}: error: {msg}", file=sys.stderr)


def _info(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


class _BadInput(ValueError):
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
    if args.fc_time_s is not None:
        _check(_finite(args.fc_time_s), f"--fc-time-s must be a finite number, got {args.fc_time_s}")
    out = Path(args.out)
    if out.exists():
        _check(out.is_dir(), f"--out {out} exists and is not a folder")
        _check(args.overwrite or not any(out.iterdir()),
               f"--out {out} exists and is not empty; pass --overwrite to write into it")


def run(args) -> int:
    from .. import tuning as T
    from ..sampling import read_covariance, sample_params

    try:
        _validate(args)
        weights = T.CostWeights.parse(args.weights)
        scenario = T.StepScenario(y_step=args.yref_mm * 1e-3, duration=args.duration_s, force=args.fc_N,
                                  force_time=args.fc_time_s, dt=args.dt_s, sample_dt=max(2e-4, args.dt_s),
                                  anti_windup=args.anti_windup)
        params = read_params(args.params).replace(X_max=args.xmax_mm * 1e-3, k_p=T.SEED_GAINS[0],
                                                  k_i=T.SEED_GAINS[1])
        half = 0.5 * float(params.L0) * 1e3
        _check(abs(args.yref_mm) < half, f"--yref-mm {args.yref_mm} exceeds half the stroke (L0/2 = {half:g} mm)")
        batch = None
        if args.robust:
            cov = read_covariance(read_fit_document(args.params), params)
            batch = sample_params(params, cov, args.robust, seed=args.robust_seed)
    except (_BadInput, ParamsFileError, ValueError) as exc:
        _err(str(exc))
        return 2
    try:
        return _run(args, T, scenario, weights, params, batch)
    except _Diverged as exc:
        _err(str(exc))
        return 1


class _Diverged(RuntimeError):
    pass


def resolve_baseline(method: str) -> str:
    """``"auto"``: Nelder-Mead when scipy (a development dependency) imports, else the grid."""
    if method != "auto":
        return method
    try:
        import scipy.optimize  # noqa: F401
    except ImportError:
        return "grid"
    return "nelder-mead"


def _run(args, T, scenario, weights, params, batch) -> int:
    import jax
    import jax.numpy as jnp

    t_start = time.time()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    for name in OUTPUT_FILES:  # --overwrite: no stale plot of an earlier run survives
        (out / name).unlink(missing_ok=True)
    scales = T.CostScales.for_scenario(params, scenario)
    n_sets = 1 if batch is None else args.robust
    seed_x = np.log(np.asarray(T.SEED_GAINS))

    # One compiled evaluator for every nominal run (seed, X_max variants, tuned): the
    # gains and X_max are traced leaves of Params, so it compiles once.
    @jax.jit
    def evaluate(p):
        tr = T.simulate_step(p, scenario)
        J = T.total_cost(T.cost_terms(tr, scales), weights)
        return tr, jnp.where(tr.finite, J, jnp.inf)

    if batch is None:
        fun = T.make_objective(params, scenario, weights, scales=scales)
        robust_cost = None
    else:
        robust_cost = jax.jit(lambda b, lg: T.make_objective(b, scenario, weights, scales=scales,
                                                              robust=args.robust_aggregate)(lg))
        fun = lambda lg: robust_cost(batch, lg)  # noqa: E731
    source = "nominal model (MODEL.md section 4)" if args.params is None else str(args.params)
    _info(f"{PROG}: {scenario.y_step * 1e3:g} mm step, F_c = {scenario.force:g} N, X_max = "
          f"{params.X_max * 1e3:g} mm, {scenario.duration:g} s at dt = {scenario.dt:g} s; model: {source}"
          + (f"; robust over {n_sets} parameter sets ({args.robust_aggregate})" if batch is not None else ""))

    # --- bound and the seed's gains ------------------------------------------------------
    bounds = T.travel_bounds(params, scenario)
    sims = {}
    for label, xmax in (("seed", float(params.X_max)), ("seed_xmax_1mm", 1e-3), ("seed_xmax_1.5mm", 1.5e-3)):
        if label != "seed" and math.isclose(xmax, float(params.X_max)):
            continue
        p = params.replace(X_max=xmax)
        tr, cost = evaluate(p)
        if not bool(tr.finite):
            raise _Diverged(f"the simulation with the seed's gains (X_max = {xmax * 1e3:g} mm) did not stay finite")
        if batch is not None:
            cost = robust_cost(batch.replace(X_max=xmax), jnp.asarray(seed_x))
        sims[label] = dict(traj=tr, X_max=xmax, cost=float(cost), metrics=T.trajectory_metrics(tr, scenario))

    # --- gradient tuning --------------------------------------------------------------
    t0 = time.time()

    def progress(rec):
        _info(f"iter {rec.iteration:3d}  kp={rec.kp:.5g}  ki={rec.ki:.5g}  J={rec.cost:.8g}  "
              f"|dJ/dlog k|={rec.grad_norm:.3g}  simulations={rec.simulations * n_sets}  "
              f"({time.time() - t0:.1f} s)")

    res = T.tune_gains(fun, seed_x, callback=progress, optimizer=args.optimizer, max_iter=args.max_iter,
                       gtol=args.gtol)
    t_grad = time.time() - t0
    if not math.isfinite(res.cost_before):
        raise _Diverged("the closed-loop simulation with the seed's gains did not stay finite"
                        + (" on every drawn parameter set" if batch is not None else ""))
    if not res.finite or not math.isfinite(res.cost_after):
        raise _Diverged(f"the tuning diverged at iteration {len(res.history) - 1}: {res.reason} "
                        f"(last gains k_p = {res.history[-1].kp:.4g}, k_i = {res.history[-1].ki:.4g}); "
                        "try a smaller --dt-s or other --weights")
    _info(f"{PROG}: {res.reason} after {len(res.history) - 1} iterations, "
          f"{res.simulations * n_sets} simulations, {t_grad:.1f} s")
    tuned_tr, tuned_nominal_cost = evaluate(params.replace(k_p=res.kp, k_i=res.ki))
    if not bool(tuned_tr.finite):
        raise _Diverged("the simulation with the tuned gains did not stay finite")
    tuned_metrics = T.trajectory_metrics(tuned_tr, scenario)
    tuned_nominal_cost = float(tuned_nominal_cost)

    # --- derivative-free baseline -----------------------------------------------------
    baseline = None
    method = resolve_baseline(args.baseline)
    if args.baseline == "auto" and method == "grid":
        _info(f"{PROG}: scipy is not installed; the baseline is the grid search")
    t0 = time.time()
    if method == "nelder-mead":
        _info(f"{PROG}: Nelder-Mead baseline (scipy) on the same objective...")
        try:
            baseline = T.nelder_mead(fun, seed_x)
        except ImportError:
            _info(f"{PROG}: scipy is not installed; falling back to the grid search")
            method = "grid"
    if method == "grid":
        _info(f"{PROG}: grid-search baseline, {args.grid_n} x {args.grid_n} gains...")
        baseline = T.grid_search(fun, n=args.grid_n)
    t_base = time.time() - t0

    # --- robust spread ----------------------------------------------------------------
    robust = None
    if batch is not None:
        robust = _robust_spread(T, batch, n_sets, scenario, weights, scales, res)

    # --- outputs ----------------------------------------------------------------------
    doc = _gains_doc(T, args, source, scenario, weights, bounds, sims, res, tuned_metrics, tuned_nominal_cost,
                     baseline, t_grad, t_base, n_sets, robust)
    write_json_atomic(out / "gains.json", doc)
    plots = plot_step_responses(out / "step_response.png", scenario, bounds,
                                [("seed", sims["seed"]["traj"], float(params.X_max)),
                                 *([("seed_xmax_1.5mm", sims["seed_xmax_1.5mm"]["traj"], 1.5e-3)]
                                   if "seed_xmax_1.5mm" in sims else []),
                                 ("tuned", tuned_tr, float(params.X_max))],
                                params=params, kp=res.kp, ki=res.ki)
    plots = [plots, plot_cost_history(out / "cost_history.png", res, baseline, n_sets=n_sets)]
    if baseline is not None and baseline.grid is not None:
        plots.append(plot_landscape(out / "landscape.png", baseline, res))
    if scenario.force:
        plots.append(plot_disturbance(out / "disturbance.png", scenario, tuned_tr, kp=res.kp, ki=res.ki,
                                      S_v=float(params.S_v)))
    if robust is not None:
        plots.append(plot_robust(out / "robust.png", robust, scenario))
    write_text_atomic(out / "report.md", render_report(doc, [Path(p).name for p in plots]))

    # --- the comparison on stdout -----------------------------------------------------
    print(comparison_table(doc))
    _info(f"{PROG}: wrote {out}/gains.json, report.md and {len(plots)} plots in {time.time() - t_start:.0f} s")
    return 0


def _robust_spread(T, batch, n, scenario, weights, scales, res):
    """Costs and step responses of the seed's and the tuned gains on every parameter set."""
    import jax
    import jax.numpy as jnp

    def one(p, lg):
        p = T.with_gains(p, lg)
        tr = T.simulate_step(p, scenario)
        J = T.total_cost(T.cost_terms(tr, scales), weights)
        return J, tr.state.Y, tr.finite

    axes = type(batch)(**{k: (0 if np.ndim(v) > 0 else None) for k, v in batch.as_dict().items()})
    f = jax.jit(jax.vmap(one, in_axes=(axes, None)))
    out = {"t": scenario.times()}
    for label, gains in (("seed", T.SEED_GAINS), ("tuned", (res.kp, res.ki))):
        J, Y, fin = f(batch, jnp.log(jnp.asarray(gains)))
        Y = np.asarray(Y)
        ms = [T.step_metrics(out["t"], Y[i], scenario.y_step, t_end=min(scenario.t_force, scenario.duration))
              for i in range(n)]
        out[label] = dict(cost=np.asarray(J), Y=Y, finite=np.asarray(fin), metrics=ms)
    return out


# --------------------------------------------------------------------------------------
# gains.json
# --------------------------------------------------------------------------------------
def _json_num(x):
    x = float(x)
    return x if math.isfinite(x) else None


def _json_metrics(m: dict) -> dict:
    return {k: _json_num(v) for k, v in m.items()}


def _gains_doc(T, args, source, scenario, weights, bounds, sims, res, tuned_metrics, tuned_nominal_cost, baseline,
               t_grad, t_base, n_sets, robust) -> dict:
    seeds = {}
    for label, s in sims.items():
        name = "seed_xmax_%gmm" % (s["X_max"] * 1e3)
        seeds[name] = {"kp": T.SEED_GAINS[0], "ki": T.SEED_GAINS[1], "X_max": s["X_max"],
                       "objective": _json_num(s["cost"]), "simulations": n_sets, "metrics": _json_metrics(s["metrics"])}
    doc = {
        "kp": res.kp,
        "ki": res.ki,
        "units": {"kp": "m/m (m of spool per m of error)", "ki": "1/s (m of spool per m s of integrated error)",
                  **{f"metrics.{k}": u for k, u in T.METRIC_UNITS.items()}},
        "objective": {
            "before": _json_num(res.cost_before),
            "after": _json_num(res.cost_after),
            "definition": "J = track*ITAE + overshoot*J_os + effort*J_effort + jerk*J_jerk "
                          "(identification/tuning.py docstring)",
            "weights": weights.as_dict(),
            "robust": None if n_sets == 1 else {"sets": n_sets, "aggregate": args.robust_aggregate,
                                                "seed": args.robust_seed},
            "after_nominal_model": _json_num(tuned_nominal_cost),
        },
        "metrics": {"seed": _json_metrics(sims["seed"]["metrics"]), "tuned": _json_metrics(tuned_metrics)},
        "bound": _json_metrics(bounds),
        "baselines": seeds,
        "optimizer": {
            "method": args.optimizer, "iterations": len(res.history) - 1, "evaluations": res.simulations,
            "simulations": res.simulations * n_sets, "converged": res.converged, "reason": res.reason,
            "wall_time_s": round(t_grad, 2),
            "history": [{"iteration": r.iteration, "kp": r.kp, "ki": r.ki, "objective": _json_num(r.cost),
                         "grad_norm": _json_num(r.grad_norm), "simulations": r.simulations * n_sets}
                        for r in res.history],
        },
        "scenario": {"yref_m": scenario.y_step, "duration_s": scenario.duration, "fc_N": scenario.force,
                     "fc_time_s": scenario.t_force if scenario.force else None, "fc_ramp_s": scenario.force_ramp,
                     "X_max_m": float(sims["seed"]["X_max"]), "dt_s": scenario.dt, "sample_dt_s": scenario.sample_dt,
                     "anti_windup": scenario.anti_windup},
        "model": source,
    }
    if baseline is not None:
        doc["baselines"][baseline.method] = {
            "kp": baseline.kp, "ki": baseline.ki, "objective": _json_num(baseline.cost),
            "simulations": baseline.simulations * n_sets, "wall_time_s": round(t_base, 2),
            "trace": [_json_num(v) for v in baseline.trace]}
    if robust is not None:
        doc["robust"] = {
            label: {"objective_mean": _json_num(np.mean(r["cost"])), "objective_max": _json_num(np.max(r["cost"])),
                    "settling_time_max": _json_num(max(m["settling_time"] for m in r["metrics"])),
                    "overshoot_max": _json_num(max(m["overshoot"] for m in r["metrics"])),
                    "all_finite": bool(np.all(r["finite"]))}
            for label, r in ((k, robust[k]) for k in ("seed", "tuned"))}
    return doc


# --------------------------------------------------------------------------------------
# Text
# --------------------------------------------------------------------------------------
def _fmt(x, unit: str = "", digits: int = 4) -> str:
    """A number for a table cell (the unit is in the column header); ``unit`` "s" marks a
    time, whose None (inf) reads "not settled"."""
    if x is None:
        return "not settled" if unit == "s" else "n/a"
    return f"{x:.{digits}g}"


def comparison_table(doc: dict) -> str:
    """Gradient tuning against the baselines: gains, objective, simulations; then the metrics."""
    rows = []
    for k, v in doc["baselines"].items():
        name = (f"seed gains, X_max = {v['X_max'] * 1e3:g} mm" if k.startswith("seed") else f"{k} search")
        rows.append((name, v["kp"], v["ki"], v["objective"], v["simulations"]))
    o = doc["optimizer"]
    rows.append((f"gradient ({o['method']}, forward mode)", doc["kp"], doc["ki"], doc["objective"]["after"],
                 o["simulations"]))
    w = max(len(r[0]) for r in rows)
    lines = [f"{'method':<{w}}  {'k_p [m/m]':>11}  {'k_i [1/s]':>11}  {'objective':>14}  {'simulations':>11}"]
    for name, kp, ki, J, n in rows:
        lines.append(f"{name:<{w}}  {kp:>11.5g}  {ki:>11.5g}  {('%.9g' % J) if J is not None else '-':>14}  {n:>11d}")
    m_s, m_t, b = doc["metrics"]["seed"], doc["metrics"]["tuned"], doc["bound"]
    lines += ["", f"{'metric':<24}  {'seed':>11}  {'tuned':>11}  {'fastest':>11}"]
    keys = [("rise_time", "s", 1, "bang_rise_time"), ("settling_time", "s", 1, "bang_reach_time"),
            ("overshoot", "%", 1, None), ("steady_state_error", "mm", 1e3, None),
            ("peak_jerk", "m/s^3", 1, None), ("peak_X", "mm", 1e3, None)]
    if "disturbance_peak" in m_t:
        keys += [("disturbance_peak", "mm", 1e3, None), ("recovery_time", "s", 1, None)]

    def f(v, scale):
        return "inf" if v is None else f"{v * scale:.4g}"

    for key, unit, scale, bkey in keys:
        lines.append(f"{key + ' [' + unit + ']':<24}  {f(m_s.get(key), scale):>11}  {f(m_t.get(key), scale):>11}  "
                     f"{f(b.get(bkey), scale) if bkey else '':>11}")
    lines.append(f"fastest: the barrel on its end stop from t = 0 (simulated); travel at top speed "
                 f"{b['top_speed'] * 1e3:.4g} mm/s takes {b['min_travel_time']:.4g} s")
    return "\n".join(lines)


def render_report(doc: dict, plots: list[str]) -> str:
    """The markdown report of a tuning run (numbers from ``doc``, the gains.json document)."""
    o, ob, b = doc["optimizer"], doc["objective"], doc["bound"]
    ms, mt = doc["metrics"]["seed"], doc["metrics"]["tuned"]
    sc = doc["scenario"]
    lines = [
        "# PI gain tuning (`ieha tune`)",
        "",
        f"Model: {doc['model']}. Scenario: a {sc['yref_m'] * 1e3:g} mm position step at t = 0"
        + (f", then a {sc['fc_N']:g} N force step at {sc['fc_time_s']:g} s" if sc["fc_N"] else ", no external force")
        + f"; X_max = {sc['X_max_m'] * 1e3:g} mm; {sc['duration_s']:g} s simulated at dt = {sc['dt_s']:g} s "
        f"(SDIRK2), the cost sampled every {sc['sample_dt_s'] * 1e3:g} ms.",
        "",
        "Gains are read in SI units (issue 5): X = k_p e + k_i z, e in m, z in m s.",
        "",
        "## Result",
        "",
        "| | k_p [m/m] | k_i [1/s] | objective J |",
        "|---|---:|---:|---:|",
        f"| seed (section 3.3) | 0.01 | 0.3 | {_fmt(ob['before'], digits=6)} |",
        f"| tuned ({o['method']}) | {doc['kp']:.5g} | {doc['ki']:.5g} | {_fmt(ob['after'], digits=6)} |",
        "",
    ]
    if ob["robust"]:
        r = ob["robust"]
        lines += [f"The objective is the {r['aggregate']} over {r['sets']} parameter sets drawn from the fit's "
                  f"covariance (u ~ N(u_hat, cov) in the fitted coordinates, seed {r['seed']}); on the fitted "
                  f"model alone the tuned gains score {_fmt(ob['after_nominal_model'], digits=6)}.", ""]
    if doc["ki"] < 1e-3 * max(doc["kp"], 1e-12) and not sc["fc_N"]:
        lines += ["The integral gain went to (numerically) zero: without a load the plant (pump flow into the "
                  "actuator) is an integrator, so a proportional law already has no steady-state error, and "
                  "any integral action only adds overshoot. Give `--fc-N` to tune against a load step.", ""]
    lines += [
        "## Step response",
        "",
        "| metric | seed | tuned | fastest possible |",
        "|---|---:|---:|---:|",
        f"| 10-90 % rise time [s] | {_fmt(ms['rise_time'], 's')} | {_fmt(mt['rise_time'], 's')} | {_fmt(b.get('bang_rise_time'), 's')} |",
        f"| 2 % settling time [s] | {_fmt(ms['settling_time'], 's')} | {_fmt(mt['settling_time'], 's')} | {_fmt(b.get('bang_reach_time'), 's')} |",
        f"| first entry in the 2 % band [s] | {_fmt(ms['reach_time'], 's')} | {_fmt(mt['reach_time'], 's')} | {_fmt(b.get('bang_reach_time'), 's')} |",
        f"| travel to Y_ref [s] | | | {_fmt(b['min_travel_time'], 's')} (at v_max), {_fmt(b.get('bang_travel_time'), 's')} (E = E_max from t = 0) |",
        f"| overshoot [%] | {_fmt(ms['overshoot'], digits=3)} | {_fmt(mt['overshoot'], digits=3)} | 0 |",
        f"| steady-state error [mm] | {_fmt(_mm(ms['steady_state_error']), digits=3)} | {_fmt(_mm(mt['steady_state_error']), digits=3)} | |",
        f"| peak jerk [m/s^3] | {_fmt(ms['peak_jerk'])} | {_fmt(mt['peak_jerk'])} | |",
        f"| peak X [mm] | {_fmt(_mm(ms['peak_X']))} | {_fmt(_mm(mt['peak_X']))} | {sc['X_max_m'] * 1e3:g} (X_max) |",
    ]
    if "disturbance_peak" in mt:
        lines += [
            f"| force step: peak deviation [mm] | {_fmt(_mm(ms['disturbance_peak']))} | {_fmt(_mm(mt['disturbance_peak']))} | |",
            f"| force step: 2 % recovery [s] | {_fmt(ms['recovery_time'], 's')} | {_fmt(mt['recovery_time'], 's')} | |",
        ]
    lines += [
        "",
        f"Bound: with the barrel held at E_max the steady delivered flow against the load pressure, divided by "
        f"S_v, gives the top speed v_max = {b['top_speed'] * 1e3:.4g} mm/s (MODEL.md section 3; `tuning.top_speed`), "
        f"so no controller travels the step in less than |DY|/v_max = {b['min_travel_time']:.4g} s. The last "
        "column is the simulated fastest travel, the barrel on its end stop from t = 0 (open loop, "
        "`tuning.bang_response`): a closed loop starting from E = 0 cannot enter the 2 % band sooner. Its rise "
        "time is a reference rather than a bound: any response saturated between 10 % and 90 % travels at the "
        "same top speed (the stop's compliance lets E exceed E_max by 0.29 %, and the start transient's "
        "compressed oil adds ~0.1 %), so it matches it to a few tenths of a percent."
        + (" Settling is measured up to the force step." if sc["fc_N"] else ""),
        "",
    ]
    if ms.get("peak_jerk") and mt.get("peak_jerk"):
        ratio = mt["peak_jerk"] / ms["peak_jerk"]
        lines += [
            f"Peak jerk: the tuned gains' is {ratio:.2g} times the seed's. It is the start of the travel: the "
            "valve opens at once, E reaches its stop within ~2 ms and the payload's acceleration rings at the "
            "hydraulic resonance; only a slower start (a smaller k_p e(0)) lowers it. Raise `--weights jerk=...` "
            "to trade settling time for smoothness.",
            "",
        ]
    base = doc["baselines"]
    s1, s15 = base.get("seed_xmax_1mm"), base.get("seed_xmax_1.5mm")
    if s1 and s15 and s1["objective"] == s15["objective"]:
        lines += [
            f"With the seed's gains the command peaks at {ms['peak_X'] * 1e3:.2g} mm, below both saturations, so "
            "X_max = 1 mm and 1.5 mm give the same response: under the SI reading of the gains (issue 5) this "
            "model does not show the seed's difference between its Figs. 7 and 8 (about 400 ms against 100 ms).",
            "",
        ]
    lines += [
        "## Baselines",
        "",
        "| method | k_p [m/m] | k_i [1/s] | X_max [mm] | objective J | simulations |",
        "|---|---:|---:|---:|---:|---:|",
    ]
    for k, v in doc["baselines"].items():
        xm = v.get("X_max", sc["X_max_m"]) * 1e3
        lines.append(f"| {k} | {v['kp']:.5g} | {v['ki']:.5g} | {xm:g} | {_fmt(v['objective'], digits=8)} | {v['simulations']} |")
    lines.append(f"| gradient ({o['method']}, forward mode) | {doc['kp']:.5g} | {doc['ki']:.5g} | {sc['X_max_m'] * 1e3:g} "
                 f"| {_fmt(ob['after'], digits=8)} | {o['simulations']} |")
    lines += [
        "",
        f"Gradient tuning: {o['iterations']} iterations, {o['simulations']} simulations (each with its two "
        f"forward-mode tangents, which cost about as much as a forward run), {o['wall_time_s']:g} s including compilation; "
        f"stopped on: {o['reason']}. The baselines' simulations are forward runs without gradients. The seed "
        "rows with another X_max are scored with the same weights and normalisations.",
        "",
    ]
    if "robust" in doc:
        r = doc["robust"]
        lines += ["## Robustness over the drawn parameter sets", "",
                  "| gains | mean J | worst J | worst settling [s] | worst overshoot [%] |", "|---|---:|---:|---:|---:|"]
        for k in ("seed", "tuned"):
            lines.append(f"| {k} | {_fmt(r[k]['objective_mean'])} | {_fmt(r[k]['objective_max'])} | "
                         f"{_fmt(r[k]['settling_time_max'], 's')} | {_fmt(r[k]['overshoot_max'])} |")
        lines.append("")
    lines += ["## Plots", ""]
    captions = {
        "step_response.png": "Step responses, seed's gains against tuned gains: position Y, spool command X, "
                             "eccentricity E, load pressure P_v, payload jerk; right column: the first instants.",
        "cost_history.png": "Objective per iteration, and the best objective against the number of simulations "
                            "for gradient tuning and the derivative-free baseline.",
        "landscape.png": "The objective over the gains (grid search) with the optimiser's path.",
        "robust.png": "Position responses on every drawn parameter set.",
        "disturbance.png": "Rejection of the force step by the tuned gains: position error, spool command, "
                           "eccentricity and load pressure around the step.",
    }
    for p in plots:
        lines += [f"![{p}]({p})", "", captions.get(p, ""), ""]
    return "\n".join(lines)


def _mm(x):
    return None if x is None else x * 1e3


# --------------------------------------------------------------------------------------
# Plots
# --------------------------------------------------------------------------------------
_STYLE = {
    "seed": dict(color="#d95f02", lw=1.2, label="seed gains", zorder=3),
    "seed_xmax_1.5mm": dict(color="#7570b3", lw=1.1, ls="--", label="seed gains, X_max = 1.5 mm"),
    "tuned": dict(color="#1b9e77", lw=1.6, label="tuned gains", zorder=2),
}


def _mpl():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    plt.rcParams.update({
        "font.size": 9, "axes.titlesize": 9, "axes.labelsize": 9, "legend.fontsize": 8,
        "xtick.labelsize": 8, "ytick.labelsize": 8, "axes.spines.top": False, "axes.spines.right": False,
        "axes.grid": True, "grid.alpha": 0.25, "grid.linewidth": 0.6, "savefig.dpi": 200,
    })
    return plt


def _coincide(tr_a, tr_b) -> bool:
    ya, yb = np.asarray(tr_a.state.Y), np.asarray(tr_b.state.Y)
    xa, xb = np.asarray(tr_a.X), np.asarray(tr_b.X)
    return ya.shape == yb.shape and np.allclose(ya, yb, rtol=0, atol=1e-9) and np.allclose(xa, xb, rtol=0, atol=1e-9)


def plot_step_responses(path, scenario, bounds, runs, *, params, kp, ki):
    """Y, X, E, P_v and jerk of each run [(label, trajectory, X_max)]: the whole record and,
    when the record is long, a zoom on the first instants."""
    plt = _mpl()
    # A run identical to the seed's (X_max does not bind) is drawn once, with both labels.
    seed = next(r for r in runs if r[0] == "seed")
    merged = []
    for label, tr, xmax in runs:
        if label == "seed_xmax_1.5mm" and _coincide(tr, seed[1]):
            merged.append(("seed", None, xmax))
            continue
        merged.append((label, tr, xmax))
    seed_xmaxes = [xm for lab, _, xm in merged if lab == "seed"]
    runs = [r for r in merged if r[1] is not None]

    t_zoom = min(scenario.duration, max(0.05, 2.2 * bounds["min_travel_time"]))
    zoom = t_zoom < 0.6 * scenario.duration
    ncol = 2 if zoom else 1
    fig, axes = plt.subplots(5, ncol, figsize=(9.0 if zoom else 6.4, 9.0), sharex="col", squeeze=False,
                             gridspec_kw=dict(width_ratios=(1.6, 1.0) if zoom else (1.0,), hspace=0.1, wspace=0.2))
    dy = scenario.y_step * 1e3
    sgn = 1.0 if dy > 0 else -1.0
    windows = (scenario.duration, t_zoom) if zoom else (scenario.duration,)
    handles = []
    for col, tmax in enumerate(windows):
        ax = axes[:, col]
        ax[0].axhspan(0.98 * dy, 1.02 * dy, color="0.8", lw=0, zorder=0)
        ax[0].axhline(dy, color="k", lw=0.7, ls=":", zorder=1)
        ax[0].axvline(bounds["min_travel_time"], color="0.3", lw=0.8, ls="-.", zorder=1)
        if scenario.force:
            for a in ax:
                a.axvline(scenario.t_force, color="0.6", lw=0.7, ls="--", zorder=1)
        for label, tr, xmax in runs:
            st = _STYLE[label]
            if label == "tuned":
                lab = f"tuned gains: k_p = {kp:.3g} m/m, k_i = {ki:.2g} 1/s"
            elif label == "seed":
                xm = " and ".join(f"{x * 1e3:g}" for x in sorted(seed_xmaxes))
                lab = f"seed gains: k_p = 0.01, k_i = 0.3 (X_max = {xm} mm)"
            else:
                lab = st["label"]
            kw = {k_: v for k_, v in st.items() if k_ != "label"}
            t = np.asarray(tr.t)
            k = t <= tmax + 1e-12
            (h,) = ax[0].plot(t[k], np.asarray(tr.state.Y)[k] * 1e3, label=lab, **kw)
            if col == 0:
                handles.append(h)
            ax[1].plot(t[k], np.asarray(tr.X)[k] * 1e3, **kw)
            ax[2].plot(t[k], np.asarray(tr.state.E)[k] * 1e3, **kw)
            ax[3].plot(t[k], np.asarray(tr.state.P_v)[k] * 1e-5, **kw)
            ax[4].plot(t[k], np.asarray(tr.jerk)[k] * 1e-3, **kw)
        for xm in sorted({xmax for _, _, xmax in merged}):
            ax[1].axhline(sgn * xm * 1e3, color="0.45", lw=0.7, ls=":")
        ax[2].axhline(sgn * float(params.E_max) * 1e3, color="0.45", lw=0.7, ls=":")
        for a in ax[1:4]:
            a.axhline(0.0, color="0.6", lw=0.5)
        ax[-1].set_xlim(0.0, tmax)
        ax[-1].set_xlabel("time t [s]")
    labels = ("position\nY [mm]", "spool command\nX [mm]", "eccentricity\nE [mm]", "load pressure\nP$_v$ [bar]",
              "payload jerk\n[10$^3$ m/s$^3$]")
    for i, lab in enumerate(labels):
        axes[i, 0].set_ylabel(lab)
    last = axes[0, -1]
    last.annotate("top-speed\nbound", xy=(bounds["min_travel_time"], 0.02), xycoords=("data", "axes fraction"),
                  xytext=(4, 0), textcoords="offset points", fontsize=7, color="0.3", ha="left", va="bottom")
    last.annotate("2 % band", xy=(1.0, 1.02 * dy), xycoords=("axes fraction", "data"), xytext=(-3, 3),
                  textcoords="offset points", fontsize=7, color="0.3", ha="right", va="bottom")
    axes[2, -1].annotate("E$_{max}$", xy=(1.0, sgn * float(params.E_max) * 1e3), xycoords=("axes fraction", "data"),
                         xytext=(-3, -3 * sgn), textcoords="offset points", fontsize=7, color="0.3", ha="right",
                         va="top" if sgn > 0 else "bottom")
    axes[1, -1].annotate("X$_{max}$", xy=(1.0, sgn * max(x for _, _, x in merged) * 1e3),
                         xycoords=("axes fraction", "data"), xytext=(-3, -3 * sgn), textcoords="offset points",
                         fontsize=7, color="0.3", ha="right", va="top" if sgn > 0 else "bottom")
    if zoom:
        axes[0, 0].set_title("whole record", loc="left")
        axes[0, 1].set_title(f"first {t_zoom * 1e3:.0f} ms", loc="left")
    fig.legend(handles=handles, loc="lower center", ncol=1 if zoom else 1, frameon=False,
               bbox_to_anchor=(0.5, 0.905 if zoom else 0.9))
    fc = f", then F$_c$ = {scenario.force:g} N from {scenario.t_force:g} s" if scenario.force else ", no external force"
    fig.suptitle(f"Closed-loop response to a {dy:g} mm position step{fc}", y=0.985 if len(handles) > 2 else 0.97,
                 fontsize=10)
    fig.align_ylabels(axes[:, 0])
    fig.subplots_adjust(top=0.86 - 0.015 * max(0, len(handles) - 2))
    fig.savefig(path, bbox_inches="tight")
    plt.close(fig)
    return str(path)


def plot_cost_history(path, res, baseline, *, n_sets: int = 1, extra_baselines=()):
    """Objective and gains per iteration; best objective against simulations for gradient
    tuning and the derivative-free baseline(s)."""
    plt = _mpl()
    fig, (a, g, b) = plt.subplots(1, 3, figsize=(11.0, 3.3), gridspec_kw=dict(wspace=0.35))
    it = np.array([r.iteration for r in res.history])
    J = np.array([r.cost for r in res.history])
    green = _STYLE["tuned"]["color"]
    a.semilogy(it, J, "o-", color=green, ms=3.5, lw=1.3, label="objective J")
    a.axhline(res.cost_before, color=_STYLE["seed"]["color"], lw=0.9, ls="--", label="seed gains")
    a.set_xlabel("iteration")
    a.set_ylabel("objective J")
    a.set_title("(a) gradient tuning", loc="left")
    a.legend(frameon=False, loc="center right")
    g.semilogy(it, [r.kp for r in res.history], "o-", color="#1f78b4", ms=3, lw=1.2, label="k$_p$ [m/m]")
    g.semilogy(it, [r.ki for r in res.history], "s-", color="#e31a1c", ms=3, lw=1.2, label="k$_i$ [1/s]")
    g.set_xlabel("iteration")
    g.set_ylabel("gain")
    g.set_title("(b) gains", loc="left")
    g.legend(frameon=False)
    sims = np.array([r.simulations for r in res.history]) * n_sets
    b.loglog(sims, np.minimum.accumulate(J), "o-", color=green, ms=3.5, lw=1.3,
             label=f"gradient (L-BFGS): {sims[-1]} simulations")
    styles = iter([dict(color="0.3", ls="-"), dict(color="#7570b3", ls="--"), dict(color="0.6", ls=":")])
    for bl in ([baseline] if baseline is not None else []) + list(extra_baselines):
        tr = np.array(bl.trace, float)
        best = np.minimum.accumulate(np.where(np.isfinite(tr), tr, np.inf))
        n = np.arange(1, len(tr) + 1) * n_sets
        name = "Nelder-Mead" if bl.method == "nelder-mead" else "grid search"
        st = next(styles)
        b.loglog(n, best, lw=1.3, label=f"{name}: {bl.simulations * n_sets} simulations", **st)
        b.plot(n[-1], best[-1], "s", color=st["color"], ms=4)
    lo, hi = b.get_ylim()
    b.set_ylim(lo, hi * 6.0)  # room for the legend above the curves
    b.set_xlabel("simulations")
    b.set_ylabel("best objective so far")
    b.set_title("(c) cost of the search", loc="left")
    b.legend(frameon=False, loc="upper right", fontsize=7.5)
    fig.savefig(path, bbox_inches="tight")
    plt.close(fig)
    return str(path)


def plot_landscape(path, baseline, res):
    """log10 J over (k_p, k_i) from the grid search, with the gradient path."""
    plt = _mpl()
    g = baseline.grid
    fig, ax = plt.subplots(figsize=(5.6, 4.4))
    # Colour: J over the best J found (grid or gradient), on a log scale whose levels
    # resolve the valley near the optimum (0.1 %) as well as the far field (x 1000).
    finite = np.where(np.isfinite(g["cost"]), g["cost"], np.nan)
    J_ref = min(float(np.nanmin(finite)), res.cost_after)
    ratio = np.maximum(finite / J_ref, 1.0)
    levels = np.array([1.0, 1.001, 1.003, 1.01, 1.03, 1.1, 1.3, 2.0, 5.0, 10.0, 30.0, 100.0, 300.0, 1e3, 1e4])
    levels = levels[: int(np.searchsorted(levels, np.nanmax(ratio))) + 1]
    from matplotlib.colors import BoundaryNorm

    cs = ax.contourf(g["kp"], g["ki"], ratio.T, levels=levels, cmap="viridis",
                     norm=BoundaryNorm(levels, 256), extend="max")
    cb = fig.colorbar(cs, ax=ax, ticks=levels)
    cb.ax.set_yticklabels([f"{v:g}" for v in levels])
    cb.set_label("J / J$_{best}$  (grid of %d x %d)" % ratio.shape)
    ax.set_xscale("log")
    ax.set_yscale("log")
    kp = np.array([r.kp for r in res.history])
    ki = np.array([r.ki for r in res.history])
    lo = g["ki"][0]
    ki_plot = np.maximum(ki, lo)
    kw = dict(clip_on=False, zorder=4)
    ax.plot(kp, ki_plot, "o-", color="w", ms=3, lw=1.0, label="gradient path", **kw)
    ax.plot(kp[0], ki_plot[0], "o", color=_STYLE["seed"]["color"], mec="w", ms=8, label="seed gains", **kw)
    ax.plot(kp[-1], ki_plot[-1], "*", color="#e7298a", mec="w", ms=13, label="tuned gains", **kw)
    ax.plot(baseline.kp, baseline.ki, "s", mfc="none", mec="#e6ab02", mew=1.5, ms=9, label="grid best", **kw)
    if ki.min() < lo:
        ax.annotate(f"path below the grid: k$_i$ down to {ki.min():.1g} 1/s", xy=(0.98, 0.02),
                    xycoords="axes fraction", ha="right", va="bottom", color="w", fontsize=7)
    ax.set_xlabel("k$_p$ [m/m]")
    ax.set_ylabel("k$_i$ [1/s]")
    ax.grid(False)
    leg = ax.legend(frameon=True, loc="upper left", fontsize=7, facecolor="0.15", edgecolor="none", framealpha=0.7)
    for t in leg.get_texts():
        t.set_color("w")
    fig.savefig(path, bbox_inches="tight")
    plt.close(fig)
    return str(path)


def plot_disturbance(path, scenario, tuned_tr, *, kp, ki, S_v):
    """The tuned loop around the force step: Y_ref - Y [um], X and E [mm], P_v [bar]."""
    plt = _mpl()
    t0 = scenario.t_force
    fig, axes = plt.subplots(4, 1, figsize=(6.4, 6.4), sharex=True, gridspec_kw=dict(hspace=0.1))
    t = np.asarray(tuned_tr.t)
    k = (t >= t0 - 0.02) & (t <= min(scenario.duration, t0 + 0.25))
    tt = (t[k] - t0) * 1e3
    kw = {k_: v for k_, v in _STYLE["tuned"].items() if k_ != "label"}
    err = (np.asarray(tuned_tr.inputs.Y_ref) - np.asarray(tuned_tr.state.Y))[k] * 1e6
    axes[0].plot(tt, err, label=f"tuned gains: k_p = {kp:.3g} m/m, k_i = {ki:.2g} 1/s", **kw)
    band = 0.02 * abs(scenario.y_step) * 1e6
    if np.max(np.abs(err)) > 0.3 * band:
        axes[0].axhline(band, color="0.5", lw=0.7, ls=":")
    axes[1].plot(tt, np.asarray(tuned_tr.X)[k] * 1e3, **kw)
    axes[2].plot(tt, np.asarray(tuned_tr.state.E)[k] * 1e3, **kw)
    axes[3].plot(tt, np.asarray(tuned_tr.state.P_v)[k] * 1e-5, **kw)
    F = scenario.force_samples()[k]
    ax2 = axes[3].twinx()
    ax2.plot(tt, F, color="0.4", lw=0.9, ls="--")
    ax2.set_ylabel("F$_c$ [N] (dashed)", color="0.4")
    ax2.set_ylim(np.asarray(axes[3].get_ylim()) * 1e5 * S_v)  # F_c / S_v on the P_v scale
    ax2.spines["right"].set_visible(True)
    ax2.grid(False)
    for a, lab in zip(axes, ("error Y$_{ref}$ - Y [\u00b5m]", "spool command\nX [mm]", "eccentricity\nE [mm]",
                             "load pressure\nP$_v$ [bar]")):
        a.set_ylabel(lab)
        a.axvline(0.0, color="0.6", lw=0.7, ls="--")
    axes[-1].set_xlabel(f"time after the force step t - {t0:g} s [ms]")
    axes[0].legend(frameon=False, loc="upper right")
    fig.suptitle(f"Rejection of a {scenario.force:g} N load step (ramp {scenario.force_ramp * 1e3:g} ms); "
                 "the seed's gains have not settled by then", fontsize=9, y=0.94)
    fig.align_ylabels(axes)
    fig.savefig(path, bbox_inches="tight")
    plt.close(fig)
    return str(path)


def plot_robust(path, robust, scenario):
    """Y(t) on every drawn parameter set for the seed's and the tuned gains, and the spread
    of the sets around their mean response."""
    plt = _mpl()
    fig, axes = plt.subplots(2, 2, figsize=(9.0, 5.2), sharex=True, sharey="row",
                             gridspec_kw=dict(wspace=0.08, hspace=0.1, height_ratios=(1.4, 1.0)))
    t = robust["t"]
    dy = scenario.y_step * 1e3
    for col, label in enumerate(("seed", "tuned")):
        Y = robust[label]["Y"] * 1e3
        ax, ax2 = axes[0, col], axes[1, col]
        ax.axhspan(0.98 * dy, 1.02 * dy, color="0.8", lw=0, zorder=0)
        for y in Y:
            ax.plot(t, y, color=_STYLE[label]["color"], lw=0.8, alpha=0.7)
            ax2.plot(t, (y - Y.mean(axis=0)) * 1e3, color=_STYLE[label]["color"], lw=0.8, alpha=0.7)
        J = robust[label]["cost"]
        ax.set_title(f"{label} gains, {len(Y)} parameter sets\nJ = {np.mean(J):.4g} (mean), {np.max(J):.4g} (worst)",
                     loc="left")
        ax2.set_xlabel("time t [s]")
    axes[0, 0].set_ylabel("position Y [mm]")
    axes[1, 0].set_ylabel("Y - mean over the sets\n[\u00b5m]")
    fig.align_ylabels(axes[:, 0])
    fig.savefig(path, bbox_inches="tight")
    plt.close(fig)
    return str(path)
