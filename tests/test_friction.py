"""Actuator friction (`ieha_jax.friction`): F_f(v) = F_C tanh(v / v_eps) + b_v v."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ieha_jax import Params, friction_force


def test_friction_is_odd_and_coulomb_plus_viscous():
    p = Params()
    v = jnp.array([-0.1, -1e-3, 0.0, 2e-4, 0.05])
    np.testing.assert_allclose(friction_force(-v, p), -friction_force(v, p), rtol=1e-15)
    assert float(friction_force(0.0, p)) == 0.0
    # |v| >> v_eps: the Coulomb term has saturated (tanh(20) = 1 - 8e-18)
    assert float(friction_force(0.02, p)) == pytest.approx(p.F_C + p.b_v * 0.02, rel=1e-14)


@pytest.mark.parametrize("dtype", [jnp.float32, jnp.float64])
def test_friction_slope_at_rest_is_finite(dtype):
    """dF_f/dv at v = 0 is F_C / v_eps + b_v (the smoothing keeps it finite)."""
    p = jax.tree_util.tree_map(lambda a: jnp.asarray(a, dtype=dtype), Params())
    g = jax.grad(friction_force)(jnp.zeros((), dtype=dtype), p)
    assert g.dtype == dtype
    assert float(g) == pytest.approx(5.0 / 1e-3 + 800.0, rel=1e-6)
