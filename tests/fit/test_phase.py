"""The shaft phase fitted by default (issue 26, item 1; MODEL.md section 5: theta(0) is
unknown unless an encoder is logged): which traces get a phase coordinate, the rest state
it starts from, its exact Jacobian column, multiple shooting with it, and a fit that
recovers a phase of 2 rad that `--phase zero` cannot.

One small scenario: a steady curve and a 30 ms valve step at 10 kHz from rest, its shaft at
2.0 rad at the first sample, made on a grid 10 times finer than the file."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ieha_jax import Params, simulate
from identification.data.csv_files import load_datasets
from identification.data.experiments import predict_all
from identification.data.synthetic import (NOISE, BenchDefects2, add_noise, bench2_trace_columns, steady_columns,
                                           valve_step_signal, write_csv)
from identification.fit import shooting
from identification.fit.optimize import FIT_TOLERANCES
from identification.fit.setup import build_setup

TRUE = {"C_d": 0.66, "K_leak": 8e-14, "omega_c": 45.0, "F_C": 12.0, "b_v": 650.0, "b_e": 0.8}
THETA0 = 2.0
DT = 1e-5
CLEAN = BenchDefects2(lag_s={}, ripple=0.0, speed_noise_rpm=0.0, quantum={}, encoder={}, phase={})


def _setup(datasets, **kw):
    return build_setup(datasets, free=None, fixed=None, sigma=None, method=kw.pop("method", "lm"), dt=DT, base=None,
                       tol=FIT_TOLERANCES, **kw)


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    params = Params().replace(**TRUE)
    rng = np.random.default_rng(3)
    out = tmp_path_factory.mktemp("phase")
    steady = write_csv(out / "pressure.csv", add_noise(steady_columns(3000.0, np.linspace(0, 60, 9), 0.13, params),
                                                        NOISE, rng))
    step = write_csv(out / "step.csv", bench2_trace_columns(valve_step_signal, 0.03, params, CLEAN, THETA0, rng))
    encoded = write_csv(out / "encoded.csv", bench2_trace_columns(valve_step_signal, 0.03, params, CLEAN, THETA0,
                                                                  rng, encoder=True))
    return steady, step, encoded


def test_a_phase_for_each_trace_without_an_encoder(files):
    steady, step, encoded = files
    data = load_datasets([steady, step, encoded])
    problem = _setup(data).problem
    assert [(b.experiment, b.fields) for b in problem.initial] == [(1, ("theta",))]
    assert problem.fitted_states == () and problem.initial[0].phase_only
    assert len(problem.start_coords()) == problem.n_free + 1
    assert _setup(data, phase="zero").problem.initial == ()
    adam = _setup(data, method="adam")
    assert adam.problem.initial == () and any("--method lm fits them" in n for n in adam.notes)
    whole = _setup(data, initial_state="fit").problem  # the phase is part of the whole state
    assert [b.fields[-1] for b in whole.initial] == ["theta", "theta"] and len(whole.fitted_states) == 2
    with pytest.raises(ValueError, match="unknown phase"):
        _setup(data, phase="half")


def test_a_phase_block_starts_at_rest_at_its_angle(files):
    """predict_all with a phase-only block: MODEL.md's rest state, phi balancing the
    pistons at theta0 (`barrel_rest_phi`), the inputs' angle shifted by theta0."""
    _, step, _ = files
    problem = _setup(load_datasets([step])).problem
    u = problem.start_coords()
    u[problem.n_free] = THETA0
    params = problem.params_of(jnp.asarray(u))
    (pred,) = predict_all(problem.experiments, params, initial=problem.initial_of(jnp.asarray(u), params))
    sim = problem.experiments[0].simulation
    traj = simulate(sim.inputs.with_initial_angle(THETA0), params, dt=DT, n_substeps=sim.n_substeps)
    ref = sim.predictions(traj)
    for c in pred:
        np.testing.assert_allclose(np.asarray(pred[c]), np.asarray(ref[c]), rtol=1e-12, atol=1e-15)


