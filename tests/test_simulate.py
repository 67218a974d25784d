"""`ieha_jax.simulate`: agreement with the independent numpy/scipy reference, symmetry,
the derived outputs (acceleration, jerk), the status flag, dtypes, `jit` and `vmap`."""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ieha_jax import RPM, FunctionInputs, Params, PiecewiseLinearInputs, simulate, simulate_sequence
from scenarios import (fig5_inputs, fig5_reference, relative_error, run, step_reference,
                       valve_step_inputs)

LOAD = 200.0  # N: the "step against a constant load" scenario

SCENARIOS = {
    # X steps 0 -> 0.3 mm at no load (seed Fig. 4's kind of input, smaller than E_max).
    "valve_step_no_load": (lambda: valve_step_inputs(3e-4, 0.0), lambda: step_reference(3e-4, 0.0)),
    # the same step with the payload pushed back by a constant 200 N (P_v starts at F_c / S_v).
    "valve_step_against_load": (lambda: valve_step_inputs(3e-4, LOAD),
                                lambda: step_reference(3e-4, LOAD)),
    # seed Fig. 5: X = 0.5 mm sin(2 pi t / 50 ms), F_c = 40 kg g sin(2 pi t / 100 ms), 0.2 s.
    "fig5": (fig5_inputs, fig5_reference),
}


@functools.lru_cache(maxsize=None)
def simulated(name, dt):
    return run(SCENARIOS[name][0](), dt=dt)


@pytest.fixture(scope="module", params=list(SCENARIOS))
def scenario(request):
    """(name, reference solution): each reference is solved once (seconds of Radau)."""
    return request.param, SCENARIOS[request.param][1]()


# The accuracy targets, as a fraction of each signal's range. The second-order
# SDIRK2 default measures at most 1.2e-4 at dt = 1e-5 and 3.2e-5 at dt = 5e-6 (the dt
# fitting uses; both worst on Fig. 5's P_v), so the margins are 3x-8x. The Radau
# reference (rtol 1e-9) errs far less: the measured error still falls 4x-25x from
# dt = 1e-5 to 5e-6, down to 4e-7 (valve steps, Y).
ACCURACY = [(1e-5, 1e-3), (5e-6, 1e-4)]


@pytest.mark.parametrize("dt, tol", ACCURACY, ids=["dt=1e-5", "dt=5e-6"])
def test_agrees_with_reference(scenario, dt, tol):
    name, ref = scenario
    traj = simulated(name, dt)
    assert bool(traj.finite)
    np.testing.assert_allclose(np.asarray(traj.t), ref["t"], rtol=0, atol=1e-12)
    errors = {k: relative_error(getattr(traj.state, k), ref[k]) for k in ("Y", "P_v", "E")}
    assert max(errors.values()) < tol, errors


def test_starts_from_model_rest_state(scenario):
    """Both models start from MODEL.md section 5's rest state (else nothing else can agree)."""
    name, ref = scenario
    s0 = simulated(name, 1e-5).state.to_array()[0]
    r0 = np.array([ref[k][0] for k in ("E", "dE", "phi", "Y", "dY", "P_v", "z")])
    np.testing.assert_allclose(np.asarray(s0), r0, rtol=1e-12, atol=1e-15)


# --- symmetry ---------------------------------------------------------------------------

def _antisymmetry_errors(params):
    up = run(valve_step_inputs(3e-4, 0.0), params, dt=1e-5)
    down = run(valve_step_inputs(-3e-4, 0.0), params, dt=1e-5)
    names = ("E", "phi", "Y", "dY", "P_v")
    return up, {k: float(np.max(np.abs(getattr(up.state, k) + getattr(down.state, k)))
                         / np.ptp(getattr(up.state, k))) for k in names}


def test_antisymmetry_incompressible():
    """X -> -X with F_c = 0 gives E, phi, Y, dY, P_v -> their negatives.

    Every term of MODEL.md is odd under that map except the chamber volume
    V_v(Y) = V0 + S_v (L0/2 + Y), which enters only through the compressibility flow
    (V_v/B) dP_v/dt. At B = 1e12 that flow is ~0.3 % of Q on this step and V_v differs by
    ~3.4 % between the two runs, so what remains is ~1e-4 of range at most (measured:
    5e-8 for E and Y, 4e-6 for P_v); a sign error in any term gives O(1).
    """
    _, err = _antisymmetry_errors(Params(B=1e12))
    assert max(err.values()) < 1e-4, err


