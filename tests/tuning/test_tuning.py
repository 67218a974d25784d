"""Tests of PI gain tuning (identification/tuning/) and `ieha tune` (identification/cli/tune.py).

The scenarios are short (a 2 mm step, 0.2 s at dt = 1e-4 s, 2,000 implicit steps) so
that the file runs in about a minute on a 2-core machine; the longer checks are
marked slow.
"""

from __future__ import annotations

import json
import math
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ieha_jax import Params, PiecewiseLinearInputs, simulate
from identification import tuning as T
from identification.sampling import member, read_covariance, sample_params
from identification.cli import main

SHORT = T.StepScenario(y_step=2e-3, duration=0.2)
"""2 mm in 0.2 s: the top-speed travel takes 33 ms, so the step completes."""


@pytest.fixture(scope="module")
def short_objective():
    return T.make_objective(Params(), SHORT, T.CostWeights())


# --------------------------------------------------------------------------------------
# Metrics on known responses
# --------------------------------------------------------------------------------------
def test_metrics_of_a_first_order_response():
    # y = a (1 - exp(-t / tau)): 10-90 % rise tau ln 9, 2 % settling tau ln 50, no overshoot.
    tau, a = 0.05, 3e-3
    t = np.linspace(0.0, 1.0, 10001)
    y = a * (1.0 - np.exp(-t / tau))
    m = T.step_metrics(t, y, a, jerk=a / tau**3 * np.exp(-t / tau), X=0.5 * y)
    # Linear interpolation between samples 1e-4 s apart errs by ~ h^2 / (8 tau) ~ 2.5e-8 s.
    assert m["rise_time"] == pytest.approx(tau * math.log(9.0), abs=1e-7)
    assert m["settling_time"] == pytest.approx(tau * math.log(50.0), abs=1e-7)
    assert m["reach_time"] == pytest.approx(tau * math.log(50.0), abs=1e-7)
    assert m["overshoot"] == 0.0
    # Mean of a exp(-t/tau) over the last 10 % of the record: a tiny positive error.
    tail = t >= 0.9
    assert m["steady_state_error"] == pytest.approx(np.mean(a * np.exp(-t[-1001:] / tau)), rel=1e-9)
    assert tail.sum() == 1001
    assert m["peak_jerk"] == pytest.approx(a / tau**3)
    assert m["peak_X"] == pytest.approx(0.5 * a * (1 - math.exp(-1.0 / tau)))


def test_metrics_of_an_underdamped_response_and_a_negative_step():
    # Second order, zeta = 0.3: overshoot exp(-pi zeta / sqrt(1 - zeta^2)) = 37.23 %.
    zeta, wn = 0.3, 40.0
    wd = wn * math.sqrt(1 - zeta**2)
    t = np.linspace(0.0, 2.0, 200001)
    y = 1.0 - np.exp(-zeta * wn * t) * (np.cos(wd * t) + zeta / math.sqrt(1 - zeta**2) * np.sin(wd * t))
    expected = 100.0 * math.exp(-math.pi * zeta / math.sqrt(1 - zeta**2))
    for sign in (1.0, -1.0):
        m = T.step_metrics(t, sign * 5e-3 * y, sign * 5e-3)
        assert m["overshoot"] == pytest.approx(expected, rel=1e-6)  # peak sampled to 1e-5 s
        # The envelope bound exp(-zeta wn t) / sqrt(1 - zeta^2) = 2 % gives an upper bound.
        assert m["settling_time"] < -math.log(0.02 * math.sqrt(1 - zeta**2)) / (zeta * wn)
        assert m["rise_time"] > 0.0


def test_metrics_of_a_response_that_does_not_settle():
    t = np.linspace(0.0, 1.0, 101)
    m = T.step_metrics(t, 0.5e-3 * t, 1e-3)
    assert m["rise_time"] == math.inf and m["settling_time"] == math.inf and m["reach_time"] == math.inf


