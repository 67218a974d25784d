"""Optimisers of the least-squares objective (issue 3, item 3).

* `levenberg_marquardt` (default): Levenberg-Marquardt with Marquardt's diagonal
  scaling and Nielsen's damping update, on the exact Jacobian of the residuals from
  forward-mode differentiation through the simulation (`jax.jvp` under `jax.vmap`,
  i.e. `jax.jacfwd` with the residuals from the same pass).
* `adam`, `lbfgs`: optax's Adam and L-BFGS on the cost 0.5 ||r||^2 (reverse mode).

All return an `OptimResult`; a progress callback receives one `IterationInfo` per
iteration (the CLI prints them). A NaN or inf in the residuals at the start, or a
search that cannot find a finite point, ends with ``status="nan"``; the caller must
not report such a result as a fit.
"""

from __future__ import annotations

import dataclasses
import math
import time
from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np


class IterationInfo(NamedTuple):
    iteration: int
    cost: float
    step_norm: float
    grad_norm: float
    damping: float
    accepted: bool
    elapsed_s: float


@dataclasses.dataclass
class OptimResult:
    u: np.ndarray
    cost: float
    converged: bool
    status: str
    """"converged", "max_iter" or "nan"."""
    message: str
    iterations: int
    n_evaluations: int
    """Residual evaluations (forward simulations of every experiment)."""
    n_jacobians: int
    history: list[IterationInfo]
    r: np.ndarray | None = None
    """Residuals at ``u`` (Levenberg-Marquardt only)."""
    J: np.ndarray | None = None
    """Their Jacobian at ``u`` (Levenberg-Marquardt only)."""


@dataclasses.dataclass(frozen=True)
class Tolerances:
    """Convergence criteria: stop when any holds (after at least one accepted step).

    * ``xtol``: the step in fitted coordinates is below xtol * (||u|| + xtol);
    * ``ftol``: the relative cost reduction of an accepted step and the predicted one
      are both below ftol;
    * ``gtol``: the largest cosine between the residual vector and a Jacobian column,
      |J_i . r| / (||J_i|| ||r||), is below gtol (MINPACK's scale-free criterion).

    A step (accepted or not) below xtol also ends the search: the cost can no longer
    be decreased within round-off.
    """

    xtol: float = 1e-9
    ftol: float = 1e-12
    gtol: float = 1e-9
    decrement: float = 5e-5
    """Levenberg-Marquardt stops when the Gauss-Newton model promises a decrease of the
    cost, 0.5 g^T (J^T J)^-1 g, below this times the residuals' variance s^2 = 2 cost /
    (N - p): the parameters are then within sqrt(2 decrement) = 0.01 of their standard
    errors from the model's optimum (estimated from the residual scatter, so this holds
    whether or not the noise levels in use fit; noise-free data are fitted to
    round-off), far inside what the error bars resolve; on data/ this is what scipy's
    default ftol = 1e-8 amounts to (a cost change of 1e-8 x 3763). Measured on data/
    from the nominal start (with `fit`'s looser first round): 12 Jacobians instead of 13
    at 1e-3 standard errors, the estimates moving by at most 0.003 standard errors."""
    max_iter: int = 60
    max_step: float = 3.0
    """Largest change of any fitted coordinate in one step (a factor e^3 ~ 20 for a
    log-fitted parameter): keeps a weakly determined parameter from being thrown far
    away, where its log-space gradient vanishes and the search would stall. Measured
    on data/ from the nominal start: 1.0 takes 21 iterations (27 Jacobians), 3.0
    takes 14 (16), 10 takes 15 (16), all to the same cost."""


def make_residual_functions(residuals: Callable):
    """Jitted ``r(u, s, d)`` and ``(r, J)(u, s, d)`` for a residual function of
    (u, sigma, data); J = dr/du by forward mode sharing one primal pass."""

    def value_and_jac(u, s, d):
        # One forward-mode pass carrying all len(u) tangents (jvp under vmap: the primal
        # is computed once, unbatched). `jax.linearize` would instead store the whole
        # simulation's linearisation points for a second, tangent-only pass: twice the
        # passes over a long scan and a large memory footprint.
        f = lambda v: residuals(v, s, d)  # noqa: E731
        r, J = jax.vmap(lambda e: jax.jvp(f, (u,), (e,)), out_axes=(None, 1))(
            jnp.eye(u.shape[0], dtype=u.dtype))
        return r, J

    return jax.jit(residuals), jax.jit(value_and_jac)


