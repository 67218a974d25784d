"""`identification.validation.scoring.validate` on steady curves (fast: no simulation) with a
model built by hand, and on traces against a fit (slow): the band, coverage, the verdicts,
the channels not judged (issue 37)."""

import math

import numpy as np
import pytest

from ieha_jax import Params
from identification.data.csv_files import load_dataset
from identification.data.synthetic import NOISE, TRUE_VALUES, add_noise, steady_columns, write_csv
from identification.fit.objective import default_transform, sigma_from_file_units
from identification.validation import FittedModel, Settings, validate

NAMES = ("C_d", "K_leak", "omega_c")


def _model(params: Params, *, cov=None, sigma=None) -> FittedModel:
    cov = np.diag([1e-6, 1e-4, 1e-4]) if cov is None else cov
    return FittedModel(params=params, names=NAMES, transforms={n: default_transform(n) for n in NAMES},
                       cov=np.asarray(cov, dtype=float), sigma=sigma_from_file_units(sigma or {"flow_lpm": 0.003}),
                       sigma_dof={"flow_lpm": 40.0}, settings=Settings(phase="zero"))


def _curve(tmp_path, truth: Params, seed: int, name="curve.csv", over="speed"):
    if over == "speed":  # flow varies far beyond its noise: a fit percentage near 100
        cols = steady_columns(np.linspace(300.0, 5000.0, 20), 10.0, 0.25, truth)
    else:
        cols = steady_columns(3000.0, np.linspace(0.0, 80.0, 25), 0.13, truth)
    write_csv(tmp_path / name, add_noise(cols, {"flow_lpm": NOISE["flow_lpm"]}, np.random.default_rng(seed)))
    return load_dataset(tmp_path / name)


TRUTH = Params().replace(**TRUE_VALUES)


def test_a_curve_of_the_model_is_consistent_and_covered(tmp_path):
    v = validate([_curve(tmp_path, TRUTH, 0)], _model(TRUTH))
    (f,) = v.files
    (c,) = f.channels
    assert (v.verdict, f.verdict, c.verdict) == ("consistent",) * 3
    assert 0.8 <= c.coverage_95 <= 1.0 and c.fit_percent > 90
    assert c.rms_over_sigma == pytest.approx(1.0, abs=0.5)
    assert {k.name for k in c.checks} >= {"scale", "mean", "correlation", "input:speed_rpm"}
    assert np.all(c.half_width > 1.959 * 0.003)  # the noise, plus the parameters' share


def test_a_curve_with_turbulent_leakage_is_inconsistent_with_laminar_leakage(tmp_path):
    truth = Params(mechanisms=("turbulent_leak",)).replace(**TRUE_VALUES, K_t=2e-10)
    v = validate([_curve(tmp_path, truth, 1, over="pressure")], _model(TRUTH))
    (c,) = v.files[0].channels
    assert v.verdict == "inconsistent" and c.verdict == "inconsistent"
    assert "noise level" in c.reason or "correlat" in c.reason


def test_a_channel_without_a_noise_level_is_predicted_not_judged(tmp_path):
    model = _model(TRUTH, sigma={"y_mm": 0.005})
    v = validate([_curve(tmp_path, TRUTH, 2)], model)
    (c,) = v.files[0].channels
    assert c.verdict == "not judged" and c.coverage_95 is None and c.rms_over_sigma is None
    assert math.isfinite(c.fit_percent) and "no noise level" in c.reason
    assert c.half_width is not None and np.all(c.half_width < 1.96 * 0.003)  # parameters alone
    assert v.verdict == "not judged"


def test_an_undetermined_parameter_leaves_predictions_without_bands(tmp_path):
    cov = np.diag([1e-6, np.inf, 1e-4])
    v = validate([_curve(tmp_path, TRUTH, 3)], _model(TRUTH, cov=cov))
    (c,) = v.files[0].channels
    assert c.verdict == "not judged" and c.coverage_95 is None and c.half_width is None
    assert "K_leak" in c.reason and any("K_leak" in n for n in v.notes)
    assert c.fit_percent > 90 and c.rms_over_sigma is not None


def test_the_fits_diagnostics_name_a_remedy_beside_the_verdict(tmp_path):
    """A held-out curve whose flow sensor reads 0.05 L/min high: inconsistent, and the
    residual diagnostics' hint names the offset and its flag."""
    cols = steady_columns(np.linspace(300.0, 5000.0, 20), 10.0, 0.25, TRUTH)
    cols = add_noise(cols, {"flow_lpm": NOISE["flow_lpm"]}, np.random.default_rng(4))
    cols["flow_lpm"] = cols["flow_lpm"] + 0.05
    write_csv(tmp_path / "offset.csv", cols)
    v = validate([load_dataset(tmp_path / "offset.csv")], _model(TRUTH))
    (f,) = v.files
    assert f.verdict == "inconsistent" and "mean" in f.channels[0].reason
    assert any("--offsets flow_lpm" in h for h in f.hints), f.hints
    assert f.channels[0].diagnostics["fired"] == ["bias"]
