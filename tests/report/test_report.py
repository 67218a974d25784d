"""The files of a fit: params.json document, plots, report.md (`identification.report`).

The results come from fits of the steady flow curves of data/ (no simulation to compile:
about 2 s each), which exercise every part of the document; the transient plots are
exercised end to end in tests/cli/test_cli_fit.py.
"""

from __future__ import annotations

import json
import math
import shutil
import struct
from pathlib import Path

import numpy as np
import pytest

from identification.report import fit as report
from identification.report import fit_plots
from identification.data.csv_files import CHANNEL_UNITS, load_dataset, load_datasets
from identification.fit.stages import fit
from identification.fit.transforms import Transform
from ieha_jax import UNKNOWN_PARAMS, Params, delivered_flow, param_info

DATA = Path(__file__).resolve().parents[2] / "data"
STEADY = [DATA / "flow_vs_speed.csv", DATA / "flow_vs_pressure.csv"]


def _strict_json(text: str):
    def reject(name):
        raise AssertionError(f"non-finite number {name} in the JSON")
    return json.loads(text, parse_constant=reject)


def png_size(png: bytes) -> tuple[int, int]:
    assert png[:8] == b"\x89PNG\r\n\x1a\n"
    return struct.unpack(">II", png[16:24])


@pytest.fixture(scope="module")
def steady_result():
    return fit(load_datasets(STEADY))


@pytest.fixture(scope="module")
def undetermined_result():
    # C_d does not enter the steady delivered flow (MODEL.md section 3): an undetermined
    # direction with infinite variance, which the document must write as null.
    return fit(load_datasets(STEADY), free=("K_leak", "omega_c", "C_d"))


def test_document_lists_every_parameter(steady_result):
    doc = report.params_document(steady_result, fixed={}, command=["ieha", "fit"])
    text = json.dumps(doc, allow_nan=False)  # raises on NaN/inf
    doc = _strict_json(text)
    # every parameter of the model (MODEL.md v1.1: no variant, so none of section 6's)
    assert list(doc["parameters"]) == list(Params().active_names) and doc["mechanisms"] == []
    assert doc["sensitivity"] == {"growth": {}, "limit": 10.0, "step_growth": 2.0, "min_turns": 4.0, "chaotic": [],
                                  "warnings": []}  # steady curves only: no trace
    for name, e in doc["parameters"].items():
        assert set(e) >= {"value", "stderr", "ci95", "unit", "free"}
        assert e["unit"] == param_info(name)["unit"]
        assert e["free"] == (name in ("K_leak", "omega_c"))
        if e["free"]:
            lo, hi = e["ci95"]
            assert lo < e["value"] < hi and e["stderr"] > 0
        else:
            assert e["stderr"] is None and e["ci95"] is None
            assert e["value"] == pytest.approx(float(getattr(Params(), name)), rel=0, abs=0)
    assert doc["free"] == ["K_leak", "omega_c"]
    assert doc["method"] == "lm" and doc["converged"] is True and isinstance(doc["iterations"], int)
    assert [d["path"] for d in doc["datasets"]] == [str(p) for p in STEADY]
    assert [d["rows"] for d in doc["datasets"]] == [14, 13]
    assert all(d["kind"] == "steady" and d["channels"] == ["flow_lpm"] for d in doc["datasets"])
    assert any("not fitted" in n for n in doc["notes"])
    assert doc["timings"]["compile_s"] >= 0 and doc["dt"] > 0


def test_sigma_in_file_units(steady_result):
    doc = report.params_document(steady_result)
    assert set(doc["sigma"]) == {"flow_lpm"}
    # SI m^3/s back to L/min (MODEL.md section 5: 1 L/min = 1/60000 m^3/s)
    assert doc["sigma"]["flow_lpm"] == pytest.approx(steady_result.sigma["flow_lpm"] * 60000.0, rel=1e-12)
    assert doc["sigma_units"] == {"flow_lpm": "L/min"} and doc["sigma_source"] == {"flow_lpm": "estimated"}


def test_covariance_block_matches_error_bars(steady_result):
    doc = report.params_document(steady_result)
    cov = doc["covariance"]
    assert cov["names"] == doc["free"] and cov["finite"] is True
    M = np.array(cov["matrix"])
    assert M.shape == (2, 2) and np.allclose(M, M.T) and np.all(np.linalg.eigvalsh(M) > 0)
    for i, name in enumerate(cov["names"]):
        tr = Transform.from_json(cov["transforms"][name])
        value = doc["parameters"][name]["value"]
        assert float(tr.to_value(cov["u_hat"][i])) == pytest.approx(value, rel=1e-12)
        # delta method for a log coordinate: se(p) = p se(u)
        assert tr.kind == "log"
        assert doc["parameters"][name]["stderr"] == pytest.approx(value * math.sqrt(M[i, i]), rel=1e-9)
    C = np.array(doc["correlation"]["matrix"])
    d = np.sqrt(np.diag(M))
    np.testing.assert_allclose(C, M / np.outer(d, d), rtol=1e-9)


def test_undetermined_parameter_written_as_null(undetermined_result):
    doc = _strict_json(json.dumps(report.params_document(undetermined_result), allow_nan=False))
    e = doc["parameters"]["C_d"]
    assert e["free"] is True and e["stderr"] is None
    assert e["ci95"] == [0.0, 1.0]  # the whole domain of the logit transform
    assert doc["covariance"]["finite"] is False
    assert any("C_d" in w for w in doc["warnings"])
    i = doc["correlation"]["names"].index("C_d")
    assert doc["correlation"]["matrix"][i][i] == 1.0
    md = report.markdown_report(undetermined_result, doc, [])
    assert "undetermined" in md and "C_d" in md.split("## Identifiability")[1]


