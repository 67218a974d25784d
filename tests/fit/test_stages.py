"""Identification end to end on synthetic files (issue 3, item 7).

The files are written by `identification.data.synthetic` into tmp paths and loaded through
`identification.data`, so the whole path (CSV -> SI -> experiment -> fit) is tested.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from ieha_jax import RPM, UNKNOWN_PARAMS, Params, delivered_flow, simulate_steady_bench
from identification.data.csv_files import load_datasets
from identification.fit.result import FitError
from identification.fit.stages import fit
from identification.data.experiments import make_experiment
from identification.fit.objective import (NOISE_FLOOR_RELATIVE, FitProblem, initial_sigma, noise_floor,
                                          noise_floor_warnings, sigma_from_residuals)
from identification.data.synthetic import NOISE, add_noise, steady_columns, trace_columns, write_csv

TRUE = {"C_d": 0.66, "K_leak": 8e-14, "omega_c": 45.0, "F_C": 12.0, "b_v": 650.0, "b_e": 0.8}
DT = 1e-5  # the tests' simulation step; the generator uses the same step where exact recovery is asked


def _scenario_columns(params, *, dt):
    t = np.arange(301) / 10_000.0  # 30 ms at 10 kHz
    x = np.where(t >= 0.003, 0.3, 0.0)
    fc = 100.0 + 150.0 * np.sin(2 * np.pi * t / 0.02)  # varying load: friction at several speeds
    return {
        "speed.csv": steady_columns(np.linspace(300, 5000, 10), 10.0, 0.25, params),
        "pressure.csv": steady_columns(3000.0, np.linspace(0, 60, 9), 0.13, params),
        "step.csv": trace_columns(t, x, fc, 3000.0, params, dt=dt),
    }


def _write(tmp_path, columns, rng=None, noise=None):
    paths = []
    for name, cols in columns.items():
        if rng is not None:
            cols = add_noise(cols, noise, rng)
        paths.append(write_csv(tmp_path / name, cols, overwrite=True))
    return load_datasets(paths)


@pytest.fixture(scope="module")
def true_params():
    return Params().replace(**TRUE)


@pytest.fixture(scope="module")
def clean_columns(true_params):
    return _scenario_columns(true_params, dt=DT)


@pytest.mark.slow
def test_steady_prediction_equals_simulated_bench(true_params):
    """The steady experiments' formula is what the full model delivers on a bench."""
    for E0, P, rpm in [(1.3e-4, 30e5, 3000.0)]:
        bench = simulate_steady_bench(E0, P, rpm * RPM, true_params)
        formula = float(delivered_flow(bench.eccentricity, bench.pressure, rpm * RPM, true_params))
        # 1e-4: the tolerance for the bench against the formula.
        assert abs(float(bench.flow) - formula) <= 1e-4 * abs(formula)


@pytest.mark.slow
def test_noise_free_recovery_from_30_percent_off(tmp_path, clean_columns):
    data = _write(tmp_path, clean_columns)
    start = Params().replace(**{n: TRUE[n] * (1.3 if i % 2 else 0.7) for i, n in enumerate(UNKNOWN_PARAMS)})
    # Noise-free data need a noise level to weight channels; give the bench's levels.
    sigma = {"flow_lpm": NOISE["flow_lpm"] / 60000, "y_mm": NOISE["y_mm"] * 1e-3,
             "p_bar": NOISE["p_bar"] * 1e5, "e_mm": NOISE["e_mm"] * 1e-3}
    res = fit(data, base=start, sigma=sigma, dt=DT)
    assert res.converged, res.message
    assert set(res.problem.free) == set(UNKNOWN_PARAMS)
    for n in UNKNOWN_PARAMS:
        got = float(getattr(res.params, n))
        # 1e-6: the requirement; the data are made with the fit's own step, so
        # the minimum is exactly at the true values.
        assert abs(got / TRUE[n] - 1.0) < 1e-6, (n, got)


