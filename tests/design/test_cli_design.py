"""``ieha design`` on the command line (issue 16, item 1): bad option values exit 2 naming the
option, an existing non-empty --out is refused, and a tiny run writes design.csv (10 kHz,
within the limits), design.json with the issue's keys and report.md.

The tiny run is the 40 ms problem of test_design_optimize.py (prior = the synthetic truth,
data/'s noise, the two steady curves as --with files, criterion E), so the criterion's
gradient compiled here serves that file too (`identification.design.optimize`'s cache).
"""

import argparse
import csv
import json
from pathlib import Path

import numpy as np
import pytest

from identification.cli import design as cli_design
from identification.data.synthetic import TRUE_VALUES

ROOT = Path(__file__).resolve().parents[2]
STEADY = [str(ROOT / "data" / "flow_vs_speed.csv"), str(ROOT / "data" / "flow_vs_pressure.csv")]


def parse(argv):
    parser = argparse.ArgumentParser(prog="ieha")
    cli_design.add_parser(parser.add_subparsers())
    return parser.parse_args(["design", *argv])


@pytest.fixture(scope="module")
def prior_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("prior") / "params.json"
    path.write_text(json.dumps({"parameters": TRUE_VALUES}))
    return path


@pytest.mark.parametrize("argv, option", [
    (["--duration-s", "-1"], "--duration-s"),
    (["--bandwidth-hz", "abc"], "--bandwidth-hz"),
    (["--starts", "0"], "--starts"),
    (["--criterion", "Z"], "--criterion"),
    (["--fit-dt", "0"], "--fit-dt"),
    (["--screen", "-1"], "--screen"),
    (["--learning-rate", "-0.1"], "--learning-rate"),
])
def test_bad_values_rejected_by_the_parser(argv, option, tmp_path, capsys):
    with pytest.raises(SystemExit) as exc:
        parse(["--out", str(tmp_path / "o"), *argv])
    assert exc.value.code == 2
    assert option in capsys.readouterr().err


@pytest.mark.parametrize("argv, option", [
    (["--duration-s", "0.001"], "--duration-s"),
    (["--bandwidth-hz", "5000"], "--bandwidth-hz"),
    (["--channels", "y_mm,q_bar"], "--channels"),
    (["--sigma", "p_bar=-1"], "--sigma"),
    (["--sigma", "nonsense"], "--sigma"),
    (["--target", "b_e,nope"], "--target"),
    (["--params", "/nonexistent/params.json"], "--params"),
    (["--with", "/nonexistent/steady.csv"], "--with"),
])
def test_bad_values_exit_2_naming_the_option(argv, option, tmp_path, capsys):
    code = cli_design.run(parse(["--out", str(tmp_path / "o"), *argv]))
    assert code == 2
    assert option in capsys.readouterr().err


def test_non_empty_out_is_refused(tmp_path, capsys):
    (tmp_path / "keep.txt").write_text("mine")
    assert cli_design.run(parse(["--out", str(tmp_path)])) == 2
    err = capsys.readouterr().err
    assert "--out" in err and "--overwrite" in err
    assert (tmp_path / "keep.txt").read_text() == "mine"


@pytest.mark.slow
def test_tiny_run_writes_the_design(prior_file, tmp_path, capsys):
    out = tmp_path / "design"
    code = cli_design.run(parse(["--out", str(out), "--params", str(prior_file), "--duration-s", "0.04",
                                 "--criterion", "E", "--iterations", "3", "--robust", "0", "--screen", "0",
                                 "--warm-starts", "1", "--descent-draws", "0", "--with", *STEADY]))
    assert code == 0, capsys.readouterr().err
    with open(out / "design.csv") as fh:
        rows = list(csv.DictReader(line for line in fh if not line.startswith("#")))
    assert list(rows[0]) == ["time_s", "x_mm", "fc_N", "speed_rpm"]
    t = np.array([float(r["time_s"]) for r in rows])
    assert np.allclose(np.diff(t), 1e-4) and t[0] == 0.0 and abs(t[-1] - 0.04) < 1e-9
    assert np.max(np.abs([float(r["x_mm"]) for r in rows])) <= 0.45 * (1 + 1e-9)
    assert np.max(np.abs([float(r["fc_N"]) for r in rows])) <= 150.0 * (1 + 1e-9)
    assert np.allclose([float(r["speed_rpm"]) for r in rows], 3000.0)
    doc = json.loads((out / "design.json").read_text())
    for key in ("predicted_stderr", "predicted_rel_stderr", "references", "criterion_history", "limits"):
        assert key in doc, key
    assert set(doc["predicted_stderr"]) == set(TRUE_VALUES)
    assert set(doc["references"]) == {"step+sine", "chirp", "prbs", "multisine"}
    for ref in doc["references"].values():
        assert set(ref["predicted_rel_stderr"]) == set(TRUE_VALUES) and len(ref["sweep"]) >= 2
    assert len(doc["criterion_history"]["starts"][0]) == 3
    assert doc["fit_dt_s"] == pytest.approx(5e-6)  # the fit's default step: fit the test's data at it
    assert doc["limits"]["x_max_mm"] == pytest.approx(0.45) and doc["limits"]["duration_s"] == pytest.approx(0.04)
    # the default limit on |E|: 96 % of the end stops; the design's and each reference's peak |E|
    assert doc["limits"]["e_max_mm"] == pytest.approx(cli_design.E_MAX_FRACTION * 0.5)
    assert doc["end_stops_mm"] == pytest.approx(0.5) and 0 < doc["peak_abs_e_mm"] < 1.0
    assert all(0 < r["peak_abs_e_mm"] < 1.0 for r in doc["references"].values())
    # issue 39: the handed-back test is the best candidate on the mean score, within the limit over
    # the judged angles, and named; every reference is held to the same limit
    best_ref = min(c["mean_score"] for c in doc["candidates"] if c["kind"] == "reference")
    hb = doc["handed_back"]
    assert next(c for c in doc["candidates"] if c["label"] == hb["winner"])["mean_score"] <= best_ref
    assert hb["limit_check"]["within"] and hb["limit_check"]["n_angles"] >= 32
    assert hb["limit_check"]["peak_abs_e_mm"] <= doc["limits"]["e_max_mm"]
    assert all(r["limit_check"]["within"] for r in doc["references"].values())
    assert "is the best test found" in hb["sentence"]
    assert (out / "report.md").read_text().startswith("# Experiment design")
    out = capsys.readouterr().out
    assert "predicted rel. stderr" in out and "is the best test found" in out and "peak |E| over 32" in out