# --------------------------------------------------------------------------------------
# The bound
# --------------------------------------------------------------------------------------
def test_top_speed_matches_the_formula_and_an_open_loop_run():
    p = Params()
    v = T.top_speed(p)
    n = float(p.omega) / (2 * math.pi)
    eta = float(p.omega) ** 2 / (float(p.omega) ** 2 + float(p.omega_c) ** 2)
    q0 = 2 * p.N_p * p.S_p * n * p.E_max * eta
    # tanh(v / v_eps) = 1 to 1e-26 here, so the linear closed form is exact.
    closed = (q0 - p.K_leak * p.F_C / p.S_v) / (p.S_v + p.K_leak * p.b_v / p.S_v)
    assert v == pytest.approx(closed, rel=1e-12)
    assert v == pytest.approx(0.060042, rel=1e-4)
    # Open loop with the barrel on its stop: the steady speed is the top speed at the
    # eccentricity where the open valve's force balances the end-stop spring.
    t = jnp.linspace(0.0, 0.3, 301)
    u = PiecewiseLinearInputs.open_loop(t, X=2 * p.E_max, F_c=0.0, omega=p.omega)
    tr = simulate(u, p, dt=1e-4)
    dY = np.asarray(tr.state.dY)[100:]  # after 0.1 s (the transient has decayed)
    v_stop = T.top_speed(p, eccentricity=T.held_eccentricity(p))
    assert v_stop / v - 1 == pytest.approx(0.0029, abs=2e-4)
    # The fluid released by the decaying start transient adds ~1e-4; the shaft ripple
    # averages over 20 revolutions.
    assert np.mean(dY) == pytest.approx(v_stop, rel=3e-4)
    # A load lowers the top speed through the leakage only.
    assert T.top_speed(p, force=500.0) < v
    assert T.top_speed(p.replace(K_leak=0.0), force=500.0) == pytest.approx(q0 / p.S_v, rel=1e-12)


def test_bounds_of_the_short_scenario():
    p = Params()
    b = T.travel_bounds(p, SHORT)
    assert b["min_travel_time"] == pytest.approx(2e-3 / b["top_speed"])
    # The simulated fastest travel includes the acceleration: slower, by milliseconds.
    assert b["min_travel_time"] < b["bang_travel_time"] < b["min_travel_time"] + 5e-3
    assert b["bang_rise_time"] < b["bang_reach_time"] < b["bang_travel_time"]


# --------------------------------------------------------------------------------------
# Objective and gradients
# --------------------------------------------------------------------------------------
@pytest.mark.parametrize("gains", [(0.01, 0.3), (1.0, 0.05)], ids=["seed", "saturating"])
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


def test_scenario_validation():
    with pytest.raises(ValueError, match="whole number"):
        T.StepScenario(duration=0.01005, sample_dt=1e-3, dt=1e-4)
    with pytest.raises(ValueError, match="non-zero"):
        T.StepScenario(y_step=0.0)
    sc = T.StepScenario(duration=0.2, force=100.0, force_time=0.1, force_ramp=0.01)
    F = sc.force_samples()  # every 2e-4 s
    assert F[500] == 0.0 and F[550] == pytest.approx(100.0) and F[525] == pytest.approx(50.0)


# --------------------------------------------------------------------------------------
# Tuning
# --------------------------------------------------------------------------------------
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


def test_robust_objective_vmaps_over_parameter_sets_from_a_covariance(tmp_path):
    from identification.params_io import read_fit_document, read_params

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
    from identification.params_io import read_fit_document, read_params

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


