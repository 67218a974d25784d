"""Actuator chamber and payload (MODEL.md section 3; seed eqs. 9, 21, 27, 37)."""

from __future__ import annotations

from .friction import friction_force


def chamber_volume(Y, params):
    """V_v(Y) = V0 + S_v (L0/2 + Y) [m^3] (seed eq. 27, repaired: a volume, not a length)."""
    return params.V0 + params.S_v * (0.5 * params.L0 + Y)


def chamber_pressure_rate(Q, Y, dY, params):
    """dP_v/dt from (V_v(Y) / B) dP_v/dt = Q - S_v dY (seed eq. 9, compressible) [Pa/s]."""
    return (params.B / chamber_volume(Y, params)) * (Q - params.S_v * dY)


def payload_acceleration(dY, P_v, F_c, params):
    """ddY from m ddY = S_v P_v - F_c - F_f(dY) [m/s^2] (seed eq. 37 plus friction)."""
    return (params.S_v * P_v - F_c - friction_force(dY, params)) / params.m
