"""params.json, report.md and the plots of a fit on real bench data (issue 13): the nuisance
block, the loss, the down-weighted samples and the residual diagnostics
(`identification.report.fit_document`, `fit_markdown`, `fit_plots`).

The fits are of the steady flow curves of data/ (no simulation: about 2 s each) with a
flow-meter offset per file and one spike each; the traces' plots are exercised end to end in
tests/cli/test_cli_fit_bench.py.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

from identification.data.csv_files import CHANNEL_UNITS, load_datasets
from identification.fit.result import InitialStateEstimate
from identification.fit.stages import fit
from identification.report import fit as report
from identification.report import fit_document, fit_plots
from ieha_jax import delivered_flow

DATA = Path(__file__).resolve().parents[2] / "data"
STEADY = [DATA / "flow_vs_speed.csv", DATA / "flow_vs_pressure.csv"]
OFFSETS_LPM = {"flow_vs_speed.csv": 0.02, "flow_vs_pressure.csv": -0.015}
"""Flow-meter offsets per file [L/min] (data/'s noise is 0.003 L/min)."""
SPIKE_LPM = 0.12
"""One spike per file [L/min], 40 noise levels."""


def _strict(doc: dict) -> dict:
    def reject(name):
        raise AssertionError(f"non-finite number {name} in the JSON")
    return json.loads(json.dumps(doc, allow_nan=False), parse_constant=reject)


def _bench_datasets():
    out = []
    for k, d in enumerate(load_datasets(STEADY)):
        flow = np.array(d.flow, dtype=float) + OFFSETS_LPM[Path(d.path).name] * CHANNEL_UNITS["flow_lpm"]
        flow[3 + 4 * k] += SPIKE_LPM * CHANNEL_UNITS["flow_lpm"]
        out.append(dataclasses.replace(d, flow=flow))
    return out


@pytest.fixture(scope="module")
def bench_result():
    return fit(_bench_datasets(), offsets=("flow_lpm",), loss="huber")


@pytest.fixture(scope="module")
def plain_result():
    return fit(_bench_datasets())


def test_nuisance_block_has_each_files_offset_in_file_units(bench_result):
    doc = _strict(report.params_document(bench_result, command=["ieha", "fit"]))
    assert list(doc["nuisance"]) == ["flow_vs_speed.csv", "flow_vs_pressure.csv"]
    for name, entries in doc["nuisance"].items():
        e = entries["offset_flow_lpm"]
        assert set(e) == {"value", "stderr", "ci95", "unit"} and e["unit"] == "L/min"
        # the offsets of two files differ by 0.035 L/min; their mean is confounded with K_leak's
        # level, so compare the difference, which the data determine
        assert e["stderr"] > 0 and e["ci95"][0] < e["value"] < e["ci95"][1]
    speed, pressure = (doc["nuisance"][n]["offset_flow_lpm"] for n in OFFSETS_LPM)
    diff_se = float(np.hypot(speed["stderr"], pressure["stderr"]))
    assert abs((speed["value"] - pressure["value"]) - 0.035) < 4 * diff_se


def test_loss_down_weighted_counts_and_quiet_diagnostics(bench_result):
    doc = _strict(report.params_document(bench_result))
    assert doc["loss"]["name"] == "huber" and doc["loss"]["scale"] == pytest.approx(1.345)
    assert "huber" in doc["cost_definition"]
    for d in doc["datasets"]:
        assert d["down_weighted"]["flow_lpm"] >= 1, d
    assert [q["down_weighted"] for q in doc["fit_quality"]] == [d["down_weighted"]["flow_lpm"]
                                                                for d in doc["datasets"]]
    entries = doc["diagnostics"]["entries"]
    assert [(e["file"], e["channel"]) for e in entries] == [(n, "flow_lpm") for n in OFFSETS_LPM]
    assert all("outliers" in e["remedied"] and not e["warned"] for e in entries), entries
    assert doc["diagnostics"]["warnings"] == []
    assert doc["warnings"] == list(bench_result.uncertainty.warnings)


def test_plain_fit_warns_about_the_spikes_and_keeps_the_old_keys(plain_result):
    doc = _strict(report.params_document(plain_result))
    assert doc["nuisance"] == {} and doc["loss"] == {"name": "l2", "scale": None,
                                                      "scale_unit": "noise levels (sigma)",
                                                      "down_weighted_below": 0.5}
    assert doc["cost_definition"] == "0.5 * sum(((prediction - measurement) / sigma_channel)^2)"
    sentences = doc["diagnostics"]["warnings"]
    for name in OFFSETS_LPM:
        assert any(s.startswith(f"{name}, flow_lpm:") and "try --loss huber" in s for s in sentences), sentences
    assert doc["warnings"][-len(sentences):] == sentences
    md = fit_document_markdown(plain_result, doc)
    assert "## Residual diagnostics" in md and "try --loss huber" in md
    assert "## Sensor offsets and initial states" not in md and "## Loss" not in md
    assert "from the residual diagnostics" in md


def fit_document_markdown(result, doc):
    return report.markdown_report(result, doc, [])


def test_markdown_has_the_nuisance_loss_and_diagnostics_sections(bench_result):
    doc = _strict(report.params_document(bench_result, command=["ieha", "fit"]))
    md = fit_document_markdown(bench_result, doc)
    order = [md.index(h) for h in ("## Noise levels", "## Sensor offsets and initial states", "## Loss",
                                   "## Fit quality", "## Residual diagnostics", "## Convergence")]
    assert order == sorted(order)
    assert "| file | quantity | value | std. error | 95 % interval | unit |" in md
    assert "| `flow_vs_speed.csv` | `offset_flow_lpm` |" in md
    assert "| file | channel | samples | down-weighted | share |" in md
    assert "median absolute residual" in md  # the robust noise estimate is described
    assert "**Bench-data remedies**: sensor offsets fitted for flow_lpm" in md and "huber loss" in md


def test_initial_states_go_into_the_nuisance_block_and_the_report(bench_result):
    states = (InitialStateEstimate(1, "initial_E", 1.2e-4, 3e-6, "m"),
              InitialStateEstimate(1, "initial_P_v", -2.0e5, 4e3, "Pa"))
    result = dataclasses.replace(bench_result, initial_state="fit", initial_states=states)
    doc = _strict(report.params_document(result))
    entry = doc["nuisance"]["flow_vs_pressure.csv"]
    assert list(entry) == ["offset_flow_lpm", "initial_E", "initial_P_v"]
    assert entry["initial_P_v"] == {"value": -2.0e5, "stderr": 4e3, "unit": "Pa",
                                    "ci95": pytest.approx([-2.0e5 - 1.96 * 4e3, -2.0e5 + 1.96 * 4e3], rel=1e-3)}
    md = fit_document_markdown(result, doc)
    assert "| `flow_vs_pressure.csv` | `initial_E` | 0.00012 | 3e-06 |" in md
    assert "each trace's initial state fitted" in md
    text = fit_document.nuisance_table(doc)
    assert "initial_P_v" in text and "offset_flow_lpm" in text and "loss huber" in text


def test_fitted_curves_include_the_offset_and_plots_mark_down_weighted(bench_result):
    fits = fit_document.dataset_fits(bench_result)
    for f, o in zip(fits, bench_result.offsets):
        assert f.offsets == {"flow_lpm": pytest.approx(o.value)}
        c = f.dataset
        model = np.asarray(delivered_flow(c.eccentricity, c.pressure, c.speed, bench_result.params))
        # fitted = measured + residual = the model as the flow meter reads it
        np.testing.assert_allclose((f.fitted["flow_lpm"] - model) / CHANNEL_UNITS["flow_lpm"], o.value, atol=1e-9)
        assert fit_plots._fitted_label(f, "flow_lpm").startswith("fitted model + sensor offset ")
        assert int(np.sum(f.down_weighted("flow_lpm"))) >= 1
    plots = fit_plots.make_plots(bench_result)
    assert [p.filename for p in plots][:2] == ["fit_flow_vs_speed.png", "residuals_flow_vs_speed.png"]
    assert all(p.png[:8] == b"\x89PNG\r\n\x1a\n" for p in plots)


def test_down_weighted_note_only_for_a_robust_fit(bench_result, plain_result):
    from matplotlib.figure import Figure

    ax = Figure().subplots()
    robust = fit_document.dataset_fits(bench_result)[0]
    r = robust.residual["flow_lpm"]
    note = fit_plots._mark_down_weighted(ax, robust, "flow_lpm", np.arange(r.size), r)
    n = int(np.sum(robust.down_weighted("flow_lpm")))
    assert f"{n} sample" in note and "down-weighted" in note
    assert ax.get_legend_handles_labels()[1] == [f"down-weighted by the robust loss ({n})"]
    plain = fit_document.dataset_fits(plain_result)[0]
    assert fit_plots._mark_down_weighted(ax, plain, "flow_lpm", np.arange(r.size), r) == ""
    assert plain.offsets == {} and fit_plots._fitted_label(plain, "flow_lpm") == "fitted model"


def test_an_undetermined_offset_is_written_as_null_and_read_as_undetermined(bench_result):
    import math

    from identification.fit.result import OffsetEstimate

    result = dataclasses.replace(bench_result, offsets=(OffsetEstimate(0, "flow_lpm", 0.01, math.inf),))
    doc = _strict(report.params_document(result))
    assert doc["nuisance"]["flow_vs_speed.csv"]["offset_flow_lpm"] == {
        "value": 0.01, "stderr": None, "ci95": [None, None], "unit": "L/min"}
    assert "| `flow_vs_speed.csv` | `offset_flow_lpm` | 0.01 | inf | undetermined | L/min |" in \
        fit_document_markdown(result, doc)
    assert "[-inf, inf]" in fit_document.nuisance_table(doc)
