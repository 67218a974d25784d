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

from .fit_result import InitialStateEstimate
from .initial_state import COORD_SCALES, THETA_SCAN, UNITS, quasi_static_phi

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
            name = "initial_theta" if f == "theta" else f"initial_{f}"
            se = float(np.sqrt(max(C[j, j], 0.0))) * COORD_SCALES[f]
            out.append(InitialStateEstimate(b.experiment, name, float(vals[f]), se, UNITS[f]))
        phi = quasi_static_phi(vals["E"], vals["dE"], vals["P_v"], vals["theta"], params)
        out.append(InitialStateEstimate(b.experiment, "initial_phi", float(phi), float("nan"), UNITS["phi"]))
        k += b.size
    return tuple(out)


def scan_initial_angles(setup, compiled, say):
    """`fitting`'s stage after compiling, with fitted initial states: the first guess of
    each fitted trace's shaft angle: the best of `THETA_SCAN`
    angles around the turn by that trace's own residuals (the cost is periodic in the
    angle, and a step from the wrong half-turn would climb the wrong side)."""
    import jax.numpy as jax_numpy

    problem = setup.problem
    u0 = problem.start_coords()
    theta_at = {}
    k = problem.n_free
    for b in problem.initial:
        theta_at[b.experiment] = k + b.fields.index("theta")
        k += b.size
    costs = {i: [] for i in theta_at}
    angles = 2.0 * np.pi * np.arange(THETA_SCAN) / THETA_SCAN
    for a in angles:
        u = u0.copy()
        u[list(theta_at.values())] = a
        r, _ = setup.model.apply(np.asarray(compiled.residuals(jax_numpy.asarray(u),
                                                              setup.sigma_vector(setup.sigma_start))))
        for i in theta_at:
            costs[i].append(sum(float(r[sl] @ r[sl]) for e, _, sl in problem.blocks() if e == i))
    initial = []
    for b in problem.initial:
        start = b.start.copy()
        start[b.fields.index("theta")] = angles[int(np.argmin(costs[b.experiment]))]
        initial.append(dataclasses.replace(b, start=start))
    say(f"initial shaft angles (first guess of {THETA_SCAN} tried): "
        + ", ".join(f"{Path(problem.experiments[b.experiment].name).name} {b.start[b.fields.index('theta')]:.2f} rad"
                    for b in initial))
    return dataclasses.replace(setup, problem=problem.with_initial(initial))


def trace_misfits(setup, compiled, u, sigma) -> dict[int, float]:
    """Each fitted trace's mean squared least-squares residual at u (offsets removed)."""
    import jax.numpy as jax_numpy

    r = np.asarray(compiled.residuals(jax_numpy.asarray(u), setup.sigma_vector(sigma)))
    z = setup.model.first_fit_model().projected(r)[0]
    traces = {b.experiment for b in setup.problem.initial}
    sums = {i: [0.0, 0] for i in traces}
    for e, _, sl in setup.problem.blocks():
        if e in traces:
            sums[e][0] += float(z[sl] @ z[sl])
            sums[e][1] += sl.stop - sl.start
    return {i: s / max(n, 1) for i, (s, n) in sums.items()}


def staged_first_fit(setup, compiled, optimise, u_start, sigma, start_index: int, *, tol):
    """The least-squares first fit with fitted initial states, by continuation over the traces.

    From the defaults a recording that starts in motion is no convex problem on its own:
    its state errors grow along the trace (measured on data/realistic's sine_force: with
    the true initial state held, least squares from the defaults ends at C_d 0.59,
    omega_c 1.3, 90 noise levels of p_bar), while the steady curves and a trace that
    starts near rest lead the parameters into the right basin. So the traces enter one
    at a time, best-fitting at the start first (`trace_misfits`): the steady curves and
    the first trace's state alone at the starting parameters, then with the parameters;
    then for each further trace its state alone at the parameters so far (the guess from
    its first samples is rough), then everything fitted so far. A trace not yet entered
    has its rows left out and its state held. ``optimise(u, sigma, k, tol=, hold=, rows=)``
    is one least-squares run (`fitting._optimise`). With one trace this is the state
    alone, then everything.
    """
    problem = setup.problem
    misfit = trace_misfits(setup, compiled, u_start, sigma)
    order = sorted(problem.initial, key=lambda b: misfit[b.experiment])
    where, k = {}, problem.n_free
    for b in problem.initial:
        where[b.experiment] = tuple(range(k, k + b.size))
        k += b.size
    n_rows = sum(sl.stop - sl.start for _, _, sl in problem.blocks())
    u, out = np.asarray(u_start, dtype=float), None
    for j, b in enumerate(order):
        entered = {c.experiment for c in order[:j + 1]}
        waiting = tuple(i for c in order[j + 1:] for i in where[c.experiment])
        rows = np.ones(n_rows)
        for e, _, sl in problem.blocks():
            if e in where and e not in entered:
                rows[sl] = 0.0
        rows = rows if waiting else None
        others = tuple(i for i in range(u.size) if i not in where[b.experiment])
        warm = optimise(u, sigma, start_index, tol=tol, hold=others, rows=rows)
        u = warm.u if math.isfinite(warm.cost) else u
        out = optimise(u, sigma, start_index, tol=tol, hold=waiting, rows=rows)
        u = out.u if math.isfinite(out.cost) else u
    return out
