"""Residual diagnostics (identification/uncertainty/diagnostics.py, issue 13 item 4): each defect of realistic
size fires its sentence (file, channel, flag), clean white noise stays quiet, remedied defects
stay quiet, and one defect does not pass for another. Synthetic residual arrays, numpy only."""

import re

import numpy as np
import pytest

from identification.uncertainty.diagnostics import (ALPHA, ChannelResiduals, Diagnostics, Remedies, chi2_sf,
                                                    diagnose, diagnose_channel, f_sf, ljung_box_p,
                                                    t_two_sided_p)
from identification.report.diagnostics import diagnostics_markdown

NOISE = {"flow_lpm": 0.2, "y_mm": 0.01, "p_bar": 0.05, "e_mm": 0.002}
"""Noise levels of the channels [file units], as on the bench."""
SEEDS = range(20)


def _trace_time(rng):
    """A trace's sample times: 500-3000 samples at 2, 5 or 10 kHz."""
    n = int(rng.integers(500, 3001))
    return np.arange(n) / float(rng.choice([2000.0, 5000.0, 10000.0]))


def _ml_sigma(r):
    """The maximum-likelihood noise level of one file: it absorbs part of any misfit."""
    return float(np.sqrt(np.mean(r ** 2)))


def _clean_fit(seed):
    """The file-channel mix of a fit: 2 steady curves (flow_lpm, 10-40 rows) and 2 traces
    (y_mm, p_bar, e_mm) of white Gaussian residuals; sigma as the fit estimates it."""
    rng = np.random.default_rng(seed)
    channels = []
    for i in range(2):
        r = rng.normal(0.0, NOISE["flow_lpm"], int(rng.integers(10, 41)))
        channels.append(ChannelResiduals(f"curve_{i}.csv", "flow_lpm", r, _ml_sigma(r)))
    for i in range(2):
        t = _trace_time(rng)
        for ch in ("y_mm", "p_bar", "e_mm"):
            r = rng.normal(0.0, NOISE[ch], t.size)
            channels.append(ChannelResiduals(f"step_{i}.csv", ch, r, _ml_sigma(r), time=t))
    return channels


def _with_offset(seed, channel, size):
    rng = np.random.default_rng(seed)
    t = _trace_time(rng)
    r = rng.normal(0.0, NOISE[channel], t.size) + size * rng.choice([-1.0, 1.0])
    return ChannelResiduals("valve_step.csv", channel, r, _ml_sigma(r), time=t)


def _with_spikes(seed, channel="p_bar"):
    """0.3 % of the samples (at least one) shifted by 30-60 sigma, either sign; and the same noise clean."""
    rng = np.random.default_rng(seed)
    t = _trace_time(rng)
    clean = rng.normal(0.0, NOISE[channel], t.size)
    k = max(1, round(0.003 * t.size))
    spiky = clean.copy()
    spiky[rng.choice(t.size, k, replace=False)] += rng.uniform(30, 60, k) * NOISE[channel] * rng.choice([-1, 1], k)
    return (ChannelResiduals("spiky.csv", channel, spiky, _ml_sigma(spiky), time=t),
            ChannelResiduals("spiky.csv", channel, clean, NOISE[channel], time=t))


def _late_start(seed, channel="p_bar", amplitude=10.0, tau=5e-3, freq=0.0):
    """White noise plus the misfit of a simulation from rest on a recording that starts late:
    a transient of ``amplitude`` sigma decaying with ``tau`` [s], oscillating at ``freq`` [Hz]."""
    rng = np.random.default_rng(seed)
    t = _trace_time(rng)
    transient = amplitude * NOISE[channel] * np.exp(-t / tau) * np.cos(2 * np.pi * freq * t)
    r = rng.normal(0.0, NOISE[channel], t.size) + transient
    return ChannelResiduals("late.csv", channel, r, _ml_sigma(r), time=t)


def _only(d: Diagnostics):
    assert len(d.entries) == 1
    return d.entries[0]


