"""The crawl remedy of Levenberg-Marquardt (`curvature`): the Hessian by forward
differences of the exact gradient, the model with it in `lm_step`'s form, the crawl
test, and a large-residual problem (Dennis & Schnabel 1983, example 10.2.4: r = (x + 1,
lam x^2 + x - 1), minimum at x = 0 with residuals (1, -1), so S = -2 lam there) where
Gauss-Newton converges only linearly."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from identification.fit import curvature, lm_step
from identification.fit.optimize import LMState, _gn_model, levenberg_marquardt


def _dennis_schnabel(lam, copies=1000):
    # Copies of the residuals: small standard errors, so that the stopping test is tight.
    f = lambda x: jnp.tile(jnp.array([x[0] + 1.0, lam * x[0] ** 2 + x[0] - 1.0, x[1] - 2.0]), copies)  # noqa: E731
    fj = jax.jit(lambda x: (f(x), jax.jacfwd(f)(x)))
    return lambda u, s: fj(u)


def test_the_correction_is_the_second_order_term_of_the_residuals():
    lam = 0.9
    fn = _dennis_schnabel(lam)
    u = np.array([0.3, 1.0])
    r, J = (np.asarray(a) for a in fn(jnp.asarray(u), None))
    parts, n = curvature.correction(fn, u, None, r, J, variance=1.0)
    assert n == 2 and parts.shape == (1, 2, 2)
    M = parts[0]
    # S = sum_i r_i Hess(r_i): only r_2 = lam x^2 + x - 1 has one, 2 lam in (0, 0).
    expected = np.array([[2.0 * lam * float(np.sum(r[1::3])), 0.0], [0.0, 0.0]])
    # A forward difference 0.01 standard errors long: first order in that step.
    np.testing.assert_allclose(M, expected, atol=1e-2 * abs(expected[0, 0]))


def _weighted_dennis_schnabel(lam, copies=1000):
    # The example's three residuals as three channels, each divided by its noise level.
    f = lambda x, s: jnp.tile(jnp.array([x[0] + 1.0, lam * x[0] ** 2 + x[0] - 1.0, x[1] - 2.0]) / s, copies)  # noqa: E731
    return jax.jit(lambda x, s: (f(x, s), jax.jacfwd(f)(x, s))), np.tile(np.arange(3), copies)


def test_the_parts_by_channel_sum_to_the_correction_and_rescale_with_the_noise_levels():
    fn, groups = _weighted_dennis_schnabel(0.9)
    u, s1, s2 = np.array([0.3, 1.0]), jnp.array([1.0, 1.0, 1.0]), jnp.array([0.5, 2.0, 1.0])
    r, J = (np.asarray(a) for a in fn(jnp.asarray(u), s1))
    parts, _ = curvature.correction(fn, u, s1, r, J, 1.0, groups)
    whole, _ = curvature.correction(fn, u, s1, r, J, 1.0)
    assert parts.shape == (3, 2, 2)
    np.testing.assert_allclose(parts.sum(axis=0), whole[0], atol=1e-9 * np.abs(whole).max())
    # S = sum_i r_i Hess(r_i) at other noise levels, with no evaluation: each channel's
    # part times (sigma_from / sigma_to)^2, as the differences at those levels give it.
    r2, J2 = (np.asarray(a) for a in fn(jnp.asarray(u), s2))
    at_s2, _ = curvature.correction(fn, u, s2, r2, J2, 1.0, groups)
    np.testing.assert_allclose(curvature.rescaled(parts, np.asarray(s1 / s2)), at_s2,
                               atol=1e-2 * np.abs(at_s2).max())
    assert curvature.rescaled(None, np.ones(3)) is None


@pytest.mark.parametrize("lam", [-0.8, 0.9])
def test_a_refit_at_new_noise_levels_steps_with_the_carried_correction_from_its_first_step(lam):
    fn, groups = _weighted_dennis_schnabel(lam)
    s1, s2 = jnp.array([1.0, 1.0, 1.0]), jnp.array([1.0, 0.7, 1.0])
    first = levenberg_marquardt(None, fn, jnp.array([1.0, 0.0]), s1, row_groups=groups)
    assert first.curvature is not None and first.curvature.shape == (3, 2, 2)  # formed after its crawl
    carried = curvature.rescaled(first.curvature, np.asarray(s1 / s2))
    again = levenberg_marquardt(None, fn, first.u, s2, row_groups=groups, carried=carried)
    fresh = levenberg_marquardt(None, fn, first.u, s2, row_groups=groups)
    assert again.status == fresh.status == "converged"
    # Both reach the optimum within the tolerance (1e-2 standard errors, about 2e-4 here).
    assert float(again.u[0]) == pytest.approx(float(fresh.u[0]), abs=3e-4)
    if lam > 0:
        # M was formed far from this optimum (measured: its Newton step is damped and
        # rejected, and the model's choice then goes back to Gauss-Newton): only the
        # optimum is asserted.
        return
    # Its first step is Newton's with J^T J + M, the fresh run's Gauss-Newton's.
    r, J = (np.asarray(a) for a in fn(jnp.asarray(first.u), s2))
    newton = np.linalg.solve(J.T @ J + carried.sum(axis=0), J.T @ r)
    gauss_newton = np.linalg.solve(J.T @ J, J.T @ r)
    assert again.history[0].damping == fresh.history[0].damping == 0.0
    assert again.history[0].step_norm == pytest.approx(float(np.linalg.norm(newton)), rel=1e-6)
    assert fresh.history[0].step_norm == pytest.approx(float(np.linalg.norm(gauss_newton)), rel=1e-6)
    assert abs(again.history[0].step_norm / fresh.history[0].step_norm - 1.0) > 0.05


def test_a_carried_correction_far_off_still_ends_at_the_optimum():
    fn, groups = _weighted_dennis_schnabel(0.9)
    s = jnp.ones(3)
    fresh = levenberg_marquardt(None, fn, jnp.array([0.5, 2.0]), s, row_groups=groups)
    # A correction far too stiff: its Newton step from (0.5, 2) is ~0; the convergence test
    # still needs a step of the run's own (or a small gradient), so it does not stop there.
    bogus = np.broadcast_to(1e9 * np.eye(2), (3, 2, 2)).copy()
    carried = levenberg_marquardt(None, fn, jnp.array([0.5, 2.0]), s, row_groups=groups, carried=bogus)
    assert carried.iterations >= 1 and carried.status == "converged"
    # Measured: 39 iterations against 18, ending 1.3e-3 from the fresh run's optimum, 0.07
    # of x's standard error (0.018): a tiny first step cannot tell the stiff model from
    # Gauss-Newton, so it is kept, and slows the run (docs/architecture.md).
    assert float(carried.u[0]) == pytest.approx(float(fresh.u[0]), abs=0.1 * 0.018)


def test_parts_formed_without_the_groups_are_not_carried():
    fn, groups = _weighted_dennis_schnabel(0.9)
    whole = levenberg_marquardt(None, fn, jnp.array([1.0, 0.0]), jnp.ones(3)).curvature  # no row groups
    assert whole is not None and whole.shape == (1, 2, 2)
    assert curvature.rescaled(whole, np.array([1.0, 2.0, 1.0])) is None


def test_the_augmented_model_steps_to_the_newton_point():
    rng = np.random.default_rng(3)
    J, r = rng.normal(size=(40, 3)), rng.normal(size=40)
    A = rng.normal(size=(3, 3))
    M = A @ A.T
    col = np.linalg.norm(J, axis=0)
    state = LMState(np.zeros(3), r, J, 0.5 * float(r @ r), 0.0, 1.0, col, 1, 1, np.inf)
    model = curvature.augmented(_gn_model(state, col), col, M)
    step = lm_step.scaled_step(model, 0.0) / col
    np.testing.assert_allclose(step, -np.linalg.solve(J.T @ J + M, J.T @ r), rtol=1e-10)
    # Its predicted decrease is the quadratic's with J^T J + M.
    y = step * col
    quadratic = -float((J.T @ r) @ step) - 0.5 * float(step @ (J.T @ J + M) @ step)
    assert lm_step.predicted_decrease(model, y) == pytest.approx(quadratic, rel=1e-10)


def test_no_correction_for_many_coordinates_or_an_unresolved_one():
    p = curvature.MAX_COORDINATES + 1
    J, r = np.eye(p + 3, p), np.ones(p + 3)
    assert curvature.correction(None, np.zeros(p), None, r, J, 1.0) == (None, 0)
    J[:, 0] = 0.0  # singular J^T J: no standard errors to size the differences
    assert curvature.correction(None, np.zeros(3), None, r[:6], J[:6, :3], 1.0)[0] is None


def test_the_crawl_counts_small_or_overpromised_accepted_steps_in_a_row():
    crawl = curvature.crawling
    assert crawl(0, True, 0.01, 0.9, 1.0, variance=1.0) == 1  # a small decrease
    assert crawl(1, True, 5.0, 0.5, 3.0, 1.0) == 2  # damped, and half the promise
    assert crawl(2, False, -1.0, -0.5, 3.0, 1.0) == 2  # a rejection leaves the count
    assert crawl(2, True, 5.0, 0.5, 0.0, 1.0) == 0  # an undamped step is Gauss-Newton's rate
    assert crawl(2, True, 5.0, 0.9, 3.0, 1.0) == 0  # a model that kept its promise


@pytest.mark.parametrize("lam", [-0.8, 0.9])
def test_a_large_residual_problem_converges_nearer_and_in_fewer_jacobians(lam, monkeypatch):
    fn = _dennis_schnabel(lam)
    with_remedy = levenberg_marquardt(None, fn, jnp.array([1.0, 0.0]), None)
    monkeypatch.setattr(curvature, "CRAWL_STEPS", 10 ** 9)
    without = levenberg_marquardt(None, fn, jnp.array([1.0, 0.0]), None)
    assert with_remedy.status == without.status == "converged"
    # Measured: 15 against 26 Jacobians (lam = -0.8), 22 against 37 (0.9).
    assert with_remedy.n_jacobians < 0.8 * without.n_jacobians
    assert abs(float(with_remedy.u[0])) < 0.5 * abs(float(without.u[0]))
