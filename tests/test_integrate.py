"""`ieha_jax.integrate`: observed order of accuracy of the schemes, and their stability.

The schemes are driven here by a small scan of the library's own steppers
(`get_stepper`) with a traced number of sub-steps, exactly as `simulate` drives them
(states scaled by `STATE_SCALES`, inputs evaluated at each stage time), so that one
compilation serves every dt; `simulate` itself is checked against the reference at two
dt in test_simulate.py.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ieha_jax import METHODS, STATE_SCALES, FunctionInputs, Params, State, rest_state, state_rates
from ieha_jax.integrate import ORDER, get_stepper, initial_carry
from scenarios import OMEGA, run

# A smooth scenario in the asymptotic regime at dt <= 2.5e-5 s: a small sine X (0.1 mm,
# period 10 ms) against a moderate sine force (100 N, period 20 ms), 20 ms at 3000 rpm.
_H = 1e-4                           # output interval [s]
_N = 200                            # outputs: 20 ms
DTS = (_H / 4, _H / 8, _H / 16)     # 2.5e-5, 1.25e-5, 6.25e-6 s
FINE = 64                           # sub-steps of the fine solution: dt = 1.5625e-6 s


def _X(t):
    return 1e-4 * jnp.sin(2 * jnp.pi * t / 0.01)


def _F_c(t):
    return 100.0 * jnp.sin(2 * jnp.pi * t / 0.02)


_INPUTS = FunctionInputs.from_functions(jnp.arange(_N + 1) * _H, X=_X, F_c=_F_c, omega=OMEGA)


@functools.lru_cache(maxsize=None)
def _solver(method):
    """jit((substeps) -> states at the _N + 1 output times), one compilation per method."""
    # Newton converged far below the discretisation errors measured here (down to 1e-9
    # of range): the default tolerance is sized for the model's use, not for this.
    step = get_stepper(method, tol=1e-12)
    p = Params()
    scales = jnp.asarray(STATE_SCALES)

    def field_at(t0):
        def f_at(tau):
            def f(y):
                rates = state_rates(State.from_array(y * scales), _INPUTS.fn(t0 + tau), p)
                return rates.to_array() / scales
            return f
        return f_at

    @jax.jit
    def solve(substeps):
        h = _H / substeps
        y0 = rest_state(_INPUTS.fn(jnp.zeros(())), p).to_array() / scales

        def segment(carry, k):
            def sub(j, carry):
                y, rate = carry
                y, rate, _, _ = step(y, rate, lambda dtau: field_at(k * _H + j * h)(dtau), h)
                return y, rate
            carry = jax.lax.fori_loop(0, substeps, sub, carry)
            return carry, carry[0]

        _, ys = jax.lax.scan(segment, (y0, initial_carry(field_at(0.0)(0.0)(y0))), jnp.arange(_N, dtype=y0.dtype))
        return jnp.concatenate([y0[None], ys]) * scales

    return solve


@pytest.fixture(scope="module")
def fine():
    # The fifth-order scheme at dt = 1.6e-6 s: ~1e-12 of range from the exact solution
    # (extrapolated from its own errors below), fine enough for the fourth-order ones.
    return np.asarray(_solver("kvaerno5")(FINE))


def _error(states, fine):
    """Worst of E, Y, P_v: max |error| over the run as a fraction of the range."""
    cols = [0, 3, 5]
    err = np.abs(np.asarray(states)[:, cols] - fine[:, cols]).max(axis=0)
    return float(np.max(err / np.ptp(fine[:, cols], axis=0)))


# Allowed deviation of the observed slope from the order. Measured slopes: euler 0.95,
# sdirk2 2.00 (errors 3.8e-5, 9.5e-6, 2.4e-6 of range), sdirk3 2.86, esdirk4 3.89
# (4.2e-7, 3.0e-8, 1.9e-9), kvaerno4 3.74, kvaerno5 4.86. At these dt the next term of
# the error expansion still moves the slope by a few hundredths to a few tenths (more
# for the higher orders, whose errors reach 1e-9 of range).
_SLOPE_TOL = {"euler": 0.15, "sdirk2": 0.2, "sdirk3": 0.3, "esdirk4": 0.3, "kvaerno4": 0.4, "kvaerno5": 0.35}


@pytest.mark.parametrize("method", sorted(_SLOPE_TOL))
@pytest.mark.slow
def test_observed_order(method, fine):
    """The slope of log(error) over log(dt) when halving dt is the method's order."""
    solve = _solver(method)
    errors = [_error(solve(round(_H / dt)), fine) for dt in DTS]
    slope = np.polyfit(np.log(DTS), np.log(errors), 1)[0]
    assert abs(slope - ORDER[method]) < _SLOPE_TOL[method], (slope, errors)


def test_driver_is_simulate():
    """The test's driver integrates as `simulate` does: same states to rounding."""
    traj = run(_INPUTS, dt=_H / 4, newton_tol=1e-12)
    diff = np.abs(np.asarray(traj.state.to_array()) - np.asarray(_solver("sdirk2")(4)))
    assert np.max(diff / np.asarray(STATE_SCALES)) < 1e-10


def test_stable_and_accurate_at_a_large_step(fine):
    """L-stability: at dt = 5e-5 s (5x the default) the stiff modes (the orifice's
    relaxation up to ~1e7 1/s, the barrel/chamber mode ~5e4 rad/s) are damped in a step
    instead of amplified (an explicit scheme blows up at any of these dt), and the error
    stays second order: ~4x the error at 2.5e-5 s (measured 1.5e-4 of range), < 1e-3."""
    states = _solver("sdirk2")(2)
    assert bool(jnp.all(jnp.isfinite(states)))
    assert _error(states, fine) < 1e-3


def test_methods_listed():
    assert set(ORDER) == set(METHODS)
    with pytest.raises(ValueError, match="unknown integration method"):
        get_stepper("rk4")


@pytest.mark.slow
def test_newton_converges_and_says_so_when_it_cannot():
    """Every implicit stage of a valve step (the orifice choking included) meets the
    Newton tolerance, and the trajectory reports it; capped at one chord iteration a
    stage, the same run reports that it did not converge instead of passing silently."""
    from scenarios import valve_step_inputs

    u = valve_step_inputs(3e-4, 200.0)
    ok = run(u, dt=1e-5)
    assert bool(ok.converged) and bool(ok.finite)
    steps = (u.t.shape[0] - 1) * 10
    assert 2.0 <= float(ok.newton_iterations) / steps < 8.0  # ~2.3 a stage: the predictors work
    capped = run(u, dt=1e-5, max_newton=1)
    assert not bool(capped.converged)