def test_the_phase_column_against_central_differences(files):
    steady, step, _ = files
    setup = _setup(load_datasets([steady, step]))
    problem = setup.problem
    s = setup.sigma_vector(setup.sigma_start)
    f = jax.jit(lambda v: problem.residuals(v, s))
    u = problem.start_coords()
    u[problem.n_free] = 1.3
    k = problem.n_free
    col = np.asarray(jax.jacfwd(f)(jnp.asarray(u))[:, k])
    e = np.zeros_like(u)
    e[k] = 1e-6
    fd = (np.asarray(f(jnp.asarray(u + e))) - np.asarray(f(jnp.asarray(u - e)))) / 2e-6
    assert np.max(np.abs(fd)) > 1.0  # the phase moves the pressure trace
    np.testing.assert_allclose(col, fd, rtol=1e-5, atol=1e-6 * float(np.max(np.abs(fd))))


def test_multiple_shooting_starts_a_phase_block_at_rest(files):
    """Segments started on the single-shooting trajectory of a phase-only problem give
    single shooting's rows: segment 0 starts at the rest state (not at zeros) at theta0."""
    steady, step, _ = files
    setup = _setup(load_datasets([steady, step]))
    problem = setup.problem
    sp = shooting.build(problem, 5e-3)
    u = problem.start_coords()
    u[problem.n_free] = THETA0
    (s,) = sp.traces
    e = problem.experiments[s.experiment]
    params = problem.params_of(jnp.asarray(u))
    traj = simulate(e.simulation.inputs.with_initial_angle(THETA0), params, dt=DT, n_substeps=e.simulation.n_substeps)
    at = np.arange(s.n_segments) * s.length
    x = np.stack([np.asarray(getattr(traj.state, f))[at] for f in shooting.STATE_FIELDS], axis=-1)
    cols = [shooting.STATE_FIELDS.index(f) for f in s.fields]
    v = np.concatenate([u, (x[1:, cols] / [shooting.SEGMENT_SCALES[f] for f in s.fields]).ravel()])
    r, _, worst = shooting.residuals_and_jacobian(sp, v, setup.sigma_start, 1.0)
    n = r.size - (s.n_segments - 1) * len(s.fields)
    r_single = np.asarray(problem.residuals(u, setup.sigma_vector(setup.sigma_start)))
    assert worst < shooting.DEFECT_TOL
    assert np.max(np.abs(r[:n] - r_single)) < 0.05 * np.max(np.abs(r_single))


@pytest.mark.slow
def test_the_fit_recovers_the_phase_that_theta_zero_misses(files):
    """From the defaults: the scan and the fit find theta0 = 2 rad within 3.5 standard
    errors, every parameter within 3.5 of its truth and the p_bar noise level (0.05 bar)
    within 20 %; `--phase zero` models the pistons' force at the wrong angle, and its
    residuals make the p_bar noise 10 times what it is (measured: 3 bar)."""
    from identification.fit import fit

    steady, step, _ = files
    data = load_datasets([steady, step])
    lines = []
    r = fit(data, dt=DT, progress=lines.append)
    assert any("initial shaft angles" in s for s in lines)
    (th,) = [e for e in r.initial_states if e.name == "initial_theta"]
    assert r.initial_state == "rest" and abs(th.value - THETA0) < 3.5 * th.stderr, (th.value, th.stderr)
    assert [e.name for e in r.initial_states] == ["initial_theta"]  # no phi: the rest state
    assert abs(r.sigma["p_bar"] / (NOISE["p_bar"] * 1e5) - 1.0) < 0.2, r.sigma
    zero = fit(data, dt=DT, phase="zero")
    assert zero.sigma["p_bar"] > 10 * r.sigma["p_bar"], zero.sigma
    for i, n in enumerate(r.uncertainty.names):
        z = (r.uncertainty.values[i] - TRUE[n]) / r.uncertainty.stderr[i]
        assert abs(z) < 3.5 or not np.isfinite(r.uncertainty.stderr[i]), (n, z)
    assert r.status == "converged", r.message
    # a clean step's sensitivity stays of one size: far from the chaotic-trace limit
    from identification.uncertainty.sensitivity import GROWTH_LIMIT, sensitivity_growth
    growth = sensitivity_growth(r)
    assert len(growth) == 1 and all(g < GROWTH_LIMIT / 3 for g in growth.values()), growth


