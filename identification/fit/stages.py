"""The whole identification: datasets in, parameters with error bars out (issue 3).

`fit` is a pipeline: after the first two stages it builds a `FitState`, and each stage
after them takes it and returns it with its own product (the last returns the `FitResult`). Every
fit, with or without offsets, a robust loss, fitted initial states, shaft angles or
lags, runs the same stages:

1. `setup.build_setup`: the experiments, the free parameters, the problem
   (`objective.FitProblem`), its `ResidualModel` (offsets, loss) and the noise levels to
   start from;
2. `setup.compile_residuals`: the residual function with its exact Jacobian, compiled once;
3. `fit_from_starts` (`first_fit.first_fit`): from every start, the shaft-angle scan or
   multiple shooting, single shooting and the multiple-shooting fallback (that module's
   docstring), each choice between candidates, and the best start, by likelihood
   (`likelihood`);
4. `noise_rounds`: unless given, the noise levels, by alternating the fit with their
   update (maximum likelihood, or the median absolute residual under a robust loss)
   until they settle; each re-fit starts from the last residuals and Jacobian reweighted
   (`reweighted`; not under a robust loss): no simulation;
5. `conclude`: the error bars at the optimum and the `FitResult`.

Fitted initial states, shaft angles and sensor lags are further coordinates of the
problem (`setup.build_setup`, `FitProblem`); sensor offsets are eliminated and a robust
loss applied between the compiled residuals and the optimiser (`ResidualModel.apply`).

It returns data; progress goes out through the ``progress`` and ``on_iteration``
callbacks, and printing is the caller's.
"""

from __future__ import annotations

import dataclasses
import functools
import time
from pathlib import Path
from typing import Callable, Sequence

import jax.numpy as jnp
import numpy as np

from ieha_jax import Params

from ..data.csv_files import CHANNEL_UNIT_LABELS
from ..data.experiments import CHANNEL_SI, FIT_DT
from . import curvature, variant_scores
from .covariance import Uncertainty, analyse
from .first_fit import FirstFit, first_fit
from .likelihood import problem_log_likelihood, raw_by_channel
from .nuisance import full_covariance, initial_estimates, marginal_jacobian
from .objective import (FitProblem, noise_floor, noise_floor_warnings, sigma_from_residuals,
                        sigma_to_file_units)
from .offsets import offset_estimates
from .optimize import FIT_TOLERANCES, REWEIGH_RTOL, IterationInfo, OptimResult, Tolerances
from .residual_model import DOWN_WEIGHTED, ResidualModel, next_round
from .result import FitError, FitResult, OffsetEstimate
from .robust import mad_sigma, rho, variance_factor as robust_variance_factor
from .sensor_lag import lag_estimates
from .shooting import DEFAULT_SEGMENT_S
from .setup import METHODS, CompiledResiduals, FitSetup, Say, build_setup, compile_residuals, run_optimiser

SIGMA_RTOL = 0.01
"""The noise estimate has settled when no channel's sigma moves by more than 1 %."""
MAX_SIGMA_ROUNDS = 6
MAX_ROBUST_ROUNDS = 15
"""Rounds of noise levels and weights with a robust loss (IRLS converges linearly)."""


@dataclasses.dataclass(frozen=True)
class NoiseRounds:
    """The fit after the noise rounds."""

    fitted: OptimResult
    """The last fit (the first fit's best where no re-fit ran)."""
    sigma_of_fit: dict[str, float]
    """The noise levels that weight its residuals and Jacobian."""
    sigma: dict[str, float]
    """The final noise levels: the last estimate, newer than ``sigma_of_fit`` when it settled."""
    refits: tuple[OptimResult, ...]
    model: ResidualModel = ResidualModel()
    """The residual model of the last fit (its robust weights)."""
    capped: int = 0
    """The cap on the rounds where they reached it before the noise levels settled, else 0."""