# --------------------------------------------------------------------------------------
# The distributions against scipy (a development dependency)
# --------------------------------------------------------------------------------------
def test_p_values_match_scipy():
    st = pytest.importorskip("scipy.stats")
    for x, dof in [(0.1, 1), (30, 10), (200, 2), (2.0, 6.6), (120, 100), (40, 3.5)]:
        assert chi2_sf(x, dof) == pytest.approx(st.chi2.sf(x, dof), rel=1e-9)
    for t, dof in [(3, 5), (10, 9), (0.5, 3), (4.78, 9), (3.3, 2000)]:
        assert t_two_sided_p(t, dof) == pytest.approx(2 * st.t.sf(t, dof), rel=1e-9)
    for x, d1, d2 in [(2, 5, 100), (1.1, 500, 1500), (30, 8, 2000), (0.3, 1.7, 300)]:
        assert f_sf(x, d1, d2) == pytest.approx(st.f.sf(x, d1, d2), rel=1e-9)


def test_short_series_ljung_box_is_exact():
    """The permutation test of short series holds its level (the chi-square one does not)."""
    rng = np.random.default_rng(5)
    p = np.array([ljung_box_p(x - x.mean(), 2) for x in rng.normal(size=(400, 12))])
    assert np.mean(p < 0.05) < 0.05 + 3 * np.sqrt(0.05 * 0.95 / 400)  # 3 binomial SE above nominal


# --------------------------------------------------------------------------------------
# Clean data stay quiet
# --------------------------------------------------------------------------------------
def test_clean_data_false_alarms_at_most_one_file_channel_in_20():
    fired = total = 0
    for seed in SEEDS:
        d = diagnose(_clean_fit(seed))
        total += len(d.entries)
        fired += sum(bool(e["fired"]) for e in d.entries)
        assert len(d.warnings) == sum(len(e["warned"]) for e in d.entries)
    assert total == 8 * len(SEEDS)
    assert fired <= total / 20, f"{fired} of {total} clean file-channels fired a check"


def test_entries_are_json_ready():
    import json

    d = diagnose(_clean_fit(0))
    json.dumps(d.to_json(), allow_nan=False)
    curve, trace = d.entries[0], d.entries[2]
    assert curve["kind"] == "curve" and curve["start_p"] is None and curve["n"] >= 10
    assert trace["kind"] == "trace" and 0.0 <= trace["start_p"] <= 1.0
    for key in ("n", "mean", "mean_se", "mean_z", "r1", "corr_p", "error_bar_factor", "n_outliers", "fired"):
        assert key in trace


# --------------------------------------------------------------------------------------
# Each defect fires its sentence, naming file, channel and flag
# --------------------------------------------------------------------------------------
@pytest.mark.parametrize("channel, size", [("p_bar", 0.1), ("p_bar", 0.15), ("e_mm", 0.01)])
def test_offset_fires_bias_not_correlation(channel, size):
    for seed in SEEDS:
        d = diagnose([_with_offset(seed, channel, size)])
        e = _only(d)
        assert e["fired"] == ["bias"], e
        assert abs(e["mean_z"]) > 20
        (w,) = d.warnings
        assert w.startswith(f"valve_step.csv, {channel}: the residuals have a mean of")
        assert f"--offsets {channel}" in w


def test_bias_sentence_reads_as_in_the_issue():
    rng = np.random.default_rng(1)
    r = rng.normal(0.0, 0.05, 2000) + 0.148
    (w,) = diagnose([ChannelResiduals("valve_step.csv", "p_bar", r, 0.155, time=np.arange(2000) / 5e3)]).warnings
    assert w.startswith("valve_step.csv, p_bar: the residuals have a mean of 0.14")
    assert " bar (z = " in w and w.endswith("a sensor offset? try --offsets p_bar")


def test_spikes_fire_outliers_not_bias_or_correlation():
    for seed in SEEDS:
        spiky, clean = _with_spikes(seed)
        d = diagnose([spiky])
        e, e_clean = _only(d), _only(diagnose([clean]))
        assert e["fired"] == ["outliers"], e
        assert e["n_outliers"] == max(1, round(0.003 * spiky.residuals.size))
        # Spikes leave the bias and correlation statistics where the clean noise had them.
        assert e["mean_z"] == pytest.approx(e_clean["mean_z"], abs=0.3)
        assert e["r1"] == pytest.approx(e_clean["r1"], abs=0.02)
        (w,) = d.warnings
        assert w.startswith("spiky.csv, p_bar: ") and re.search(r"beyond 5(\.1)? sigma", w) and "--loss huber" in w
        assert e["outlier_sigmas"] == pytest.approx(5.0, abs=0.13)  # 5 + 60 / n, n >= 500


