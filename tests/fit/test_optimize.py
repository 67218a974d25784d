"""Levenberg-Marquardt on a small curve fit: convergence, the counters, the given
start, and the statuses of a NaN start and of an exhausted iteration budget."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
import pytest

from identification.fit.optimize import Tolerances, bind_data, levenberg_marquardt, make_residual_functions

TRUE_U = np.array([2.0, 0.7, 0.5, 1.3])


def _model(u, x):
    return u[0] * jnp.exp(-u[1] * x) + u[2] * jnp.sin(u[3] * x)


def _residuals(u, s, d):
    return (_model(u, d["x"]) - d["y"]) / s[0]


@pytest.fixture(scope="module")
def problem():
    x = np.linspace(0.0, 5.0, 50)
    data = {"x": jnp.asarray(x), "y": _model(jnp.asarray(TRUE_U), jnp.asarray(x))}
    res, res_jac = make_residual_functions(_residuals)
    return bind_data(res, data), bind_data(res_jac, data)


SIGMA = jnp.asarray([0.01])
START = jnp.asarray([1.0, 1.0, 1.0, 1.0])


def test_noise_free_curve_is_recovered(problem):
    res_fn, res_jac_fn = problem
    out = levenberg_marquardt(None, res_jac_fn, START, SIGMA)
    assert out.converged and out.status == "converged", out.message
    # Exact data: the optimum is the truth, to round-off amplified by the conditioning.
    np.testing.assert_allclose(out.u, TRUE_U, rtol=1e-7)
    # Every trial point costs one evaluation (with its Jacobian), plus the start.
    assert out.n_evaluations == out.n_jacobians == len(out.history) + 1
    assert [h.iteration for h in out.history] == list(range(1, len(out.history) + 1))
    np.testing.assert_array_equal(out.r, np.asarray(res_fn(jnp.asarray(out.u), SIGMA)))


def test_residual_only_trials_reach_the_same_point(problem):
    res_fn, res_jac_fn = problem
    joint = levenberg_marquardt(None, res_jac_fn, START, SIGMA)
    split = levenberg_marquardt(res_fn, res_jac_fn, START, SIGMA)
    # The trial residuals come from another compiled function (round-off may differ).
    np.testing.assert_allclose(split.u, joint.u, rtol=1e-9)
    # A rejected trial costs no Jacobian; an accepted one costs one afterwards.
    accepted = sum(h.accepted for h in split.history)
    assert split.n_jacobians == 1 + accepted and split.n_evaluations == len(split.history) + 1


def test_a_given_start_saves_its_evaluation(problem):
    _, res_jac_fn = problem
    r0, J0 = res_jac_fn(START, SIGMA)
    fresh = levenberg_marquardt(None, res_jac_fn, START, SIGMA)
    given = levenberg_marquardt(None, res_jac_fn, START, SIGMA, initial=(r0, J0))
    np.testing.assert_array_equal(given.u, fresh.u)
    assert given.n_jacobians == fresh.n_jacobians - 1


def test_a_nan_start_is_a_nan_status(problem):
    _, res_jac_fn = problem
    out = levenberg_marquardt(None, res_jac_fn, jnp.asarray([np.nan, 1.0, 1.0, 1.0]), SIGMA)
    assert out.status == "nan" and not out.converged and out.iterations == 0


def test_the_iteration_budget_ends_with_max_iter(problem):
    _, res_jac_fn = problem
    seen = []
    out = levenberg_marquardt(None, res_jac_fn, START, SIGMA, tol=Tolerances(max_iter=2), callback=seen.append)
    assert out.status == "max_iter" and out.iterations == 2 and not out.converged
    assert seen == out.history


def test_the_svd_of_a_tall_jacobian_by_qr_first_matches_the_direct_svd():
    """`_svd_and_projection` (QR of [J | r], then the SVD of the triangle) gives the
    singular values, the right singular vectors (up to sign) and U^T r of the direct thin
    SVD, for a full-rank and a rank-deficient tall matrix (a zero column, a repeated one)."""
    from identification.fit.optimize import _svd_and_projection

    rng = np.random.default_rng(3)
    A = rng.normal(size=(400, 12)) * np.logspace(0, 6, 12)
    deficient = A.copy()
    deficient[:, 3], deficient[:, 7] = 0.0, deficient[:, 5]
    for M in (A, deficient):
        r = rng.normal(size=400)
        S, Vt, c = _svd_and_projection(M, r)
        U0, S0, Vt0 = np.linalg.svd(M, full_matrices=False)
        np.testing.assert_allclose(S, S0, rtol=1e-12, atol=1e-9 * S0[0])
        k = int(np.sum(S0 > 1e-10 * S0[0]))
        signs = np.sign(np.sum(Vt[:k] * Vt0[:k], axis=1))
        np.testing.assert_allclose(Vt[:k] * signs[:, None], Vt0[:k], atol=1e-10)
        np.testing.assert_allclose(c[:k] * signs, (U0.T @ r)[:k], rtol=1e-10, atol=1e-12)


def test_a_fit_at_provisional_noise_levels_stops_once_its_cost_stops_falling():
    """``reweigh_rtol``: status "reweigh" (not converged) as soon as the last
    REWEIGH_STEPS accepted steps lowered the cost by less than that share of it; a level
    no step falls below leaves the fit as it was."""
    from identification.fit.optimize import REWEIGH_STEPS

    x = np.linspace(0.0, 5.0, 50)
    y = _model(jnp.asarray(TRUE_U), jnp.asarray(x)) + 0.01 * np.random.default_rng(0).normal(size=x.size)
    _, res_jac = make_residual_functions(_residuals)
    res_jac_fn = bind_data(res_jac, {"x": jnp.asarray(x), "y": jnp.asarray(y)})
    start = jnp.asarray([5.0, 0.1, 0.1, 2.0])  # a slow approach to a local minimum (cost 2.4e4)
    plain = levenberg_marquardt(None, res_jac_fn, start, SIGMA)
    accepted = [h.cost for h in plain.history if h.accepted]
    assert plain.status == "converged" and len(accepted) > REWEIGH_STEPS + 1
    # the first point where the rule holds at 1e-2
    k = next(k for k in range(REWEIGH_STEPS, len(accepted))
             if accepted[k - REWEIGH_STEPS] - accepted[k] < 1e-2 * accepted[k])
    cut = levenberg_marquardt(None, res_jac_fn, start, SIGMA, reweigh_rtol=1e-2)
    assert cut.status == "reweigh" and not cut.converged
    assert [h.cost for h in cut.history if h.accepted] == accepted[:k + 1]
    never = levenberg_marquardt(None, res_jac_fn, start, SIGMA, reweigh_rtol=1e-300)
    np.testing.assert_array_equal(never.u, plain.u)
    assert never.status == "converged"
