"""Smooth helpers of MODEL.md section 3; they keep every value and gradient finite."""

from __future__ import annotations

import jax
import jax.numpy as jnp

STOP_SHARPNESS = 1e6
"""`k` of MODEL.md's softplus_k and step_k [1/m]."""


def ssqrt(dp, p_tr):
    """Signed square root, laminar below `p_tr`: dp / (dp^2 + p_tr^2)^(1/4)."""
    return dp / jnp.sqrt(jnp.sqrt(dp * dp + p_tr * p_tr))


def sgn_s(x, x_eps):
    """Smooth sign: tanh(x / x_eps)."""
    return jnp.tanh(x / x_eps)


def softplus_k(x, k=STOP_SHARPNESS):
    """log(1 + exp(k x)) / k, written so that large k x does not overflow."""
    return jax.nn.softplus(k * x) / k


def step_k(x, k=STOP_SHARPNESS):
    """Smooth Heaviside step: (1 + tanh(k x)) / 2."""
    return 0.5 * (1.0 + jnp.tanh(k * x))