@pytest.mark.parametrize("amplitude, tau, freq", [(10.0, 5e-3, 0.0), (20.0, 10e-3, 100.0), (5.0, 3e-3, 0.0)])
def test_late_start_fires_start_and_not_its_consequences(amplitude, tau, freq):
    for seed in SEEDS:
        c = _late_start(seed, amplitude=amplitude, tau=tau, freq=freq)
        whole = diagnose_channel(ChannelResiduals(c.file, c.channel, c.residuals, c.sigma))[0]
        d = diagnose([c])
        e = _only(d)
        assert e["fired"] == ["start"], e
        assert e["from_sample"] == c.residuals.size // 2
        assert e["n_analysed"] == c.residuals.size - e["from_sample"]
        w = d.warnings[0]
        assert w.startswith("late.csv, p_bar: the first ") and "--initial-state fit" in w
        if amplitude >= 10:
            # Without the start check's priority the transient would pass for another defect.
            assert {"bias", "correlation", "outliers"} & set(whole["fired"])


def test_start_misfit_is_found_on_every_channel_of_a_late_trace():
    for ch in ("y_mm", "p_bar", "e_mm"):
        d = diagnose([_late_start(3, channel=ch, amplitude=15.0, tau=8e-3)])
        assert _only(d)["fired"] == ["start"]
        assert d.warnings[0].startswith(f"late.csv, {ch}: ")


def test_correlated_misfit_fires_correlation_with_its_factor():
    """A misfit smooth in time (AR(1), r1 = 0.8) throughout: the error bars are optimistic x ~3."""
    rng = np.random.default_rng(2)
    n = 2000
    r = np.zeros(n)
    shocks = rng.normal(0.0, 0.05 * np.sqrt(1 - 0.8 ** 2), n)
    for i in range(1, n):
        r[i] = 0.8 * r[i - 1] + shocks[i]
    d = diagnose([ChannelResiduals("slow.csv", "y_mm", r, _ml_sigma(r), time=np.arange(n) / 2e3)])
    e = _only(d)
    assert "correlation" in e["fired"] and "start" not in e["fired"]
    assert e["error_bar_factor"] == pytest.approx(3.0, rel=0.15)  # r1 from 2000 samples: SE ~0.015
    w = [s for s in d.warnings if "correlated" in s][0]
    assert w.startswith("slow.csv, y_mm: the residuals are correlated")
    assert f"factor of about {e['error_bar_factor']:.1f}" in w


def test_persisting_offset_after_a_late_start_is_still_reported():
    c = _late_start(4, amplitude=10.0)
    shifted = ChannelResiduals(c.file, c.channel, c.residuals + 0.12, c.sigma, time=c.time)
    d = diagnose([shifted])
    assert _only(d)["fired"] == ["bias", "start"]
    assert "after its start misfit" in d.warnings[1] and "--offsets p_bar" in d.warnings[1]


# --------------------------------------------------------------------------------------
# Remedied defects stay quiet (their statistics are still reported)
# --------------------------------------------------------------------------------------
def test_remedied_defects_stay_quiet():
    offset = _with_offset(0, "p_bar", 0.12)
    spiky, _ = _with_spikes(0)
    late = _late_start(0)
    remedies = Remedies(offsets=frozenset({"p_bar"}), loss="huber", initial_state="fit")
    d = diagnose([offset, spiky, late], remedies)
    assert d.warnings == []
    assert [e["remedied"] for e in d.entries] == [["bias"], ["outliers"], ["start"]]
    assert abs(d.entries[0]["mean_z"]) > 20
    # An offset remedy covers only its channel.
    e_offset = _with_offset(0, "e_mm", 0.01)
    assert len(diagnose([e_offset], Remedies(offsets=frozenset({"p_bar"}))).warnings) == 1


def test_robust_loss_weights_count_as_the_outlier_remedy():
    spiky, _ = _with_spikes(1)
    weights = np.where(np.abs(spiky.residuals) > 0.5, 0.01, 1.0)
    c = ChannelResiduals(spiky.file, spiky.channel, spiky.residuals, spiky.sigma, spiky.time, weights)
    d = diagnose([c])
    assert d.warnings == [] and _only(d)["remedied"] == ["outliers"]
    assert _only(d)["n_downweighted"] == _only(d)["n_outliers"]


