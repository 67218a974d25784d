"""Profile likelihood walks (identification/uncertainty/profile.py) and the nested-model statistics
(identification/uncertainty/comparison.py) on small problems whose answers are known in closed form."""

import math

import numpy as np
import pytest
from scipy import optimize, stats

from identification.uncertainty import comparison as C
from identification.uncertainty.profile import CHI2_1_95, ProfileSettings, profile


def _refit_for(residuals):
    def refit(i, x, u_start):
        free = [k for k in range(len(u_start)) if k != i]

        def r_free(v):
            u = np.array(u_start, dtype=float)
            u[free] = v
            u[i] = x
            return residuals(u)

        sol = optimize.least_squares(r_free, np.asarray(u_start, float)[free], xtol=1e-14, ftol=1e-14, gtol=1e-14)
        u = np.array(u_start, dtype=float)
        u[free] = sol.x
        u[i] = x
        return u, 0.5 * float(sol.fun @ sol.fun), bool(sol.success)

    return refit


def _fit(residuals, u0):
    sol = optimize.least_squares(residuals, u0, xtol=1e-14, ftol=1e-14, gtol=1e-14)
    cov = np.linalg.inv(sol.jac.T @ sol.jac)
    return sol.x, 0.5 * float(sol.fun @ sol.fun), np.sqrt(np.diag(cov))


def test_linear_model_profile_equals_wald_interval():
    rng = np.random.default_rng(0)
    t = np.linspace(0, 1, 50)
    X = np.column_stack([np.ones_like(t), t, t ** 2])
    y = X @ [1.0, 2.0, -1.0] + 0.1 * rng.standard_normal(t.size)
    res = lambda u: (X @ u - y) / 0.1  # noqa: E731
    u_hat, cost, se = _fit(res, np.zeros(3))
    for i in range(3):
        p = profile(_refit_for(res), u_hat, cost, i, se[i], (u_hat[i] - 50 * se[i], u_hat[i] + 50 * se[i]))
        lo, hi = p.ci_coords
        half = math.sqrt(CHI2_1_95) * se[i]
        # Exactly quadratic: the crossing is interpolated linearly between two points
        # ~0.4 se apart, an error below 1 % of the half-width.
        assert abs(lo - (u_hat[i] - half)) < 0.01 * half and abs(hi - (u_hat[i] + half)) < 0.01 * half
        assert p.identifiability == "identifiable"
        assert p.fits <= 20


def test_asymmetric_profile_of_an_exponential_rate():
    rng = np.random.default_rng(3)
    t = np.linspace(0, 3, 30)
    y = 2.0 * np.exp(-0.7 * t) + 0.08 * rng.standard_normal(t.size)
    res = lambda u: (u[0] * np.exp(-u[1] * t) - y) / 0.08  # noqa: E731
    u_hat, cost, se = _fit(res, np.array([1.0, 1.0]))
    p = profile(_refit_for(res), u_hat, cost, 1, se[1], (0.0, 10.0))
    lo, hi = p.ci_coords
    assert lo is not None and hi is not None and lo < u_hat[1] < hi
    # The profile interval is not the symmetric Wald interval of a nonlinear model.
    assert abs((hi - u_hat[1]) - (u_hat[1] - lo)) > 1e-3 * (hi - lo)
    # Check the ends against a brute-force profile on a fine grid.
    for end in (lo, hi):
        _, c_end, _ = _refit_for(res)(1, end, u_hat)
        assert abs(2 * (c_end - cost) - CHI2_1_95) < 0.15


def test_flat_profile_is_structurally_non_identifiable():
    t = np.linspace(0, 1, 20)
    y = 1.0 + 0.5 * t
    res = lambda u: (u[0] + u[1] + 0.5 * t - y) / 0.1  # only u0 + u1 is determined  # noqa: E731
    u_hat = np.array([0.5, 0.5])
    p = profile(_refit_for(res), u_hat, 0.0, 0, float("inf"), (-3.0, 3.0),
                settings=ProfileSettings(max_points=12))
    assert p.identifiability == "structurally non-identifiable"
    assert p.ci_coords == (None, None)


def test_one_sided_profile_is_practically_non_identifiable():
    t = np.linspace(0, 1, 40)
    y = 1.0 + 0.03 * t
    # y = a + exp(u1) t with noise 0.05: the slope's standard error is 0.027, so a zero
    # slope (u1 -> -inf) rises by only (0.03/0.027)^2 = 1.2 < 3.84, a large one by more.
    res = lambda u: (u[0] + np.exp(u[1]) * t - y) / 0.05  # noqa: E731
    u_hat, cost, se = _fit(res, np.array([1.0, -4.0]))
    p = profile(_refit_for(res), u_hat, cost, 1, se[1], (u_hat[1] - 8, u_hat[1] + 8),
                settings=ProfileSettings(max_points=40))
    assert p.ci_coords[0] is None and p.ci_coords[1] is not None
    assert p.identifiability == "practically non-identifiable"


def test_boundary_p_value_is_the_chi2_mixture():
    for lr in (0.1, 1.0, 2.71, 3.84, 10.0):
        assert C.boundary_p_value(lr) == pytest.approx(0.5 * stats.chi2.sf(lr, 1), rel=1e-12)
    assert C.boundary_p_value(0.0) == 1.0 and C.boundary_p_value(-1e-9) == 1.0
    assert C.boundary_p_value(float("inf")) == 0.0
    # 2.71 is the 5 % point of the mixture: half of chi2(1)'s 10 % point.
    assert C.boundary_p_value(2.7055) == pytest.approx(0.05, abs=1e-4)


def test_comparison_statistics():
    rng = np.random.default_rng(0)
    full = {"p_bar": 0.05 * rng.standard_normal(1000)}
    reduced = {"p_bar": full["p_bar"] * 1.01}
    m_full = C.minus_two_log_l(full, {}, ("p_bar",))
    m_red = C.minus_two_log_l(reduced, {}, ("p_bar",))
    c = C.compare("F_C", m_full, m_red, 1000)
    assert c.lr_statistic == pytest.approx(1000 * math.log(1.01 ** 2), rel=1e-9)
    assert c.supported and c.delta_aic == pytest.approx(c.lr_statistic - 2)
    assert c.delta_bic == pytest.approx(c.lr_statistic - math.log(1000))
    given = C.minus_two_log_l(full, {"p_bar": 0.05}, ())
    # the Gaussian term with its normaliser N log sigma (`fit.likelihood`), so that a given
    # and a profiled channel share one convention
    assert given == pytest.approx(float(np.sum((full["p_bar"] / 0.05) ** 2)) + 2 * 1000 * math.log(0.05))
