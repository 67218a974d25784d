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

`compare_mechanisms` re-fits without each loss mechanism, each reduced model one task
of an `engine.Executor` (`fit.tasks`: the worker rebuilds the problem once). The reduced
models re-estimate the noise of the estimated channels (sigma_c^2 = RSS_c / N_c rounds,
as `fit.stages.noise_rounds`), and the likelihood ratio uses -2 log L with the noise
profiled out (`minus_two_log_l`).

Removing a mechanism. A log-fitted parameter cannot be 0, so its coordinate is held at
log(`VANISHING_FACTOR` x fitted value). In MODEL.md every loss parameter enters as an
additive term: K_leak P_v in the delivered flow Q, omega_c^2 beside omega^2 in
eta_fill's denominator, F_C tanh(v / v_eps) and b_v v in the payload's force balance,
b_e dE in the barrel's. At 1e-30 of its fitted size such a term is 14 orders of
magnitude below the float64 resolution (2.2e-16) of the terms it is added to, so the
sums round to the values with the parameter at 0: the reduced model is the model
without the mechanism, evaluated by the same compiled function.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Callable, Sequence

import jax.numpy as jnp
import numpy as np

from ..engine import Executor, SerialExecutor
from ..fit.likelihood import log_likelihood, raw_by_channel
from ..fit.objective import sigma_from_residuals
from ..fit.optimize import REWEIGH_RTOL
from ..fit.stages import carried_curvature, reweighted
from ..fit.tasks import FitSpec, prepared, refit_holding

Progress = Callable[[str], None]

ALPHA = 0.05


@dataclasses.dataclass(frozen=True)
class Comparison:
    name: str
    lr_statistic: float
    p_value: float
    delta_aic: float
    delta_bic: float
    supported: bool
    reference: str = "boundary mixture chi2(0):chi2(1)"
    """The LR statistic's reference distribution under the reduced model."""
    alpha: float = ALPHA
    estimates: tuple = ()
    """A mechanism variant's parameters in the full fit: (name, value, ci95 low, ci95 high, unit)."""

    def as_json(self) -> dict:
        out = {"lr_statistic": self.lr_statistic, "p_value": self.p_value, "delta_aic": self.delta_aic,
               "delta_bic": self.delta_bic, "supported": self.supported, "reference": self.reference,
               "alpha": self.alpha}
        if self.estimates:
            out["estimates"] = {n: {"value": v, "ci95": [lo, hi], "unit": u} for n, v, lo, hi, u in self.estimates}
        return out


def boundary_p_value(lr: float) -> float:
    """p-value of LR under the 50:50 chi^2(0) : chi^2(1) mixture."""
    if not math.isfinite(lr):
        return 0.0 if lr > 0 else 1.0
    if lr <= 0.0:
        return 1.0
    return 0.5 * math.erfc(math.sqrt(lr / 2.0))


def minus_two_log_l(raw_residuals: dict[str, np.ndarray], sigma: dict[str, float],
                    estimated: tuple[str, ...]) -> float:
    """-2 log L up to a constant common to nested models (module docstring): minus twice
    the fit's own `fit.likelihood.log_likelihood` (one function for both).

    ``raw_residuals``: per channel, unweighted (SI); ``estimated``: channels whose noise
    level is profiled out (the others use ``sigma``, SI).
    """
    return -2.0 * log_likelihood(raw_residuals, sigma, estimated)


def compare(name: str, m2ll_full: float, m2ll_reduced: float, n_samples: int,
            alpha: float = ALPHA) -> Comparison:
    """The verdict on one mechanism from the two models' -2 log L."""
    lr = max(m2ll_reduced - m2ll_full, 0.0)
    p = boundary_p_value(lr)
    return Comparison(name, lr, p, lr - 2.0, lr - math.log(max(n_samples, 1)), p < alpha)


LOSS_MECHANISMS = ("K_leak", "omega_c", "F_C", "b_v", "b_e")
"""The loss parameters whose mechanism `compare_mechanisms` removes (MODEL.md)."""
VANISHING_FACTOR = 1e-30
"""A removed mechanism's parameter, as a fraction of its fitted value (module docstring)."""
NOISE_RTOL = 0.01
"""The reduced models' noise re-estimation has settled when no sigma moves by more (as
`fit.stages.SIGMA_RTOL`)."""
MAX_NOISE_ROUNDS = 4


# --- model comparison ------------------------------------------------------------------

@dataclasses.dataclass(frozen=True)
class VariantTask:
    """The reduced model without one mechanism."""

    spec: FitSpec
    name: str


@dataclasses.dataclass(frozen=True)
class VariantFit:
    name: str
    m2ll_full: float
    m2ll_reduced: float
    n_samples: int
    u: np.ndarray
    converged: bool
    noise_rounds: int


def vanishing_coordinate(transform, x_hat: float) -> float:
    """The coordinate at which a parameter's mechanism vanishes (module docstring)."""
    if transform.kind == "log":
        return x_hat + math.log(VANISHING_FACTOR)
    if transform.kind in ("identity", "scaled"):
        return 0.0
    raise ValueError(f"a {transform.kind}-fitted parameter has no mechanism to remove")


