"""The wrong-basin test of a plain fit's single-shooting first fit, which sends it to
multiple shooting (`identification.fit.first_fit.wrong_basin`, issue 25 item 4)."""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp
import numpy as np
import pytest

from ieha_jax import Params
from identification.data.csv_files import load_datasets
from identification.data.synthetic import NOISE, TRUE_VALUES, add_noise, trace_columns, write_csv
from identification.fit.optimize import FIT_TOLERANCES, OptimResult
from identification.fit.setup import build_setup, compile_residuals
from identification.fit.first_fit import BASIN_SCALE, ON_DATA_SCALE, wrong_basin


def _setup(tmp_path):
    t = np.arange(201) / 10_000.0  # 20 ms at 10 kHz
    truth = Params().replace(**TRUE_VALUES)
    cols = trace_columns(t, np.where(t >= 0.003, 0.3, 0.0), 100.0 + 0 * t, 3000.0, truth, dt=1e-5)
    cols = add_noise(cols, {c: NOISE[c] for c in ("y_mm", "p_bar", "e_mm")}, np.random.default_rng(2))
    path = write_csv(tmp_path / "step.csv", cols)
    setup = build_setup(load_datasets([str(path)]), free=None, fixed=None, sigma=None, method="lm", dt=1e-5,
                        base=None, tol=FIT_TOLERANCES, phase="zero")
    return setup, compile_residuals(setup, None, lambda s: None)


def _result(setup, compiled, values, converged=True):
    u = setup.problem.start_coords(values)
    r = np.asarray(compiled.residuals(jnp.asarray(u), setup.sigma_vector(setup.sigma_start)))
    return OptimResult(u, 0.5 * float(r @ r), converged, "converged" if converged else "max_iter", "", 1, 1, 1, [],
                       r=r)


def test_the_optimum_passes_and_a_wrong_basin_or_an_unconverged_fit_does_not(tmp_path):
    setup, compiled = _setup(tmp_path)
    assert wrong_basin(setup, compiled, _result(setup, compiled, TRUE_VALUES)) is None
    far = {**TRUE_VALUES, "b_e": 50 * TRUE_VALUES["b_e"], "C_d": 0.4}
    why = wrong_basin(setup, compiled, _result(setup, compiled, far))
    assert why is not None and "step.csv" in why and "times its noise level" in why
    scale = float(why.split(" is fitted at ")[1].split(" times")[0])
    assert scale > BASIN_SCALE
    why = wrong_basin(setup, compiled, _result(setup, compiled, far, converged=False))
    assert why is not None and "did not converge" in why


def test_an_unconverged_or_run_off_fit_on_the_data_is_no_wrong_basin(tmp_path):
    """Every trace channel within `ON_DATA_SCALE` noise levels: a stall or a parameter at
    the end of its log coordinate's flat direction (b_e at 1e-8, the step still fitted) is
    the data's, not a basin's; off the data the same parameter is a wrong basin."""
    setup, compiled = _setup(tmp_path)
    assert wrong_basin(setup, compiled, _result(setup, compiled, TRUE_VALUES, converged=False)) is None
    ran_off = {**TRUE_VALUES, "b_e": 1e-8}
    assert wrong_basin(setup, compiled, _result(setup, compiled, ran_off)) is None
    res = _result(setup, compiled, ran_off)
    why = wrong_basin(setup, compiled, dataclasses.replace(res, r=1.5 * res.r))  # 1.5 noise levels off
    assert why is not None and "b_e ran off to 1e-08" in why and ON_DATA_SCALE < 1.5


def test_a_run_off_fit_on_the_data_is_fitted_again_from_the_range(tmp_path):
    """`first_fit._from_the_range`: single shooting again from b_e's plausible range, the
    candidate of the higher likelihood kept, both runs counted."""
    from identification.fit import first_fit

    setup, compiled = _setup(tmp_path)
    first = _result(setup, compiled, {**TRUE_VALUES, "b_e": 1e-8})
    truth = _result(setup, compiled, TRUE_VALUES)
    starts, lines = [], []

    def optimise(u, sigma, k, tol):
        starts.append(np.asarray(u))
        return truth

    kept, compile_s = first_fit._shooting_fallback(setup, compiled, optimise, 0, first.u, first, 0.01, lines.append,
                                                   {}, 60.0, [])
    lo = setup.problem.transforms["b_e"].to_coord(first_fit.shooting.SEARCH_BOUNDS["b_e"][0])
    assert len(starts) == 1 and starts[0][setup.problem.free.index("b_e")] == pytest.approx(lo)
    assert np.array_equal(kept.u, truth.u) and kept.n_jacobians == 2 and compile_s == 0.0
    assert any(s.startswith("single shooting: b_e ran off") for s in lines), lines
    assert any("from the plausible range" in s and "kept the new fit" in s for s in lines), lines


