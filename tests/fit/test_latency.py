"""Issue 15: one compiled residual program per kind and length of file.

The input signals are arguments of the program (not constants), so a second problem of
the same shapes (other input signals, other noise) reuses the first one's program and
still computes its own residuals; the program store reloads a program without tracing.
No timings here: the benchmark's latency section measures them."""

from __future__ import annotations

import dataclasses
import time

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ieha_jax import RPM, Params, PiecewiseLinearInputs, simulate_sequence
from identification.fit import buckets, program_store
from identification.data.csv_files import load_datasets
from identification.data.experiments import predict_all
from identification.fit.setup import build_setup, compile_residuals
from identification.fit.stages import fit
from identification.fit.objective import program_fingerprint as _fingerprint
from identification.fit.optimize import FIT_TOLERANCES, make_residual_functions
from identification.data.synthetic import NOISE, add_noise, steady_columns, trace_columns, write_csv

TRUE = {"C_d": 0.66, "K_leak": 8e-14, "omega_c": 45.0, "F_C": 12.0, "b_v": 650.0, "b_e": 0.8}
DT = 2e-5


def _files(folder, seed: int, *, step_at: float, amplitude: float, samples: int = 121):
    """A steady curve and a step trace at 10 kHz: the same kinds and lengths for every
    seed, other inputs (step time, amplitude, speeds) and other noise."""
    params = Params().replace(**TRUE)
    rng = np.random.default_rng(seed)
    t = np.arange(samples) / 10_000.0
    x = np.where(t >= step_at, amplitude, 0.0)
    cols = {"speed.csv": steady_columns(np.linspace(300, 5000, 8) + 50 * seed, 10.0, 0.25, params),
            "step.csv": trace_columns(t, x, 100.0, 3000.0, params, dt=DT)}
    folder.mkdir()
    paths = [write_csv(folder / name, add_noise(c, NOISE, rng)) for name, c in cols.items()]
    return load_datasets(paths)


def _setup(datasets):
    return build_setup(datasets, free=("C_d", "K_leak", "b_v"), fixed=None, sigma=None, method="adam",
                       dt=DT, base=None, tol=FIT_TOLERANCES)


@pytest.fixture(scope="module")
def two_setups(tmp_path_factory):
    a = _files(tmp_path_factory.mktemp("a") / "files", 1, step_at=0.002, amplitude=0.3)
    b = _files(tmp_path_factory.mktemp("b") / "files", 2, step_at=0.005, amplitude=0.2)
    return _setup(a), _setup(b)


@pytest.mark.slow
def test_files_of_the_same_kinds_and_lengths_share_a_fingerprint(two_setups, tmp_path):
    a, b = two_setups
    assert _fingerprint(a.problem, "adam", DT) == _fingerprint(b.problem, "adam", DT)
    longer = _setup(_files(tmp_path / "c", 3, step_at=0.002, amplitude=0.3, samples=141))
    assert _fingerprint(longer.problem, "adam", DT) != _fingerprint(a.problem, "adam", DT)
    # the signals are in the data argument, not only in the experiments
    assert len(jax.tree_util.tree_leaves(a.problem.measured_data()["inputs"])) > 0


def test_a_second_problem_of_the_same_shapes_reuses_the_program_with_its_own_signals(two_setups):
    a, b = two_setups
    cache: dict = {}
    first = compile_residuals(a, cache, lambda s: None)
    second = compile_residuals(b, cache, lambda s: None)
    assert len(cache) == 1
    u = jnp.asarray(b.problem.start_coords())
    s = b.sigma_vector(b.sigma_start)
    reused = np.asarray(second.residuals(u, s))
    own = np.asarray(jax.jit(b.problem.residuals)(u, s, b.problem.measured_data()))
    np.testing.assert_allclose(reused, own, rtol=1e-12, atol=1e-12)
    # and not problem a's: its inputs and measurements differ
    assert not np.allclose(np.asarray(first.residuals(u, s)), reused)


def test_the_program_store_reloads_what_it_kept(two_setups, tmp_path):
    if program_store.store_dir() is None:
        pytest.skip("no JAX compilation cache folder configured (tests/conftest.py sets one)")
    a, _ = two_setups
    problem = a.problem
    args = (jnp.asarray(problem.start_coords()), a.sigma_vector(a.sigma_start), problem.measured_data())
    # A constant of its own makes this program new to JAX's persistent cache: an executable
    # JAX loaded from there does not serialise whole, and `save` declines it (checked below).
    nonce = float(time.time_ns() % 1_000_000_007)
    fn = jax.jit(lambda *a: (problem.residuals(*a) + nonce) - nonce)
    program = fn.lower(*args).compile(program_store.COMPILE_OPTIONS)
    key = f"test-{tmp_path.name}"
    assert program_store.save(key, program, args)
    loaded = program_store.load(key, args)
    assert loaded is not None
    np.testing.assert_array_equal(np.asarray(loaded(*args)), np.asarray(program(*args)))
    assert program_store.load(key + "-other", args) is None
    program_store.program_path(key).unlink()