# --------------------------------------------------------------------------------------
# CLI end to end
# --------------------------------------------------------------------------------------
def test_cli_end_to_end(tmp_path, capsys):
    out = tmp_path / "tune"
    rc = main(["tune", "--out", str(out), "--yref-mm", "2", "--duration-s", "0.2", "--max-iter", "10",
               "--baseline", "grid", "--grid-n", "3"])
    assert rc == 0
    cap = capsys.readouterr()
    assert "iter   0" in cap.err and "iter   1" in cap.err  # progress on stderr
    assert "grid search" in cap.out and "gradient (lbfgs" in cap.out  # comparison on stdout
    doc = json.loads((out / "gains.json").read_text())
    assert doc["kp"] > 0 and doc["ki"] > 0
    assert doc["objective"]["after"] < doc["objective"]["before"]
    assert set(doc["metrics"]) == {"seed", "tuned"}
    for k in ("rise_time", "settling_time", "overshoot", "steady_state_error", "peak_jerk", "peak_X"):
        assert k in doc["metrics"]["tuned"]
    assert doc["bound"]["min_travel_time"] > 0
    assert doc["baselines"]["grid"]["simulations"] == 9
    assert {"seed_xmax_1mm", "seed_xmax_1.5mm"} <= set(doc["baselines"])
    assert doc["optimizer"]["simulations"] == doc["optimizer"]["history"][-1]["simulations"]
    for name in ("report.md", "step_response.png", "cost_history.png", "landscape.png"):
        assert (out / name).stat().st_size > 0
    assert (out / "step_response.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "## Baselines" in (out / "report.md").read_text()

    # An existing non-empty folder is refused unless --overwrite.
    rc = main(["tune", "--out", str(out), "--duration-s", "0.2"])
    assert rc == 2 and "--overwrite" in capsys.readouterr().err


@pytest.mark.parametrize("argv, message", [
    (["--xmax-mm", "-1"], "--xmax-mm must be positive"),
    (["--yref-mm", "0"], "--yref-mm must be a non-zero"),
    (["--duration-s", "0.2001"], "whole number"),
    (["--robust", "8"], "give --params"),
    (["--weights", "speed=1"], "unknown name 'speed'"),
])
def test_cli_bad_input_exits_2(tmp_path, capsys, argv, message):
    rc = main(["tune", "--out", str(tmp_path / "o"), *argv])
    assert rc == 2
    assert message in capsys.readouterr().err


def test_cli_bad_params_files_exit_2(tmp_path, capsys):
    f = tmp_path / "params.json"
    f.write_text("{not json")
    assert main(["tune", "--out", str(tmp_path / "o"), "--params", str(f)]) == 2
    assert "not valid JSON" in capsys.readouterr().err
    _write_fit(f, with_cov=False)
    assert main(["tune", "--out", str(tmp_path / "o"), "--params", str(f), "--robust", "8"]) == 2
    assert "covariance" in capsys.readouterr().err


def test_cli_nan_exits_1(tmp_path, capsys):
    # A negative density makes the orifice flow sqrt(2 / rho) NaN: a computation failure.
    f = tmp_path / "params.json"
    f.write_text(json.dumps({"rho": -840.0}))
    rc = main(["tune", "--out", str(tmp_path / "o"), "--params", str(f), "--duration-s", "0.05"])
    assert rc == 1
    assert "did not stay finite" in capsys.readouterr().err


def test_cli_falls_back_to_the_grid_without_scipy(monkeypatch):
    from identification.cli.tune import resolve_baseline

    pytest.importorskip("scipy")
    assert resolve_baseline("auto") == "nelder-mead"
    # sys.modules[name] = None makes `import name` raise ImportError.
    monkeypatch.setitem(sys.modules, "scipy", None)
    monkeypatch.setitem(sys.modules, "scipy.optimize", None)
    assert resolve_baseline("auto") == "grid"
    with pytest.raises(ImportError):
        T.nelder_mead(lambda x: jnp.sum(x**2))


# --------------------------------------------------------------------------------------
# Slow: baselines and the time step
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


@pytest.mark.slow
def test_coarse_time_step_changes_the_objective_little():
    p = Params()
    x = jnp.log(jnp.asarray(T.SEED_GAINS))
    J = {}
    for dt in (1e-5, 1e-4):
        sc = SHORT.replace(dt=dt)
        J[dt] = float(T.make_objective(p, sc, T.CostWeights(), scales=T.CostScales.for_scenario(p, SHORT))(x))
    # Seed's gains (no end-stop impact): 1e-4 relative (2 s scenario: 7e-5, DT_STUDY).
    assert J[1e-4] == pytest.approx(J[1e-5], rel=1e-3)
