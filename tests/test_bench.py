"""The simulated steady flow bench (`ieha_jax.bench`) against MODEL.md's steady flow."""

from __future__ import annotations

import functools
import math

import jax
import pytest

from ieha_jax import (RPM, Params, bench_force, bench_initial_state, delivered_flow,
                      simulate_steady_bench, state_rates)
from ieha_jax.types import InputValues

# Operating points (E0 [m], P_line [Pa], speed [rad/s]) inside the seed's Figs. 9-10.
POINTS = [(1.3e-4, 5e5, 3000 * RPM), (3e-4, 1e6, 1500 * RPM)]
# One step count for both (so one compilation): 1e-5 s at 1500 rpm, 5e-6 s at 3000 rpm.
STEPS = math.ceil(2 * math.pi / (1500 * RPM * 1e-5))


@functools.lru_cache(maxsize=None)
def _bench():
    return jax.jit(functools.partial(simulate_steady_bench, steps_per_revolution=STEPS))


@pytest.fixture(scope="module", params=POINTS, ids=["3000rpm-5bar", "1500rpm-10bar"])
def bench(request):
    E0, P, w = request.param
    return request.param, _bench()(E0, P, w, Params())


@pytest.mark.slow
def test_revolution_average_is_the_steady_flow_formula(bench):
    """S_v mean(dY) + the compressibility term over whole revolutions equals
    delivered_flow(mean E, mean P_v, omega) to 1e-4 relative (MODEL.md section 5).

    Q is linear in E and P_v, so the time mean of Q is Q at the means; what is left is
    the integrator's volume balance and the trapezoid means on the step grid, measured
    at a few 1e-9 (1e-4 is the issue's target). Sampling coarser than the steps would
    alias the barrel's fast ripple into the means (~2e-5 at 1e-4 s)."""
    (E0, P, w), res = bench
    assert bool(res.finite)
    formula = delivered_flow(res.eccentricity, res.pressure, w, Params())
    assert float(res.flow) == pytest.approx(float(formula), rel=1e-4)


def test_bench_holds_its_operating_point(bench):
    """The closed valve holds the barrel at E0 within the flow-direction band x_eps
    (measured 1.1e-7 m and 1e-11 m: the barrel wanders inside that band), and the force
    holds the line at P within 1 % (measured 1.1e-4 and 1e-6: the friction is computed
    at the expected velocity), so the flow is MODEL.md's Q(E0, P, omega) within
    x_eps / E0 (< 1 %; measured 8e-4 and 5e-8)."""
    (E0, P, w), res = bench
    p = Params()
    assert abs(float(res.eccentricity) - E0) < p.x_eps
    assert float(res.pressure) == pytest.approx(P, rel=1e-2)
    assert float(res.flow) == pytest.approx(float(delivered_flow(E0, P, w, p)),
                                            rel=p.x_eps / E0)


def test_bench_starts_in_equilibrium():
    """The initial steady motion is an equilibrium of the vector field at theta = 0 but
    for the pumping (E, Y move as they should: dE = 0, dY = Q / S_v)."""
    E0, P, w = POINTS[0]
    p = Params()
    s0 = bench_initial_state(E0, P, w, p)
    u0 = InputValues(X=E0, F_c=bench_force(E0, P, w, p), omega=w, theta=0.0, Y_ref=0.0)
    r = state_rates(s0, u0, p)
    assert float(r.E) == 0.0
    assert float(r.Y) == pytest.approx(float(delivered_flow(E0, P, w, p)) / p.S_v, rel=1e-12)
    # rates against what moves them: ddE vs 2 S_e phi / m_e, ddY vs S_v P / m, ...
    assert abs(float(r.dE)) < 1e-12 * 2 * p.S_e * abs(float(s0.phi)) / p.m_e
    assert abs(float(r.dY)) < 1e-12 * p.S_v * P / p.m
    assert abs(float(r.phi)) < 1e-9 * p.B / p.V_e * p.S_e * 1e-3   # flows << 1e-12 m^3/s
    assert abs(float(r.P_v)) < 1e-9 * p.B / p.V0 * float(delivered_flow(E0, P, w, p))


@pytest.mark.slow
def test_bench_flow_is_differentiable():
    """The fitting reuses the bench under `grad`: d flow / d K_leak is -P (the leakage
    term of Q), up to the tiny indirect effect of K_leak on the held E and P (measured
    1.5e-5 relative); 1e-3."""
    E0, P, w = POINTS[0]
    g = jax.jit(jax.grad(lambda K: simulate_steady_bench(
        E0, P, w, Params(K_leak=K), steps_per_revolution=2000, revolutions=2,
        settle_revolutions=1).flow))(5e-14)
    assert float(g) == pytest.approx(-P, rel=1e-3)


def test_bench_argument_errors():
    p = Params()
    with pytest.raises(ValueError, match="positive shaft speed"):
        simulate_steady_bench(1e-4, 5e5, 0.0, p)
    with pytest.raises(ValueError, match="steps_per_revolution"):
        jax.jit(lambda w: simulate_steady_bench(1e-4, 5e5, w, p).flow)(300.0)
    with pytest.raises(ValueError, match="revolutions"):
        simulate_steady_bench(1e-4, 5e5, 300.0, p, revolutions=0)
