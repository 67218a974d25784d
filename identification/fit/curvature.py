"""The crawl remedy of `optimize.levenberg_marquardt`: the cost's own curvature where the
Gauss-Newton model misjudges it.

The Hessian of 0.5 ||r||^2 is J^T J + S, S = sum_i r_i Hess(r_i). Gauss-Newton drops S,
which is harmless where the residuals are noise and not where the model misfits: there
the residuals are structured, and along a weakly determined coordinate S can outweigh
J^T J. Measured on the variant set of docs/model-structure.md (seed 2: Stribeck friction
and turbulent leakage in its truth), at the end of a noise round's 60 iterations (the
damping steady at 6, the cost falling by 1e-7 of itself an iteration): the cost's Hessian
had one eigenvalue 14x that of J^T J in J^T J's metric (the slow sweep's shaft angle,
2.3 rad standard error) and the others 0.78-1.10; the Gauss-Newton step (0.04 standard
errors) raised the cost, the Newton step lowered it as its quadratic predicted, to 4
digits.

So a fit that crawls (`CRAWL_STEPS` accepted steps in a row, each lowering the cost by less
than `CRAWL_REDUCTION` of the residual variance or damped by the trust region with less
than `CRAWL_RHO` of the decrease its model promised, short of convergence) forms the Hessian
once, by forward differences of the exact gradient J^T r (one residual-and-Jacobian
evaluation a coordinate), and keeps M = H - J^T J: the steps from then on use J^T J + M,
in the form of `lm_step`'s model, while it predicts the last step better than Gauss-Newton
(NL2SOL's choice, `predicted_better`). While it does, the convergence test
(`optimize._converged`) measures the Newton step, which is the distance to the optimum
where the Gauss-Newton step is not (the variant set's first fit sat at its optimum with a
Gauss-Newton step of 20-32 standard errors; its Newton step, 0.7, lowered the cost by 0.98
where the quadratic predicted 0.82); the error bars stay with J^T J. Not formed for more than
`MAX_COORDINATES` coordinates (multiple shooting's segment states: one Jacobian each).

M is kept in parts by channel (`correction`'s groups), and a re-fit at new noise levels
starts with them rescaled (`rescaled`) instead of crawling again to form it: on the variant
set its plain fit then took 45-47 s instead of 58-63 s, 45 iterations instead of 65
(docs/architecture.md). A carried M takes the steps from the first one; the model's choice
after each step drops it where it predicts worse, and no run ends before a step of its
own unless the gradient test holds (`optimize._converged`).
"""

from __future__ import annotations

import math

import jax.numpy as jnp
import numpy as np

# ``model`` is an `optimize.LMModel` (the SVD of the scaled Jacobian); not imported here,
# since optimize imports this.

CRAWL_STEPS = 4
CRAWL_REDUCTION = 0.05
"""A step that lowers the cost by less than this times the residual variance moves the
parameters by less than about 0.3 standard errors; `CRAWL_STEPS` of them in a row that
are no convergence are a crawl. Alone (without `CRAWL_RHO`) it let the variant set's noise
rounds crawl at 0.05-0.4 variances a step, the damping steady at 5-6, for 18 and 32
iterations before forming the Hessian: its plain fit took 95 s instead of 63 s."""
CRAWL_RHO = 0.75
"""Below this ratio of actual to predicted decrease, a damped step's model misjudged the
curvature at the scale of the step (Nielsen's radius then holds still or shrinks). With
it the StRD suite takes 2024 Jacobians instead of 1854 (1797 without the Hessian), 54/54."""
MAX_COORDINATES = 16
STEP_SE = 1e-2
"""The forward difference's step on each coordinate, in its standard errors."""


def crawling(run: int, accepted: bool, reduction: float, rho: float, damping: float, variance: float) -> int:
    """The crawl's length after a step: ``run`` + 1 after an accepted step that lowered
    the cost by less than `CRAWL_REDUCTION` x ``variance``, or that the trust region
    damped (``damping`` > 0) while the model promised more than `CRAWL_RHO` times too
    much; 0 after any other accepted step; unchanged after a rejected one."""
    if not accepted:
        return run
    small = reduction < CRAWL_REDUCTION * variance
    overpromised = damping > 0 and rho < CRAWL_RHO
    return run + 1 if small or overpromised else 0


