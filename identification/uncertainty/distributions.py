"""p-values of the residual diagnostics (`diagnostics`): chi-square, F and Student t tails
from the regularized incomplete gamma and beta functions (numpy-only: scipy is a
development dependency; tests check them against scipy.stats)."""

from __future__ import annotations

import math


def _gamma_q(a: float, x: float) -> float:
    """Regularized upper incomplete gamma Q(a, x): series below a + 1, Lentz's continued
    fraction above (Numerical Recipes, section 6.2)."""
    if not x > 0.0:
        return 1.0
    log_prefactor = -x + a * math.log(x) - math.lgamma(a)
    if x < a + 1.0:
        term = total = 1.0 / a
        ap = a
        for _ in range(10000):
            ap += 1.0
            term *= x / ap
            total += term
            if abs(term) < abs(total) * 1e-16:
                break
        return min(1.0, max(0.0, 1.0 - total * math.exp(log_prefactor)))
    tiny = 1e-300
    b = x + 1.0 - a
    c, d = 1.0 / tiny, 1.0 / b
    h = d
    for i in range(1, 10000):
        an = -i * (i - a)
        b += 2.0
        d = an * d + b
        d = d if abs(d) > tiny else tiny
        c = b + an / c
        c = c if abs(c) > tiny else tiny
        d = 1.0 / d
        h *= d * c
        if abs(d * c - 1.0) < 1e-16:
            break
    return min(1.0, max(0.0, math.exp(log_prefactor) * h))


def _beta_continued_fraction(a: float, b: float, x: float) -> float:
    tiny = 1e-300
    c, d = 1.0, 1.0 - (a + b) * x / (a + 1.0)
    d = 1.0 / (d if abs(d) > tiny else tiny)
    h = d
    for m in range(1, 10000):
        for num in (m * (b - m) * x / ((a + 2 * m - 1) * (a + 2 * m)),
                    -(a + m) * (a + b + m) * x / ((a + 2 * m) * (a + 2 * m + 1))):
            d = 1.0 + num * d
            d = 1.0 / (d if abs(d) > tiny else tiny)
            c = 1.0 + num / c
            c = c if abs(c) > tiny else tiny
            h *= d * c
        if abs(d * c - 1.0) < 1e-16:
            break
    return h


def _beta_inc(a: float, b: float, x: float) -> float:
    """Regularized incomplete beta I_x(a, b) (Numerical Recipes, section 6.4)."""
    if x <= 0.0:
        return 0.0
    if x >= 1.0:
        return 1.0
    log_front = (math.lgamma(a + b) - math.lgamma(a) - math.lgamma(b)
                 + a * math.log(x) + b * math.log1p(-x))
    if x < (a + 1.0) / (a + b + 2.0):
        return math.exp(log_front) * _beta_continued_fraction(a, b, x) / a
    return 1.0 - math.exp(log_front) * _beta_continued_fraction(b, a, 1.0 - x) / b


def chi2_sf(x: float, dof: float) -> float:
    """P(chi-square with ``dof`` degrees of freedom > x)."""
    return _gamma_q(0.5 * dof, 0.5 * x)


def f_sf(x: float, dof1: float, dof2: float) -> float:
    """P(F with (dof1, dof2) degrees of freedom > x)."""
    if not x > 0.0:
        return 1.0
    return _beta_inc(0.5 * dof2, 0.5 * dof1, dof2 / (dof2 + dof1 * x))


def t_two_sided_p(t: float, dof: float) -> float:
    """P(|Student t with ``dof`` degrees of freedom| > |t|)."""
    if not math.isfinite(t):
        return 0.0
    return _beta_inc(0.5 * dof, 0.5, dof / (dof + t * t))
