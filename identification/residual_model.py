"""What stands between the compiled residuals and the optimiser (issue 13, items 1-2).

The compiled function returns the standardised residuals r = (prediction -
measurement) / sigma of every sample and their exact Jacobian. A `ResidualModel`
turns them into what Levenberg-Marquardt minimises:

1. sensor offsets: the blocks (file, channel) named by ``--offsets`` have their
   weighted mean removed (`offsets.project`: the offsets eliminated analytically);
2. a robust loss: each row scaled by sqrt(w), with w the IRLS weights of the last
   round (`robust.weights`; all 1 for the l2 loss).

Both are linear in r and J, and P_w' P_w = P_w' for block-mean projections, so
residuals and Jacobian already transformed for one round's noise levels and weights
are carried into the next round's without a simulation (`ResidualModel.carry`).

The rounds (`next_round`) alternate with the re-fits: the noise level of each
estimated channel (root mean square for l2, median absolute residual for a robust
loss: `robust.mad_sigma`), then the weights from the standardised residuals.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from . import robust
from .offsets import OffsetBlock, offset_blocks, project

WEIGHT_TOL = 0.02
"""The robust weights have settled when none moves by more than this between rounds."""
DOWN_WEIGHTED = 0.5
"""A sample counts as down-weighted (reported, marked on the plots) below this weight:
for Huber's k = 1.345, beyond 2.7 noise levels (0.7 % of Gaussian samples)."""


@dataclasses.dataclass(frozen=True)
class ResidualModel:
    offsets: tuple[OffsetBlock, ...] = ()
    loss: str = "l2"
    scale: float = float("inf")
    """The loss's tuning constant k, in noise levels."""
    weights: np.ndarray | None = dataclasses.field(default=None, compare=False)
    """IRLS weights of the rows (None: all 1, the first round)."""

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

    def projected(self, r, J=None):
        """Offsets removed, rows not yet weighted."""
        return project(r, J, self.offsets, self.weights)

    def apply(self, r, J=None):
        """What the optimiser sees: projected, then rows scaled by sqrt(w)."""
        r, J = self.projected(r, J)
        if self.weights is not None:
            sw = np.sqrt(self.weights)
            r = r * sw
            J = None if J is None else J * sw[:, None]
        return r, J

    def unweighted(self, r, J=None):
        """Undo the rows' sqrt(w) of `apply` (the projection stays)."""
        if self.weights is None:
            return r, J
        sw = np.sqrt(self.weights)
        return r / sw, (None if J is None else J / sw[:, None])

    def wrap(self, residuals_and_jacobian):
        """The compiled (r, J)(u, s) as the optimiser must see it."""
        def transformed(u, s):
            r, J = residuals_and_jacobian(u, s)
            return self.apply(np.asarray(r), np.asarray(J))
        return transformed

    def with_weights(self, weights: np.ndarray | None) -> "ResidualModel":
        return dataclasses.replace(self, weights=None if weights is None else np.asarray(weights, dtype=float))

    def carry(self, new: "ResidualModel", r, J, ratio: np.ndarray):
        """Residuals and Jacobian transformed by this model (noise levels s_old) as ``new``
        transforms them with s_new; ``ratio`` = s_old / s_new per row."""
        r0, J0 = self.unweighted(r, J)
        return new.apply(r0 * ratio, None if J0 is None else J0 * ratio[:, None])

    def covariance_rows(self, z_projected: np.ndarray, J_projected: np.ndarray, n_fitted: int) -> np.ndarray:
        """Rows whose Gram matrix is the inverse covariance (`robust.covariance_rows`)."""
        return robust.covariance_rows(z_projected, J_projected, self.loss, self.scale, n_fitted)

    def down_weighted(self) -> np.ndarray:
        """Rows below `DOWN_WEIGHTED` (none for l2)."""
        if self.weights is None:
            return np.zeros(0, dtype=bool)
        return self.weights < DOWN_WEIGHTED


def next_round(model: ResidualModel, z_projected: np.ndarray, sigma: dict[str, float], blocks, estimated,
               estimate, sigma_rtol: float) -> tuple[dict[str, float], ResidualModel, float]:
    """The noise levels and weights after one round, and how far they moved in units of
    their tolerances (``sigma_rtol`` relative, `WEIGHT_TOL` absolute): <= 1 is settled.

    ``z_projected``: the standardised residuals (offsets removed, unweighted) under
    ``sigma``; ``estimate(raw_by_channel)``: the noise levels (SI) of the estimated
    channels from the unweighted residuals per channel (the fitting code's estimator:
    maximum likelihood for l2, `robust.mad_sigma` for a robust loss).
    """
    raw: dict[str, list] = {}
    for _, c, sl in blocks:
        raw.setdefault(c, []).append(z_projected[sl] * sigma[c])
    est = estimate({c: np.concatenate(v) for c, v in raw.items()})
    new_sigma = {**sigma, **{c: est[c] for c in estimated}}
    moved = max([abs(new_sigma[c] / sigma[c] - 1.0) / sigma_rtol for c in estimated] or [0.0])
    if not model.robust:
        return new_sigma, model, moved
    ratio = np.empty_like(z_projected)
    for _, c, sl in blocks:
        ratio[sl] = sigma[c] / new_sigma[c]
    w = robust.weights(z_projected * ratio, model.loss, model.scale)
    old = np.ones_like(w) if model.weights is None else model.weights
    moved = max(moved, float(np.max(np.abs(w - old))) / WEIGHT_TOL)
    return new_sigma, model.with_weights(w), moved
