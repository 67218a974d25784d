"""PI position controller with velocity feedforward and saturation (seed section 3.3,
MODEL.md section 3, v1.1).

X = clip(k_p e + k_i z + k_ff dY_ref/dt, -X_max, X_max). With k_ff = 0 (the default of
`Params`) the feedforward term is an exact 0, so the law is the seed's PI law bit for
bit (x + 0.0 = x in IEEE arithmetic).
"""

from __future__ import annotations

import jax.numpy as jnp


def pi_unsaturated(e, z, params, *, dY_ref=0.0):
    """k_p e + k_i z + k_ff dY_ref/dt [m]: the law before saturation.

    ``dY_ref``: the reference's slope [m/s] (`ieha_jax.InputValues.dY_ref`)."""
    return params.k_p * e + params.k_i * z + params.k_ff * dY_ref


def pi_command(e, z, params, *, dY_ref=0.0):
    """X = clip(k_p e + k_i z + k_ff dY_ref/dt, -X_max, X_max) [m]."""
    return jnp.clip(pi_unsaturated(e, z, params, dY_ref=dY_ref), -params.X_max, params.X_max)


def integrator_rate(e, z, params, *, anti_windup: bool = False, dY_ref=0.0):
    """dz/dt [m]: the error, plus, with anti-windup, back-calculation of the saturation.

    With ``anti_windup`` (a static choice, off by default as in MODEL.md) the integral
    action k_i z is pulled towards the saturated command with time constant T_aw:
    dz/dt = e + (X - X_unsat) / (k_i T_aw), X_unsat including the feedforward term.
    """
    if not anti_windup:
        return e
    unsat = pi_unsaturated(e, z, params, dY_ref=dY_ref)
    sat = jnp.clip(unsat, -params.X_max, params.X_max)
    return e + (sat - unsat) / (params.k_i * params.T_aw)
