"""Optimisers of the least-squares objective (issue 3, item 3).

* `levenberg_marquardt` (default): Levenberg-Marquardt as a trust region with Moré's (1978)
  scaling and lambda (MINPACK's lmder, on an SVD of the scaled Jacobian) and Nielsen's (1999)
  factor on the radius after an accepted step, on the exact Jacobian of the residuals from
  forward-mode differentiation through the simulation (`jax.jvp` under `jax.vmap`, i.e.
  `jax.jacfwd` with the residuals from the same pass). It says "converged" only where the undamped
  Gauss-Newton step is small in standard errors, and "stalled" where it can make no progress short
  of that (issue 23; measured on the NIST StRD suite: experiments/benchmarks/bench_optimize.py).
  Where it crawls (a misfitting model: a large-residual problem) it forms the cost's Hessian once
  and steps, and tests, with Newton's model while that predicts better (`curvature`).
* `first_order.adam`, `first_order.lbfgs`: optax's Adam and L-BFGS on the cost
  0.5 ||r||^2 (reverse mode).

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

from . import curvature, lm_step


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
    """"converged", "stalled" (no progress possible, no minimum certified: see
    `levenberg_marquardt`), "max_iter", "budget" (a time budget ran out), "reweigh" (the
    cost stopped falling at provisional noise levels) or "nan"."""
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
    curvature: np.ndarray | None = None
    """The parts of the Hessian's correction M (`curvature.correction`), formed after a crawl
    or carried in, whichever model the last step preferred (Levenberg-Marquardt only)."""


@dataclasses.dataclass(frozen=True)
class Tolerances:
    """Stopping criteria.

    Levenberg-Marquardt ends "converged" only at a point where the undamped Gauss-Newton
    step is below ``decrement`` (in standard errors, see there) and either
    * ``gtol``: the largest cosine between the residual vector and a Jacobian column,
      |J_i . r| / (||J_i|| ||r||), is below gtol (MINPACK's scale-free criterion), or
    * the last accepted step decreased the cost by less than `CONFIRM` times the stopping
      decrement, or by less than ``ftol`` relative to the cost.
    It ends "stalled" when the damped step (or the trust region) falls below ``xtol``
    relative to ||u|| without that: no progress possible, no minimum certified.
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
    max_iter: int = 1000
    """MINPACK's budget for the harder StRD problems (Bennett5 from its first start takes 613
    iterations; MINPACK's 100 (n + 1) evaluations would stop it at 400). The fit: `FIT_TOLERANCES`."""
    max_step: float = math.inf
    """Largest change of any coordinate in one step: none by default, since a bound in absolute
    units means nothing for parameters of arbitrary scale (MGH10's b2 starts at 4e5 and must
    move by 3.9e5). The fit, whose coordinates are logs, bounds it (`FIT_TOLERANCES`)."""

    @classmethod
    def precise(cls, max_iter: int = 1000) -> "Tolerances":
        """To round-off, for reference problems (NIST StRD: 6 correct digits on every
        parameter needs steps of 4e-7 standard errors on ENSO, whose b8 has a standard
        error 2.4 times its value): the Gauss-Newton step below 1.4e-8 standard errors."""
        # ftol and gtol only confirm the decrement test: at the round-off of the cost.
        return cls(xtol=1e-15, ftol=1e-12, gtol=1e-10, decrement=1e-16, max_iter=max_iter)


FIT_TOLERANCES = Tolerances(max_iter=60, max_step=3.0)
"""The fit's: the default stopping tests, a bound on the step and a budget for log- and
logit-scaled coordinates.

* ``max_step`` 3.0: a factor e^3 ~ 20 at most per step for a log-fitted parameter, so that
  a weakly determined one is not thrown far away, where its log-space gradient vanishes and
  the search would stall. Measured on data/ from the nominal start: 1.0 takes 21 iterations
  (27 Jacobians), 3.0 takes 14 (16), 10 takes 15 (16), all to the same cost.
* ``max_iter`` 60: each iteration is a simulation of every trace and its Jacobian; data/
  converges in 7-9 iterations, data/realistic2 in 19-25; at the cap: "max_iter"."""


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
    """The Levenberg-Marquardt parameter lambda of the last step (relative to D^2; 0 for
    a Gauss-Newton step)."""
    radius: float
    """The trust region: the largest scaled step ||D step|| (Moré 1978)."""
    scaling: np.ndarray | None
    """Moré's scaling D so far (None before the first iteration)."""
    n_evaluations: int
    n_jacobians: int
    reduction: float
    """The cost decrease of the last accepted step (inf before the first)."""
    seen: np.ndarray | None = None
    """The largest norm of each Jacobian column at any iterate so far: whether the data
    ever saw that coordinate (`NEGLIGIBLE_COLUMN`)."""


class LMModel(NamedTuple):
    """The Gauss-Newton model at the current point, from the SVD of the column-scaled
    Jacobian J D^-1 = U diag(S) V^T: no normal equations, whose squared condition number
    hid the weakly scaled directions of Misra1c or MGH10 from the old stopping test."""

    S: np.ndarray
    Vt: np.ndarray
    c: np.ndarray
    """U^T r: the residuals in the range of the Jacobian."""
    rank: int
    decrement: float
    """The decrease that the undamped (minimum-norm) Gauss-Newton step promises,
    0.5 ||c||^2 over the resolved singular values: half its squared length in standard
    errors estimated with unit noise."""
    columns: np.ndarray | None = None
    """The norms of the Jacobian's columns (unscaled)."""
    negligible: np.ndarray | None = None
    """Which Jacobian columns are below `NEGLIGIBLE_COLUMN` of the largest: left out of
    the model (None: none)."""
    newton: bool = False
    """Whether the model is J^T J + M with the Hessian formed after a crawl (`curvature`):
    its step and ``decrement`` are then Newton's."""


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
    damping: float
    """lambda of this step."""


def _all_finite(*arrays) -> bool:
    return all(bool(np.all(np.isfinite(a))) for a in arrays)


def _lm_start(res_jac_fn, u0, sigma, initial) -> LMState:
    """The state at ``u0``: residuals and Jacobian evaluated, or the caller's (the cost
    is NaN where they are not finite). The trust radius is set at the first iteration."""
    u = np.asarray(u0, dtype=float)
    if initial is None:
        r, J = (np.asarray(a) for a in res_jac_fn(jnp.asarray(u), sigma))
        n_eval, n_jac = 1, 1
    else:
        r, J = (np.asarray(a, dtype=float) for a in initial)
        n_eval, n_jac = 0, 0
    cost = 0.5 * float(r @ r) if _all_finite(r, J) else math.nan
    return LMState(u, r, J, cost, 0.0, math.nan, None, n_eval, n_jac, math.inf)


def _more_scaling(columns: np.ndarray, previous: np.ndarray | None) -> np.ndarray:
    """Moré's scaling (MINPACK's mode 1): D_j = the largest norm of Jacobian column j
    so far, a zero column counted as 1. Non-decreasing: a parameter whose sensitivity
    fades (a loss drifting to zero in log space) keeps the damping it had instead of
    being left free to run away."""
    d_now = np.where(columns > 0, columns, 1.0)
    return d_now if previous is None else np.maximum(previous, d_now)


NEGLIGIBLE_COLUMN = 1e-9
"""A Jacobian column below this fraction of the largest column's norm is round-off of
the model (the simulation's Newton solver stops at 1e-8 of the scaled states), not a
sensitivity: Moré's scaling would blow it up to unit norm and let the step follow noise
(measured: calibration fits whose b_e column was 4e-14 of the largest stalled in 7 of 20
seeds at a point where the Gauss-Newton step on the other columns delivered its
promised decrease). Such a column is left out of the model, so its coordinate does not
move; the covariance flags the parameter as undetermined. A coordinate that had a
sensitivity at an earlier iterate and lost it (a plateau, as BoxBOD thrown to b2 ~ 1e2,
where exp(-b2 x) underflows) is no minimum: the fit is never "converged" there."""


def _svd_and_projection(A: np.ndarray, r: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(S, Vt, U^T r) of A's thin SVD; a tall A by one QR of [A | r] first (numpy's SVD forms
    U: 0.12-0.28 s an iteration of data/realistic's multiple shooting, 7650 x 146; the QR 0.05 s)."""
    if A.shape[0] <= 2 * (A.shape[1] + 1):
        U, S, Vt = np.linalg.svd(A, full_matrices=False)
        return S, Vt, U.T @ r
    R = np.linalg.qr(np.column_stack([A, r]), mode="r")  # R[:-1, -1] is Q^T r
    U, S, Vt = np.linalg.svd(R[:-1, :-1])
    return S, Vt, U.T @ R[:-1, -1]


def _gn_model(state: LMState, col: np.ndarray) -> LMModel:
    """The model at ``state``; ``col``: the norms of its Jacobian's columns."""
    negligible = col <= NEGLIGIBLE_COLUMN * float(np.max(col, initial=0.0))
    J = np.where(negligible[None, :], 0.0, state.J) if np.any(negligible) else state.J
    S, Vt, c = _svd_and_projection(J / state.scaling, state.r)
    # Singular values below round-off of the largest are unresolved: the minimum-norm
    # Gauss-Newton step leaves those directions alone.
    # Singular values whose square underflows (a channel at rest, J ~ 1e-239) are none.
    floor = max(S[0] * np.finfo(float).eps * max(state.J.shape), math.sqrt(np.finfo(float).tiny)) if S.size else 0
    rank = int(np.sum(S > floor))
    return LMModel(S, Vt, c, rank, 0.5 * float(c[:rank] @ c[:rank]), col,
                   negligible if np.any(negligible) else None)


# The step itself (Moré's lambda and the bound on one coordinate's change): `lm_step`.
_scaled_step, _damped_step = lm_step.scaled_step, lm_step.damped_step


def _trial(res_fn, res_jac_fn, state: LMState, model: LMModel, step, lam, sigma) -> tuple[LMTrial, int]:
    """Evaluate the trial point u + step; returns it and the Jacobians this cost."""
    u_new = state.u + step
    if res_fn is None:
        # Residuals and Jacobian in one pass at every trial point: a rejected trial
        # costs a Jacobian, an accepted one no second simulation.
        r_new, J_new = (np.asarray(a) for a in res_jac_fn(jnp.asarray(u_new), sigma))
        n_jac = 1
    else:
        r_new, J_new, n_jac = np.asarray(res_fn(jnp.asarray(u_new), sigma)), None, 0
    with np.errstate(over="ignore"):  # an overflowing trial is rejected, not an error
        cost_new = 0.5 * float(r_new @ r_new) if np.all(np.isfinite(r_new)) else math.inf
    predicted = lm_step.predicted_decrease(model, step * state.scaling)
    rho = (state.cost - cost_new) / predicted if predicted > 0 else -1.0
    return LMTrial(u_new, step, r_new, J_new, cost_new, predicted, rho, lam), n_jac


RADIUS_FACTOR = 1.0
"""The initial trust radius, times ||D u0|| (MINPACK's ``factor``)."""

ACCEPT_RHO = 1e-4
"""A trial is taken when it achieves this fraction of the promised decrease (MINPACK)."""


def _update(res_jac_fn, state: LMState, trial: LMTrial, radius, n_jac, sigma) -> LMState:
    """The trust-region update: after an accepted step (rho > ACCEPT_RHO) Nielsen's (1999)
    factor on the radius (lambda ~ 1 / radius): radius = ||D step|| / max(1/3,
    1 - (2 rho - 1)^3), so up to 3x after an exact model prediction and a smooth shrink
    below rho = 1/2; after a rejected one MINPACK's shrink (Moré 1978). Measured on the
    StRD suite against MINPACK's update (x2 only above rho = 3/4, else kept or halved):
    54/54 either way, 1796 Jacobians instead of 3081; on data/ 12 instead of 14. Moves to
    the trial point when accepted (its Jacobian evaluated here when the trial was
    evaluated without it)."""
    pnorm = float(np.linalg.norm(trial.step * state.scaling))
    if trial.rho > ACCEPT_RHO:
        radius = pnorm / max(1.0 / 3.0, 1.0 - (2.0 * trial.rho - 1.0) ** 3)
    else:
        if state.reduction == math.inf and state.n_evaluations <= 1:
            radius = min(radius, pnorm)  # MINPACK: the first step bounds the initial radius
        # MINPACK's factor: 1/2, less after a cost increase (from the directional
        # derivative g.step and the actual increase), never below 1/10.
        scale = max(state.cost, np.finfo(float).tiny)  # an exact fit has cost 0
        actred = (state.cost - trial.cost) / scale if math.isfinite(trial.cost) else -math.inf
        dirder = float(state.J.T @ state.r @ trial.step) / (2.0 * scale)
        temp = 0.5 if actred >= 0 else 0.5 * dirder / (dirder + 0.5 * actred)
        temp = 0.1 if not temp >= 0.1 or trial.cost > 100.0 * state.cost else temp
        radius = temp * min(radius, 10.0 * pnorm)
    state = state._replace(damping=trial.damping, radius=radius, n_evaluations=state.n_evaluations + 1,
                           n_jacobians=n_jac)
    if not trial.rho > ACCEPT_RHO:
        return state
    if trial.J is None:
        r, J = (np.asarray(a) for a in res_jac_fn(jnp.asarray(trial.u), sigma))
        n_jac += 1
    else:
        r, J = trial.r, trial.J
    return state._replace(u=trial.u, r=r, J=J, cost=trial.cost, n_jacobians=n_jac,
                          reduction=state.cost - trial.cost)


CONFIRM = 100.0
"""The last accepted step confirms convergence when it decreased the cost by less than
CONFIRM x the stopping decrement (it moved by less than sqrt(CONFIRM) = 10 times the
stopping distance): two small steps in a row, not one promise of the model."""


def _variance(state: LMState) -> float:
    return 2.0 * state.cost / max(state.r.shape[0] - state.u.shape[0], 1)


def _se_distance(model: LMModel, state: LMState) -> float:
    """The Gauss-Newton step's length in standard errors (noise from the residual scatter)."""
    return math.sqrt(2.0 * model.decrement / max(_variance(state), 1e-300))


def _converged(state: LMState, model: LMModel, tol: Tolerances) -> str | None:
    """Why the current point is a minimum, or None: the undamped Gauss-Newton step moves
    the parameters by less than sqrt(2 decrement) standard errors, and a gradient test
    (MINPACK's cosine, below gtol) or a relative-reduction test (the last accepted step
    decreased the cost by less than CONFIRM x the stopping decrement, or by a relative
    ftol) holds."""
    n_negligible = 0 if model.negligible is None else int(np.sum(model.negligible))
    if model.rank < state.u.shape[0] - n_negligible:
        return None  # an unresolved direction: its standard error is infinite
    if _lost_sensitivity(state, model):
        return None  # a plateau: the coordinate mattered elsewhere
    # (A column negligible at every iterate is no direction the data resolve at all: the
    # minimum is the other coordinates', and the covariance reports it undetermined.)
    s2 = _variance(state)
    gn = _scaled_step(model, 0.0) / state.scaling
    if float(np.linalg.norm(gn)) <= tol.xtol * (float(np.linalg.norm(state.u)) + tol.xtol):
        # Noise-free data: the residuals are round-off, and so would be their "standard
        # errors"; a step that leaves u unchanged to xtol is a minimum to round-off.
        return f"the Gauss-Newton step is below xtol ({float(np.linalg.norm(gn)):.1e})"
    # A decrease below the rounding of the cost itself (eps cost) can be neither realised
    # nor checked: the tightest decrement that means anything (Tolerances.precise).
    threshold = max(tol.decrement * s2, np.finfo(float).eps * state.cost)
    if not model.decrement <= threshold:
        return None
    cosine = np.abs(state.J.T @ state.r) / np.maximum(model.columns, 1e-300) / math.sqrt(max(2.0 * state.cost, 1e-300))
    small = (f"the {'Newton' if model.newton else 'Gauss-Newton'} step is {_se_distance(model, state):.1e} "
             "standard errors "
             f"(< {math.sqrt(2.0 * threshold / max(s2, 1e-300)):.0e})")
    if float(np.max(cosine, initial=0.0)) < tol.gtol:
        return small + " and the gradient is below gtol"
    if state.reduction < CONFIRM * tol.decrement * s2 or state.reduction < tol.ftol * state.cost:
        return small + " and so was the last step"
    return None


def _lost_sensitivity(state: LMState, model: LMModel) -> bool:
    """Whether a column negligible now had a sensitivity at an earlier iterate."""
    if model.negligible is None or state.seen is None:
        return False
    return bool(np.any(model.negligible & (state.seen > NEGLIGIBLE_COLUMN * float(np.max(state.seen)))))


REWEIGH_STEPS = 3
"""`levenberg_marquardt`'s ``reweigh_rtol`` looks at the cost over this many accepted steps."""
REWEIGH_RTOL = 1e-4
"""The ``reweigh_rtol`` of a fit at noise levels that its residuals are to re-estimate (a
noise round whose levels moved by more than their tolerance; a reduced model of a
comparison at the full fit's levels): it ends once its last `REWEIGH_STEPS` steps lowered
the cost by less than this fraction, and the round at settled levels runs to the
tolerances. At unsettled levels a misfitting model is a large-residual problem, where the
Gauss-Newton model misjudges the curvature along a weakly determined coordinate (a slow
sweep's shaft angle) and the fit crawls or zig-zags to its iteration cap. Measured on the
variant set of docs/model-structure.md (seed 2): the reduced model without stribeck ran its
first round through the cap (60 iterations) and converged in 6-17 iterations a round at
re-estimated levels; cut, it took 38 s instead of 97 s, with the same LR to 6 digits."""


def _stopped_paying(history: list[IterationInfo], rtol: float) -> str | None:
    """Why a fit at provisional noise levels should stop for new ones: its last
    `REWEIGH_STEPS` accepted steps lowered the cost by less than ``rtol`` of it."""
    costs = [h.cost for h in history if h.accepted]
    if len(costs) <= REWEIGH_STEPS or not costs[-REWEIGH_STEPS - 1] - costs[-1] < rtol * costs[-1]:
        return None
    return (f"the last {REWEIGH_STEPS} steps lowered the cost by less than {rtol:.0e} of it: the noise "
            "levels are re-estimated first")


def _stalled(state: LMState, model: LMModel, step, tol: Tolerances, accepted: bool = False) -> str | None:
    """Why no further progress can be made away from a minimum, or None: the damped step
    (or the trust region) fell below xtol while the undamped step is not small. An
    accepted undamped step is progress at the Gauss-Newton rate, however small (the
    radius follows it down on noise-free data): the next convergence test decides."""
    xnorm = float(np.linalg.norm(state.u)) + tol.xtol
    if _lost_sensitivity(state, model) and np.linalg.norm(step) < tol.xtol * xnorm:
        return "a coordinate lost its sensitivity (a plateau) and the others cannot move: no minimum"
    if accepted and state.damping == 0.0:
        return None
    # The radius test (MINPACK's delta <= xtol ||D u||) only after a rejection: ||D u|| can
    # be dominated by one heavily scaled coordinate, and an accepted step is progress.
    dnorm = float(np.linalg.norm(state.u * state.scaling)) + tol.xtol
    collapsed = not accepted and state.radius < tol.xtol * dnorm
    if np.linalg.norm(step) >= tol.xtol * xnorm and not collapsed:
        return None
    return (f"the damped step fell below xtol (lambda {state.damping:.1e}) while the "
            f"Gauss-Newton step is {_se_distance(model, state):.1e} standard errors")


def levenberg_marquardt(res_fn, res_jac_fn, u0, sigma, *, tol: Tolerances = Tolerances(),
                        callback: Callable[[IterationInfo], None] | None = None,
                        initial: tuple | None = None, deadline: float | None = None,
                        reweigh_rtol: float | None = None, row_groups: np.ndarray | None = None,
                        carried: np.ndarray | None = None) -> OptimResult:
    """Minimise 0.5 ||r(u)||^2 by Levenberg-Marquardt with exact Jacobians, as a trust
    region with Moré's (1978) scaling and lambda (MINPACK's lmder, on an SVD), the radius
    updated by Nielsen's factor after an accepted step (`_update`).

    An iteration: the scaling, the Gauss-Newton model (Newton's where the Hessian formed
    after a crawl predicted the last step better: `curvature`), the convergence tests
    (`_converged`), the trust-region step (`lm_step.damped_step`), its trial point, the radius
    update and the acceptance (`_update`), the crawl and the stall tests (`_stalled`). Statuses: "converged" (a
    minimum: see `_converged`), "stalled" (a step too small to make progress where the
    undamped step is not small: not a minimum that the tolerances certify), "max_iter",
    "nan".

    ``initial``: the residuals and Jacobian at ``u0`` when the caller has them (a re-fit
    after new noise levels rescales the last ones), saving their evaluation.
    ``res_fn`` None: every trial point is evaluated by ``res_jac_fn`` (one compiled
    function instead of two). ``deadline``: a `time.perf_counter` time; past it, status "budget".
    ``reweigh_rtol``: for a fit at noise levels that are to be re-estimated from its
    residuals: status "reweigh" once the cost stops falling (`_stopped_paying`).
    ``row_groups``: the group of every residual row, whose parts of the Hessian's correction
    the result returns apart; ``carried``: such parts from a fit of the same residuals
    reweighted (`curvature.rescaled`), the step's model from the first step on.
    """
    t0 = time.perf_counter()
    state = _lm_start(res_jac_fn, u0, sigma, initial)
    if not _all_finite(state.r, state.J):
        return OptimResult(state.u, math.nan, False, "nan",
                           "the residuals or their Jacobian are NaN/inf at the starting point",
                           0, state.n_evaluations, state.n_jacobians, [])
    history: list[IterationInfo] = []
    status, message = "max_iter", f"stopped after {tol.max_iter} iterations without meeting the tolerances"
    it = crawl = 0
    # The Hessian's correction to J^T J, carried in or once a crawl formed it (`curvature`).
    parts, formed = carried, False
    M = None if parts is None else parts.sum(axis=0)
    use_M = M is not None
    for it in range(1, tol.max_iter + 1):
        col = np.linalg.norm(state.J, axis=0)  # once an iteration: scaling, model, tests
        state = state._replace(scaling=_more_scaling(col, state.scaling),
                               seen=col if state.seen is None else np.maximum(state.seen, col))
        if not math.isfinite(state.radius):  # MINPACK's initial radius: factor ||D u0||
            dnorm = float(np.linalg.norm(state.u * state.scaling))
            state = state._replace(radius=RADIUS_FACTOR * (dnorm if dnorm > 0 else 1.0))
        model = _gn_model(state, col)
        # Newton's model where the Hessian formed after a crawl predicted the last step better (`curvature`).
        step_model = curvature.step_model(model, state.scaling, M if use_M else None)
        reason = _converged(state, step_model, tol)
        if reason is not None:
            status, message = "converged", reason
            it -= 1
            break
        if crawl >= curvature.CRAWL_STEPS and not formed:  # the cost's own curvature, once (`curvature`)
            new, n = curvature.correction(res_jac_fn, state.u, sigma, state.r, state.J, _variance(state), row_groups)
            state = state._replace(n_evaluations=state.n_evaluations + n, n_jacobians=state.n_jacobians + n)
            formed, use_M = True, new is not None or use_M
            parts = parts if new is None else new
            M = None if parts is None else parts.sum(axis=0)
            step_model = curvature.step_model(model, state.scaling, M if use_M else None)
        step, lam, radius = _damped_step(step_model, state, tol.max_step)
        trial, n_jac_trial = _trial(res_fn, res_jac_fn, state, step_model, step, lam, sigma)
        before, state = state, _update(res_jac_fn, state, trial, radius, state.n_jacobians + n_jac_trial, sigma)
        accepted = state.u is trial.u
        if M is not None and math.isfinite(trial.cost):  # the model that predicted this step better, next
            use_M = curvature.predicted_better(lm_step.predicted_decrease(model, step * before.scaling),
                                               step, M, before.cost - trial.cost)
        if accepted and not _all_finite(state.r, state.J):
            status, message = "nan", "the Jacobian became NaN/inf during the search"
            history.append(IterationInfo(it, state.cost, float(np.linalg.norm(step)), math.nan,
                                         lam, True, time.perf_counter() - t0))
            break
        info = IterationInfo(it, state.cost, float(np.linalg.norm(step)),
                             float(np.max(np.abs(state.J.T @ state.r))), float(lam), accepted,
                             time.perf_counter() - t0)
        history.append(info)
        if callback is not None:
            callback(info)
        crawl = curvature.crawling(crawl, accepted, before.cost - trial.cost, trial.rho, lam, _variance(state))
        reason = _stalled(state, model, step, tol, accepted)
        if reason is not None:
            status, message = "stalled", reason
            break
        if deadline is not None and time.perf_counter() > deadline:
            status, message = "budget", f"stopped at its time budget after {it} iterations"
            break
        reason = None if reweigh_rtol is None else _stopped_paying(history, reweigh_rtol)
        if reason is not None:
            status, message = "reweigh", reason
            break
    return OptimResult(state.u, state.cost, status == "converged", status, message, it, state.n_evaluations,
                       state.n_jacobians, history, state.r, state.J, parts)
