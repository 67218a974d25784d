"""Friction of the actuator (MODEL.md section 3; variant `stribeck` of section 6)."""

from __future__ import annotations

import jax.numpy as jnp


def friction_force(v, params):
    """F_f(v) [N] of the payload at velocity v [m/s].

    MODEL.md section 3: F_C tanh(v / v_eps) + b_v v, smoothed Coulomb plus viscous friction.
    With the variant `stribeck` active (MODEL.md section 6), the Coulomb level rises to the
    breakaway friction F_S near rest: [F_C + (F_S - F_C) exp(-(v / v_s)^2)] tanh(v / v_eps)
    + b_v v, which is section 3 exactly at F_S = F_C. The choice is static
    (``params.mechanisms``), so without the variant this is section 3's program.
    """
    level = params.F_C
    if params.has("stribeck"):
        level = level + (params.F_S - params.F_C) * jnp.exp(-jnp.square(v / params.v_s))
    return level * jnp.tanh(v / params.v_eps) + params.b_v * v
