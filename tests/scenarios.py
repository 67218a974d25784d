"""Scenarios shared by the simulator tests, with one jitted `simulate` and cached references.

Compiling a simulation costs seconds on a CI core, running one costs a fraction of
that, so every test module that simulates goes through `run`: one `jax.jit` of
`simulate` whose cache is keyed on the inputs' shapes and the static options, so the
same scenario shape compiles once per session whatever the parameters (they are
traced) or the input values. Input signals built by `FunctionInputs` carry their
function in the pytree's static part, so those are built once here (`lru_cache`) and
reused. The numpy/scipy reference solutions (seconds each) are cached the same way.
"""

from __future__ import annotations

import functools
import math

import jax
import jax.numpy as jnp
import numpy as np

from ieha_jax import RPM, FunctionInputs, Params, PiecewiseLinearInputs, simulate, substeps_for
from reference_numpy import NumpyIEHA, constant_speed

OMEGA = 3000.0 * RPM
"""Nominal shaft speed, seed Table 1 [rad/s]."""

_SIM = jax.jit(simulate, static_argnames=("dt", "method", "newton_tol", "max_newton", "anti_windup",
                                         "record_every", "n_substeps", "checkpoint"))


def run(inputs, params=None, *, dt, **options):
    """`simulate` under one shared `jax.jit` (sub-steps derived from ``dt`` outside it)."""
    params = Params() if params is None else params
    return _SIM(inputs, params, dt=dt, n_substeps=substeps_for(inputs.t, dt), **options)


def relative_error(sim, ref):
    """max |sim - ref| / (max ref - min ref): the error as a fraction of the signal's range."""
    sim, ref = np.asarray(sim, dtype=np.float64), np.asarray(ref, dtype=np.float64)
    return float(np.max(np.abs(sim - ref)) / np.ptp(ref))


# --- valve steps on a 10 kHz grid (a CSV's sampling) ---------------------------------
STEP_H = 1e-4
"""Sample interval of the step scenarios [s] (10 kHz)."""
STEP_T = 0.03
"""Length of the step scenarios [s]: ~20 valve time constants, ~4 payload time constants m/b_v."""
STEP_AT = 1e-3
"""The valve steps between the samples at STEP_AT - STEP_H and STEP_AT [s]."""


def step_grid():
    return np.arange(round(STEP_T / STEP_H) + 1) * STEP_H


def step_X(amplitude):
    t = step_grid()
    return np.where(t >= STEP_AT - 1e-12, amplitude, 0.0)


def valve_step_inputs(amplitude=3e-4, F_c=0.0, omega=OMEGA, dtype=jnp.float64):
    """X steps from 0 to ``amplitude`` [m] against a constant force ``F_c`` [N]."""
    t = step_grid()
    return PiecewiseLinearInputs.open_loop(jnp.asarray(t, dtype=dtype),
                                           jnp.asarray(step_X(amplitude), dtype=dtype),
                                           jnp.asarray(F_c, dtype=dtype),
                                           jnp.asarray(omega, dtype=dtype))


@functools.lru_cache(maxsize=None)
def step_reference(amplitude=3e-4, F_c=0.0):
    """Radau (rtol 1e-9) on the same piecewise-linear X; states at the step grid."""
    t, X = step_grid(), step_X(amplitude)
    w, th = constant_speed(OMEGA)
    model = NumpyIEHA(X=lambda tt: float(np.interp(tt, t, X)), F_c=lambda tt: F_c, omega=w, theta=th)
    return _solve(model, t)


# --- the seed's Fig. 5 scenario -------------------------------------------------------
FIG5_T = 0.2
FIG5_H = 1e-5
"""Output grid of the Fig. 5 scenario [s]: every 1e-5 s, fine enough to difference the
acceleration for the jerk test."""
FIG5_X = 0.5e-3      # amplitude of X [m], seed section 3.2
FIG5_PX = 0.05       # period of X [s]
FIG5_F = 40 * 9.81   # amplitude of F_c [N] ("40 kg")
FIG5_PF = 0.1        # period of F_c [s]


@functools.lru_cache(maxsize=None)
def fig5_inputs():
    t = jnp.asarray(np.arange(round(FIG5_T / FIG5_H) + 1) * FIG5_H)
    return FunctionInputs.from_functions(
        t, X=lambda tt: FIG5_X * jnp.sin(2 * jnp.pi * tt / FIG5_PX),
        F_c=lambda tt: FIG5_F * jnp.sin(2 * jnp.pi * tt / FIG5_PF), omega=OMEGA)


@functools.lru_cache(maxsize=None)
def fig5_reference():
    t = np.asarray(fig5_inputs().t)
    w, th = constant_speed(OMEGA)
    model = NumpyIEHA(X=lambda tt: FIG5_X * math.sin(2 * math.pi * tt / FIG5_PX),
                      F_c=lambda tt: FIG5_F * math.sin(2 * math.pi * tt / FIG5_PF), omega=w, theta=th)
    return _solve(model, t)


def _solve(model, t):
    with np.errstate(over="ignore"):  # scipy's numerical Jacobian probes huge factors
        sol = model.solve(t)
    if sol.status != 0:
        raise RuntimeError(f"the scipy reference failed: {sol.message}")
    names = ("E", "dE", "phi", "Y", "dY", "P_v", "z")
    return {"t": sol.t, **{n: sol.y[i] for i, n in enumerate(names)}}
