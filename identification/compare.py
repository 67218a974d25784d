"""Which loss mechanisms do the data support? Nested models by likelihood ratio, AIC
and BIC (issue 14, item 2).

Removing a mechanism fixes its parameter at 0, the edge of its domain. The likelihood-
ratio statistic LR = -2 log L(reduced) + 2 log L(full) is then not chi^2(1) under the
null but the 50:50 mixture of chi^2(0) and chi^2(1) (Self & Liang 1987): its p-value
is half the chi^2(1) tail, p = erfc(sqrt(LR/2)) / 2 for LR > 0 (1 for LR = 0).

With the noise levels estimated, -2 log L = sum_c N_c log(RSS_c / N_c) + const, the
noise profiled out of each model (the statistic does not depend on the noise levels
one fit happened to use). With them given, -2 log L = sum r^2 / sigma^2 + const.

delta AIC = AIC(reduced) - AIC(full) = LR - 2 and delta BIC = LR - log N (the full
model has one parameter more): positive values favour keeping the mechanism.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

ALPHA = 0.05


@dataclasses.dataclass(frozen=True)
class Comparison:
    name: str
    lr_statistic: float
    p_value: float
    delta_aic: float
    delta_bic: float
    supported: bool

    def as_json(self) -> dict:
        return {"lr_statistic": self.lr_statistic, "p_value": self.p_value, "delta_aic": self.delta_aic,
                "delta_bic": self.delta_bic, "supported": self.supported}


def boundary_p_value(lr: float) -> float:
    """p-value of LR under the 50:50 chi^2(0) : chi^2(1) mixture."""
    if not math.isfinite(lr):
        return 0.0 if lr > 0 else 1.0
    if lr <= 0.0:
        return 1.0
    return 0.5 * math.erfc(math.sqrt(lr / 2.0))


def minus_two_log_l(raw_residuals: dict[str, np.ndarray], sigma: dict[str, float],
                    estimated: tuple[str, ...]) -> float:
    """-2 log L up to a constant common to nested models (module docstring).

    ``raw_residuals``: per channel, unweighted (SI); ``estimated``: channels whose noise
    level is profiled out (the others use ``sigma``, SI).
    """
    total = 0.0
    for c, r in raw_residuals.items():
        r = np.asarray(r, dtype=float)
        if c in estimated:
            total += r.size * math.log(max(float(np.mean(r ** 2)), 1e-300))
        else:
            total += float(np.sum((r / sigma[c]) ** 2))
    return total


def compare(name: str, m2ll_full: float, m2ll_reduced: float, n_samples: int,
            alpha: float = ALPHA) -> Comparison:
    """The verdict on one mechanism from the two models' -2 log L."""
    lr = max(m2ll_reduced - m2ll_full, 0.0)
    p = boundary_p_value(lr)
    return Comparison(name, lr, p, lr - 2.0, lr - math.log(max(n_samples, 1)), p < alpha)