@pytest.fixture(scope="module")
def noisy_fit(tmp_path_factory, clean_columns):
    rng = np.random.default_rng(7)
    data = _write(tmp_path_factory.mktemp("noisy"), clean_columns, rng, NOISE)
    return fit(data, dt=DT)


def test_noisy_recovery_within_three_standard_errors(noisy_fit):
    res = noisy_fit
    assert res.converged, res.message
    u = res.uncertainty
    for i, n in enumerate(u.names):
        z = (u.values[i] - TRUE[n]) / u.stderr[i]
        assert abs(z) < 3.0, (n, u.values[i], u.stderr[i])
        lo, hi = u.ci95[i]
        assert lo < u.values[i] < hi


def test_estimated_noise_matches_the_generator(noisy_fit):
    file_units = {"flow_lpm": 60000.0, "y_mm": 1e3, "p_bar": 1e-5, "e_mm": 1e3}
    for c, s in noisy_fit.sigma.items():
        # Each channel has >= 23 samples; 40 % covers the chi spread of the smallest.
        assert s * file_units[c] == pytest.approx(NOISE[c], rel=0.4), c


def test_default_free_set_drops_what_steady_curves_cannot_inform(tmp_path, clean_columns):
    data = _write(tmp_path, {k: v for k, v in clean_columns.items() if k != "step.csv"},
                  np.random.default_rng(1), NOISE)
    res = fit(data)
    assert res.problem.free == ("K_leak", "omega_c")
    assert any("C_d" in n and "F_C" in n for n in res.notes)


def test_friction_from_steady_curves_alone_is_flagged(tmp_path, clean_columns):
    data = _write(tmp_path, {k: v for k, v in clean_columns.items() if k != "step.csv"},
                  np.random.default_rng(2), NOISE)
    res = fit(data, free=("K_leak", "omega_c", "F_C"))
    assert any("F_C" in w for w in res.uncertainty.warnings)
    i = res.problem.free.index("F_C")
    assert not np.isfinite(res.uncertainty.stderr[i])


@pytest.mark.slow
def test_a_fit_that_yields_nan_raises(tmp_path, clean_columns):
    data = _write(tmp_path, {"step.csv": clean_columns["step.csv"]})
    with pytest.raises(FitError):
        fit(data, free=("C_d",), fixed={"rho": 0.0}, dt=DT)


def test_multistart_keeps_the_best_and_reports_all(tmp_path, clean_columns):
    data = _write(tmp_path, {k: v for k, v in clean_columns.items() if k != "step.csv"},
                  np.random.default_rng(3), NOISE)
    res = fit(data, starts=3, seed=11)
    assert len(res.starts) == 3
    assert res.cost <= min(s.cost for s in res.starts) * (1 + 1e-9) or res.sigma_given == ()
    # The starts are different points inside the search bounds.
    assert len({tuple(s.start.values()) for s in res.starts}) == 3


@pytest.mark.parametrize("method", ["adam", "lbfgs"])
def test_alternative_optimisers_reach_the_lm_cost(tmp_path, clean_columns, method):
    data = _write(tmp_path, {k: v for k, v in clean_columns.items() if k != "step.csv"},
                  np.random.default_rng(4), NOISE)
    sigma = {"flow_lpm": NOISE["flow_lpm"] / 60000}
    lm = fit(data, sigma=sigma)
    other = fit(data, sigma=sigma, method=method)
    # Adam is a first-order method: within 1 % of the LM cost; L-BFGS within 0.1 %.
    assert other.cost <= lm.cost * (1.01 if method == "adam" else 1.001)