# --------------------------------------------------------------------------------------
# Steady curves: few rows, no time
# --------------------------------------------------------------------------------------
def test_steady_curves_work_with_few_rows():
    rng = np.random.default_rng(7)
    r = rng.normal(0.0, 0.2, 12)
    e = _only(diagnose([ChannelResiduals("curve.csv", "flow_lpm", r, 0.2)]))
    assert e["fired"] == [] and e["start_p"] is None and e["n"] == 12
    spiked = r.copy()
    spiked[5] += 8.0  # 40 sigma
    d = diagnose([ChannelResiduals("curve.csv", "flow_lpm", spiked, _ml_sigma(spiked))])
    assert _only(d)["fired"] == ["outliers"]
    assert d.warnings[0].startswith("curve.csv, flow_lpm: 1 residual lies beyond 10 sigma")  # 5 + 60 / 12
    shifted = diagnose([ChannelResiduals("curve.csv", "flow_lpm", r + 1.0, _ml_sigma(r + 1.0))])
    assert _only(shifted)["fired"] == ["bias"] and "--offsets flow_lpm" in shifted.warnings[0]


def test_too_few_or_non_finite_residuals():
    d = diagnose([ChannelResiduals("tiny.csv", "flow_lpm", np.array([0.1, -0.2, np.nan]), 0.2)])
    e = _only(d)
    assert e["n"] == 2 and e["fired"] == [] and d.warnings == []
    flat = _only(diagnose([ChannelResiduals("flat.csv", "flow_lpm", np.zeros(20), 0.2)]))
    assert flat["fired"] == []
    no_sigma = _only(diagnose([ChannelResiduals("c.csv", "flow_lpm", np.random.default_rng(0).normal(size=20),
                                                float("nan"))]))
    assert no_sigma["sigma"] is None and no_sigma["mean_in_sigma"] is None and no_sigma["fired"] == []


def test_unit_labels_agree_with_the_data_module():
    from identification.data.csv_files import CHANNEL_UNIT_LABELS
    from identification.uncertainty.diagnostics import UNIT_LABELS

    assert UNIT_LABELS == CHANNEL_UNIT_LABELS


# --------------------------------------------------------------------------------------
# The report section
# --------------------------------------------------------------------------------------
def test_markdown_has_table_and_sentences():
    spiky, _ = _with_spikes(2)
    d = diagnose([_with_offset(2, "p_bar", 0.12), spiky], Remedies(loss="huber"))
    md = diagnostics_markdown(d)
    assert md.startswith("## Residual diagnostics")
    assert "| File | Channel | n |" in md and "| valve_step.csv | p_bar |" in md
    assert "**bias**" in md and "(outliers)" in md
    assert f"- {d.warnings[0]}" in md and len(d.warnings) == 1
    late = _late_start(2)
    assert f"| {late.residuals.size - late.residuals.size // 2} of {late.residuals.size} |" in (
        diagnostics_markdown(diagnose([late])))
    quiet = diagnostics_markdown(diagnose(_clean_fit(1)[:2]))
    assert "No check warns" in quiet
    assert ALPHA == 1e-3


# --------------------------------------------------------------------------------------
# fit_diagnostics: from a FitResult (steady curves of data/: a fit of about 2 s, no simulation)
# --------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def spiky_curves():
    import dataclasses
    from pathlib import Path

    from identification.data.csv_files import CHANNEL_UNITS, load_datasets

    data = Path(__file__).resolve().parents[2] / "data"
    curves = load_datasets([data / "flow_vs_speed.csv", data / "flow_vs_pressure.csv"])
    flow = np.array(curves[0].flow, dtype=float)
    flow[4] += 0.12 * CHANNEL_UNITS["flow_lpm"]  # 40 noise levels
    return [dataclasses.replace(curves[0], flow=flow), curves[1]]


def _model_flow_lpm(curve, params):
    from ieha_jax import delivered_flow

    return np.asarray(delivered_flow(curve.eccentricity, curve.pressure, curve.speed, params)) * 60000.0


