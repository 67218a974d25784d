"""Loading and validation of the CSV files of MODEL.md section 5 (`identification.data`)."""

from __future__ import annotations

import math
import os
import stat

import numpy as np
import pytest

from identification.data.csv_files import (CHANNEL_UNIT_LABELS, CHANNEL_UNITS, COLUMN_UNITS, DataError,
                                           SteadyCurve, Trace, gap_notes, load_dataset, load_datasets, load_trace)
from ieha_jax import RPM, PiecewiseLinearInputs

TRANSIENT = """time_s,x_mm,fc_N,speed_rpm,y_mm,p_bar
0.0,0.0,10,3000,0.0,4.0
0.001,0.1,10,3000,0.01,4.5
0.002,0.2,12,3000,0.03,5.0
0.003,0.2,12,2900,0.06,5.5
"""

CLOSED = """time_s,yref_mm,fc_N,speed_rpm,y_mm
0.5,0.0,0,3000,0.0
0.5001,1.0,0,3000,0.001
0.5002,1.0,0,3000,0.002
"""

STEADY = """speed_rpm,pressure_bar,eccentricity_mm,flow_lpm
500,10,0.13,0.02
1500,10,0.13,0.12
3000,10,0.13,0.21
"""


def write(tmp_path, text, name="x.csv", mode="w", encoding="utf-8"):
    path = tmp_path / name
    if isinstance(text, bytes):
        path.write_bytes(text)
    else:
        with open(path, mode, encoding=encoding, newline="") as fh:
            fh.write(text)
    return path


def error_of(path, **kwargs) -> DataError:
    with pytest.raises(DataError) as info:
        load_dataset(path, **kwargs)
    err = info.value
    assert isinstance(err, ValueError)
    assert str(path) in str(err)  # every message names the file
    return err


# --- good files ---------------------------------------------------------------------------

def test_units():
    assert CHANNEL_UNITS == {"flow_lpm": 1 / 60000, "y_mm": 1e-3, "p_bar": 1e5, "e_mm": 1e-3}
    assert set(CHANNEL_UNIT_LABELS) == set(CHANNEL_UNITS)
    assert COLUMN_UNITS["speed_rpm"] == pytest.approx(2 * math.pi / 60)


def test_transient_in_si(tmp_path):
    data = load_dataset(write(tmp_path, TRANSIENT))
    assert isinstance(data, Trace) and data.kind == "transient" and not data.closed_loop
    np.testing.assert_array_equal(data.t, [0.0, 0.001, 0.002, 0.003])
    np.testing.assert_allclose(data.X, [0.0, 1e-4, 2e-4, 2e-4], rtol=1e-15)
    np.testing.assert_array_equal(data.F_c, [10, 10, 12, 12])
    np.testing.assert_allclose(data.omega, np.array([3000, 3000, 3000, 2900]) * RPM, rtol=1e-15)
    assert data.Y_ref is None
    assert list(data.measured) == ["y_mm", "p_bar"]
    np.testing.assert_allclose(data.measured["y_mm"], [0.0, 1e-5, 3e-5, 6e-5], rtol=1e-15)
    np.testing.assert_allclose(data.measured["p_bar"], [4e5, 4.5e5, 5e5, 5.5e5], rtol=1e-15)
    np.testing.assert_array_equal(data.rows, [2, 3, 4, 5])
    assert data.n_samples == 4 and data.ignored_columns == ()
    with pytest.raises(ValueError):
        data.t[0] = 1.0  # read-only arrays

    u = data.inputs()
    assert isinstance(u, PiecewiseLinearInputs) and not u.closed_loop
    np.testing.assert_allclose(np.asarray(u.X), data.X)
    np.testing.assert_allclose(np.asarray(u.omega), data.omega)