def bind_data(fn, data):
    """``fn(u, s, data)`` as a function of (u, s)."""
    return lambda u, s: fn(u, s, data)


class LMState(NamedTuple):
    """Where Levenberg-Marquardt stands between iterations (optax-style: the counters
    live in the state)."""

    u: np.ndarray
    r: np.ndarray
    """Residuals at ``u``."""
    J: np.ndarray
    """Their Jacobian at ``u``."""
    cost: float
    damping: float
    """lambda, relative to the Marquardt scaling."""
    nu: float
    """Nielsen's growth factor of the damping after a rejected step."""
    scaling: np.ndarray | None
    """Marquardt's diagonal scaling so far (None before the first iteration)."""
    n_evaluations: int
    n_jacobians: int


class LMTrial(NamedTuple):
    """A trial step and the point it leads to."""

    u: np.ndarray
    step: np.ndarray
    r: np.ndarray
    J: np.ndarray | None
    """None when the trial was evaluated without its Jacobian (``res_fn`` given)."""
    cost: float
    predicted: float
    """The decrease of the cost that the Gauss-Newton model promises."""
    rho: float
    """Actual over predicted decrease (-1 when none is predicted)."""


def _all_finite(*arrays) -> bool:
    return all(bool(np.all(np.isfinite(a))) for a in arrays)


def _lm_start(res_jac_fn, u0, sigma, initial) -> LMState:
    """The state at ``u0``: residuals and Jacobian evaluated, or the caller's (the cost
    is NaN where they are not finite)."""
    u = np.asarray(u0, dtype=float)
    if initial is None:
        r, J = (np.asarray(a) for a in res_jac_fn(jnp.asarray(u), sigma))
        n_eval, n_jac = 1, 1
    else:
        r, J = (np.asarray(a, dtype=float) for a in initial)
        n_eval, n_jac = 0, 0
    cost = 0.5 * float(r @ r) if _all_finite(r, J) else math.nan
    return LMState(u, r, J, cost, 1e-3, 2.0, None, n_eval, n_jac)


def _marquardt_scaling(A: np.ndarray, previous: np.ndarray | None) -> np.ndarray:
    """diag(J^T J), floored, and kept non-decreasing over the iterations (as MINPACK
    does): a parameter whose sensitivity fades (a loss drifting to zero in log space)
    keeps the damping it had, instead of being left free to run away."""
    d_now = np.maximum(np.diag(A), 1e-12 * max(np.max(np.diag(A)), 1e-300))
    return d_now if previous is None else np.maximum(previous, d_now)


def _stationary(state: LMState, g: np.ndarray, A: np.ndarray, tol: Tolerances) -> str | None:
    """Why no further step is needed (gtol, or the promised decrement), or None."""
    col = np.sqrt(np.maximum(np.diag(A), 1e-300))
    if np.max(np.abs(g) / col) < tol.gtol * math.sqrt(2.0 * max(state.cost, 1e-300)):
        return "gradient below gtol"
    s2 = 2.0 * state.cost / max(state.r.shape[0] - state.u.shape[0], 1)
    if 0.5 * float(g @ np.linalg.lstsq(A, g, rcond=None)[0]) < tol.decrement * s2:
        return (f"further steps would move the parameters by less than "
                f"{math.sqrt(2.0 * tol.decrement):.0e} standard errors")
    return None


def _damped_step(A, g, scaling, damping, max_step) -> tuple[np.ndarray | None, float]:
    """The step of the damped normal equations (A + lambda D) step = -g, with the damping
    raised until no coordinate moves by more than max_step: the damping shrinks the
    weakly determined directions most, which is what a trust region should do.
    Returns (step or None where the equations stay singular, the damping used)."""
    step = None
    for _ in range(60):
        try:
            step = np.linalg.solve(A + damping * np.diag(scaling), -g)
        except np.linalg.LinAlgError:
            step = None
        if step is not None and np.max(np.abs(step)) <= max_step:
            break
        damping *= 4.0
    return step, damping


