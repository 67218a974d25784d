"""Loading and validation of the measurement files of MODEL.md section 5.

Three kinds of CSV file exist, recognised by their columns (extra columns are
ignored; column names carry their units):

* steady flow curve: ``speed_rpm, pressure_bar, eccentricity_mm, flow_lpm``, one row
  per operating point -> `SteadyCurve`;
* transient trace: inputs ``time_s, x_mm, fc_N, speed_rpm`` and at least one measured
  column of ``y_mm, p_bar, e_mm`` -> `Trace` with ``closed_loop=False``;
  An optional ``shaft_angle_deg`` (an encoder) is theta(t) (MODEL.md section 5);
* closed-loop trace: as a transient trace with ``yref_mm`` in place of ``x_mm`` ->
  `Trace` with ``closed_loop=True``. A file that holds both ``yref_mm`` and ``x_mm``
  is a closed-loop trace (``x_mm`` is then the logged controller output, which the
  model computes itself; it is listed in ``ignored_columns``).

Values are converted to SI on loading (mm -> m, bar -> Pa, L/min -> m^3/s,
rpm -> rad/s; MODEL.md section 5, "Units in files"). Measured channels stay keyed
by their file column names (``flow_lpm``, ``y_mm``, ``p_bar``, ``e_mm``), the keys
that noise levels and plots use; `CHANNEL_UNITS` converts them back to file units.

The reading rules (encodings, separators, comments, quoting) are `csv_table`'s; every
problem raises `DataError`, whose message names the file, the line ("row": the line
number in the file, the first line is 1) and the column, and says what was expected.

A measured column (``y_mm``, ``p_bar``, ``e_mm``, ``flow_lpm``) may have missing samples:
an empty cell, ``NaN`` or ``NA`` (issue 38, `gaps`): it is NaN in ``measured`` (``flow``),
and the fit and its checks use the samples present. A measured column without any sample
is treated as absent (``empty_channels``). The inputs may have no gap: the model cannot
be driven through a hole.
"""

from __future__ import annotations

import dataclasses
import difflib
import os
from pathlib import Path
from typing import Any, Iterable, Mapping

import numpy as np

from ieha_jax import RPM, PiecewiseLinearInputs

from .csv_table import DataError, Table, check_row_lengths, number_column, read_table
from .gaps import GAP_COLUMNS, count_present, has_gaps
from .measured_inputs import DEGREE, ENCODER_TOLERANCE_DEG, unwrap_shaft_angle

# --- columns and units (MODEL.md section 5) ----------------------------------------------

STEADY_COLUMNS: tuple[str, ...] = ("speed_rpm", "pressure_bar", "eccentricity_mm", "flow_lpm")
"""Columns of a steady flow curve."""
TRANSIENT_INPUT_COLUMNS: tuple[str, ...] = ("time_s", "x_mm", "fc_N", "speed_rpm")
"""Input columns of a transient (open-loop) trace."""
CLOSED_LOOP_INPUT_COLUMNS: tuple[str, ...] = ("time_s", "yref_mm", "fc_N", "speed_rpm")
"""Input columns of a closed-loop trace."""
TRACE_MEASURED_COLUMNS: tuple[str, ...] = ("y_mm", "p_bar", "e_mm")
"""Measured columns of a trace; a trace has at least one of them."""

CHANNELS: tuple[str, ...] = ("flow_lpm", "y_mm", "p_bar", "e_mm")
"""Every measured channel, by its file column name."""
CHANNEL_UNITS: dict[str, float] = {"flow_lpm": 1.0 / 60000.0, "y_mm": 1e-3, "p_bar": 1e5, "e_mm": 1e-3}
"""SI value of one file unit of each measured channel (SI = file value * CHANNEL_UNITS)."""
CHANNEL_UNIT_LABELS: dict[str, str] = {"flow_lpm": "L/min", "y_mm": "mm", "p_bar": "bar", "e_mm": "mm"}
"""The file unit of each measured channel, for messages and plot axes."""
CHANNEL_SI_UNIT_LABELS: dict[str, str] = {"flow_lpm": "m^3/s", "y_mm": "m", "p_bar": "Pa", "e_mm": "m"}
"""The SI unit of each measured channel as loaded."""
CHANNEL_SYMBOLS: dict[str, str] = {"flow_lpm": "Q", "y_mm": "Y", "p_bar": "P_v", "e_mm": "E"}
"""The MODEL.md symbol each measured channel observes."""

