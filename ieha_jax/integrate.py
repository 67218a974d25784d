"""Fixed-step implicit schemes for the IEHA model.

Why implicit, and which terms
-----------------------------
The IEHA equations are stiff in three places (nominal parameters of MODEL.md):

* the valve chambers: (V_e/B) dphi/dt = Q_e - S_e dE couples phi to the barrel with
  B/V_e ~ 5e15 Pa/m^3; the barrel/chamber oscillation has
  sqrt(2 S_e^2 B / (V_e m_e)) ~ 5e4 rad/s;
* the orifice: dQ_e/dphi ~ C_d 2 pi R x_v sqrt(2/rho) / sqrt(p_tr) near a zero
  pressure difference, so the relaxation rate (B/V_e) dQ_e/dphi reaches ~1e7 1/s,
  and it is strongly nonlinear there: when the valve opens, phi runs to P0/2 (the
  orifice chokes) within a microsecond;
* the actuator chamber: (V_v/B) dP_v/dt = Q - S_v dY couples P_v to the payload and,
  through Q(E) and the pistons' force S_p P_v cos(theta), to the barrel; with
  B = 1e12 (the incompressible limit) these rates grow by a factor ~600.

An explicit step at dt = 1e-5 s is unstable on every one of them. The stiff rates
touch E, dE, phi, Y, dY and P_v, i.e. every state but z, so the implicit part is the
whole state vector (7 x 7): the schemes solve their stage equations with the exact
Jacobian df/dy of the full vector field (`jax.linearize` + `jax.vmap`). The inputs
(X, F_c, omega, theta, Y_ref) are known functions of time and enter explicitly.

Schemes
-------
* ``"sdirk2"`` (default): Alexander's (1977) two-stage SDIRK method, order 2,
  L-stable and stiffly accurate, gamma = 1 - 1/sqrt(2). Each stage
  Y_i = y + h sum_j a_ij f(t + c_j h, Y_j) is solved by ``n_newton`` = 5 Newton
  iterations: four with the matrix I - gamma h J formed at the stage's predictor
  (chord iterations), then one with the exact Jacobian at the iterate. Fully implicit stages matter here: linearly implicit
  (Rosenbrock) schemes take one linearisation per step, and across the choking of
  the orifice (a square root near zero) that linearisation is so poor that they
  drift onto a wrong trajectory (measured: ROS2 errs by 0.5-1.5 % of range at
  dt = 1e-5 on valve steps and on the seed's Fig. 5 scenario, RODAS4 by up to 70 %
  on valve steps); SDIRK2 with Newton stays within 0.05 % (benchmarks README).
* ``"sdirk3"``: Alexander's three-stage SDIRK, order 3, same construction.
* ``"ros2"``: the two-stage Rosenbrock W-method of Verwer et al. (1999),
  gamma = 1 + 1/sqrt(2); one Jacobian a step, cheaper and less accurate.
* ``"euler"``: implicit Euler with Newton (order 1), for convergence studies.

Stability: for y' = lambda y all four are L-stable, R(z) -> 0 as z -> -inf, so the
fast modes are damped in one step whatever h*lambda is, instead of ringing (the
trapezoidal rule would ring with |R| -> 1). Stiff accuracy (the step's result is
the last stage, which satisfies the stage equation) keeps the fast, quasi-static
variables (phi on the valve's slow manifold) consistent with the slow ones.

Differentiation: no derivative flows through the chord iterations; it flows only
through the last Newton step, whose matrix is held out of the derivative
(`jax.lax.stop_gradient`). That step's derivative is the implicit function
theorem's, dY = (I - gamma h J)^-1 (d base + gamma h df), so `grad` and `jacfwd`
need no second derivatives of f and cost a small multiple of a forward run. It
equals the derivative of the discrete map to the extent that Newton converged:
with 5 iterations, within a few 1e-6 relative of central finite differences on
a 20,000-step run (measured; 3 iterations gave 2e-4, hence 5).

The states are scaled to order one before the step (`STATE_SCALES`): the scaling
does not change the schemes' results in exact arithmetic but keeps the 7 x 7
factorisation well conditioned in float32.
"""

from __future__ import annotations

import math
from typing import Callable

import jax
import jax.numpy as jnp
from jax.scipy.linalg import lu_factor, lu_solve

STATE_SCALES = (5e-4, 0.5, 1e5, 0.1, 0.1, 1e6, 0.1)
"""Typical magnitudes of (E [m], dE [m/s], phi [Pa], Y [m], dY [m/s], P_v [Pa], z [m s])."""

