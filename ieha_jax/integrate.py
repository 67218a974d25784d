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
touch E, dE, phi, Y, dY and P_v (and z in closed loop, through the PI law), so every
state is treated implicitly: each stage equation Y = base + gamma h f(t_i, Y) is
solved for the whole state. The inputs (X, F_c, omega, theta, Y_ref) are known
functions of time and enter explicitly.

The stage equations are solved with their structure (`stage_solve`):

* the kinematic rows E' = dE and Y' = dY are linear, so E = base_E + gamma h dE and
  Y = base_Y + gamma h dY are substituted and Newton runs on the other states only:
  (dE, phi, dY, P_v) in open loop, plus z in closed loop (in open loop z' = 0, z is
  carried unchanged). The 4 x 4 (5 x 5) Newton matrix I - gamma h dG/dv, v the
  unknowns, comes from `jax.linearize` and is factorised by Gaussian elimination
  written out over its scalar entries (no pivoting: the matrix is I plus gamma h times
  a damping-dominated Jacobian, its pivots stay >= 1 at the nominal parameters), which
  XLA fuses into a few kernels instead of a LAPACK call per solve;
* one Newton matrix per step, formed at the first stage's predictor, serves every
  stage (SDIRK stages share gamma); the iterations are chord iterations in a
  `lax.while_loop` (the first one as straight-line code before it), stopped when the
  estimated remaining error, rho / (1 - rho) times the last correction (Hairer &
  Wanner's rule, rho the contraction rate: measured in the stage, else carried from
  the earlier stages and steps, aged towards 1 and floored at `RATE_FLOOR`), meets
  `newton_tol` on the scaled states; the matrix is formed afresh at the iterate
  whenever an iteration contracts by less than `REFRESH_RATE` (the orifice choking
  when the valve opens): Newton is then converged at every stage, not just iterated
  a fixed number of times;
* predictors: each stage starts from y + h int_0^{c_i} p, p the polynomial (degree
  <= `PREDICTOR_DEGREE`) through the rates known so far in the step: k = f(t, y),
  carried from the previous step (its last stage's rate: the schemes are stiffly
  accurate), and the earlier stages' rates. Measured on the seed's Fig. 5 scenario at
  dt = 1e-5: ~1.8 chord iterations a stage with sdirk2, ~1.3 with esdirk4 (more at the
  valve steps' first instants, up to ~40 while the orifice chokes at B = 1e12).

Schemes
-------
* ``"sdirk2"`` (default): Alexander's (1977) two-stage SDIRK method, order 2,
  L-stable and stiffly accurate, gamma = 1 - 1/sqrt(2). Fully implicit stages matter
  here: linearly implicit (Rosenbrock) schemes take one linearisation per step, and
  across the choking of the orifice (a square root near zero) that linearisation is
  so poor that they drift onto a wrong trajectory (measured: ROS2 errs by 0.5-1.5 %
  of range at dt = 1e-5 on valve steps and on the seed's Fig. 5 scenario, RODAS4 by
  up to 70 % on valve steps); SDIRK2 with converged Newton stays within 0.013 %.
* ``"sdirk3"``: Alexander's three-stage SDIRK, order 3, same construction (stage
  order 1: at the valve steps it is no more accurate than sdirk2).
* ``"esdirk4"``: Kennedy & Carpenter's (2003) ESDIRK4(3)6L[2]SA, order 4, stage
  order 2, L-stable, stiffly accurate: an explicit first stage (the carried rate, so
  free) and five implicit ones. At dt = 1e-5 on the seed's Fig. 5 scenario it errs
  by 3e-7 of range against sdirk2's 1.2e-4, for about twice the cost; at the valve
  steps, where the choking orifice is resolved by no scheme at this dt, all schemes
  err alike (5e-5).