COLUMN_UNITS: dict[str, float] = {
    "time_s": 1.0,
    "x_mm": 1e-3,
    "yref_mm": 1e-3,
    "fc_N": 1.0,
    "speed_rpm": RPM,
    "pressure_bar": 1e5,
    "eccentricity_mm": 1e-3,
    "shaft_angle_deg": DEGREE,
    **CHANNEL_UNITS,
}
"""SI value of one file unit of every recognised column."""

KINDS: tuple[str, ...] = ("steady", "transient", "closed_loop")
"""The values of ``dataset.kind``."""

KIND_DESCRIPTIONS: dict[str, str] = {
    "steady": "a steady flow curve needs " + ", ".join(STEADY_COLUMNS),
    "transient": ("a transient trace needs " + ", ".join(TRANSIENT_INPUT_COLUMNS)
                  + " and at least one of " + ", ".join(TRACE_MEASURED_COLUMNS)),
    "closed_loop": ("a closed-loop trace needs " + ", ".join(CLOSED_LOOP_INPUT_COLUMNS)
                    + " and at least one of " + ", ".join(TRACE_MEASURED_COLUMNS)),
}
"""What each kind of file needs, in words (used in error messages)."""

_KIND_NAMES = {"steady": "steady flow curve", "transient": "transient trace",
               "closed_loop": "closed-loop trace"}
_KIND_INPUTS = {"steady": STEADY_COLUMNS, "transient": TRANSIENT_INPUT_COLUMNS,
                "closed_loop": CLOSED_LOOP_INPUT_COLUMNS}
_KNOWN_COLUMNS = frozenset(COLUMN_UNITS)

STEADY_SIGN_TOLERANCE = 0.05
"""A steady flow opposite in sign to the eccentricity is an error only where the line
pressure cannot drive it (see `load_dataset`) and only beyond this fraction of the
curve's largest |flow|: a true flow near zero (no speed, no eccentricity) is measured
with either sign because of noise."""


# --- datasets ----------------------------------------------------------------------------

def _frozen_array(values) -> np.ndarray:
    arr = np.array(values, dtype=np.float64)
    arr.flags.writeable = False
    return arr


@dataclasses.dataclass(frozen=True, eq=False)
class SteadyCurve:
    """A steady flow curve (MODEL.md section 5): one operating point per row, SI units.

    At each point the bench holds the line at ``pressure`` and the valve at X = E =
    ``eccentricity``; ``flow`` is the delivered flow Q averaged over whole revolutions.
    Arrays are read-only.
    """

    path: Path
    """The file it was read from."""
    speed: np.ndarray
    """Shaft speed omega [rad/s] (column ``speed_rpm``)."""
    pressure: np.ndarray
    """Line (load) pressure P_v [Pa] (column ``pressure_bar``)."""
    eccentricity: np.ndarray
    """Barrel eccentricity E = X [m] (column ``eccentricity_mm``)."""
    flow: np.ndarray
    """Measured delivered flow Q [m^3/s] (column ``flow_lpm``); NaN at a missing sample
    (a point whose flow was not logged; `gaps`)."""
    rows: np.ndarray
    """Line number in the file of each point (for messages)."""
    ignored_columns: tuple[str, ...] = ()
    """Columns of the file that this kind does not use."""
    empty_channels: tuple[str, ...] = ()
    """Measured columns without any sample; always empty for a steady curve, which is refused
    without a flow (kept for the interface `Trace` shares)."""

    @property
    def kind(self) -> str:
        """``"steady"``."""
        return "steady"

    @property
    def measured(self) -> dict[str, np.ndarray]:
        """The measured channel {``"flow_lpm"``: flow [m^3/s]}, like `Trace.measured`."""
        return {"flow_lpm": self.flow}

    @property
    def n_samples(self) -> int:
        """Number of operating points."""
        return int(self.flow.shape[0])


