"""The vector field (`ieha_jax.dynamics`): agreement with the independent numpy
right-hand side, the rest state, finite values and derivatives at the singular
points, and the canonical argument order of the step and rate functions."""

from __future__ import annotations

import dataclasses
import inspect

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.flatten_util import ravel_pytree

import ieha_jax
from ieha_jax import (STATE_NAMES, STATE_SCALES, InputValues, Params, State, rest_state,
                      state_rates)
from reference_numpy import NOMINAL, NumpyIEHA

# --- against the numpy reference's right-hand side ------------------------------------


def _random_points(n, seed):
    rng = np.random.default_rng(seed)
    u = lambda lo, hi: rng.uniform(lo, hi, n)  # noqa: E731
    states = np.stack([u(-6e-4, 6e-4), u(-0.5, 0.5), u(-8e4, 8e4), u(-0.04, 0.04),
                       u(-0.1, 0.1), u(-2e6, 2e6), u(-0.01, 0.01)], axis=1)
    inputs = np.stack([u(-1e-3, 1e-3), u(-500, 500), u(0, 400), u(0, 20), u(-0.04, 0.04)], axis=1)
    return states, inputs


@pytest.mark.parametrize("closed_loop", [False, True], ids=["open", "closed"])
def test_rates_match_numpy_reference(closed_loop):
    """state_rates against MODEL.md written separately in numpy, at random states
    covering both stops, both flow directions and negative/positive pressures. Each
    rate is a sum of terms that can cancel (e.g. Q_e - S_e dE times B/V_e ~ 5e15), so
    the comparison is relative to the largest term's size: 1e-12 (double rounding)."""
    states, inputs = _random_points(64, seed=1 + closed_loop)
    p = Params()
    f = jax.jit(jax.vmap(lambda s, u: state_rates(State.from_array(s), InputValues(*u), p,
                                                  closed_loop=closed_loop).to_array()))
    ours = np.asarray(f(jnp.asarray(states), jnp.asarray(inputs)))
    # term sizes: d(state)/dt of a state moving by its scale over ~1 us
    size = np.asarray(STATE_SCALES) * 1e6
    for s, ui, r in zip(states, inputs, ours):
        X, F_c, omega, theta, Y_ref = ui
        ref = NumpyIEHA(X=None if closed_loop else (lambda t: X),
                        Y_ref=(lambda t: Y_ref) if closed_loop else None,
                        F_c=lambda t: F_c, omega=lambda t: omega, theta=lambda t: theta)
        expected = ref.rhs(0.0, s)
        assert np.all(np.abs(r - expected) <= 1e-12 * (np.abs(expected) + size)), (s, ui, r, expected)


def test_params_match_model_table():
    """The nominal parameters are MODEL.md section 4's table (as typed into the reference)."""
    p = Params()
    for name, value in NOMINAL.items():
        assert getattr(p, name) == pytest.approx(value, rel=1e-15), name
    assert p.omega == pytest.approx(3000 * 2 * np.pi / 60, rel=1e-15)


# --- rest state ---------------------------------------------------------------------------

@pytest.mark.parametrize("X0", [1e-4, -2e-4, 8e-4], ids=["inside", "negative", "clipped"])
def test_rest_state_open_loop(X0):
    """MODEL.md section 5: E = X(0) clipped to +-E_max, dE = Y = dY = 0, P_v = F_c(0)/S_v,
    phi = -S_p P_v / (2 S_e). Rest means the barrel, the valve and the payload are
    balanced: only the pump's stroke (dP_v/dt from Q) moves."""
    p = Params()
    u0 = InputValues(X=X0, F_c=150.0, omega=300.0, theta=0.0, Y_ref=0.0)
    s = rest_state(u0, p)
    P = 150.0 / p.S_v
    assert float(s.E) == float(np.clip(X0, -p.E_max, p.E_max))
    assert float(s.P_v) == pytest.approx(P, rel=1e-15)
    assert float(s.phi) == pytest.approx(-p.S_p * P / (2 * p.S_e), rel=1e-15)
    assert float(s.dE) == float(s.Y) == float(s.dY) == float(s.z) == 0.0
    r = state_rates(s, u0, p)
    assert float(r.E) == float(r.Y) == 0.0
    assert abs(float(r.dY)) < 1e-12 * p.S_v * P / p.m
    if abs(X0) <= p.E_max:     # valve closed (x_v = 0), barrel balanced away from the stops
        assert float(r.phi) == 0.0
        assert abs(float(r.dE)) < 1e-12 * p.S_p * P / p.m_e


def test_rest_state_closed_loop():
    p = Params()
    u0 = InputValues(X=0.0, F_c=-80.0, omega=300.0, theta=0.0, Y_ref=0.01)
    s = rest_state(u0, p, closed_loop=True)
    assert float(s.E) == 0.0 and float(s.z) == 0.0
    assert float(s.P_v) == pytest.approx(-80.0 / p.S_v, rel=1e-15)


# --- singular points ------------------------------------------------------------------

