"""Property-based tests of the CSV reader (`identification.data`, issue 17).

Every input ends one of two ways: it loads, and the arrays equal the numbers written
(times the unit of MODEL.md section 5), or it is refused with a `DataError` that names
the file, and the line and column where the defect has one. No other exception.

Files are built from random columns, cells, number formats, whitespace, comments,
blank lines, line endings and encodings, the measured columns with random missing
samples (issue 38: empty, NaN, NA; they load as NaN); one defect at a time is then put in (a text
cell, a short or long row, a repeated or reversed time, a gap in an input, ...) so that the expected
line and column are known. Arbitrary tables and bytes check the "no other exception"
half alone. ``HYPOTHESIS_PROFILE=slow`` runs many more examples (tests/conftest.py).
"""

from __future__ import annotations

import dataclasses
import itertools
import math
from pathlib import Path

import numpy as np
import pytest

hypothesis = pytest.importorskip("hypothesis")
from hypothesis import given  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from identification.data.csv_files import (CLOSED_LOOP_INPUT_COLUMNS, COLUMN_UNITS, GAP_COLUMNS, KINDS,
                                           STEADY_COLUMNS, TRACE_MEASURED_COLUMNS, TRANSIENT_INPUT_COLUMNS,
                                           DataError, SteadyCurve, Trace, load_dataset, load_datasets)

_names = itertools.count()