@dataclasses.dataclass(frozen=True, eq=False)
class Trace:
    """A transient or closed-loop trace (MODEL.md section 5), SI units, read-only arrays.

    The simulation of a trace starts at rest at its first sample ``t[0]`` (which need
    not be 0; MODEL.md section 5) and reports the state at every sample time.
    """

    path: Path
    """The file it was read from."""
    t: np.ndarray
    """Sample times [s], strictly increasing (column ``time_s``)."""
    X: np.ndarray | None
    """Spool position X [m] (column ``x_mm``); None for a closed-loop trace."""
    Y_ref: np.ndarray | None
    """Position reference Y_ref [m] (column ``yref_mm``); None for a transient trace."""
    F_c: np.ndarray
    """External force on the payload F_c [N] (column ``fc_N``)."""
    omega: np.ndarray
    """Shaft speed omega [rad/s] (column ``speed_rpm``)."""
    measured: dict[str, np.ndarray]
    """Measured channels present in the file, {column name: SI values}: ``y_mm`` -> Y [m],
    ``p_bar`` -> P_v [Pa], ``e_mm`` -> E [m]; NaN at a missing sample (a channel logged at
    a lower rate, or a dropped sample; `gaps`). May be empty only when loaded with
    ``require_measured=False``."""
    closed_loop: bool
    """True for a closed-loop trace (Y_ref given, X from the PI law)."""
    rows: np.ndarray
    """Line number in the file of each sample (for messages)."""
    ignored_columns: tuple[str, ...] = ()
    """Columns of the file that this kind does not use."""
    theta: np.ndarray | None = None
    """Shaft angle theta [rad] from an encoder (column ``shaft_angle_deg``, unwrapped;
    MODEL.md section 5), or None: theta is then the integral of omega from 0."""
    empty_channels: tuple[str, ...] = ()
    """Measured columns of the file without any sample (every cell missing): treated as
    absent, so not in ``measured`` (`gap_notes` says so)."""

    @property
    def kind(self) -> str:
        """``"closed_loop"`` or ``"transient"``."""
        return "closed_loop" if self.closed_loop else "transient"

    @property
    def n_samples(self) -> int:
        """Number of samples."""
        return int(self.t.shape[0])

    def inputs(self) -> PiecewiseLinearInputs:
        """The input columns as piecewise linear inputs (MODEL.md section 1) for `simulate`.

        Arrays become JAX arrays of the default float type (float64 when
        ``jax_enable_x64`` is on, as in the ``ieha`` command).
        """
        # numpy in, JAX arrays out: the constructors then run no JAX operation (each would
        # compile a small program on first use; `ieha_jax.inputs._broadcast_samples`).
        t = np.asarray(self.t)
        if self.closed_loop:
            u = PiecewiseLinearInputs.closed_loop(t, np.asarray(self.Y_ref), np.asarray(self.F_c),
                                                  np.asarray(self.omega))
        else:
            u = PiecewiseLinearInputs.open_loop(t, np.asarray(self.X), np.asarray(self.F_c), np.asarray(self.omega))
        return u if self.theta is None else u.with_measured_angle(np.asarray(self.theta))


Dataset = SteadyCurve | Trace


def gap_notes(dataset: Dataset) -> list[str]:
    """Sentences on the file's missing samples: each measured column without any sample
    (treated as absent), and each channel with gaps with the count of its samples present
    (the fit and its checks use those; issue 38). Empty for a file without gaps."""
    name = Path(dataset.path).name
    notes = [f"{name}: column {c} has no sample (every cell empty or NaN); it is treated as absent"
             for c in dataset.empty_channels]
    for c, v in dataset.measured.items():
        if has_gaps(v):
            notes.append(f"{name}: {c} has {count_present(v)} of {dataset.n_samples} samples (the other cells are "
                         "missing samples); the fit uses the samples present")
    return notes


def _kinds_sentence() -> str:
    return "; ".join(KIND_DESCRIPTIONS.values()) + " (MODEL.md section 5)"


# --- recognising the kind ----------------------------------------------------------------

