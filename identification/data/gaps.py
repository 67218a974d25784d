"""Missing samples of a measured channel (issue 38).

A data-acquisition system that logs channels at different rates writes them on one time
base and leaves a slow channel's cells blank between its samples (or writes ``NaN``); a
sensor may also drop a few samples. In a measured column (`GAP_COLUMNS`: ``y_mm``,
``p_bar``, ``e_mm``, ``flow_lpm``) such a cell is a missing sample of that channel: the
file is read with NaN there (`MISSING_CELLS`), and everything downstream uses the samples
present (`present`). The inputs (``time_s``, ``x_mm``, ``yref_mm``, ``fc_N``,
``speed_rpm``, ``shaft_angle_deg``; a steady curve's ``speed_rpm``, ``pressure_bar``,
``eccentricity_mm``) drive the model (MODEL.md sections 1 and 5) and may have no gap.

The helpers here are numpy only. Where a statistic needs a regular grid (differences of
neighbouring samples, autocorrelations), `sample_grid` gives each sample present its place
on the channel's own grid: a channel logged on every 5th row has the regular grid of those
rows, with no gaps on it; one that dropped a few samples has the file's grid, with gaps.
"""

from __future__ import annotations

import math

import numpy as np

GAP_COLUMNS: tuple[str, ...] = ("y_mm", "p_bar", "e_mm", "flow_lpm")
"""The columns that may have missing samples: the measured channels (MODEL.md section 5)."""

MISSING_CELLS: frozenset[str] = frozenset({"", "nan", "na"})
"""A cell of a `GAP_COLUMNS` column that is a missing sample, compared in lower case: empty,
``NaN`` / ``nan`` (and other cases), ``NA``."""


def is_missing_cell(cell: str) -> bool:
    """Whether a (stripped) cell of a measured column is a missing sample (`MISSING_CELLS`;
    a signed ``-nan`` too, as spreadsheets write it)."""
    c = cell.lower()
    return c in MISSING_CELLS or (c[:1] in ("+", "-") and c[1:] == "nan")


def present(values) -> np.ndarray:
    """The samples present of a measured channel (a boolean mask; NaN is a missing sample)."""
    return ~np.isnan(np.asarray(values, dtype=float))


def present_index(values) -> np.ndarray:
    """The positions of the samples present (indices into the file's rows)."""
    return np.flatnonzero(present(values))


def has_gaps(values) -> bool:
    """Whether any sample of the channel is missing."""
    return bool(np.any(np.isnan(np.asarray(values, dtype=float))))


def count_present(values) -> int:
    """The number of samples present."""
    return int(np.count_nonzero(present(values)))


def sample_grid(positions) -> tuple[int, np.ndarray | None]:
    """The channel's own sampling grid from the positions (row indices, increasing) of its
    samples present: (step, index), where step is the greatest common divisor of the
    distances between neighbouring samples (in rows) and index each sample's place on that
    grid (0, 1, ...), None where they fill it without a gap (the samples are then the
    regular series of the grid, as a file without gaps)."""
    pos = np.asarray(positions, dtype=np.int64)
    if pos.size < 2:
        return 1, None
    step = int(np.gcd.reduce(np.diff(pos)))
    index = (pos - pos[0]) // max(step, 1)
    if index[-1] == pos.size - 1:
        return step, None
    return step, index


def neighbour_pairs(index: np.ndarray | None, n: int, lag: int) -> tuple[np.ndarray, np.ndarray]:
    """(a, b): the pairs of samples ``lag`` grid steps apart, as positions in the series of
    the n samples present (``index``: their places on the grid, `sample_grid`; None: no gap)."""
    if index is None:
        a = np.arange(max(n - lag, 0))
        return a, a + lag
    slot = np.full(int(index[-1]) + 1, -1, dtype=np.int64)
    slot[index] = np.arange(n)
    both = np.flatnonzero((slot[:-lag] >= 0) & (slot[lag:] >= 0)) if lag < slot.size else np.zeros(0, np.int64)
    return slot[both], slot[both + lag]


def second_differences(values: np.ndarray, index: np.ndarray | None) -> np.ndarray:
    """Second differences of a series, each scaled to the variance of white noise of unit
    level: for no gap (``index`` None) v[k+1] - 2 v[k] + v[k-1] (variance 6, not scaled:
    the caller divides by sqrt(6) after its median); with gaps, of every three neighbouring
    samples present at grid distances h1, h2 the difference h2 v0 - (h1 + h2) v1 + h1 v2
    (zero on a straight line) over sqrt((h1^2 + h2^2 + (h1 + h2)^2) / 6), so that both
    forms share the caller's scale."""
    v = np.asarray(values, dtype=float)
    if index is None:
        return v[2:] - 2 * v[1:-1] + v[:-2]
    g = np.asarray(index, dtype=float)
    h1, h2 = g[1:-1] - g[:-2], g[2:] - g[1:-1]
    d = h2 * v[:-2] - (h1 + h2) * v[1:-1] + h1 * v[2:]
    return d / np.sqrt((h1 ** 2 + h2 ** 2 + (h1 + h2) ** 2) / 6.0)


def gap_summary(n_present: int, n_rows: int) -> str:
    """``"401 of 2001 samples"`` for a channel with gaps (for messages and reports)."""
    share = 100.0 * n_present / n_rows if n_rows else math.nan
    return f"{n_present} of {n_rows} samples ({share:.3g} %)"


__all__ = ["GAP_COLUMNS", "MISSING_CELLS", "count_present", "gap_summary", "has_gaps", "is_missing_cell",
           "neighbour_pairs", "present", "present_index", "sample_grid", "second_differences"]
