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

import dataclasses
import math
from pathlib import Path

import numpy as np

from .result import InitialStateEstimate
from .initial_state import COORD_SCALES, THETA_SCAN, UNITS, quasi_static_phi, scan_angles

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


def scan_initial_angles(setup, compiled, say):
    """`stages`'s stage after compiling, with fitted initial states: the first guess of
    each fitted trace's shaft angle: the best of `THETA_SCAN`
    angles around the turn by that trace's own residuals (the cost is periodic in the
    angle, and a step from the wrong half-turn would climb the wrong side)."""
    import jax.numpy as jax_numpy

    problem = setup.problem
    u0 = problem.start_coords()
    theta_at = [sl.start + b.fields.index("theta") for b, sl in zip(problem.initial, _block_slices(problem).values())]
    angles = scan_angles()
    costs = []  # per angle: {index in problem.initial: the trace's cost}
    for a in angles:
        u = u0.copy()
        u[theta_at] = a
        r, _ = setup.model.apply(np.asarray(compiled.residuals(jax_numpy.asarray(u),
                                                              setup.sigma_vector(setup.sigma_start))))
        costs.append(_trace_costs(problem, r))
    initial = []
    for j, b in enumerate(problem.initial):
        start = b.start.copy()
        start[b.fields.index("theta")] = angles[int(np.argmin([c[j] for c in costs]))]
        initial.append(dataclasses.replace(b, start=start))
    say(f"initial shaft angles (first guess of {THETA_SCAN} tried): "
        + ", ".join(f"{Path(problem.experiments[b.experiment].name).name} {b.start[b.fields.index('theta')]:.2f} rad"
                    for b in initial))
    return dataclasses.replace(setup, problem=problem.with_initial(initial))


def _block_slices(problem) -> dict[int, slice]:
    """{index in ``problem.initial``: slice of u} of the nuisance blocks."""
    out, k = {}, problem.n_free
    for j, b in enumerate(problem.initial):
        out[j] = slice(k, k + b.size)
        k += b.size
    return out


def _trace_costs(problem, r) -> dict[int, float]:
    """{index in ``problem.initial``: sum of squared residuals of its trace}."""
    index = {b.experiment: j for j, b in enumerate(problem.initial)}
    costs = {j: 0.0 for j in index.values()}
    for e, _, sl in problem.blocks():
        if e in index:
            costs[index[e]] += float(r[sl] @ r[sl])
    return {j: (c if math.isfinite(c) else math.inf) for j, c in costs.items()}