def test_a_new_store_key_compiles_afresh_although_jax_cached_the_same_program(monkeypatch):
    """After an edit that changes the store key but not the lowered program, JAX's cache
    holds the same program; `program_store.for_store` names the program after the key, so
    it misses JAX's cache and is compiled afresh (an executable from JAX's cache cannot be
    kept, `save`), and the program of the old key still hits it."""
    if program_store.store_dir() is None:
        pytest.skip("no JAX compilation cache folder configured (tests/conftest.py sets one)")
    from jax import monitoring

    events = []
    monitoring.register_event_listener(lambda name, **kw: events.append(name))
    nonce = float(time.time_ns() % 1_000_000_007)
    fn = jax.jit(lambda x: jnp.sin(x) * nonce + jnp.cumsum(x))
    args = (jnp.linspace(0.0, 1.0, 64),)
    expected = np.asarray(fn(*args))
    before = jax.config.jax_persistent_cache_min_compile_time_secs
    # the persistent cache keeps programs over 0.5 s of compile only (tests/conftest.py)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    seen = {}
    try:
        for digest in ("source-before-the-edit", "source-after-the-edit", "source-before-the-edit"):
            monkeypatch.setattr(program_store, "_source_digest", lambda d=digest: d)
            events.clear()
            program = program_store.for_store(fn, "rekey").lower(*args).compile(program_store.COMPILE_OPTIONS)
            seen.setdefault(digest, []).append([e.rsplit("/", 1)[-1] for e in events if "cache_" in e])
            np.testing.assert_array_equal(np.asarray(program(*args)), expected)
    finally:
        jax.config.update("jax_persistent_cache_min_compile_time_secs", before)
    assert seen["source-after-the-edit"] == [["cache_misses"]], seen
    assert seen["source-before-the-edit"] == [["cache_misses"], ["cache_hits"]]


@pytest.mark.slow
def test_simulate_sequence_with_the_sub_steps_given_equals_the_default():
    t = jnp.linspace(0.0, 0.004, 41)
    u = PiecewiseLinearInputs.open_loop(t, X=jnp.where(t > 1e-3, 2e-4, 0.0), F_c=50.0, omega=3000 * RPM)
    default = simulate_sequence([u], Params(), dt=DT)[0]
    given = simulate_sequence([u], Params(), dt=DT, n_substeps=5)[0]
    np.testing.assert_array_equal(np.asarray(default.state.Y), np.asarray(given.state.Y))


def _mixed_files(folder, *, slow_rate: float):
    """Open-loop traces at 10 kHz and at ``slow_rate``, a closed-loop trace at 2 kHz: one
    simulation loop for the three (`predict_all`)."""
    params = Params().replace(**TRUE)
    t10, ts, t2 = np.arange(41) / 10_000.0, np.arange(21) / slow_rate, np.arange(11) / 2_000.0
    cols = {"fast.csv": trace_columns(t10, np.where(t10 >= 1e-3, 0.3, 0.0), 100.0, 3000.0, params, dt=DT),
            "slow.csv": trace_columns(ts, 0.2 * np.sin(2e3 * ts), 50.0, 2500.0, params, dt=DT),
            "closed.csv": trace_columns(t2, np.where(t2 >= 1e-3, 1.0, 0.0), 0.0, 3000.0, params, dt=DT,
                                        closed_loop=True)}
    folder.mkdir()
    return load_datasets([write_csv(folder / name, c) for name, c in cols.items()])


@pytest.mark.slow
def test_traces_of_both_kinds_and_rates_share_one_loop_and_predict_as_alone(tmp_path):
    setup = _setup(_mixed_files(tmp_path / "a", slow_rate=5_000.0))
    experiments = setup.problem.experiments
    assert len({e.simulation.group for e in experiments}) == 1
    assert [e.simulation.n_substeps for e in experiments] == [5, 10, 25]
    p = Params().replace(**TRUE)
    together = jax.jit(lambda p: predict_all(experiments, p))(p)
    for e, got in zip(experiments, together):
        want = jax.jit(e.predict)(p)
        for c in want:
            np.testing.assert_allclose(np.asarray(got[c]), np.asarray(want[c]), rtol=1e-10,
                                       atol=1e-10 * float(np.max(np.abs(np.asarray(want[c])))))
    # another sampling rate of a file of the same length is another program (its sub-steps)
    other = _setup(_mixed_files(tmp_path / "b", slow_rate=4_000.0))
    assert _fingerprint(other.problem, "adam", DT) != _fingerprint(setup.problem, "adam", DT)


# --- sample grids padded to shared lengths (buckets) ---------------------------------

def _lm_setup(datasets, **options):
    return build_setup(datasets, free=("C_d", "K_leak", "b_v"), fixed=None, sigma=None, method="lm",
                       dt=DT, base=None, tol=FIT_TOLERANCES, **options)


def _unpadded_residuals_and_jacobian(setup, u, s):
    _, res_jac = make_residual_functions(setup.problem.residuals)
    return (np.asarray(a) for a in res_jac(u, s, setup.problem.measured_data()))


