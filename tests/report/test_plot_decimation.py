"""What keeps the report's figures fast (issue 15; `identification.report.common`): the display
envelope of dense lines, plain-text log tick labels and the PNG encoding.

No fit here: the helpers are pure, and the figures are bare Agg figures of made-up series.
"""

from __future__ import annotations

import io

import numpy as np
import pytest

from identification.report.common import (_plain_log_label, axes_pixel_columns, display_envelope,
                                          fixed_figure, plain_log_labels, png_bytes)


def _noisy_trace(n, seed=0):
    rng = np.random.default_rng(seed)
    t = np.linspace(0.0, 2.0, n)
    return t, np.sin(2 * np.pi * 3 * t) + 0.05 * rng.standard_normal(n)


def test_envelope_keeps_each_bins_extremes_and_ends():
    t, y = _noisy_trace(100_000)
    y[12_345] = 7.0  # a single-sample spike
    y[54_321] = -9.0
    columns = 500
    xd, yd = display_envelope(t, y, columns)
    assert xd.size <= 4 * columns
    assert np.all(np.diff(xd) > 0)  # original order, no duplicates
    # every kept point is a sample of the series
    idx = np.searchsorted(t, xd)
    assert np.array_equal(t[idx], xd) and np.array_equal(y[idx], yd)
    assert (xd[0], yd[0], xd[-1], yd[-1]) == (t[0], y[0], t[-1], y[-1])
    assert 7.0 in yd and -9.0 in yd
    # the same extent as the full series in every bin (what a column of pixels shows)
    column = np.minimum((t * (columns / 2.0)).astype(int), columns - 1)
    kept = np.minimum((xd * (columns / 2.0)).astype(int), columns - 1)
    for b in range(0, columns, 37):
        assert yd[kept == b].min() == y[column == b].min()
        assert yd[kept == b].max() == y[column == b].max()


def test_envelope_keeps_short_or_unusual_series():
    t, y = _noisy_trace(2000)
    xd, yd = display_envelope(t, y, 962)  # data/'s 2000-sample traces on a 962-pixel axis
    assert np.array_equal(xd, t) and np.array_equal(yd, y)
    t, y = _noisy_trace(10_000)
    y[10] = np.nan  # a gap: the line breaks there, which an envelope cannot keep
    assert display_envelope(t, y, 100)[0].size == t.size
    assert display_envelope(t[::-1], y, 100)[0].size == t.size  # x not increasing
    assert display_envelope(np.zeros(10_000), y, 100)[0].size == t.size  # no x span


@pytest.mark.parametrize("label,plain", [
    (r"$\mathdefault{10^{5}}$", "10\u2075"),
    (r"$\mathdefault{10^{-13}}$", "10\u207b\u00b9\u00b3"),
    (r"$\mathdefault{2\times10^{-3}}$", "2\u00d710\u207b\u00b3"),
    (r"$\mathdefault{-10^{2}}$", "\u221210\u00b2"),
    ("", ""),
    ("0.5", "0.5"),
])
def test_plain_log_label(label, plain):
    assert _plain_log_label(label) == plain


def test_plain_log_labels_are_matplotlibs_without_mathtext():
    fig = fixed_figure(6.0, 3.0)
    ax = fig.subplots()
    ax.semilogy([1, 2, 3], [2e-3, 1.0, 4e5])
    default = ax.yaxis.get_major_formatter()
    plain_log_labels(ax.yaxis)
    locs = [1e-3, 1e-1, 1e1, 1e5]
    default.set_locs(locs)
    ax.yaxis.get_major_formatter().set_locs(locs)
    for v in locs:
        assert ax.yaxis.get_major_formatter()(v) == _plain_log_label(default(v))
        assert "$" not in ax.yaxis.get_major_formatter()(v)
    png_bytes(fig)  # draws


def test_png_is_rgb_with_the_figures_pixels():
    from PIL import Image

    fig = fixed_figure(4.0, 3.0)
    ax = fig.subplots()
    ax.plot([0, 1], [0, 1], color="C3", lw=3)
    png = png_bytes(fig)
    img = Image.open(io.BytesIO(png))
    assert img.mode == "RGB" and img.size == (440, 330)  # 110 dpi (common.PLOT_DPI)
    rgba = np.asarray(fig.canvas.buffer_rgba())
    assert np.all(rgba[..., 3] == 255)  # opaque: the dropped alpha said nothing
    assert np.array_equal(np.asarray(img), rgba[..., :3])


def test_axes_pixel_columns():
    fig = fixed_figure(10.0, 4.0, left=0.9, right=0.35)
    ax = fig.subplots()
    assert axes_pixel_columns(ax) == int(np.ceil((10.0 - 0.9 - 0.35) * 110))


def test_waterfall_plot_log_axis_in_plain_text():
    from identification.report.profile import waterfall_plot

    from PIL import Image

    plot = waterfall_plot([1.0, 1.5, 30.0, 2e3, float("nan")])
    assert Image.open(io.BytesIO(plot.png)).size == (660, 418)  # 6.0 x 3.8 in at 110 dpi