def test_fit_diagnostics_residuals_are_measured_minus_predicted_in_file_units(spiky_curves):
    from identification.uncertainty.diagnostics import fit_channels, fit_diagnostics, fit_remedies
    from identification.fit.stages import fit

    result = fit(spiky_curves)
    channels = fit_channels(result)
    assert [(c.file, c.channel, c.time, c.weights) for c in channels] == [
        ("flow_vs_speed.csv", "flow_lpm", None, None), ("flow_vs_pressure.csv", "flow_lpm", None, None)]
    for c, curve in zip(channels, spiky_curves):
        measured = np.asarray(curve.flow) * 60000.0
        np.testing.assert_allclose(c.residuals, measured - _model_flow_lpm(curve, result.params), atol=1e-12)
        assert c.sigma == pytest.approx(result.sigma["flow_lpm"] * 60000.0)
    assert channels[0].residuals[4] > 0.1  # the spike reads high: measured above the model
    assert fit_remedies(result) == Remedies()
    d = fit_diagnostics(result)
    assert [e["file"] for e in d.entries] == ["flow_vs_speed.csv", "flow_vs_pressure.csv"]
    assert len(d.warnings) == 1 and d.warnings[0].startswith("flow_vs_speed.csv, flow_lpm: 1 residual lies")
    assert "try --loss huber" in d.warnings[0]


def test_fit_diagnostics_carry_the_robust_weights_and_the_remedies(spiky_curves):
    from identification.uncertainty.diagnostics import fit_channels, fit_diagnostics, fit_remedies
    from identification.fit.stages import fit
    from identification.fit.residual_model import DOWN_WEIGHTED

    result = fit(spiky_curves, offsets=("flow_lpm",), loss="huber")
    channels = fit_channels(result)
    weights = np.concatenate([c.weights for c in channels])
    np.testing.assert_array_equal(weights, result.sample_weights)
    assert channels[0].weights[4] < DOWN_WEIGHTED
    # the offsets are removed from the residuals: each file's weighted mean residual is 0
    for c in channels:
        assert abs(np.sum(c.weights * c.residuals) / np.sum(c.weights)) < 1e-9 * c.sigma
    assert fit_remedies(result) == Remedies(offsets=frozenset({"flow_lpm"}), loss="huber", initial_state="rest")
    d = fit_diagnostics(result)
    assert d.warnings == []
    assert d.entries[0]["n_downweighted"] >= 1 and "outliers" in d.entries[0]["remedied"]


def test_a_gross_misfit_of_a_trace_points_at_the_start_state():
    """A trace the fit does not follow at all (residuals a slow wave 20x the noise, as a
    late start that wrecks a plain fit leaves them) suggests --initial-state fit, unless
    it is in use."""
    rng = np.random.default_rng(7)
    t = np.arange(2000) / 1e4
    r = 0.05 * (20 * np.sin(2 * np.pi * 7 * t) + rng.standard_normal(t.size))
    ch = ChannelResiduals("late.csv", "p_bar", r, 0.05 * 20, time=t)
    text = " ".join(diagnose([ch]).warnings)
    assert "late.csv, p_bar" in text and "--initial-state fit" in text
    text_fitted = " ".join(diagnose([ch], Remedies(initial_state="fit")).warnings)
    assert "--initial-state fit" not in text_fitted and "no flag fixes this" in text_fitted


# --- the lag check (issue 26, item 4) ------------------------------------------------------

def _pressure_like(t):
    """A model prediction with fast edges and a slow swing [bar]: a valve step at 5 ms ringing
    down, and a 20 Hz sine."""
    step = np.where(t >= 0.005, 1.0, 0.0) * (1 - np.exp(-np.clip(t - 0.005, 0, None) / 4e-4)
                                            * np.cos(2 * np.pi * 800 * np.clip(t - 0.005, 0, None)))
    return 5.0 * step + 3.0 * np.sin(2 * np.pi * 20 * t)


def _lagged_channel(seed, tau=3e-4, late=False, spikes=False):
    """A trace whose column is the prediction through a first-order lag (or, ``late``, a late
    start's misfit; ``spikes``, spikes) plus noise: residuals measured - predicted."""
    from ieha_jax import first_order_lag

    rng = np.random.default_rng(seed)
    t = np.arange(1000) / 1e4
    pred = _pressure_like(t)
    meas = np.asarray(first_order_lag(t, pred, tau)) if tau else pred.copy()
    meas = meas + rng.normal(0.0, NOISE["p_bar"], t.size)
    if late:
        meas += 10 * NOISE["p_bar"] * np.exp(-t / 5e-3)
    if spikes:
        k = rng.choice(t.size, 4, replace=False)
        meas[k] += 40 * NOISE["p_bar"]
    r = meas - pred
    return ChannelResiduals("step.csv", "p_bar", r, _ml_sigma(r), time=t, predicted=pred)


