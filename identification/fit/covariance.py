"""Uncertainty and identifiability at the optimum (issue 3, item 4).

With residuals already divided by the (estimated) noise levels, the Gauss-Newton
Hessian J^T J of 0.5 ||r||^2 is the Fisher information of the fitted coordinates u,
so cov(u) = (J^T J)^-1. Standard errors of the parameters follow by the delta method
(p = T(u): se(p) = |T'(u)| se(u)); 95 % intervals are taken in u and mapped back, so
they stay inside the parameter's domain (asymmetric for log-fitted parameters).

Identifiability: the singular values of J (columns in the fitted coordinates, which
are dimensionless: log-parameters or logits) say how well each direction in parameter
space is determined. A parameter is flagged when its relative standard error exceeds
`WEAK_RELATIVE_SE` or when it lies along a direction whose singular value is below
`SINGULAR_RATIO` times the largest one.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from .objective import SEARCH_BOUNDS, FitProblem

Z95 = 1.959963984540054
WEAK_RELATIVE_SE = 0.5
"""A parameter known to worse than +-50 % (one standard error) is flagged."""
SINGULAR_RATIO = 1e-6
"""A singular value below this fraction of the largest marks an undetermined direction."""


@dataclasses.dataclass
class Uncertainty:
    names: tuple[str, ...]
    values: np.ndarray
    stderr: np.ndarray
    ci95: np.ndarray
    """(n, 2) lower and upper 95 % limits."""
    cov_u: np.ndarray
    """Covariance of the fitted coordinates."""
    correlation: np.ndarray
    singular_values: np.ndarray
    singular_vectors: np.ndarray
    """Right singular vectors (columns), in the fitted coordinates."""
    warnings: list[str]


ZERO_FACTOR = 1e3
"""A log-fitted parameter with an infinite standard error at a value this far below its
plausible range (`objective.SEARCH_BOUNDS`) went to 0: its truth may be 0 (phase set P1
with F_C = 0 in its truth ends at F_C = 4e-8 N, its plausible range starting at 0.1 N)."""


def _went_to_zero(problem: FitProblem, name: str, value: float) -> bool:
    return (problem.transforms[name].kind == "log" and name in SEARCH_BOUNDS
            and value < SEARCH_BOUNDS[name][0] / ZERO_FACTOR)


def _undetermined_directions(names, s, V, determined, bad_dirs) -> list[str]:
    """A warning for each direction of infinite variance, naming the parameters it is made of."""
    out = []
    for k in np.flatnonzero(bad_dirs):
        comp = ", ".join(f"{names[i]} ({V[i, k]:+.2f})" for i in np.argsort(-np.abs(V[:, k]))
                         if abs(V[i, k]) > 0.1)
        why = (f"is below {SINGULAR_RATIO:g} x the largest ({s[0]:.3g})" if not determined[k]
               else "is too small for a finite standard error")
        out.append(f"the data cannot determine the combination {comp}: singular value {s[k]:.3g} {why}")
    return out


def analyse(problem: FitProblem, u: np.ndarray, J: np.ndarray) -> Uncertainty:
    """Covariance, standard errors, intervals, correlation and identifiability at u."""
    u = np.asarray(u, dtype=float)
    J = np.asarray(J, dtype=float)
    names = problem.free
    values = np.array([float(problem.transforms[n].to_value(u[i])) for i, n in enumerate(names)])
    warnings: list[str] = []
    if J.shape[1] == 0:
        return Uncertainty(names, values, np.zeros(0), np.zeros((0, 2)), np.zeros((0, 0)),
                           np.zeros((0, 0)), np.zeros(0), np.zeros((0, 0)), warnings)
    _, s, vt = np.linalg.svd(J, full_matrices=False)
    smax = float(s[0]) if s.size else 0.0
    # Pseudo-inverse on the determined subspace: an undetermined direction gets an
    # infinite variance instead of a meaningless huge number.
    determined = s > SINGULAR_RATIO * smax
    inv_s2 = np.full_like(s, np.inf)
    # A singular value so small that 1 / s^2 overflows (data with no information at all,
    # e.g. a channel at rest whatever the parameters) is undetermined too: inf, quietly.
    with np.errstate(divide="ignore", over="ignore"):
        inv_s2[determined] = 1.0 / s[determined] ** 2
    V = vt.T
    with np.errstate(invalid="ignore"):
        cov_u = (V * inv_s2) @ V.T
        # Directions with infinite variance: NaN products (0 * inf) -> inf on the diagonal.
    bad_dirs = ~np.isfinite(inv_s2)
    if np.any(bad_dirs):
        weight = np.sum(np.abs(V[:, bad_dirs]), axis=1)
        finite_cov = (V[:, ~bad_dirs] * inv_s2[~bad_dirs]) @ V[:, ~bad_dirs].T
        cov_u = np.where(np.outer(weight > 1e-3, weight > 1e-3), np.inf, finite_cov)
        warnings += _undetermined_directions(names, s, V, determined, bad_dirs)
    se_u = np.sqrt(np.diag(cov_u))
    dpdu = problem.value_derivative(u)
    stderr = np.abs(dpdu) * se_u
    ci = np.empty((len(names), 2))
    for i, n in enumerate(names):
        t = problem.transforms[n]
        if np.isfinite(se_u[i]):
            lo, hi = (float(t.to_value(u[i] + k * Z95 * se_u[i])) for k in (-1.0, 1.0))
        else:
            linear = t.kind in ("identity", "scaled")  # unbounded both ways
            lo, hi = (float(t.to_value(-np.inf)) if not linear else -np.inf,
                      float(t.to_value(np.inf)) if not linear else np.inf)
        ci[i] = sorted((lo, hi))
    with np.errstate(invalid="ignore", divide="ignore"):
        d = np.sqrt(np.diag(cov_u))
        corr = cov_u / np.outer(d, d)
    corr[~np.isfinite(corr)] = np.nan
    np.fill_diagonal(corr, 1.0)
    for i, n in enumerate(names):
        rel = stderr[i] / abs(values[i]) if values[i] != 0 else np.inf
        if not np.isfinite(rel) and _went_to_zero(problem, n, values[i]):
            lo = SEARCH_BOUNDS[n][0]
            warnings.append(
                f"{n}: went to 0 ({values[i]:.3g} SI, far below its plausible range from {lo:g}): the data are "
                f"fitted as well without it, so its log coordinate has no error bar and its interval says "
                f"nothing; --compare re-fits with {n} = 0 and tests it by likelihood ratio (or fit with "
                f"--fix {n}=0)")
        elif not np.isfinite(rel):
            warnings.append(f"{n}: not determined by the supplied data (infinite standard error)")
        elif rel > WEAK_RELATIVE_SE:
            warnings.append(
                f"{n}: poorly determined by the supplied data (standard error {100 * rel:.0f} % of "
                "its value); fix it (--fix) or add data that excites it")
    return Uncertainty(names, values, stderr, ci, cov_u, corr, s, V, warnings)