def _singular_points():
    p = Params()
    E_max = p.E_max
    base = dict(E=1e-4, dE=0.01, phi=1e3, Y=0.01, dY=0.02, P_v=5e5, z=0.0)
    inp = dict(X=2e-4, F_c=100.0, omega=300.0, theta=0.3, Y_ref=0.0)
    pts = {
        "x_v=0": ({**base, "E": 1e-4, "phi": 0.0}, {**inp, "X": 1e-4}, {}),
        "valve_dp=0": ({**base, "phi": p.P0 / 2}, {**inp, "X": 3e-4}, {}),     # x_v >> x_eps
        "valve_dp=0_reverse": ({**base, "phi": -p.P0 / 2}, {**inp, "X": -1e-4}, {}),
        "dY=0": ({**base, "dY": 0.0}, inp, {}),
        "E=+E_max": ({**base, "E": E_max}, {**inp, "X": E_max}, {}),
        "E=-E_max": ({**base, "E": -E_max, "dE": -0.01}, {**inp, "X": -E_max}, {}),
        "E_beyond_stop": ({**base, "E": E_max + 2e-5}, {**inp, "X": 1e-3}, {}),
        "omega=0,omega_c=0": (base, {**inp, "omega": 0.0}, {"omega_c": 0.0}),
        "all_at_once": (dict(E=E_max, dE=0.0, phi=0.0, Y=0.0, dY=0.0, P_v=0.0, z=0.0),
                        dict(X=E_max, F_c=0.0, omega=0.0, theta=0.0, Y_ref=0.0),
                        {"omega_c": 0.0, "K_leak": 0.0, "F_C": 0.0, "b_v": 0.0, "b_e": 0.0}),
    }
    return pts


def _as(dtype, tree):
    return jax.tree_util.tree_map(lambda a: jnp.asarray(a, dtype=dtype), tree)


@pytest.mark.parametrize("dtype", [jnp.float32, jnp.float64], ids=["float32", "float64"])
@pytest.mark.parametrize("closed_loop", [False, True], ids=["open", "closed"])
@pytest.mark.slow
def test_finite_values_and_derivatives_at_singular_points(dtype, closed_loop):
    """At x_v = 0, a zero valve pressure difference, dY = 0, E at (and past) a stop and
    omega = omega_c = 0, the rates, their Jacobians (jacfwd) w.r.t. state and parameters
    and the gradient (grad) of a scalar of them are finite, in the dtype asked for."""
    scales = jnp.asarray(STATE_SCALES, dtype=dtype)
    pts = _singular_points()
    _, unravel = ravel_pytree(_as(dtype, Params()))

    @jax.jit
    @jax.vmap
    def evaluate(s, u, p):
        # flat state and parameter vectors: one (7 x 7) and one (7 x 30) Jacobian
        def rates(sv, pv):
            r = state_rates(State.from_array(sv), u, unravel(pv), closed_loop=closed_loop)
            return r.to_array() / (scales * 1e6)   # each rate over 1 us, in its state's scale
        sv, pv = s.to_array(), ravel_pytree(p)[0]
        return (rates(sv, pv), jax.jacfwd(rates, argnums=(0, 1))(sv, pv),
                jax.grad(lambda sv, pv: jnp.sum(rates(sv, pv)), argnums=(0, 1))(sv, pv))

    stack = lambda trees: jax.tree_util.tree_map(lambda *a: jnp.stack(a), *trees)  # noqa: E731
    s = _as(dtype, stack([State(**v[0]) for v in pts.values()]))
    u = _as(dtype, stack([InputValues(**v[1]) for v in pts.values()]))
    p = _as(dtype, stack([Params().replace(**v[2]) for v in pts.values()]))
    out = evaluate(s, u, p)
    for part, tree in zip(("value", "jacfwd", "grad"), out):
        for leaf in jax.tree_util.tree_leaves(tree):
            assert leaf.dtype == dtype, part
            for i, name in enumerate(pts):
                assert bool(jnp.all(jnp.isfinite(leaf[i]))), (name, part)


def test_pump_has_no_flow_at_zero_speed():
    """omega = 0 with omega_c = 0: eta_fill's 0/0 is guarded to no flow (MODEL.md section 5)."""
    p = Params(omega_c=0.0)
    s = State(E=3e-4, dE=0.0, phi=0.0, Y=0.0, dY=0.0, P_v=0.0, z=0.0)
    u = InputValues(X=3e-4, F_c=0.0, omega=0.0, theta=0.0, Y_ref=0.0)
    assert float(state_rates(s, u, p).P_v) == 0.0


# --- canonical argument order (STYLE.md) ----------------------------------------------

# Roles of argument names, in the canonical order: time, state, inputs, params, step.
_ROLES = [
    ("t",),
    ("state", "y", "s") + STATE_NAMES,
    ("inputs", "u", "u0", "f_at") + tuple(f.name for f in dataclasses.fields(InputValues)),
    ("params",),
    ("dt", "h"),
]
_OPTIONS = {"closed_loop", "anti_windup", "method", "newton_tol", "max_newton", "tableau", "k_prev",
            "implicit", "kinematic", "tol", "max_iter", "record_every",
            "n_substeps", "initial_state", "checkpoint", "revolutions", "settle_revolutions",
            "steps_per_revolution", "differentiate"}

