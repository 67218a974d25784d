"""The whole identification: datasets in, parameters with error bars out (issue 3).

`fit` builds the experiments, chooses the free parameters, compiles the residual
function with its exact Jacobian once, runs the optimiser from one or more starts,
estimates the noise levels (unless given) by alternating the fit with the maximum-
likelihood update sigma_c^2 = RSS_c / N_c until they settle, and analyses the
uncertainty at the optimum. It returns data; printing is the caller's.
"""

from __future__ import annotations

import dataclasses
import hashlib
import math
import time
from typing import Callable, Sequence

import jax.numpy as jnp
import numpy as np

from ieha_jax import PARAM_NAMES, Params

from .data import CHANNEL_UNIT_LABELS
from .experiments import FIT_DT, Experiment, make_experiment
from .objective import (FitProblem, default_free, initial_sigma, search_bounds, sigma_from_residuals,
                        sigma_to_file_units)
from .optimize import (IterationInfo, OptimResult, Tolerances, adam, bind_data, lbfgs,
                       levenberg_marquardt, make_residual_functions)
from .uncertainty import Uncertainty, analyse

METHODS = ("lm", "adam", "lbfgs")
SIGMA_RTOL = 0.01
"""The noise estimate has settled when no channel's sigma moves by more than 1 %."""
MAX_SIGMA_ROUNDS = 6
FIRST_ROUND_DECREMENT = 5e-3
"""`Tolerances.decrement` of the fit before the first noise estimate: within
sqrt(2 * 5e-3) = 0.1 standard error of that fit's optimum, the residuals give the noise
levels to ~1e-4 relative; the re-fit with the new weights then meets the full
tolerance. Measured on data/: see the README."""


class FitError(RuntimeError):
    """A fit that failed (NaN, divergence): no result may be written."""


@dataclasses.dataclass
class StartReport:
    index: int
    start: dict[str, float]
    cost: float
    converged: bool
    iterations: int
    status: str
    values: dict[str, float]


@dataclasses.dataclass
class FitResult:
    problem: FitProblem
    u: np.ndarray
    params: Params
    uncertainty: Uncertainty
    sigma: dict[str, float]
    """Noise level per channel, SI."""
    sigma_given: tuple[str, ...]
    cost: float
    converged: bool
    status: str
    message: str
    iterations: int
    n_simulations: int
    n_jacobians: int
    history: list[IterationInfo]
    starts: list[StartReport]
    method: str
    notes: list[str]
    compile_s: float
    fit_s: float
    dt: float
    residuals_si: dict[str, np.ndarray]


