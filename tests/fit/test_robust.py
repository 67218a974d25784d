"""Robust losses and their error bars (identification/fit/robust.py), on a linear model
where the truth is known exactly, so the checks are of the statistics alone."""

import numpy as np
import pytest

from identification.fit import robust


@pytest.mark.parametrize("loss", ["huber", "cauchy"])
def test_weights_psi_rho_agree(loss):
    k = robust.DEFAULT_SCALE[loss]
    z = np.linspace(-20, 20, 4001)
    h = 1e-6
    # psi = rho' and psi' = psi'' by central differences (smooth away from Huber's kinks).
    d_rho = (robust.rho(z + h, loss, k) - robust.rho(z - h, loss, k)) / (2 * h)
    np.testing.assert_allclose(robust.psi(z, loss, k), d_rho, atol=1e-6)
    away = np.abs(np.abs(z) - k) > 1e-3
    d_psi = (robust.psi(z + h, loss, k) - robust.psi(z - h, loss, k)) / (2 * h)
    np.testing.assert_allclose(robust.psi_prime(z, loss, k)[away], d_psi[away], atol=1e-5)
    w = robust.weights(z, loss, k)
    assert np.all((w > 0) & (w <= 1)) and w[len(z) // 2] == 1.0


def test_check_loss():
    assert robust.check_loss("huber", None) == 1.345
    assert robust.check_loss("cauchy", 3.0) == 3.0
    for bad in [("tukey", None), ("huber", 0.0), ("huber", -1.0), ("cauchy", float("nan"))]:
        with pytest.raises(ValueError):
            robust.check_loss(*bad)


def test_mad_sigma_ignores_spikes():
    rng = np.random.default_rng(0)
    r = 0.05 * rng.standard_normal(20000)
    assert abs(robust.mad_sigma(r) / 0.05 - 1) < 0.03  # sampling error of the MAD ~1.1 %/sqrt(n/1e4)
    spiky = r.copy()
    idx = rng.choice(r.size, size=60, replace=False)  # 0.3 % of samples at 30-60 sigma
    spiky[idx] += rng.choice([-1, 1], 60) * rng.uniform(1.5, 3.0, 60)
    assert abs(robust.mad_sigma(spiky) / robust.mad_sigma(r) - 1) < 0.01
    assert np.sqrt(np.mean(spiky ** 2)) > 2 * 0.05  # what a root mean square would say (2.7x here)


def _irls(X, y, loss, k, n_iter=30):
    """Robust linear regression by IRLS with a MAD scale: the fit's algorithm in miniature."""
    beta = np.linalg.lstsq(X, y, rcond=None)[0]
    for _ in range(n_iter):
        res = X @ beta - y
        sigma = robust.mad_sigma(res)
        w = robust.weights(res / sigma, loss, k)
        sw = np.sqrt(w)
        beta = np.linalg.lstsq(X * sw[:, None], y * sw, rcond=None)[0]
    res = X @ beta - y
    sigma = robust.mad_sigma(res)
    J_eff = robust.covariance_rows(res / sigma, X / sigma, loss, k, X.shape[1])
    return beta, np.sqrt(np.diag(np.linalg.inv(J_eff.T @ J_eff)))


@pytest.mark.parametrize("loss", ["huber", "cauchy"])
def test_sandwich_error_bars_are_calibrated_on_spiky_data(loss):
    rng = np.random.default_rng(1)
    k = robust.DEFAULT_SCALE[loss]
    n, true = 600, np.array([1.0, -0.5, 2.0])
    t = np.linspace(0, 1, n)
    X = np.column_stack([np.ones(n), t, np.sin(6 * t)])
    z = []
    for _ in range(60):
        y = X @ true + 0.1 * rng.standard_normal(n)
        idx = rng.choice(n, size=6, replace=False)  # 1 % spikes at 15-30 sigma
        y[idx] += rng.choice([-1, 1], 6) * rng.uniform(1.5, 3.0, 6)
        beta, se = _irls(X, y, loss, k)
        z.append((beta - true) / se)
    spread = np.std(np.asarray(z))
    # 180 z-values: the sample std of N(0, 1) is within +-0.15 at ~3.9 sigma.
    assert 0.85 < spread < 1.15, spread


def test_l2_rows_are_the_jacobian():
    J = np.arange(6.0).reshape(3, 2)
    assert robust.covariance_rows(np.ones(3), J, "l2", np.inf, 2) is not None
    np.testing.assert_array_equal(robust.covariance_rows(np.ones(3), J, "l2", np.inf, 2), J)
