"""The one number by which the fit chooses between candidate fits (issue 35, item 1).

Candidates (two shaft-angle starts, a first fit and its multiple-shooting fallback,
starts of ``--starts N``, the rounds of the noise estimate, a model without a mechanism)
have each been weighted by their own noise levels, so their weighted costs all sit near
the number of samples and do not tell them apart. The log-likelihood does:

* a channel whose noise level is estimated has it profiled out, sigma_c^2 = RSS_c / N_c,
  leaving -N_c/2 log(RSS_c / N_c) - N_c/2;
* a channel whose noise level is given (``--sigma``) keeps its Gaussian term,
  -1/2 sum r^2 / sigma_c^2 - N_c log sigma_c;
* under a robust loss rho (`robust.rho`), each channel's density is
  exp(-rho(r / sigma_c)) / sigma_c up to the loss's constant, so the term is
  -sum rho(r / sigma_c) - N_c log sigma_c with the loss's own noise level (the median
  absolute residual for an estimated channel, the given one otherwise).

The constants dropped (N_c/2 log 2 pi, the robust density's normaliser) depend only on
the sample counts and the loss, the same for every candidate of one fit.
`uncertainty.comparison` uses the same function for its likelihood ratios.
"""

from __future__ import annotations

import math
from typing import Mapping

import numpy as np

from .objective import noise_floor
from .robust import mad_sigma, rho

TINY = 1e-300
"""RSS below this (a channel reproduced to round-off) counts as this: a finite log."""


def channel_log_likelihood(raw: np.ndarray, sigma: float, estimated: bool, loss: str = "l2",
                           scale: float = float("inf"), floor: float = 0.0) -> float:
    """One channel's term (module docstring) from its unweighted residuals ``raw`` (SI);
    ``sigma`` is used where the channel's level is given (not ``estimated``); ``floor``
    is the smallest level an estimate may take (`objective.noise_floor`)."""
    r = np.asarray(raw, dtype=float)
    n = r.size
    if n == 0:
        return 0.0
    if loss == "l2":
        s = max(math.sqrt(float(np.mean(r ** 2))), floor, math.sqrt(TINY)) if estimated else sigma
        return -0.5 * float(np.sum((r / s) ** 2)) - n * math.log(s)
    s = max(mad_sigma(r), floor, math.sqrt(TINY)) if estimated else sigma
    return -float(np.sum(rho(r / s, loss, scale))) - n * math.log(s)


def log_likelihood(raw_by_channel: Mapping[str, np.ndarray], sigma: Mapping[str, float],
                   estimated, loss: str = "l2", scale: float = float("inf"),
                   floors: Mapping[str, float] | None = None) -> float:
    """The log-likelihood of a candidate (module docstring), up to a constant common to
    the candidates of one fit: the sum of `channel_log_likelihood` over the channels.

    Args:
      raw_by_channel: per channel, the unweighted residuals (SI), offsets removed.
      sigma: per channel, the noise level (SI) used where it is given (the estimated
        channels need none).
      estimated: the channels whose noise level is estimated (profiled out).
      loss, scale: the robust loss and its tuning constant in noise levels.
      floors: per channel, the smallest noise level an estimate may take.
    """
    estimated = set(estimated)
    floors = floors or {}
    return float(sum(channel_log_likelihood(r, float(sigma.get(c, math.nan)), c in estimated, loss, scale,
                                            floors.get(c, 0.0)) for c, r in raw_by_channel.items()))


def raw_by_channel(problem, z: np.ndarray, sigma: Mapping[str, float]) -> dict[str, np.ndarray]:
    """Unweighted residuals per channel of ``problem`` (`objective.FitProblem`), SI: the
    standardised residuals ``z`` (rows in `FitProblem.blocks` order) times each channel's
    noise level ``sigma``."""
    acc: dict[str, list] = {c: [] for c in problem.channels}
    for _, c, sl in problem.blocks():
        acc[c].append(np.asarray(z[sl]) * sigma[c])
    return {c: np.concatenate(v) if v else np.zeros(0) for c, v in acc.items()}


def problem_log_likelihood(problem, z: np.ndarray, sigma: Mapping[str, float], estimated, loss: str = "l2",
                           scale: float = float("inf")) -> float:
    """`log_likelihood` of ``problem``'s standardised residuals ``z`` (offsets removed)
    weighted by ``sigma``, each channel's estimate floored at its `objective.noise_floor`."""
    floors = {c: noise_floor(problem, c) for c in problem.channels}
    return log_likelihood(raw_by_channel(problem, z, sigma), sigma, estimated, loss, scale, floors)


def fit_log_likelihood(problem, model, r_seen: np.ndarray, sigma: Mapping[str, float], estimated) -> float:
    """`problem_log_likelihood` of a fit from what its optimiser saw: ``r_seen`` the rows
    of a run under ``model`` (a `residual_model.ResidualModel`: offsets removed, a robust
    loss's sqrt(2 rho) rows turned back into residuals) weighted by ``sigma``."""
    z = model.residuals_of(np.asarray(r_seen, dtype=float))
    return problem_log_likelihood(problem, z, sigma, estimated, model.loss, model.scale)