@pytest.mark.slow
def test_a_speed_offset_beside_the_phase_of_a_noisy_speed(files, tmp_path, monkeypatch):
    """A trace without an encoder whose speed column is noisy gets (theta, speed)
    coordinates (`setup.SPEED_OFFSETS`, on by default; off: the phase alone); the speed
    offset's Jacobian column matches central differences (it shifts omega, drifts theta)."""
    from identification.fit import setup as fit_setup

    steady, _, _ = files
    noisy = dataclasses.replace(CLEAN, ripple=0.005, speed_noise_rpm=3.0)
    step = write_csv(tmp_path / "noisy_step.csv", bench2_trace_columns(
        valve_step_signal, 0.03, Params().replace(**TRUE), noisy, THETA0, np.random.default_rng(4)))
    data = load_datasets([steady, step])
    monkeypatch.setattr(fit_setup, "SPEED_OFFSETS", False)
    assert _setup(data).problem.initial[0].fields == ("theta",)
    monkeypatch.setattr(fit_setup, "SPEED_OFFSETS", True)
    setup = _setup(data)
    problem = setup.problem
    assert problem.initial[0].fields == ("theta", "speed") and problem.initial[0].phase_only
    s = setup.sigma_vector(setup.sigma_start)
    f = jax.jit(lambda v: problem.residuals(v, s))
    u = problem.start_coords()
    u[problem.n_free] = THETA0
    k = problem.n_free + 1
    col = np.asarray(jax.jacfwd(f)(jnp.asarray(u))[:, k])
    e = np.zeros_like(u)
    e[k] = 1e-4
    fd = (np.asarray(f(jnp.asarray(u + e))) - np.asarray(f(jnp.asarray(u - e)))) / 2e-4
    assert np.max(np.abs(fd)) > 1e-3
    np.testing.assert_allclose(col, fd, rtol=1e-5, atol=1e-6 * float(np.max(np.abs(fd))))


def test_the_angle_scan_runs_the_residual_program_compiled_beside_the_fits(files, monkeypatch):
    """Issue 35: the scan's 8 evaluations take the residuals alone, from a program compiled
    in its own thread once the fit's program is lowered (`setup.SCAN_THREAD_NAME`); its
    residuals are the Jacobian program's to round-off, so the scan picks the same angles.
    A second setup with the same compile cache finds that program and starts no thread."""
    import threading

    from identification.fit import phase_scan, program_store, setup as setup_module

    steady, step, _ = files
    s = _setup(load_datasets([steady, step]))
    threads = []
    load_or_compile = program_store.load_or_compile

    def counted(fn, key, args, on_lowered=None):
        threads.append((key.rsplit(":", 1)[-1], threading.current_thread().name))
        return load_or_compile(fn, key, args, on_lowered)

    monkeypatch.setattr(program_store, "load_or_compile", counted)
    cache: dict = {}
    compiled = setup_module.compile_residuals(s, cache, lambda line: None)
    assert ("scan", setup_module.SCAN_THREAD_NAME) in threads and ("True", "MainThread") in threads
    u0 = s.problem.start_coords()
    sig = s.sigma_vector(s.sigma_start)
    r_scan = np.asarray(compiled.scan_residuals(jnp.asarray(u0), sig))
    r_jac = np.asarray(compiled.residuals(jnp.asarray(u0), sig))
    np.testing.assert_allclose(r_scan, r_jac, rtol=1e-9, atol=1e-9 * float(np.max(np.abs(r_jac))))
    angles = phase_scan.scanned_start(s, compiled, u0)[1]
    plain = dataclasses.replace(compiled, scan_residuals=None)
    np.testing.assert_array_equal(phase_scan.scanned_start(s, plain, u0)[1], angles)
    threads.clear()
    again = setup_module.compile_residuals(s, cache, lambda line: None)
    assert threads == [] and again.scan_residuals is not None
