"""Which mechanism variants do the data ask for? Score tests at the fitted model (issue 36).

The tests themselves (statistics, p-values, the forward order) are `fit.variant_scores`;
this module takes them at a finished fit: its Jacobian with a column per sensor offset
block as the fitted directions, its noise levels as the weights.

A robust fit's residuals and columns are weighted by the square roots of its final
sample weights (the iteratively reweighted least squares that the fit ended with), an
approximation where the weights are far from 1.
"""

from __future__ import annotations

import time

import numpy as np

from ..fit.variant_scores import ALPHA, Say, VariantTest, forward_tests, variant_columns


def _projector_parts(result, r: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(A, row weights): the fitted directions (the fit's Jacobian and an indicator column
    per sensor offset block) and the square roots of the robust weights (ones for l2)."""
    A = np.asarray(result.jacobian, dtype=float)
    cols = [A]
    blocks = {(i, c): sl for i, c, sl in result.problem.blocks()}
    for o in getattr(result, "offsets", ()):
        col = np.zeros(len(r))
        col[blocks[(o.experiment, o.channel)]] = 1.0
        cols.append(col[:, None])
    w = result.sample_weights
    root_w = np.ones(len(r)) if w is None else np.sqrt(np.asarray(w, dtype=float))
    return np.hstack(cols), root_w


def variant_tests(result, *, alpha: float = ALPHA, say: Say | None = None,
                  compile_cache: dict | None = None) -> tuple[VariantTest, ...]:
    """The score test of every inactive variant that the files inform, at the fit's
    optimum (module docstring); () where none applies or the fit kept no Jacobian."""
    if result.jacobian is None:
        return ()
    say = say or (lambda s: None)
    t0 = time.perf_counter()
    found = variant_columns(result.problem, result.u, result.sigma, dt=result.dt, compile_cache=compile_cache)
    if found is None:
        return ()
    variants, labels, r, J_cols = found
    A, root_w = _projector_parts(result, r)
    tests = forward_tests(A * root_w[:, None], r * root_w, J_cols * root_w[:, None], labels,
                          alpha / len(variants))
    say(f"score tests of {', '.join(variants)} in {time.perf_counter() - t0:.1f} s: "
        + "; ".join(f"{t.name} p = {t.p_value:.2g}{' (significant)' if t.significant else ''}" for t in tests))
    return tuple(tests)
