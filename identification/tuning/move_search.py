"""Gradient tuning of a move: L-BFGS on J(theta), theta = logs of the gains and the shape.

`tune_move` minimises an objective of `identification.tuning.motion` (any number of
coordinates) with optax's L-BFGS and zoom line search, the gradient in forward mode
(`identification.tuning.cost.forward_mode`: for 4 to 6 coordinates one pass with the
tangents batched costs ~1.5 forward runs, measured, against ~3.5 for reverse mode).
It stops when the gradient is below ``gtol`` or the last ``patience`` iterations
together lowered J by less than ``ftol`` (1 + |J|), and returns the lowest point seen.

(`identification.tuning.search` keeps the two-gain tuning of a step with its k_i -> 0
plateau escape; a move's k_i has no such role: without a load it only adds overshoot
and stays near its start.)
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np
import optax

from .cost import forward_mode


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


def tune_move(fun: Callable, x0, *, max_iter: int = 40, gtol: float = 1e-4, ftol: float = 1e-5,
              patience: int = 3, max_linesearch_steps: int = 16,
              callback: Callable[[MoveIteration], Any] | None = None) -> MoveTuneResult:
    """Minimise ``fun(theta)`` from ``x0`` by L-BFGS (forward-mode gradient).

    Args:
      fun: theta -> J (`identification.tuning.motion.make_move_objective`).
      x0: the starting theta.
      max_iter: the iteration limit.
      gtol: stop when |dJ/dtheta|_inf < gtol.
      ftol: stop when the last ``patience`` iterations lowered J by less than ftol (1 + |J|).
      callback: called with each `MoveIteration` (the caller prints; the library does not).
    """
    f = forward_mode(fun)
    opt = optax.lbfgs(memory_size=10,
                      linesearch=optax.scale_by_zoom_linesearch(max_linesearch_steps=max_linesearch_steps))
    value_and_grad = jax.jit(jax.value_and_grad(f))

    @jax.jit
    def step(x, state, value, grad):
        updates, state = opt.update(grad, state, x, value=value, grad=grad, value_fn=f)
        x = optax.apply_updates(x, updates)
        return (x, state, optax.tree_utils.tree_get(state, "value"), optax.tree_utils.tree_get(state, "grad"),
                optax.tree_utils.tree_get(state, "num_linesearch_steps"))

    x = jnp.asarray(x0, dtype=jnp.result_type(float))
    state = opt.init(x)
    value, grad = value_and_grad(x)
    sims = 1
    history = [_record(0, x, value, grad, sims)]
    if callback is not None:
        callback(history[0])
    v0 = history[0].cost
    best = (v0, np.asarray(x))
    reason, converged, finite = f"iteration limit ({max_iter})", False, math.isfinite(v0)
    if not finite:
        reason, max_iter = "the simulation at the starting point did not stay finite", 0
    for it in range(1, max_iter + 1):
        x, state, value, grad, n_ls = step(x, state, value, grad)
        sims += int(n_ls)
        rec = _record(it, x, value, grad, sims)
        history.append(rec)
        if callback is not None:
            callback(rec)
        if not math.isfinite(rec.cost):
            reason, finite = "a simulation did not stay finite", False
            break
        if rec.cost < best[0]:
            best = (rec.cost, np.asarray(x))
        if rec.grad_norm < gtol:
            reason, converged = f"gradient below {gtol:g}", True
            break
        if it >= patience and history[-1 - patience].cost - rec.cost < ftol * (1.0 + abs(rec.cost)):
            reason, converged = f"cost decrease over {patience} iterations below {ftol:g} (relative)", True
            break
    return MoveTuneResult(theta=best[1], cost_before=v0, cost_after=float(best[0]), history=tuple(history),
                          simulations=sims, converged=converged, reason=reason, finite=finite)


def _record(it, x, value, grad, sims) -> MoveIteration:
    g = np.asarray(grad, float)
    gn = float(np.max(np.abs(g))) if np.all(np.isfinite(g)) else math.inf
    return MoveIteration(iteration=it, theta=tuple(float(v) for v in np.asarray(x)), cost=float(value),
                         grad_norm=gn, simulations=sims)


__all__ = ["MoveIteration", "MoveTuneResult", "tune_move"]
