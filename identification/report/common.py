"""What every report shares: JSON-safe numbers, number formats, markdown tables and the
figure canvas (matplotlib's Agg canvas on a bare Figure, no pyplot state)."""

from __future__ import annotations

import dataclasses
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
    """The figure as PNG bytes."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    return buf.getvalue()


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
