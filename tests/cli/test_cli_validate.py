"""``ieha validate`` (issue 37): its files and its refusals. Fast: a steady curve against a
params.json written here in the fit's format (no simulation)."""

import json
from pathlib import Path

import numpy as np
import pytest
from cli_support import run_cli

from ieha_jax import Params
from identification.data.synthetic import NOISE, TRUE_VALUES, add_noise, steady_columns, write_csv


def _fit_document(path, *, values=TRUE_VALUES, command=None):
    names = ["C_d", "K_leak", "omega_c"]
    doc = {"format": "ieha-fit/1", "command": command or ["ieha", "fit", "a.csv", "--out", "x"],
           "parameters": {n: {"value": v} for n, v in values.items()}, "mechanisms": [],
           "covariance": {"names": names, "transforms": {"C_d": {"kind": "logit", "lo": 0.0, "hi": 1.0}},
                          "matrix": np.diag([1e-6, 1e-4, 1e-4]).tolist()},
           "sigma": {"flow_lpm": 0.003}, "sigma_source": {"flow_lpm": "estimated"},
           "samples_per_channel": {"flow_lpm": 40}, "dt": 5e-6}
    path.write_text(json.dumps(doc))
    return path


def _curve(path, truth: Params, seed=0):
    cols = steady_columns(3000.0, np.linspace(0.0, 80.0, 25), 0.13, truth)
    write_csv(path, add_noise(cols, {"flow_lpm": NOISE["flow_lpm"]}, np.random.default_rng(seed)))
    return path


def test_validate_writes_its_files_and_exits_0_whatever_the_verdict(tmp_path):
    pj = _fit_document(tmp_path / "params.json")
    good = _curve(tmp_path / "good.csv", Params().replace(**TRUE_VALUES))
    bad = _curve(tmp_path / "bad.csv", Params(mechanisms=("turbulent_leak",)).replace(**TRUE_VALUES, K_t=2e-10), 1)
    code, out, err = run_cli(["validate", good, bad, "--params", pj, "--out", tmp_path / "v"])
    assert code == 0, err
    doc = json.loads((tmp_path / "v" / "validation.json").read_text())
    assert doc["verdict"] == "inconsistent" and doc["format"] == "ieha-validation/1"
    files = {f["file"].rsplit("/", 1)[-1]: f for f in doc["files"]}
    assert files["good.csv"]["channels"]["flow_lpm"]["verdict"] == "consistent"
    assert files["bad.csv"]["channels"]["flow_lpm"]["verdict"] == "inconsistent"
    for key in ("fit_percent", "rms_over_sigma", "coverage_95", "verdict", "reason"):
        assert key in files["good.csv"]["channels"]["flow_lpm"]
    assert (tmp_path / "v" / "validation_good.png").stat().st_size > 1000
    report = (tmp_path / "v" / "report.md").read_text()
    assert "inconsistent" in report and "validation_bad.png" in report
    assert "coverage_95" in out and "overall: inconsistent" in err
    # nothing is overwritten: the same directory again is refused
    code, _, err = run_cli(["validate", good, "--params", pj, "--out", tmp_path / "v"])
    assert code == 2 and "--overwrite" in err


def test_validate_needs_params(tmp_path):
    code, _, err = run_cli(["validate", _curve(tmp_path / "c.csv", Params()), "--out", tmp_path / "v"])
    assert code == 2 and "--params" in err


@pytest.mark.parametrize("content, words", [
    ({"C_d": 0.66}, "not the params.json of an ieha fit"),
    ({"format": "ieha-fit/1", "parameters": {}}, "covariance"),
    ("{not json", "not valid JSON"),
])
def test_validate_refuses_a_params_file_that_is_not_a_fits(tmp_path, content, words):
    pj = tmp_path / "p.json"
    pj.write_text(content if isinstance(content, str) else json.dumps(content))
    code, _, err = run_cli(["validate", _curve(tmp_path / "c.csv", Params()), "--params", pj, "--out", tmp_path / "v"])
    assert code == 2 and words in err and str(pj) in err
    assert not (tmp_path / "v").exists()


