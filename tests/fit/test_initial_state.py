"""`identification.fit.initial_state.initial_state_guess` on simulated late-started traces:
the guess is close to the true state at the first sample (within what the bench's
noise allows), far closer than MODEL.md's rest state, and unmoved by a spike or a
known sensor offset."""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ieha_jax import RPM, Params, PiecewiseLinearInputs, State, rest_state, simulate
from identification.data.csv_files import load_trace
from identification.fit.initial_state import initial_state_guess
from identification.data.synthetic import (NOISE, TRUE_VALUES, add_noise, late_start_columns,
                                           sine_force_signal, write_csv)

TRUE = Params().replace(**TRUE_VALUES)
FIELDS = ("E", "dE", "phi", "dY", "P_v")

# Allowed error per field: 4x the root-mean-square error of the guess over 20 noise
# seeds on the sine-force late start below (measured rms: E 1.5 um, dE 4.8 mm/s, phi
# 1.7 kPa, dY 0.38 mm/s, P_v 3.0 kPa; the largest of the 20 was 1.8x the rms). The
# noise is data/'s (NOISE): 2 um on e_mm, 50 mbar on p_bar. What each tolerance is
# against: E -87 um, dE 60 mm/s, dY -6.4 mm/s, P_v -2.1 bar (the true state).
TOLERANCE = {"E": 6e-6, "dE": 0.02, "phi": 7e3, "dY": 1.5e-3, "P_v": 1.2e4}


@functools.lru_cache(maxsize=None)
def _sine_late_start():
    """The first 10 ms of data/'s sine-force test recorded from 25 ms in (noise-free
    columns, the `LateStart` record), simulated at dt = 1e-5 s."""
    return late_start_columns(sine_force_signal, 0.01, 0.025, TRUE, dt=1e-5)


def _trace(tmp_path, columns, name="trace.csv", seed=1, noise=NOISE):
    path = write_csv(tmp_path / name, add_noise(columns, noise, np.random.default_rng(seed)))
    return load_trace(path)


def _errors(guess: State, truth: State) -> dict[str, float]:
    return {k: abs(float(getattr(guess, k)) - float(getattr(truth, k))) for k in FIELDS}


@pytest.mark.slow
def test_guess_is_close_to_the_true_state(tmp_path):
    """At the true parameters and shaft angle, every field within its tolerance; at
    MODEL.md's default parameters (a fit's start) as well; and the rest state (what a
    fit without the guess would start from) misses E, dE, dY and P_v by 5x the guess's
    error or more."""
    cols, late = _sine_late_start()
    trace = _trace(tmp_path, cols)
    guess_errors = {}
    for name, params in (("true", TRUE), ("default", Params())):
        guess = initial_state_guess(trace, params, theta0=late.theta0)
        assert float(guess.Y) == 0.0 and float(guess.z) == 0.0
        guess_errors[name] = _errors(guess, late.state)
        assert all(guess_errors[name][k] < TOLERANCE[k] for k in FIELDS), guess_errors
    rest = rest_state(jax.tree_util.tree_map(lambda a: a[0], trace.inputs().values_at_samples()), TRUE)
    rest_errors = _errors(rest, late.state)
    assert all(rest_errors[k] > 5 * guess_errors["true"][k] for k in ("E", "dE", "dY", "P_v")), (
        rest_errors, guess_errors)


@pytest.mark.slow  # 8-10 s: the fast tier stays under 3 min on the 2-core host
def test_guess_ignores_a_spike_and_removes_known_offsets(tmp_path):
    """A 2.5 bar spike on the fourth pressure sample (inside the fitted window) moves the
    guess by less than a tenth of the tolerances (the fit leaves the spike out), and
    offsets passed as known give the guess of the file without them, to rounding."""
    cols, late = _sine_late_start()
    clean = _trace(tmp_path, cols)
    base = initial_state_guess(clean, TRUE, theta0=late.theta0)
    spiked = dict(cols)
    spiked["p_bar"] = cols["p_bar"].copy()
    spiked["p_bar"][3] += 2.5
    moved = _errors(initial_state_guess(_trace(tmp_path, spiked, "spiked.csv"), TRUE, theta0=late.theta0), base)
    assert all(moved[k] < 0.1 * TOLERANCE[k] for k in FIELDS), moved
    shifted = dict(cols, p_bar=cols["p_bar"] + 0.15, e_mm=cols["e_mm"] - 0.01)
    guess = initial_state_guess(_trace(tmp_path, shifted, "offset.csv"), TRUE, theta0=late.theta0,
                                offsets={"p_bar": 0.15e5, "e_mm": -0.01e-3})
    for k in FIELDS:
        np.testing.assert_allclose(float(getattr(guess, k)), float(getattr(base, k)), rtol=1e-6,
                                   atol=1e-9 * TOLERANCE[k])


