"""Nuisance coordinates that run through the simulation: the fitted initial states of
traces (issue 13, item 3; `initial_state.InitialStateCoords`).

They are coordinates of u after the physical ones, fitted jointly with exact Jacobian
columns. The physical parameters' covariance is the marginal one: with
J = [J_p, J_n], the Schur complement J_p^T (I - Q Q^T) J_p, Q an orthonormal basis of
J_n's columns, is the inverse of the physical block of (J^T J)^-1, so `marginal_jacobian`
hands `uncertainty.analyse` the projected columns (I - Q Q^T) J_p and the error bars
include the nuisance's correlation.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np

from ..data.experiments import make_experiment
from .result import FitError, InitialStateEstimate
from .initial_state import COORD_SCALES, THETA_SCAN, UNITS, quasi_static_phi, scan_angles, start_candidates
from .objective import FitProblem, noise_floor
from .optimize import Tolerances, levenberg_marquardt
from .robust import mad_sigma, rho

START_SPAN_S = 5e-3
"""Span at a trace's start over which `refine_initial_states` fits its state [s]: long
enough for the payload's speed to show in ``y_mm`` and the pressure (the payload's time
constant m / b_v is ~15 ms, the pressure's response to a speed error ~1 ms), short enough
that the error of the starting parameters has not yet built up along the trace."""
START_MIN_SAMPLES = 12
"""At least this many samples in that span (a slow recording: 12 samples at 2 kHz)."""
START_SPANS = (0.3, 1.0)
"""The fractions of that span fitted in turn (a continuation)."""
START_TOL = Tolerances(xtol=1e-6, ftol=1e-4, gtol=1e-6, decrement=1e-2, max_iter=12)
"""The refinement's tolerances: a first guess for the joint fit, not an estimate."""

RANK_RTOL = 1e-10
"""Columns of J_n below this fraction of the largest singular value span nothing."""


def marginal_jacobian(J: np.ndarray, n_physical: int) -> np.ndarray:
    """The physical columns with the nuisance columns' span projected out (module
    docstring); J itself when there are no nuisance columns."""
    J = np.asarray(J, dtype=float)
    if J.shape[1] == n_physical:
        return J
    Jp, Jn = J[:, :n_physical], J[:, n_physical:]
    U, s, _ = np.linalg.svd(Jn, full_matrices=False)
    Q = U[:, s > RANK_RTOL * (s[0] if s.size else 0.0)]
    return Jp - Q @ (Q.T @ Jp)


def full_covariance(J: np.ndarray) -> np.ndarray:
    """cov(u) of every coordinate, (J^T J)^+ (pseudo-inverse: an undetermined direction
    gets no variance here; `uncertainty.analyse` flags the physical ones)."""
    return np.linalg.pinv(np.asarray(J, dtype=float).T @ np.asarray(J, dtype=float))


def initial_estimates(problem, u: np.ndarray, cov: np.ndarray) -> tuple[InitialStateEstimate, ...]:
    """Each fitted initial state's fields, SI, with standard errors from ``cov``; and the
    phi the simulation started from, which is not an estimate: the valve chamber forgets
    its initial phi within microseconds, so the data do not determine it, and the fit set
    it from the barrel's force balance (`initial_state.quasi_static_phi`). Its standard
    error is NaN (JSON null: undetermined), so that nobody reads it as measured."""
    import jax.numpy as jnp

    params = problem.params_of(jnp.asarray(u))
    out, k = [], problem.n_free
    for b in problem.initial:
        idx = np.arange(k, k + b.size)
        block = np.asarray(u[k:k + b.size], dtype=float)
        C = np.asarray(cov)[np.ix_(idx, idx)]
        vals = b.values(block)
        for j, f in enumerate(b.fields):
            name = "initial_theta" if f == "theta" else f"initial_{f}"
            se = float(np.sqrt(max(C[j, j], 0.0))) * COORD_SCALES[f]
            out.append(InitialStateEstimate(b.experiment, name, float(vals[f]), se, UNITS[f]))
        phi = quasi_static_phi(vals["E"], vals["dE"], vals["P_v"], vals["theta"], params)
        out.append(InitialStateEstimate(b.experiment, "initial_phi", float(phi), float("nan"), UNITS["phi"]))
        k += b.size
    return tuple(out)


