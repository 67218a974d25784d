"""The move objective (`identification.tuning.motion`): the v1 cost for a step, the
smooth peak, and the gradient through the closed loop against finite differences."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ieha_jax import Params
from identification import tuning as T
from identification.tuning import motion as M

SHORT = T.StepScenario(y_step=2e-3, duration=0.12, sample_dt=2e-4, dt=1e-4)
"""A 2 mm move in 0.12 s: 1,200 implicit steps, cheap enough for 13 simulations."""


def test_step_kind_is_the_v1_objective():
    """For a step (k_ff = 0, Y_ref = D from t = 0) without a jerk limit the move cost is
    the v1 cost of `identification.tuning.cost` (same terms, the target is the reference)."""
    p = Params()
    prob = M.MoveProblem(SHORT, "step")
    scales = T.CostScales.for_scenario(p, SHORT)
    lg = np.log([0.4, 0.05])
    J_move = float(M.make_move_objective(p, prob, scales=scales)(jnp.asarray(lg)))
    J_v1 = float(T.make_objective(p, SHORT, T.CostWeights(), scales=scales)(jnp.asarray(lg)))
    assert J_move == pytest.approx(J_v1, rel=1e-13)


def test_smooth_peak_bounds_the_maximum():
    """max|v| <= smax|v| <= max|v| + tau log(n) (the smooth |.| is below |.| by < eps)."""
    v = jnp.asarray(np.random.default_rng(1).normal(0, 300, 5000))
    tau = 5.0
    s = float(M.smooth_peak(v, tau))
    m = float(jnp.max(jnp.abs(v)))
    assert m - 1e-3 <= s <= m + tau * np.log(v.size)


@pytest.mark.parametrize("kind, jerk_max", [("scurve", 300.0), ("minjerk", 100.0)])
def test_move_gradient_matches_central_differences(kind, jerk_max):
    """jax.grad (forward mode, `forward_mode`) of J(theta) through the closed loop
    against central differences in float64: step 1e-4 in log (truncation ~1e-8 relative,
    measured); J's round-off, ~1e-13 J, over the step bounds the difference's error by
    1e-9 J absolute (the small d/dlog k_i needs it), else 1e-6 relative."""
    p = Params()
    prob = M.MoveProblem(SHORT, kind, jerk_max)
    f = M.make_move_objective(p, prob)
    if kind == "scurve":   # a shape that fits the short window
        th = jnp.asarray(prob.theta(0.5, 1e-3, 6e-3, [0.03, 2.0, 300.0]))
    else:
        th = jnp.asarray(prob.theta(0.5, 1e-3, 6e-3, [0.09]))
    g = np.asarray(jax.jit(jax.grad(T.forward_mode(f)))(th))
    fj = jax.jit(f)
    J = float(fj(th))
    assert J > 0 and np.all(np.isfinite(g))
    h = 1e-4
    for i in range(th.shape[0]):
        e = jnp.zeros_like(th).at[i].set(h)
        fd = (float(fj(th + e)) - float(fj(th - e))) / (2 * h)
        assert g[i] == pytest.approx(fd, rel=1e-6, abs=1e-9 * J), i


def test_jerk_limit_penalises_only_above_the_limit():
    """The peak penalty is ~0 well below the limit and grows above it."""
    p = Params()
    th_prob = M.MoveProblem(SHORT, "scurve", 1e6)
    th = jnp.asarray(th_prob.theta(0.5, 1e-3, 6e-3, [0.03, 2.0, 300.0]))
    traj = M.simulate_move(th, p, th_prob)
    peak = float(jnp.max(jnp.abs(traj.jerk)))
    scales = T.CostScales.for_scenario(p, SHORT)
    low = M.move_cost_terms(traj, scales, 3.0 * peak)["peak"]
    high = M.move_cost_terms(traj, scales, 0.5 * peak)["peak"]
    assert float(low) < 1e-12 and float(high) > 0.2
