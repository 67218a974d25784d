"""Derivatives of a simulation: `jax.grad` and `jax.jacfwd` of a fit-like loss over a
6,000-step run against central finite differences, for every unknown parameter."""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ieha_jax import UNKNOWN_PARAMS, FunctionInputs, Params, simulate
from scenarios import FIG5_F, FIG5_PF, FIG5_PX, FIG5_X, OMEGA

# The first 60 ms of the seed's Fig. 5 scenario on a 10 kHz output grid, dt = 1e-5 s:
# 6,000 integration steps.
T, H, SUBSTEPS = 0.06, 1e-4, 10
FD_STEP = 1e-5   # central differences in log-parameter space
OUTPUTS = ("Y", "P_v", "E")

_INPUTS = FunctionInputs.from_functions(
    jnp.asarray(np.arange(round(T / H) + 1) * H),
    X=lambda t: FIG5_X * jnp.sin(2 * jnp.pi * t / FIG5_PX),
    F_c=lambda t: FIG5_F * jnp.sin(2 * jnp.pi * t / FIG5_PF), omega=OMEGA)
_BASE = Params()
_DEFAULTS = jnp.array([getattr(_BASE, n) for n in UNKNOWN_PARAMS])


def _params(log_ratio):
    """The unknown parameters as default * exp(log_ratio), as a fit in log space sees them."""
    return _BASE.replace(**{n: _DEFAULTS[i] * jnp.exp(log_ratio[i])
                            for i, n in enumerate(UNKNOWN_PARAMS)})


@jax.jit
def _outputs(log_ratio):
    s = simulate(_INPUTS, _params(log_ratio), n_substeps=SUBSTEPS).state
    return {k: getattr(s, k) for k in OUTPUTS}


def _loss(log_ratio, data, scale):
    """Mean squared error of Y, P_v and E, each relative to its range, against ``data``."""
    out = simulate(_INPUTS, _params(log_ratio), n_substeps=SUBSTEPS).state
    return sum(jnp.mean(((getattr(out, k) - data[k]) / scale[k]) ** 2) for k in OUTPUTS)


@pytest.fixture(scope="module")
def problem():
    """'Measurements' from parameters 20 % off the defaults, so the loss's gradient at the
    defaults is of order one in every direction; central differences of the loss, the
    loss evaluated in numpy from the jitted forward run."""
    data = {k: np.asarray(v) for k, v in _outputs(jnp.full(6, np.log(1.2))).items()}
    scale = {k: float(np.ptp(v)) for k, v in data.items()}

    def loss_np(x):
        out = _outputs(jnp.asarray(x))
        return sum(np.mean(((np.asarray(out[k]) - data[k]) / scale[k]) ** 2) for k in OUTPUTS)

    x0 = np.zeros(len(UNKNOWN_PARAMS))
    fd = np.array([(loss_np(x0 + FD_STEP * e) - loss_np(x0 - FD_STEP * e)) / (2 * FD_STEP)
                   for e in np.eye(len(x0))])
    return jnp.asarray(x0), data, scale, fd


@functools.lru_cache(maxsize=None)
def _derivative(mode):
    transform = {"grad": jax.grad, "jacfwd": jax.jacfwd}[mode]
    return jax.jit(transform(_loss))


# Relative error per parameter < 1e-5 is the target. The derivative is the
# implicit-function-theorem derivative at each stage's root; the forward map solves the
# stages to the Newton tolerance (1e-8 on the scaled states), so the two differ by the
# residual Newton error (measured at most 5.8e-7 here, omega_c). The differences themselves
# err by ~(FD_STEP^2) * L''' / L' ~ 1e-10 and by rounding ~1e-16 L / (FD_STEP L') < 1e-9.
@pytest.mark.slow
@pytest.mark.parametrize("mode", ["grad", "jacfwd"])
def test_derivative_matches_finite_differences(mode, problem):
    x0, data, scale, fd = problem
    g = np.asarray(_derivative(mode)(x0, data, scale))
    rel = np.abs(g - fd) / np.abs(fd)
    assert np.all(np.abs(fd) > 0)
    assert np.max(rel) < 1e-5, dict(zip(UNKNOWN_PARAMS, rel))


@pytest.mark.slow
def test_grad_equals_jacfwd(problem):
    """Reverse and forward mode differentiate the same computation: equal to rounding."""
    x0, data, scale, fd = problem
    g = np.asarray(_derivative("grad")(x0, data, scale))
    j = np.asarray(_derivative("jacfwd")(x0, data, scale))
    np.testing.assert_allclose(g, j, rtol=1e-9, atol=0)