def scan_initial_angles(setup, compiled, say):
    """`stages`'s stage after compiling, with fitted initial states: the first guess of
    each fitted trace's shaft angle: the best of `THETA_SCAN`
    angles around the turn by that trace's own residuals (the cost is periodic in the
    angle, and a step from the wrong half-turn would climb the wrong side)."""
    import jax.numpy as jax_numpy

    problem = setup.problem
    u0 = problem.start_coords()
    theta_at = [sl.start + b.fields.index("theta") for b, sl in zip(problem.initial, _block_slices(problem).values())]
    angles = scan_angles()
    costs = []  # per angle: {index in problem.initial: the trace's cost}
    for a in angles:
        u = u0.copy()
        u[theta_at] = a
        r, _ = setup.model.apply(np.asarray(compiled.residuals(jax_numpy.asarray(u),
                                                              setup.sigma_vector(setup.sigma_start))))
        costs.append(_trace_costs(problem, r))
    initial = []
    for j, b in enumerate(problem.initial):
        start = b.start.copy()
        start[b.fields.index("theta")] = angles[int(np.argmin([c[j] for c in costs]))]
        initial.append(dataclasses.replace(b, start=start))
    say(f"initial shaft angles (first guess of {THETA_SCAN} tried): "
        + ", ".join(f"{Path(problem.experiments[b.experiment].name).name} {b.start[b.fields.index('theta')]:.2f} rad"
                    for b in initial))
    return dataclasses.replace(setup, problem=problem.with_initial(initial))


def short_trace(trace, span_s: float = START_SPAN_S, min_samples: int = START_MIN_SAMPLES):
    """The trace's first samples: those within ``span_s`` of the first, at least ``min_samples``."""
    t = np.asarray(trace.t, dtype=float)
    n = min(t.size, max(min_samples, int(np.searchsorted(t - t[0], span_s, side="right"))))
    cut = (lambda a: None if a is None else np.asarray(a)[:n])  # noqa: E731
    return dataclasses.replace(trace, t=t[:n], X=cut(trace.X), Y_ref=cut(trace.Y_ref), F_c=cut(trace.F_c),
                               omega=cut(trace.omega), measured={c: cut(v) for c, v in trace.measured.items()},
                               rows=cut(trace.rows))