def test_antisymmetry_nominal():
    """At the nominal B the V_v(Y) asymmetry is visible but bounded by its size.

    P_v scales with the chamber stiffness B S_v^2 / V_v, whose relative change between
    the two runs is 2 S_v max|Y| / V_v(0) (3.4 % here; measured asymmetry 3.2 %); Y moves
    by the difference in compressed volume, at most ~2 max|Y| ptp(P_v) / B of range
    (1.8e-3; measured 1.7e-3). Both get a factor 2 of margin; E is held by the valve and
    barely sees it (measured 1e-5).
    """
    p = Params()
    up, err = _antisymmetry_errors(p)
    Y, P = np.asarray(up.state.Y), np.asarray(up.state.P_v)
    volume_ratio = 2 * p.S_v * np.max(np.abs(Y)) / (p.V0 + p.S_v * p.L0 / 2)
    compressed = 2 * np.max(np.abs(Y)) * np.ptp(P) / p.B / np.ptp(Y)
    assert err["P_v"] < 2 * volume_ratio, (err, volume_ratio)
    assert err["Y"] < 2 * compressed, (err, compressed)
    assert err["E"] < 2 * compressed, (err, compressed)


# --- derived outputs --------------------------------------------------------------------

def test_acceleration_is_derivative_of_velocity():
    """The acceleration output (the vector field) against central differences of the
    velocity on Fig. 5's 1e-5 s grid: the differencing error (h^2/6) v''' is ~1e-4 of
    range there (measured 1.5e-4); 1e-3 leaves room and still catches a wrong sign/term."""
    traj = simulated("fig5", 5e-6)
    h = float(traj.t[1] - traj.t[0])
    v, a = np.asarray(traj.velocity), np.asarray(traj.acceleration)
    np.testing.assert_array_equal(v, np.asarray(traj.state.dY))
    fd = (v[2:] - v[:-2]) / (2 * h)
    assert np.max(np.abs(fd - a[1:-1])) / np.ptp(a) < 1e-3


def test_jerk_is_derivative_of_acceleration():
    """The jerk output (jvp of the vector field along the trajectory, MODEL.md section 3)
    against central differences of the acceleration output, loosely.

    Away from velocity reversals (|dY| > 20 v_eps: 84 % of the run) the difference is at
    most 3e-5 of range (measured), hence 1e-3 there. Where dY crosses zero the Coulomb term F_C tanh(dY / v_eps) turns in
    a few tens of microseconds (v_eps = 1 mm/s) and the jerk spikes; central differences
    at h = 1e-5 s blur such a spike by a few % of range (measured 1.8 %), hence 5 % there.
    """
    traj = simulated("fig5", 5e-6)
    h = float(traj.t[1] - traj.t[0])
    a, j = np.asarray(traj.acceleration), np.asarray(traj.jerk)
    v = np.asarray(traj.velocity)[1:-1]
    err = np.abs((a[2:] - a[:-2]) / (2 * h) - j[1:-1]) / np.ptp(j)
    smooth = np.abs(v) > 20 * Params().v_eps
    assert smooth.mean() > 0.5  # the check below covers most of the run
    assert np.max(err[smooth]) < 1e-3
    assert np.max(err) < 5e-2


def test_outputs_are_the_model_quantities():
    """Q, Q_e, X and x_v are MODEL.md's formulas at the recorded states and inputs."""
    from ieha_jax import delivered_flow, valve_flow

    p = Params()
    traj = simulated("valve_step_against_load", 1e-5)
    s, u = traj.state, traj.inputs
    np.testing.assert_array_equal(np.asarray(traj.X), np.asarray(u.X))
    np.testing.assert_allclose(traj.x_v, u.X - s.E, rtol=0, atol=1e-18)
    np.testing.assert_allclose(traj.Q, delivered_flow(s.E, s.P_v, u.omega, p), rtol=1e-12, atol=0)
    np.testing.assert_allclose(traj.Q_e, valve_flow(u.X - s.E, s.phi, p), rtol=1e-12, atol=1e-20)


# --- status, dtypes, transformations ----------------------------------------------------

def test_finite_status_reports_nan():
    """A value-dependent failure is a returned status inside jit, raised on request."""
    bad = run(valve_step_inputs(3e-4, 0.0), Params(B=jnp.nan), dt=1e-5)
    assert not bool(bad.finite)
    with pytest.raises(FloatingPointError):
        bad.check_finite()
    good = simulated("valve_step_no_load", 1e-5)
    assert good.check_finite() is good