def test_a_sensor_lag_is_named_and_not_taken_for_a_late_start_or_spikes():
    d = diagnose([_lagged_channel(s) for s in range(5)])
    for e in d.entries:
        assert "lag" in e["warned"] and "start" not in e["fired"] and "outliers" not in e["fired"], e["fired"]
        # The best lag of the grid (31 values over 3 decades: 26 % apart): within one step.
        assert e["lag_s"] == pytest.approx(3e-4, rel=0.3)
    assert sum("--sensor-lag p_bar" in w for w in d.warnings) == 5
    assert not any("--initial-state fit" in w or "--loss huber" in w for w in d.warnings)


def test_a_late_start_and_spikes_are_not_called_a_lag():
    late = diagnose([_lagged_channel(s, tau=0.0, late=True) for s in range(5)])
    assert all("start" in e["warned"] and "lag" not in e["fired"] for e in late.entries)
    spiky = diagnose([_lagged_channel(s, tau=0.0, spikes=True) for s in range(5)])
    assert all("outliers" in e["warned"] and "lag" not in e["fired"] for e in spiky.entries)


def test_no_lag_no_lag_warning_and_a_modelled_lag_stays_quiet():
    clean = diagnose([_lagged_channel(s, tau=0.0) for s in range(10)])
    assert not any("lag" in e["fired"] for e in clean.entries) and not clean.warnings
    d = diagnose([_lagged_channel(0)], Remedies(sensor_lags=frozenset({"p_bar"})))
    assert "lag" in d.entries[0]["remedied"] and not any("--sensor-lag" in w for w in d.warnings)


# --- a channel with missing samples (issue 38) -------------------------------------------

def _ar1(rng, n, rho, sigma):
    e = rng.normal(0.0, sigma * np.sqrt(1 - rho ** 2), n)
    x = np.empty(n)
    x[0] = rng.normal(0.0, sigma)
    for k in range(1, n):
        x[k] = rho * x[k - 1] + e[k]
    return x


def test_the_lag_1_correlation_of_a_channel_with_gaps_counts_neighbours_on_its_grid():
    """AR(1) residuals (rho 0.6) with 30 % of the samples missing at random: counted on the
    channel's grid r1 is 0.6; the series of samples present read as neighbours would give
    about 0.7 * 0.6 + 0.3 * 0.36 = 0.53."""
    rng = np.random.default_rng(5)
    t = np.arange(3000) / 10_000.0
    r = _ar1(rng, t.size, 0.6, NOISE["p_bar"])
    keep = np.flatnonzero(rng.random(t.size) > 0.3)
    entry, _ = diagnose_channel(ChannelResiduals("step.csv", "p_bar", r[keep], _ml_sigma(r), time=t[keep],
                                                 positions=keep))
    assert entry["n"] == keep.size and entry["grid_step"] == 1
    assert entry["grid_gaps"] == keep[-1] - keep[0] + 1 - keep.size  # the grid's slots missing within the trace
    assert entry["r1"] == pytest.approx(0.6, abs=0.04)
    assert "correlation" in entry["fired"]


def test_white_residuals_with_gaps_raise_no_alarm():
    alarms = 0
    for seed in SEEDS:
        rng = np.random.default_rng(seed)
        t = _trace_time(rng)
        r = rng.normal(0.0, NOISE["y_mm"], t.size)
        keep = np.flatnonzero(rng.random(t.size) > 0.2)
        entry, sentences = diagnose_channel(ChannelResiduals("step.csv", "y_mm", r[keep], _ml_sigma(r),
                                                             time=t[keep], predicted=np.zeros(keep.size),
                                                             positions=keep))
        alarms += bool(sentences)
    assert alarms <= 1


def test_a_channel_on_every_5th_row_is_checked_as_the_regular_series_it_is():
    rng = np.random.default_rng(2)
    t = np.arange(2000) / 10_000.0
    rows = np.arange(0, t.size, 5)
    r = _ar1(rng, rows.size, 0.3, NOISE["e_mm"])
    gappy, _ = diagnose_channel(ChannelResiduals("s.csv", "e_mm", r, _ml_sigma(r), time=t[rows], positions=rows))
    plain, _ = diagnose_channel(ChannelResiduals("s.csv", "e_mm", r, _ml_sigma(r), time=t[rows]))
    assert gappy.pop("grid_step") == 5 and gappy.pop("grid_gaps") == 0
    assert gappy == plain


