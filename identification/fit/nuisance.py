"""Nuisance coordinates that run through the simulation: the fitted initial states of
traces (issue 13, item 3; `initial_state.InitialStateCoords`).

They are coordinates of u after the physical ones, fitted jointly with exact Jacobian
columns. The physical parameters' covariance is the marginal one: with
J = [J_p, J_n], the Schur complement J_p^T (I - Q Q^T) J_p, Q an orthonormal basis of
J_n's columns, is the inverse of the physical block of (J^T J)^-1, so `marginal_jacobian`
hands `uncertainty.analyse` the projected columns (I - Q Q^T) J_p and the error bars
include the nuisance's correlation.
"""

from __future__ import annotations

import numpy as np

from .result import InitialStateEstimate
from .initial_state import COORD_SCALES, UNITS, quasi_static_phi

RANK_RTOL = 1e-10
"""Columns of J_n below this fraction of the largest singular value span nothing."""


def marginal_jacobian(J: np.ndarray, n_physical: int) -> np.ndarray:
    """The physical columns with the nuisance columns' span projected out (module
    docstring); J itself when there are no nuisance columns."""
    J = np.asarray(J, dtype=float)
    if J.shape[1] == n_physical:
        return J
    Jp, Jn = J[:, :n_physical], J[:, n_physical:]
    U, s, _ = np.linalg.svd(Jn, full_matrices=False)
    Q = U[:, s > RANK_RTOL * (s[0] if s.size else 0.0)]
    return Jp - Q @ (Q.T @ Jp)


def full_covariance(J: np.ndarray) -> np.ndarray:
    """cov(u) of every coordinate, (J^T J)^+ (pseudo-inverse: an undetermined direction
    gets no variance here; `uncertainty.analyse` flags the physical ones)."""
    return np.linalg.pinv(np.asarray(J, dtype=float).T @ np.asarray(J, dtype=float))


def initial_estimates(problem, u: np.ndarray, cov: np.ndarray) -> tuple[InitialStateEstimate, ...]:
    """Each fitted initial state's fields, SI, with standard errors from ``cov``; and the
    phi the simulation started from, which is not an estimate: the valve chamber forgets
    its initial phi within microseconds, so the data do not determine it, and the fit set
    it from the barrel's force balance (`initial_state.quasi_static_phi`). Its standard
    error is NaN (JSON null: undetermined), so that nobody reads it as measured."""
    import jax.numpy as jnp

    params = problem.params_of(jnp.asarray(u))
    out, k = [], problem.n_free
    for b in problem.initial:
        idx = np.arange(k, k + b.size)
        block = np.asarray(u[k:k + b.size], dtype=float)
        C = np.asarray(cov)[np.ix_(idx, idx)]
        vals = b.values(block)
        for j, f in enumerate(b.fields):
            name = {"theta": "initial_theta", "speed": "speed_offset"}.get(f, f"initial_{f}")
            se = float(np.sqrt(max(C[j, j], 0.0))) * COORD_SCALES[f]
            out.append(InitialStateEstimate(b.experiment, name, float(vals[f]), se, UNITS[f]))
        k += b.size
        if b.phase_only:  # MODEL.md's rest state: nothing else was estimated
            continue
        phi = quasi_static_phi(vals["E"], vals["dE"], vals["P_v"], vals["theta"], params)
        out.append(InitialStateEstimate(b.experiment, "initial_phi", float(phi), float("nan"), UNITS["phi"]))
    return tuple(out)