def test_float32_simulation():
    """Float32 inputs give a float32 simulation (no silent promotion under x64) that
    stays finite and agrees with float64. Float32 rounding (6e-8) amplified by the stiff
    Newton solves measures ~1e-5 of range on this step (E; 8e-6 P_v, 4e-6 Y), 10x below
    the 1e-4 accuracy target at dt = 5e-6; 1e-4."""
    u32 = valve_step_inputs(3e-4, 50.0, dtype=jnp.float32)
    assert u32.t.dtype == jnp.float32 and u32.X.dtype == jnp.float32
    t32 = run(u32, Params(), dt=1e-5)
    assert bool(t32.finite)
    for leaf in jax.tree_util.tree_leaves(t32):
        if jnp.issubdtype(leaf.dtype, jnp.floating):
            assert leaf.dtype == jnp.float32
    t64 = run(valve_step_inputs(3e-4, 50.0), Params(), dt=1e-5)
    for k in ("E", "Y", "P_v"):
        assert relative_error(getattr(t32.state, k), getattr(t64.state, k)) < 1e-4, k


def test_vmap_over_parameter_sets():
    """`vmap` over 4 values of C_d gives the single runs (same arithmetic, batched: only
    rounding can differ), and the runs do differ (the test would see a broadcast bug)."""
    u = valve_step_inputs(3e-4, LOAD)
    C_d = jnp.array([0.5, 0.6, 0.7, 0.8])
    batched = jax.jit(jax.vmap(lambda c: simulate(u, Params(C_d=c), n_substeps=10)))(C_d)
    Ys = []
    for i, c in enumerate(C_d):
        single = run(u, Params(C_d=float(c)), dt=1e-5)
        for k in ("E", "Y", "P_v"):
            b = getattr(batched.state, k)[i]
            assert relative_error(b, getattr(single.state, k)) < 1e-10, (float(c), k)
        Ys.append(np.asarray(single.state.Y))
    assert np.ptp(Ys[0] - Ys[-1]) > 1e-3 * np.ptp(Ys[0])


# --- several signals in one scan ------------------------------------------------------

def _short_step():
    """A shorter open-loop signal than the valve-step scenarios, of another load and speed."""
    t = jnp.arange(121) * 1e-4
    return PiecewiseLinearInputs.open_loop(t, jnp.where(t >= 2e-3, -2e-4, 0.0), 150.0, 2500 * RPM)


def _assert_same_trajectory(got, want):
    assert got.t.shape == want.t.shape
    for name in ("state", "Q", "Q_e", "acceleration", "jerk"):
        for x, y in zip(jax.tree_util.tree_leaves(getattr(got, name)),
                        jax.tree_util.tree_leaves(getattr(want, name))):
            np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=1e-12,
                                       atol=1e-12 * float(jnp.max(jnp.abs(y)) + 1e-30))
    assert float(got.newton_iterations) == float(want.newton_iterations) > 0
    assert bool(got.converged) and bool(got.finite)


@pytest.mark.slow
def test_sequence_equals_separate_simulations():
    """Each signal of `simulate_sequence` starts from its own rest state and steps as it
    would alone: the same trajectory, outputs and Newton counts as `simulate` (signals
    of different lengths, loads and speeds, one after the other)."""
    loaded, free, short = SCENARIOS["valve_step_against_load"][0](), SCENARIOS["valve_step_no_load"][0](), _short_step()
    seq = jax.jit(lambda p: simulate_sequence([loaded, short, free], p, dt=1e-5))(Params())
    alone = [simulated("valve_step_against_load", 1e-5), run(short, dt=1e-5), simulated("valve_step_no_load", 1e-5)]
    for got, want in zip(seq, alone):
        _assert_same_trajectory(got, want)


def test_sequence_closed_loop_restarts_the_integrator():
    """Closed loop: the second run of the same signal restarts from rest, the PI
    integrator z at 0, so it repeats the first exactly (the first ends far from rest)."""
    t = jnp.arange(81) * 1e-4
    ref = PiecewiseLinearInputs.closed_loop(t, jnp.where(t >= 1e-3, 1e-3, 0.0), 0.0, 3000 * RPM)
    first, second = jax.jit(lambda p: simulate_sequence([ref, ref], p, dt=1e-5))(Params())
    assert abs(float(first.state.z[-1])) > 0 and abs(float(first.state.Y[-1])) > 1e-6
    _assert_same_trajectory(second, first)


