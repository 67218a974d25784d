"""The bound no controller can beat (`identification.tuning.bounds`).

The scenarios are short (a 2 mm step, 0.2 s at dt = 1e-4 s, 2,000 implicit steps) so
that the file runs in seconds on a 2-core machine.
"""

from __future__ import annotations

import math

import jax.numpy as jnp
import numpy as np
import pytest

from ieha_jax import Params, PiecewiseLinearInputs, simulate
from identification import tuning as T

SHORT = T.StepScenario(y_step=2e-3, duration=0.2)
"""2 mm in 0.2 s: the top-speed travel takes 33 ms, so the step completes."""


def test_top_speed_matches_the_formula_and_an_open_loop_run():
    p = Params()
    v = T.top_speed(p)
    n = float(p.omega) / (2 * math.pi)
    eta = float(p.omega) ** 2 / (float(p.omega) ** 2 + float(p.omega_c) ** 2)
    q0 = 2 * p.N_p * p.S_p * n * p.E_max * eta
    # tanh(v / v_eps) = 1 to 1e-26 here, so the linear closed form is exact.
    closed = (q0 - p.K_leak * p.F_C / p.S_v) / (p.S_v + p.K_leak * p.b_v / p.S_v)
    assert v == pytest.approx(closed, rel=1e-12)
    assert v == pytest.approx(0.060042, rel=1e-4)
    # Open loop with the barrel on its stop: the steady speed is the top speed at the
    # eccentricity where the open valve's force balances the end-stop spring.
    t = jnp.linspace(0.0, 0.3, 301)
    u = PiecewiseLinearInputs.open_loop(t, X=2 * p.E_max, F_c=0.0, omega=p.omega)
    tr = simulate(u, p, dt=1e-4)
    dY = np.asarray(tr.state.dY)[100:]  # after 0.1 s (the transient has decayed)
    v_stop = T.top_speed(p, eccentricity=T.held_eccentricity(p))
    assert v_stop / v - 1 == pytest.approx(0.0029, abs=2e-4)
    # The fluid released by the decaying start transient adds ~1e-4; the shaft ripple
    # averages over 20 revolutions.
    assert np.mean(dY) == pytest.approx(v_stop, rel=3e-4)
    # A load lowers the top speed through the leakage only.
    assert T.top_speed(p, force=500.0) < v
    assert T.top_speed(p.replace(K_leak=0.0), force=500.0) == pytest.approx(q0 / p.S_v, rel=1e-12)


def test_bounds_of_the_short_scenario():
    p = Params()
    b = T.travel_bounds(p, SHORT)
    assert b["min_travel_time"] == pytest.approx(2e-3 / b["top_speed"])
    # The simulated fastest travel includes the acceleration: slower, by milliseconds.
    assert b["min_travel_time"] < b["bang_travel_time"] < b["min_travel_time"] + 5e-3
    assert b["bang_rise_time"] < b["bang_reach_time"] < b["bang_travel_time"]