@pytest.fixture(scope="module")
def folder(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("properties")


def write_file(folder: Path, payload: bytes, suffix: str = ".csv") -> Path:
    path = folder / f"f{next(_names)}{suffix}"
    path.write_bytes(payload)
    return path


# --- a valid file, as cells --------------------------------------------------------------

@dataclasses.dataclass
class Sheet:
    """A table as the texts of its cells (quoted where they need it), and what it should load as."""

    kind: str
    header: list[str]
    rows: list[list[str]]
    ignored: tuple[str, ...]

    def copy(self) -> "Sheet":
        return Sheet(self.kind, list(self.header), [list(r) for r in self.rows], self.ignored)

    def index(self, name: str) -> int:
        return self.header.index(name)


NUMBER_FORMATS = (repr, "{:.4f}".format, "{:.6e}".format, "{:g}".format, "{:+.3f}".format)
EXTRA_NAME = st.text(alphabet="abcdefghijklmnopqrstuvwxyzNTé°µ_", min_size=1, max_size=8).filter(
    lambda n: n not in COLUMN_UNITS)
EXTRA_CELL = st.text(alphabet="abcxyz0123456789.-_é°µ,", min_size=1, max_size=8)


def quoted(cell: str) -> str:
    return f'"{cell}"' if "," in cell else cell


@st.composite
def numbers(draw, low: float, high: float, n: int) -> list[str]:
    return [draw(st.sampled_from(NUMBER_FORMATS))(draw(st.floats(low, high))) for _ in range(n)]


MISSING = ("", "NaN", "nan", "NA", "na")
"""Missing samples of a measured column (issue 38), as a file may write them."""


@st.composite
def with_gaps(draw, cells: list[str]) -> list[str]:
    """A measured column's cells with some missing samples (none, or all but one at most)."""
    if not draw(st.booleans()):
        return cells
    keep = draw(st.integers(0, len(cells) - 1))
    gaps = draw(st.lists(st.integers(0, len(cells) - 1), max_size=len(cells)))
    return [draw(st.sampled_from(MISSING)) if k in gaps and k != keep else c for k, c in enumerate(cells)]


@st.composite
def sheets(draw) -> Sheet:
    kind = draw(st.sampled_from(("steady", "transient", "closed_loop", "closed_loop_with_x")))
    n = draw(st.integers(2, 8))
    cols: dict[str, list[str]] = {}
    if kind == "steady":
        sign = draw(st.sampled_from((1.0, -1.0)))  # flow in the direction of E (MODEL.md section 3)
        cols["speed_rpm"] = draw(numbers(0.0, 6000.0, n))
        cols["pressure_bar"] = draw(numbers(-50.0, 300.0, n))
        cols["eccentricity_mm"] = [repr(sign * draw(st.floats(1e-3, 1.0))) for _ in range(n)]
        cols["flow_lpm"] = draw(with_gaps([repr(sign * draw(st.floats(0.0, 100.0))) for _ in range(n)]))
    else:
        t = [draw(st.floats(-100.0, 100.0))]
        # Irregular steps from 20 us to 10 s, each within 5x of the trace's own interval: a
        # longer pause is refused as a gap in time (`csv_files.TIME_GAP_FACTOR`, tests/data/test_gaps.py).
        base = draw(st.floats(1e-4, 2.0))
        for _ in range(n - 1):
            t.append(t[-1] + base * draw(st.floats(0.2, 5.0)))
        cols["time_s"] = [repr(v) for v in t]
        command = "x_mm" if kind == "transient" else "yref_mm"
        cols[command] = draw(numbers(-5.0, 5.0, n))
        cols["fc_N"] = draw(numbers(-1e4, 1e4, n))
        cols["speed_rpm"] = draw(numbers(0.0, 6000.0, n))
        measured = draw(st.lists(st.sampled_from(TRACE_MEASURED_COLUMNS), min_size=1, max_size=3, unique=True))
        for name in measured:
            cols[name] = draw(with_gaps(draw(numbers(-1e3, 1e3, n))))
        if kind == "closed_loop_with_x":  # the logged controller output: read, not used
            cols["x_mm"] = draw(numbers(-1.0, 1.0, n))
    used = list(cols)
    extras = draw(st.lists(EXTRA_NAME, max_size=2))
    extra_cols = [(name, [quoted(draw(EXTRA_CELL)) for _ in range(n)]) for name in extras]
    order = draw(st.permutations(used + [f"\0extra{i}" for i in range(len(extras))]))
    header, columns = [], []
    for key in order:
        if key.startswith("\0extra"):
            name, cells = extra_cols[int(key[len("\0extra"):])]
        else:
            name, cells = key, cols[key]
        header.append(name)
        columns.append(cells)
    ignored = tuple(h for h in header if h not in used or (h == "x_mm" and kind == "closed_loop_with_x"))
    expected_kind = "closed_loop" if kind == "closed_loop_with_x" else kind
    return Sheet(expected_kind, header, [list(r) for r in zip(*columns)], ignored)


# --- the layout: whitespace, comments, blank lines, line ends, encoding ---------------------

@dataclasses.dataclass(frozen=True)
class Layout:
    ending: str
    final_ending: bool
    encoding: str
    fillers: tuple[tuple[str, ...], ...]
    """The blank and comment lines before each record (and, the last entry, after the last)."""
    pads: tuple[tuple[str, str], ...]
    """Whitespace around unquoted cells, drawn from in turn."""


FILLER = st.sampled_from(("", "   ", "\t", "# a comment", "  # indented, with commas", ",,,", " , ,"))
PAD = st.sampled_from(("", " ", "  ", "\t"))


@st.composite
def layouts(draw) -> Layout:
    return Layout(
        ending=draw(st.sampled_from(("\n", "\r\n", "\r"))),
        final_ending=draw(st.booleans()),
        encoding=draw(st.sampled_from(("utf-8", "utf-8-sig", "utf-16", "latin-1"))),
        fillers=tuple(tuple(draw(st.lists(FILLER, max_size=2))) for _ in range(12)),
        pads=tuple(draw(st.lists(st.tuples(PAD, PAD), min_size=1, max_size=5))))


def render(sheet: Sheet, layout: Layout) -> tuple[bytes, int, list[int]]:
    """The file's bytes, the header's line number and each data row's line number."""
    lines: list[str] = []
    numbers_of_records: list[int] = []
    pads = itertools.cycle(layout.pads)
    for i, record in enumerate([sheet.header] + sheet.rows):
        lines.extend(layout.fillers[min(i, len(layout.fillers) - 2)])
        cells = []
        for cell in record:
            left, right = next(pads)
            cells.append(cell if cell.startswith('"') else left + cell + right)  # no space before a quote
        lines.append(",".join(cells))
        numbers_of_records.append(len(lines))
    lines.extend(layout.fillers[-1])
    text = layout.ending.join(lines) + (layout.ending if layout.final_ending else "")
    return text.encode(layout.encoding), numbers_of_records[0], numbers_of_records[1:]


# --- checks ------------------------------------------------------------------------------

def check_loaded(data, sheet: Sheet, path: Path, data_lines: list[int]) -> None:
    """The dataset holds exactly the numbers of the cells, in SI."""
    assert data.kind == sheet.kind
    assert data.path == path
    assert data.ignored_columns == sheet.ignored
    np.testing.assert_array_equal(data.rows, data_lines)

    def column(name):
        cells = [r[sheet.index(name)] for r in sheet.rows]
        return np.array([math.nan if c in MISSING else float(c) for c in cells]) * COLUMN_UNITS[name]

    if isinstance(data, SteadyCurve):
        got = {"speed_rpm": data.speed, "pressure_bar": data.pressure, "eccentricity_mm": data.eccentricity,
               "flow_lpm": data.flow}
    else:
        assert isinstance(data, Trace) and data.closed_loop == (sheet.kind == "closed_loop")
        got = {"time_s": data.t, "fc_N": data.F_c, "speed_rpm": data.omega,
               ("yref_mm" if data.closed_loop else "x_mm"): data.Y_ref if data.closed_loop else data.X}
        assert list(data.measured) == [c for c in TRACE_MEASURED_COLUMNS if c in sheet.header]
        got.update(data.measured)
    for name, values in got.items():
        np.testing.assert_array_equal(values, column(name), err_msg=name)
        assert not values.flags.writeable


def refusal(path: Path, **kwargs) -> DataError:
    """The `DataError` of a file that must be refused; it names the file."""
    with pytest.raises(DataError) as info:
        load_dataset(path, **kwargs)
    err = info.value
    assert err.path == Path(path) and str(err).startswith(str(path))
    if err.row is not None:
        assert f"row {err.row}" in str(err)
    if err.column is not None:
        assert f"column {err.column!r}" in str(err)
    return err


def load_or_refusal(path: Path, **kwargs):
    """A dataset, or the `DataError` (naming the file) that refused it; any other exception fails."""
    try:
        data = load_dataset(path, **kwargs)
    except DataError as err:
        assert err.path == Path(path) and str(err).startswith(str(path))
        assert err.row is None or err.row >= 1
        return err
    assert data.kind in KINDS and data.n_samples >= 2
    assert np.all(np.diff(data.rows) > 0)
    arrays = [data.speed, data.pressure, data.eccentricity, data.flow] if isinstance(data, SteadyCurve) else [
        data.t, data.F_c, data.omega, data.X if data.X is not None else data.Y_ref, *data.measured.values()]
    measured = [data.flow] if isinstance(data, SteadyCurve) else list(data.measured.values())
    for values in arrays:
        assert values.shape == (data.n_samples,)
        # a measured channel may miss samples (NaN), never all of them; an input none
        assert (np.all(~np.isinf(values)) and np.any(np.isfinite(values)) if any(values is m for m in measured)
                else np.all(np.isfinite(values)))
    if isinstance(data, Trace):
        assert np.all(np.diff(data.t) > 0)
    return data


# --- properties --------------------------------------------------------------------------

@given(sheet=sheets(), layout=layouts())
def test_a_valid_file_loads_the_numbers_written(folder, sheet, layout):
    payload, _, data_lines = render(sheet, layout)
    path = write_file(folder, payload)
    check_loaded(load_dataset(path), sheet, path, data_lines)


BAD_CELLS = ("abc", "n/a", "", "nan", "NaN", "inf", "-inf", "1e999", '"1,5"', "0x1F", "1.2.3", "--1", "1 2", "é")


@st.composite
def defects(draw):
    """A valid sheet with one defect, and the (line, column) the refusal must name
    (the line as an index: "header", or a data row's index)."""
    sheet = draw(sheets())
    bad = sheet.copy()
    n = len(sheet.rows)
    used = [h for h in sheet.header if h in COLUMN_UNITS and not (h == "x_mm" and sheet.kind == "closed_loop")]
    choices = ["text", "short", "long", "negative_speed", "duplicate", "missing", "one_row", "gap_in_input"]
    if sheet.kind != "steady":
        choices += ["time_not_after", "no_measured"]
    else:
        choices += ["impossible_flow"]
    defect = draw(st.sampled_from(choices))
    k = draw(st.integers(0, n - 1))
    if defect == "text":
        name = draw(st.sampled_from(used))
        cells = BAD_CELLS if name not in GAP_COLUMNS else tuple(c for c in BAD_CELLS if c.lower() not in MISSING)
        bad.rows[k][bad.index(name)] = draw(st.sampled_from(cells))
        return bad, k, name
    if defect == "gap_in_input":  # issue 38: an input cannot be driven through a hole
        name = draw(st.sampled_from([h for h in used if h not in GAP_COLUMNS]))
        bad.rows[k][bad.index(name)] = draw(st.sampled_from(MISSING))
        return bad, k, name
    if defect == "short":
        keep = draw(st.integers(1, len(bad.header) - 1))
        bad.rows[k] = bad.rows[k][:keep]
        return bad, k, bad.header[keep]
    if defect == "long":
        bad.rows[k] = bad.rows[k] + draw(st.lists(st.sampled_from(("7", "x", "0.5")), min_size=1, max_size=2))
        return bad, k, None
    if defect == "negative_speed":
        bad.rows[k][bad.index("speed_rpm")] = draw(st.sampled_from(("-1", "-0.5", "-3000", "-1e-9")))
        return bad, k, "speed_rpm"
    if defect == "duplicate":
        name = draw(st.sampled_from(used))
        bad.header.append(name)
        for row in bad.rows:
            row.append(row[bad.index(name)])
        return bad, "header", name
    if defect == "missing":
        inputs = STEADY_COLUMNS if sheet.kind == "steady" else (
            CLOSED_LOOP_INPUT_COLUMNS if sheet.kind == "closed_loop" else TRANSIENT_INPUT_COLUMNS)
        removable = [c for c in inputs if not (c == "yref_mm" and "x_mm" in bad.header)]
        remove_columns(bad, [draw(st.sampled_from(removable))])
        return bad, "header", ...
    if defect == "one_row":
        bad.rows = bad.rows[:1]
        return bad, 0, None
    if defect == "time_not_after":
        k = max(k, 1)
        j = bad.index("time_s")
        earlier = float(bad.rows[k - 1][j]) - draw(st.one_of(st.just(0.0), st.floats(0.0, 10.0)))
        bad.rows[k][j] = repr(earlier)
        return bad, k, "time_s"
    if defect == "no_measured":
        remove_columns(bad, [c for c in TRACE_MEASURED_COLUMNS if c in bad.header])
        return bad, "header", "y_mm"
    # impossible_flow: against E where the pressure cannot reverse it (MODEL.md section 3)
    row = bad.rows[k]
    row[bad.index("eccentricity_mm")], row[bad.index("pressure_bar")], row[bad.index("flow_lpm")] = "0.5", "0", "-50"
    return bad, k, "flow_lpm"


def remove_columns(sheet: Sheet, names) -> None:
    for name in names:
        j = sheet.index(name)
        del sheet.header[j]
        for row in sheet.rows:
            del row[j]


@given(case=defects(), layout=layouts())
def test_one_defect_is_refused_at_its_line_and_column(folder, case, layout):
    sheet, line, column = case
    payload, header_line, data_lines = render(sheet, layout)
    path = write_file(folder, payload)
    err = refusal(path)
    assert err.row == (header_line if line == "header" else data_lines[line]), str(err)
    if column is ...:  # a missing column: the refusal names one the file lacks
        assert err.column in COLUMN_UNITS and err.column not in sheet.header, str(err)
    else:
        assert err.column == column, str(err)


ODD_TEXT = st.sampled_from(("", " ", '"', '""', '"a,b"', "#", "nan", "inf", "1,5", ";", "\t", "\ufeff", "\x00",
                            "1e999", "-0", "é", "\r", "\n", "\u2028"))
CELL = st.one_of(st.floats(allow_nan=True, allow_infinity=True).map(repr), st.integers(-10, 10).map(str),
                 ODD_TEXT, st.text(max_size=6))
HEADER_CELL = st.one_of(st.sampled_from(sorted(COLUMN_UNITS)), ODD_TEXT, st.text(max_size=8))


@st.composite
def tables(draw) -> tuple[bytes, list[str]]:
    """Arbitrary tables: known and random column names, ragged rows of odd cells, random
    separators, line ends and encodings."""
    header = draw(st.lists(HEADER_CELL, max_size=10))
    rows = draw(st.lists(st.lists(CELL, max_size=len(header) + 2), max_size=8))
    sep = draw(st.sampled_from((",", ",", ";", "\t", ", ")))
    ending = draw(st.sampled_from(("\n", "\r\n", "\r")))
    text = ending.join(sep.join(r) for r in [header] + rows)
    encoding = draw(st.sampled_from(("utf-8", "utf-8-sig", "utf-16", "utf-16-le", "latin-1", "cp1252")))
    try:
        return text.encode(encoding), header
    except UnicodeEncodeError:
        return text.encode("utf-8"), header


@given(table=tables(), require_measured=st.booleans())
def test_any_table_loads_or_is_refused_with_a_data_error(folder, table, require_measured):
    payload, _ = table
    load_or_refusal(write_file(folder, payload), require_measured=require_measured)


@given(payload=st.one_of(st.binary(max_size=300),
                         st.binary(max_size=200).map(lambda b: b"time_s,x_mm,fc_N,speed_rpm,y_mm\n" + b)))
def test_any_bytes_load_or_are_refused_with_a_data_error(folder, payload):
    load_or_refusal(write_file(folder, payload))


@given(sheet=sheets(), layout=layouts(), repeat=st.booleans())
def test_load_datasets_keeps_the_order_and_refuses_a_file_given_twice(folder, sheet, layout, repeat):
    payload, _, data_lines = render(sheet, layout)
    first, second = write_file(folder, payload), write_file(folder, payload)
    paths = [first, second] + ([folder / ".." / folder.name / first.name] if repeat else [])
    if repeat:
        with pytest.raises(DataError) as info:
            load_datasets(paths)
        assert str(info.value).startswith(str(paths[-1])) and str(first) in str(info.value)
    else:
        loaded = load_datasets(paths)
        assert [d.path for d in loaded] == paths
        check_loaded(loaded[1], sheet, second, data_lines)
