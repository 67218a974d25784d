"""Gradient tuning (`identification.tuning.search`), and against the baselines
(`identification.tuning.baselines`).

The scenarios are short (a 2 mm step, 0.2 s at dt = 1e-4 s, 2,000 implicit steps) so
that the file runs in under a minute on a 2-core machine; the longer checks are
marked slow.
"""

from __future__ import annotations

import math

import jax.numpy as jnp
import numpy as np
import pytest

from ieha_jax import Params
from identification import tuning as T

SHORT = T.StepScenario(y_step=2e-3, duration=0.2)
"""2 mm in 0.2 s: the top-speed travel takes 33 ms, so the step completes."""


@pytest.fixture(scope="module")
def short_objective():
    return T.make_objective(Params(), SHORT, T.CostWeights())


@pytest.mark.slow
def test_tuning_lowers_the_objective_below_the_seed(short_objective):
    records = []
    res = T.tune_gains(short_objective, callback=records.append, max_iter=6)
    assert records[0].iteration == 0 and records[0].cost == pytest.approx(res.cost_before)
    assert len(res.history) == len(records)
    # L-BFGS with a zoom line search accepts only decreasing steps.
    costs = [r.cost for r in records]
    assert all(b <= a * (1 + 1e-12) for a, b in zip(costs, costs[1:]))
    # Measured: 10.21 -> 2.04 in 5 iterations (the optimum, 1.887, needs k_i -> 0).
    assert res.cost_after < 0.3 * res.cost_before
    assert res.simulations == records[-1].simulations >= len(records)
    # The tuned gains settle the step faster than the seed's, with less overshoot.
    p = Params()
    m_seed = T.trajectory_metrics(T.simulate_step(p, SHORT), SHORT)
    m_tuned = T.trajectory_metrics(T.simulate_step(p.replace(k_p=res.kp, k_i=res.ki), SHORT), SHORT)
    # (On this 2 mm step the seed's gains do not overshoot: their integral action is
    # slower than the 0.2 s record; the 10 mm case is in experiments/tune_gains.py.)
    assert m_tuned["settling_time"] < 0.5 * m_seed["settling_time"]
    assert m_tuned["overshoot"] < 2.0


def test_the_stop_rules_see_through_the_log_space_plateau_of_k_i():
    # Synthetic costs of theta = (log k_p, log k_i), no simulation.
    # (1) Interior optimum at k_i = 1e-3, start far below it on the plateau, where
    # dJ/dlog k_i = k_i dJ/dk_i ~ -2e-6 is below gtol although J falls as k_i grows.
    def interior(x):
        ki = jnp.exp(x[1])
        return x[0] ** 2 + 100.0 * ((ki - 1e-3) / 1e-3) ** 2

    res = T.tune_gains(interior, np.array([0.5, math.log(1e-11)]))
    assert res.converged
    assert res.ki == pytest.approx(1e-3, rel=1e-3) and res.cost_after < 1e-6
    # (2) Optimum on the boundary k_i -> 0 (J increases with k_i): the run ends by itself.
    boundary = lambda x: x[0] ** 2 + jnp.exp(x[1])  # noqa: E731
    res = T.tune_gains(boundary, np.array([0.5, math.log(0.3)]))
    assert res.converged and res.cost_after < 2e-5 and res.ki < 2e-5


def test_adam_runs_and_improves(short_objective):
    res = T.tune_gains(short_objective, optimizer="adam", max_iter=6, learning_rate=0.3)
    assert res.simulations == 7
    assert res.cost_after < res.cost_before


# --------------------------------------------------------------------------------------
# Slow: baselines
# --------------------------------------------------------------------------------------

@pytest.mark.slow
def test_gradient_tuning_matches_nelder_mead_with_fewer_simulations(short_objective):
    pytest.importorskip("scipy")
    res = T.tune_gains(short_objective)
    nm = T.nelder_mead(short_objective)
    # The landscape has ripples of ~1e-4 relative near the optimum (the arrival's phase
    # against the shaft-frequency forcing of the barrel): each method may end in a
    # neighbouring ripple, hence the tolerance.
    assert res.cost_after <= nm.cost * (1 + 2e-4)
    assert res.simulations < nm.simulations / 2