def _trial(res_fn, res_jac_fn, state: LMState, step, g, A, sigma) -> tuple[LMTrial, int]:
    """Evaluate the trial point u + step; returns it and the Jacobians this cost."""
    u_new = state.u + step
    if res_fn is None:
        # Residuals and Jacobian in one pass at every trial point: a rejected trial
        # costs a Jacobian, an accepted one no second simulation.
        r_new, J_new = (np.asarray(a) for a in res_jac_fn(jnp.asarray(u_new), sigma))
        n_jac = 1
    else:
        r_new, J_new, n_jac = np.asarray(res_fn(jnp.asarray(u_new), sigma)), None, 0
    cost_new = 0.5 * float(r_new @ r_new) if np.all(np.isfinite(r_new)) else math.inf
    predicted = -(g @ step) - 0.5 * step @ A @ step
    rho = (state.cost - cost_new) / predicted if predicted > 0 else -1.0
    return LMTrial(u_new, step, r_new, J_new, cost_new, predicted, rho), n_jac


def _is_accepted(trial: LMTrial) -> bool:
    """A trial is taken when it is finite and decreases the cost."""
    return bool(np.isfinite(trial.cost) and trial.rho > 0)


def _accept(res_jac_fn, state: LMState, trial: LMTrial, damping, n_jac, sigma) -> LMState:
    """Move to the trial point; Nielsen's damping decrease; its Jacobian (evaluated here
    when the trial was evaluated without it)."""
    damping *= max(1.0 / 3.0, 1.0 - (2.0 * trial.rho - 1.0) ** 3)
    if trial.J is None:
        r, J = (np.asarray(a) for a in res_jac_fn(jnp.asarray(trial.u), sigma))
        n_jac += 1
    else:
        r, J = trial.r, trial.J
    return LMState(trial.u, r, J, trial.cost, damping, 2.0, state.scaling, state.n_evaluations + 1, n_jac)


def _reject(state: LMState, damping, n_jac) -> LMState:
    """Stay; Nielsen's damping increase (by nu, which doubles at every rejection in a row)."""
    return state._replace(damping=damping * state.nu, nu=state.nu * 2.0, n_evaluations=state.n_evaluations + 1,
                          n_jacobians=n_jac)


def _small_step(state: LMState, step_norm: float, tol: Tolerances) -> bool:
    return step_norm < tol.xtol * (np.linalg.norm(state.u) + tol.xtol)


def _converged_after(state: LMState, trial: LMTrial, accepted: bool, cost_old: float,
                     tol: Tolerances) -> str | None:
    """Why the search ends after this step (xtol, ftol, exhausted damping), or None."""
    step_norm = float(np.linalg.norm(trial.step))
    if accepted:
        if _small_step(state, step_norm, tol):
            return "step below xtol"
        rel_red = (cost_old - trial.cost) / max(cost_old, 1e-300)
        if rel_red < tol.ftol and trial.predicted / max(cost_old, 1e-300) < tol.ftol:
            return "relative cost reduction below ftol"
    if _small_step(state, step_norm, tol):
        return "step below xtol"
    if state.damping > 1e30:
        return "no further decrease possible (damping exhausted)"
    return None


def levenberg_marquardt(res_fn, res_jac_fn, u0, sigma, *, tol: Tolerances = Tolerances(),
                        callback: Callable[[IterationInfo], None] | None = None,
                        initial: tuple | None = None) -> OptimResult:
    """Minimise 0.5 ||r(u)||^2 by Levenberg-Marquardt with exact Jacobians.

    An iteration: the Marquardt scaling, the stationarity tests, a damped step, its trial
    point, its acceptance (`_accept` / `_reject`, Nielsen's update), the stopping tests.

    ``initial``: the residuals and Jacobian at ``u0`` when the caller has them (a re-fit
    after new noise levels rescales the last ones), saving their evaluation.
    ``res_fn`` None: every trial point is evaluated by ``res_jac_fn`` (one compiled
    function instead of two).
    """
    t0 = time.perf_counter()
    state = _lm_start(res_jac_fn, u0, sigma, initial)
    if not _all_finite(state.r, state.J):
        return OptimResult(state.u, math.nan, False, "nan",
                           "the residuals or their Jacobian are NaN/inf at the starting point",
                           0, state.n_evaluations, state.n_jacobians, [])
    history: list[IterationInfo] = []
    status, message = "max_iter", f"stopped after {tol.max_iter} iterations without meeting the tolerances"
    it = 0
    for it in range(1, tol.max_iter + 1):
        g = state.J.T @ state.r
        A = state.J.T @ state.J
        state = state._replace(scaling=_marquardt_scaling(A, state.scaling))
        reason = _stationary(state, g, A, tol)
        if reason is not None:
            status, message = "converged", reason
            it -= 1
            break
        step, damping = _damped_step(A, g, state.scaling, state.damping, tol.max_step)
        if step is None:
            status, message = "converged", "the damped normal equations are singular"
            break
        trial, n_jac_trial = _trial(res_fn, res_jac_fn, state, step, g, A, sigma)
        accepted = _is_accepted(trial)
        step_norm = float(np.linalg.norm(step))
        cost_old, n_jac = state.cost, state.n_jacobians + n_jac_trial
        if accepted:
            state = _accept(res_jac_fn, state, trial, damping, n_jac, sigma)
            if not _all_finite(state.r, state.J):
                status, message = "nan", "the Jacobian became NaN/inf during the search"
                history.append(IterationInfo(it, state.cost, step_norm, math.nan, state.damping, True,
                                             time.perf_counter() - t0))
                break
        else:
            state = _reject(state, damping, n_jac)
        info = IterationInfo(it, state.cost, step_norm, float(np.max(np.abs(state.J.T @ state.r))),
                             float(state.damping), accepted, time.perf_counter() - t0)
        history.append(info)
        if callback is not None:
            callback(info)
        reason = _converged_after(state, trial, accepted, cost_old, tol)
        if reason is not None:
            status, message = "converged", reason
            break
    return OptimResult(state.u, state.cost, status == "converged", status, message, it, state.n_evaluations,
                       state.n_jacobians, history, state.r, state.J)


