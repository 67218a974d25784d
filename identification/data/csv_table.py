"""The table of a measurement file: its text read, its records and cells, and a column of
numbers (issue 17's reading rules; `csv_files` recognises the kinds of file).

Accepted layout: comma-separated, UTF-8 (a byte-order mark is allowed; UTF-16 with a
byte-order mark and, failing UTF-8, Latin-1 are read too), surrounding whitespace in
headers and cells, blank lines and lines starting with ``#`` anywhere, line ends LF, CRLF
or CR. Cells may be quoted (``"..."``), but a record fits on one line: a quoted cell that
runs over a line break is refused. The header is the first line that is neither blank
nor a comment. Every problem raises `DataError`, whose message names the file, the line
("row": the line number in the file, the first line is 1) and the column, and says what
was expected. Files are only ever read.

A cell of a measured column (`gaps.GAP_COLUMNS`) may be a missing sample (empty, NaN,
NA: `gaps.MISSING_CELLS`), read as NaN (issue 38); in any other column it is refused, with
the columns that may have gaps named. inf is refused everywhere.
"""

from __future__ import annotations

import csv
import dataclasses
import os
from pathlib import Path
from typing import Iterator

import numpy as np

from .gaps import GAP_COLUMNS, is_missing_cell


# --- errors ------------------------------------------------------------------------------

class DataError(ValueError):
    """A measurement file that cannot be used.

    Attributes:
      path: the file (as given).
      row: the line number in the file (1 = first line, usually the header), or None
        when the problem concerns the whole file.
      column: the column name, or None.
      reason: what is wrong and what was expected, without the location.

    ``str(error)`` is ``"<path>, row <row>, column '<column>': <reason>"`` with the
    parts that are None left out.
    """

    def __init__(self, path: str | os.PathLike, reason: str, *, row: int | None = None,
                 column: str | None = None):
        self.path = Path(path)
        self.row = row
        self.column = column
        self.reason = reason
        where = [str(path), *([f"row {row}"] if row is not None else []),
                 *([f"column {column!r}"] if column is not None else [])]
        super().__init__(", ".join(where) + ": " + reason)


# --- reading the table -------------------------------------------------------------------

@dataclasses.dataclass(frozen=True)
class Table:
    """A file's header and data rows (cells stripped), with the line number of each."""

    path: str
    header: list[str]
    header_line: int
    rows: list[list[str]]
    lines: list[int]


def _read_text(path: Path, shown: str) -> str:
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        raise DataError(shown, "file not found") from None
    except IsADirectoryError:
        raise DataError(shown, "is a directory, not a CSV file") from None
    except OSError as exc:
        raise DataError(shown, f"cannot read the file ({exc.strerror or exc})") from None
    except ValueError:  # a path the operating system cannot take (a NUL character)
        raise DataError(shown, "not a valid file name") from None
    if raw.startswith((b"\xff\xfe", b"\xfe\xff")):
        try:
            return raw.decode("utf-16")
        except UnicodeDecodeError as exc:
            raise DataError(shown, f"not valid UTF-16 text ({exc.reason})") from None
    if b"\x00" in raw:
        if _looks_like_utf16(raw):
            raise DataError(shown, "looks like UTF-16 text without a byte-order mark; save it as UTF-8 "
                                   "(or UTF-16 with a byte-order mark)")
        raise DataError(shown, "is a binary file, not CSV text (a spreadsheet workbook? "
                               "export it as comma-separated values)")
    try:
        return raw.decode("utf-8-sig")
    except UnicodeDecodeError:
        # Windows spreadsheet exports: Latin-1 decodes every byte; the numeric cells
        # that matter are ASCII anyway, and anything else fails as a non-number below.
        return raw.decode("latin-1")


def _looks_like_utf16(raw: bytes) -> bool:
    """Text saved as UTF-16 without a byte-order mark: ASCII characters leave a NUL in
    (nearly) every other byte."""
    half = len(raw) // 2
    return half >= 2 and max(raw[0::2].count(0), raw[1::2].count(0)) > 0.9 * half