def _classify(table: Table, *, require_measured: bool) -> tuple[str, dict[str, int]]:
    """The kind of the file and the index of each column it uses."""
    index: dict[str, int] = {}
    for i, name in enumerate(table.header):
        if name in _KNOWN_COLUMNS:
            if name in index:
                raise DataError(table.path, f"the column appears twice (positions {index[name] + 1} and "
                                            f"{i + 1}); which one holds the data is ambiguous",
                                row=table.header_line, column=name)
            index[name] = i
    present = set(index)
    has_measured = any(c in present for c in TRACE_MEASURED_COLUMNS)

    def complete(kind):
        return set(_KIND_INPUTS[kind]) <= present

    steady = complete("steady")
    trace_kind = "closed_loop" if complete("closed_loop") else ("transient" if complete("transient") else None)
    if steady and trace_kind:
        raise DataError(table.path, f"the columns fit both a steady flow curve and a {_KIND_NAMES[trace_kind]}; "
                                    "put each experiment in its own file", row=table.header_line)
    if steady:
        kind = "steady"
    elif trace_kind:
        if not has_measured and require_measured:
            raise DataError(
                table.path,
                f"a {_KIND_NAMES[trace_kind]} needs at least one measured column of "
                f"{', '.join(TRACE_MEASURED_COLUMNS)}; this file has only the inputs "
                f"{', '.join(_KIND_INPUTS[trace_kind])}",
                row=table.header_line, column=TRACE_MEASURED_COLUMNS[0])
        kind = trace_kind
    else:
        raise _no_kind_error(table, present)
    used = set(_KIND_INPUTS[kind]) | ({"flow_lpm"} if kind == "steady"
                                      else {*TRACE_MEASURED_COLUMNS, "shaft_angle_deg"})
    return kind, {name: i for name, i in index.items() if name in used}


def _no_kind_error(table: Table, present: set[str]) -> DataError:
    def score(kind):
        return (len(set(_KIND_INPUTS[kind]) & present), kind != "steady")

    closest = max(("transient", "closed_loop", "steady"), key=score)
    missing = [c for c in _KIND_INPUTS[closest] if c not in present]
    shown = ", ".join(c for c in table.header if c) or "(none)"
    reason = (f"the columns ({shown}) match no kind of file: {_kinds_sentence()}. "
              f"Closest: a {_KIND_NAMES[closest]}, missing {', '.join(missing)}")
    hints = []
    for name in missing:
        near = difflib.get_close_matches(name, [c for c in table.header if c], n=1, cutoff=0.6)
        if near:
            hints.append(f"{near[0]!r} for {name!r}?")
    if hints:
        reason += " (" + " ".join(hints) + " names are exact and carry their unit)"
    if len(table.header) == 1 and any(sep in table.header[0] for sep in ";\t|"):
        reason += "; the header looks separated by ';', tab or '|': columns must be separated by commas"
    return DataError(table.path, reason, row=table.header_line, column=missing[0])


def _fmt(value: float) -> str:
    return f"{value:.6g}"


# --- loading -----------------------------------------------------------------------------