def correction(res_jac_fn, u: np.ndarray, sigma, r: np.ndarray, J: np.ndarray,
               variance: float, groups: np.ndarray | None = None) -> tuple[np.ndarray | None, int]:
    """(M = H - J^T J in parts, the evaluations it took): H by forward differences of the
    gradient J^T r, STEP_SE standard errors on each coordinate, symmetrised; one part
    (p, p) for each group of rows (``groups``: the group index of every row, None: one
    group), which sum to M. None where the coordinates are too many or unresolved, or an
    evaluation is not finite."""
    p = u.shape[0]
    JTJ = J.T @ J
    groups = np.zeros(len(r), dtype=int) if groups is None or len(groups) != len(r) else np.asarray(groups)
    n_groups = int(groups.max(initial=0)) + 1
    if p > MAX_COORDINATES:
        return None, 0
    try:
        se = np.sqrt(variance * np.diag(np.linalg.inv(JTJ)))
    except np.linalg.LinAlgError:
        return None, 0
    if not np.all(np.isfinite(se) & (se > 0)):
        return None, 0
    rows = [groups == k for k in range(n_groups)]
    g = np.stack([J[k].T @ r[k] for k in rows])
    H = np.empty((n_groups, p, p))
    for j in range(p):
        h = STEP_SE * float(se[j])
        u_j = u.copy()
        u_j[j] += h
        r_j, J_j = (np.asarray(a) for a in res_jac_fn(jnp.asarray(u_j), sigma))
        if not (np.all(np.isfinite(r_j)) and np.all(np.isfinite(J_j))):
            return None, j + 1
        H[:, :, j] = (np.stack([J_j[k].T @ r_j[k] for k in rows]) - g) / h
    return 0.5 * (H + H.transpose(0, 2, 1)) - np.stack([J[k].T @ J[k] for k in rows]), p


def rescaled(parts: np.ndarray | None, weights: np.ndarray) -> np.ndarray | None:
    """The parts of M (`correction`) for residuals whose rows of group k are multiplied by
    ``weights[k]``: S = sum_i r_i Hess(r_i) scales by the square of its rows' weight (a
    re-fit at new noise levels: `stages.noise_rounds`), with no evaluation. None where the
    parts are not one for each weight (formed without those groups)."""
    weights = np.asarray(weights, dtype=float)
    if parts is None or parts.shape[0] != weights.size:  # formed without these groups: not carried
        return None
    return parts * (weights ** 2)[:, None, None]


def augmented(model, scaling: np.ndarray, M: np.ndarray):
    """The model with J^T J + M in place of J^T J, in the same form (S, Vt, c from the
    eigendecomposition of the scaled matrix, so that `lm_step` takes its step
    unchanged); negative curvature is floored at 1e-12 of the largest, which leaves the
    trust region to bound the step there. None where the Gauss-Newton model does not
    resolve every coordinate (an unresolved or negligible column stays out of the step)."""
    p = len(scaling)
    if model.rank < p or model.negligible is not None:
        return None
    V = model.Vt.T * model.S  # J D^-1 = U diag(S) V^T
    H = V @ V.T + M / np.outer(scaling, scaling)
    lam, Q = np.linalg.eigh(0.5 * (H + H.T))
    lam, Q = lam[::-1], Q[:, ::-1]  # descending, as the SVD's
    if not (np.all(np.isfinite(lam)) and lam[0] > 0 and math.isfinite(float(np.sum(Q)))):
        return None
    root = np.sqrt(np.maximum(lam, 1e-12 * lam[0]))
    c = (Q.T @ (V @ model.c)) / root
    return model._replace(S=root, Vt=Q.T, c=c, rank=p, decrement=0.5 * float(c @ c), newton=True)


def step_model(model, scaling: np.ndarray, M: np.ndarray | None):
    """The model the next step takes: `augmented` with ``M``, or ``model`` itself where
    ``M`` is None or the augmented model cannot be formed."""
    return (None if M is None else augmented(model, scaling, M)) or model


def predicted_better(gn_predicted: float, step: np.ndarray, M: np.ndarray, actual: float) -> bool:
    """NL2SOL's choice (Dennis, Gay & Welsch 1981) for the next step, after every step
    whichever model took it: whether the model with M (whose quadratic is Gauss-Newton's
    plus 0.5 s^T M s) predicted this ``step``'s ``actual`` decrease better than
    Gauss-Newton's ``gn_predicted``. A stale M (formed far from where the fit now is) so
    gives way to Gauss-Newton, and a fit that left M for a step can come back to it."""
    return abs(gn_predicted - 0.5 * float(step @ M @ step) - actual) < abs(gn_predicted - actual)
