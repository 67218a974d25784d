"""Barrel with its end stops (`ieha_jax.barrel`)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ieha_jax import Params, barrel_acceleration, barrel_rest_phi, stop_force


def test_stops_act_only_at_the_stops():
    """Inside |E| < E_max the stops are absent (softplus tail exp(-k d) / k: < 1e-20 N at
    d = 50 um); past a stop by d >> 1/k = 1 um they are a spring k_stop d plus a damper;
    the force is odd."""
    p = Params()
    E = jnp.array([-4.5e-4, 0.0, 4.5e-4])
    assert float(jnp.max(jnp.abs(stop_force(E, 0.3, p)))) < 1e-20
    d = 2e-5
    assert float(stop_force(p.E_max + d, 0.1, p)) == pytest.approx(-p.k_stop * d - p.c_stop * 0.1,
                                                                  rel=1e-6)
    np.testing.assert_allclose(stop_force(-(p.E_max + d), -0.1, p), -stop_force(p.E_max + d, 0.1, p),
                               rtol=1e-14)
    assert float(jax.grad(stop_force)(p.E_max, 0.0, p)) == pytest.approx(-p.k_stop / 2, rel=1e-12)


@pytest.mark.parametrize("theta", [0.0, 1.0, 2.5])
def test_rest_phi_balances_the_pistons(theta):
    """With phi = -S_p P_v cos(theta) / (2 S_e) the barrel at rest does not accelerate."""
    p = Params()
    P = 8e5
    phi = barrel_rest_phi(P, theta, p)
    a = barrel_acceleration(1e-4, 0.0, phi, P, theta, p)
    assert abs(float(a)) < 1e-12 * p.S_p * P / p.m_e


def test_barrel_force_balance():
    """m_e ddE = 2 S_e phi + S_p P_v cos(theta) - b_e dE (inside the stops)."""
    p = Params()
    a = barrel_acceleration(0.0, 0.2, 3e4, 1e6, 0.7, p)
    expected = (2 * p.S_e * 3e4 + p.S_p * 1e6 * np.cos(0.7) - p.b_e * 0.2) / p.m_e
    assert float(a) == pytest.approx(expected, rel=1e-12)
