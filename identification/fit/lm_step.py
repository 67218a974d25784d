"""The Levenberg-Marquardt step of `optimize.levenberg_marquardt`: Moré's (1978) lambda for
the trust region, and the bound on any one coordinate's change (``Tolerances.max_step``).

Where the trust region's step moves a coordinate by more than ``max_step``, two steps
within the bound are formed:

* *uniform*: lambda raised (by bisection in log lambda) to the smallest that keeps every
  coordinate within the bound: the old guard against throwing a weakly determined
  parameter far away. It damps every direction alike.
* *held*: the coordinates over the bound are held at the bound (each in its own step's
  sign) and the others take the model's minimiser at the trust region's lambda given
  those (a coordinate the re-solve pushes over the bound is held too, then the rest is
  solved again). Only the offending coordinates are damped. It is taken where its
  Gauss-Newton model promises at least `HELD_GAIN` times the uniform step's decrease.

Why the second (issue 35): a nearly undetermined coordinate whose Gauss-Newton step is
large makes the uniform step damp all the others. On a set whose truth has Stribeck
friction and turbulent leakage (docs/model-structure.md), the plain fit's slow sweep
angle wanted steps of 20-30 rad every iteration: lambda rose to 10-27, every other
parameter moved a few per cent of its Gauss-Newton step, and the first fit ended at its
iteration cap (60 iterations, the cost falling 2-4 % per iteration).
"""

from __future__ import annotations

import math

import numpy as np

# ``model`` is an `optimize.LMModel` (the SVD of the scaled Jacobian) and ``state`` an
# `optimize.LMState` throughout; they are not imported here, since optimize imports this.


HELD_GAIN = 2.0
"""The held step is taken where it promises at least this many times the uniform one's
decrease. Measured: on a Stribeck set's crawl it promised 8-23x at the first steps (the
cost from 2.5e5 to 3.5e4 in 8 iterations instead of 6.4e4 in 60); on data/ 1.1-1.6x.
Taken wherever it promised more (a gain of 1), data/ took 15 Jacobians instead of 11, and
clean phase set P4 ended with b_e undetermined through the fallback in 624 s, where 2 and
the uniform step alone fit it in 10-11 s, max |z| 1.89. With 1 the Stribeck + turbulent
set's plain fit took 164 s and its ``--compare`` run 8.9x the variant-free plain fit; with
2, 212 s and 12.0x (one run each, docs/model-structure.md)."""


def scaled_step(model, damping: float) -> np.ndarray:
    """y = D step for (J^T J + lambda D^2) step = -J^T r, in the SVD's coordinates."""
    S, c, k = model.S[:model.rank], model.c[:model.rank], model.rank
    w = -S * c / (S * S + damping) if damping > 0 else -c / S
    return model.Vt[:k].T @ w


def lm_parameter(model, radius: float) -> float:
    """Moré's (1978) lmpar on the SVD: lambda = 0 when the Gauss-Newton step fits the
    trust region, else the lambda with ||D step(lambda)|| within 10 % of the radius, by
    the safeguarded Newton iteration on 1/||D step|| (nearly linear in lambda)."""
    S, c = model.S[:model.rank], model.c[:model.rank]
    w2 = (S * c) ** 2

    def norm_and_slope(lam):
        n = math.sqrt(float(np.sum(w2 / (S * S + lam) ** 2)))
        return n, -float(np.sum(w2 / (S * S + lam) ** 3)) / max(n, 1e-300)

    if model.rank == 0 or np.linalg.norm(scaled_step(model, 0.0)) <= 1.1 * radius:
        return 0.0
    lo, hi = 0.0, math.sqrt(float(np.sum(w2))) / radius
    lam = 0.0
    for _ in range(60):
        if not lo <= lam <= hi or lam == 0.0:
            lam = max(math.sqrt(lo * hi), 1e-3 * hi)
        n, slope = norm_and_slope(lam)
        if abs(n - radius) <= 0.1 * radius:
            break
        lo, hi = (lam, hi) if n > radius else (lo, lam)
        lam = lam - (n - radius) * n / (radius * slope)
    return lam


def predicted_decrease(model, y: np.ndarray) -> float:
    """The decrease of 0.5 ||r + J step||^2 that the Gauss-Newton model promises for the
    scaled step y = D step."""
    Jy = model.S * (model.Vt @ y)
    return -float(model.c @ Jy) - 0.5 * float(Jy @ Jy)


def uniform_bounded(model, state, lam: float, max_step: float) -> tuple[np.ndarray, float]:
    """(step, lambda): lambda raised to the smallest that moves no coordinate by more than
    ``max_step`` (module docstring)."""

    def step_at(lam_):
        return scaled_step(model, lam_) / state.scaling

    lo = lam
    hi = max(4.0 * lam, 1e-6 * float(model.S[0]) ** 2)
    while float(np.max(np.abs(step_at(hi)))) > max_step and hi < 1e300:
        lo, hi = hi, 4.0 * hi
    for _ in range(40):  # to a few per cent in lambda
        mid = math.sqrt(max(lo, 1e-300) * hi)
        if hi / max(lo, 1e-300) < 1.05:
            break
        lo, hi = (mid, hi) if float(np.max(np.abs(step_at(mid)))) > max_step else (lo, mid)
    return step_at(hi), hi


def held_bounded(model, state, lam: float, max_step: float) -> np.ndarray | None:
    """The step with every coordinate over ``max_step`` held at the bound and the others
    at the model's minimiser for lambda given them (module docstring); None where every
    coordinate ends held."""
    d = state.scaling
    y = scaled_step(model, lam)
    k = model.rank
    V = model.Vt[:k].T * model.S[:k]  # J D^-1 = U diag(S) V^T: H = V S^2 V^T + lambda I
    H = V @ V.T + lam * np.eye(len(y))
    g = V @ model.c[:k]  # the gradient (J D^-1)^T r
    bound = max_step * d
    held = np.abs(y) > bound
    sign = np.sign(y)
    for _ in range(len(y)):
        if held.all():
            return None
        y_held = np.where(held, sign * bound, 0.0)
        free = ~held
        rhs = -(g[free] + H[np.ix_(free, held)] @ y_held[held])
        y_free = np.linalg.lstsq(H[np.ix_(free, free)], rhs, rcond=None)[0]
        y = y_held.copy()
        y[free] = y_free
        over = free & (np.abs(y) > bound * (1.0 + 1e-12))
        if not over.any():
            return y / d
        sign = np.where(over, np.sign(y), sign)
        held = held | over
    return None


def damped_step(model, state, max_step: float) -> tuple[np.ndarray, float, float]:
    """The trust region's step, within ``max_step`` on every coordinate (module
    docstring: the held step where it promises `HELD_GAIN` times the uniform one's
    decrease, else the uniform step). Returns (step, lambda, the radius of that step)."""
    lam = lm_parameter(model, state.radius)
    step = scaled_step(model, lam) / state.scaling
    if not (step.size and float(np.max(np.abs(step))) > max_step):
        return step, lam, state.radius
    uniform, lam_u = uniform_bounded(model, state, lam, max_step)
    held = held_bounded(model, state, lam, max_step)
    if held is not None:
        y_held = held * state.scaling
        if (np.linalg.norm(y_held) <= 1.1 * state.radius
                and predicted_decrease(model, y_held) >= HELD_GAIN * predicted_decrease(model, uniform * state.scaling)):
            return held, lam, min(state.radius, float(np.linalg.norm(y_held)))
    return uniform, lam_u, min(state.radius, float(np.linalg.norm(uniform * state.scaling)))
