"""``ieha fit``, ``ieha simulate`` and ``ieha tune`` on odd input files (issue 17, item 3).

The corpus in tests/data/odd/ holds one small file per oddity. A bad file gives exit
code 2, a message on stderr that names the file, no traceback, and nothing written
to ``--out``; it is refused before anything is compiled. The few valid-but-odd files
(a byte-order mark with CRLF line ends, Latin-1 bytes in an extra column) are steady
flow curves, which fit in seconds.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from cli_support import run_cli

ODD = Path(__file__).resolve().parents[1] / "data" / "odd"
TRACE = Path(__file__).resolve().parents[2] / "data" / "valve_step.csv"
FLOW = Path(__file__).resolve().parents[2] / "data" / "flow_vs_speed.csv"

REFUSED_CSV = {  # file -> words of the reason
    "empty.csv": "the file is empty",
    "header_only.csv": "at least 2 data rows",
    "comments_only.csv": "the file is empty",
    "semicolons.csv": "separated by ';'",
    "decimal_commas.csv": "decimal comma",
    "duplicate_columns.csv": "appears twice",
    "blank_input_cell.csv": "may have missing samples",
    "inf_cell.csv": "finite number",
    "text_cell.csv": "expected a number",
    "binary_garbage.csv": "binary file",
    "utf16_without_bom.csv": "UTF-16",
    "time_repeated.csv": "strictly increasing",
    "time_reversed.csv": "strictly increasing",
    "ragged_rows.csv": "cell of this column is missing",
    "unknown_kind.csv": "match no kind of file",
    "latin1_bytes.csv": "match no kind of file",
    "quoted_multiline_cell.csv": "a record must fit on one line",
    "unmatched_quote.csv": "unmatched",
    "one_data_row.csv": "at least 2 data rows",
    "negative_speed.csv": "shaft speed",
    "steady_flow_against_eccentricity.csv": "direction of E",
    "short_step_time_gap.csv": "a gap in time",
}
FIT_REFUSED_CSV = {  # traces that `ieha simulate` draws and a fit refuses
    "sparse_samples_at_rest.csv": "sampled every 1 s",
    "still_rod_valve_sine.csv": "y_mm is 0 mm at all 1001 samples",
}
VALID_STEADY_CSV = ("bom_crlf_steady.csv", "latin1_extra_column_steady.csv")
GAPPY_TRACES = ("nan_cell.csv",)
"""Traces with a missing sample in a measured column (issue 38): accepted, the sample left out."""
SHORT_TRACES = ("short_step_row_dropped.csv",)
"""40-row traces that misfit (issue 35): a fit or a refusal, never a traceback."""
BAD_PARAMS = {
    "params_empty.json": "not valid JSON",
    "params_not_json.json": "not valid JSON",
    "params_truncated.json": "not valid JSON",
    "params_array.json": "JSON object",
    "params_unknown_name.json": "unknown parameter 'C_D'",
    "params_nan.json": "finite number",
    "params_string_value.json": "finite number",
    "params_duplicate_key.json": "appears twice",
    "params_latin1.json": "UTF-8",
    "params_huge_integer.json": "finite number",
    "params_binary.json": "UTF-8",
}


def check_refused(argv, named: str, words: str, out: Path) -> str:
    code, _, err = run_cli(argv)
    assert code == 2, err
    assert "Traceback" not in err and named in err and words in err, err
    assert not out.exists() or not any(out.iterdir()), "something was written to --out"
    return err


def test_the_corpus_is_complete():
    listed = (set(REFUSED_CSV) | set(FIT_REFUSED_CSV) | set(VALID_STEADY_CSV) | set(BAD_PARAMS) | set(SHORT_TRACES) | set(GAPPY_TRACES)
              | {"closed_loop_noise_free.csv", "README.md"})
    assert {p.name for p in ODD.iterdir()} == listed


@pytest.mark.parametrize("name", sorted(REFUSED_CSV) + sorted(FIT_REFUSED_CSV))
def test_fit_refuses_an_odd_file(tmp_path, name):
    out = tmp_path / "out"
    words = REFUSED_CSV.get(name) or FIT_REFUSED_CSV[name]
    check_refused(["fit", ODD / name, "--out", out], str(ODD / name), words, out)


@pytest.mark.parametrize("name", ["sparse_samples_at_rest.csv"])
def test_validate_and_a_joint_fit_refuse_a_sparse_trace(tmp_path, name):
    """Issue 35: a 10 s trace of 10 samples at rest (1 Hz) beside a flow curve ran a fit
    past 400 s (1.8e6 steps an evaluation); refused, it ends at once, beside other files
    too, and so does a validation of it (`data.experiments.check_sampling`)."""
    out = tmp_path / "out"
    check_refused(["fit", FLOW, ODD / name, "--out", out], str(ODD / name), FIT_REFUSED_CSV[name], out)
    fitted = tmp_path / "fitted"
    assert run_cli(["fit", FLOW, "--out", fitted])[0] == 0
    check_refused(["validate", ODD / name, "--params", fitted / "params.json", "--out", tmp_path / "val"], str(ODD / name),
                  FIT_REFUSED_CSV[name], tmp_path / "val")


@pytest.mark.parametrize("name", sorted(FIT_REFUSED_CSV))
def test_simulate_draws_a_trace_that_a_fit_refuses(tmp_path, name):
    out = tmp_path / "sim.csv"
    code, _, err = run_cli(["simulate", ODD / name, "--out", out])
    assert code == 0 and "Traceback" not in err, err
    assert out.is_file()


@pytest.mark.parametrize("name", sorted(REFUSED_CSV) + list(VALID_STEADY_CSV))
def test_simulate_refuses_an_odd_file(tmp_path, name):
    out = tmp_path / "sim.csv"
    words = REFUSED_CSV.get(name, "steady flow curve")  # simulate needs a trace
    code, _, err = run_cli(["simulate", ODD / name, "--out", out])
    assert code == 2 and "Traceback" not in err and str(ODD / name) in err and words in err, err
    assert not out.exists()


@pytest.mark.parametrize("name", GAPPY_TRACES)
def test_simulate_reads_a_trace_with_a_missing_sample(tmp_path, name):
    out = tmp_path / "sim.csv"
    code, _, err = run_cli(["simulate", ODD / name, "--out", out, "--plot", tmp_path / "sim.png"])
    assert code == 0 and "Traceback" not in err, err
    assert out.is_file() and (tmp_path / "sim.png").is_file()


@pytest.mark.slow
@pytest.mark.parametrize("name", GAPPY_TRACES)
def test_fit_reads_a_trace_with_a_missing_sample(tmp_path, name):
    """Issue 38: nan_cell.csv's NaN in y_mm is a missing sample; the fit counts the three
    present. (Four samples cannot inform the parameters: the fit ends unconverged, cleanly.)"""
    out = tmp_path / "out"
    code, _, err = run_cli(["fit", ODD / name, "--out", out, "--free", "C_d", "--phase", "zero",
                            "--fallback-budget-s", "1"])
    assert code == 0 and "Traceback" not in err, err
    assert "y_mm (3 of 4 samples present)" in err
    doc = json.loads((out / "params.json").read_text())
    assert doc["samples_per_channel"] == {"y_mm": 3, "p_bar": 4}


def test_fit_names_a_missing_file_and_a_directory(tmp_path):
    out = tmp_path / "out"
    check_refused(["fit", tmp_path / "nope.csv", "--out", out], str(tmp_path / "nope.csv"), "not found", out)
    check_refused(["fit", ODD, "--out", out], str(ODD), "directory", out)


@pytest.mark.parametrize("name", sorted(BAD_PARAMS))
def test_simulate_refuses_a_bad_params_file(tmp_path, name):
    out = tmp_path / "sim.csv"
    code, _, err = run_cli(["simulate", TRACE, "--params", ODD / name, "--out", out])
    assert code == 2 and "Traceback" not in err and str(ODD / name) in err and BAD_PARAMS[name] in err, err
    assert not out.exists()


@pytest.mark.parametrize("name", sorted(BAD_PARAMS))
def test_tune_refuses_a_bad_params_file(tmp_path, name):
    out = tmp_path / "tune"
    check_refused(["tune", "--params", ODD / name, "--out", out], str(ODD / name), BAD_PARAMS[name], out)


@pytest.mark.parametrize("argv, words", [
    (["--fix", "C_d=abc"], "expected a number"),
    (["--fix", "C_d"], "expected name=value"),
    (["--fix", "C_d=nan"], "finite number"),
    (["--sigma", "flow_lpm=0"], "must be positive"),
    (["--sigma", "q=1"], "unknown channel"),
    (["--free", "C_d,,K_leak"], "empty name"),
    (["--free", "Cd"], "did you mean C_d"),
    (["--starts", "0"], "at least 1"),
    (["--dt", "-1"], "positive number of seconds"),
])
def test_fit_refuses_bad_options(tmp_path, argv, words):
    out = tmp_path / "out"
    check_refused(["fit", ODD / "bom_crlf_steady.csv", "--out", out, *argv], argv[0], words, out)


@pytest.mark.parametrize("name", VALID_STEADY_CSV)
def test_fit_reads_a_valid_but_odd_file(tmp_path, name):
    out = tmp_path / "out"
    code, stdout, err = run_cli(["fit", ODD / name, "--out", out])
    assert code == 0 and "Traceback" not in err, err
    assert (out / "params.json").is_file() and "C_d" in stdout
    if name.startswith("latin1"):
        assert "ignored columns température_°C" in err


@pytest.mark.slow
def test_fit_of_a_noise_free_closed_loop_trace_ends_cleanly(tmp_path):
    """A constant measured channel: the noise level estimated from the residuals may be 0
    (the fit must not divide by it). Exit 0 or a clear refusal, never a traceback."""
    out = tmp_path / "out"
    code, _, err = run_cli(["fit", ODD / "closed_loop_noise_free.csv", "--out", out, "--free", "C_d"])
    assert code in (0, 2) and "Traceback" not in err, err
    assert "ignored columns x_mm" in err
    if code == 2:
        assert str(ODD / "closed_loop_noise_free.csv") in err or "noise" in err, err
        assert not out.exists() or not any(out.iterdir())


@pytest.mark.slow
@pytest.mark.parametrize("name", SHORT_TRACES)
def test_fit_of_a_short_misfit_trace_ends_cleanly(tmp_path, name):
    """Issue 35: these traces sent the plain fit's wrong-basin fallback into multiple
    shooting of one segment, which crashed (a batch of one segment's inputs lost its
    reference slopes' shape). Now a fit (exit 0) or a refusal (exit 2), no traceback,
    within the fallback's budget."""
    out = tmp_path / "out"
    code, _, err = run_cli(["fit", ODD / name, "--out", out, "--fallback-budget-s", "20"])
    assert code in (0, 2) and "Traceback" not in err, err
    if code == 0:
        assert (out / "params.json").is_file()


def test_tune_robust_names_a_params_file_without_covariance(tmp_path):
    plain = tmp_path / "plain.json"
    plain.write_text('{"C_d": 0.6}\n')
    out = tmp_path / "tune"
    check_refused(["tune", "--params", plain, "--robust", "2", "--out", out], str(plain), "covariance", out)
