"""Robust losses for bench files with spikes (issue 13, item 2).

A robust fit minimises sum rho(z_i) over the standardised residuals z = r / sigma
instead of 0.5 sum z^2. Levenberg-Marquardt minimises it directly on the rows
sqrt(2 rho(z)) with the exact Jacobian scaled by their slope (`sqrt_rho`,
`sqrt_rho_slope`; Triggs et al. 2000), so every run descends the robust cost itself.
Iteratively reweighted least squares (the weights w = psi(z)/z held fixed between runs)
was tried first and measured worse: from the defaults, where most residuals sit in the
loss's linear arms, its runs crawled. The weights `weights` remain what the report
counts and what an offset's M-estimate of location uses.

* Huber: rho = z^2/2 inside |z| <= k, k|z| - k^2/2 outside; w = min(1, k/|z|).
* Cauchy: rho = (k^2/2) log(1 + (z/k)^2); w = 1 / (1 + (z/k)^2).

The default tuning constants give 95 % efficiency on Gaussian noise (Huber 1.345,
Cauchy 2.385; Holland & Welsch 1977), so clean files lose little precision.

Scale: the noise level of a channel is estimated from the median absolute residual
(`mad_sigma`), which a few spikes do not move, instead of the root mean square.

Error bars: the covariance of an M-estimator is the sandwich
c (J^T D J)^-1 with D = diag(psi'(z)) and c = [sum psi^2 / (n - p)] / [sum psi' / n]
(Huber 1981, section 7.6); `covariance_rows` returns the rows of a matrix J_eff with
J_eff^T J_eff = (J^T D J) / c, so that `uncertainty.analyse` applies unchanged.
"""

from __future__ import annotations

import numpy as np

LOSSES = ("l2", "huber", "cauchy")
DEFAULT_SCALE = {"l2": float("inf"), "huber": 1.345, "cauchy": 2.385}
"""Tuning constant k of each loss, in units of the noise level (95 % Gaussian efficiency)."""
MAD_TO_SIGMA = 1.482602218505602
"""1 / Phi^-1(3/4): the median absolute value of N(0, sigma^2) is sigma / 1.4826."""


def check_loss(loss: str, scale: float | None) -> float:
    """The tuning constant of ``loss`` (``ValueError`` with a sentence if bad)."""
    if loss not in LOSSES:
        raise ValueError(f"unknown loss {loss!r}; choose one of {', '.join(LOSSES)}")
    k = DEFAULT_SCALE[loss] if scale is None else float(scale)
    if loss != "l2" and not (np.isfinite(k) and k > 0):
        raise ValueError(f"the loss scale must be a positive number of noise levels, got {scale!r}")
    return k


def weights(z: np.ndarray, loss: str, k: float) -> np.ndarray:
    """IRLS weights w = psi(z)/z in (0, 1] of standardised residuals z."""
    a = np.abs(np.asarray(z, dtype=float))
    if loss == "l2":
        return np.ones_like(a)
    if loss == "huber":
        return np.minimum(1.0, k / np.maximum(a, 1e-300))
    if loss == "cauchy":
        return 1.0 / (1.0 + (a / k) ** 2)
    raise ValueError(f"unknown loss {loss!r}")


def psi(z: np.ndarray, loss: str, k: float) -> np.ndarray:
    """The influence function psi = rho'."""
    z = np.asarray(z, dtype=float)
    return weights(z, loss, k) * z


def psi_prime(z: np.ndarray, loss: str, k: float) -> np.ndarray:
    """d psi / dz (Huber: 1 inside, 0 outside; Cauchy: (1 - u^2)/(1 + u^2)^2, u = z/k)."""
    z = np.asarray(z, dtype=float)
    if loss == "l2":
        return np.ones_like(z)
    if loss == "huber":
        return (np.abs(z) <= k).astype(float)
    if loss == "cauchy":
        u2 = (z / k) ** 2
        return (1.0 - u2) / (1.0 + u2) ** 2
    raise ValueError(f"unknown loss {loss!r}")