def refine_initial_states(setup, compile_short, say):
    """`stages`'s stage after compiling, with fitted initial states: a first guess of each
    fitted trace's state that starts the joint fit in the right basin.

    The guess from the first samples (`initial_state_guess`) can be bars off where the
    pressure rings between samples, and the shaft angle is unknown; from a wrong start the
    joint fit of a late-started sine trace ends in a wrong basin (measured on 2-20 kHz
    sets: omega_c, b_e, C_d 7-30 error bars off), while from the true state it recovers
    the truth. So each trace's start is chosen on its first `START_SPAN_S` alone, with the
    parameters held at their starting values (the span is short enough that their error
    has not built up): every `start_candidates` guess is scored there; at each of the
    `THETA_SCAN` shaft angles the best-scoring one is fitted there (state only, by
    continuation over `START_SPANS`, `START_TOL`; from a neighbouring angle that fit
    can end in a local minimum), and the best fit is the start. ``compile_short(setup)``
    compiles a setup's residuals (`setup.compile_residuals`); the traces' first spans
    form one problem (one compile), each trace its own block of it."""
    import jax.numpy as jax_numpy

    problem = setup.problem
    traces = [problem.experiments[b.experiment].dataset for b in problem.initial]
    blocks = [dataclasses.replace(b, experiment=j) for j, b in enumerate(problem.initial)]
    # No free parameters: they are held at their starting values (the base), and the
    # Jacobian has the states' columns only.
    short_problem = FitProblem.build([make_experiment(short_trace(t), dt=setup.dt) for t in traces], (),
                                     problem.params_of(jax_numpy.asarray(problem.start_coords()))).with_initial(blocks)
    short = dataclasses.replace(setup, problem=short_problem)
    compiled = compile_short(short)
    s = short.sigma_vector(setup.sigma_start)
    where = _block_slices(short_problem)
    candidates = [start_candidates(t, b) for t, b in zip(traces, blocks)]

    def per_trace_cost(u):
        r = np.asarray(compiled.residuals(jax_numpy.asarray(u), s))
        return _trace_costs(short_problem, r)

    def with_starts(starts):
        return np.concatenate(list(starts))

    theta_at = [b.fields.index("theta") for b in blocks]
    n_cand = max(len(c) for c in candidates)
    scores = np.full((len(blocks), n_cand), np.inf)
    for k in range(n_cand):
        costs = per_trace_cost(with_starts(c[min(k, len(c) - 1)] for c in candidates))
        scores[:, k] = [costs[j] for j in range(len(blocks))]
    best = {j: (np.inf, blocks[j].start) for j in range(len(blocks))}
    keep = np.arange(sum(b.size for b in blocks))
    for a in scan_angles():  # the best-scoring candidate at each angle, refined
        starts = []
        for j, c in enumerate(candidates):
            at = [k for k in range(len(c)) if np.isclose(c[k][theta_at[j]], a)]
            starts.append(c[min(at, key=lambda k: scores[j, k])])
        u = _state_only_fit(compiled.residuals_and_jacobian, with_starts(starts), keep, s, short_problem)
        costs = per_trace_cost(u)
        for j in range(len(blocks)):
            if math.isfinite(costs[j]) and costs[j] < best[j][0]:
                best[j] = (costs[j], np.asarray(u[where[j]], dtype=float))
    initial = [dataclasses.replace(b, start=best[j][1]) for j, b in enumerate(problem.initial)]
    say("initial states (first guess fitted to each trace's first "
        f"{START_SPAN_S * 1e3:g} ms): " + ", ".join(
            f"{Path(problem.experiments[b.experiment].name).name} P_v {b.values(b.start)['P_v'] / 1e5:.2f} bar, "
            f"dY {b.values(b.start)['dY'] * 1e3:.1f} mm/s, theta {b.values(b.start)['theta']:.2f} rad"
            for b in initial))
    return dataclasses.replace(setup, problem=problem.with_initial(initial))


def _block_slices(problem) -> dict[int, slice]:
    """{index in ``problem.initial``: slice of u} of the nuisance blocks."""
    out, k = {}, problem.n_free
    for j, b in enumerate(problem.initial):
        out[j] = slice(k, k + b.size)
        k += b.size
    return out


def _trace_costs(problem, r) -> dict[int, float]:
    """{index in ``problem.initial``: sum of squared residuals of its trace}."""
    index = {b.experiment: j for j, b in enumerate(problem.initial)}
    costs = {j: 0.0 for j in index.values()}
    for e, _, sl in problem.blocks():
        if e in index:
            costs[index[e]] += float(r[sl] @ r[sl])
    return {j: (c if math.isfinite(c) else math.inf) for j, c in costs.items()}


def _span_rows(problem, fraction: float) -> np.ndarray:
    """Row weights: 1 on each channel's first ``fraction`` of samples (at least 3), else 0."""
    rows = np.zeros(sum(sl.stop - sl.start for _, _, sl in problem.blocks()))
    for _, _, sl in problem.blocks():
        n = sl.stop - sl.start
        rows[sl.start:sl.start + min(n, max(3, int(math.ceil(fraction * n))))] = 1.0
    return rows


