"""The residual diagnostics (`identification.uncertainty.diagnostics`) as a report.md section: a table of
the statistics per file and channel, then the sentences of the checks that fired."""

from __future__ import annotations

from ..uncertainty.diagnostics import ALPHA, OUTLIER_SIGMAS, Diagnostics
from .common import fmt, md_table

_HEADER = ("File", "Channel", "n", "mean", "z", "r1", "Ljung-Box p", "error-bar factor",
           "outliers", "start RMS ratio", "start p", "fired")


def _fired_cell(entry) -> str:
    """The checks that fired, a remedied one in parentheses (its flag is in force)."""
    fired = entry.get("fired", [])
    if not fired:
        return "-"
    remedied = set(entry.get("remedied", []))
    return ", ".join(f"({k})" if k in remedied else f"**{k}**" for k in fired)


def _row(entry) -> list[str]:
    unit = entry.get("unit", "")
    mean = entry.get("mean")
    start_p = entry.get("start_p")
    n, analysed = entry["n"], entry.get("n_analysed", entry["n"])
    # After a start misfit the statistics but the start's are those of the trace's second half.
    n_cell = str(n) if analysed == n else f"{analysed} of {n}"
    return [entry["file"], entry["channel"], n_cell,
            f"{fmt(mean, 3)} {unit}".strip() if mean is not None else "n/a",
            fmt(entry.get("mean_z"), 2), fmt(entry.get("r1"), 2), fmt(entry.get("corr_p"), 2),
            fmt(entry.get("error_bar_factor"), 3), str(entry.get("n_outliers", "n/a")),
            fmt(entry.get("start_rms_ratio"), 2) if start_p is not None else "-",
            fmt(start_p, 2) if start_p is not None else "-", _fired_cell(entry)]


def _grid_note(entry) -> str:
    """Where a channel with missing samples was checked: its grid step, its gaps, what was skipped."""
    step = entry["grid_step"]
    text = (f"{entry['file']} {entry['channel']} every {'row' if step == 1 else f'{step} rows'}, "
            f"{entry.get('grid_gaps', 0)} gaps on that grid")
    if entry.get("skipped"):
        text += f" ({', '.join(entry['skipped'])} check skipped: fewer than 5 pairs of neighbouring samples)"
    return text


def diagnostics_markdown(d: Diagnostics, heading: str = "## Residual diagnostics") -> str:
    """The markdown section: what the checks are, the table, the sentences (or that all is quiet)."""
    lines = [heading, "",
             "Checks on the residuals (measured - predicted) of every file and channel: the mean against its "
             "standard error (**bias**), the Ljung-Box test of their autocorrelation (**correlation**; the "
             "error-bar factor sqrt((1 + r1)/(1 - r1)) says how optimistic the error bars then are), the "
             f"residuals beyond {OUTLIER_SIGMAS:g} robust sigma (more in short files; **outliers**) and, on "
             f"traces, the misfit of the first samples against the rest (**start**). A check fires at "
             f"p < {ALPHA:g} (about 1 clean file-channel in 250 draws a false alarm); a check in parentheses "
             "fired but its remedy is in force.", ""]
    if d.entries:
        lines += [md_table(_HEADER, [_row(e) for e in d.entries]), ""]
    gappy = [e for e in d.entries if "grid_step" in e]
    if gappy:  # issue 38: what the checks of a channel with missing samples were computed on
        lines += ["Channels with missing samples are checked on their samples present (n), lags counted on "
                  "each channel's own grid: " + "; ".join(_grid_note(e) for e in gappy) + ".", ""]
    if d.warnings:
        lines += ["**Warnings**:", ""] + [f"- {w}" for w in d.warnings]
    else:
        lines.append("No check warns: the residuals look like white noise on every file and channel.")
    return "\n".join(lines) + "\n"
