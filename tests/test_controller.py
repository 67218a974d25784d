"""PI controller (`ieha_jax.controller`) and the closed loop through `simulate`."""

from __future__ import annotations

import functools
import inspect

import jax.numpy as jnp
import numpy as np
import pytest

from ieha_jax import (Params, PiecewiseLinearInputs, integrator_rate, pi_command, simulate,
                      state_rates)
from scenarios import OMEGA, run

# A 20 mm reference step at 10 ms, 0.6 s on a 1 kHz grid. With the seed's gains
# (k_p = 0.01, k_i = 0.3) the loop is slow and underdamped (~6 rad/s, zeta ~ 0.1): the
# integrator winds up, X sits at X_max for a third of the run and Y overshoots.
Y_STEP, T_STEP, T_END, H = 0.02, 0.01, 0.6, 1e-3
DT = 2e-5  # qualitative checks: cheap, and within 4e-5 of range of the dt = 1e-5 run (measured)


def _inputs():
    t = np.arange(round(T_END / H) + 1) * H
    return PiecewiseLinearInputs.closed_loop(jnp.asarray(t), jnp.asarray(np.where(t >= T_STEP, Y_STEP, 0.0)),
                                             0.0, OMEGA)


@functools.lru_cache(maxsize=None)
def closed_loop(anti_windup):
    return run(_inputs(), dt=DT, anti_windup=anti_windup)


def test_pi_law_saturates():
    p = Params()
    e = jnp.array([-1.0, -1e-3, 0.0, 1e-3, 1.0])
    z = jnp.array([0.0, 1e-4, 0.0, -1e-4, 0.0])
    X = pi_command(e, z, p)
    np.testing.assert_allclose(X, np.clip(p.k_p * e + p.k_i * z, -p.X_max, p.X_max), rtol=1e-15)
    assert float(X[0]) == -p.X_max and float(X[-1]) == p.X_max


def test_integrator_rate():
    """Without anti-windup dz/dt = e. With it, the same while unsaturated; saturated, the
    back-calculation pulls k_i z towards the saturated command with time T_aw."""
    p = Params()
    assert float(integrator_rate(0.02, 0.5, p)) == 0.02
    assert float(integrator_rate(1e-3, 1e-3, p, anti_windup=True)) == pytest.approx(1e-3, rel=1e-12)
    e, z = 0.02, 0.01                              # k_p e + k_i z = 3.2e-3 > X_max
    excess = p.k_p * e + p.k_i * z - p.X_max
    assert float(integrator_rate(e, z, p, anti_windup=True)) == pytest.approx(
        e - excess / (p.k_i * p.T_aw), rel=1e-12)


def test_anti_windup_is_off_by_default():
    assert inspect.signature(simulate).parameters["anti_windup"].default is False
    assert inspect.signature(state_rates).parameters["anti_windup"].default is False


@pytest.mark.slow
def test_closed_loop_runs_and_saturates():
    """The loop starts at rest with the barrel centred and z = 0 (MODEL.md section 5),
    tracks the step, and the command saturates exactly at X_max (a clip) for a good part
    of the run; the barrel then rides its end stop (E up to E_max + a few um of spring)."""
    p = Params()
    traj = closed_loop(False)
    assert bool(traj.finite)
    assert float(traj.state.E[0]) == 0.0 and float(traj.state.z[0]) == 0.0
    X = np.asarray(traj.X)
    assert np.max(np.abs(X)) == p.X_max
    assert np.mean(X == p.X_max) > 0.2
    assert p.E_max < np.max(traj.state.E) < p.E_max + 1e-5
    assert np.max(traj.state.Y) > Y_STEP          # the windup overshoot
    # X is the PI law of the recorded error and integrator state
    e = np.asarray(traj.inputs.Y_ref - traj.state.Y)
    np.testing.assert_allclose(X, np.clip(p.k_p * e + p.k_i * np.asarray(traj.state.z),
                                          -p.X_max, p.X_max), rtol=1e-12, atol=1e-18)


def test_integrator_state_integrates_the_error():
    """Without anti-windup z(t) = integral of (Y_ref - Y): the trapezoid rule on the
    1 kHz grid is exact for the piecewise-linear Y_ref and errs by ~h^2/12 |Y''| for Y
    (measured 1.4e-6 of max z); 1e-4."""
    traj = closed_loop(False)
    e = np.asarray(traj.inputs.Y_ref - traj.state.Y)
    z = np.concatenate([[0.0], np.cumsum(0.5 * (e[1:] + e[:-1]) * H)])
    assert np.max(np.abs(z - np.asarray(traj.state.z))) < 1e-4 * np.max(np.abs(z))


@pytest.mark.slow
def test_anti_windup_changes_the_response():
    """With back-calculation the integrator winds up less (the unsaturated command
    exceeds X_max by less), X leaves saturation earlier and the overshoot shrinks;
    before the first saturation both runs are the same. (Measured: saturated 26 % of the
    run instead of 37 %, overshoot 14.2 mm instead of 14.4 mm, Y differs by up to
    0.25 mm; the seed's loop is so slow that the overshoot is mostly not windup.)"""
    p = Params()
    off, on = closed_loop(False), closed_loop(True)
    assert bool(on.finite)

    def excess(traj):
        e = traj.inputs.Y_ref - traj.state.Y
        return float(jnp.max(p.k_p * e + p.k_i * traj.state.z)) - p.X_max

    assert excess(on) < 0.75 * excess(off)       # measured 4.8e-5 against 1.13e-4
    assert np.mean(np.asarray(on.X) == p.X_max) < np.mean(np.asarray(off.X) == p.X_max)
    assert float(jnp.max(on.state.Y)) < float(jnp.max(off.state.Y))
    first = int(np.argmax(np.asarray(off.X) == p.X_max))
    np.testing.assert_allclose(np.asarray(on.state.Y[:first]), np.asarray(off.state.Y[:first]),
                               rtol=0, atol=1e-12)
    assert float(jnp.max(jnp.abs(on.state.Y - off.state.Y))) > 1e-3 * Y_STEP