def fit_variant(task: VariantTask) -> VariantFit:
    """An executor task: the reduced model without ``task.name``'s mechanism, with the
    estimated channels' noise re-estimated, and both models' -2 log L."""
    spec = task.spec
    p = prepared(spec)
    problem = p.setup.problem
    sigma = dict(spec.sigma)
    i = spec.free.index(task.name)
    held = {i: vanishing_coordinate(problem.transforms[task.name], spec.u_hat[i])}
    r_full, _ = p.residuals_and_jacobian(jnp.asarray(spec.u_hat), p.sigma_vector(sigma))
    m2ll_full = minus_two_log_l(raw_by_channel(problem, np.asarray(r_full), sigma), sigma, spec.estimated)
    u, out, rounds, m2ll_red = refit_with_noise(p, spec, held, len(spec.u_hat) - 1)
    n = int(np.asarray(r_full).size)
    return VariantFit(task.name, float(m2ll_full), float(m2ll_red), n, u, bool(out.converged), rounds)


def refit_with_noise(p, spec, held: dict, n_fitted: int):
    """Levenberg-Marquardt from ``spec.u_hat`` with the ``held`` coordinates fixed, the
    estimated channels' noise re-estimated in rounds (as `fit.stages.noise_rounds`; a round
    at levels not yet settled ends once its cost stops falling, `REWEIGH_RTOL`);
    returns (u, the last optimiser result, rounds, -2 log L of its residuals)."""
    problem = p.setup.problem
    sigma = dict(spec.sigma)
    u, initial, carried, rounds, out = np.asarray(spec.u_hat), None, None, 0, None
    provisional = bool(spec.estimated)  # the full fit's noise levels, not this model's
    for rounds in range(1, MAX_NOISE_ROUNDS + 1):
        last = rounds == MAX_NOISE_ROUNDS
        u, out = refit_holding(p.residuals_and_jacobian, p.sigma_vector(sigma), u, held, spec.tol, initial,
                               reweigh_rtol=REWEIGH_RTOL if provisional and not last else None,
                               row_groups=p.setup.row_groups, carried=carried)
        if not spec.estimated or out.status == "nan" or last:
            break
        new = sigma_from_residuals(problem, raw_by_channel(problem, np.asarray(out.r), sigma), n_fitted)
        settled = max(abs(new[c] / sigma[c] - 1.0) for c in spec.estimated) < NOISE_RTOL
        if settled and out.status != "reweigh":
            break
        provisional = not settled  # settled after a cut round: one more to the tolerances
        new = {**sigma, **{c: new[c] for c in spec.estimated}}
        # r and J are linear in 1 / sigma: the next round starts from them reweighted, and
        # from the Hessian's correction after a crawl, reweighted too (`stages`).
        initial, carried = reweighted(problem, out, sigma, new), carried_curvature(problem, out, sigma, new)
        sigma = new
    # -2 log L of the raw residuals: independent of the sigma that weighted the last fit.
    if out.status == "nan":
        return u, out, rounds, math.inf
    return u, out, rounds, minus_two_log_l(raw_by_channel(problem, np.asarray(out.r), sigma), sigma, spec.estimated)


def mechanisms_of(result, names: Sequence[str] | None = None) -> tuple[str, ...]:
    """The free loss parameters (`LOSS_MECHANISMS`) to remove, or ``names`` among them."""
    free = result.problem.free
    chosen = [n for n in LOSS_MECHANISMS if n in free and (names is None or n in names)]
    return tuple(chosen)


def compare_mechanisms(result, names: Sequence[str] | None = None, *, datasets: Sequence | None = None,
                       executor: Executor | None = None, alpha: float = ALPHA,
                       progress: Progress | None = None) -> dict[str, Comparison]:
    """For each free loss mechanism, the fit without it against the full fit: LR with the
    boundary p-value, delta AIC/BIC, supported = p < alpha. Each variant is one task."""
    chosen = mechanisms_of(result, names)
    if not chosen:
        return {}
    spec = FitSpec.of(result, datasets)
    ex = executor or SerialExecutor()
    say = progress or (lambda s: None)
    say(f"comparing models without {', '.join(chosen)} on {ex.name} ({ex.workers} worker(s))")
    fits = ex.map(fit_variant, [VariantTask(spec, n) for n in chosen])
    out = comparisons(fits, alpha)
    for c in out.values():
        say(comparison_line(c))
    return out


def comparisons(fits: Sequence[VariantFit], alpha: float = ALPHA) -> dict[str, Comparison]:
    return {f.name: compare(f.name, f.m2ll_full, f.m2ll_reduced, f.n_samples, alpha) for f in fits}


def comparison_line(c: Comparison) -> str:
    return (f"without {c.name}: LR {c.lr_statistic:.4g}, p = {c.p_value:.3g}, delta AIC {c.delta_aic:.4g}, "
            f"delta BIC {c.delta_bic:.4g}: {'supported' if c.supported else 'NOT supported'}")
