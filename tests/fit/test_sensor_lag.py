"""Sensor dynamics: the first-order lag of MODEL.md section 5 as an exact discretised
filter, its derivatives, and `--sensor-lag`'s parsing (issue 26, item 2)."""

from __future__ import annotations

from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from identification.fit.sensor_lag import SensorLag, parse_sensor_lags
from ieha_jax import first_order_lag


def _signal(t):
    return np.sin(2 * np.pi * 300 * t) + 0.5 * (t > 0.004) + 40 * t


def _ode_reference(t, c, tau, refine=400):
    """tau dm/dt = c - m with c linear between samples, by RK4 on a grid ``refine`` times
    finer (an independent solution: fourth order, error ~ (h/refine/tau)^4)."""
    m = [c[0]]
    for k in range(len(t) - 1):
        h = (t[k + 1] - t[k]) / refine
        cl = lambda s, k=k: c[k] + (c[k + 1] - c[k]) * s / (t[k + 1] - t[k])  # noqa: E731
        f = lambda s, y, cl=cl: (cl(s) - y) / tau  # noqa: E731
        y, s = m[-1], 0.0
        for _ in range(refine):
            k1 = f(s, y)
            k2 = f(s + h / 2, y + h / 2 * k1)
            k3 = f(s + h / 2, y + h / 2 * k2)
            k4 = f(s + h, y + h * k3)
            y, s = y + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4), s + h
        m.append(y)
    return np.array(m)


@pytest.mark.parametrize("tau", [3e-5, 3e-4, 3e-3])  # h/tau = 3.3, 0.33, 0.033 at 10 kHz
def test_filter_is_the_exact_solution_for_a_piecewise_linear_input(tau):
    t = np.linspace(0.0, 0.006, 61)
    c = _signal(t)
    m = np.asarray(first_order_lag(jnp.asarray(t), jnp.asarray(c), tau))
    ref = _ode_reference(t, c, tau)
    # RK4 at h/400 is accurate to ~1e-12 of the signal here; the filter is exact up to
    # round-off, so any discretisation error (a plain exp-Euler step errs by ~h/tau) shows.
    np.testing.assert_allclose(m, ref, rtol=0, atol=1e-9)
    assert m[0] == c[0]


def test_filter_limits():
    t = jnp.linspace(0.0, 0.01, 101)
    c = jnp.asarray(_signal(np.asarray(t)))
    # A fast sensor reads c(t) - tau dc/dt (the ramp's steady lag), here ~2e-6 behind.
    fast = first_order_lag(t, c, 1e-9)
    slope = jnp.concatenate([jnp.zeros(1), jnp.diff(c) / jnp.diff(t)])
    np.testing.assert_allclose(fast, c - 1e-9 * slope, atol=1e-12)
    slow = first_order_lag(t, c, 1e3)
    np.testing.assert_allclose(slow, c[0], atol=1e-4)  # a very slow sensor stays at its first value


def test_gradient_matches_central_differences():
    """d m / d log(tau) and d m / d c (jacfwd through the scan) against central finite
    differences in float64. Steps 1e-6 in log(tau) and in c: truncation ~1e-12, round-off
    ~1e-10 of the values; tolerance 1e-7 relative leaves room for both."""
    t = jnp.linspace(0.0, 0.005, 51)
    c = jnp.asarray(_signal(np.asarray(t)))
    f = lambda log_tau, cc: first_order_lag(t, cc, jnp.exp(log_tau))  # noqa: E731
    lt = jnp.log(3e-4)
    d_tau = jax.jacfwd(f, argnums=0)(lt, c)
    eps = 1e-6
    fd_tau = (f(lt + eps, c) - f(lt - eps, c)) / (2 * eps)
    np.testing.assert_allclose(d_tau, fd_tau, rtol=1e-7, atol=1e-9 * float(jnp.max(jnp.abs(fd_tau))))
    assert float(jnp.max(jnp.abs(d_tau))) > 1e-3  # the lag does move the output
    d_c = jax.jacfwd(f, argnums=1)(lt, c)
    for j in (0, 7, 50):
        e = jnp.zeros_like(c).at[j].set(eps)
        np.testing.assert_allclose(d_c[:, j], (f(lt, c + e) - f(lt, c - e)) / (2 * eps), rtol=1e-6, atol=1e-9)
    assert np.allclose(np.triu(np.asarray(d_c), 1), 0.0)  # causal


def test_parse_sensor_lags():
    assert parse_sensor_lags("p_bar") == (SensorLag("p_bar"),)
    lags = parse_sensor_lags("p_bar=0.3ms, e_mm=20us,y_mm")
    assert [g.channel for g in lags] == ["p_bar", "e_mm", "y_mm"]
    assert lags[0].value_s == pytest.approx(3e-4) and lags[1].value_s == pytest.approx(2e-5)
    assert lags[2].fitted and not lags[0].fitted
    assert parse_sensor_lags(None) == ()
    for bad in ("flow_lpm", "p_bar=-1ms", "p_bar=abc", "p_bar,p_bar", "p_bar=0.3 hours"):
        with pytest.raises(ValueError, match="--sensor-lag"):
            parse_sensor_lags(bad)


