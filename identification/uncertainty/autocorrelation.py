"""Autocorrelations of a residual series and the Ljung-Box test, on a grid with gaps.

The residual checks (`diagnostics`) measure how neighbouring residuals correlate. A
channel with missing samples (issue 38) has its residuals at the samples present only;
``index`` gives each one's place on the channel's own grid (`identification.data.gaps.
sample_grid`: a channel logged on every 5th row has the grid of those rows, without gaps,
and ``index`` None). With gaps, the autocorrelation at lag k is taken over the pairs of
samples present k grid steps apart, scaled to what a series without gaps would give:

    r_k = (n - k) / N_k * sum_pairs x_a x_b / sum x^2,

N_k the number of such pairs, n the samples present (with no gap N_k = n - k, and r_k is
the Box-Jenkins estimate). A lag with fewer than `MIN_PAIRS` pairs gives r_k = 0: nothing
is measured there, and the caller says that a check was skipped where lag 1 has none.

Pure numpy (the chi-square tail from `distributions`); nothing prints.
"""

from __future__ import annotations

import numpy as np

from ..data.gaps import neighbour_pairs
from .distributions import chi2_sf

PERMUTATION_BELOW = 100
"""Series shorter than this get a permutation Ljung-Box test (see `ljung_box_p`)."""
PERMUTATIONS = 20000
MIN_PAIRS = 5
"""Fewer pairs of samples at a lag than this: no autocorrelation is measured at that lag."""


def lag_pairs(index: np.ndarray | None, n: int, lags: int) -> list[tuple[np.ndarray, np.ndarray, float]]:
    """For k = 1..lags: (a, b, weight), the positions of the pairs k grid steps apart and the
    weight (n - k) / N_k of their sum (module docstring); an empty pair list below `MIN_PAIRS`."""
    out = []
    for k in range(1, lags + 1):
        a, b = neighbour_pairs(index, n, k)
        if a.size < MIN_PAIRS and index is not None:
            a, b = a[:0], b[:0]
        out.append((a, b, (n - k) / a.size if a.size else 0.0))
    return out


def autocorrelations(x: np.ndarray, lags: int, index: np.ndarray | None = None) -> np.ndarray:
    """Sample autocorrelations r_1..r_lags of an already de-meaned series (Box-Jenkins);
    ``index``: each sample's place on its grid when the series has gaps (module docstring)."""
    denom = float(np.dot(x, x))
    if denom <= 0.0:
        return np.zeros(lags)
    if index is None:
        return np.array([float(np.dot(x[:-k], x[k:])) / denom for k in range(1, lags + 1)])
    return np.array([float(np.dot(x[a], x[b])) * w / denom for a, b, w in lag_pairs(index, x.size, lags)])


def pairs_at_lag_one(index: np.ndarray | None, n: int) -> int:
    """The number of pairs of neighbouring samples (one grid step apart)."""
    return int(neighbour_pairs(index, n, 1)[0].size)


def _ljung_box_q(acf: np.ndarray, n: int) -> np.ndarray:
    """Ljung-Box Q = n (n + 2) sum_k r_k^2 / (n - k), over the last axis of ``acf``."""
    k = np.arange(1, acf.shape[-1] + 1)
    return n * (n + 2) * np.sum(acf ** 2 / (n - k), axis=-1)


def ljung_box_p(x: np.ndarray, lags: int, index: np.ndarray | None = None) -> float:
    """p-value of the Ljung-Box test of a de-meaned series on ``lags`` lags (``index``: as
    `autocorrelations`; n counts the samples present).

    Chi-square with ``lags`` degrees of freedom from `PERMUTATION_BELOW` samples on; below,
    where that approximation is liberal (a steady curve of 10-40 rows: false alarms ~5 times
    the nominal rate), the share of `PERMUTATIONS` fixed-seed shuffles of the series (over
    its samples present) with a Q as large (an exact test of exchangeable residuals, and
    reproducible).
    """
    n = x.size
    q = float(_ljung_box_q(autocorrelations(x, lags, index), n))
    if n >= PERMUTATION_BELOW:
        return chi2_sf(q, lags)
    rng = np.random.default_rng(0)
    shuffled = rng.permuted(np.broadcast_to(x, (PERMUTATIONS, n)), axis=1)
    denom = float(np.dot(x, x))
    if denom <= 0.0:
        return 1.0
    if index is None:
        acf = np.stack([np.sum(shuffled[:, :-k] * shuffled[:, k:], axis=1) for k in range(1, lags + 1)], axis=1)
    else:
        acf = np.stack([np.sum(shuffled[:, a] * shuffled[:, b], axis=1) * w for a, b, w in lag_pairs(index, n, lags)],
                       axis=1)
    q_shuffled = _ljung_box_q(acf / denom, n)
    return float((1 + np.sum(q_shuffled >= q * (1 - 1e-12))) / (PERMUTATIONS + 1))