@dataclasses.dataclass(frozen=True)
class FitState:
    """What one fit carries from stage to stage (`fit`): each stage takes it and returns
    it with its own product filled in."""

    setup: FitSetup
    compiled: CompiledResiduals
    optimise: Callable
    """`setup.run_optimiser` bound to the setup, the compiled residuals and the callback."""
    say: Say
    started_s: float
    """`time.perf_counter` when the first fit began (the fit's own time is counted from it)."""
    first: FirstFit | None = None
    rounds: NoiseRounds | None = None


def fit(datasets: Sequence, *, free: Sequence[str] | None = None, fixed: dict[str, float] | None = None,
        sigma: dict[str, float] | None = None, method: str = "lm", starts: int = 1, dt: float = FIT_DT,
        seed: int = 0, base: Params | None = None, tol: Tolerances = FIT_TOLERANCES,
        progress: Callable[[str], None] | None = None,
        on_iteration: Callable[[int, IterationInfo], None] | None = None,
        compile_cache: dict | None = None, offsets: Sequence[str] = (), loss: str = "l2",
        loss_scale: float | None = None, initial_state: str = "rest", sensor_lags: Sequence = (),
        executor=None, start: dict[str, float] | None = None,
        shooting_segment_s: float | None = None, phase: str = "fit",
        fallback_budget_s: float | None = None, variant_tests_ahead: bool = False) -> FitResult:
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
      offsets: channels whose every file gets its own constant offset (nuisance,
        eliminated analytically: `offsets`).
      loss, loss_scale: "l2" (default), "huber" or "cauchy", and the tuning constant in
        noise levels (`robust.DEFAULT_SCALE`); a robust loss estimates the noise levels
        from the median absolute residual.
      initial_state: "rest" (MODEL.md section 5) or "fit": each trace's state at its
        first sample (E, dE, dY, P_v, z in closed loop, and the shaft angle) is fitted
        as nuisance (`initial_state`, `nuisance`).
      sensor_lags: `sensor_lag.SensorLag` of the channels whose sensor lags (MODEL.md
        section 5): each fitted (one tau for all files of that channel) or held.
      phase: "fit" (default): the shaft angle at the first sample of each trace without
        an encoder column is a nuisance coordinate, its first guess scanned around the
        turn (MODEL.md section 5: unknown unless an encoder is logged; issue 26); "zero":
        theta(0) = 0 (MODEL.md section 1). Fitted with ``method`` "lm" only.
      executor: an `engine.Executor` for the starts (``starts`` > 1) of a plain fit, each
        a task with the serial run's result (`first_fit`); the rest runs here (with
        offsets, a robust loss, fitted initial states, shaft angles or sensor lags every
        start runs here).
      start: {name: value} of the first start (a previous fit's values, ``ieha fit
        --start``); the names not given keep their base values.
      shooting_segment_s: segment length of the multiple-shooting first fit [s]
        (`shooting`); 0 starts single shooting from the start points directly; None
        (default): `shooting.DEFAULT_SEGMENT_S` with fitted initial states; else single
        shooting first (a trace that starts at rest has a known first state, and single
        shooting from the defaults reaches data/'s optimum in seconds), and multiple
        shooting from the same start only where that fit ends in a wrong basin
        (`wrong_basin`: not converged, or a transient channel's residuals far above its
        model-free noise level), the candidate of the higher likelihood kept (`first_fit`).
      fallback_budget_s: the time budget of that fallback [s] (None: the larger of 60 s
        and 3x the first fit's time, `first_fit.fallback_budget_s`).
      variant_tests_ahead: compile the program of the variants' score tests
        (`variant_scores.compile_columns_ahead`) in a thread beside the fit's own compile,
        into ``compile_cache`` (which it needs): `uncertainty.variant_tests` of the result
        with that cache, and the first fit's misfit test, then find it compiled.
    """
    if method not in METHODS:
        raise ValueError(f"unknown method {method!r}; choose one of {', '.join(METHODS)}")
    if starts < 1:
        raise ValueError("starts must be at least 1")
    if shooting_segment_s is not None and not shooting_segment_s >= 0:
        raise ValueError(f"the shooting segment must be a length of 0 s or more, not {shooting_segment_s}")
    if variant_tests_ahead and compile_cache is None:
        raise ValueError("variant_tests_ahead needs a compile_cache to hold the tests' program")
    say = progress or (lambda s: None)
    setup = build_setup(datasets, free=free, fixed=fixed, sigma=sigma, method=method, dt=dt, base=base, tol=tol,
                        offsets=offsets, loss=loss, loss_scale=loss_scale, initial_state=initial_state,
                        sensor_lags=sensor_lags, phase=phase)
    ahead = (functools.partial(variant_scores.compile_columns_ahead, setup.problem, setup.sigma_start, dt=dt,
                               compile_cache=compile_cache) if variant_tests_ahead else None)
    compiled = compile_residuals(setup, compile_cache, say, on_lowered=ahead)
    state = FitState(setup, compiled, functools.partial(run_optimiser, setup, compiled, on_iteration), say,
                     time.perf_counter())
    state = fit_from_starts(state, starts=starts, seed=seed, executor=executor, on_iteration=on_iteration,
                            start=start, shooting_segment_s=shooting_segment_s, fallback_budget_s=fallback_budget_s,
                            compile_cache=compile_cache)
    return conclude(noise_rounds(state))


# --- 3. the first fit ---------------------------------------------------------------

def fit_from_starts(state: FitState, *, starts: int, seed: int, executor, on_iteration, start,
                    shooting_segment_s: float | None, fallback_budget_s: float | None,
                    compile_cache: dict | None) -> FitState:
    """`first_fit.first_fit` from every start. Its runs are least squares with the setup's
    offsets: from the defaults a robust loss sits in its linear arms (slow steps), so the
    noise rounds fit the loss itself. Multiple shooting enters with fitted initial states;
    else single shooting does, with multiple shooting as its fallback (`fit`'s
    ``shooting_segment_s``)."""
    setup = state.setup
    fallback_segment_s = 0.0
    if shooting_segment_s is None:
        shooting_segment_s = DEFAULT_SEGMENT_S if setup.problem.fitted_states else 0.0
        fallback_segment_s = 0.0 if setup.problem.fitted_states else DEFAULT_SEGMENT_S
    # The starts are an executor's tasks only where nothing stands between the compiled
    # residuals and the optimiser and u holds the physical coordinates alone (`tasks`).
    plain = not (setup.model.active or setup.problem.initial or setup.problem.lags)
    first = first_fit(setup, functools.partial(state.optimise, model=setup.model.first_fit_model()),
                      starts=starts, seed=seed, say=state.say, executor=executor if plain else None,
                      on_iteration=on_iteration, start=start, shooting_segment_s=shooting_segment_s,
                      compiled=state.compiled, fallback_segment_s=fallback_segment_s, fallback_s=fallback_budget_s,
                      compile_cache=compile_cache)
    return dataclasses.replace(state, first=first)


# --- 4. the noise rounds ------------------------------------------------------------

def noise_rounds(state: FitState) -> FitState:
    """Alternate the noise estimate of the estimated channels (`_estimator`: maximum
    likelihood, sigma_c^2 = RSS_c / N_c, or the median absolute residual for a robust
    loss) with a re-fit, until no sigma moves by more than `SIGMA_RTOL` (at most
    `MAX_SIGMA_ROUNDS` re-fits to the tolerances, `MAX_ROBUST_ROUNDS` with a robust loss:
    IRLS converges linearly).

    A re-fit is owed, whatever the noise levels do, after a first fit at the loose
    tolerances (`setup.FitSetup.tol_first`) or of least squares before a robust loss, and
    after a re-fit cut short. Least squares at levels that moved by more than `SIGMA_RTOL`
    ends once its cost stops falling (`optimize.REWEIGH_RTOL`; in the rounds before the
    cap), and is then re-fitted to the tolerances. Each re-fit starts from the last
    residuals and Jacobian reweighted (`reweighted`: linear in 1 / sigma, so no
    simulation) and the Hessian's correction carried (`carried_curvature`), both only under
    least squares (a robust loss's rows are not linear in 1 / sigma)."""
    setup, first, say = state.setup, state.first, state.say
    model, problem = setup.model, setup.problem
    fitted, refits = first.best, []
    sigma = sigma_of_fit = setup.sigma_start
    fitted_by = model.first_fit_model()  # what produced fitted.r (`fit_from_starts`)
    estimate, blocks = _estimator(setup), problem.blocks()
    cap = MAX_ROBUST_ROUNDS if model.robust else MAX_SIGMA_ROUNDS
    owed = setup.tol_first is not setup.tol or model.robust
    round_no = precise = 0
    while (setup.estimated or owed) and precise < cap:  # the cap counts the re-fits to the tolerances
        round_no += 1
        r = fitted.r if fitted.r is not None else np.asarray(  # the first-order methods return none
            state.compiled.residuals(jnp.asarray(fitted.u), setup.sigma_vector(sigma_of_fit)))
        z = fitted_by.residuals_of(r)
        sigma, moved = next_round(model, z, sigma_of_fit, blocks, setup.estimated, estimate, SIGMA_RTOL)
        if setup.estimated:
            say(_round_line(round_no, sigma, setup.estimated, model, z, moved))
        if moved <= 1.0 and not owed:
            break
        provisional = moved > 1.0 and round_no < cap and not model.robust
        # Carried only under least squares: a robust loss's rows are not linear in 1 / sigma.
        initial, carried = (None, None) if model.robust else (
            reweighted(problem, fitted, sigma_of_fit, sigma), carried_curvature(problem, fitted, sigma_of_fit, sigma))
        fitted = state.optimise(fitted.u, sigma, first.best_index, tol=setup.tol, initial=initial,
                                reweigh_rtol=REWEIGH_RTOL if provisional else None, carried=carried)
        owed = fitted.status == "reweigh"
        precise += not owed
        sigma_of_fit, fitted_by = sigma, model
        refits.append(fitted)
        if fitted.status == "nan":
            raise FitError(f"the fit became NaN/inf while re-estimating the noise: {fitted.message}")
    rounds = NoiseRounds(fitted, sigma_of_fit, sigma, tuple(refits), model)
    if precise >= cap:
        rounds = _capped(rounds, cap, say)
    return dataclasses.replace(state, rounds=rounds)


def _capped(rounds: NoiseRounds, cap: int, say: Say) -> NoiseRounds:
    """The rounds marked as stopped by their cap, and said so (issue 24: the cap is a
    decision, not a convergence)."""
    say(f"noise rounds: stopped at the cap of {cap} rounds before the noise levels settled")
    return dataclasses.replace(rounds, capped=cap)


def reweighted(problem: FitProblem, fitted: OptimResult, sigma_from: dict[str, float],
               sigma_to: dict[str, float]) -> tuple[np.ndarray, np.ndarray] | None:
    """The fit's residuals and Jacobian, weighted by sigma_from, as sigma_to weights them:
    r = (prediction - measurement) / sigma is linear in 1 / sigma, so no simulation.
    None where the optimiser returned no Jacobian."""
    if fitted.J is None:
        return None
    w = problem.residual_scale(sigma_from) / problem.residual_scale(sigma_to)
    return fitted.r * w, fitted.J * w[:, None]


def carried_curvature(problem: FitProblem, fitted: OptimResult, sigma_from: dict[str, float],
                      sigma_to: dict[str, float]) -> np.ndarray | None:
    """The Hessian's correction that ``fitted``'s Levenberg-Marquardt formed after a crawl,
    in its parts by channel (`setup.FitSetup.row_groups`), as sigma_to weights the
    residuals (`curvature.rescaled`): the next round starts with Newton's model instead
    of crawling again to form it."""
    return curvature.rescaled(fitted.curvature, [sigma_from[c] / sigma_to[c] for c in problem.channels])


def _estimator(setup: FitSetup) -> Callable:
    """The noise levels (SI) from unweighted residuals per channel: maximum likelihood
    (each offset costs its channel a degree of freedom), or the median absolute residual
    for a robust loss; never below the channel's `noise_floor`."""
    problem, model = setup.problem, setup.model
    if model.robust:
        return lambda raw: {c: max(mad_sigma(r), noise_floor(problem, c)) for c, r in raw.items()}
    return lambda raw: sigma_from_residuals(problem, raw, len(problem.start_coords()) + len(model.offsets))


def _round_line(round_no: int, sigma, estimated, model: ResidualModel, z, moved: float) -> str:
    shown = sigma_to_file_units({c: sigma[c] for c in estimated})
    parts = [f"{c}={shown[c]:.4g} {CHANNEL_UNIT_LABELS[c]}" for c in estimated]
    if model.robust:
        w = model.projected(z)[2]
        parts.append(f"{int(np.sum(w < DOWN_WEIGHTED))} samples down-weighted")
    return (f"noise estimate round {round_no}: " + ", ".join(parts)
            + f" (max change {100 * SIGMA_RTOL * moved:.1f} %)")


# --- 5. the uncertainty and the result ------------------------------------------------

def conclude(state: FitState) -> FitResult:
    """The error bars at the optimum (`linearise_at_optimum`) from the projected Jacobian
    (the nuisance coordinates' span projected out, `nuisance.marginal_jacobian`; the offsets'
    marginal covariance; the robust sandwich), the offsets', initial states' and sensor
    lags' values and errors, and the `FitResult`."""
    setup, rounds, first = state.setup, state.rounds, state.first
    model, problem = rounds.model, setup.problem
    r_raw, J_raw, n_jacobians = linearise_at_optimum(setup, state.compiled, rounds)
    z, J_proj, w = model.projected(r_raw, J_raw)
    n_fitted = J_raw.shape[1] + len(model.offsets)
    J_eff = model.covariance_rows(z, J_proj, n_fitted)
    unc = uncertainty_at_optimum(setup, rounds, marginal_jacobian(J_eff, problem.n_free))
    cov_all = full_covariance(J_eff) if problem.initial or problem.lags else unc.cov_u
    unit = lambda c: rounds.sigma[c] / CHANNEL_SI[c]  # noqa: E731 - offsets in file units
    found = offset_estimates(r_raw, J_raw, model.offsets, unit, cov_all, w,
                             robust_variance_factor(z, model.loss, model.scale, n_fitted))
    offsets = tuple(OffsetEstimate(b.experiment, b.channel, v, se) for b, (v, se) in zip(model.offsets, found))
    result = assemble_result(setup, first, rounds, unc, z, n_jacobians_final=n_jacobians,
                             compile_s=state.compiled.compile_s + first.compile_s,
                             fit_s=time.perf_counter() - state.started_s - first.compile_s, jacobian=J_raw)
    return dataclasses.replace(result, cost=float(np.sum(rho(z, model.loss, model.scale))), loss=model.loss,
                               initial_state="fit" if problem.fitted_states else "rest",
                               initial_states=initial_estimates(problem, rounds.fitted.u, cov_all),
                               sensor_lags=lag_estimates(problem, rounds.fitted.u, cov_all),
                               loss_scale=model.scale, offsets=offsets,
                               sample_weights=w if model.robust else None)


def linearise_at_optimum(setup: FitSetup, compiled: CompiledResiduals,
                         rounds: NoiseRounds) -> tuple[np.ndarray, np.ndarray, int]:
    """The standardised residuals and their Jacobian at the optimum, weighted by the final
    noise levels, before the residual model (offsets, robust loss), and the Jacobians
    evaluated for them: the optimiser's own, reweighted (`reweighted`), where it saw
    them untransformed (0), else one evaluation. `FitError` where they are not finite."""
    fitted = rounds.fitted
    n_jacobians = 0
    if fitted.J is not None and not rounds.model.active:
        r, J = reweighted(setup.problem, fitted, rounds.sigma_of_fit, rounds.sigma)
    else:
        jac = compiled.residuals_and_jacobian or compiled.jitted_residuals_and_jacobian
        r, J = (np.asarray(a) for a in jac(jnp.asarray(fitted.u), setup.sigma_vector(rounds.sigma)))
        n_jacobians = 1
    if not (np.all(np.isfinite(r)) and np.all(np.isfinite(J))):
        raise FitError("the residuals or the Jacobian are NaN/inf at the optimum")
    return r, J, n_jacobians


def uncertainty_at_optimum(setup: FitSetup, rounds: NoiseRounds, J: np.ndarray) -> Uncertainty:
    """`uncertainty.analyse` at the optimum, its warnings led by the estimated channels
    whose noise level is at its floor (`objective.noise_floor`): the error bars rest on it."""
    unc = analyse(setup.problem, rounds.fitted.u, J)
    floors = noise_floor_warnings(setup.problem, rounds.sigma, setup.estimated)
    # A noisy speed column was smoothed (or averaged) before the fit: said, since it
    # changes the inputs the parameters were fitted to (`measured_inputs.handled_speed`).
    speeds = [h.sentence(Path(str(e.name)).name) for e in setup.problem.experiments
              if (h := getattr(e, "speed_handling", None)) is not None and h.action != "as is"]
    floors = [*floors, *speeds]
    return dataclasses.replace(unc, warnings=[*floors, *unc.warnings]) if floors else unc


def assemble_result(setup: FitSetup, first: FirstFit, rounds: NoiseRounds, unc: Uncertainty,
                    r_final: np.ndarray, *, n_jacobians_final: int, compile_s: float, fit_s: float,
                    jacobian: np.ndarray | None = None) -> FitResult:
    problem, fitted = setup.problem, rounds.fitted
    runs = (*first.results, *rounds.refits)
    history = [*first.best.history, *(info for r in rounds.refits for info in r.history)]
    return FitResult(problem=problem, u=np.asarray(fitted.u), params=problem.params_of(jnp.asarray(fitted.u)),
                     uncertainty=unc, sigma=rounds.sigma, sigma_given=setup.sigma_given,
                     cost=0.5 * float(r_final @ r_final), converged=fitted.converged, status=fitted.status,
                     message=fitted.message, iterations=sum(r.iterations for r in first.results),
                     n_simulations=sum(r.n_evaluations for r in runs),
                     n_jacobians=sum(r.n_jacobians for r in runs) + n_jacobians_final, history=history,
                     starts=list(first.reports), method=setup.method,
                     notes=[*setup.notes, *first.notes, *_cap_notes(rounds)],
                     compile_s=compile_s, fit_s=fit_s, dt=setup.dt,
                     residuals_si=raw_by_channel(problem, r_final, rounds.sigma),
                     log_likelihood=problem_log_likelihood(problem, r_final, rounds.sigma, setup.estimated,
                                                           rounds.model.loss, rounds.model.scale),
                     jacobian=jacobian)


def _cap_notes(rounds: NoiseRounds) -> list[str]:
    if not rounds.capped:
        return []
    return [f"the noise rounds stopped at their cap of {rounds.capped} before the noise levels settled (to "
            f"{100 * SIGMA_RTOL:g} %): the noise levels and error bars are those of the last round"]

