"""The cost of the gains (`identification.tuning.cost`): gradients, terms, weights, and the
robust (batched) objective over parameter sets drawn from a fit's covariance
(`identification.uncertainty.sampling`).

The scenarios are short (a 2 mm step, 0.2 s at dt = 1e-4 s, 2,000 implicit steps) so
that the file runs in under a minute on a 2-core machine.
"""

from __future__ import annotations

import json
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ieha_jax import Params
from identification import tuning as T
from identification.uncertainty.sampling import member, read_covariance, sample_params

SHORT = T.StepScenario(y_step=2e-3, duration=0.2)
"""2 mm in 0.2 s: the top-speed travel takes 33 ms, so the step completes."""


@pytest.fixture(scope="module")
def short_objective():
    return T.make_objective(Params(), SHORT, T.CostWeights())


# --------------------------------------------------------------------------------------
# Objective and gradients
# --------------------------------------------------------------------------------------

@pytest.mark.parametrize("gains", [(0.01, 0.3), (1.0, 0.05)], ids=["seed", "saturating"])
@pytest.mark.slow
def test_gradient_matches_central_differences(short_objective, gains):
    # (1.0, 0.05) starts saturated (k_p DY = 2 mm > X_max): the clip stays in the loop.
    x = jnp.log(jnp.asarray(gains))
    f = jax.jit(short_objective)
    g_fwd = np.asarray(jax.jit(jax.grad(T.forward_mode(short_objective)))(x))
    g_rev = np.asarray(jax.jit(jax.grad(short_objective))(x))
    h = 1e-4
    fd = np.array([(float(f(x + h * e)) - float(f(x - h * e))) / (2 * h) for e in jnp.eye(2)])
    # The step's derivative is the implicit-function one at the converged stage values
    # (Newton tolerance 1e-8); central differences err by ~h^2 f''' / 6.
    np.testing.assert_allclose(g_fwd, fd, rtol=1e-4, atol=1e-8 * abs(float(f(x))))
    # Forward and reverse mode compute the same derivative of the same program.
    np.testing.assert_allclose(g_fwd, g_rev, rtol=1e-9, atol=1e-14)


def test_cost_terms_are_dimensionless_and_ideal_travel_scores_one_sixth():
    # A synthetic trajectory at top speed that stops dead: ITAE = 1/6, no overshoot.
    sc = T.CostScales(y_step=1e-2, t_min=0.2, X_max=1e-3)
    t = jnp.linspace(0.0, 1.0, 100001)
    Y = jnp.minimum(t / 0.2, 1.0) * 1e-2

    class Tr:
        pass

    tr = Tr()
    tr.t = t
    tr.state = type("S", (), {"Y": Y})()
    tr.inputs = type("U", (), {"Y_ref": jnp.full_like(t, 1e-2)})()
    tr.X = jnp.where(t < 0.2, 1e-3, 0.0)
    tr.jerk = jnp.zeros_like(t)
    terms = T.cost_terms(tr, sc)
    assert float(terms["track"]) == pytest.approx(1.0 / 6.0, rel=1e-3)  # eps = 1e-4 smoothing
    assert float(terms["overshoot"]) < 1e-4
    assert float(terms["effort"]) == pytest.approx(1.0, rel=1e-3)
    assert float(terms["jerk"]) == 0.0


def test_weights_parse_and_validate():
    w = T.CostWeights.parse("track=2, jerk=0.5")
    assert (w.track, w.jerk, w.overshoot) == (2.0, 0.5, T.CostWeights().overshoot)
    with pytest.raises(ValueError, match="unknown name 'speed'"):
        T.CostWeights.parse("speed=1")
    with pytest.raises(ValueError, match="not a number"):
        T.CostWeights.parse("track=abc")
    with pytest.raises(ValueError, match=">= 0"):
        T.CostWeights(track=-1.0)


# --------------------------------------------------------------------------------------
# Robust mode
# --------------------------------------------------------------------------------------

