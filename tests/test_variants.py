"""The mechanism variants of MODEL.md section 6 (`stribeck`, `turbulent_leak`,
`fill_exponent`): their forms, their nested values, their edge cases, and their
derivatives against central finite differences in float64, at and away from the
nested point, of the subsystem functions and of a whole simulation."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ieha_jax import (MECHANISMS, RPM, FunctionInputs, Params, delivered_flow, fill_efficiency, friction_force,
                      simulate)
from scenarios import FIG5_F, FIG5_PF, FIG5_PX, FIG5_X, OMEGA

ALL = Params(mechanisms=MECHANISMS)


def _central(f, x, h):
    return (f(x + h) - f(x - h)) / (2 * h)


def test_unknown_mechanism_is_refused_with_the_list():
    with pytest.raises(ValueError, match="stribeck, turbulent_leak, fill_exponent"):
        Params(mechanisms=("stiction",))


def test_mechanisms_are_canonical_and_static():
    p = Params(mechanisms=("fill_exponent", "stribeck", "stribeck"))
    assert p.mechanisms == ("stribeck", "fill_exponent")
    leaves, treedef = jax.tree_util.tree_flatten(p)
    assert len(leaves) == len(p.as_dict())  # mechanisms is not a leaf
    assert jax.tree_util.tree_unflatten(treedef, leaves).mechanisms == p.mechanisms
    assert Params().active_names == tuple(n for n in p.as_dict() if n not in ("F_S", "v_s", "K_t", "n_fill"))


def test_stribeck_form():
    """Breakaway F_S near rest, sliding F_C well above v_s (MODEL.md section 6)."""
    p = ALL.replace(F_S=12.0, v_s=4e-3)
    v = 2e-2  # 5 v_s: exp(-25) = 1.4e-11
    assert float(friction_force(v, p)) == pytest.approx(p.F_C + p.b_v * v, rel=1e-10)
    v = 0.1 * p.v_s  # 0.4 v_eps
    expected = (p.F_C + (p.F_S - p.F_C) * np.exp(-0.01)) * np.tanh(0.4) + p.b_v * v
    assert float(friction_force(v, p)) == pytest.approx(expected, rel=1e-14)


def test_turbulent_leak_and_fill_exponent_forms():
    p = ALL.replace(K_t=1e-10, n_fill=3.0)
    E, w, P = 2e-4, 2000 * RPM, 8e6
    leak = float(delivered_flow(E, P, w, p) - delivered_flow(E, 0.0, w, p))
    assert leak == pytest.approx(-(p.K_leak * P + p.K_t * P / (P * P + p.p_tr**2) ** 0.25), rel=1e-9)
    # MODEL.md's magnitude: at 80 bar, K_t = 1e-10 leaks about 0.017 L/min
    assert p.K_t * np.sqrt(P) * 6e4 == pytest.approx(0.017, rel=0.05)
    assert float(fill_efficiency(w, p)) == pytest.approx(w**3 / (w**3 + p.omega_c**3), rel=1e-14)
    assert float(fill_efficiency(p.omega_c, p)) == pytest.approx(0.5, rel=1e-14)


@pytest.mark.parametrize("n_fill", [1.5, 2.0, 3.7])
def test_fill_exponent_edge_cases_are_finite(n_fill):
    """omega = 0 delivers nothing whatever n_fill is; omega_c = 0 is a full stroke; the
    derivatives in n_fill and omega_c stay finite there (no log 0)."""
    p = ALL.replace(n_fill=n_fill)
    assert float(fill_efficiency(0.0, p)) == 0.0
    assert float(fill_efficiency(50.0, p.replace(omega_c=0.0))) == 1.0
    for w, oc in [(0.0, 30.0), (50.0, 0.0), (0.0, 0.0), (-20.0, 30.0)]:
        g = jax.grad(lambda n, c: fill_efficiency(w, p.replace(n_fill=n, omega_c=c)), argnums=(0, 1))(
            jnp.asarray(n_fill), jnp.asarray(oc))
        assert all(np.isfinite(float(x)) for x in g), (w, oc, g)
    assert float(fill_efficiency(-20.0, p)) == pytest.approx(float(fill_efficiency(20.0, p)), rel=1e-15)


POINTS = {
    "nested": dict(F_S=5.0, v_s=5e-3, K_t=0.0, n_fill=2.0),
    "away": dict(F_S=11.0, v_s=7e-3, K_t=2e-10, n_fill=2.8),
}


@pytest.mark.parametrize("point", sorted(POINTS))
def test_subsystem_derivatives_match_central_differences(point):
    """d F_f / d(F_S, v_s) and d Q / d(K_t, n_fill, omega_c) by jax.grad against central
    differences, at the nested point (F_S = F_C, K_t = 0, n_fill = 2) and away from it."""
    p = ALL.replace(**POINTS[point])
    vs = np.array([-2e-2, -3e-3, 1e-3, 4e-3, 1.5e-2])
    for name in ("F_S", "v_s", "F_C", "b_v"):
        f = lambda x: np.sum(np.asarray(friction_force(jnp.asarray(vs), p.replace(**{name: x}))))  # noqa: E731
        x0 = float(getattr(p, name))
        g = float(jax.grad(lambda x: jnp.sum(friction_force(jnp.asarray(vs), p.replace(**{name: x}))))(x0))
        assert g == pytest.approx(_central(f, x0, 1e-6 * max(abs(x0), 1e-3)), rel=1e-6, abs=1e-9), name
    E, w, P = 3e-4, np.array([5.0, 80.0, 300.0]), np.array([2e5, 4e6, 9e6])
    for name, scale in (("K_t", 1e-10), ("n_fill", 1.0), ("omega_c", 30.0), ("K_leak", 5e-14)):
        q = lambda x: delivered_flow(E, jnp.asarray(P), jnp.asarray(w), p.replace(**{name: x}))  # noqa: E731
        x0 = float(getattr(p, name))
        g = float(jax.grad(lambda x: jnp.sum(q(x)))(x0))
        fd = _central(lambda x: float(np.sum(np.asarray(q(x)))), x0, 1e-6 * scale)
        assert g == pytest.approx(fd, rel=1e-6, abs=1e-12 * abs(fd) + 1e-30), name


# --- a whole simulation ------------------------------------------------------------------

T, H, SUBSTEPS = 0.03, 1e-4, 10
_INPUTS = FunctionInputs.from_functions(
    jnp.asarray(np.arange(round(T / H) + 1) * H),
    X=lambda t: FIG5_X * jnp.sin(2 * jnp.pi * t / FIG5_PX),
    F_c=lambda t: FIG5_F * jnp.sin(2 * jnp.pi * t / FIG5_PF), omega=OMEGA)
VARIANT_NAMES = ("F_S", "v_s", "K_t", "n_fill")


@pytest.mark.parametrize("point", [pytest.param("away", marks=pytest.mark.slow), "nested"])
def test_simulation_derivatives_in_the_variant_parameters(point):
    """jax.jacfwd of Y, P_v and E over a 3,000-step Fig. 5 run in the four variant
    parameters (scaled to order one) against central differences, at and away from the
    nested point."""
    base = ALL.replace(**POINTS[point])
    scale = np.array([5.0, 5e-3, 1e-10, 1.0])
    x0 = np.array([float(getattr(base, n)) for n in VARIANT_NAMES]) / scale

    @jax.jit
    def outputs(x):
        p = base.replace(**{n: x[i] * scale[i] for i, n in enumerate(VARIANT_NAMES)})
        s = simulate(_INPUTS, p, n_substeps=SUBSTEPS).state
        return jnp.concatenate([s.Y / 1e-3, s.P_v / 1e6, s.E / 1e-4])

    J = np.asarray(jax.jacfwd(outputs)(jnp.asarray(x0)))
    for i, name in enumerate(VARIANT_NAMES):
        h = np.zeros(4)
        h[i] = 1e-5
        fd = (np.asarray(outputs(jnp.asarray(x0 + h))) - np.asarray(outputs(jnp.asarray(x0 - h)))) / 2e-5
        err = np.max(np.abs(J[:, i] - fd))
        assert err <= 1e-5 * max(np.max(np.abs(fd)), 1e-3), (name, err, np.max(np.abs(fd)))