def test_closed_loop_in_si_and_time_not_starting_at_zero(tmp_path):
    data = load_dataset(write(tmp_path, CLOSED))
    assert data.kind == "closed_loop" and data.closed_loop and data.X is None
    np.testing.assert_array_equal(data.t, [0.5, 0.5001, 0.5002])  # kept as given; simulation starts at t[0]
    np.testing.assert_allclose(data.Y_ref, [0.0, 1e-3, 1e-3], rtol=1e-15)
    assert list(data.measured) == ["y_mm"]
    u = data.inputs()
    assert u.closed_loop
    np.testing.assert_allclose(np.asarray(u.Y_ref), data.Y_ref)
    np.testing.assert_allclose(np.asarray(u.theta)[0], 0.0)  # shaft angle 0 at the first sample


def test_closed_loop_with_logged_command(tmp_path):
    # A closed-loop file that also logs the controller output x_mm: closed loop, x_mm ignored.
    text = "time_s,yref_mm,x_mm,fc_N,speed_rpm,e_mm\n0,0,0,0,3000,0\n0.001,1,0.01,0,3000,0.005\n"
    data = load_dataset(write(tmp_path, text))
    assert data.kind == "closed_loop" and data.ignored_columns == ("x_mm",)
    np.testing.assert_allclose(data.measured["e_mm"], [0.0, 5e-6])


def test_steady_in_si(tmp_path):
    data = load_dataset(write(tmp_path, STEADY))
    assert isinstance(data, SteadyCurve) and data.kind == "steady"
    np.testing.assert_allclose(data.speed, np.array([500, 1500, 3000]) * 2 * math.pi / 60, rtol=1e-15)
    np.testing.assert_allclose(data.pressure, [1e6] * 3, rtol=1e-15)
    np.testing.assert_allclose(data.eccentricity, [1.3e-4] * 3, rtol=1e-15)
    np.testing.assert_allclose(data.flow, np.array([0.02, 0.12, 0.21]) / 60000, rtol=1e-15)
    assert list(data.measured) == ["flow_lpm"] and data.measured["flow_lpm"] is data.flow
    assert data.n_samples == 3


def test_lenient_layout(tmp_path):
    """BOM, CRLF, comments, blank lines, whitespace, quotes, extra and unnamed columns."""
    text = ("\ufeff# bench 2, run 7\r\n"
            "\r\n"
            " speed_rpm , pressure_bar,eccentricity_mm , flow_lpm ,note,\r\n"
            "# operator: J.\r\n"
            " 500 , 10, 0.13 ,0.02 , warm-up ,\r\n"
            "\r\n"
            ",,,,,\r\n"
            "\"1500\",10,0.13,0.12,ok,\r\n"
            "3000,10,0.13,0.21,,\r\n")
    data = load_dataset(write(tmp_path, text))
    assert data.kind == "steady" and data.ignored_columns == ("note",)
    np.testing.assert_allclose(data.flow * 60000, [0.02, 0.12, 0.21])
    np.testing.assert_array_equal(data.rows, [5, 8, 9])  # physical line numbers


def test_other_encodings(tmp_path):
    latin1 = write(tmp_path, "# temperature 40 \u00b0C\n" + STEADY, name="latin1.csv", encoding="latin-1")
    utf16 = write(tmp_path, STEADY, name="utf16.csv", encoding="utf-16")
    for path in (latin1, utf16):
        np.testing.assert_allclose(load_dataset(path).flow * 60000, [0.02, 0.12, 0.21])


def test_inputs_only_trace_needs_opt_in(tmp_path):
    path = write(tmp_path, "time_s,x_mm,fc_N,speed_rpm\n0,0,0,3000\n0.001,0.1,0,3000\n")
    err = error_of(path)
    assert (err.row, err.column) == (1, "y_mm") and "at least one measured column" in str(err)
    data = load_dataset(path, require_measured=False)
    assert data.kind == "transient" and data.measured == {}


def test_steady_signs_the_model_allows(tmp_path):
    # Leakage reverses the flow when the pressure has the sign of E (MODEL.md section 3),
    # and a flow near zero is measured with either sign (noise).
    text = ("speed_rpm,pressure_bar,eccentricity_mm,flow_lpm\n"
            "0,100,0.13,-0.03\n"         # no speed, leakage only
            "0,0,0.13,-0.001\n"          # true flow 0, noise
            "3000,0,0.13,0.21\n"
            "3000,-5,-0.13,-0.2\n")
    assert load_dataset(write(tmp_path, text)).n_samples == 4