def _optax_minimise(res_fn, u0, sigma, optimizer, *, max_iter, tol: Tolerances, callback, use_value_fn):
    import optax

    def cost_fn(u):
        r = res_fn(u, sigma)
        return 0.5 * jnp.sum(r * r)

    value_and_grad = jax.jit(jax.value_and_grad(cost_fn))
    t0 = time.perf_counter()
    u = jnp.asarray(u0, dtype=float)
    state = optimizer.init(u)
    history = []
    best_u, best_cost = np.asarray(u), math.inf
    status, message = "max_iter", f"stopped after {max_iter} iterations"
    n_eval = 0

    @jax.jit
    def update(u, state, g, value):
        if use_value_fn:
            updates, state = optimizer.update(g, state, u, value=value, grad=g, value_fn=cost_fn)
        else:
            updates, state = optimizer.update(g, state, u)
        return optax.apply_updates(u, updates), state, updates

    prev = None
    it = 0
    for it in range(1, max_iter + 1):
        value, g = value_and_grad(u)
        n_eval += 1
        value = float(value)
        if not (math.isfinite(value) and bool(jnp.all(jnp.isfinite(g)))):
            status, message = "nan", "the cost or its gradient became NaN/inf"
            break
        if value < best_cost:
            best_u, best_cost = np.asarray(u), value
        u_next, state, upd = update(u, state, g, value)
        step_norm = float(jnp.linalg.norm(upd))
        info = IterationInfo(it, value, step_norm, float(jnp.max(jnp.abs(g))), math.nan, True,
                             time.perf_counter() - t0)
        history.append(info)
        if callback is not None:
            callback(info)
        if float(jnp.max(jnp.abs(g))) < tol.gtol * max(1.0, value):
            status, message = "converged", "gradient below gtol"
            break
        if prev is not None and abs(prev - value) < tol.ftol * max(abs(value), 1e-300) and step_norm < 1e-6:
            status, message = "converged", "relative cost change below ftol"
            break
        prev = value
        u = u_next
    if status == "nan" and not math.isfinite(best_cost):
        return OptimResult(np.asarray(u0), math.nan, False, "nan", message, it, n_eval, n_eval, history)
    return OptimResult(best_u, best_cost, status == "converged", status, message, it, n_eval, n_eval, history)


def adam(res_fn, u0, sigma, *, learning_rate=0.05, max_iter=300, tol: Tolerances = Tolerances(), callback=None):
    """optax Adam with a cosine-decay schedule on the cost."""
    import optax

    sched = optax.cosine_decay_schedule(learning_rate, max_iter, alpha=0.01)
    return _optax_minimise(res_fn, u0, sigma, optax.adam(sched), max_iter=max_iter, tol=tol,
                           callback=callback, use_value_fn=False)


def lbfgs(res_fn, u0, sigma, *, max_iter=150, tol: Tolerances = Tolerances(), callback=None):
    """optax L-BFGS with its zoom line search on the cost."""
    import optax

    return _optax_minimise(res_fn, u0, sigma, optax.lbfgs(), max_iter=max_iter, tol=tol,
                           callback=callback, use_value_fn=True)
