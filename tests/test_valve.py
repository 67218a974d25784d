"""Micro-valve (`ieha_jax.valve`): the flow law's symmetries and limits, and the valve's
time constant (seed section 3.2: "the time response of the micro-valve is almost 1.5 ms")."""

from __future__ import annotations

import math

import jax.numpy as jnp
import numpy as np
import pytest

from ieha_jax import Params, PiecewiseLinearInputs, valve_flow, valve_time_constant
from scenarios import OMEGA, run

# "almost 1.5 ms" is read off a plot to one significant figure: +-0.25 ms.
SEED_TAU = 1.5e-3
SEED_TAU_TOL = 0.25e-3


def test_time_constant_formula_is_about_1_5_ms():
    """tau = S_e / (C_d 2 pi R sqrt(2/rho) ssqrt(P0/2)) at the nominal parameters, written
    out here from MODEL.md (1.54 ms)."""
    p = Params()
    dp = p.P0 / 2
    by_hand = p.S_e / (p.C_d * 2 * math.pi * p.R * math.sqrt(2 / p.rho)
                       * dp / (dp**2 + p.p_tr**2) ** 0.25)
    tau = float(valve_time_constant(p))
    assert tau == pytest.approx(by_hand, rel=1e-12)
    assert abs(tau - SEED_TAU) < SEED_TAU_TOL


def test_simulated_step_rises_with_the_time_constant():
    """A small valve step (X: 0 -> 10 um, far above x_eps = 1 um so the flow's direction
    is saturated, far below E_max) at 3000 rpm: E reaches 63.2 % of the step after one
    time constant. The linearisation behind `valve_time_constant` drops the barrel's
    inertia and the pistons' pressure ripple; they lengthen the rise by ~1 % here
    (measured 1.555 ms against 1.544 ms), so 5 %."""
    A, h, t_step = 1e-5, 1e-5, 1e-4
    t = np.arange(1001) * h                 # 10 ms on a 1e-5 s grid: one step per sample
    X = np.where(t >= t_step - 1e-12, A, 0.0)
    traj = run(PiecewiseLinearInputs.open_loop(jnp.asarray(t), jnp.asarray(X), 0.0, OMEGA), dt=h)
    E = np.asarray(traj.state.E)
    i = int(np.argmax(E >= (1 - math.exp(-1)) * A))
    t63 = t[i - 1] + ((1 - math.exp(-1)) * A - E[i - 1]) / (E[i] - E[i - 1]) * h
    rise = t63 - (t_step - h / 2)          # X ramps over [t_step - h, t_step]: its middle
    tau = float(valve_time_constant(Params()))
    assert rise == pytest.approx(tau, rel=0.05)
    assert abs(rise - SEED_TAU) < SEED_TAU_TOL
    # ... and the barrel follows the valve: after 6 time constants E is within 1 % of X.
    assert abs(E[-1] / A - 1) < 1e-2


def test_flow_is_odd_and_zero_when_closed():
    p = Params()
    x = jnp.array([-3e-4, -2e-6, -1e-7, 1e-7, 2e-6, 3e-4])
    phi = jnp.array([-4e4, 1e3, 0.0, 2e4, -3e4, 6e4])
    np.testing.assert_allclose(valve_flow(-x, -phi, p), -valve_flow(x, phi, p), rtol=1e-14)
    assert float(valve_flow(0.0, 3e4, p)) == 0.0


def test_flow_law_limits():
    """Open valve (x_v >> x_eps): Q_e = C_d 2 pi R x_v sqrt(2 dp / rho) with
    dp = P0/2 - phi for dp >> p_tr (the orifice law), zero at dp = 0 (the chamber has
    reached the supply pressure) and reversed for dp < 0."""
    p = Params()
    x_v = 2e-4
    for phi in (-3e4, 0.0, 3e4):
        dp = p.P0 / 2 - phi
        orifice = p.C_d * 2 * math.pi * p.R * x_v * math.sqrt(2 * dp / p.rho)
        # ssqrt(dp) = sqrt(dp) (1 + (p_tr/dp)^2)^(-1/4): within 1e-3 for dp >= 2e4 Pa
        assert float(valve_flow(x_v, phi, p)) == pytest.approx(orifice, rel=1e-3)
    assert float(valve_flow(x_v, p.P0 / 2, p)) == pytest.approx(0.0, abs=1e-18)
    assert float(valve_flow(x_v, p.P0 / 2 + 1e4, p)) < 0.0
