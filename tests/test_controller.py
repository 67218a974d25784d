"""PI controller (`ieha_jax.controller`) and the closed loop through `simulate`."""

from __future__ import annotations

import dataclasses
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


# --- velocity feedforward k_ff (MODEL.md section 3, v1.1) -----------------------------

RAMP_H, RAMP_T, RAMP_MOVE, RAMP_DUR = 1e-3, 0.35, 0.01, 0.25


def _ramp_inputs():
    """A 10 mm ramp over 0.25 s on a 1 kHz grid (slope 0.04 m/s), then held."""
    t = np.arange(round(RAMP_T / RAMP_H) + 1) * RAMP_H
    return PiecewiseLinearInputs.closed_loop(jnp.asarray(t), jnp.asarray(RAMP_MOVE * np.clip(t / RAMP_DUR, 0, 1)),
                                             0.0, OMEGA)


def test_feedforward_law_with_k_ff_zero_is_the_pi_law_bit_for_bit():
    """k_ff = 0 adds an exact 0 whatever the slope: the v1 law, identical bits."""
    p = Params()
    rng = np.random.default_rng(0)
    e, z, v = rng.normal(0, 1e-3, 50), rng.normal(0, 1e-3, 50), rng.normal(0, 1e3, 50)
    X = np.asarray(pi_command(jnp.asarray(e), jnp.asarray(z), p, dY_ref=jnp.asarray(v)))
    assert np.array_equal(X, np.clip(p.k_p * e + p.k_i * z, -p.X_max, p.X_max))
    X = np.asarray(pi_command(jnp.asarray(e), jnp.asarray(z), p.replace(k_ff=8e-3), dY_ref=jnp.asarray(v * 1e-4)))
    np.testing.assert_allclose(X, np.clip(p.k_p * e + p.k_i * z + 8e-3 * v * 1e-4, -p.X_max, p.X_max), rtol=1e-14)


@dataclasses.dataclass(frozen=True)
class _WrongSlopes(PiecewiseLinearInputs):
    """A reference whose slope is replaced by a large wrong one.

    ``tag`` is a static field only so that this class's tree structure differs from
    `PiecewiseLinearInputs`': jaxlib 0.10's PyTreeDef equality ignores which
    `register_dataclass` type a node is (tree_structure of the two compares equal while
    their hashes differ), so the shared `jax.jit` of `scenarios.run` could, on a hash
    collision, run this call with the program traced for the parent class and its true
    slopes (CI saw it once: both trajectories equal)."""

    tag: str = "wrong slopes"

    def reference_slopes(self):
        return 1e3 + 0.0 * self.Y_ref


import jax as _jax  # noqa: E402

_jax.tree_util.register_dataclass(_WrongSlopes, data_fields=["t", "X", "F_c", "omega", "Y_ref", "theta"],
                                  meta_fields=["closed_loop", "measured_angle", "tag"])


def test_the_wrong_slope_inputs_have_a_tree_structure_of_their_own():
    """The guard of `_WrongSlopes.tag`: without it the two structures compare equal."""
    u = _ramp_inputs()
    wrong = _WrongSlopes(**{f.name: getattr(u, f.name) for f in dataclasses.fields(u)})
    assert _jax.tree_util.tree_structure(u) != _jax.tree_util.tree_structure(wrong)


def test_simulation_with_k_ff_zero_ignores_the_reference_slope():
    """With k_ff = 0 the trajectory does not depend on dY_ref/dt at all (bit for bit),
    so every v1 result stands; with k_ff != 0 the same change moves it."""
    import dataclasses as dc
    u = _ramp_inputs()
    wrong = _WrongSlopes(**{f.name: getattr(u, f.name) for f in dc.fields(u)})
    a, b = run(u, dt=1e-4), run(wrong, dt=1e-4)
    for name in ("Y", "E", "z"):
        assert np.array_equal(np.asarray(getattr(a.state, name)), np.asarray(getattr(b.state, name)))
    assert np.array_equal(np.asarray(a.jerk), np.asarray(b.jerk))
    p = Params(k_ff=1e-6)
    assert float(jnp.max(jnp.abs(run(u, p, dt=1e-4).state.Y - run(wrong, p, dt=1e-4).state.Y))) > 1e-6


