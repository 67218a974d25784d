"""The wrong-basin test of a plain fit's single-shooting first fit, which sends it to
multiple shooting (`identification.fit.stages.wrong_basin`, issue 25 item 4)."""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp
import numpy as np

from ieha_jax import Params
from identification.data.csv_files import load_datasets
from identification.data.synthetic import NOISE, TRUE_VALUES, add_noise, trace_columns, write_csv
from identification.fit.optimize import FIT_TOLERANCES, OptimResult
from identification.fit.setup import build_setup, compile_residuals
from identification.fit.stages import BASIN_SCALE, wrong_basin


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
    why = wrong_basin(setup, compiled, _result(setup, compiled, TRUE_VALUES, converged=False))
    assert why is not None and "did not converge" in why


def test_spikes_alone_do_not_make_a_wrong_basin(tmp_path):
    """The residual scale is the median's: a few % of wild samples leave it near 1."""
    setup, compiled = _setup(tmp_path)
    res = _result(setup, compiled, TRUE_VALUES)
    r = res.r.copy()
    r[::25] += 200.0  # 4 % of the samples, 200 noise levels off
    assert wrong_basin(setup, compiled, dataclasses.replace(res, r=r)) is None


def test_unjoined_segments_are_shot_again_at_half_length(monkeypatch):
    """`stages.shooting_starts`: where the multiple-shooting fit leaves a defect above
    `shooting.DEFECT_TOL`, it is fitted again from the same start with segments half as
    long (built once, its compile counted), and that result kept where it is finite, even
    with a defect no smaller (data/realistic's first random start: only the shorter
    segments' result leads to the optimum)."""
    from types import SimpleNamespace

    from identification.fit import shooting, stages

    built = []

    def build(problem, segment_s):
        built.append(segment_s)
        trace = SimpleNamespace(experiment=0, n_segments=4, length=10)
        return SimpleNamespace(segment_s=segment_s, compile_s=1.5, traces=(trace,))

    def shooting_fit(sp, point, sigma, model=None, say=None):
        worst = 0.05 if sp.segment_s == 0.01 else 0.06
        return np.full(3, sp.segment_s), None, worst

    monkeypatch.setattr(shooting, "build", build)
    monkeypatch.setattr(shooting, "shooting_fit", shooting_fit)
    monkeypatch.setattr(shooting, "best_phases", lambda sp, point, sigma: point)
    problem = SimpleNamespace(experiments=[SimpleNamespace(simulation=object(), name="a.csv")])
    setup = SimpleNamespace(problem=problem, method="lm", sigma_start={},
                            model=SimpleNamespace(first_fit_model=lambda: None))
    lines = []
    out, compile_s = stages.shooting_starts(setup, [np.zeros(3), np.ones(3)], 0.01, lines.append)
    assert built == [0.01, 0.005]  # the shorter problem is built once for both starts
    assert all(np.all(u == 0.005) for u in out) and compile_s == 3.0
    assert any("did not join" in line and "5 ms" in line for line in lines)