def test_validate_names_the_row_and_column_of_a_bad_file(tmp_path):
    pj = _fit_document(tmp_path / "params.json")
    bad = tmp_path / "bad.csv"
    bad.write_text("speed_rpm,pressure_bar,eccentricity_mm,flow_lpm\n3000,10,0.13,1.2\n3000,x,0.13,1.1\n")
    code, _, err = run_cli(["validate", bad, "--params", pj, "--out", tmp_path / "v"])
    assert code == 2 and "row" in err and "pressure_bar" in err


def test_validate_reads_the_fits_settings_from_its_command(tmp_path):
    from identification.cli.validate import fit_settings

    doc = {"command": ["ieha", "fit", "a.csv", "--out", "x", "--offsets", "p_bar,e_mm", "--loss", "huber",
                       "--initial-state", "fit", "--phase", "zero"], "dt": 2e-6,
           "sensor": {"p_bar": {"lag_s": {"value": 3e-4}}}}
    s, note = fit_settings(doc)
    assert note is None
    assert (s.offsets, s.loss, s.initial_state, s.phase, s.dt) == (("p_bar", "e_mm"), "huber", "fit", "zero", 2e-6)
    assert [(g.channel, g.value_s) for g in s.sensor_lags] == [("p_bar", 3e-4)]
    s, note = fit_settings({"nuisance": {"a.csv": {"offset_p_bar": {}}}})
    assert s.offsets == ("p_bar",) and "no ieha fit command" in note


def _trace_fit_document(path, cov_scale=1.0):
    names = list(TRUE_VALUES)
    doc = {"format": "ieha-fit/1", "command": ["ieha", "fit", "a.csv", "--out", "x"],
           "parameters": {n: {"value": v} for n, v in TRUE_VALUES.items()}, "mechanisms": [],
           "covariance": {"names": names, "transforms": {"C_d": {"kind": "logit", "lo": 0.0, "hi": 1.0}},
                          "matrix": (cov_scale * np.diag([3e-7, 1e-4, 2e-5, 5e-6, 1e-6, 1e-2])).tolist()},
           "sigma": {"y_mm": 0.005, "p_bar": 0.05}, "sigma_source": {}, "samples_per_channel": {}, "dt": 5e-6}
    path.write_text(json.dumps(doc))
    return path


def test_simulate_band_needs_a_fits_params(tmp_path):
    trace = Path(__file__).resolve().parents[2] / "data" / "valve_step.csv"
    code, _, err = run_cli(["simulate", trace, "--out", tmp_path / "s.csv", "--band"])
    assert code == 2 and "--band needs --params" in err
    plain = tmp_path / "plain.json"
    plain.write_text(json.dumps({"C_d": 0.66}))
    code, _, err = run_cli(["simulate", trace, "--out", tmp_path / "s.csv", "--band", "--params", plain])
    assert code == 2 and "not the params.json of an ieha fit" in err
    assert not (tmp_path / "s.csv").exists()


@pytest.mark.slow
def test_simulate_band_columns_bracket_the_simulation(tmp_path):
    import csv

    trace = Path(__file__).resolve().parents[2] / "data" / "valve_step.csv"
    pj = _trace_fit_document(tmp_path / "params.json", cov_scale=400.0)  # error bars 20x data/'s fit's
    code, _, err = run_cli(["simulate", trace, "--out", tmp_path / "s.csv", "--band", "--params", pj,
                            "--plot", tmp_path / "s.png"])
    assert code == 0, err
    rows = list(csv.DictReader(open(tmp_path / "s.csv")))
    col = {k: np.array([float(r[k]) for r in rows]) for k in rows[0]}
    for c, sigma in (("y_mm", 0.005), ("p_bar", 0.05)):
        half = 0.5 * (col[f"{c}_hi95"] - col[f"{c}_lo95"])
        assert np.allclose(0.5 * (col[f"{c}_hi95"] + col[f"{c}_lo95"]), col[c], atol=1e-9)
        assert np.all(half >= 1.959 * sigma)  # the noise, and the parameters' share on top
        assert half.max() > 1.02 * 1.96 * sigma
    half_e = 0.5 * (col["e_mm_hi95"] - col["e_mm_lo95"])
    assert np.all(half_e < 0.01) and half_e.max() > 0  # no noise level for e_mm: parameters alone
    assert "from the parameters alone on e_mm" in err
    assert (tmp_path / "s.png").stat().st_size > 1000