* ``"kvaerno4"``, ``"kvaerno5"``: Kvaerno's (2004) ESDIRKs of order 4 (four implicit
  stages) and 5 (six), L-stable and stiffly accurate (stages beyond t + h evaluate
  the inputs' current segment extrapolated).
* ``"ros2"``: the two-stage Rosenbrock W-method of Verwer et al. (1999),
  gamma = 1 + 1/sqrt(2); one 7 x 7 Jacobian a step, for comparison.
* ``"euler"``: implicit Euler with the same Newton solver (order 1), for
  convergence studies.

Stability: for y' = lambda y all of them are L-stable, R(z) -> 0 as z -> -inf, so the
fast modes are damped in one step whatever h*lambda is, instead of ringing (the
trapezoidal rule would ring with |R| -> 1). Stiff accuracy (the step's result is
the last stage, which satisfies the stage equation) keeps the fast, quasi-static
variables (phi on the valve's slow manifold) consistent with the slow ones.

Differentiation: each stage solve is a `jax.lax.custom_root`, so no derivative flows
through the iterations; the stage's derivative is the implicit function theorem's,
dv = (I - gamma h dG/dv)^-1 (d base + gamma h df), with the exact Jacobian at the
converged stage value. It is the derivative of the discrete scheme (to the Newton
tolerance: 1e-8 on the scaled states in float64), needs no second derivatives of f,
works in forward (`jvp`, `jacfwd`) and reverse (`grad`) mode, and costs a small
multiple of a forward run.

The states are scaled to order one before the step (`STATE_SCALES`): the scaling
does not change the schemes' results in exact arithmetic but keeps the elimination
well conditioned in float32.
"""

from __future__ import annotations

import math
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np
from jax.scipy.linalg import lu_factor, lu_solve

STATE_SCALES = (5e-4, 0.5, 1e5, 0.1, 0.1, 1e6, 0.1)
"""Typical magnitudes of (E [m], dE [m/s], phi [Pa], Y [m], dY [m/s], P_v [Pa], z [m s])."""

KINEMATIC = ((0, 1), (3, 4))
"""Pairs (i, j) of state indices with y_i' = y_j exactly: E' = dE, Y' = dY (MODEL.md section 3)."""
IMPLICIT_OPEN_LOOP = (1, 2, 4, 5)
"""Newton unknowns in open loop: dE, phi, dY, P_v (z' = 0)."""
IMPLICIT_CLOSED_LOOP = (1, 2, 4, 5, 6)
"""Newton unknowns in closed loop: dE, phi, dY, P_v, z."""

MAX_NEWTON = 100
"""Chord iterations a stage may take before it is reported as not converged."""
REFRESH_RATE = 0.5
"""The Newton matrix is formed afresh when an iteration shrinks the step by less than this."""
RATE_AGEING = 0.8
"""Exponent applied to the carried contraction rate at each step (RADAU5's choice)."""
RATE_FLOOR = 0.01
"""Smallest contraction rate the stopping rule believes. Measured rates can be far
smaller than the chord iteration's (the matrix is fresh at the first stage, or was
just refreshed); with no floor, Fig. 5 at dt = 1e-5 stopped with Newton errors of
~5e-6 of phi's scale at a tolerance of 1e-9."""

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
    # Kennedy & Carpenter (2003), ESDIRK4(3)6L[2]SA: order 4, stage order 2, L-stable,
    # stiffly accurate; the first stage is explicit, f(t, y), which is the previous
    # step's last rate (the k the step is given). Rows: the implicit stages 2..6.
    "esdirk4": dict(
        a=((1 / 4, 1 / 4),
           (8611 / 62500, -1743 / 31250, 1 / 4),
           (5012029 / 34652500, -654441 / 2922500, 174375 / 388108, 1 / 4),
           (15267082809 / 155376265600, -71443401 / 120774400, 730878875 / 902184768,
            2285395 / 8070912, 1 / 4),
           (82889 / 524892, 0.0, 15625 / 83664, 69875 / 102672, -2260 / 8211, 1 / 4)),
        c=(1 / 2, 83 / 250, 31 / 50, 17 / 20, 1.0), gamma=1 / 4, explicit_first=True),
    # Kvaerno (2004), the 4/3 ESDIRK: order 4, L-stable, stiffly accurate, 4 implicit stages.
    "kvaerno4": dict(
        a=((0.5728160625, 0.5728160625),
           (0.16723546204189954, -0.14294653686128728, 0.5728160625),
           (0.26260329027397794, -0.3119043274147849, 0.4764849746408077, 0.5728160625),
           (0.1972165483210286, 0.1768437839066134, 0.8154421814035516, -0.762318576131193, 0.5728160625)),
        c=(1.145632125, 0.5971049876806123, 1.0000000000000007, 1.0000000000000004), gamma=0.5728160625, explicit_first=True),
    # Kvaerno (2004), the 5/4 ESDIRK: order 5, L-stable, stiffly accurate, 6 implicit stages.
    "kvaerno5": dict(
        a=((0.26, 0.26),
           (0.13, 0.8403332099679081, 0.26),
           (0.22371961478320504, 0.476755323197997, -0.06470895363112615, 0.26),
           (0.16648564323248322, 0.1045001884159172, 0.03631482272098715, -0.13090704451073998, 0.26),
           (0.13855640231268224, 0.0, -0.04245337201752043, 0.02446657898003141, 0.6194303907248068, 0.26),
           (0.13659751177640292, 0.0, -0.05496908796538376, -0.04118626728321046, 0.629933048990164, 0.06962479448202728, 0.26)),
        c=(0.52, 1.230333209967908, 0.8957659843500759, 0.43639360985864756, 1.0, 1.0), gamma=0.26, explicit_first=True),
}
GAMMA_ROS2 = 1.0 + 1.0 / math.sqrt(2.0)
METHODS = ("sdirk2", "sdirk3", "esdirk4", "kvaerno4", "kvaerno5", "ros2", "euler")
ORDER = {"sdirk2": 2, "sdirk3": 3, "esdirk4": 4, "kvaerno4": 4, "kvaerno5": 5, "ros2": 2, "euler": 1}


def newton_tol(dtype) -> float:
    """Default Newton tolerance on the scaled states: 1e-8 in float64, 1e-5 in float32.

    A stage stops when its estimated remaining error, rho / (1 - rho) times the last
    correction (rho the chord contraction rate, `stage_solve`), meets the tolerance.
    Measured (Fig. 5, dt = 1e-5, against a solve to 1e-13): the stages are solved to
    1e-8 (sdirk2) and 3e-8 (esdirk4) of each state's scale, far below the schemes' own
    errors (1.2e-4 and 3.2e-7 of range, unchanged in the digits shown), with 3.6 and
    6.4 chord iterations a step (stopping on the correction alone: 4.4 and 8.4).
    """
    return 1e-8 if jnp.finfo(dtype).bits > 32 else 1e-5


# --- small dense linear algebra, written over scalars ----------------------------------

def _lu_factor_unrolled(W):
    """In-place LU (Doolittle, no pivoting) of an n x n nested list of scalars.

    Returns the factors in one nested list: the multipliers below the diagonal, U above
    it, and 1 / U_kk on it (so that a solve needs no division)."""
    n = len(W)
    M = [list(row) for row in W]
    for k in range(n):
        inv = 1.0 / M[k][k]
        M[k][k] = inv
        for i in range(k + 1, n):
            l = M[i][k] * inv
            M[i][k] = l
            for j in range(k + 1, n):
                M[i][j] = M[i][j] - l * M[k][j]
    return M


def _lu_solve_unrolled(M, b):
    """Solve with the factors of `_lu_factor_unrolled`; ``b`` is a list of n arrays
    (scalars, or any batch of right-hand sides)."""
    n = len(b)
    r = list(b)
    for k in range(n):
        for i in range(k + 1, n):
            r[i] = r[i] - M[i][k] * r[k]
    x = [None] * n
    for i in reversed(range(n)):
        s = r[i]
        for j in range(i + 1, n):
            s = s - M[i][j] * x[j]
        x[i] = s * M[i][i]
    return x


def _to_array(M):
    return jnp.stack([jnp.stack(row) for row in M])


def _to_lists(A):
    n = A.shape[0]
    return [[A[i, j] for j in range(n)] for i in range(n)]


def _dense(linear_fn, n, dtype):
    """The n x n matrix of a linear map R^n -> R^n (its columns: the images of the unit vectors)."""
    return jax.vmap(linear_fn, out_axes=1)(jnp.eye(n, dtype=dtype))


def _factor(A):
    """LU factors (as an n x n array) of the matrix A, by `_lu_factor_unrolled`."""
    return _to_array(_lu_factor_unrolled(_to_lists(A)))


def _factor_at(g, v):
    """LU factors (as an n x n array) of the Jacobian of g at v."""
    _, lin = jax.linearize(g, v)
    return _factor(_dense(lin, v.shape[0], v.dtype))


def _max_abs(x):
    """max_i |x_i| of a short vector as scalar operations (fusable, unlike a reduction)."""
    d = jnp.abs(x[0])
    for i in range(1, x.shape[0]):
        d = jnp.maximum(d, jnp.abs(x[i]))
    return d


def _solve_factored(LU, r):
    n = r.shape[0]
    return jnp.stack(_lu_solve_unrolled(_to_lists(LU), [r[i] for i in range(n)]))


# --- one stage ------------------------------------------------------------------------

def stage_solve(G, v0, LU=None, rate=None, *, tol: float, max_iter: int = MAX_NEWTON):
    """Solve G(v) = 0 by chord Newton from ``v0``; differentiable by the implicit function theorem.

    ``LU`` is the factorised Newton matrix to start with (formed at ``v0`` when None);
    it is formed afresh at the iterate when an iteration contracts by less than
    `REFRESH_RATE`. ``rate`` is a contraction rate observed before (earlier stages or steps).
    Returns ``(v, LU, rate, iterations, converged)``; only ``v`` carries derivatives
    (`jax.lax.custom_root`: dv = -(dG/dv)^-1 dG/dparams at the root).
    """
    def solve(g, v_start):
        dtype = v_start.dtype
        lu0 = _factor_at(g, v_start) if LU is None else LU
        rate0 = jnp.asarray(1.0, dtype) if rate is None else rate
        noise = 1e3 * jnp.finfo(dtype).eps

        def chord(v, lu, dn, rho):
            dv = _solve_factored(lu, g(v))
            d = _max_abs(dv)
            # A contraction rate measured from corrections at rounding level is noise.
            rho = jnp.where(jnp.isfinite(dn) & (d > noise), d / dn, rho)
            # The error left after this correction is about rho / (1 - rho) times it
            # (Hairer & Wanner, IV.8): stop when that meets the tolerance.
            r = jnp.maximum(rho, RATE_FLOOR)
            done = (d <= tol) | ((r < 0.5) & (r * d <= (1.0 - r) * tol))
            return v - dv, d, rho, done

        def body(carry):
            v, lu, k, dn, rho, _ = carry
            v, d, rho, done = chord(v, lu, dn, rho)
            # Poor contraction: the matrix no longer describes G here (the orifice chokes).
            lu = jax.lax.cond((d > REFRESH_RATE * dn) & (d > tol), lambda: _factor_at(g, v), lambda: lu)
            return v, lu, k + 1.0, d, rho, done

        def cond(carry):
            _, _, k, _, _, done = carry
            return (~done) & (k < max_iter)

        inf = jnp.asarray(jnp.inf, dtype)
        # The first iteration as straight-line code, fused with the stage's setup; the
        # loop runs only when it has not met the tolerance.
        v1, d1, rho1, done1 = chord(v_start, lu0, inf, rate0)
        init = (v1, lu0, jnp.ones((), dtype), d1, rho1, done1)
        v, lu, k, _, rho, done = jax.lax.while_loop(cond, body, init)
        # Counters as floats: custom_root gives its auxiliary outputs float tangents.
        return v, (lu, rho, k, done.astype(dtype))

    def tangent_solve(lin, b):
        return _solve_factored(_factor(_dense(lin, b.shape[0], b.dtype)), b)

    v, aux = jax.lax.custom_root(G, v0, solve, tangent_solve, has_aux=True)
    return (v,) + tuple(jax.lax.stop_gradient(a) for a in aux)


# --- steps ----------------------------------------------------------------------------

PREDICTOR_DEGREE = 2
"""Degree of the polynomial through the step's known rates that predicts each stage.
Measured on the seed's Fig. 5 at dt = 1e-5 (chord iterations a step, sdirk2 /
esdirk4, Newton tolerance 1e-10): degree 0, i.e. the last stage extrapolated with its
rate, 5.33 / 12.6; degree 1, 5.14 / 11.5; degree 2, 5.14 / 11.2; degree 3, 5.14 / 11.1."""


def _predictor_weights(nodes, c, degree):
    """w_j with y + h sum_j w_j k_j = y + h int_0^c p: p interpolates the rates k_j at
    the last ``degree + 1`` nodes (times / h) of the step; weights for every node."""
    sel = list(range(len(nodes)))[-(degree + 1):]
    x = np.asarray([nodes[i] for i in sel])
    w = np.zeros(len(nodes))
    for m, i in enumerate(sel):
        others = np.delete(x, m)
        poly = np.poly(others) / np.prod(x[m] - others) if len(others) else np.array([1.0])
        w[i] = np.polyval(np.polyint(poly), c)
    return [float(v) for v in w]

def sdirk_step(y, f_at: Callable, h, *, k_prev, rate_prev=None, tableau, implicit=IMPLICIT_OPEN_LOOP,
               kinematic=KINEMATIC, tol: float | None = None, max_iter: int = MAX_NEWTON):
    """One SDIRK step for y' = f(t, y) on scaled states; ``f_at(tau)`` returns y -> f(t + tau, y).

    Stage i solves Y_i = base_i + gamma h f(t + c_i h, Y_i), base_i = y + h sum_{j<i}
    a_ij k_j, for the ``implicit`` components, the ``kinematic`` ones (y_i' = s_j/s_i
    y_j in scaled units) substituted and the others (rate identically zero) carried.
    ``k_prev`` = f(t, y) (the previous step's last rate) makes the first predictor;
    ``rate_prev`` is the last chord contraction rate observed (None: not known).

    Returns ``(y_new, k_new, rate, iterations, converged)``: k_new = f(t + h, y_new),
    the contraction rate to carry, the total chord iterations of the step, and 1.0
    when every stage met the tolerance.
    """
    a, c, gamma = tableau["a"], tableau["c"], tableau["gamma"]
    gh = gamma * h
    tol = newton_tol(y.dtype) if tol is None else tol
    n_state = y.shape[0]
    pos = {i: m for m, i in enumerate(implicit)}
    kin = {i: (pos[j], STATE_SCALES[j] / STATE_SCALES[i]) for i, j in kinematic}

    # Scalar expressions, not index arrays and matrix products: XLA then fuses a stage's
    # arithmetic into a few kernels instead of a gather or a reduction apiece.
    def unknowns(x):
        return jnp.stack([x[i] for i in implicit])

    def assemble(v, base):
        # The unknowns in their slots, the kinematic rows y_i = base_i + gamma h
        # (s_j / s_i) y_j (scaled units), the other rows carried.
        rows = []
        for i in range(n_state):
            if i in pos:
                rows.append(v[pos[i]])
            elif i in kin:
                m, ratio = kin[i]
                rows.append(base[i] + (gh * ratio) * v[m])
            else:
                rows.append(base[i])
        return jnp.stack(rows)

    # An explicit first stage (ESDIRK) is y itself, its rate the given k = f(t, y).
    ks = [k_prev] if tableau.get("explicit_first") else []
    nodes, rates = [0.0], [k_prev]
    # The carried contraction rate, raised towards 1 a little every step (Hairer &
    # Wanner's RADAU5 does the same): after a run of one-iteration stages, which measure
    # no rate, a stage iterates twice again and measures it afresh.
    rate = None if rate_prev is None else rate_prev ** RATE_AGEING
    LU, iters, converged = None, 0.0, 1.0
    for s in range(len(c)):
        fi = f_at(c[s] * h)
        base = y
        for j, kj in enumerate(ks):
            if a[s][j] != 0.0:
                base = base + (h * a[s][j]) * kj
        # Predictor: y plus the integral of the rates known so far in the step
        # (k_prev at its start, then the stages'), interpolated.
        v0 = unknowns(y)
        for w, kj in zip(_predictor_weights(nodes, c[s], PREDICTOR_DEGREE), rates):
            v0 = v0 + (h * w) * unknowns(kj)
        base_v = unknowns(base)

        def G(v, fi=fi, base=base, base_v=base_v):
            return v - base_v - gh * unknowns(fi(assemble(v, base)))

        v, LU, rate, k, ok = stage_solve(G, v0, LU, rate, tol=tol, max_iter=max_iter)
        iters, converged = iters + k, converged * ok
        Ys = assemble(v, base)
        ks.append((Ys - base) / gh)
        if all(abs(c[s] - x) > 1e-9 for x in nodes):
            nodes.append(c[s])
            rates.append(ks[-1])
    return Ys, ks[-1], rate, iters, converged


def ros2_step(y, f_at: Callable, h, *, k_prev=None):
    """One ROS2 step (Verwer et al. 1999), order 2 for any Jacobian approximation:

        (I - gamma h J) k1 = f(t, y)
        (I - gamma h J) k2 = f(t + h, y + h k1) - 2 k1
        y_new = y + h (3/2 k1 + 1/2 k2)

    Returns ``(y_new, f(t, y), 0, 1)``: new state, rate, iterations (none), converged.
    """
    # The matrix is part of the scheme's result here, so it is differentiated.
    fy, f_lin = jax.linearize(f_at(0.0), y)
    n = y.shape[-1]
    lu = lu_factor(jnp.eye(n, dtype=y.dtype) - GAMMA_ROS2 * h * _dense(f_lin, n, y.dtype))
    k1 = lu_solve(lu, fy)
    k2 = lu_solve(lu, f_at(h)(y + h * k1) - 2.0 * k1)
    return y + h * (1.5 * k1 + 0.5 * k2), fy, jnp.zeros((), y.dtype), jnp.ones((), y.dtype)


def initial_carry(k0):
    """The carry a stepper starts from: the rate k0 = f(t0, y0), and no contraction rate
    observed yet (1.0: the first stage iterates until its correction meets the tolerance)."""
    return k0, jnp.ones((), k0.dtype)


def get_stepper(method: str, *, closed_loop: bool = False, tol: float | None = None,
                max_iter: int = MAX_NEWTON):
    """The step function ``(y, carry, f_at, h) -> (y_new, carry_new, iterations, converged)``.

    ``carry`` is ``(k, rate)`` (start from `initial_carry`): k = f(t, y), the first
    stage's predictor, and the last chord contraction rate observed, for the stopping
    rule of `stage_solve`; ``closed_loop`` adds z to the Newton unknowns.
    """
    if method == "ros2":
        def ros2(y, carry, f_at, h):
            y, k, iters, ok = ros2_step(y, f_at, h, k_prev=carry[0])
            return y, (k, carry[1]), iters, ok
        return ros2
    if method in SDIRK_TABLEAUS:
        tab = SDIRK_TABLEAUS[method]
        implicit = IMPLICIT_CLOSED_LOOP if closed_loop else IMPLICIT_OPEN_LOOP

        def sdirk(y, carry, f_at, h):
            k, rate = carry
            y, k, rate, iters, ok = sdirk_step(y, f_at, h, k_prev=k, rate_prev=rate, tableau=tab,
                                               implicit=implicit, tol=tol, max_iter=max_iter)
            return y, (k, rate), iters, ok
        return sdirk
    raise ValueError(f"unknown integration method {method!r}; choose one of {METHODS}")
