"""The derivative-free baselines on the same objective: a grid search and Nelder-Mead.

They count their simulations (forward runs, no gradients), to compare with the gradient
tuning of `identification.tuning.search`.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np

from .scenario import SEED_GAINS


@dataclasses.dataclass(frozen=True)
class BaselineResult:
    """A derivative-free search on the same objective."""

    method: str
    kp: float
    ki: float
    cost: float
    simulations: int
    """Objective evaluations (forward runs, no gradients)."""
    trace: tuple[float, ...] = ()
    """The cost of every evaluation, in order."""
    grid: dict | None = None
    """For the grid search: ``{"kp": (n,), "ki": (n,), "cost": (n, n)}`` (numpy arrays)."""


def grid_search(fun: Callable, *, kp_range=(1e-3, 3.0), ki_range=(1e-4, 10.0), n: int = 12,
                chunk: int = 8) -> BaselineResult:
    """Best of an n x n grid of log-spaced gains: n^2 forward simulations (in `vmap` chunks).

    The default box spans the seed's gains and three decades around them
    (k_p in [1e-3, 3], k_i in [1e-4, 10]); above k_p ~ 2 the nominal loop limit-cycles.
    """
    if n < 2:
        raise ValueError(f"the grid needs at least 2 points per gain, got {n}")
    kps = np.geomspace(*kp_range, n)
    kis = np.geomspace(*ki_range, n)
    grid = np.log(np.array([(a, b) for a in kps for b in kis]))
    f = jax.jit(jax.vmap(fun))
    costs = []
    for i in range(0, len(grid), chunk):
        block = grid[i:i + chunk]
        pad = chunk - len(block)
        xb = np.concatenate([block, np.repeat(block[-1:], pad, axis=0)]) if pad else block
        costs.append(np.asarray(f(jnp.asarray(xb)))[:len(block)])
    costs = np.concatenate(costs)
    costs = np.where(np.isfinite(costs), costs, np.inf)
    k = int(np.argmin(costs))
    return BaselineResult("grid", float(np.exp(grid[k, 0])), float(np.exp(grid[k, 1])),
                          float(costs[k]), len(grid), tuple(float(c) for c in costs),
                          {"kp": kps, "ki": kis, "cost": costs.reshape(n, n)})


def nelder_mead(fun: Callable, x0=None, *, xatol: float = 1e-3, fatol: float = 1e-7,
                max_evals: int = 400) -> BaselineResult:
    """scipy's Nelder-Mead on theta = (log k_p, log k_i) from the seed's gains (forward runs).

    Stops when the simplex is smaller than ``xatol`` in theta (0.1 % in the gains) and the
    costs of its vertices differ by less than ``fatol``. scipy is a development
    dependency: it is imported here, and `ImportError` is raised when it is missing
    (the CLI then falls back to `grid_search`).
    """
    from scipy.optimize import minimize  # lazy: dev/test-only dependency

    if x0 is None:
        x0 = np.log(np.asarray(SEED_GAINS))
    f = jax.jit(fun)
    trace: list[float] = []

    def g(x):
        v = float(f(jnp.asarray(x)))
        trace.append(v)
        return v if math.isfinite(v) else 1e30

    res = minimize(g, np.asarray(x0, float), method="Nelder-Mead",
                   options=dict(xatol=xatol, fatol=fatol, maxfev=max_evals))
    return BaselineResult("nelder-mead", float(np.exp(res.x[0])), float(np.exp(res.x[1])),
                          float(res.fun), len(trace), tuple(trace))


__all__ = ["BaselineResult", "grid_search", "nelder_mead"]