def fit(datasets: Sequence, *, free: Sequence[str] | None = None, fixed: dict[str, float] | None = None,
        sigma: dict[str, float] | None = None, method: str = "lm", starts: int = 1, dt: float = FIT_DT,
        seed: int = 0, base: Params | None = None, tol: Tolerances = Tolerances(),
        progress: Callable[[str], None] | None = None,
        on_iteration: Callable[[int, IterationInfo], None] | None = None,
        compile_cache: dict | None = None) -> FitResult:
    """Fit the free parameters to the datasets by weighted least squares.

    Args:
      datasets: loaded files (`identification.data`) or ready `Experiment` objects.
      free: names to fit (default: MODEL.md's unknowns that the data inform).
      fixed: {name: SI value} held fixed (removed from the default free set).
      sigma: {channel: SI noise level} to use instead of estimating it.
      method: "lm" (default), "adam" or "lbfgs".
      starts: number of starts: the first at the base values, the others drawn
        log-uniformly inside `objective.SEARCH_BOUNDS` (seeded by ``seed``).
      dt: maximal simulation step of the transients [s].
      progress: receives status lines; on_iteration receives (start index, info).
      compile_cache: a dict kept by the caller across fits; a fit of the same
        experiments (same inputs, free set, fixed values, dt, method) with new
        measurements then reuses the compiled functions (noise studies, bootstraps).
    """
    if method not in METHODS:
        raise ValueError(f"unknown method {method!r}; choose one of {', '.join(METHODS)}")
    if starts < 1:
        raise ValueError("starts must be at least 1")
    say = progress or (lambda s: None)
    base = (Params() if base is None else base).replace(**(fixed or {}))
    experiments = [d if isinstance(d, Experiment) else make_experiment(d, dt=dt) for d in datasets]
    if not experiments:
        raise ValueError("no datasets to fit")
    notes: list[str] = []
    if free is None:
        free, notes = default_free(experiments)
        free = tuple(n for n in free if n not in (fixed or {}))
    bad = [n for n in free if n not in PARAM_NAMES]
    if bad:
        raise ValueError(f"unknown parameter(s) {bad}; the parameters are {', '.join(PARAM_NAMES)}")
    clash = sorted(set(free) & set(fixed or {}))
    if clash:
        raise ValueError(f"parameter(s) {clash} are both free and fixed")
    if not free:
        raise ValueError("no free parameters to fit")
    problem = FitProblem.build(experiments, free, base)
    sigma_given = tuple(c for c in (sigma or {}) if c in problem.channels)
    unknown_ch = [c for c in (sigma or {}) if c not in problem.channels]
    if unknown_ch:
        raise ValueError(f"--sigma for channel(s) {unknown_ch} that no file measures; channels: "
                         f"{', '.join(problem.channels)}")
    sig = {**initial_sigma(problem), **(sigma or {})}

    res_fn, res_jac_fn = make_residual_functions(problem.residuals)
    u0 = problem.coords_of({})
    s_vec = lambda d: jnp.asarray([d[c] for c in problem.channels])  # noqa: E731
    t_c = time.perf_counter()
    say(f"compiling the simulation and its exact Jacobian ({len(experiments)} experiments, "
        f"{len(free)} free parameters) ...")
    data = problem.measured_data()
    key = _fingerprint(problem, method, dt)
    if compile_cache is not None and key in compile_cache:
        raw_res, raw_jac = compile_cache[key]
    else:
        # Levenberg-Marquardt evaluates residuals and Jacobian together at every trial
        # point (`levenberg_marquardt` with res_fn=None), so only that function is
        # compiled; the others need the residuals alone.
        # Measured on data/ (2-core machine): 17.0 s to trace and compile both (compiled
        # side by side), 15.2-16.9 s this one; and no second simulation per accepted step.
        if method == "lm":
            raw_res, raw_jac = None, res_jac_fn.lower(jnp.asarray(u0), s_vec(sig), data).compile()
        else:
            raw_res, raw_jac = res_fn.lower(jnp.asarray(u0), s_vec(sig), data).compile(), None
        if compile_cache is not None:
            compile_cache[key] = (raw_res, raw_jac)
    compiled_jac = bind_data(raw_jac, data) if raw_jac is not None else None
    if raw_res is not None:
        compiled_res = bind_data(raw_res, data)
    else:
        compiled_res = lambda u, s: compiled_jac(u, s)[0]  # noqa: E731
    compile_s = time.perf_counter() - t_c
    say(f"compiled in {compile_s:.1f} s")
    t_f = time.perf_counter()

    estimated = [c for c in problem.channels if c not in sigma_given]
    # While noise levels are still to be estimated, the first fit only has to come close
    # enough for the residuals to give them: its weights are replaced afterwards, and the
    # re-fit converges to the full tolerance.
    tol_first = tol
    if estimated and method == "lm" and tol.decrement < FIRST_ROUND_DECREMENT:
        tol_first = dataclasses.replace(tol, decrement=FIRST_ROUND_DECREMENT)

    def run(u_start, sig_now, k, initial=None, tol_now=tol):
        cb = (lambda info: on_iteration(k, info)) if on_iteration else None
        if method == "lm":
            return levenberg_marquardt(None, compiled_jac, u_start, s_vec(sig_now), tol=tol_now,
                                       callback=cb, initial=initial)
        plain = bind_data(problem.residuals, data)
        if method == "adam":
            return adam(plain, u_start, s_vec(sig_now), tol=tol, callback=cb)
        return lbfgs(plain, u_start, s_vec(sig_now), tol=tol, callback=cb)

    rng = np.random.default_rng(seed)
    start_points = [u0]
    for _ in range(starts - 1):
        vals = {}
        for n in free:
            lo, hi = search_bounds(n)
            vals[n] = float(np.exp(rng.uniform(np.log(lo), np.log(hi)))) if lo > 0 else float(rng.uniform(lo, hi))
        start_points.append(problem.coords_of(vals))

    reports: list[StartReport] = []
    results: list[OptimResult] = []
    n_sim, n_jac = 0, 0
    for k, us in enumerate(start_points):
        if starts > 1:
            say(f"start {k + 1}/{starts}")
        r = run(us, sig, k, tol_now=tol_first)
        results.append(r)
        n_sim += r.n_evaluations
        n_jac += r.n_jacobians
        vals = _values(problem, r.u)
        reports.append(StartReport(k, _values(problem, us), r.cost, r.converged, r.iterations, r.status, vals))
    blocks = problem.blocks()

    def weights(sig_from, sig_to):
        """Per-residual factors that turn residuals weighted by sig_from into sig_to's."""
        w = np.empty(blocks[-1][2].stop)
        for _, c, sl in blocks:
            w[sl] = sig_from[c] / sig_to[c]
        return w

    def raw_by_channel(u, sig_now, r=None):
        """Unweighted residuals per channel (SI): r * sigma (r from the compiled function
        unless given)."""
        if r is None:
            r = np.asarray(compiled_res(jnp.asarray(u), s_vec(sig_now)))
        acc: dict[str, list] = {c: [] for c in problem.channels}
        for _, c, sl in blocks:
            acc[c].append(r[sl] * sig_now[c])
        return {c: np.concatenate(v) for c, v in acc.items()}

    finite = [i for i, r in enumerate(results) if math.isfinite(r.cost) and r.status != "nan"]
    if not finite:
        raise FitError("every start ended in NaN/inf: " + "; ".join(r.message for r in results))
    best_i = min(finite, key=lambda i: results[i].cost)
    best = results[best_i]
    history = list(best.history)

    # Noise estimation: alternate the fit with sigma_c^2 = RSS_c / N_c.
    # The residuals and Jacobian at best.u are reused, rescaled to new noise levels
    # (r = (prediction - measurement) / sigma is linear in 1 / sigma): no simulation.
    sig_best = sig
    rounds = 0
    loose = tol_first is not tol
    while estimated and rounds < MAX_SIGMA_ROUNDS:
        rounds += 1
        raw = raw_by_channel(best.u, sig, best.r)
        new = sigma_from_residuals(problem, raw, len(free))
        change = max(abs(new[c] / sig[c] - 1.0) for c in estimated)
        sig_prev, sig = sig, {**sig, **{c: new[c] for c in estimated}}
        shown = sigma_to_file_units({c: sig[c] for c in estimated})
        say(f"noise estimate round {rounds}: "
            + ", ".join(f"{c}={shown[c]:.4g} {CHANNEL_UNIT_LABELS[c]}" for c in estimated)
            + f" (max change {100 * change:.1f} %)")
        if change < SIGMA_RTOL and not loose:
            break
        initial = None
        if best.J is not None:
            w = weights(sig_prev, sig)
            initial = (best.r * w, best.J * w[:, None])
        best = run(best.u, sig, best_i, initial)
        loose = False
        sig_best = sig
        n_sim += best.n_evaluations
        n_jac += best.n_jacobians
        history.extend(best.history)
        if best.status == "nan":
            raise FitError(f"the fit became NaN/inf while re-estimating the noise: {best.message}")

    if best.J is not None:
        w = weights(sig_best, sig)
        r_final, J_final = best.r * w, best.J * w[:, None]
    else:
        jac_final = compiled_jac or bind_data(res_jac_fn, data)
        r_final, J_final = (np.asarray(a) for a in jac_final(jnp.asarray(best.u), s_vec(sig)))
        n_jac += 1
    if not (np.all(np.isfinite(r_final)) and np.all(np.isfinite(J_final))):
        raise FitError("the residuals or the Jacobian are NaN/inf at the optimum")
    unc = analyse(problem, best.u, J_final)
    cost = 0.5 * float(r_final @ r_final)
    fit_s = time.perf_counter() - t_f
    return FitResult(problem=problem, u=np.asarray(best.u), params=problem.params_of(jnp.asarray(best.u)),
                     uncertainty=unc, sigma=sig, sigma_given=sigma_given, cost=cost,
                     converged=best.converged, status=best.status, message=best.message,
                     iterations=sum(r.iterations for r in results) + 0, n_simulations=n_sim,
                     n_jacobians=n_jac, history=history, starts=reports, method=method, notes=notes,
                     compile_s=compile_s, fit_s=fit_s, dt=dt,
                     residuals_si=raw_by_channel(best.u, sig, r_final))


def _fingerprint(problem: FitProblem, method: str, dt: float) -> str:
    """What a compiled residual function depends on besides the measurements."""
    h = hashlib.sha256()
    h.update(repr((method, dt, problem.free, problem.channels)).encode())
    h.update(np.asarray([float(v) for v in problem.base.as_dict().values()]).tobytes())
    for e in problem.experiments:
        d = e.dataset
        h.update(repr((e.kind, sorted((c, len(v)) for c, v in e.measured.items()))).encode())
        for name in ("speed", "pressure", "eccentricity", "t", "X", "Y_ref", "F_c", "omega"):
            a = getattr(d, name, None)
            if a is not None:
                h.update(name.encode())
                h.update(np.ascontiguousarray(a, dtype=float).tobytes())
    return h.hexdigest()


def _values(problem: FitProblem, u) -> dict[str, float]:
    return {n: float(problem.transforms[n].to_value(u[i])) for i, n in enumerate(problem.free)}