def test_a_correlation_without_neighbours_is_skipped_and_said():
    """Every other sample missing but the last: the grid is the file's, and two samples
    present are neighbours once: nothing to correlate."""
    rng = np.random.default_rng(1)
    rows = np.append(np.arange(0, 398, 2), 399)
    r = rng.normal(0.0, NOISE["p_bar"], rows.size)
    entry, _ = diagnose_channel(ChannelResiduals("s.csv", "p_bar", r, _ml_sigma(r), time=rows / 1e4,
                                                 positions=rows))
    assert entry["skipped"] == ["correlation"] and entry["corr_p"] is None and "correlation" not in entry["fired"]
    text = diagnostics_markdown(diagnose([ChannelResiduals("s.csv", "p_bar", r, _ml_sigma(r), time=rows / 1e4,
                                                           positions=rows)]))
    assert "correlation check skipped" in text


def test_a_misfit_is_put_on_the_variant_found_or_said_to_be_covered_by_none():
    """Issue 36: where the score tests find a mechanism variant, a correlated misfit points
    to it and not to a late start or an offset (which cannot fix a missing mechanism);
    where they find none, the warning says that no variant covers it."""
    rng = np.random.default_rng(7)
    t = np.arange(2000) / 1e4
    r = 0.05 * (20 * np.sin(2 * np.pi * 7 * t) + rng.standard_normal(t.size))
    ch = ChannelResiduals("sweep.csv", "p_bar", r, 0.05 * 20, time=t)
    found = " ".join(diagnose([ch], Remedies(variants_tested=("stribeck", "fill_exponent"),
                                             variants_found=("stribeck",))).warnings)
    assert "try --mechanisms stribeck" in found
    assert "--initial-state fit" not in found and "--offsets" not in found
    steady = ChannelResiduals("curve.csv", "flow_lpm", 0.01 * np.sin(np.linspace(0, 3, 40)) +
                              1e-4 * rng.standard_normal(40), 0.01)
    none = " ".join(diagnose([steady], Remedies(variants_tested=("turbulent_leak", "fill_exponent"))).warnings)
    assert "no mechanism variant covers it (the score tests of turbulent_leak, fill_exponent find none)" in none


def test_with_a_mechanism_found_the_offset_and_late_start_remedies_wait():
    """Issue 35, item 3: where the score tests name a missing mechanism, a channel whose
    mean and start checks fire (a misfit biases both) gets one sentence: the mechanism to
    try, and those checks deferred until it is fitted, not `--offsets` or
    `--initial-state fit` offered as cures; without a mechanism found, they are offered."""
    rng = np.random.default_rng(3)
    t = np.arange(3000) / 1e4
    r = 0.05 * (3.0 + 4.0 * np.exp(-t / 0.004) + rng.standard_normal(t.size))
    ch = ChannelResiduals("step.csv", "p_bar", r, 0.05, time=t)
    plain = diagnose([ch], Remedies(variants_tested=("stribeck",))).warnings
    assert any("try --offsets p_bar" in w for w in plain) and any("try --initial-state fit" in w for w in plain)
    found = diagnose([ch], Remedies(variants_tested=("stribeck",), variants_found=("stribeck",))).warnings
    assert len(found) == 1
    assert "try --mechanisms stribeck" in found[0] and "look again after --mechanisms stribeck" in found[0]
    assert "try --offsets" not in found[0] and "try --initial-state" not in found[0]


def test_with_a_mechanism_found_a_lag_is_deferred_too():
    """A channel whose lag check fires gets the mechanism's sentence where the score tests
    found one, not "try --sensor-lag" (the lag deferred with the others)."""
    ch = _lagged_channel(0)
    entry, plain = diagnose_channel(ch, Remedies(variants_tested=("stribeck",)))
    assert "lag" in entry["warned"] and any("try --sensor-lag p_bar" in w for w in plain)
    _, found = diagnose_channel(ch, Remedies(variants_tested=("stribeck",), variants_found=("stribeck",)))
    assert len(found) == 1 and "try --mechanisms stribeck" in found[0]
    assert "try --sensor-lag" not in found[0] and "sensor-lag (--sensor-lag)" in found[0]