@pytest.mark.slow
def test_sequence_derivative_equals_separate_simulations():
    """Forward-mode derivative through the restarts (the rest states depend on the
    parameters) equals each signal's own."""
    short = _short_step()
    loaded = PiecewiseLinearInputs.open_loop(short.t[:61], jnp.where(short.t[:61] >= 1e-3, 3e-4, 0.0), 300.0,
                                             3000 * RPM)

    def params(x):
        return Params().replace(C_d=0.62 * jnp.exp(x), b_v=600.0 * jnp.exp(x), F_C=10.0 * jnp.exp(x))

    def loss_seq(x):
        return jnp.stack([jnp.sum(tr.state.P_v) for tr in simulate_sequence([loaded, short], params(x), dt=1e-5)])

    def loss_alone(x):
        return jnp.stack([jnp.sum(simulate(s, params(x), dt=1e-5).state.P_v) for s in (loaded, short)])

    x, one = jnp.asarray(0.05), jnp.asarray(1.0)
    got = jax.jit(lambda x: jax.jvp(loss_seq, (x,), (one,))[1])(x)
    want = jax.jit(lambda x: jax.jvp(loss_alone, (x,), (one,))[1])(x)
    assert np.all(np.abs(np.asarray(want)) > 0)
    np.testing.assert_allclose(np.asarray(got), np.asarray(want), rtol=1e-10)


def _mixed_signals():
    """Open loop at 10 kHz, open loop at 5 kHz, closed loop at 2 kHz: at dt = 1e-5, 10,
    20 and 50 sub-steps a sample (the inner scan: gcd 10)."""
    t10 = jnp.arange(61) * 1e-4
    fast = PiecewiseLinearInputs.open_loop(t10, jnp.where(t10 >= 2e-3, -2e-4, 0.0), 150.0, 2500 * RPM)
    t5 = jnp.arange(26) * 2e-4
    slow = PiecewiseLinearInputs.open_loop(t5, 3e-4 * jnp.sin(2e3 * t5), 100.0 + 50.0 * jnp.sin(1e3 * t5),
                                           3000 * RPM)
    t2 = jnp.arange(13) * 5e-4
    closed = PiecewiseLinearInputs.closed_loop(t2, jnp.where(t2 >= 1e-3, 1e-3, 0.0), 50.0, 3000 * RPM)
    return [fast, slow, closed]


@pytest.mark.slow
def test_sequence_of_mixed_kinds_and_rates_equals_separate_simulations():
    """Open- and closed-loop signals at different sampling rates in one scan: each steps
    as it would alone (its own sub-steps; z's Newton row trivial in open loop), so states,
    derived outputs and Newton counts are `simulate`'s."""
    signals = _mixed_signals()
    seq = jax.jit(lambda p: simulate_sequence(signals, p, dt=1e-5))(Params())
    for got, s in zip(seq, signals):
        want = run(s, dt=1e-5)
        _assert_same_trajectory(got, want)
        for name in ("X", "x_v", "velocity"):
            np.testing.assert_allclose(np.asarray(getattr(got, name)), np.asarray(getattr(want, name)),
                                       rtol=1e-10, atol=1e-10 * float(jnp.max(jnp.abs(getattr(want, name)))))
    assert abs(float(seq[2].state.z[-1])) > 0


@pytest.mark.slow
def test_sequence_of_mixed_kinds_and_rates_derivative_equals_separate_simulations():
    """`jax.jacfwd` with respect to parameters through the mixed sequence equals each
    signal's own (the PI gains matter for the closed-loop signal only)."""
    signals = _mixed_signals()

    def params(x):
        return Params().replace(C_d=0.62 * jnp.exp(x[0]), b_v=600.0 * jnp.exp(x[1]), k_p=Params().k_p * jnp.exp(x[2]))

    def pick(tr):
        return jnp.concatenate([tr.state.Y / 0.1, tr.state.P_v / 1e6, tr.state.E / 5e-4])

    def seq(x):
        return jnp.concatenate([pick(tr) for tr in simulate_sequence(signals, params(x), dt=1e-5)])

    def alone(x):
        return jnp.concatenate([pick(simulate(s, params(x), dt=1e-5)) for s in signals])

    x = jnp.asarray([0.05, -0.02, 0.1])
    got, want = jax.jit(jax.jacfwd(seq))(x), jax.jit(jax.jacfwd(alone))(x)
    assert np.all(np.max(np.abs(np.asarray(want)), axis=0) > 0)
    np.testing.assert_allclose(np.asarray(got), np.asarray(want), rtol=1e-10,
                               atol=1e-10 * float(np.max(np.abs(np.asarray(want)))))