def _state_only_fit(res_jac, u0, keep, s, problem) -> np.ndarray:
    """u0 with the coordinates ``keep`` fitted by LM (`START_TOL`), the others held, by
    continuation over the span (`START_SPANS`: the first samples alone determine the
    state's values and slopes, and each longer span starts near its optimum); u0 when
    the fit fails."""
    import jax.numpy as jax_numpy

    u = np.asarray(u0, dtype=float)
    for fraction in START_SPANS:
        rows = _span_rows(problem, fraction)
        u_full = u.copy()

        def sub(v, s_, u_full=u_full, rows=rows):
            w = u_full.copy()
            w[keep] = v
            r, J = res_jac(jax_numpy.asarray(w), s_)
            return np.asarray(r) * rows, np.asarray(J)[:, keep] * rows[:, None]

        out = levenberg_marquardt(None, sub, u_full[keep], s, tol=START_TOL)
        if math.isfinite(out.cost):
            u[keep] = out.u
    return u


def trace_misfits(setup, compiled, u, sigma) -> dict[int, float]:
    """Each fitted trace's mean squared least-squares residual at u (offsets removed)."""
    import jax.numpy as jax_numpy

    r = np.asarray(compiled.residuals(jax_numpy.asarray(u), setup.sigma_vector(sigma)))
    z = setup.model.first_fit_model().projected(r)[0]
    traces = {b.experiment for b in setup.problem.initial}
    sums = {i: [0.0, 0] for i in traces}
    for e, _, sl in setup.problem.blocks():
        if e in traces:
            sums[e][0] += float(z[sl] @ z[sl])
            sums[e][1] += sl.stop - sl.start
    return {i: s / max(n, 1) for i, (s, n) in sums.items()}


HORIZON_GROWTH = 3.0
"""Each horizon of `_enter_by_horizon` is this many times the last (from `START_SPAN_S`):
a trace of 200 ms takes 5, 15, 45, 135 ms, then all of it."""


def _horizon_rows(problem, experiment: int, horizon_s: float, rows: np.ndarray | None = None) -> np.ndarray:
    """Row weights: ``rows`` (default all 1) with the rows of ``experiment`` sampled
    later than ``horizon_s`` after its first sample set to 0."""
    n_rows = sum(sl.stop - sl.start for _, _, sl in problem.blocks())
    out = np.ones(n_rows) if rows is None else np.array(rows, dtype=float)
    t = np.asarray(problem.experiments[experiment].x, dtype=float)
    for e, _, sl in problem.blocks():
        if e == experiment:
            n = sl.stop - sl.start
            # (a sample at the horizon is in it despite the rounding of t - t[0])
            m = int(np.searchsorted(t - t[0], horizon_s * (1 + 1e-9), side="right")) if t.size == n else n
            out[sl.start + max(3, min(m, n)):sl.stop] = 0.0
    return out


