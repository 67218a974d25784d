"""PI position controller with saturation (seed section 3.3, MODEL.md section 3)."""

from __future__ import annotations

import jax.numpy as jnp


def pi_unsaturated(e, z, params):
    """k_p e + k_i z [m]: the PI law before saturation."""
    return params.k_p * e + params.k_i * z


def pi_command(e, z, params):
    """X = clip(k_p e + k_i z, -X_max, X_max) [m]."""
    return jnp.clip(pi_unsaturated(e, z, params), -params.X_max, params.X_max)


def integrator_rate(e, z, params, *, anti_windup: bool = False):
    """dz/dt [m]: the error, plus, with anti-windup, back-calculation of the saturation.

    With ``anti_windup`` (a static choice, off by default as in MODEL.md) the integral
    action k_i z is pulled towards the saturated command with time constant T_aw:
    dz/dt = e + (X - X_unsat) / (k_i T_aw).
    """
    if not anti_windup:
        return e
    unsat = pi_unsaturated(e, z, params)
    sat = jnp.clip(unsat, -params.X_max, params.X_max)
    return e + (sat - unsat) / (params.k_i * params.T_aw)
