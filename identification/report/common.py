"""What every report shares: JSON-safe numbers, number formats, markdown tables, the
figure canvas (matplotlib's Agg canvas on a bare Figure, no pyplot state) and what keeps
drawing it fast: the display envelope of dense lines, plain-text log tick labels and a
fast PNG encoding (issue 15)."""

from __future__ import annotations

import dataclasses
import functools
import io
import math
import re
from pathlib import Path
from typing import Sequence

import numpy as np

PLOT_DPI = 110


def json_number(x) -> float | None:
    """A finite float, or None (JSON null) for NaN/inf/None."""
    if x is None:
        return None
    try:
        v = float(x)
    except (TypeError, ValueError):
        return None
    return v if math.isfinite(v) else None


def json_safe(obj):
    """A JSON-safe copy: numpy scalars/arrays to Python, non-finite floats to None."""
    if isinstance(obj, dict):
        return {str(k): json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_safe(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return json_safe(obj.tolist())
    if isinstance(obj, (bool, np.bool_)):
        return bool(obj)
    if isinstance(obj, (int, np.integer)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        return json_number(obj)
    if isinstance(obj, (str, type(None))):
        return obj
    if isinstance(obj, Path):
        return str(obj)
    if hasattr(obj, "shape") and getattr(obj, "shape") == ():  # a 0-d jax array
        return json_number(obj)
    if hasattr(obj, "tolist"):
        return json_safe(obj.tolist())
    return str(obj)


def fmt(x, digits: int = 4) -> str:
    """A number for a table: ``digits`` significant digits, "inf", or "n/a" (None, NaN)."""
    v = json_number(x)
    if v is None:
        if x is None:
            return "n/a"
        return "inf" if (isinstance(x, (int, float, np.floating)) and np.isinf(x)) else "n/a"
    return f"{v:.{digits}g}"


def slug(name: str) -> str:
    """A file-name-safe stem: runs of other characters become ``_`` ("data" if nothing is left)."""
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", name).strip("_") or "data"


@dataclasses.dataclass(frozen=True)
class Plot:
    """One figure of a report: its file name, title and caption (for the markdown) and PNG."""

    filename: str
    title: str
    caption: str
    dataset: int | None
    """Index of the dataset the plot belongs to, or None (overall)."""
    png: bytes


def new_figure(width, height, layout: str | None = "constrained"):
    """A bare Figure (inches, `PLOT_DPI`, constrained layout unless ``layout`` says otherwise) on
    its own Agg canvas: no pyplot state."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width, height), dpi=PLOT_DPI, layout=layout)
    FigureCanvasAgg(fig)
    return fig


def warm_up_plotting() -> None:
    """Import matplotlib's Agg canvas, figure and tickers and draw one tiny figure (its fonts
    loaded): what the first plot of a report would otherwise spend ~0.5 s on in a fresh process.

    `ieha fit` runs it in a background thread while the fit computes (the fit waits on XLA,
    which does not hold the GIL) and joins the thread before it draws (issue 15)."""
    from matplotlib.ticker import LogFormatterSciNotation, MaxNLocator  # noqa: F401

    fig = new_figure(1.0, 1.0, layout=None)
    ax = fig.add_subplot()
    ax.plot([0.0, 1.0], [0.0, 1.0])
    ax.set_title("warm-up")
    ax.set_xlabel("t [s]")
    fig.canvas.draw()


def fixed_figure(width, height, rows: int = 1, *, left=0.9, right=0.35, top=0.8, bottom=0.6, gap=0.75):
    """A bare Figure like `new_figure` with margins fixed in inches instead of a layout engine.

    Constrained layout measures every text and tick label and draws the figure's layout twice:
    on data/'s nine fit plots it was a third of the drawing time (2-core machine, issue 15).
    The margins leave room for the y labels (``left``; ``right`` for a twin axis' label),
    the suptitle and a title (``top``), the x label (``bottom``) and, between ``rows`` axes
    stacked with a shared x axis, a title of up to two lines (``gap``)."""
    fig = new_figure(width, height, layout=None)
    axes_height = (height - top - bottom - (rows - 1) * gap) / rows
    fig.subplots_adjust(left=left / width, right=1.0 - right / width, top=1.0 - top / height,
                        bottom=bottom / height, hspace=gap / max(axes_height, 1e-3))
    return fig


def png_bytes(fig) -> bytes:
    """The figure as PNG bytes: the Agg canvas' pixels, RGB, at zlib's fastest level.

    The reports' figures are opaque (a white face), so the alpha channel of savefig's PNG
    carries nothing. Without it and at level 1 instead of 6 the files are no larger and
    their encoding takes about 0.13 s less on data/'s nine fit plots (a third of what
    savefig spent encoding them; 2-core machine, issue 15)."""
    from PIL import Image

    fig.canvas.draw()
    rgba = np.asarray(fig.canvas.buffer_rgba())
    buf = io.BytesIO()
    Image.fromarray(np.ascontiguousarray(rgba[..., :3])).save(buf, format="png", compress_level=1)
    return buf.getvalue()


def axes_pixel_columns(ax) -> int:
    """How many pixel columns the axes' plotting area covers in the saved PNG (a Figure with
    fixed margins, `fixed_figure`, knows its axes' position before drawing)."""
    fig = ax.get_figure()
    return max(1, int(math.ceil(ax.get_position().width * fig.bbox.width)))


def display_envelope(x, y, columns: int) -> tuple[np.ndarray, np.ndarray]:
    """The points of a line that a raster ``columns`` pixels wide can show (M4 aggregation).

    The x range is cut into ``columns`` equal bins; of each bin the first, the lowest, the
    highest and the last point are kept, in their original order. A line through them
    covers, in every bin, the same vertical extent as the full line and joins the next bin
    at the same point, so a single spike or the ringing of a trace stays visible while a
    100 k-sample recording draws at most ``4 columns`` vertices (Jugel et al., "M4: a
    visualization-oriented time series data aggregation", VLDB 2014).

    Args:
      x: increasing abscissae (time); y: the values, same length.
      columns: bins; the pixel columns of the axes (`axes_pixel_columns`) or a multiple.

    Returns:
      (x, y) of the kept points; the inputs unchanged (as float arrays) when they have no
      more than ``4 columns`` points, a non-finite value (a gap the envelope cannot keep) or
      an x that decreases.
    """
    x = np.asarray(x, dtype=float)
    y = np.asarray(y, dtype=float)
    n = x.size
    if n <= 4 * columns or not (np.all(np.isfinite(x)) and np.all(np.isfinite(y))):
        return x, y
    span = float(x[-1] - x[0])
    if not span > 0.0 or np.any(np.diff(x) < 0.0):
        return x, y
    column = np.minimum(((x - x[0]) * (columns / span)).astype(np.int64), columns - 1)
    first = np.flatnonzero(np.r_[True, column[1:] != column[:-1]])
    last = np.r_[first[1:], n] - 1
    # Sorted by (bin, value): each bin keeps its index range, lowest value first (stable:
    # the earliest of equal values), highest last.
    by_value = np.lexsort((y, column))
    keep = np.unique(np.concatenate([first, last, by_value[first], by_value[last]]))
    return x[keep], y[keep]


_SUPERSCRIPTS = str.maketrans("0123456789-", "\u2070\u00b9\u00b2\u00b3\u2074\u2075\u2076\u2077\u2078\u2079\u207b")


def _plain_log_label(label: str) -> str:
    """A log formatter's mathtext label (``$\\mathdefault{2\\times10^{-3}}$``) as plain text:
    the exponent in Unicode superscript digits, the times sign and minus as characters
    (what mathtext draws); any other label unchanged."""
    m = re.fullmatch(r"\$\\mathdefault\{(.*)\}\$", label)
    if m is None:
        return label
    body = m.group(1).replace("\\times", "\u00d7")
    body = re.sub(r"\^\{([^}]*)\}", lambda e: e.group(1).translate(_SUPERSCRIPTS), body)
    return body[:1].replace("-", "\u2212") + body[1:]


@functools.lru_cache(maxsize=None)
def _plain_log_formatter_class():
    """matplotlib's default log tick formatter with `_plain_log_label` labels (built on first
    use: matplotlib is imported only when a figure is drawn)."""
    from matplotlib.ticker import LogFormatterSciNotation

    class PlainLogFormatter(LogFormatterSciNotation):
        def __call__(self, x, pos=None):
            return _plain_log_label(super().__call__(x, pos))

    return PlainLogFormatter


def plain_log_labels(axis) -> None:
    """Label a log-scaled axis (``ax.xaxis`` or ``ax.yaxis``; after its last ``set_*scale`` or
    ``semilog*`` call, which resets it) as matplotlib does by default (10^-3, 2x10^-3 with a
    raised exponent), in plain text with Unicode superscripts instead of mathtext.

    matplotlib's labels are mathtext, and parsing them (pyparsing) cost 0.3 s of each cost
    history plot, every time (issue 15); the same characters as plain text cost nothing."""
    cls = _plain_log_formatter_class()
    for get, put in ((axis.get_major_formatter, axis.set_major_formatter),
                     (axis.get_minor_formatter, axis.set_minor_formatter)):
        old = get()
        if hasattr(old, "labelOnlyBase"):  # a log formatter (not a linear axis' one)
            put(cls(base=10.0, labelOnlyBase=old.labelOnlyBase, minor_thresholds=old.minor_thresholds))


def style_axes(ax):
    """The reports' grid: thin and light, under the data."""
    ax.grid(True, lw=0.5, alpha=0.5)


def time_axis(t) -> tuple[float, str]:
    """(scale, unit) of a time axis: milliseconds for a record shorter than 2 s, else seconds."""
    span = float(t[-1] - t[0]) if len(t) > 1 else 0.0
    return (1e3, "ms") if span < 2.0 else (1.0, "s")


def md_table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    """A Markdown table; ``|`` inside a cell is escaped."""
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(str(c).replace("|", "\\|") for c in row) + " |" for row in rows]
    return "\n".join(lines)