def _assert_own_residuals(setup, compiled):
    u = jnp.asarray(setup.problem.start_coords()) * 1.01
    s = setup.sigma_vector(setup.sigma_start)
    r, J = (np.asarray(a) for a in compiled.residuals_and_jacobian(u, s))
    r0, J0 = _unpadded_residuals_and_jacobian(setup, u, s)
    assert r.shape == r0.shape and J.shape == J0.shape
    np.testing.assert_allclose(r, r0, rtol=1e-12, atol=1e-12 * np.max(np.abs(r0)))
    np.testing.assert_allclose(J, J0, rtol=1e-12, atol=1e-12 * np.max(np.abs(J0)))
    np.testing.assert_array_equal(np.asarray(compiled.residuals(u, s)), r)


@pytest.mark.slow
def test_files_of_lengths_in_one_bucket_share_one_program_and_get_their_own_residuals(tmp_path):
    # 121 and 126 samples both pad to 128 (`buckets.bucket_length`); 141 pad to 144
    a = _lm_setup(_files(tmp_path / "a", 1, step_at=0.002, amplitude=0.3, samples=121))
    b = _lm_setup(_files(tmp_path / "b", 2, step_at=0.005, amplitude=0.2, samples=126))
    assert _fingerprint(a.problem, "lm", DT) == _fingerprint(b.problem, "lm", DT)
    cache: dict = {}
    for setup in (a, b):
        _assert_own_residuals(setup, compile_residuals(setup, cache, lambda s: None))
    # one fit's program and one angle scan's residual program (`setup._compile_scan_ahead`)
    assert len(cache) == 2 and sum(k.endswith(":scan") for k in cache) == 1, sorted(cache)
    other = _lm_setup(_files(tmp_path / "c", 3, step_at=0.002, amplitude=0.3, samples=141))
    assert _fingerprint(other.problem, "lm", DT) != _fingerprint(a.problem, "lm", DT)


@pytest.mark.slow
def test_padded_programs_with_offsets_and_fitted_initial_states(tmp_path):
    """Offsets and fitted initial states act on the compiled (r, J), which is unpadded, and
    the initial states' coordinates enter the padded program as they enter the unpadded one."""
    setup = _lm_setup(_files(tmp_path / "a", 4, step_at=0.002, amplitude=0.3, samples=123),
                      offsets=("p_bar",), initial_state="fit")
    assert setup.problem.initial and setup.model.offsets
    assert buckets.padding_of(setup.problem).rows is not None
    compiled = compile_residuals(setup, None, lambda s: None)
    _assert_own_residuals(setup, compiled)
    u = jnp.asarray(setup.problem.start_coords())
    z, J = setup.model.wrap(compiled.residuals_and_jacobian)(u, setup.sigma_vector(setup.sigma_start))
    assert z.shape[0] == sum(sl.stop - sl.start for _, _, sl in setup.problem.blocks()) == J.shape[0]
    result = fit(_files(tmp_path / "b", 4, step_at=0.002, amplitude=0.3, samples=123),
                 free=("C_d", "K_leak", "b_v"), dt=DT, offsets=("p_bar",), initial_state="fit",
                 tol=dataclasses.replace(FIT_TOLERANCES, max_iter=3))
    assert all(len(v) == 123 for k, v in result.residuals_si.items() if k != "flow_lpm")
    assert len(result.offsets) == 1 and np.isfinite(result.offsets[0].value)


def test_traces_share_one_loop_unless_it_would_mostly_skip():
    from identification.data.experiments import loop_groups

    # the latency benchmark's 10 kHz, 5 kHz and 2 kHz traces at dt = 5e-6 (20, 40, 100 sub-steps)
    assert loop_groups([20, 40, 100], [1000, 250, 200], ["a", "b", "c"]) == [["a", "b", "c"]]
    # a 10 kHz trace and a 100 Hz one: one loop would skip ~2e6 slots for 2.5e4 real sub-steps
    assert loop_groups([10, 1000], [2000, 5], ["fast", "slow"]) == [["slow"], ["fast"]]
    # equal rates: one loop, members in their order
    assert loop_groups([40, 40, 40], [10, 20, 30], [2, 0, 1]) == [[2, 0, 1]]


def test_the_coordinates_are_part_of_the_fingerprint(two_setups):
    """The same free names through other transforms are another program: the score tests
    fit F_S in identity coordinates, a fit with --mechanisms stribeck in log ones, and a
    program kept by one must not serve the other (issue 36: it read F_S's coordinate as
    its log, residuals 400 times the fit's)."""
    from identification.fit.transforms import Transform

    a, _ = two_setups
    other = dataclasses.replace(a.problem, transforms={**a.problem.transforms, "b_v": Transform("identity")})
    assert _fingerprint(other, "adam", DT) != _fingerprint(a.problem, "adam", DT)
    same = dataclasses.replace(a.problem, transforms=dict(a.problem.transforms))
    assert _fingerprint(same, "adam", DT) == _fingerprint(a.problem, "adam", DT)