def test_spikes_alone_do_not_make_a_wrong_basin(tmp_path):
    """The residual scale is the median's: a few % of wild samples leave it near 1."""
    setup, compiled = _setup(tmp_path)
    res = _result(setup, compiled, TRUE_VALUES)
    r = res.r.copy()
    r[::25] += 200.0  # 4 % of the samples, 200 noise levels off
    assert wrong_basin(setup, compiled, dataclasses.replace(res, r=r)) is None


def test_a_wrong_basin_after_multiple_shooting_is_not_shot_again(monkeypatch):
    """`first_fit.first_fit` on the multiple-shooting path: multiple shooting is the first
    fit, so a start whose single-shooting fit then ends in a wrong basin keeps it. No
    program of half-length segments is built and no second multiple shooting runs (the
    retry that did was removed: it ran for none of the stress sets, docs/architecture.md)."""
    from types import SimpleNamespace

    from identification.fit import first_fit as stages
    from identification.fit import shooting

    built = []

    def build(problem, segment_s):
        built.append(segment_s)
        trace = SimpleNamespace(experiment=0, n_segments=4, length=10)
        return SimpleNamespace(segment_s=segment_s, compile_s=1.5, traces=(trace,))

    def shooting_fit(sp, point, sigma, model=None, say=None, deadline=None):
        return point + sp.segment_s, None, 0.0  # the start marked by its segment length

    # start 0 reaches the optimum; starts 1 and 2 end in a wrong basin from the 10 ms
    # segments (the 5 ms costs are what a retry would have found)
    costs = {(0, 0.01): 1.0, (1, 0.01): 50.0, (1, 0.005): 1.0, (2, 0.01): 50.0, (2, 0.005): 80.0}

    def optimise(u, sigma, k, tol=None, deadline=None):
        cost = costs[(k, round(float(u[0]) - k, 6))]
        return OptimResult(u, cost, True, "converged", "", 1, 1, 1, [])

    monkeypatch.setattr(shooting, "build", build)
    monkeypatch.setattr(shooting, "shooting_fit", shooting_fit)
    monkeypatch.setattr(shooting, "best_phases", lambda sp, point, sigma, deadline=None: point)
    monkeypatch.setattr(stages, "wrong_basin", lambda setup, compiled, r: "far" if r.cost > 10 else None)
    monkeypatch.setattr(stages, "start_points", lambda problem, starts, seed, start: [np.full(2, float(k))
                                                                                       for k in range(starts)])
    monkeypatch.setattr(stages, "_values", lambda problem, u: {})
    monkeypatch.setattr(stages, "log_likelihood_of", lambda setup, compiled, r: -r.cost)
    monkeypatch.setattr(stages, "model_misfit", lambda *a, **k: None)  # no variant to test
    experiment = SimpleNamespace(simulation=object(), name="a.csv")
    problem = SimpleNamespace(experiments=[experiment], lags=(), initial=True, free=())
    setup = SimpleNamespace(problem=problem, method="lm", sigma_start={}, tol_first=None,
                            model=SimpleNamespace(first_fit_model=lambda: None, active=False))
    lines = []
    first = stages.first_fit(setup, optimise, starts=3, seed=0, say=lines.append, shooting_segment_s=0.01,
                             compiled=SimpleNamespace(residuals_and_jacobian=None))
    assert built == [0.01]  # the entry's program only
    assert [r.cost for r in first.results] == [1.0, 50.0, 50.0]
    assert first.compile_s == 1.5
    assert not any("wrong basin" in line for line in lines), lines
    assert first.best_index == 0



def _one_start_off_the_data(monkeypatch, stages):
    """A one-trace setup whose single start (at 0) every first fit leaves off the data
    (`wrong_basin` "far"), the candidates chosen by minus their cost."""
    from types import SimpleNamespace

    monkeypatch.setattr(stages, "wrong_basin", lambda setup, compiled, r: "far")
    monkeypatch.setattr(stages, "start_points", lambda problem, starts, seed, start: [np.zeros(2)])
    monkeypatch.setattr(stages, "_values", lambda problem, u: {})
    monkeypatch.setattr(stages, "log_likelihood_of", lambda setup, compiled, r: -r.cost)
    experiment = SimpleNamespace(simulation=object(), name="a.csv")
    return SimpleNamespace(problem=SimpleNamespace(experiments=[experiment], lags=(), initial=False, free=()),
                           method="lm", sigma_start={}, tol_first=None,
                           model=SimpleNamespace(first_fit_model=lambda: None, active=False))