def _enter_by_horizon(problem, optimise, u, sigma, start_index: int, experiment: int, others, waiting, rows,
                      tol, *, with_parameters: bool = True):
    """One trace's entry into the first fit (`staged_first_fit`), by continuation over its
    horizon: on its first `START_SPAN_S`, then `HORIZON_GROWTH` times longer each stage,
    its state alone (``others`` held), then (``with_parameters``) with the parameters
    (``waiting`` held; the traces entered before weigh in whole, ``rows``), `START_TOL`;
    then everything entered over the whole trace (``tol``). Returns the last
    `optimise` result. The first trace to enter fits its state alone on each horizon:
    the parameters are the defaults then, and fitted with the steady curves on its
    first milliseconds they went astray (measured: the 5 kHz set below ended at C_d
    0.22 for 0.62).

    Why: a late-started trace's shaft angle has a narrow basin over the whole trace. It
    sets the phase of the pistons' force S_p P_v cos(theta) (MODEL.md section 3) all
    along the trace: measured on a 5 kHz and a 20 kHz set (200 ms traces) at the true
    parameters, the cost trebles 0.01 rad from the true angle, and a state-only fit of
    the whole trace from 0.016-0.046 rad off stalls at 7-3000x the truth's cost. The
    first milliseconds pin the state (5 kHz set: 15 ms fitted to the noise, theta
    within 0.002 rad), but what the traces entered before leave undetermined (b_e
    there: 7.6x its true value) misleads the state on a longer span; so each horizon
    fits the parameters too, and each longer one starts inside its basin (that set:
    theta within 0.001 rad and the parameters within 7 % after the first fit, from
    0.016 rad and 4x b_e before)."""
    t = np.asarray(problem.experiments[experiment].x, dtype=float)
    duration = float(t[-1] - t[0]) if t.size else 0.0
    horizon = START_SPAN_S
    while horizon < duration:
        within = _horizon_rows(problem, experiment, horizon, rows)
        for hold in (others, waiting) if with_parameters else (others,):
            out = optimise(u, sigma, start_index, tol=START_TOL, hold=hold, rows=within)
            u = out.u if math.isfinite(out.cost) else u
        horizon *= HORIZON_GROWTH
    return optimise(u, sigma, start_index, tol=tol, hold=waiting, rows=rows)


def staged_first_fit(setup, compiled, optimise, u_start, sigma, start_index: int, *, tol):
    """The least-squares first fit with fitted initial states, by continuation over the traces.

    From the defaults a recording that starts in motion is no convex problem on its own:
    its state errors grow along the trace (measured on data/realistic's sine_force: with
    the true initial state held, least squares from the defaults ends at C_d 0.59,
    omega_c 1.3, 90 noise levels of p_bar), while the steady curves and a trace that
    starts near rest lead the parameters into the right basin. So the traces enter one
    at a time, best-fitting at the start first (`trace_misfits`): its state alone at the
    parameters so far (the guess from its first samples is rough), then everything
    fitted so far; or, where its block says ``by_horizon``, by continuation over its
    horizon (`_enter_by_horizon`). A trace not yet entered has its rows left out and its
    state held. ``optimise(u, sigma, k, tol=,
    hold=, rows=)`` is one least-squares run (`setup.run_optimiser`).
    """
    problem = setup.problem
    misfit = trace_misfits(setup, compiled, u_start, sigma)
    order = sorted(problem.initial, key=lambda b: misfit[b.experiment])
    where, k = {}, problem.n_free
    for b in problem.initial:
        where[b.experiment] = tuple(range(k, k + b.size))
        k += b.size
    n_rows = sum(sl.stop - sl.start for _, _, sl in problem.blocks())
    u, out = np.asarray(u_start, dtype=float), None
    for j, b in enumerate(order):
        entered = {c.experiment for c in order[:j + 1]}
        waiting = tuple(i for c in order[j + 1:] for i in where[c.experiment])
        rows = np.ones(n_rows)
        for e, _, sl in problem.blocks():
            if e in where and e not in entered:
                rows[sl] = 0.0
        rows = rows if waiting else None
        others = tuple(i for i in range(u.size) if i not in where[b.experiment])
        if b.by_horizon:
            out = _enter_by_horizon(problem, optimise, u, sigma, start_index, b.experiment, others, waiting, rows,
                                    tol, with_parameters=j > 0)
        else:
            warm = optimise(u, sigma, start_index, tol=tol, hold=others, rows=rows)
            u = warm.u if math.isfinite(warm.cost) else u
            out = optimise(u, sigma, start_index, tol=tol, hold=waiting, rows=rows)
        u = out.u if math.isfinite(out.cost) else u
    return out


START_STRATEGIES = ("first samples", f"refined on the first {START_SPAN_S * 1e3:g} ms",
                    f"refined on the first {START_SPAN_S * 1e3:g} ms, entered by horizon")
