"""Issue 15: sample grids padded to shared lengths (`identification.fit.buckets`).

The padding must add samples after each file's end only, with inputs that continue the
file (its last interval, its last values), and the real rows must be found again in the
padded residual vector. The compiled program's sharing and its exact residuals and
Jacobian are in tests/fit/test_latency.py."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from ieha_jax import RPM, Params, PiecewiseLinearInputs, substeps_for
from identification.fit.buckets import bucket_length, padded_signals, padding_of
from identification.data.csv_files import load_datasets
from identification.data.experiments import make_experiment
from identification.fit.objective import FitProblem, program_fingerprint
from identification.data.synthetic import steady_columns, write_csv


def test_bucket_lengths_pad_by_at_most_an_eighth_and_are_their_own_buckets():
    lengths = np.array([bucket_length(n) for n in range(1, 20_001)])
    n = np.arange(1, 20_001)
    assert np.all(lengths >= n)
    assert np.all(lengths[:16] == n[:16])  # short files are not padded
    assert np.all(lengths <= np.ceil(n * 1.125))
    assert np.all(np.diff(lengths) >= 0)
    assert all(bucket_length(b) == b for b in set(lengths.tolist()))
    assert [bucket_length(k) for k in (17, 121, 201, 251, 502, 1001, 2002)] == [18, 128, 208, 256, 512, 1024, 2048]


def test_padded_signals_continue_at_the_last_interval_with_the_inputs_held():
    t = np.concatenate([np.arange(15) * 1e-4, 14e-4 + np.arange(1, 6) * 2e-4])  # 20 samples, slower at the end
    omega = np.linspace(2000, 3000, t.size) * RPM
    for u in (PiecewiseLinearInputs.open_loop(t, X=np.sin(3e3 * t) * 1e-4, F_c=50.0 + t, omega=omega),
              PiecewiseLinearInputs.closed_loop(t, Y_ref=np.cos(3e3 * t) * 1e-3, F_c=50.0, omega=omega)):
        p = padded_signals(u, 24)
        assert p.closed_loop == u.closed_loop
        tp = np.asarray(p.t)
        np.testing.assert_array_equal(tp[:20], t)
        np.testing.assert_allclose(np.diff(tp[19:]), 2e-4, rtol=1e-12)
        assert substeps_for(p.t, 2e-5) == substeps_for(u.t, 2e-5)
        for field in ("t", "X", "F_c", "omega", "Y_ref", "theta"):
            np.testing.assert_array_equal(np.asarray(getattr(p, field))[:20], np.asarray(getattr(u, field)))
        for field in ("X", "F_c", "omega", "Y_ref"):
            np.testing.assert_array_equal(np.asarray(getattr(p, field))[20:], np.asarray(getattr(u, field))[-1])
        # the shaft angle is MODEL.md's integral of the held speed, as the inputs' own builder gives it
        rebuilt = PiecewiseLinearInputs.open_loop(tp, X=np.asarray(p.X), F_c=np.asarray(p.F_c),
                                                  omega=np.asarray(p.omega))
        np.testing.assert_allclose(np.asarray(p.theta), np.asarray(rebuilt.theta), rtol=1e-12)
    assert padded_signals(u, 20) is u


def _steady(folder, rows: int):
    params = Params()
    cols = steady_columns(np.linspace(300, 5000, rows), 10.0 + np.arange(rows), 0.25, params)
    cols["flow_lpm"] = cols["flow_lpm"] * (1.0 + 1e-3 * np.sin(np.arange(rows)))
    return write_csv(folder / f"steady_{rows}.csv", cols)


def test_the_real_rows_of_the_padded_residuals_are_the_unpadded_residuals(tmp_path):
    # 17 rows pad to 18, 20 rows are a bucket length, 19 pad to 20: the index skips the padded rows
    problem = FitProblem.build(_experiments(tmp_path, (17, 20, 19)), ("K_leak", "omega_c"))
    padding = padding_of(problem)
    twin = padding.problem
    assert [len(e.measured["flow_lpm"]) for e in twin.experiments] == [18, 20, 20]
    assert twin.experiments[1] is problem.experiments[1]
    assert len(padding.rows) == 17 + 20 + 19
    assert padding.padded_fraction == (58 - 56) / 56
    u = jnp.asarray(problem.start_coords()) + 0.05
    s = jnp.asarray([1e-6])
    real = np.asarray(jax.jit(problem.residuals)(u, s, problem.measured_data()))
    padded = np.asarray(jax.jit(twin.residuals)(u, s, twin.measured_data()))
    assert padded.shape == (58,)
    np.testing.assert_array_equal(padding.real(padded), real)
    # the twin is its own padding, with the problem's fingerprint
    assert padding_of(twin).rows is None
    assert program_fingerprint(twin, "lm", 5e-6) == program_fingerprint(problem, "lm", 5e-6)


def test_a_problem_at_bucket_lengths_is_not_padded(tmp_path):
    problem = FitProblem.build(_experiments(tmp_path, (16, 20)), ("K_leak",))
    padding = padding_of(problem)
    assert padding.rows is None and padding.padded_fraction == 0.0
    r = np.arange(3.0)
    assert padding.real(r) is r


def _experiments(tmp_path, rows):
    return [make_experiment(d) for d in load_datasets([_steady(tmp_path, n) for n in rows])]