def test_a_missing_sample_of_a_measured_channel_is_nan(tmp_path):
    # Issue 38: empty, NaN, nan, NA (and a signed -nan) in a measured column are gaps.
    text = ("time_s,x_mm,fc_N,speed_rpm,y_mm,p_bar\n"
            "0.0,0.0,10,3000,0.0,4.0\n0.001,0.1,10,3000,,4.5\n0.002,0.2,12,3000,NaN,NA\n"
            "0.003,0.2,12,2900,0.06,nan\n0.004,0.2,12,2900,-nan,5.5\n")
    data = load_dataset(write(tmp_path, text))
    y, p = data.measured["y_mm"], data.measured["p_bar"]
    np.testing.assert_array_equal(np.isnan(y), [False, True, True, False, True])
    np.testing.assert_array_equal(np.isnan(p), [False, False, True, True, False])
    assert y[3] == pytest.approx(0.06e-3) and p[4] == pytest.approx(5.5e5)
    assert data.empty_channels == ()
    notes = gap_notes(data)
    assert any("y_mm has 2 of 5 samples" in n for n in notes) and any("p_bar has 3 of 5" in n for n in notes)
    assert gap_notes(load_dataset(write(tmp_path, TRANSIENT, "full.csv"))) == []


def test_a_measured_column_without_any_sample_is_absent(tmp_path):
    text = "time_s,x_mm,fc_N,speed_rpm,y_mm,p_bar\n0,0,10,3000,0.0,\n0.001,0.1,10,3000,0.01,NaN\n"
    data = load_dataset(write(tmp_path, text))
    assert list(data.measured) == ["y_mm"] and data.empty_channels == ("p_bar",)
    assert "column p_bar has no sample" in " ".join(gap_notes(data))
    inputs_only = load_dataset(write(tmp_path, text.replace("0.0,\n", ",\n").replace("0.01,NaN", "NA,NaN"), "b.csv"),
                               require_measured=False)
    assert inputs_only.measured == {} and inputs_only.empty_channels == ("y_mm", "p_bar")


def test_a_steady_curve_may_miss_a_flow(tmp_path):
    text = STEADY.replace("1500,10,0.13,0.12", "1500,10,0.13,").replace("500,10,0.13,0.02", "500,0,0.13,-0.5")
    # The sign check skips the missing point and still sees the others.
    assert error_of(write(tmp_path, text)).column == "flow_lpm"
    curve = load_dataset(write(tmp_path, STEADY.replace("1500,10,0.13,0.12", "1500,10,0.13,NA"), "b.csv"))
    np.testing.assert_array_equal(np.isnan(curve.flow), [False, True, False])


def test_never_writes_the_input(tmp_path):
    path = write(tmp_path, TRANSIENT)
    before = (path.read_bytes(), os.stat(path).st_mtime_ns)
    path.chmod(stat.S_IRUSR)
    try:
        load_dataset(path)
    finally:
        path.chmod(stat.S_IRUSR | stat.S_IWUSR)
    assert (path.read_bytes(), os.stat(path).st_mtime_ns) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["x.csv"]


def test_load_datasets(tmp_path):
    a, b = write(tmp_path, STEADY, "a.csv"), write(tmp_path, TRANSIENT, "b.csv")
    kinds = [d.kind for d in load_datasets([a, str(b)])]
    assert kinds == ["steady", "transient"]
    with pytest.raises(DataError, match="given twice"):
        load_datasets([a, b, tmp_path / "." / "a.csv"])


def test_load_trace_refuses_a_steady_curve(tmp_path):
    with pytest.raises(DataError, match="steady flow curve"):
        load_trace(write(tmp_path, STEADY))


# --- bad files: DataError with the right row and column -----------------------------------