"""The initial-state strategies a late-started fit runs from (`start_strategies`)."""
PRUNE_PER_SAMPLE = 2.0
"""A strategy whose first fit's -log L exceeds the best one's by more than this per
residual row (its noise levels e^2 times the best's on average) gets no noise rounds.
The rounds go on optimising (each re-fit runs to its tolerance), so each run's -log L
moves far (measured: 0.3 per row on data/realistic's right basin, 2.3 on a 2 kHz set),
and so can the gap between two strategies: measured 0.14 and 0.5 per row (the 2 kHz set,
data/realistic), 1.4 on a 20 kHz set, where the first fit's order flipped. Pruned by
this margin: the wrong basins' first fits 3.2 per row (a 2 kHz set) and 4.3
(data/realistic) behind; without it data/realistic's fit took 205 s instead of 105 s."""


@dataclasses.dataclass(frozen=True)
class StrategyRun:
    """A fit's first fit (and noise rounds) from one initial-state strategy, and its likelihood."""

    name: str
    setup: object
    """The `setup.FitSetup` whose initial blocks start where the strategy put them."""
    first: object
    first_neg_log_likelihood: float
    """`first_fit_likelihood`."""
    rounds: object = None
    """None where the strategy was pruned after its first fit (`PRUNE_PER_SAMPLE`)."""
    cost: float = math.inf
    """The final (robust) cost, sum rho(z) at the run's own noise levels."""
    neg_log_likelihood: float = math.inf
    """cost + sum over channels of N_c log sigma_c (SI): comparable between runs whose
    noise estimates differ, unlike the cost (each run's sigma absorbs its misfit)."""


def start_strategies(setup, compiled, compile_short, say) -> tuple[tuple[str, object], ...]:
    """The setups a fit with fitted initial states runs from, one per `START_STRATEGIES`:
    the guess from the first samples with the best shaft angle of the whole trace
    (`scan_initial_angles`), and that guess refined on each trace's first span
    (`refine_initial_states`), and that refined guess with each later trace entering the
    first fit by continuation over its horizon (`_enter_by_horizon`: measured on a
    5 kHz set, where the other two end 7-28 error bars off, it recovers the truth
    within 3.1, while on a 5 kHz set started later it ends 16 off). Neither cost at the
    starting parameters tells which start
    leads the joint fit into the right basin (measured: data/realistic's refined start
    ends at omega_c -> 0, the first-samples start at the truth; on 2 kHz sets with a
    pressure that rings between samples it is the other way round), so all are run and
    the fit's own likelihood decides (`best_start_strategy`)."""
    refined = refine_initial_states(setup, compile_short, say)
    by_horizon = [dataclasses.replace(b, by_horizon=True) for b in refined.problem.initial]
    return ((START_STRATEGIES[0], scan_initial_angles(setup, compiled, say)),
            (START_STRATEGIES[1], refined),
            (START_STRATEGIES[2], dataclasses.replace(refined, problem=refined.problem.with_initial(by_horizon))))


def _neg_log_likelihood(setup, z, sigma, model) -> tuple[float, float]:
    """(sum rho(z), sum rho(z) + sum_c N_c log sigma_c) for projected residuals z."""
    cost = float(np.sum(rho(z, model.loss, model.scale)))
    if not math.isfinite(cost):
        return math.inf, math.inf
    return cost, cost + sum((sl.stop - sl.start) * math.log(max(sigma[c], 1e-300))
                            for _, c, sl in setup.problem.blocks())