def test_reference_slopes_are_the_segment_slopes():
    u = _ramp_inputs()
    d = np.asarray(u.reference_slopes())
    assert d[0] == pytest.approx(RAMP_MOVE / RAMP_DUR, rel=1e-12) and d[-1] == 0.0
    k = round(RAMP_DUR / RAMP_H)
    assert d[k - 1] == pytest.approx(RAMP_MOVE / RAMP_DUR, rel=1e-9) and d[k] == pytest.approx(0.0, abs=1e-12)
    np.testing.assert_array_equal(np.asarray(u.values_at_samples().dY_ref), d)


@functools.lru_cache(maxsize=None)
def _ff_run():
    return run(_ramp_inputs(), Params(k_p=0.5, k_i=1e-3, k_ff=8e-3), dt=2e-5)


@pytest.mark.slow  # fast tier under 3 min (CI, this 2-core host)
def test_feedforward_matches_the_numpy_reference():
    """The ramp tracked with k_p = 0.5, k_i = 1e-3 (0 would give the reference's numerical
    Jacobian 0 * inf), k_ff = 8 ms against scipy's Radau on MODEL.md
    written independently (tests/reference_numpy.py, same piecewise-linear Y_ref and
    slope): Y within 1e-4 of its range and the jerk within 2 % of its peak (dt = 2e-5
    here; the reference's rtol 1e-9 and max_step of one sample interval)."""
    from reference_numpy import NumpyIEHA, constant_speed, piecewise_linear

    u = _ramp_inputs()
    t, yref = np.asarray(u.t), np.asarray(u.Y_ref)
    f, slope = piecewise_linear(t, yref)
    w, th = constant_speed(OMEGA)
    model = NumpyIEHA(dict(k_p=0.5, k_i=1e-3, k_ff=8e-3), Y_ref=f, dY_ref=slope, omega=w, theta=th)
    with np.errstate(over="ignore"):
        sol = model.solve(t, max_step=RAMP_H)
    assert sol.status == 0
    traj = _ff_run()
    y = np.asarray(traj.state.Y)
    assert np.max(np.abs(y - sol.y[3])) < 1e-4 * np.ptp(sol.y[3])
    jerk_ref = np.array([model.jerk(tt, sol.y[:, i]) for i, tt in enumerate(sol.t)])
    assert np.max(np.abs(np.asarray(traj.jerk) - jerk_ref)) < 2e-2 * np.max(np.abs(jerk_ref))
    # the feedforward helps: the lag behind the ramp at mid-move is below the P law's
    lag_ff = float(yref[150] - y[150])
    lag_p = float(yref[150] - run(u, Params(k_p=0.5, k_i=1e-3), dt=2e-5).state.Y[150])
    assert lag_ff < 0.5 * lag_p


def test_gradient_with_respect_to_k_ff():
    """jax.grad of a smooth score through the closed loop against central differences in
    float64 (step 1e-5 of k_ff; agreement 1e-5 relative)."""
    import jax

    u = _ramp_inputs()

    def score(kff):
        tr = simulate(u, Params(k_p=0.5, k_i=0.0, k_ff=kff), dt=1e-4, n_substeps=10)
        return jnp.sum((tr.inputs.Y_ref - tr.state.Y) ** 2) * 1e6

    g = jax.jit(jax.grad(score))(6e-3)
    f = jax.jit(score)
    h = 6e-3 * 1e-5
    fd = (f(6e-3 + h) - f(6e-3 - h)) / (2 * h)
    assert float(g) == pytest.approx(float(fd), rel=1e-5)


def test_a_batch_of_signals_gets_each_signals_own_reference_slopes():
    """Multiple shooting batches a trace's segments (leading axis the segment): each row's
    dY_ref/dt is its own signal's, and a batch of one keeps its shape (issue 35: a
    one-segment trace crashed the wrong-basin fallback)."""
    import jax
    import numpy as np

    from ieha_jax import PiecewiseLinearInputs

    t = np.arange(5) * 1e-3
    y = np.array([0.0, 1e-4, 3e-4, 3e-4, 2e-4])
    full = PiecewiseLinearInputs.closed_loop(t, y, 0.0 * t, 300.0 + 0.0 * t)
    idx = np.array([[0, 1, 2], [2, 3, 4]])  # two segments of 2 intervals, as `shooting` cuts them
    batch = jax.tree_util.tree_map(lambda a: a[idx], full)
    slopes = np.asarray(batch.values_at_samples().dY_ref)
    assert slopes.shape == idx.shape
    np.testing.assert_allclose(slopes, [[0.1, 0.2, 0.0], [0.0, -0.1, 0.0]], atol=1e-12)
    one = jax.tree_util.tree_map(lambda a: a[idx[:1]], full)
    assert np.asarray(one.values_at_samples().dY_ref).shape == (1, 3)