BAD = {
    # name: (file text, row, column, words in the message)
    "empty": ("", None, None, "empty"),
    "only comments": ("# nothing\n\n  \n# yet\n", None, None, "empty"),
    "no header": ("0,0,10,3000,0\n0.001,0.1,10,3000,0.01\n", 1, None, "no header"),
    "unknown kind": ("a,b,c\n1,2,3\n4,5,6\n", 1, "time_s", "match no kind"),
    "missing input": ("time_s,x_mm,speed_rpm,y_mm\n0,0,3000,0\n1,0,3000,0\n", 1, "fc_N", "missing fc_N"),
    "misspelt column": ("time_s,x_mm,fc_n,speed_rpm,y_mm\n0,0,0,3000,0\n1,0,0,3000,0\n", 1, "fc_N", "'fc_n'"),
    "semicolons": ("time_s;x_mm;fc_N;speed_rpm;y_mm\n0;0;0;3000;0\n", 1, "time_s", "separated by commas"),
    "duplicate column": ("time_s,x_mm,fc_N,speed_rpm,y_mm,y_mm\n0,0,0,3000,0,0\n1,0,0,3000,0,0\n",
                         1, "y_mm", "twice"),
    "two kinds": ("time_s,x_mm,fc_N,speed_rpm,y_mm,pressure_bar,eccentricity_mm,flow_lpm\n"
                  "0,0,0,3000,0,1,0.1,0.1\n1,0,0,3000,0,1,0.1,0.1\n", 1, None, "both"),
    "non-numeric": (TRANSIENT.replace("0.002,0.2,12,3000,0.03,5.0", "0.002,0.2,12,3000,0.03,abc"),
                    4, "p_bar", "expected a number, got 'abc'"),
    "empty cell": (TRANSIENT.replace("0.001,0.1,10,3000", "0.001,,10,3000"), 3, "x_mm", "empty cell"),
    "nan in an input": (TRANSIENT.replace("0.001,0.1,10", "0.001,0.1,NaN"), 3, "fc_N", "may have missing samples"),
    "NA in an input": (TRANSIENT.replace("0.001,0.1,10", "0.001,NA,10"), 3, "x_mm", "cannot be driven through a hole"),
    "empty time": (TRANSIENT.replace("0.002,0.2,12", ",0.2,12"), 4, "time_s", "y_mm, p_bar, e_mm, flow_lpm"),
    "gap in a steady input": (STEADY.replace("1500,10,0.13,0.12", "1500,,0.13,0.12"), 3, "pressure_bar",
                              "may have missing samples"),
    "inf in a measured column": (TRANSIENT.replace("0.01,4.5", "inf,4.5"), 3, "y_mm", "finite"),
    "no sample in any measured column": (TRANSIENT.replace(",0.0,4.0", ",,").replace(",0.01,4.5", ",NaN,nan")
                                         .replace(",0.03,5.0", ",NA,").replace(",0.06,5.5", ",,NaN"), 1, "y_mm",
                                         "no measured column has a sample"),
    "no flow in a steady curve": ("speed_rpm,pressure_bar,eccentricity_mm,flow_lpm\n500,10,0.13,\n1000,10,0.13,NaN\n",
                                  1, "flow_lpm", "no sample"),
    "inf": (STEADY.replace("1500,10,0.13,0.12", "1500,-inf,0.13,0.12"), 3, "pressure_bar", "finite"),
    "too few cells": (TRANSIENT.replace("0.003,0.2,12,2900,0.06,5.5", "0.003,0.2,12,2900"), 5, "y_mm",
                      "4 cells"),
    "too many cells": (TRANSIENT.replace("0.003,0.2,12,2900,0.06,5.5", "0.003,0,2,12,2900,0.06,5.5"), 5,
                       None, "7 cells"),
    "time repeated": (TRANSIENT.replace("0.002,", "0.001,"), 4, "time_s", "strictly increasing"),
    "time backwards": (CLOSED.replace("0.5002,", "0.4,"), 4, "time_s", "strictly increasing"),
    "one row": ("time_s,x_mm,fc_N,speed_rpm,y_mm\n0,0,0,3000,0\n", 2, None, "at least 2 data rows"),
    "header only": ("time_s,x_mm,fc_N,speed_rpm,y_mm\n", 1, None, "at least 2 data rows"),
    "one steady point": ("speed_rpm,pressure_bar,eccentricity_mm,flow_lpm\n3000,10,0.13,0.2\n", 2, None,
                         "at least 2"),
    "negative speed": (TRANSIENT.replace("12,2900", "12,-2900"), 5, "speed_rpm", ">= 0"),
    "negative steady speed": (STEADY.replace("\n500,10", "\n-500,10"), 2, "speed_rpm", ">= 0"),
    "negative flow, positive E": (STEADY.replace("1500,10,0.13,0.12", "1500,0,0.13,-0.12"), 3, "flow_lpm",
                                  "negative flow"),
    "positive flow, negative E": (STEADY.replace("3000,10,0.13,0.21", "3000,10,-0.13,0.21"), 4,
                                  "flow_lpm", "positive flow"),
    "binary": (b"PK\x03\x04\x00\x00binary", None, None, "binary"),
    "UTF-16 without a byte-order mark": (TRANSIENT.encode("utf-16-le"), None, None, "UTF-16"),
    # The csv module joins a quoted cell over line breaks: the rows after it vanished into
    # an ignored column, and every later row number was off (issue 17).
    "quoted cell over two lines": (TRANSIENT.replace("p_bar\n", "p_bar,note\n").replace(
        "0.01,4.5", '0.01,4.5,"two\nlines"'), 3, None, "runs on to line 4"),
    "unmatched quote": (TRANSIENT.replace("p_bar\n", "p_bar,note\n").replace("0.01,4.5", '0.01,4.5,"oops'),
                        3, None, "to the end of the file"),
    "cell over the csv field limit": (TRANSIENT.replace("0.01,4.5", "0.01," + "9" * 200000), 3, None,
                                      "field limit"),
}


