"""Micro-pump delivered flow with its two losses (MODEL.md section 3; seed eq. 1, section 4),
and their variants `turbulent_leak` and `fill_exponent` (MODEL.md section 6)."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp

from .smooth import ssqrt


def fill_efficiency(omega, params):
    """eta_fill = omega^2 / (omega^2 + omega_c^2), the incomplete piston stroke at low speed.

    The 0/0 at omega = omega_c = 0 is guarded (no speed, no flow) with the double-where
    trick, so that its gradient stays finite as well. With the variant `fill_exponent`
    active (MODEL.md section 6) the exponent is n_fill: `fill_efficiency_n`.
    """
    if params.has("fill_exponent"):
        return fill_efficiency_n(omega, params)
    w2 = omega * omega
    den = w2 + params.omega_c * params.omega_c
    safe = den > 0.0
    return jnp.where(safe, w2 / jnp.where(safe, den, 1.0), 0.0)


def fill_efficiency_n(omega, params):
    """eta_fill = |omega|^n / (|omega|^n + omega_c^n), n = n_fill (MODEL.md section 6).

    Written as 1 / (1 + (omega_c / |omega|)^n) = sigmoid(n (log |omega| - log omega_c)),
    which is finite for every n and has finite derivatives in n and omega_c. At omega = 0
    (or omega_c = 0) the log is guarded by the double-where trick: no speed, no flow (0)
    and, at omega_c = 0 with a speed, a full stroke (1), whatever n_fill is, with zero
    gradients there instead of the NaN of log 0.
    """
    a = jnp.abs(omega)
    ok = (a > 0.0) & (params.omega_c > 0.0)
    log_ratio = jnp.log(jnp.where(ok, a, 1.0)) - jnp.log(jnp.where(ok, params.omega_c, 1.0))
    inner = jnp.where(ok, params.n_fill * log_ratio, 0.0)
    return jnp.where(ok, jax.nn.sigmoid(inner), jnp.where(a > 0.0, 1.0, 0.0))


def leakage_flow(P_v, params):
    """The internal leakage [m^3/s]: K_leak P_v (laminar, MODEL.md section 3), plus
    K_t ssqrt(P_v) with the variant `turbulent_leak` active (MODEL.md section 6)."""
    q = params.K_leak * P_v
    if params.has("turbulent_leak"):
        q = q + params.K_t * ssqrt(P_v, params.p_tr)
    return q


def ideal_flow(omega, E, params):
    """The seed's lossless flow, eq. 1 with n = omega / (2 pi): 2 N_p S_p n E [m^3/s]."""
    return 2.0 * params.N_p * params.S_p * (omega / (2.0 * math.pi)) * E


def delivered_flow(E, P_v, omega, params):
    """Delivered flow Q = 2 N_p S_p n E eta_fill(omega) - K_leak P_v [m^3/s] (MODEL.md section 3),
    with the leakage and fill of the active variants (MODEL.md section 6: `leakage_flow`,
    `fill_efficiency`).

    This is also the steady bench's flow averaged over whole revolutions (MODEL.md section 5).
    """
    return ideal_flow(omega, E, params) * fill_efficiency(omega, params) - leakage_flow(P_v, params)
