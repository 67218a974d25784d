"""Sensor dynamics of MODEL.md section 5: a first-order lag between the model and a file's column.

"A first-order lag of time constant tau on channel c means the file's column is m_c
with tau*dm_c/dt = c(t) - m_c, m_c = c at the first sample, c(t) the model's value."

The model's value is known at the samples; between them it is taken linear (as the
inputs are, MODEL.md section 1). For c linear on [t_k, t_k+1] (step h) the ODE has the
exact solution

    m_k+1 = a m_k + (1 - a) c_k+1 + (c_k+1 - c_k) (a - tau (1 - a) / h),  a = exp(-h / tau),

so `first_order_lag` is exact for that c(t) at any h / tau, and differentiable in c and
tau (a `lax.scan`; `jacfwd` and `jvp` through it are exact).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp


def first_order_lag(t, c, tau):
    """m at the samples t of tau dm/dt = c - m, m = c at the first sample, c linear between
    samples (module docstring): exact, traceable and differentiable in c and tau.

    Args:
      t: sample times [s], strictly increasing, shape (n,).
      c: the model's value at the samples, shape (n,).
      tau: the time constant [s] (> 0), a scalar (may be traced)."""
    h = t[1:] - t[:-1]
    x = h / tau
    one_minus_a = -jnp.expm1(-x)            # 1 - a without cancellation at h << tau
    a = 1.0 - one_minus_a
    ramp = a - one_minus_a / x              # a - tau (1 - a) / h: -x/2 at h << tau (the trapezoid), 0 at h >> tau

    def step(m, seg):
        c0, c1, a_k, b_k, r_k = seg
        m1 = a_k * m + b_k * c1 + r_k * (c1 - c0)
        return m1, m1

    _, tail = jax.lax.scan(step, c[0], (c[:-1], c[1:], a, one_minus_a, ramp))
    return jnp.concatenate([c[:1], tail])
