"""Micro-pump barrel with its end stops (MODEL.md section 3; seed eqs. 12, 36)."""

from __future__ import annotations

import jax.numpy as jnp

from .smooth import softplus_k, step_k


def stop_force(E, dE, params):
    """Force of the barrel end stops at +-E_max [N] (smooth spring and damper)."""
    p = params
    spring = -p.k_stop * (softplus_k(E - p.E_max) - softplus_k(-p.E_max - E))
    damper = -p.c_stop * dE * (step_k(E - p.E_max) + step_k(-p.E_max - E))
    return spring + damper


def barrel_acceleration(E, dE, phi, P_v, theta, params):
    """ddE from m_e ddE = 2 S_e phi + S_p P_v cos(theta) - b_e dE + F_stop [m/s^2]."""
    p = params
    force = 2.0 * p.S_e * phi + p.S_p * P_v * jnp.cos(theta) - p.b_e * dE + stop_force(E, dE, p)
    return force / p.m_e


def barrel_rest_phi(P_v, theta, params):
    """The phi that holds the barrel at rest against the pistons: -S_p P_v cos(theta) / (2 S_e) [Pa]."""
    return -params.S_p * P_v * jnp.cos(theta) / (2.0 * params.S_e)
