"""Step-response metrics on known responses (`identification.tuning.metrics`).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from identification import tuning as T


def test_metrics_of_a_first_order_response():
    # y = a (1 - exp(-t / tau)): 10-90 % rise tau ln 9, 2 % settling tau ln 50, no overshoot.
    tau, a = 0.05, 3e-3
    t = np.linspace(0.0, 1.0, 10001)
    y = a * (1.0 - np.exp(-t / tau))
    m = T.step_metrics(t, y, a, jerk=a / tau**3 * np.exp(-t / tau), X=0.5 * y)
    # Linear interpolation between samples 1e-4 s apart errs by ~ h^2 / (8 tau) ~ 2.5e-8 s.
    assert m["rise_time"] == pytest.approx(tau * math.log(9.0), abs=1e-7)
    assert m["settling_time"] == pytest.approx(tau * math.log(50.0), abs=1e-7)
    assert m["reach_time"] == pytest.approx(tau * math.log(50.0), abs=1e-7)
    assert m["overshoot"] == 0.0
    # Mean of a exp(-t/tau) over the last 10 % of the record: a tiny positive error.
    tail = t >= 0.9
    assert m["steady_state_error"] == pytest.approx(np.mean(a * np.exp(-t[-1001:] / tau)), rel=1e-9)
    assert tail.sum() == 1001
    assert m["peak_jerk"] == pytest.approx(a / tau**3)
    assert m["peak_X"] == pytest.approx(0.5 * a * (1 - math.exp(-1.0 / tau)))


def test_metrics_of_an_underdamped_response_and_a_negative_step():
    # Second order, zeta = 0.3: overshoot exp(-pi zeta / sqrt(1 - zeta^2)) = 37.23 %.
    zeta, wn = 0.3, 40.0
    wd = wn * math.sqrt(1 - zeta**2)
    t = np.linspace(0.0, 2.0, 200001)
    y = 1.0 - np.exp(-zeta * wn * t) * (np.cos(wd * t) + zeta / math.sqrt(1 - zeta**2) * np.sin(wd * t))
    expected = 100.0 * math.exp(-math.pi * zeta / math.sqrt(1 - zeta**2))
    for sign in (1.0, -1.0):
        m = T.step_metrics(t, sign * 5e-3 * y, sign * 5e-3)
        assert m["overshoot"] == pytest.approx(expected, rel=1e-6)  # peak sampled to 1e-5 s
        # The envelope bound exp(-zeta wn t) / sqrt(1 - zeta^2) = 2 % gives an upper bound.
        assert m["settling_time"] < -math.log(0.02 * math.sqrt(1 - zeta**2)) / (zeta * wn)
        assert m["rise_time"] > 0.0


def test_metrics_of_a_response_that_does_not_settle():
    t = np.linspace(0.0, 1.0, 101)
    m = T.step_metrics(t, 0.5e-3 * t, 1e-3)
    assert m["rise_time"] == math.inf and m["settling_time"] == math.inf and m["reach_time"] == math.inf
