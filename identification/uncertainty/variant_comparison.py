"""`--compare` for the mechanism variants of a fit (MODEL.md section 6; issue 36, item 4).

For every variant the fit has (``--mechanisms``), the model without that variant alone
is re-fitted and compared with the full fit by the likelihood ratio LR = -2 log L(reduced)
+ 2 log L(full), each estimated channel's noise profiled out (`comparison.minus_two_log_l`).

Dropping a variant is its nested value exactly, not a coordinate shrunk toward it: the
reduced model is a model without the variant (`Params.mechanisms` less it, its parameters
no longer free), compiled as its own program, started from the full fit's values of the
other coordinates, with its noise levels re-estimated in rounds.

The reference distribution of LR under the reduced model differs by variant:

* `turbulent_leak`: K_t = 0 is the edge of K_t >= 0, so LR follows the 50:50 mixture of
  chi^2(0) and chi^2(1) (Self & Liang 1987; `comparison.boundary_p_value`). A full fit
  whose K_t came out negative has its constrained optimum at K_t = 0: LR = 0, p = 1.
* `fill_exponent`: n_fill = 2 is inside its domain: chi^2(1).
* `stribeck`: two parameters, and v_s is not identified under the reduced model (it
  vanishes at F_S = F_C). Its degrees of freedom are counted as both parameters:
  p = P(chi^2(2) > LR) = exp(-LR / 2), the larger p-value of the usual choices (the sup
  over v_s of a chi^2(1) process lies between chi^2(1) and, for a grid as wide as MODEL.md's
  v_s range, about chi^2(2); `variant_tests` bounds the score statistic's p-value by
  Davies' bound instead).

delta AIC = LR - 2k and delta BIC = LR - k log N, with k the variant's own number of
parameters (2 for `stribeck`); positive values favour keeping the variant. A variant is
"supported" at p < `VARIANT_ALPHA`.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Sequence

import numpy as np

from ieha_jax import VARIANT_PARAMS, param_info

from ..fit.tasks import FitSpec, prepared
from .comparison import Comparison, boundary_p_value, refit_with_noise

VARIANT_ALPHA = 1e-3
"""A variant is supported at p below this (issue 36)."""
REFERENCES = {"stribeck": "chi2(2): F_S and v_s, v_s undetermined without the variant",
              "turbulent_leak": "boundary mixture chi2(0):chi2(1) (K_t >= 0)",
              "fill_exponent": "chi2(1)"}


@dataclasses.dataclass(frozen=True)
class DropTask:
    """The model without one variant: its spec (started from the full fit) and the full
    fit's -2 log L."""

    spec: FitSpec
    name: str
    m2ll_full: float


@dataclasses.dataclass(frozen=True)
class DropFit:
    name: str
    m2ll_full: float
    m2ll_reduced: float
    n_samples: int
    converged: bool


def reduced_spec(spec: FitSpec, variant: str) -> FitSpec:
    """``spec`` without ``variant``: its mechanism off, its parameters' coordinates out of
    the free set and of the start."""
    names = VARIANT_PARAMS[variant]
    keep = [i for i in range(len(spec.u_hat)) if i >= len(spec.free) or spec.free[i] not in names]
    base = dict(spec.base)
    mechanisms = tuple(m for m in base.pop("mechanisms", ()) if m != variant)
    pairs = tuple(base.items()) + ((("mechanisms", mechanisms),) if mechanisms else ())
    return dataclasses.replace(spec, free=tuple(n for n in spec.free if n not in names), base=pairs,
                               u_hat=tuple(spec.u_hat[i] for i in keep), se_u=tuple(spec.se_u[i] for i in keep))


def drop_tasks(result, spec: FitSpec) -> list[DropTask]:
    """One task per active variant whose parameters are all free in the fit."""
    m2ll = -2.0 * float(result.log_likelihood)
    return [DropTask(reduced_spec(spec, m), m, m2ll) for m in result.params.mechanisms
            if all(n in spec.free for n in VARIANT_PARAMS[m])]


def fit_without(task: DropTask) -> DropFit:
    """An executor task: the reduced model fitted, noise re-estimated, and its -2 log L."""
    p = prepared(task.spec)
    _, out, _, m2ll_red = refit_with_noise(p, task.spec, {}, len(task.spec.u_hat))
    n = int(np.asarray(out.r).size)
    return DropFit(task.name, task.m2ll_full, float(m2ll_red), n, bool(out.converged))


def _estimates(result, variant: str) -> tuple:
    unc = result.uncertainty
    out = []
    for n in VARIANT_PARAMS[variant]:
        if n in unc.names:
            i = list(unc.names).index(n)
            out.append((n, float(unc.values[i]), float(unc.ci95[i, 0]), float(unc.ci95[i, 1]), param_info(n)["unit"]))
    return tuple(out)


def variant_comparison(fit: DropFit, result, alpha: float = VARIANT_ALPHA) -> Comparison:
    """The verdict on one variant from the two fits (module docstring)."""
    lr = max(fit.m2ll_reduced - fit.m2ll_full, 0.0)
    k = len(VARIANT_PARAMS[fit.name])
    if fit.name == "turbulent_leak":
        if float(np.asarray(result.params.K_t)) <= 0.0:
            lr = 0.0  # the constrained optimum is the reduced model
        p = boundary_p_value(lr)
    elif fit.name == "fill_exponent":
        p = math.erfc(math.sqrt(lr / 2.0)) if math.isfinite(lr) else 0.0
    else:
        p = math.exp(-lr / 2.0) if math.isfinite(lr) else 0.0
    return Comparison(fit.name, lr, p, lr - 2.0 * k, lr - k * math.log(max(fit.n_samples, 1)), p < alpha,
                      reference=REFERENCES[fit.name], alpha=alpha, estimates=_estimates(result, fit.name))


def variant_comparisons(fits: Sequence[DropFit], result, alpha: float = VARIANT_ALPHA) -> dict[str, Comparison]:
    return {f.name: variant_comparison(f, result, alpha) for f in fits}