_G2 = 1.0 - 1.0 / math.sqrt(2.0)
_G3 = 0.435866521508459
SDIRK_TABLEAUS = {
    # Alexander (1977), order 2; b = last row of a (stiffly accurate).
    "sdirk2": dict(a=((_G2,), (1.0 - _G2, _G2)), c=(_G2, 1.0), gamma=_G2),
    # Alexander (1977), order 3.
    "sdirk3": dict(
        a=((_G3,), ((1.0 - _G3) / 2.0, _G3),
           (-(6 * _G3**2 - 16 * _G3 + 1) / 4.0, (6 * _G3**2 - 20 * _G3 + 5) / 4.0, _G3)),
        c=(_G3, (1.0 + _G3) / 2.0, 1.0), gamma=_G3),
    "euler": dict(a=((1.0,),), c=(1.0,), gamma=1.0),
}
GAMMA_ROS2 = 1.0 + 1.0 / math.sqrt(2.0)
METHODS = ("sdirk2", "sdirk3", "ros2", "euler")
ORDER = {"sdirk2": 2, "sdirk3": 3, "ros2": 2, "euler": 1}
DEFAULT_NEWTON = 5


def _jacobian(f, y):
    """f(y) and the exact Jacobian df/dy (n x n) from one linearisation."""
    ydot, f_lin = jax.linearize(f, y)
    eye = jnp.eye(y.shape[-1], dtype=y.dtype)
    return ydot, jax.vmap(f_lin, out_axes=1)(eye)


def _newton_matrix(f, y, gh, *, differentiate=False):
    """LU of I - gh J at y, held out of the derivative unless asked; also f(y)."""
    fy, J = _jacobian(f, y)
    if not differentiate:
        J = jax.lax.stop_gradient(J)
    W = jnp.eye(y.shape[-1], dtype=y.dtype) - gh * J
    return fy, lu_factor(W)


def sdirk_step(y, f_at: Callable, h, *, tableau, n_newton: int = DEFAULT_NEWTON):
    """One SDIRK step for y' = f(t, y); ``f_at(tau)`` returns y -> f(t + tau, y).

    Stage i solves G(Y) = Y - base_i - gamma h f(t + c_i h, Y) = 0 with
    base_i = y + h sum_{j<i} a_ij k_j, by Newton from the previous stage's value
    (y for the first stage; an explicit predictor such as y + h k_{i-1} overshoots
    on the stiff components); the step returns the last stage.
    """
    a, c, gamma = tableau["a"], tableau["c"], tableau["gamma"]
    gh = gamma * h
    ks = []
    Y = y
    for i in range(len(c)):
        fi = f_at(c[i] * h)
        base = y + h * sum(aij * kj for aij, kj in zip(a[i][:-1], ks)) if ks else y
        # Chord iterations with the matrix at the predictor; no derivative flows
        # through them (Y is cut below).
        fY, lu = _newton_matrix(fi, Y, gh)
        for it in range(n_newton - 1):
            if it:
                fY = fi(Y)
            Y = Y - lu_solve(lu, Y - base - gh * fY)
        # A last Newton step with the exact Jacobian at the iterate: it sharpens the
        # solution (quadratic convergence) and carries the derivative, which is the
        # implicit function theorem's dY = (I - gh J)^-1 (d base + gh df).
        Y = jax.lax.stop_gradient(Y)
        fY, lu = _newton_matrix(fi, Y, gh)
        Y = Y - lu_solve(lu, Y - base - gh * fY)
        ks.append((Y - base) / gh)
    return Y


def ros2_step(y, f_at: Callable, h):
    """One ROS2 step (Verwer et al. 1999), order 2 for any Jacobian approximation:

        (I - gamma h J) k1 = f(t, y)
        (I - gamma h J) k2 = f(t + h, y + h k1) - 2 k1
        y_new = y + h (3/2 k1 + 1/2 k2)
    """
    # The matrix is part of the scheme's result here, so it is differentiated.
    fy, lu = _newton_matrix(f_at(0.0), y, GAMMA_ROS2 * h, differentiate=True)
    k1 = lu_solve(lu, fy)
    k2 = lu_solve(lu, f_at(h)(y + h * k1) - 2.0 * k1)
    return y + h * (1.5 * k1 + 0.5 * k2)


def get_stepper(method: str, *, n_newton: int = DEFAULT_NEWTON):
    """The step function ``(y, f_at, h) -> y_new`` of a method name."""
    if method == "ros2":
        return ros2_step
    if method in SDIRK_TABLEAUS:
        tab = SDIRK_TABLEAUS[method]
        return lambda y, f_at, h: sdirk_step(y, f_at, h, tableau=tab, n_newton=n_newton)
    raise ValueError(f"unknown integration method {method!r}; choose one of {METHODS}")
