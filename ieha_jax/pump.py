"""Micro-pump delivered flow with its two losses (MODEL.md section 3; seed eq. 1, section 4)."""

from __future__ import annotations

import math

import jax.numpy as jnp


def fill_efficiency(omega, params):
    """eta_fill = omega^2 / (omega^2 + omega_c^2), the incomplete piston stroke at low speed.

    The 0/0 at omega = omega_c = 0 is guarded (no speed, no flow) with the double-where
    trick, so that its gradient stays finite as well.
    """
    w2 = omega * omega
    den = w2 + params.omega_c * params.omega_c
    safe = den > 0.0
    return jnp.where(safe, w2 / jnp.where(safe, den, 1.0), 0.0)


def ideal_flow(omega, E, params):
    """The seed's lossless flow, eq. 1 with n = omega / (2 pi): 2 N_p S_p n E [m^3/s]."""
    return 2.0 * params.N_p * params.S_p * (omega / (2.0 * math.pi)) * E


def delivered_flow(E, P_v, omega, params):
    """Delivered flow Q = 2 N_p S_p n E eta_fill(omega) - K_leak P_v [m^3/s] (MODEL.md section 3).

    This is also the steady bench's flow averaged over whole revolutions (MODEL.md section 5).
    """
    return ideal_flow(omega, E, params) * fill_efficiency(omega, params) - params.K_leak * P_v
