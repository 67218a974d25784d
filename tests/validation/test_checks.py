"""The checks behind a held-out file's verdict (identification.validation.checks): the
whitening, the levels of the checks under the model, and the verdict rule."""

import math

import numpy as np
import pytest

from identification.validation.checks import (correlation_check, input_check, mean_check, scale_check, verdicts,
                                              whiten)


def test_whiten_undoes_the_parameter_share_of_the_covariance():
    rng = np.random.default_rng(0)
    B = rng.standard_normal((50, 3)) * 2.0
    C = np.eye(50) + B @ B.T
    w_, V = np.linalg.eigh(C)
    z = rng.standard_normal(50)
    r = V @ (np.sqrt(w_) * (V.T @ z))  # C^(1/2) z
    assert np.allclose(whiten(r, B), z, atol=1e-10)
    assert np.array_equal(whiten(r, np.zeros((50, 0))), r)


def test_checks_hold_their_level_on_white_residuals():
    """Under the model each check's p-value is uniform: at 5 % about 5 % of draws reject."""
    rng = np.random.default_rng(1)
    n, draws = 400, 600
    rejected = {"scale": 0, "mean": 0, "correlation": 0, "input": 0}
    u = np.sin(np.linspace(0, 20, n)) + 0.3 * np.linspace(0, 1, n)
    for _ in range(draws):
        w = rng.standard_normal(n)
        nu_fit = 1000.0
        w = w * math.sqrt(rng.chisquare(nu_fit) / nu_fit)  # the fit's sigma is an estimate too
        rejected["scale"] += scale_check(w, n, nu_fit).p_value < 0.05
        rejected["mean"] += mean_check(w, n, 1.0, "mm").p_value < 0.05
        rejected["correlation"] += correlation_check(w, None).p_value < 0.05
        rejected["input"] += input_check(w, u, "x_mm", 10).p_value < 0.05
    for name, k in rejected.items():
        assert k / draws < 0.085, (name, k / draws)
    assert rejected["scale"] / draws > 0.02  # not vacuous: the F test is near its level


def test_scale_check_sees_a_misfit_and_a_band_too_wide():
    rng = np.random.default_rng(2)
    w = rng.standard_normal(500)
    assert scale_check(1.3 * w, 500, math.inf).p_value < 1e-6
    assert scale_check(0.7 * w, 500, math.inf).p_value < 1e-6
    assert "times the fit's noise level" in scale_check(1.3 * w, 500, math.inf).words


def test_input_check_finds_an_input_shaped_misfit_and_skips_a_constant_input():
    rng = np.random.default_rng(3)
    u = np.sin(np.linspace(0, 12, 800))
    w = rng.standard_normal(800) + 0.4 * np.roll(u, 3)
    check = input_check(w, u, "x_mm", 10)
    assert check.p_value < 1e-6 and "x_mm" in check.words
    assert input_check(w, np.full(800, 200.0), "fc_N", 10) is None


def test_mean_check_skipped_where_an_offset_took_the_mean():
    assert mean_check(np.zeros(20), 0.1, 1.0, "bar") is None


def test_verdicts_correct_for_the_number_of_checks():
    from identification.validation.checks import Check

    ok = Check("scale", 1.0, 0.5, "fine")
    weak = Check("mean", 3.5, 2e-4, "a mean")
    verdict, reason, threshold = verdicts({"y_mm": [ok, weak], "p_bar": [ok, ok]}, alpha=1e-3)
    assert threshold == pytest.approx(2.5e-4)
    assert verdict == {"y_mm": "inconsistent", "p_bar": "consistent"}
    assert reason["y_mm"] == "a mean"
    verdict, _, _ = verdicts({"y_mm": [ok, weak], "p_bar": [ok, ok], "e_mm": [ok, ok, ok, ok]}, alpha=1e-3)
    assert verdict["y_mm"] == "consistent"  # 8 checks: 2e-4 > 1.25e-4


def test_a_cross_correlation_carries_its_bound_at_the_files_level():
    from identification.validation.checks import normal_quantile_upper, with_bound

    assert normal_quantile_upper(0.05) == pytest.approx(1.959964, abs=1e-5)
    rng = np.random.default_rng(5)
    u = np.sin(np.linspace(0, 12, 900))
    check = with_bound(input_check(rng.standard_normal(900), u, "x_mm", 10), 1e-3 / 12)
    z = normal_quantile_upper(1e-3 / 12 / 11)
    assert check.bound == pytest.approx(z / 30.0)
    assert check.as_json()["bound"] == check.bound and check.as_json()["lags"] == 10
    # the bound and the p-value say the same: |r| beyond the bound exactly where p < the level
    assert (abs(check.statistic) > check.bound) == (check.p_value < 1e-3 / 12)
