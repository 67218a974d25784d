"""The one number by which the fit chooses between candidates (`identification.fit.likelihood`,
issue 35 item 1)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from identification.fit.likelihood import channel_log_likelihood, log_likelihood
from identification.fit.robust import rho


def _gaussian(r, s):
    return float(np.sum(-0.5 * (r / s) ** 2 - math.log(s) - 0.5 * math.log(2 * math.pi)))


def test_a_profiled_channel_is_the_gaussian_at_its_maximum_likelihood_noise_level():
    r = 0.05 * np.random.default_rng(0).standard_normal(500)
    s_hat = math.sqrt(float(np.mean(r ** 2)))
    # up to the dropped constant N/2 log(2 pi), and the maximum over sigma
    want = _gaussian(r, s_hat) + 0.5 * r.size * math.log(2 * math.pi)
    assert channel_log_likelihood(r, math.nan, True) == pytest.approx(want, rel=1e-12)
    for s in (0.8 * s_hat, 1.25 * s_hat):
        assert channel_log_likelihood(r, s, False) < channel_log_likelihood(r, math.nan, True)


def test_the_likelihood_tells_apart_what_the_reweighted_costs_do_not():
    """Issue 35's case: two candidates, each weighted by its own re-estimated noise levels,
    have weighted costs near the sample count; the one whose p_bar residuals are 1.8x
    wider is far less likely."""
    rng = np.random.default_rng(1)
    right = {"p_bar": 0.05 * rng.standard_normal(2602), "y_mm": 5e-3 * rng.standard_normal(2000)}
    wrong = {"p_bar": 1.8 * right["p_bar"], "y_mm": 0.98 * right["y_mm"]}

    def cost(raw):  # the weighted cost at each candidate's own noise levels
        return sum(0.5 * float(np.sum(r ** 2) / np.mean(r ** 2)) for r in raw.values())

    assert cost(wrong) == pytest.approx(cost(right))
    gap = log_likelihood(right, {}, ("p_bar", "y_mm")) - log_likelihood(wrong, {}, ("p_bar", "y_mm"))
    assert gap == pytest.approx(2602 * math.log(1.8) + 2000 * math.log(0.98), rel=1e-9)
    assert gap > 1000


def test_a_robust_channel_uses_its_loss_and_its_scale():
    r = np.concatenate([np.random.default_rng(2).standard_normal(400), [40.0, -35.0]])
    k = 1.345
    got = channel_log_likelihood(r, 1.0, False, "huber", k)
    assert got == pytest.approx(-float(np.sum(rho(r, "huber", k))))
    # a spike costs a robust likelihood linearly, a Gaussian one quadratically
    assert got > channel_log_likelihood(r, 1.0, False)