def test_fitted_values_are_the_model_at_the_result(steady_result):
    fits = report.dataset_fits(steady_result)
    assert [f.slug for f in fits] == ["flow_vs_speed", "flow_vs_pressure"]
    for f in fits:
        c = f.dataset
        q = np.asarray(delivered_flow(c.eccentricity, c.pressure, c.speed, steady_result.params))
        np.testing.assert_allclose(f.fitted["flow_lpm"], q, rtol=1e-10, atol=1e-16)
        np.testing.assert_array_equal(f.measured["flow_lpm"], c.flow)


def test_steady_axis_is_the_varying_variable(tmp_path):
    assert report.steady_axis(load_dataset(STEADY[0])) == ("speed", True)
    assert report.steady_axis(load_dataset(STEADY[1])) == ("pressure", True)
    mixed = tmp_path / "mixed.csv"
    mixed.write_text("speed_rpm,pressure_bar,eccentricity_mm,flow_lpm\n"
                     "1000,0,0.2,0.1\n2000,30,0.2,0.2\n3000,10,0.2,0.3\n")
    assert report.steady_axis(load_dataset(mixed)) == ("pressure", False)  # larger relative spread
    flat = tmp_path / "flat.csv"
    flat.write_text("speed_rpm,pressure_bar,eccentricity_mm,flow_lpm\n3000,10,0.2,0.3\n3000,10,0.2,0.31\n")
    assert report.steady_axis(load_dataset(flat)) == ("row", False)


def test_plots_and_report(steady_result, tmp_path):
    files = report.write_outputs(steady_result, tmp_path, fixed={})
    names = [p.name for p in files.plots]
    assert names == ["fit_flow_vs_speed.png", "residuals_flow_vs_speed.png", "fit_flow_vs_pressure.png",
                     "residuals_flow_vs_pressure.png", "cost_history.png"]
    for p in files.plots:
        w, h = png_size(p.read_bytes())
        assert 600 <= w <= 2000 and 250 <= h <= 2000, (p.name, w, h)
    assert files.params_json == tmp_path / "params.json"
    _strict_json(files.params_json.read_text())
    md = files.report_md.read_text()
    for section in ("## Fitted parameters", "## Noise levels", "## Fit quality", "## Convergence",
                    "## Identifiability", "## Correlation"):
        assert section in md
    for name in names:
        assert f"]({name})" in md and (tmp_path / name).read_bytes().startswith(b"\x89PNG")
    for name in UNKNOWN_PARAMS:
        assert f"`{name}`" in md
    assert not list(tmp_path.glob(".*.tmp"))  # no temporary file left behind


def test_same_file_name_in_two_folders_gets_two_plots(tmp_path):
    for sub in ("a", "b"):
        (tmp_path / sub).mkdir()
        shutil.copy(STEADY[0], tmp_path / sub / "curve.csv")
    result = fit(load_datasets([tmp_path / "a" / "curve.csv", tmp_path / "b" / "curve.csv"]))
    assert [f.slug for f in report.dataset_fits(result)] == ["curve", "curve_2"]


def test_mixed_operating_points_plot(tmp_path):
    path = tmp_path / "mixed.csv"
    rng = np.random.default_rng(0)
    speed = np.array([800, 1500, 2200, 3000, 3800, 4500.0])
    pressure = np.array([10, 14, 12, 11, 13, 10.0])
    ecc = np.full(6, 0.2)
    p = Params()
    q = np.asarray(delivered_flow(ecc * 1e-3, pressure * 1e5, speed * 2 * np.pi / 60, p)) * 60000
    q = q + rng.normal(0, 0.003, 6)
    rows = "\n".join(f"{a},{b},{c},{float(d)!r}" for a, b, c, d in zip(speed, pressure, ecc, q))
    path.write_text("speed_rpm,pressure_bar,eccentricity_mm,flow_lpm\n" + rows + "\n")
    result = fit(load_datasets([path]))
    plot = fit_plots.steady_plot(result, report.dataset_fits(result)[0])
    assert plot.filename == "fit_mixed.png" and "flow vs speed" in plot.title
    png_size(plot.png)
    doc = report.params_document(result)
    q_file = doc["fit_quality"][0]
    assert q_file["rms_residual"] == pytest.approx(
        float(np.sqrt(np.mean((result.residuals_si["flow_lpm"] / CHANNEL_UNITS["flow_lpm"]) ** 2))), rel=1e-12)


def test_report_sections_in_order(steady_result):
    md = report.markdown_report(steady_result, report.params_document(steady_result), [])
    sections = [line for line in md.splitlines() if line.startswith("## ")]
    assert sections == ["## Fitted parameters", "## Noise levels", "## Fit quality", "## Residual diagnostics",
                        "## Convergence",
                        "## Identifiability", "## Correlation of the free parameters",
                        "## Measured against fitted, per file", "## Files"]
    assert md.startswith("# Parameter identification report\n") and md.endswith("\n")


def test_parameter_table(steady_result):
    doc = report.params_document(steady_result)
    lines = report.parameter_table(doc).splitlines()
    assert lines[0].split()[:2] == ["parameter", "value"]
    assert [line.split()[0] for line in lines[1:3]] == ["K_leak", "omega_c"]
    assert all(line.endswith(" free") for line in lines[1:3])
    assert lines[-2].startswith("noise: flow_lpm = ") and "(estimated)" in lines[-2]
    assert lines[-1].startswith("cost ") and "converged" in lines[-1]