def _write_fit(path, *, with_cov=True):
    names = ["C_d", "K_leak", "b_v", "F_C"]
    vals = {"C_d": 0.6, "K_leak": 6e-14, "b_v": 700.0, "F_C": 4.0}
    sd = np.array([0.05, 0.3, 0.1, 0.3])
    C = np.diag(sd**2)
    C[0, 2] = C[2, 0] = 0.5 * sd[0] * sd[2]
    doc = {"parameters": {n: {"value": v} for n, v in vals.items()}}
    if with_cov:
        doc["covariance"] = {"names": names, "transforms": {n: {"kind": "log"} for n in names},
                             "matrix": C.tolist()}
    path.write_text(json.dumps(doc))
    return vals, sd, C


@pytest.mark.slow
def test_robust_objective_vmaps_over_parameter_sets_from_a_covariance(tmp_path):
    from identification.data.params_io import read_fit_document, read_params

    f = tmp_path / "params.json"
    vals, sd, C = _write_fit(f)
    base = read_params(f)
    cov = read_covariance(read_fit_document(f), base)
    np.testing.assert_allclose(cov.u_hat, np.log([vals[n] for n in cov.names]))
    # Draws in log coordinates: positive values with the covariance of the file.
    big = sample_params(base, cov, 4000, seed=2)
    u = np.log(np.stack([np.asarray(getattr(big, k)) for k in cov.names], 1))
    np.testing.assert_allclose(np.mean(u, 0), cov.u_hat, atol=4 * sd.max() / math.sqrt(4000))
    np.testing.assert_allclose(np.cov(u.T), C, atol=0.1 * sd.max() ** 2)

    n = 8
    batch = sample_params(base, cov, n, seed=1)
    assert T.batch_size(batch) == n
    assert np.shape(batch.b_v) == (n,) and np.ndim(batch.m) == 0
    sc = SHORT.replace(duration=0.1)
    scales = T.CostScales.for_scenario(base, sc)
    w = T.CostWeights()
    x = jnp.log(jnp.asarray(T.SEED_GAINS))
    member_cost = jax.jit(lambda p: T.objective(x, p, sc, w, scales))
    one_by_one = np.array([float(member_cost(member(batch, i))) for i in range(n)])
    assert np.ptp(one_by_one) > 0  # the sets differ
    robust = jax.jit(T.make_objective(batch, sc, w, scales=scales))
    # vmap over the batch gives the members' own costs (same program, batched).
    assert float(robust(x)) == pytest.approx(one_by_one.mean(), rel=1e-10)
    c = jnp.asarray(one_by_one)
    assert float(T.aggregate(c, "max")) == one_by_one.max()
    assert one_by_one.mean() < float(T.aggregate(c, "logsumexp", 0.1)) <= one_by_one.max()
    assert float(T.aggregate(c, "logsumexp", 1e6)) == pytest.approx(one_by_one.mean(), rel=1e-6)
    # The robust objective is differentiable: forward mode through vmap against central
    # differences of the robust objective.
    g = np.asarray(jax.jit(jax.grad(T.forward_mode(T.make_objective(batch, sc, w, scales=scales))))(x))
    h = 1e-4
    fd = np.array([(float(robust(x + h * e)) - float(robust(x - h * e))) / (2 * h) for e in jnp.eye(2)])
    np.testing.assert_allclose(g, fd, rtol=1e-4)


def test_covariance_errors(tmp_path):
    from identification.data.params_io import read_fit_document, read_params

    f = tmp_path / "params.json"
    _write_fit(f, with_cov=False)
    with pytest.raises(ValueError, match="no \"covariance\""):
        read_covariance(read_fit_document(f), read_params(f))
    doc = {"parameters": {"C_d": 0.6}, "covariance": {"names": ["C_d"], "matrix": [[-1.0]]}}
    with pytest.raises(ValueError, match="positive semi-definite"):
        read_covariance(doc, Params())
    doc["covariance"]["matrix"] = [[1.0, 0.0]]
    with pytest.raises(ValueError, match="1 x 1"):
        read_covariance(doc, Params())
