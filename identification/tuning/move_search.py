"""Gradient tuning of a move: L-BFGS on J(theta), theta = logs of the gains and the shape.

`tune_move` minimises an objective of `identification.tuning.motion` (any number of
coordinates) with optax's L-BFGS and zoom line search, the gradient in forward mode
(`identification.tuning.cost.forward_mode`: for 4 to 6 coordinates one pass with the
tangents batched costs ~1.5 forward runs, measured, against ~3.5 for reverse mode).
It stops when the gradient is below ``gtol`` or the last ``patience`` iterations
together lowered the best J by less than ``ftol`` (1 + |J|), and returns the lowest point
seen. An iteration that ends above the best point (measured: the zoom line search gives
up on the steep wall of the jerk limit, J 0.33 -> 2,771) restarts L-BFGS from the best.

(`identification.tuning.search` keeps the two-gain tuning of a step with its k_i -> 0
plateau escape; a move's k_i has no such role: without a load it only adds overshoot
and stays near its start.)
"""

from __future__ import annotations

import dataclasses
import functools
import math
from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np
import optax



@dataclasses.dataclass(frozen=True)
class MoveIteration:
    """One iteration (what a progress line shows)."""

    iteration: int
    theta: tuple[float, ...]
    cost: float
    grad_norm: float
    """Infinity norm of dJ/dtheta."""
    simulations: int
    """Cumulative objective evaluations (one closed-loop simulation each)."""


@dataclasses.dataclass(frozen=True)
class MoveTuneResult:
    theta: np.ndarray
    """The lowest point seen."""
    cost_before: float
    cost_after: float
    history: tuple[MoveIteration, ...]
    simulations: int
    converged: bool
    reason: str
    finite: bool = True


@functools.lru_cache(maxsize=16)
def _compiled(fun: Callable, max_linesearch_steps: int):
    """The jitted value-and-gradient and L-BFGS step of ``fun(theta, *args)``, built once per
    objective: a front's tunings (one per jerk limit, the limit an argument) share them,
    so the closed loop is traced and compiled once for the whole front."""

    @jax.custom_vjp
    def f(x, args):
        return fun(x, *args)

    def f_fwd(x, args):
        push = jax.vmap(lambda v: jax.jvp(lambda y: fun(y, *args), (x,), (v,)), out_axes=(None, 0))
        value, jac = push(jnp.eye(x.shape[0], dtype=x.dtype))
        return value, (jac, args)

    def f_bwd(res, g):
        jac, args = res
        return g * jac, jax.tree_util.tree_map(jnp.zeros_like, args)

    f.defvjp(f_fwd, f_bwd)
    opt = optax.lbfgs(memory_size=10,
                      linesearch=optax.scale_by_zoom_linesearch(max_linesearch_steps=max_linesearch_steps))
    value_and_grad = jax.jit(jax.value_and_grad(f))

    @jax.jit
    def step(x, state, value, grad, args):
        updates, state = opt.update(grad, state, x, value=value, grad=grad, value_fn=lambda y: f(y, args))
        x = optax.apply_updates(x, updates)
        return (x, state, optax.tree_utils.tree_get(state, "value"), optax.tree_utils.tree_get(state, "grad"),
                optax.tree_utils.tree_get(state, "num_linesearch_steps"))

    return opt, value_and_grad, step


def tune_move(fun: Callable, x0, *, args: tuple = (), max_iter: int = 40, gtol: float = 1e-4,
              ftol: float = 1e-6, patience: int = 4, max_linesearch_steps: int = 16, max_restarts: int = 3,
              callback: Callable[[MoveIteration], Any] | None = None) -> MoveTuneResult:
    """Minimise ``fun(theta, *args)`` over theta from ``x0`` by L-BFGS (forward-mode gradient).

    Args:
      fun: theta, *args -> J (`identification.tuning.motion.make_move_objective`; a front
        passes the jerk limit in ``args``, so that one compiled program serves every limit).
      x0: the starting theta.
      args: arrays passed to ``fun`` after theta (not differentiated).
      max_iter: the iteration limit.
      gtol: stop when |dJ/dtheta|_inf < gtol.
      ftol: stop when the last ``patience`` iterations lowered the best J by less than
        ftol (1 + |J|).
      max_restarts: when an iteration ends above the best point (the zoom line search gave
        up, e.g. on the jerk limit's steep wall), L-BFGS restarts from the best point with
        its memory cleared, up to this many times; then the run stops.
      callback: called with each `MoveIteration` (the caller prints; the library does not).
    """
    opt, value_and_grad, step = _compiled(fun, max_linesearch_steps)
    args = tuple(jnp.asarray(a) for a in args)
    x = jnp.asarray(x0, dtype=jnp.result_type(float))
    state = opt.init(x)
    value, grad = value_and_grad(x, args)
    sims = 1
    history = [_record(0, x, value, grad, sims)]
    if callback is not None:
        callback(history[0])
    v0 = history[0].cost
    best = (v0, x, value, grad)
    bests = [v0]
    restarts = 0
    reason, converged, finite = f"iteration limit ({max_iter})", False, math.isfinite(v0)
    if not finite:
        reason, max_iter = "the simulation at the starting point did not stay finite", 0
    for it in range(1, max_iter + 1):
        x, state, value, grad, n_ls = step(x, state, value, grad, args)
        sims += int(n_ls)
        rec = _record(it, x, value, grad, sims)
        history.append(rec)
        if callback is not None:
            callback(rec)
        if rec.cost < best[0]:
            best = (rec.cost, x, value, grad)
        elif restarts < max_restarts:
            # The line search ended above the best point (or not finite): restart L-BFGS there.
            restarts += 1
            _, x, value, grad = best
            state = opt.init(x)
        else:
            reason = "the line search found no lower cost after %d restarts" % max_restarts
            converged = math.isfinite(best[0])
            break
        bests.append(best[0])
        if rec.grad_norm < gtol and rec.cost <= best[0]:
            reason, converged = f"gradient below {gtol:g}", True
            break
        if it >= patience and bests[-1 - patience] - bests[-1] < ftol * (1.0 + abs(bests[-1])):
            reason, converged = f"best cost lowered by less than {ftol:g} (relative) in {patience} iterations", True
            break
    finite = finite and math.isfinite(best[0])
    return MoveTuneResult(theta=np.asarray(best[1]), cost_before=v0, cost_after=float(best[0]), history=tuple(history),
                          simulations=sims, converged=converged, reason=reason, finite=finite)


def _record(it, x, value, grad, sims) -> MoveIteration:
    g = np.asarray(grad, float)
    gn = float(np.max(np.abs(g))) if np.all(np.isfinite(g)) else math.inf
    return MoveIteration(iteration=it, theta=tuple(float(v) for v in np.asarray(x)), cost=float(value),
                         grad_norm=gn, simulations=sims)


__all__ = ["MoveIteration", "MoveTuneResult", "tune_move"]