def test_vanishing_residuals_get_the_noise_floor(tmp_path, clean_columns):
    """The noise estimate of a channel predicted exactly is a floor relative to its data
    scale, never 0 (which the reweighting divides by), and a warning says so."""
    (curve,) = _write(tmp_path, {"speed.csv": clean_columns["speed.csv"]})
    problem = FitProblem.build([make_experiment(curve)], ("K_leak", "omega_c"))
    flow = np.asarray(curve.flow)
    # The flows here reach ~1 L/min: the floor is 1e-6 of the larger of that and one file unit.
    floor = NOISE_FLOOR_RELATIVE * max(np.ptp(flow), np.max(np.abs(flow)), 1.0 / 60000.0)
    assert noise_floor(problem, "flow_lpm") == floor
    exact = sigma_from_residuals(problem, {"flow_lpm": np.zeros(len(flow))}, 2)
    assert exact == {"flow_lpm": floor}
    (warning,) = noise_floor_warnings(problem, exact, ["flow_lpm"])
    assert warning.startswith("flow_lpm") and "floor" in warning
    # A channel with residuals keeps its maximum-likelihood estimate and no warning.
    noisy = sigma_from_residuals(problem, {"flow_lpm": np.full(len(flow), 1e-7)}, 0)
    assert noisy["flow_lpm"] == pytest.approx(1e-7, rel=1e-12)
    assert noise_floor_warnings(problem, noisy, ["flow_lpm"]) == []
    # Measured as identically zero, a channel has no scale of its own: one file unit.
    zero = FitProblem.build([dataclasses.replace(make_experiment(curve), measured={"flow_lpm": 0 * flow})],
                            ("K_leak",))
    assert noise_floor(zero, "flow_lpm") == NOISE_FLOOR_RELATIVE / 60000.0
    assert initial_sigma(zero)["flow_lpm"] == noise_floor(zero, "flow_lpm")


@pytest.mark.slow
def test_a_noise_free_file_fits_with_its_noise_level_at_the_floor(tmp_path, true_params):
    """Issue 17, item 1: a closed-loop file that also logs x_mm, whose only measured channel
    is constant and predicted exactly (the model's own output at rest): its residuals are
    zero, and the noise estimate used to be 0 and the reweighting to divide by it."""
    t = np.arange(101) / 10_000.0
    cols = trace_columns(t, 0.0, 0.0, 3000.0, true_params, dt=DT, closed_loop=True)
    cols = {k: cols[k] for k in ("time_s", "yref_mm", "fc_N", "speed_rpm", "y_mm")}
    cols["x_mm"] = np.zeros_like(t)  # the logged controller output
    # The premise: a channel at rest (the simulation leaves round-off near 1e-239 mm).
    assert np.max(np.abs(cols["y_mm"])) < 1e-200
    data = _write(tmp_path, {"at_rest.csv": cols})
    assert data[0].kind == "closed_loop"
    res = fit(data, dt=DT)
    floor = NOISE_FLOOR_RELATIVE * 1e-3  # the channel has no scale of its own: one file unit (1 mm)
    assert res.sigma["y_mm"] == pytest.approx(floor, rel=1e-12)
    assert np.isfinite(res.cost)
    floored = [w for w in res.warnings if w.startswith("y_mm") and "floor" in w]
    assert len(floored) == 1 and floored == res.uncertainty.warnings[:1]
    assert res.warnings[0] == floored[0]  # it leads: the error bars rest on it


