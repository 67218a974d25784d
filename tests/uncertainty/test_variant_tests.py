"""The score tests of the mechanism variants (`identification.uncertainty.variant_tests`)
and their comparison by likelihood ratio (`variant_comparison`), issue 36.

The statistics are checked against a linear model, where the score statistic equals the
drop in the residual sum of squares exactly; the whole chain on steady flow curves (no
simulation: seconds), whose truth has a turbulent leak or none."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from ieha_jax import Params
from identification.data.csv_files import load_datasets
from identification.data.synthetic import NOISE, add_noise, steady_columns, write_csv
from identification.data.variant_sets import variant_truth
from identification.fit import fit
from identification.fit.tasks import FitSpec
from identification.uncertainty import profile_and_compare
from identification.uncertainty.variant_comparison import reduced_spec
from identification.fit.variant_scores import davies_p, score_z, variants_to_test
from identification.uncertainty.variant_tests import variant_tests


def test_score_statistic_is_the_drop_in_rss_of_a_linear_model():
    """In y = A theta + j psi + e (unit noise) the score statistic at the fit without psi
    is RSS(without) - RSS(with), exactly."""
    rng = np.random.default_rng(0)
    A = rng.normal(size=(200, 3))
    j = rng.normal(size=(200, 2))
    y = A @ np.array([1.0, -2.0, 0.5]) + 0.3 * j[:, 0] + rng.normal(size=200)
    theta, *_ = np.linalg.lstsq(A, y, rcond=None)
    r = A @ theta - y  # prediction - measurement, as the fit's residuals
    for k in range(2):
        both = np.hstack([A, j[:, k:k + 1]])
        full, *_ = np.linalg.lstsq(both, y, rcond=None)
        drop = float(r @ r - np.sum((both @ full - y) ** 2))
        z = score_z(A, r, j[:, k:k + 1])
        assert float(z[0] ** 2) == pytest.approx(drop, rel=1e-10)
    # a rank-deficient A (an undetermined parameter) is projected off all the same
    z2 = score_z(np.hstack([A, A[:, :1]]), r, j[:, :1])
    assert float(z2[0]) == pytest.approx(float(score_z(A, r, j[:, :1])[0]), rel=1e-10)


def test_davies_bound():
    """No variation over the grid: the plain chi2(1) p-value; variation only raises it."""
    z = np.full(6, 3.0)
    assert davies_p(z) == pytest.approx(math.erfc(3.0 / math.sqrt(2.0)), rel=1e-12)
    wiggly = np.array([3.0, 1.0, 3.0, 1.0, 3.0, 1.0])
    assert davies_p(wiggly) > davies_p(z)
    assert davies_p(np.zeros(6)) == 1.0


SPEEDS = np.array([300, 500, 750, 1000, 1250, 1500, 1750, 2000, 2500, 3000, 3500, 4000, 4500, 5000], float)


def _steady_files(tmp_path, truth, seed):
    rng = np.random.default_rng(seed)
    return load_datasets([
        write_csv(tmp_path / "fs.csv", add_noise(steady_columns(SPEEDS, 10.0, 0.25, truth), NOISE, rng)),
        write_csv(tmp_path / "fp.csv", add_noise(steady_columns(3000.0, np.linspace(0, 80, 21), 0.13, truth),
                                                 NOISE, rng))])


@pytest.fixture(scope="module")
def turbulent(tmp_path_factory):
    return _steady_files(tmp_path_factory.mktemp("turbulent"), variant_truth(("turbulent_leak",)), 1)


@pytest.fixture(scope="module")
def laminar(tmp_path_factory):
    return _steady_files(tmp_path_factory.mktemp("laminar"), variant_truth(()), 1)


def test_the_score_test_finds_the_turbulent_leak_and_not_the_fill_exponent(turbulent):
    result = fit(turbulent)
    assert variants_to_test(result.problem) == ("turbulent_leak", "fill_exponent")  # no trace: no stribeck
    tests = {t.name: t for t in variant_tests(result)}
    assert tests["turbulent_leak"].significant
    assert tests["turbulent_leak"].threshold == pytest.approx(1e-3 / 2)
    assert not tests["fill_exponent"].significant
    assert "try --mechanisms turbulent_leak" in tests["turbulent_leak"].sentence()


def test_no_variant_is_called_on_section_3_data(laminar):
    tests = variant_tests(fit(laminar))
    assert tests and not any(t.significant for t in tests)


def test_the_tests_program_compiled_ahead_is_the_one_they_run(turbulent, monkeypatch):
    """``variant_tests_ahead``: the tests' program is compiled once, in its own thread,
    while the fit runs, and the tests of the result find it: the same statistics as the
    tests compiled after the fit."""
    import threading

    from identification.fit import directional, program_store

    after = variant_tests(fit(turbulent))
    compiles = []
    load_or_compile = program_store.load_or_compile

    def counted(fn, key, args, on_lowered=None):
        if key.startswith("variant_tests"):
            compiles.append(threading.current_thread().name)
        return load_or_compile(fn, key, args, on_lowered)

    monkeypatch.setattr(program_store, "load_or_compile", counted)
    cache: dict = {}
    result = fit(turbulent, compile_cache=cache, variant_tests_ahead=True)
    ahead = variant_tests(result, compile_cache=cache)
    assert compiles == [directional.COMPILE_THREAD_NAME]
    assert [t.name for t in ahead] == [t.name for t in after]
    for a, b in zip(ahead, after):
        assert a.statistic == pytest.approx(b.statistic, rel=1e-9, abs=1e-9)
        assert a.significant == b.significant
    with pytest.raises(ValueError, match="compile_cache"):
        fit(turbulent, variant_tests_ahead=True)


def test_a_fit_with_every_variant_already_active_has_none_to_test(laminar):
    result = fit(laminar, base=Params(mechanisms=("turbulent_leak", "fill_exponent")))
    assert variant_tests(result) == ()


def test_compare_supports_the_turbulent_leak_only(turbulent):
    result = fit(turbulent, base=Params(mechanisms=("turbulent_leak", "fill_exponent")))
    assert result.converged
    values = dict(zip(result.uncertainty.names, result.uncertainty.values))
    se = dict(zip(result.uncertainty.names, result.uncertainty.stderr))
    assert abs(values["K_t"] - 1.5e-10) < 3.5 * se["K_t"]
    assert abs(values["n_fill"] - 2.0) < 3.5 * se["n_fill"]
    _, comps = profile_and_compare(result, (), True)
    assert comps["turbulent_leak"].supported and not comps["fill_exponent"].supported
    assert comps["turbulent_leak"].reference.startswith("boundary")
    assert comps["fill_exponent"].delta_aic == pytest.approx(comps["fill_exponent"].lr_statistic - 2.0)
    doc = comps["fill_exponent"].as_json()
    assert doc["estimates"]["n_fill"]["unit"] == "-" and doc["alpha"] == 1e-3


def test_dropping_a_variant_is_its_nested_model_exactly(turbulent):
    result = fit(turbulent, base=Params(mechanisms=("turbulent_leak", "fill_exponent")))
    spec = FitSpec.of(result)
    red = reduced_spec(spec, "turbulent_leak")
    assert "K_t" not in red.free and len(red.u_hat) == len(spec.u_hat) - 1
    assert dict(red.base)["mechanisms"] == ("fill_exponent",)
    none = reduced_spec(red, "fill_exponent")
    assert "mechanisms" not in dict(none.base)  # the v1.1 model, as a plain fit builds it
    built = dataclasses.replace(none).problem_spec.build_setup().problem
    assert built.base.mechanisms == ()


# --- with traces (slow: a 0.5 s sweep through zero velocity) ------------------------------

def _sweep_set(tmp_path, truth, seed):
    from identification.data.variant_sets import variant_set

    files = variant_set(truth, seed)
    keep = ("flow_vs_speed.csv", "flow_vs_pressure.csv", "slow_sweep.csv")
    return load_datasets([write_csv(tmp_path / n, files[n]) for n in keep])


@pytest.mark.slow
def test_the_score_tests_name_stribeck_and_turbulent_leak_and_only_them(tmp_path):
    """A truth with breakaway friction and a turbulent leak (MODEL.md section 6): the plain
    fit's score tests call both significant and not fill_exponent; on the same files
    made without variants, none (issue 36's done-when, on one draw each; the false-alarm
    rate over 50 draws is experiments/variant_study.py's)."""
    found = variant_tests(fit(_sweep_set(tmp_path, variant_truth(("stribeck", "turbulent_leak")), 3),
                              shooting_segment_s=0.0))
    assert {t.name for t in found if t.significant} == {"stribeck", "turbulent_leak"}
    clean = tmp_path / "clean"
    clean.mkdir()
    none = variant_tests(fit(_sweep_set(clean, variant_truth(()), 3), shooting_segment_s=0.0))
    assert len(none) == 3 and not any(t.significant for t in none)