# The step and rate functions: what composes into (or drives) the vector field.
STEP_AND_RATE_FUNCTIONS = [
    "state_rates", "vector_field", "valve_command", "rest_state", "simulate",
    "sdirk_step", "ros2_step", "simulate_steady_bench", "bench_initial_state",
    "valve_chamber_rate", "chamber_pressure_rate", "integrator_rate", "barrel_acceleration",
    "payload_acceleration", "delivered_flow", "valve_flow", "stop_force", "friction_force",
    "pi_command",
]


def _role(name):
    for i, names in enumerate(_ROLES):
        if name in names:
            return i
    return None


@pytest.mark.parametrize("fname", STEP_AND_RATE_FUNCTIONS)
def test_canonical_argument_order(fname):
    """Step and rate functions take (time, state, inputs, params, dt) in that order (any
    subset), the state's and inputs' components counting as state and inputs, and
    their static options by keyword only."""
    fn = getattr(ieha_jax, fname)
    params = inspect.signature(fn).parameters.values()
    positional = [q.name for q in params if q.kind in (q.POSITIONAL_ONLY, q.POSITIONAL_OR_KEYWORD)]
    roles = [_role(n) for n in positional]
    known = [r for r in roles if r is not None]
    assert known == sorted(known), (fname, positional)
    for q in params:
        if q.name in _OPTIONS:
            assert q.kind == q.KEYWORD_ONLY, (fname, q.name)


def test_params_comes_last_everywhere():
    """Every public function that takes ``params`` takes it after its other positional
    arguments (only a step ``dt`` may follow) and its options by keyword."""
    checked = 0
    for name in ieha_jax.__all__:
        fn = getattr(ieha_jax, name)
        if not inspect.isfunction(fn):
            continue
        params = inspect.signature(fn).parameters
        if "params" not in params:
            continue
        positional = [q.name for q in params.values()
                      if q.kind in (q.POSITIONAL_ONLY, q.POSITIONAL_OR_KEYWORD)]
        after = positional[positional.index("params") + 1:]
        assert all(n in ("dt", "h") for n in after), (name, positional)
        for q in params.values():
            if q.name in _OPTIONS:
                assert q.kind == q.KEYWORD_ONLY, (name, q.name)
        checked += 1
    assert checked >= 15


# --- the mechanism variants of MODEL.md section 6 ----------------------------------------

VARIANT_VALUES = dict(F_S=11.0, v_s=6e-3, K_t=2e-10, n_fill=2.7)


@pytest.mark.parametrize("mechanisms", [("stribeck",), ("turbulent_leak",), ("fill_exponent",),
                                        ("stribeck", "turbulent_leak", "fill_exponent")],
                         ids=["stribeck", "turbulent_leak", "fill_exponent", "all"])
def test_variant_rates_match_numpy_reference(mechanisms):
    """state_rates with MODEL.md section 6's variants against the numpy reference written
    from MODEL.md separately, at random states (as `test_rates_match_numpy_reference`)."""
    states, inputs = _random_points(48, seed=7)
    states[:8, 4] = np.linspace(-0.02, 0.02, 8)  # velocities near v_s, where Stribeck acts
    p = Params(mechanisms=mechanisms).replace(**VARIANT_VALUES)
    f = jax.jit(jax.vmap(lambda s, u: state_rates(State.from_array(s), InputValues(*u), p).to_array()))
    ours = np.asarray(f(jnp.asarray(states), jnp.asarray(inputs)))
    size = np.asarray(STATE_SCALES) * 1e6
    for s, ui, r in zip(states, inputs, ours):
        X, F_c, omega, theta, _ = ui
        ref = NumpyIEHA(dict(VARIANT_VALUES), X=lambda t: X, F_c=lambda t: F_c, omega=lambda t: omega,
                        theta=lambda t: theta, mechanisms=mechanisms)
        expected = ref.rhs(0.0, s)
        assert np.all(np.abs(r - expected) <= 1e-12 * (np.abs(expected) + size)), (s, ui, r, expected)


def test_variants_at_their_nested_values_are_section_3():
    """At F_S = F_C, K_t = 0, n_fill = 2 every variant is MODEL.md section 3 (to rounding)."""
    states, inputs = _random_points(32, seed=8)
    plain = Params()
    nested = Params(mechanisms=("stribeck", "turbulent_leak", "fill_exponent")).replace(
        F_S=plain.F_C, K_t=0.0, n_fill=2.0)
    f = lambda p: jax.vmap(lambda s, u: state_rates(State.from_array(s), InputValues(*u), p).to_array())(  # noqa: E731
        jnp.asarray(states), jnp.asarray(inputs))
    a, b = np.asarray(f(plain)), np.asarray(f(nested))
    size = np.asarray(STATE_SCALES) * 1e6
    assert np.all(np.abs(a - b) <= 1e-13 * (np.abs(a) + size))