@pytest.mark.slow
def test_error_bars_are_calibrated_over_noise_seeds(tmp_path, clean_columns):
    """Over 20 noise realisations the z-scores (estimate - truth) / stderr spread like N(0, 1)."""
    zs = []
    cache: dict = {}  # one compilation serves the 20 realisations
    for seed in range(20):
        (tmp_path / f"s{seed}").mkdir()
        data = _write(tmp_path / f"s{seed}", clean_columns, np.random.default_rng(100 + seed), NOISE)
        # theta(0) = 0 known (the data start there): with the phase fitted too, this 30 ms
        # step leaves b_e so weakly determined that on some draws it runs to 0 in log space
        # (measured: seed 102, "stalled" on the plateau), and the check is of the error bars.
        res = fit(data, dt=DT, base=Params().replace(**TRUE), compile_cache=cache, phase="zero")
        assert res.converged
        u = res.uncertainty
        zs.append([(u.values[i] - TRUE[n]) / u.stderr[i] for i, n in enumerate(u.names)])
    z = np.asarray(zs)
    spread = float(np.std(z))
    # 120 pooled z-scores: the standard deviation of a unit normal sample of that size has a
    # standard error of ~0.065, so [0.75, 1.3] is a >3-sigma band around 1.
    assert 0.75 < spread < 1.3, (spread, z.std(axis=0))
    assert abs(float(np.mean(z))) < 0.35  # no bias beyond ~3.8 standard errors of the mean


@pytest.mark.slow
def test_fitted_values_move_less_than_a_tenth_of_a_standard_error_when_dt_halves():
    """With the default fit step, the error bars describe the data, not the integrator."""
    from identification.data.experiments import FIT_DT

    data = load_datasets(["data/flow_vs_speed.csv", "data/flow_vs_pressure.csv", "data/valve_step.csv"])
    a = fit(data, dt=FIT_DT)
    b = fit(data, dt=FIT_DT / 2, base=a.params)
    for i, n in enumerate(a.uncertainty.names):
        move = abs(b.uncertainty.values[i] - a.uncertainty.values[i]) / a.uncertainty.stderr[i]
        assert move < 0.1, (n, move)


@pytest.mark.parametrize("loss, offsets, refits", [("l2", (), False), ("l2", ("flow_lpm",), False),
                                                   ("huber", (), True)])
def test_a_refit_runs_only_where_one_is_owed(tmp_path, clean_columns, loss, offsets, refits):
    """Issue 35, item 4: one noise loop for every fit (`stages.noise_rounds`). With every
    noise level given, the first fit runs to the tolerances and is the fit, with offsets
    (a residual model) or without; a least-squares first fit before a robust loss is owed
    a re-fit under the loss."""
    steady = {k: v for k, v in clean_columns.items() if k != "step.csv"}
    ds = _write(tmp_path, steady, np.random.default_rng(3), NOISE)
    sigma = {"flow_lpm": NOISE["flow_lpm"] / 60000.0}
    r = fit(ds, sigma=sigma, loss=loss, offsets=offsets, dt=DT)
    assert r.converged, r.message
    assert (len(r.history) > r.starts[0].iterations) == refits, (len(r.history), r.starts[0].iterations)


def test_the_jacobian_reported_at_the_optimum_is_the_one_there(tmp_path, clean_columns):
    """Issue 35, item 4: where the optimiser saw the residuals untransformed (least squares,
    no offsets; here with the step's shaft angle fitted), `stages.conclude` takes its last
    Jacobian reweighted to the final noise levels instead of evaluating it again: it must
    be the Jacobian at the optimum under those levels."""
    import jax.numpy as jnp

    from identification.fit.optimize import FIT_TOLERANCES
    from identification.fit.setup import build_setup, compile_residuals

    ds = _write(tmp_path, clean_columns, np.random.default_rng(4), NOISE)
    cache: dict = {}
    r = fit(ds, dt=DT, compile_cache=cache)
    setup = build_setup(ds, free=None, fixed=None, sigma=None, method="lm", dt=DT, base=None, tol=FIT_TOLERANCES)
    assert setup.problem.initial and not setup.model.active  # the angle is a coordinate; nothing between
    compiled = compile_residuals(setup, cache, lambda s: None)
    res, J = (np.asarray(a) for a in compiled.residuals_and_jacobian(jnp.asarray(r.u), setup.sigma_vector(r.sigma)))
    np.testing.assert_allclose(r.jacobian, J, rtol=1e-9, atol=1e-9 * np.abs(J).max())
    assert r.cost == pytest.approx(0.5 * float(res @ res), rel=1e-9)