def read_table(path: str | os.PathLike, kinds_sentence: str) -> Table:
    shown = str(path)
    text = _read_text(Path(path), shown)
    lines = text.replace("\r\n", "\n").replace("\r", "\n").split("\n")
    # Comments and blank lines become empty lines: they are skipped, but the line
    # numbers that messages give stay those of the file.
    kept = ["" if not line.strip() or line.strip().startswith("#") else line for line in lines]
    rows: list[list[str]] = []
    lines_of_rows: list[int] = []
    header: list[str] | None = None
    header_line = 0
    for cells, number in _records(kept, shown):
        cells = [c.strip() for c in cells]
        if not any(cells):  # a blank line, or a line of bare commas as spreadsheets export
            continue
        if header is None:
            header, header_line = cells, number
        else:
            rows.append(cells)
            lines_of_rows.append(number)
    if header is None:
        raise DataError(shown, "the file is empty (no header line and no data); " + kinds_sentence)
    if all(is_number(c) for c in header if c):
        raise DataError(shown, "no header: the first line holds numbers, not column names; "
                               "the file needs a header line naming its columns. " + kinds_sentence,
                        row=header_line)
    return Table(shown, header, header_line, rows, lines_of_rows)


def _records(lines: list[str], shown: str) -> Iterator[tuple[list[str], int]]:
    """The cells of each line, with its line number (1-based).

    One record per line: a quoted cell may not run over a line break. The csv module
    would join the following lines into it, so that an unmatched quote in an ignored
    text column would swallow the rest of the file without a word; it is refused.
    """
    reader = csv.reader(lines)
    last = 0
    while True:
        try:
            cells = next(reader)
        except StopIteration:
            return
        except csv.Error as exc:  # e.g. a cell over the csv module's field size limit
            raise DataError(shown, f"not readable as CSV ({exc})", row=last + 1) from None
        first, last = last + 1, reader.line_num
        if last > first:
            end = "the end of the file" if last >= len(lines) else f"line {last}"
            raise DataError(shown, f"a quoted cell opens on this line and runs on to {end} (an unmatched "
                                   "'\"'?); a record must fit on one line", row=first)
        yield cells, first


def is_number(cell: str) -> bool:
    try:
        float(cell)
    except ValueError:
        return False
    return True


# --- reading columns ---------------------------------------------------------------------

def check_row_lengths(table: Table) -> None:
    width = len(table.header)
    for cells, line in zip(table.rows, table.lines):
        if len(cells) < width:
            raise DataError(table.path, f"the row has {len(cells)} cells but the header names {width} "
                                        f"columns; the cell of this column is missing",
                            row=line, column=table.header[len(cells)] or None)
        if len(cells) > width and any(cells[width:]):
            raise DataError(table.path, f"the row has {len(cells)} cells but the header names only {width} "
                                        "columns (a decimal comma? use '.' for decimals)", row=line)


def number_column(table: Table, name: str, i: int) -> np.ndarray:
    """The column ``name`` (file units) as float64: every cell a finite number, or, in a
    measured column (`gaps.GAP_COLUMNS`), a missing sample (NaN)."""
    cells = [row[i] for row in table.rows]
    gaps_allowed = name in GAP_COLUMNS
    try:
        values = np.array(cells, dtype=np.float64)
    except ValueError:
        values = None
    if values is None:
        values = np.empty(len(cells))
        for k, cell in enumerate(cells):
            if gaps_allowed and is_missing_cell(cell):
                values[k] = np.nan
                continue
            try:
                values[k] = float(cell)
            except ValueError:
                got = "an empty cell" if cell == "" else repr(cell)
                raise DataError(table.path, f"expected a number, got {got}{_no_gap_here(name, cell)}",
                                row=table.lines[k], column=name) from None
    bad = np.flatnonzero(np.isinf(values) | (np.isnan(values) & (not gaps_allowed)))
    if bad.size:
        k = int(bad[0])
        raise DataError(table.path, f"expected a finite number, got {cells[k]!r}{_no_gap_here(name, cells[k])}",
                        row=table.lines[k], column=name)
    return values


def _no_gap_here(name: str, cell: str) -> str:
    """Why a missing sample is refused in this column (an input drives the model, MODEL.md
    sections 1 and 5: it cannot be driven through a hole); "" for another bad cell."""
    if name in GAP_COLUMNS or not is_missing_cell(cell):
        return ""
    return (f" (a gap: only the measured columns {', '.join(GAP_COLUMNS)} may have missing samples; "
            f"{name} is an input of the model, which cannot be driven through a hole)")