def load_dataset(path: str | os.PathLike, *, require_measured: bool = True) -> Dataset:
    """Read and validate one measurement file of MODEL.md section 5.

    Args:
      path: a CSV file of one of the three kinds (recognised by its columns).
      require_measured: a trace must hold at least one measured column (``y_mm``,
        ``p_bar``, ``e_mm``); False accepts a trace of inputs only (``ieha simulate``).

    Returns:
      A `SteadyCurve` or a `Trace`, in SI units.

    Raises:
      DataError: the file cannot be read or is not a valid file of any kind. Checked:
        readable text, a header, the columns of a kind, no duplicated column, rows as
        wide as the header, numbers in every used cell (a measured column may have
        missing samples, `csv_table.number_column`), no inf, at least 2 data rows, a
        sample in a steady curve's flow and in at least one measured column of a trace,
        time strictly increasing, no negative speed, an encoder angle that unwraps
        (`measured_inputs.unwrap_shaft_angle`); in a steady curve, no flow
        opposite in sign to the eccentricity where the line pressure cannot drive the
        flow backwards (pressure * eccentricity <= 0: the leakage -K_leak P_v then adds
        to the delivery, MODEL.md section 3), beyond `STEADY_SIGN_TOLERANCE` of the
        curve's largest |flow|.

    Example:
      >>> data = load_dataset("data/valve_step.csv")          # doctest: +SKIP
      >>> data.kind, data.measured["y_mm"][:3]                # SI: metres  # doctest: +SKIP
    """
    table = read_table(path, _kinds_sentence())
    kind, index = _classify(table, require_measured=require_measured)
    check_row_lengths(table)
    name = _KIND_NAMES[kind]
    n = len(table.rows)
    if n < 2:
        raise DataError(table.path, f"a {name} needs at least 2 data rows, the file has {n}",
                        row=table.lines[-1] if table.lines else table.header_line)
    cols = {c: number_column(table, c, i) for c, i in sorted(index.items(), key=lambda kv: kv[1])}
    rows = np.array(table.lines, dtype=np.int64)
    rows.flags.writeable = False
    ignored = tuple(c for c in table.header if c and c not in index)

    speed = cols["speed_rpm"]
    if np.any(speed < 0):
        k = int(np.flatnonzero(speed < 0)[0])
        raise DataError(table.path, f"the shaft speed must be >= 0 rpm, got {_fmt(speed[k])}",
                        row=table.lines[k], column="speed_rpm")

    if kind == "steady":
        if not count_present(cols["flow_lpm"]):
            raise DataError(table.path, "the column has no sample (every cell is empty or NaN): a steady flow "
                                        "curve measures nothing without its flow", row=table.header_line,
                            column="flow_lpm")
        _check_steady_signs(table, cols)
        return SteadyCurve(
            path=Path(path),
            speed=_frozen_array(speed * COLUMN_UNITS["speed_rpm"]),
            pressure=_frozen_array(cols["pressure_bar"] * COLUMN_UNITS["pressure_bar"]),
            eccentricity=_frozen_array(cols["eccentricity_mm"] * COLUMN_UNITS["eccentricity_mm"]),
            flow=_frozen_array(cols["flow_lpm"] * COLUMN_UNITS["flow_lpm"]),
            rows=rows, ignored_columns=ignored)

    t = cols["time_s"]
    if np.any(np.diff(t) <= 0):
        k = int(np.flatnonzero(np.diff(t) <= 0)[0]) + 1
        raise DataError(table.path, f"time must be strictly increasing: {float(t[k])!r} s is not after "
                                    f"the previous sample's {float(t[k - 1])!r} s (line {table.lines[k - 1]})",
                        row=table.lines[k], column="time_s")
    _check_time_gaps(table, t)
    closed = kind == "closed_loop"
    # A measured column without any sample is absent (issue 38): no residual, no noise level.
    empty = tuple(c for c in TRACE_MEASURED_COLUMNS if c in cols and not count_present(cols[c]))
    measured = {c: _frozen_array(cols[c] * CHANNEL_UNITS[c]) for c in TRACE_MEASURED_COLUMNS
                if c in cols and c not in empty}
    if empty and not measured and require_measured:
        raise DataError(table.path, f"no measured column has a sample ({', '.join(empty)}: every cell is empty or "
                                    f"NaN); a {name} needs samples of at least one of "
                                    f"{', '.join(TRACE_MEASURED_COLUMNS)}", row=table.header_line, column=empty[0])
    theta = None
    if "shaft_angle_deg" in cols:
        theta, k = unwrap_shaft_angle(t, cols["shaft_angle_deg"], speed * COLUMN_UNITS["speed_rpm"])
        if k is not None:
            raise DataError(table.path, f"the encoder's step from the previous sample is more than "
                            f"{ENCODER_TOLERANCE_DEG:g} deg (modulo 360) from speed_rpm's; the angle cannot be "
                            "unwrapped (sampled too slowly, or a wrong column)",
                            row=table.lines[k], column="shaft_angle_deg")
    return Trace(
        path=Path(path),
        t=_frozen_array(t),
        X=None if closed else _frozen_array(cols["x_mm"] * COLUMN_UNITS["x_mm"]),
        Y_ref=_frozen_array(cols["yref_mm"] * COLUMN_UNITS["yref_mm"]) if closed else None,
        F_c=_frozen_array(cols["fc_N"]),
        omega=_frozen_array(speed * COLUMN_UNITS["speed_rpm"]),
        measured=measured, closed_loop=closed, rows=rows, ignored_columns=ignored,
        theta=None if theta is None else _frozen_array(theta), empty_channels=empty)


TIME_GAP_FACTOR = 50.0
"""A trace whose longest sample interval exceeds this many times its median one is refused:
the simulation takes as many steps in every interval as the longest one needs (a fixed
number of sub-steps per sample, `ieha_jax.substeps_for`), so a 1 s pause in a 10 kHz
recording (tests/data/odd/short_step_time_gap.csv) made a 40-row fit take over 40 minutes."""


