"""The first-order optimisers of the least-squares objective (issue 3, item 3): optax's
Adam and L-BFGS on the cost 0.5 ||r||^2, differentiated in reverse mode; each returns an
`optimize.OptimResult` (its best point), and a callback receives one
`optimize.IterationInfo` per iteration."""

from __future__ import annotations

import math
import time

import jax
import jax.numpy as jnp
import numpy as np

from .optimize import IterationInfo, OptimResult, Tolerances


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
