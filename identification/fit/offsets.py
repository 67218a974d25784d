"""Sensor offsets as nuisance parameters, eliminated analytically (issue 13, item 1).

A file's channel may read (true value + constant offset + noise): a pressure
transducer's zero, say. With the standardised residuals r = (prediction -
measurement) / sigma of one such block, the offset c enters linearly:
r(u, c) = r(u) + c / sigma. For any u the best c (weighted least squares, weights w of
a robust loss or 1) is c* = -sigma sum(w r) / sum(w), so the offsets are eliminated
(variable projection, as pyPESTO's hierarchical optimisation does): the fit sees the
projected residuals P r = r - sum(w r)/sum(w) per block, and their Jacobian P J, which
is exact because P is linear and does not depend on u.

The covariance of the physical coordinates from P J, (J^T P W P J)^-1, is the Schur
complement of the joint information of (u, c): the marginal covariance of u with the
offsets' correlation included, so the error bars grow honestly. The offset's own
variance is sigma^2 / sum(w) plus the propagated g^T cov(u) g, with
g = d c* / du = -sigma sum(w J) / sum(w).
"""

from __future__ import annotations

import dataclasses

import numpy as np

OFFSET_CHANNELS = ("flow_lpm", "y_mm", "p_bar", "e_mm")


@dataclasses.dataclass(frozen=True)
class OffsetBlock:
    """One fitted offset: a file's channel, and its rows in the residual vector."""

    experiment: int
    channel: str
    rows: slice


def offset_blocks(blocks, channels) -> tuple[OffsetBlock, ...]:
    """The residual blocks ``(experiment index, channel, slice)`` whose channel is in
    ``channels`` (the ``--offsets`` list)."""
    wanted = set(channels)
    return tuple(OffsetBlock(i, c, sl) for i, c, sl in blocks if c in wanted)


def project(r: np.ndarray, J: np.ndarray | None, blocks, w: np.ndarray | None = None):
    """Residuals (and Jacobian) with each block's weighted mean removed (``P r``, ``P J``)."""
    r = np.array(r, dtype=float)
    for b in blocks:
        wb = np.ones(b.rows.stop - b.rows.start) if w is None else w[b.rows]
        r[b.rows] -= np.sum(wb * r[b.rows]) / np.sum(wb)
    return r, (None if J is None else project_jacobian(J, blocks, w))


def project_jacobian(J: np.ndarray, blocks, w: np.ndarray | None = None) -> np.ndarray:
    """``P_w J``: each block's rows less their w-weighted mean row."""
    J = np.array(J, dtype=float)
    for b in blocks:
        wb = np.ones(b.rows.stop - b.rows.start) if w is None else w[b.rows]
        J[b.rows] -= (wb @ J[b.rows]) / np.sum(wb)
    return J


def offset_estimates(r_raw: np.ndarray, J_raw: np.ndarray, blocks, sigma_of, cov_u: np.ndarray,
                     w: np.ndarray | None = None, scale: float = 1.0):
    """Each block's offset and its standard error, in the units of ``sigma_of(channel)``.

    ``r_raw``, ``J_raw``: the unprojected standardised residuals and Jacobian at the
    optimum; ``cov_u``: the (marginal) covariance of the fitted coordinates; ``scale``:
    the robust loss's variance factor on the offset's own noise term (1 for l2).
    """
    out = []
    for b in blocks:
        wb = np.ones(b.rows.stop - b.rows.start) if w is None else w[b.rows]
        sw = np.sum(wb)
        s = sigma_of(b.channel)
        value = -s * float(np.sum(wb * r_raw[b.rows])) / sw
        g = -s * (wb @ J_raw[b.rows]) / sw
        with np.errstate(invalid="ignore"):
            var = scale * s ** 2 * float(np.sum(wb ** 2)) / sw ** 2 + float(g @ cov_u @ g)
        out.append((value, float(np.sqrt(var)) if np.isfinite(var) and var >= 0 else float("inf")))
    return out