def _check_time_gaps(table, t: np.ndarray) -> None:
    dt = np.diff(t)
    if dt.size < 2:
        return
    median = float(np.median(dt))
    k = int(np.argmax(dt))
    if dt[k] > TIME_GAP_FACTOR * median:
        raise DataError(table.path, f"a gap in time: {float(dt[k]):.6g} s between {float(t[k])!r} s (line "
                                    f"{table.lines[k]}) and {float(t[k + 1])!r} s, {dt[k] / median:.0f} times the "
                                    f"median sample interval {median:.3g} s (more than {TIME_GAP_FACTOR:g}x); the "
                                    "simulation would step every interval as finely as the longest: split the file "
                                    "at the gap into two traces", row=table.lines[k + 1], column="time_s")


def _check_steady_signs(table: Table, cols: Mapping[str, np.ndarray]) -> None:
    """Flow opposite to E where nothing in MODEL.md's steady flow can reverse it.

    Q = 2 N_p S_p n E eta_fill - K_leak P_v: the delivery has the sign of E (n >= 0,
    eta_fill >= 0), and the leakage can only reverse it when P_v has the sign of E.
    """
    flow, ecc, pressure = cols["flow_lpm"], cols["eccentricity_mm"], cols["pressure_bar"]
    scale = float(np.nanmax(np.abs(flow)))  # a missing flow (NaN) is compared as False below
    impossible = (flow * ecc < 0) & (pressure * ecc <= 0) & (np.abs(flow) > STEADY_SIGN_TOLERANCE * scale)
    bad = np.flatnonzero(impossible)
    if bad.size:
        k = int(bad[0])
        direction = "negative" if flow[k] < 0 else "positive"
        raise DataError(
            table.path,
            f"a {direction} flow ({_fmt(flow[k])} L/min) with eccentricity {_fmt(ecc[k])} mm at "
            f"{_fmt(pressure[k])} bar: the pump delivers flow in the direction of E, and at this "
            "pressure the leakage cannot reverse it (MODEL.md section 3); check the sign of "
            "flow_lpm or eccentricity_mm",
            row=table.lines[k], column="flow_lpm")


def load_trace(path: str | os.PathLike, *, require_measured: bool = True) -> Trace:
    """`load_dataset` for a transient or closed-loop trace; a steady curve is a `DataError`."""
    data = load_dataset(path, require_measured=require_measured)
    if not isinstance(data, Trace):
        raise DataError(path, "this is a steady flow curve (" + ", ".join(STEADY_COLUMNS) + "); a "
                              "transient or closed-loop trace with time_s is needed here. "
                              + KIND_DESCRIPTIONS["transient"] + "; " + KIND_DESCRIPTIONS["closed_loop"])
    return data


def load_datasets(paths: Iterable[str | os.PathLike], *, require_measured: bool = True) -> list[Dataset]:
    """`load_dataset` for each path, in order; the same file given twice is a `DataError`
    (it would count its data twice in a joint fit)."""
    out: list[Dataset] = []
    seen: dict[Any, str] = {}
    for path in paths:
        try:
            key = os.path.realpath(path)
        except (OSError, ValueError):
            key = str(path)
        if key in seen:
            raise DataError(path, f"the same file is given twice (also as {seen[key]})")
        seen[key] = str(path)
        out.append(load_dataset(path, require_measured=require_measured))
    return out


__all__ = [
    "CHANNELS", "CHANNEL_SI_UNIT_LABELS", "CHANNEL_SYMBOLS", "CHANNEL_UNITS", "CHANNEL_UNIT_LABELS",
    "CLOSED_LOOP_INPUT_COLUMNS", "COLUMN_UNITS", "DataError", "Dataset", "KINDS", "KIND_DESCRIPTIONS",
    "GAP_COLUMNS", "STEADY_COLUMNS", "STEADY_SIGN_TOLERANCE", "SteadyCurve", "TRACE_MEASURED_COLUMNS",
    "TRANSIENT_INPUT_COLUMNS", "Trace", "gap_notes", "load_dataset", "load_datasets", "load_trace",
]
