"""Friction of the actuator (MODEL.md section 3)."""

from __future__ import annotations

import jax.numpy as jnp


def friction_force(v, params):
    """F_f(v) = F_C tanh(v / v_eps) + b_v v [N]: smoothed Coulomb plus viscous friction."""
    return params.F_C * jnp.tanh(v / params.v_eps) + params.b_v * v