@pytest.mark.slow
def test_sequence_sub_steps_per_signal():
    """``n_substeps`` may be one count per signal (what a jitted fit passes: its signals
    are traced); it is checked for length."""
    signals = _mixed_signals()[:2]
    given = jax.jit(lambda sig: simulate_sequence(sig, Params(), dt=1e-5, n_substeps=[10, 20]))(signals)
    default = jax.jit(lambda: simulate_sequence(signals, Params(), dt=1e-5))()
    for a, b in zip(given, default):
        _assert_same_trajectory(a, b)
    with pytest.raises(ValueError, match="one per signal"):
        simulate_sequence(signals, Params(), n_substeps=[10])


def test_sequence_rejects_function_signals():
    a = _short_step()
    t = jnp.arange(11) * 1e-4
    with pytest.raises(TypeError, match="PiecewiseLinearInputs"):
        simulate_sequence([FunctionInputs.from_functions(t, X=lambda tt: 0.0 * tt, omega=300.0)], Params())
    with pytest.raises(ValueError, match="at least one"):
        simulate_sequence([], Params())
    with pytest.raises(ValueError, match="one State"):
        simulate_sequence([a, a], Params(), initial_states=[None])
    with pytest.raises(TypeError, match="ieha_jax.State"):
        simulate_sequence([a], Params(), initial_states=[jnp.zeros(7)])


# --- recordings that start after the test began (MODEL.md section 5) -----------------

CUT = 40
"""The late start: the recording begins at sample 40 (4 ms) of `_closed_loop_test`, with
the payload moving towards the reference and the PI integrator wound up."""


def _closed_loop_test(n=121, level=5e-3):
    """A closed-loop test on a 10 kHz grid: Y_ref steps to ``level`` at 1 ms against a
    varying load, 3000 rpm (the PI command stays far from X_max, so the map is smooth)."""
    t = np.arange(n) * 1e-4
    return t, np.where(t >= 1e-3, level, 0.0), 100.0 + 50.0 * np.sin(2 * np.pi * t / 0.01)


def _recording(t, y_ref, f_c, first=0):
    """The closed-loop inputs from sample ``first`` on, time and shaft angle from 0 there."""
    return PiecewiseLinearInputs.closed_loop(jnp.asarray(t[first:] - t[first]), jnp.asarray(y_ref[first:]),
                                             jnp.asarray(f_c[first:]), 3000 * RPM)


@functools.lru_cache(maxsize=None)
def _late_start():
    """(the whole test, the late recording, its state and shaft angle at its first sample,
    a second signal of the same length from rest)."""
    t, y_ref, f_c = _closed_loop_test()
    whole = run(_recording(t, y_ref, f_c), dt=1e-5)
    start = jax.tree_util.tree_map(lambda a: a[CUT], whole.state)
    theta0 = whole.inputs.theta[CUT]
    late = _recording(t, y_ref, f_c, CUT)
    t2, y_ref2, f_c2 = _closed_loop_test(n=t.shape[0] - CUT, level=-2e-3)
    return whole, late, start, theta0, _recording(t2, y_ref2, f_c2)


@pytest.mark.slow
def test_sequence_initial_states_equal_simulate():
    """`simulate_sequence` with ``initial_states`` gives what `simulate` gives for each
    signal with its ``initial_state`` (one late-started, one from rest: None), and the
    late recording, started from the whole test's state and shaft angle at its first
    sample, continues the whole test. The continuation differs from the uncut run only
    within the Newton tolerance (1e-8 of the scaled states; the first step's predictor
    restarts from f(y0) instead of the previous step's rate): measured 4e-11 of range
    (phi), bounded at 1e-9. Without theta0 the barrel's cos(theta) forcing is out of
    phase: phi is off by most of its range (measured 0.8)."""
    whole, late_from_zero, start, theta0, other = _late_start()
    late = late_from_zero.with_initial_angle(theta0)
    assert abs(float(start.dY)) > 1e-3 and abs(float(start.z)) > 0 and abs(float(start.E)) > 1e-5
    seq = jax.jit(lambda p, s: simulate_sequence([late, other], p, dt=1e-5, initial_states=[s, None]))(
        Params(), start)
    _assert_same_trajectory(seq[0], run(late, initial_state=start, dt=1e-5))
    _assert_same_trajectory(seq[1], run(other, dt=1e-5))
    np.testing.assert_allclose(np.asarray(seq[0].inputs.theta), np.asarray(whole.inputs.theta[CUT:]),
                               rtol=1e-14)
    for k in ("E", "phi", "Y", "dY", "P_v", "z"):
        assert relative_error(getattr(seq[0].state, k), getattr(whole.state, k)[CUT:]) < 1e-9, k
    wrong_angle = run(late_from_zero, initial_state=start, dt=1e-5)
    assert relative_error(wrong_angle.state.phi, whole.state.phi[CUT:]) > 0.1


