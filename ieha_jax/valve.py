"""Micro-valve and its two chambers (MODEL.md section 3; seed eqs. 2, 5, 6, 7, 34)."""

from __future__ import annotations

import math

import jax.numpy as jnp

from .smooth import sgn_s, ssqrt


def valve_opening(X, E):
    """Opening x_v = X - E of the micro-valve [m] (seed eq. 2 divided by 2 pi R)."""
    return X - E


def valve_flow(x_v, phi, params):
    """Flow through the micro-valve Q_e [m^3/s].

    Q_e = C_d * 2 pi R * x_v * sqrt(2/rho) * ssqrt(P0/2 - sgn_s(x_v) * phi)
    (MODEL.md section 3; the seed's eq. 6 with the square root it lost).
    """
    p = params
    dp = 0.5 * p.P0 - sgn_s(x_v, p.x_eps) * phi
    return p.C_d * (2.0 * math.pi) * p.R * x_v * jnp.sqrt(2.0 / p.rho) * ssqrt(dp, p.p_tr)


def valve_chamber_rate(Q_e, dE, params):
    """d(phi)/dt from (V_e / B) dphi/dt = Q_e - S_e dE (seed eq. 7, compressible) [Pa/s]."""
    return (params.B / params.V_e) * (Q_e - params.S_e * dE)


def valve_time_constant(params):
    """Small-signal time constant of E following X at rest [s].

    Linearising S_e dE = Q_e about x_v = 0, phi = 0 (incompressible chambers) gives
    tau = S_e / (C_d 2 pi R sqrt(2/rho) ssqrt(P0/2)); seed section 3.2 quotes about 1.5 ms.
    """
    p = params
    return p.S_e / (p.C_d * 2.0 * math.pi * p.R * jnp.sqrt(2.0 / p.rho) * ssqrt(0.5 * p.P0, p.p_tr))
