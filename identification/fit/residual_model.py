"""What stands between the compiled residuals and the optimiser (issue 13, items 1-2).

The compiled function returns the standardised residuals r = (prediction -
measurement) / sigma of every sample and their exact Jacobian. A `ResidualModel`
turns them into what Levenberg-Marquardt minimises:

1. sensor offsets: the blocks (file, channel) named by ``--offsets`` have their
   location removed, z = r - c (the mean for l2, the loss's M-estimate of location
   otherwise), and their Jacobian rows projected accordingly, J_p = P_w J with P_w the
   removal of the w-weighted block mean (w the loss's weights at z): the offsets are
   eliminated analytically (`offsets`), and J_p is the exact Jacobian of the
   eliminated problem (the envelope of the inner minimisation over c);
2. a robust loss: the rows become sqrt(2 rho(z)) with the Jacobian scaled by their
   slope (`robust.sqrt_rho`), so that each Levenberg-Marquardt run minimises
   sum rho(z) itself, from its first iteration: spikes and a misfit at a trace's start
   never pull the first fit.

Between runs, the rounds (`next_round`) re-estimate the noise levels of the estimated
channels (root mean square for l2, median absolute residual for a robust loss:
`robust.mad_sigma`) until they settle.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from . import robust
from .offsets import OffsetBlock, offset_blocks, project_jacobian

DOWN_WEIGHTED = 0.5
"""A sample counts as down-weighted (reported, marked on the plots) below this weight:
for Huber's k = 1.345, beyond 2.7 noise levels (0.7 % of Gaussian samples)."""


@dataclasses.dataclass(frozen=True)
class ResidualModel:
    offsets: tuple[OffsetBlock, ...] = ()
    loss: str = "l2"
    scale: float = float("inf")
    """The loss's tuning constant k, in noise levels."""

    @classmethod
    def build(cls, blocks, offset_channels=(), loss: str = "l2", scale: float | None = None) -> "ResidualModel":
        """The model for a problem's residual ``blocks`` (`FitProblem.blocks`)."""
        k = robust.check_loss(loss, scale)
        return cls(offset_blocks(blocks, offset_channels), loss, k)

    @property
    def active(self) -> bool:
        """Whether the model changes anything (else the fit runs exactly as before it)."""
        return bool(self.offsets) or self.loss != "l2"

    @property
    def robust(self) -> bool:
        return self.loss != "l2"

    def first_fit_model(self) -> "ResidualModel":
        """The model of a fit's first stage: the offsets, least squares."""
        return dataclasses.replace(self, loss="l2", scale=float("inf"))

    def projected(self, r, J=None):
        """(z, J_p, w): offsets removed, the Jacobian projected, the loss's weights at z."""
        z = np.array(r, dtype=float)
        for b in self.offsets:
            z[b.rows] -= robust.location(z[b.rows], self.loss, self.scale)
        w = robust.weights(z, self.loss, self.scale)
        return z, (None if J is None else project_jacobian(J, self.offsets, w)), w

    def apply(self, r, J=None):
        """What the optimiser sees (module docstring)."""
        z, Jp, _ = self.projected(r, J)
        if not self.robust:
            return z, Jp
        t = robust.sqrt_rho(z, self.loss, self.scale)
        if Jp is not None:
            Jp = Jp * robust.sqrt_rho_slope(z, self.loss, self.scale)[:, None]
        return t, Jp

    def residuals_of(self, t) -> np.ndarray:
        """z from what `apply` returned (its rows are an increasing function of z)."""
        return robust.z_of_sqrt_rho(t, self.loss, self.scale) if self.robust else np.asarray(t)

    def wrap(self, residuals_and_jacobian):
        """The compiled (r, J)(u, s) as the optimiser must see it."""
        def transformed(u, s):
            r, J = residuals_and_jacobian(u, s)
            return self.apply(np.asarray(r), np.asarray(J))
        return transformed

    def covariance_rows(self, z_projected: np.ndarray, J_projected: np.ndarray, n_fitted: int) -> np.ndarray:
        """Rows whose Gram matrix is the inverse covariance (`robust.covariance_rows`)."""
        return robust.covariance_rows(z_projected, J_projected, self.loss, self.scale, n_fitted)


def next_round(model: ResidualModel, z_projected: np.ndarray, sigma: dict[str, float], blocks, estimated,
               estimate, sigma_rtol: float) -> tuple[dict[str, float], float]:
    """The noise levels after one round, and how far they moved in units of
    ``sigma_rtol`` (<= 1 is settled).

    ``z_projected``: the standardised residuals (offsets removed) under ``sigma``;
    ``estimate(raw_by_channel)``: the noise levels (SI) from the unweighted residuals
    per channel (maximum likelihood for l2, `robust.mad_sigma` for a robust loss).
    """
    raw: dict[str, list] = {}
    for _, c, sl in blocks:
        raw.setdefault(c, []).append(z_projected[sl] * sigma[c])
    est = estimate({c: np.concatenate(v) for c, v in raw.items()})
    new_sigma = {**sigma, **{c: est[c] for c in estimated}}
    moved = max([abs(new_sigma[c] / sigma[c] - 1.0) / sigma_rtol for c in estimated] or [0.0])
    return new_sigma, moved
