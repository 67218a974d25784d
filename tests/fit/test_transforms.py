"""The fitted coordinates' transforms: numpy and JAX give the same values, and the numpy
derivative (used for the covariance's change of variables) equals jax.grad."""

from __future__ import annotations

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

from identification.fit.transforms import Transform

KINDS = [Transform("log"), Transform("identity"), Transform("logit", 0.3, 1.2)]


@pytest.mark.parametrize("tr", KINDS, ids=lambda t: t.kind)
def test_numpy_and_jax_values_agree_and_numpy_stays_numpy(tr):
    u = np.array([-3.0, -0.4, 0.0, 0.7, 2.5])
    v_np = tr.to_value(u)
    assert isinstance(v_np, np.ndarray)
    np.testing.assert_allclose(v_np, np.asarray(tr.to_value(jnp.asarray(u))), rtol=1e-14)


@pytest.mark.parametrize("tr", KINDS, ids=lambda t: t.kind)
def test_derivative_equals_jax_grad(tr):
    for u in (-2.0, 0.0, 0.3, 1.9):
        expected = float(jax.grad(lambda x: tr.to_value(x))(jnp.asarray(u)))
        assert float(tr.derivative(u)) == pytest.approx(expected, rel=1e-13)


@pytest.mark.parametrize("tr", KINDS, ids=lambda t: t.kind)
def test_far_coordinates_give_the_limits_silently(tr, recwarn):
    """A wide interval's end (exp overflows) reads inf or the bound, as jax.numpy gives, with no warning."""
    for u in (-800.0, 800.0):
        np.testing.assert_allclose(tr.to_value(np.asarray(u)), np.asarray(tr.to_value(jnp.asarray(u))))
        tr.derivative(u)
    assert not [w for w in recwarn if issubclass(w.category, RuntimeWarning)]