def test_shaft_angle_enters_phi_only(tmp_path):
    """theta0 changes phi by S_p P_v (cos(theta0) - 1) / (2 S_e) and nothing else (the
    barrel's force balance); at theta0 = 0 phi misses by ~12 kPa here, where the
    true cos(theta0) = 0."""
    cols, late = _sine_late_start()
    trace = _trace(tmp_path, cols)
    at_zero, at_true = (initial_state_guess(trace, TRUE, theta0=th) for th in (0.0, late.theta0))
    p = TRUE
    expected = -p.S_p * float(at_zero.P_v) * (np.cos(late.theta0) - 1.0) / (2 * p.S_e)
    np.testing.assert_allclose(float(at_true.phi) - float(at_zero.phi), expected, rtol=1e-9)
    assert abs(float(at_zero.phi) - float(late.state.phi)) > TOLERANCE["phi"]
    for k in ("E", "dE", "dY", "P_v"):
        assert float(getattr(at_true, k)) == float(getattr(at_zero, k))


def test_missing_channels_fall_back_on_the_rest_state(tmp_path):
    """Without e_mm and p_bar: E = X(0) clipped, dE = 0, P_v = F_c(0) / S_v, and dY from
    the slope of y_mm (within the slope's noise: 5 um over 3 ms is ~4 mm/s rms, hence
    the loose 15 mm/s)."""
    cols, late = _sine_late_start()
    only_y = {k: v for k, v in cols.items() if k not in ("p_bar", "e_mm")}
    trace = _trace(tmp_path, only_y)
    guess = initial_state_guess(trace, TRUE)
    assert float(guess.E) == float(np.clip(trace.X[0], -TRUE.E_max, TRUE.E_max)) and float(guess.dE) == 0.0
    np.testing.assert_allclose(float(guess.P_v), trace.F_c[0] / TRUE.S_v, rtol=1e-12)
    assert abs(float(guess.dY) - float(late.state.dY)) < 0.015


@pytest.fixture(scope="module")
def closed_loop_late_start(tmp_path_factory):
    """A closed-loop test (Y_ref steps to 5 mm at 1 ms against 200 N, 3000 rpm) recorded
    from 50 ms in, when the PI integrator has wound up (k_i z ~ 70 um of spool)."""
    t = np.arange(701) * 1e-4
    y_ref = np.where(t >= 1e-3, 5e-3, 0.0)
    u = PiecewiseLinearInputs.closed_loop(jnp.asarray(t), jnp.asarray(y_ref), 200.0, 3000 * RPM)
    traj = simulate(u, TRUE, dt=1e-5).check_finite()
    cut = 500
    truth = jax.tree_util.tree_map(lambda a: float(a[cut]), traj.state)
    Y = np.asarray(traj.state.Y)
    cols = {"time_s": t[cut:] - t[cut], "yref_mm": (y_ref[cut:] - truth.Y) * 1e3, "fc_N": np.full(t.size - cut, 200.0),
            "speed_rpm": np.full(t.size - cut, 3000.0), "y_mm": (Y[cut:] - truth.Y) * 1e3,
            "p_bar": np.asarray(traj.state.P_v)[cut:] / 1e5, "e_mm": np.asarray(traj.state.E)[cut:] * 1e3}
    trace = _trace(tmp_path_factory.mktemp("closed"), cols)
    return trace, dataclasses.replace(truth, Y=0.0), float(traj.inputs.theta[cut])


@pytest.mark.slow
def test_closed_loop_integrator_state(closed_loop_late_start):
    """z from the PI law with the spool at X = E: k_i z misses by the true opening x_v
    (5.3 um here) plus E's error (< 6 um, its tolerance), so within 4e-5 m s, where
    z = 0 would miss by 5x that. E, dE and P_v meet the open loop's tolerances."""
    trace, truth, theta0 = closed_loop_late_start
    assert trace.closed_loop
    guess = initial_state_guess(trace, TRUE, theta0=theta0)
    assert abs(float(truth.z)) > 5 * 4e-5
    assert abs(float(guess.z) - float(truth.z)) < 4e-5, (float(guess.z), float(truth.z))
    errors = _errors(guess, truth)
    assert all(errors[k] < TOLERANCE[k] for k in ("E", "dE", "P_v")), errors


@functools.lru_cache(maxsize=None)
def _ringing_late_start():
    """The first 20 ms of data/'s sine-force test sampled at 2 kHz and recorded from 30 ms
    in: the pressure rings between samples (-10 bar to +24 bar within 2 ms), so a
    quadratic over the first samples cannot follow it."""
    return late_start_columns(sine_force_signal, 0.02, 0.03, TRUE, rate=2_000.0, dt=1e-5)