def first_fit_likelihood(setup, compiled, first) -> float:
    """-log L (up to a constant) after the first fit, at the noise levels its residuals
    give (median absolute residual for a robust loss, else root mean square: what the
    first noise round estimates, at least the channel's `objective.noise_floor`), the
    loss's own rho."""
    import jax.numpy as jax_numpy

    ls = setup.model.first_fit_model()
    t = first.best.r
    if t is None:
        t = ls.apply(np.asarray(compiled.residuals(jax_numpy.asarray(first.best.u),
                                                   setup.sigma_vector(setup.sigma_start))))[0]
    z = ls.residuals_of(np.asarray(t, dtype=float))
    raw = {c: np.concatenate([z[sl] for _, ch, sl in setup.problem.blocks() if ch == c]) * setup.sigma_start[c]
           for c in setup.estimated}
    if not all(np.all(np.isfinite(v)) for v in raw.values()):
        return math.inf
    estimate = mad_sigma if setup.model.robust else (lambda v: float(np.sqrt(np.mean(v ** 2))))
    sigma = {**setup.sigma_start,
             **{c: max(estimate(v), noise_floor(setup.problem, c)) for c, v in raw.items()}}
    scale = setup.problem.residual_scale(setup.sigma_start) / setup.problem.residual_scale(sigma)
    return _neg_log_likelihood(setup, setup.model.projected(z * scale)[0], sigma, setup.model)[1]


def likelihood_of(setup, compiled, rounds) -> tuple[float, float]:
    """(cost, -log L up to a constant) of the fit after its rounds: the projected
    residuals z at the final noise levels, cost = sum rho(z) (the robust loss's; the
    noise of MODEL.md is Gaussian), -log L = cost + sum_c N_c log sigma_c."""
    import jax.numpy as jax_numpy

    r = np.asarray(compiled.residuals(jax_numpy.asarray(rounds.fitted.u), setup.sigma_vector(rounds.sigma)))
    return _neg_log_likelihood(setup, rounds.model.projected(r)[0], rounds.sigma, rounds.model)


def best_start_strategy(setup, compiled, compile_short, first_of, rounds_of, say) -> StrategyRun:
    """The first fit (``first_of(setup)``, `stages.first_fit`: ``--starts`` within each
    strategy, so a start's strategy is part of what a start is) from each of
    `start_strategies`, then the noise rounds (``rounds_of(setup, first)``,
    `stages.model_rounds`) from those within `PRUNE_PER_SAMPLE` of the best first fit;
    the run with the lowest final -log L is kept. A strategy whose first fit fails
    (`FitError`) loses."""
    runs = []
    for name, candidate in start_strategies(setup, compiled, compile_short, say):
        say(f"initial state from {name}: first fit")
        try:
            first = first_of(candidate)
        except FitError as err:
            say(f"initial state from {name}: failed ({err})")
            continue
        runs.append(StrategyRun(name, candidate, first, first_fit_likelihood(candidate, compiled, first)))
    if not runs:
        raise FitError("the fit failed from every initial-state strategy")
    best_first = min(x.first_neg_log_likelihood for x in runs)
    margin = PRUNE_PER_SAMPLE * sum(sl.stop - sl.start for _, _, sl in setup.problem.blocks())
    for k, x in enumerate(runs):
        if not math.isfinite(best_first) or x.first_neg_log_likelihood - best_first <= margin:
            say(f"initial state from {x.name}: noise rounds")
            try:
                rounds = rounds_of(x.setup, x.first)
            except FitError as err:
                say(f"initial state from {x.name}: failed ({err})")
                continue
            runs[k] = dataclasses.replace(x, rounds=rounds, **dict(zip(("cost", "neg_log_likelihood"),
                                                                       likelihood_of(x.setup, compiled, rounds))))
    finished = [x for x in runs if x.rounds is not None]
    if not finished:
        raise FitError("the fit failed from every initial-state strategy")
    best = min(finished, key=lambda x: x.neg_log_likelihood)
    say("initial-state strategies (-log L up to a constant): " + "; ".join(
        f"{x.name}: first fit -log L {x.first_neg_log_likelihood:.6g}, " + (
            f"final cost {x.cost:.6g}, -log L {x.neg_log_likelihood:.6g}" if x.rounds is not None
            else "no noise rounds (far behind)") for x in runs) + f"; kept: {best.name}")
    return best