@pytest.mark.slow
def test_fit_recovers_the_lag_and_the_parameters(tmp_path):
    """A short bench-round-2 set (issue 26: 0.3 ms p_bar lag, a rippling speed logged with
    noise, quantisation, both shaft phases unknown) fitted with a fitted lag: the lag, the
    phases and every parameter within 3.5 standard errors of the truth; a held lag adds no
    coordinate; and the Jacobian column of log(tau) is d r / d log(tau) by central
    differences."""
    from identification.data import load_datasets
    from identification.data.synthetic import TRUE_VALUES, BenchDefects2, realistic2_datasets, write_csv
    from identification.fit import fit
    from identification.fit.setup import build_setup
    from identification.fit.optimize import FIT_TOLERANCES

    # Issue 26's acceptance set, shortened: neither trace has an encoder (shafts at 1.1 and
    # 4.0 rad, fitted by default), the noisy rippling speed modelled, the lag fitted.
    phases = {"valve_step.csv": 1.1, "sine_force.csv": 4.0}
    cols = realistic2_datasets(5, durations={"valve_step.csv": 0.03, "sine_force.csv": 0.08},
                               defects=BenchDefects2(encoder={}, phase=phases))
    paths = [write_csv(tmp_path / name, c) for name, c in cols.items()]
    data = load_datasets(paths)
    assert all(getattr(d, "theta", None) is None for d in data)  # no encoder
    result = fit(data, sensor_lags=(SensorLag("p_bar"),))
    (lag,) = result.sensor_lags
    assert lag.fitted and abs(lag.value_s - 3e-4) < 3.5 * lag.stderr_s, (lag.value_s, lag.stderr_s)
    for i, name in enumerate(result.uncertainty.names):
        z = (result.uncertainty.values[i] - TRUE_VALUES[name]) / result.uncertainty.stderr[i]
        assert abs(z) < 3.5, (name, z)
    fitted = {Path(result.problem.experiments[e.experiment].name).name: e for e in result.initial_states
              if e.name == "initial_theta"}
    for name, theta in phases.items():
        assert abs(fitted[name].value - theta) < max(3.5 * fitted[name].stderr, 1e-3), (name, fitted[name])
    assert {e.name for e in result.initial_states} == {"initial_theta", "speed_offset"}

    held = build_setup(data, free=None, fixed=None, sigma=None, method="lm", dt=5e-6, base=None,
                       tol=FIT_TOLERANCES, sensor_lags=(SensorLag("p_bar", 3e-4),)).problem
    # The traces without an encoder: their phases and (noisy speed columns) speed offsets.
    n_phases = sum(b.size for b in held.initial)
    assert [b.fields for b in held.initial] == [("theta", "speed")] * 2
    assert len(held.start_coords()) == held.n_free + n_phases
    assert held.lag_of(held.start_coords()) == {"p_bar": 3e-4}
    setup = build_setup(data, free=None, fixed=None, sigma=None, method="lm", dt=5e-6, base=None,
                        tol=FIT_TOLERANCES, sensor_lags=(SensorLag("p_bar"),))
    problem = setup.problem
    k = problem.lag_index("p_bar")
    assert k == len(problem.start_coords()) - 1 and k == problem.n_free + n_phases
    u = np.asarray(result.u)
    s = setup.sigma_vector(result.sigma)
    f = jax.jit(lambda v: problem.residuals(v, s))
    col = np.asarray(jax.jacfwd(f)(jnp.asarray(u))[:, k])
    e = np.zeros_like(u)
    e[k] = 1e-5
    fd = (np.asarray(f(jnp.asarray(u + e))) - np.asarray(f(jnp.asarray(u - e)))) / 2e-5
    # Central differences in float64 at 1e-5: truncation ~1e-10, round-off ~1e-9 of the
    # residuals' scale (standardised: order 1); the column itself is order 1-100.
    np.testing.assert_allclose(col, fd, rtol=1e-5, atol=1e-6 * float(np.max(np.abs(fd))))


def test_a_lag_starts_at_the_channels_first_sample_present():
    """Issue 38: a channel whose first samples are missing starts its sensor at its first
    sample present (MODEL.md section 5's m_c = c there), and is lagged from there on."""
    from identification.fit.sensor_lag import lagged_predictions

    t = np.arange(60) / 10_000.0
    c = jnp.asarray(_signal(t))
    measured = np.full(t.size, 1.0)
    measured[:7] = np.nan
    tau = 3e-4
    (lagged,) = lagged_predictions([{"p_bar": c}], [type("U", (), {"t": jnp.asarray(t)})()],
                                   (SensorLag("p_bar", tau),), {"p_bar": tau}, [{"p_bar": jnp.asarray(measured)}])
    got = np.asarray(lagged["p_bar"])
    np.testing.assert_allclose(got[7:], np.asarray(first_order_lag(jnp.asarray(t[7:]), c[7:], tau)), rtol=1e-12)
    # Without a gap at the start, the lag is the plain one.
    (plain,) = lagged_predictions([{"p_bar": c}], [type("U", (), {"t": jnp.asarray(t)})()],
                                  (SensorLag("p_bar", tau),), {"p_bar": tau}, [{"p_bar": jnp.ones(t.size)}])
    np.testing.assert_array_equal(np.asarray(plain["p_bar"]), np.asarray(first_order_lag(jnp.asarray(t), c, tau)))
