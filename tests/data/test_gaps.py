"""The helpers for missing samples of a measured channel (`identification.data.gaps`, issue 38)."""

from __future__ import annotations

import numpy as np
import pytest

from identification.data.gaps import (count_present, gap_summary, has_gaps, is_missing_cell, neighbour_pairs,
                                      present, present_index, sample_grid, second_differences)


@pytest.mark.parametrize("cell", ["", "NaN", "nan", "NAN", "NA", "na", "-nan", "+NaN"])
def test_missing_cells(cell):
    assert is_missing_cell(cell)


@pytest.mark.parametrize("cell", ["0", "n/a", "inf", "none", "null", "-", "abc"])
def test_cells_that_are_not_missing_samples(cell):
    assert not is_missing_cell(cell)


def test_present_samples():
    v = np.array([1.0, np.nan, 3.0, np.nan])
    np.testing.assert_array_equal(present(v), [True, False, True, False])
    np.testing.assert_array_equal(present_index(v), [0, 2])
    assert has_gaps(v) and count_present(v) == 2 and not has_gaps(v[[0, 2]])
    assert gap_summary(2, 4) == "2 of 4 samples (50 %)"


def test_the_grid_of_a_slow_channel_has_no_gap():
    """A channel logged on every 5th row: its own grid is those rows, regular."""
    assert sample_grid(np.arange(3, 100, 5)) == (5, None)
    assert sample_grid(np.arange(10)) == (1, None)
    step, index = sample_grid(np.array([0, 5, 10, 20, 25]))  # one sample of the 5-row grid dropped
    assert step == 5
    np.testing.assert_array_equal(index, [0, 1, 2, 4, 5])


def test_neighbour_pairs_on_a_grid_with_gaps():
    index = np.array([0, 1, 2, 4, 5, 7])
    a, b = neighbour_pairs(index, 6, 1)
    np.testing.assert_array_equal(np.stack([a, b]), [[0, 1, 3], [1, 2, 4]])
    a, b = neighbour_pairs(index, 6, 2)  # grid places (0, 2), (2, 4), (5, 7)
    np.testing.assert_array_equal(np.stack([a, b]), [[0, 2, 4], [2, 3, 5]])
    a, b = neighbour_pairs(None, 4, 1)
    np.testing.assert_array_equal(np.stack([a, b]), [[0, 1, 2], [1, 2, 3]])
    assert neighbour_pairs(index, 6, 9)[0].size == 0


def test_second_differences_vanish_on_a_line_and_scale_as_without_gaps():
    index = np.array([0, 1, 3, 4, 7, 8, 9])
    line = 2.0 + 0.5 * index
    np.testing.assert_allclose(second_differences(line, index), 0.0, atol=1e-12)
    v = np.array([1.0, 4.0, 2.0, 8.0])
    np.testing.assert_allclose(second_differences(v, np.arange(4)), second_differences(v, None))
    # White noise of unit level: the scaled differences have variance 6 whatever the gaps.
    rng = np.random.default_rng(0)
    grid = np.flatnonzero(rng.random(200_000) < 0.6)
    d = second_differences(rng.normal(size=grid.size), sample_grid(grid)[1])
    assert np.var(d) == pytest.approx(6.0, rel=0.02)
