"""Micro-pump (`ieha_jax.pump`): seed eq. 1 and the two losses of MODEL.md section 3."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ieha_jax import RPM, Params, delivered_flow, fill_efficiency, ideal_flow


def test_ideal_flow_is_seed_eq_1():
    """Q = 2 N_p S_p n E with n in rev/s: 15 pistons, 3000 rpm, E = 0.5 mm -> 0.855 L/min."""
    p = Params()
    assert float(ideal_flow(3000 * RPM, 5e-4, p)) == pytest.approx(2 * 15 * 1.9e-5 * 50 * 5e-4,
                                                                   rel=1e-14)


def test_seed_ideal_delivers_the_ideal_flow():
    p = Params.seed_ideal()
    assert float(delivered_flow(3e-4, 2e6, 1500 * RPM, p)) == pytest.approx(
        float(ideal_flow(1500 * RPM, 3e-4, p)), rel=1e-14)


def test_losses():
    """eta_fill = 1/2 at omega = omega_c, -> 1 well above; the leak is -K_leak P_v."""
    p = Params()
    assert float(fill_efficiency(p.omega_c, p)) == pytest.approx(0.5, rel=1e-14)
    assert float(fill_efficiency(100 * p.omega_c, p)) == pytest.approx(1 / (1 + 1e-4), rel=1e-14)
    E, w = 2e-4, 2000 * RPM
    leak = delivered_flow(E, 1e6, w, p) - delivered_flow(E, 0.0, w, p)
    assert float(leak) == pytest.approx(-p.K_leak * 1e6, rel=1e-6)
    eta = w**2 / (w**2 + p.omega_c**2)
    assert float(delivered_flow(E, 0.0, w, p)) == pytest.approx(
        2 * p.N_p * p.S_p * w / (2 * math.pi) * E * eta, rel=1e-14)


@pytest.mark.parametrize("dtype", [jnp.float32, jnp.float64])
def test_no_speed_no_flow_with_finite_gradients(dtype):
    """omega = 0 with omega_c = 0 (the seed-ideal pump standing still): eta_fill's 0/0
    is guarded to 0 (MODEL.md section 5), and its gradients stay finite."""
    p = jax.tree_util.tree_map(lambda a: jnp.asarray(a, dtype=dtype), Params(omega_c=0.0))
    zero = jnp.zeros((), dtype=dtype)
    assert float(fill_efficiency(zero, p)) == 0.0
    g_w, g_p = jax.grad(fill_efficiency, argnums=(0, 1))(zero, p)
    assert np.isfinite(float(g_w)) and np.isfinite(float(g_p.omega_c))
    assert g_w.dtype == dtype
    q = jax.grad(lambda w: delivered_flow(jnp.asarray(3e-4, dtype), zero, w, p))(zero)
    assert np.isfinite(float(q))