def rho(z: np.ndarray, loss: str, k: float) -> np.ndarray:
    """The loss of each standardised residual (0.5 z^2 for l2)."""
    a = np.abs(np.asarray(z, dtype=float))
    if loss == "l2":
        return 0.5 * a ** 2
    if loss == "huber":
        return np.where(a <= k, 0.5 * a ** 2, k * a - 0.5 * k ** 2)
    if loss == "cauchy":
        return 0.5 * k ** 2 * np.log1p((a / k) ** 2)
    raise ValueError(f"unknown loss {loss!r}")


def sqrt_rho(z: np.ndarray, loss: str, k: float) -> np.ndarray:
    """Signed sqrt(2 rho(z)): least squares on these minimises sum rho (Triggs et al.
    2000, the form scipy's least_squares uses for its losses)."""
    z = np.asarray(z, dtype=float)
    return np.sign(z) * np.sqrt(2.0 * rho(z, loss, k))


def sqrt_rho_slope(z: np.ndarray, loss: str, k: float) -> np.ndarray:
    """d sqrt_rho / dz = psi(z) / |sqrt_rho(z)| (1 at z = 0, and wherever rho = z^2/2)."""
    z = np.asarray(z, dtype=float)
    s = np.abs(sqrt_rho(z, loss, k))
    with np.errstate(invalid="ignore", divide="ignore"):
        d = np.abs(psi(z, loss, k)) / s
    return np.where(s > 1e-12, d, 1.0)


def z_of_sqrt_rho(t: np.ndarray, loss: str, k: float) -> np.ndarray:
    """The inverse of `sqrt_rho` (it is odd and increasing)."""
    t = np.asarray(t, dtype=float)
    a = np.abs(t)
    if loss == "l2":
        return t
    if loss == "huber":
        return np.sign(t) * np.where(a <= k, a, (0.5 * a ** 2 + 0.5 * k ** 2) / k)
    if loss == "cauchy":
        return np.sign(t) * k * np.sqrt(np.expm1((a / k) ** 2))
    raise ValueError(f"unknown loss {loss!r}")


def location(r: np.ndarray, loss: str, k: float, iterations: int = 30) -> float:
    """The M-estimate of location of standardised residuals (their mean for l2): the
    fixed point c = sum w(r - c) r / sum w(r - c), from the median."""
    r = np.asarray(r, dtype=float)
    if loss == "l2" or r.size == 0:
        return float(np.mean(r)) if r.size else 0.0
    c = float(np.median(r))
    for _ in range(iterations):
        w = weights(r - c, loss, k)
        c_new = float(np.sum(w * r) / np.sum(w))
        if abs(c_new - c) < 1e-12 * (1.0 + abs(c)):
            return c_new
        c = c_new
    return c


def mad_sigma(residuals: np.ndarray) -> float:
    """Noise level from the median absolute residual (residuals centred on 0 by the fit).

    A few spikes do not move the median: 0.3 % of samples at 50 sigma change it by
    ~0.4 %, where they would inflate a root mean square several times over.
    """
    r = np.asarray(residuals, dtype=float)
    if r.size == 0:
        return 0.0
    return float(MAD_TO_SIGMA * np.median(np.abs(r)))


def covariance_rows(z: np.ndarray, J: np.ndarray, loss: str, k: float, n_free: int) -> np.ndarray:
    """Rows of J_eff with J_eff^T J_eff = (J^T D J) / c: the sandwich covariance of the
    M-estimator is then (J_eff^T J_eff)^-1 (module docstring).

    ``z``: standardised residuals at the optimum; ``J``: their Jacobian (unweighted rows).
    For l2 this is J itself.
    """
    J = np.asarray(J, dtype=float)
    if loss == "l2":
        return J
    d = np.clip(psi_prime(z, loss, k), 0.0, None)  # Cauchy's psi' < 0 far out: no information
    return J * np.sqrt(d / variance_factor(z, loss, k, n_free))[:, None]


def variance_factor(z: np.ndarray, loss: str, k: float, n_free: int) -> float:
    """c = [sum psi^2 / (n - p)] / [sum psi' / n] of the sandwich (1 for l2)."""
    if loss == "l2":
        return 1.0
    z = np.asarray(z, dtype=float)
    n = z.size
    d = np.clip(psi_prime(z, loss, k), 0.0, None)
    return float((np.sum(psi(z, loss, k) ** 2) / max(n - n_free, 1)) / max(np.sum(d) / n, 1e-300))