def test_a_misfit_that_the_variants_explain_skips_the_fallback(monkeypatch):
    """A first fit off the data whose misfit the significant variants explain (at least
    `MISFIT_SHARE` of it) is a model misfit: no multiple shooting is built or run, and the
    note names the variants and the flag; one they explain less of still falls back."""
    from types import SimpleNamespace

    from identification.fit import first_fit as stages
    from identification.fit import shooting
    from identification.fit.variant_scores import MISFIT_SHARE, Misfit

    built = []
    monkeypatch.setattr(shooting, "build", lambda problem, segment_s: built.append(segment_s) or SimpleNamespace(
        segment_s=segment_s, compile_s=0.0, traces=()))
    monkeypatch.setattr(shooting, "shooting_fit", lambda sp, point, sigma, model=None, say=None, deadline=None:
                        (point, None, 0.0))
    monkeypatch.setattr(shooting, "best_phases", lambda sp, point, sigma, deadline=None: point)
    setup = _one_start_off_the_data(monkeypatch, stages)

    def run(share):
        built.clear()
        monkeypatch.setattr(stages, "model_misfit",
                            lambda *a, **k: Misfit(("stribeck", "turbulent_leak"), share))
        lines = []
        first = stages.first_fit(setup, lambda u, sigma, k, tol=None, deadline=None: OptimResult(
            u, 50.0, True, "converged", "", 1, 1, 1, []), starts=1, seed=0, say=lines.append,
            shooting_segment_s=0.0, fallback_segment_s=0.01, compiled=SimpleNamespace())
        return first, lines

    first, lines = run(MISFIT_SHARE + 0.3)
    assert built == []
    assert any("model misfit" in line and "multiple shooting skipped" in line for line in lines)
    assert any("--mechanisms stribeck,turbulent_leak" in n for n in first.notes)
    first, lines = run(MISFIT_SHARE - 0.3)
    assert built == [0.01]
    assert not any("--mechanisms" in n for n in first.notes)


def test_a_fallback_whose_budget_runs_out_before_its_first_round_keeps_the_first_fit(monkeypatch):
    """Issue 35: a 1 s budget on a 5 s trace at 10 kHz overran by 135 s (the segments'
    angle scan, then one round's first iteration). The scan gets the deadline; spent there,
    no round starts and single shooting is not run again from the same start: the first
    fit is kept, with a note naming the budget."""
    import time
    from types import SimpleNamespace

    from identification.fit import first_fit as stages
    from identification.fit import shooting

    rounds, scans, runs = [], [], []
    monkeypatch.setattr(shooting, "build", lambda problem, segment_s: SimpleNamespace(
        segment_s=segment_s, compile_s=0.0, traces=()))
    monkeypatch.setattr(shooting, "shooting_fit", lambda *a, **k: rounds.append(1) or (a[1], None, 0.0))
    monkeypatch.setattr(shooting, "best_phases", lambda sp, point, sigma, deadline=None: scans.append(deadline)
                        or point)
    monkeypatch.setattr(stages, "model_misfit", lambda *a, **k: None)
    setup = _one_start_off_the_data(monkeypatch, stages)

    def optimise(u, sigma, k, tol=None, deadline=None):
        runs.append(deadline)
        return OptimResult(u, 50.0, False, "max_iter", "", 60, 60, 60, [])

    first = stages.first_fit(setup, optimise, starts=1, seed=0, say=lambda s: None, shooting_segment_s=0.0,
                             fallback_segment_s=0.01, fallback_s=0.0, compiled=SimpleNamespace())
    assert len(scans) == 1 and scans[0] is not None  # the scan had the deadline
    assert rounds == [] and runs == [None]  # no round, no second single shooting
    assert first.best.cost == 50.0 and first.best.n_jacobians == 60
    assert any("cut short at its time budget of 0 s" in n and "first fit is kept" in n for n in first.notes)
    # A budget spent in the rounds themselves: single shooting still starts from where they ended.
    monkeypatch.setattr(shooting, "best_phases", lambda sp, point, sigma, deadline=None: point)
    monkeypatch.setattr(shooting, "shooting_fit", lambda *a, **k: rounds.append(time.sleep(0.3))
                        or (a[1] + 1.0, None, 0.0))
    runs.clear()
    first = stages.first_fit(setup, optimise, starts=1, seed=0, say=lambda s: None, shooting_segment_s=0.0,
                             fallback_segment_s=0.01, fallback_s=0.1, compiled=SimpleNamespace())
    assert rounds == [None] and len(runs) == 2 and runs[1] is not None
    assert any("cut short at its time budget of 0 s" in n and "before its first round" not in n for n in first.notes)