@pytest.mark.parametrize("case", list(BAD))
def test_bad_file(tmp_path, case):
    text, row, column, words = BAD[case]
    err = error_of(write(tmp_path, text))
    assert (err.row, err.column) == (row, column), str(err)
    assert words in str(err)


def test_message_format(tmp_path):
    path = write(tmp_path, TRANSIENT.replace("0.002,0.2,12,3000,0.03,5.0", "0.002,0.2,12,3000,0.03,abc"))
    err = error_of(path)
    assert str(err) == f"{path}, row 4, column 'p_bar': expected a number, got 'abc'"
    assert err.path == path and err.reason == "expected a number, got 'abc'"


def test_unknown_kind_lists_every_kind(tmp_path):
    msg = str(error_of(write(tmp_path, "a,b\n1,2\n3,4\n")))
    for words in ("steady flow curve needs speed_rpm, pressure_bar, eccentricity_mm, flow_lpm",
                  "transient trace needs time_s, x_mm, fc_N, speed_rpm and at least one of y_mm, p_bar, e_mm",
                  "closed-loop trace needs time_s, yref_mm, fc_N, speed_rpm"):
        assert words in msg


def test_rows_count_comments_and_blank_lines(tmp_path):
    text = "# header follows\n\n" + TRANSIENT.replace("0.01,4.5", "0.01,x").replace("\n0.001", "\n# c\n0.001")
    err = error_of(write(tmp_path, text))
    assert (err.row, err.column) == (6, "p_bar")  # physical line of the bad cell


def test_unreadable(tmp_path):
    missing = error_of(tmp_path / "nope.csv")
    assert (missing.row, missing.column) == (None, None) and "not found" in str(missing)
    assert "directory" in str(error_of(tmp_path))


def test_a_quoted_cell_on_one_line_may_hold_commas(tmp_path):
    lines = TRANSIENT.splitlines()
    text = "\n".join([lines[0] + ',"note, free text"'] + [line + ',"a, b"' for line in lines[1:]]) + "\n"
    data = load_dataset(write(tmp_path, text))
    assert data.ignored_columns == ("note, free text",) and data.n_samples == 4


def test_a_file_name_the_system_cannot_take(tmp_path):
    err = error_of(str(tmp_path / "bad") + "\0.csv")
    assert "not a valid file name" in str(err)
    with pytest.raises(DataError, match="not a valid file name"):
        load_datasets([str(tmp_path / "bad") + "\0.csv"])