# The nuisance quantities of a late-started recording: the state at its first sample
# (Y stays 0 by MODEL.md's convention) and the shaft angle there.
NUISANCE = ("E", "dE", "phi", "dY", "P_v", "z", "theta0")
# Unit steps of the scaled coordinates: STATE_SCALES, but 1e-3 m s for z (k_i z = 0.3 mm
# of spool, a third of X_max: 0.1 m s would be a hundred X_max), and 1 rad.
NUISANCE_SCALES = np.array([5e-4, 0.5, 1e5, 0.1, 1e6, 1e-3, 1.0])
FD_STEP = 3e-5  # central differences in the scaled nuisance coordinates


def _nuisance_outputs(late, other, start, theta0):
    """x (scaled nuisance coordinates) -> (the late recording's Y, P_v, E at every 4th
    sample, the second signal's), simulated in one sequence at a tight Newton tolerance."""
    def outputs(x):
        d = x * NUISANCE_SCALES
        s = dataclasses.replace(start, **{k: getattr(start, k) + d[i] for i, k in enumerate(NUISANCE[:-1])})
        a, b = simulate_sequence([late.with_initial_angle(theta0 + d[-1]), other], Params(), dt=1e-5,
                                 newton_tol=1e-12, initial_states=[s, None])
        pick = lambda tr: jnp.concatenate([tr.state.Y[::4] / 0.1, tr.state.P_v[::4] / 1e6,  # noqa: E731
                                           tr.state.E[::4] / 5e-4])
        return pick(a), pick(b)
    return outputs


@pytest.mark.slow
def test_initial_state_and_angle_derivatives_match_finite_differences():
    """`jax.jacfwd` with respect to the late recording's state at its first sample (E, dE,
    phi, dY, P_v, z) and its shaft angle theta0, through the whole sequence, against
    central differences in float64.

    Errors relative to each column's largest entry, measured at steps 1e-3..1e-6: the
    truncation error (h^2/6 times the third derivative) falls 100x per decade of h
    (largest for dE, 3e-6 at h = 1e-4: the Coulomb tanh(dY / v_eps) and the valve's
    sgn_s(x_v / x_eps) bend the map) and the forward runs' solver error (Newton
    tolerance 1e-12) divided by the 2h span grows 10x per decade (largest for phi, whose
    column is smallest: 4e-7 at h = 1e-5). At h = 3e-5 both stay below ~3e-7; 1e-5
    leaves 30x. The second signal starts from rest: its derivatives are exactly zero
    (the restart cuts the first signal off)."""
    _, late, start, theta0, other = _late_start()
    start = dataclasses.replace(start, Y=jnp.zeros_like(start.Y))
    outputs = _nuisance_outputs(late, other, start, theta0)
    x0 = jnp.zeros(len(NUISANCE))
    jac_late, jac_other = jax.jit(jax.jacfwd(outputs))(x0)
    forward = jax.jit(outputs)
    fd = np.stack([(np.asarray(forward(x0 + FD_STEP * e)[0]) - np.asarray(forward(x0 - FD_STEP * e)[0]))
                   / (2 * FD_STEP) for e in np.eye(len(NUISANCE))], axis=1)
    jac_late = np.asarray(jac_late)
    column_size = np.max(np.abs(fd), axis=0)
    assert np.all(column_size > 1e-4), dict(zip(NUISANCE, column_size))
    err = np.max(np.abs(jac_late - fd), axis=0) / column_size
    assert np.max(err) < 1e-5, dict(zip(NUISANCE, err))
    np.testing.assert_array_equal(np.asarray(jac_other), 0.0)
